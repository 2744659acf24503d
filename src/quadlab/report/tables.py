"""Plain-text reports of quadlab results (no plotting, no printing: strings only)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..frames import INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES
from ..linear import HoverLinearization
from ..studies.compare import COMPARED_LOOPS

__all__ = ["format_matrix", "format_analysis", "format_simulation", "THESIS_REPORTED",
           "format_operating_point", "format_loop_frequency"]


def _num(v: float) -> str:
    if v == 0.0:
        return "0"
    return f"{v:.6g}"


def format_matrix(
    name: str, M: np.ndarray, rows: tuple[str, ...], cols: tuple[str, ...]
) -> str:
    """A labelled matrix as aligned text."""
    cells = [[_num(float(v)) for v in row] for row in M]
    width = max([len(c) for row in cells for c in row] + [len(c) for c in cols] + [1])
    rw = max(len(r) for r in rows)
    lines = [f"{name} ({M.shape[0]}x{M.shape[1]}):"]
    lines.append(" " * (rw + 2) + " ".join(c.rjust(width) for c in cols))
    for r, row in zip(rows, cells):
        lines.append(f"  {r.ljust(rw)}" + " ".join(c.rjust(width) for c in row))
    return "\n".join(lines)


def format_analysis(lin: HoverLinearization) -> str:
    """The hover analysis (thesis sections 4.1-4.2) as a readable report."""
    v = lin.vehicle
    out = [
        f"quadlab hover analysis: vehicle '{v.name}', frame {lin.frame}, "
        f"psi0 = {lin.psi0:g} rad",
        f"  m = {v.m:g} kg, l = {v.l:g} m, Ixx = {v.Ixx:g}, Iyy = {v.Iyy:g}, "
        f"Izz = {v.Izz:g} kg m^2, g = {v.g:g} m/s^2",
        f"  operating point: x0 = 0 (psi = {lin.psi0:g} rad), u0 = [m g, 0, 0, 0] = "
        f"[{lin.u0[0]:.6g} N, 0, 0, 0]",
        "",
        format_matrix("A", lin.A, STATE_NAMES, STATE_NAMES),
        "",
        format_matrix("B", lin.B, STATE_NAMES, INPUT_NAMES),
        "",
        format_matrix("C", lin.C, OUTPUT_NAMES, STATE_NAMES),
        "",
        "D = 0 (6x4)",
        "",
        "Stability:",
        "  " + lin.stability_statement(),
        "  LAPACK eigenvalues (round-off of the exact zeros): max |lambda| = "
        f"{float(np.abs(lin.eigenvalues()).max()):.2e}",
        "",
        f"Controllability rank: {lin.controllability_rank()} of 12",
        f"Observability rank (outputs x, y, z, phi, theta, psi): {lin.observability_rank()} of 12",
        "",
        "Transfer-function matrix G(s) = C (sI - A)^-1 B, non-zero entries:",
    ]
    entries = lin.transfer_entries()
    w = max(len(e.symbolic) for e in entries)
    for e in entries:
        out.append(
            f"  {e.output:>5}/{e.input}:  {e.symbolic.ljust(w)} / s^{e.order}"
            f"  = {e.gain:.6g} / s^{e.order}"
        )
    out += ["", "Thesis eq. 4.21 (NED, g = 9.8) next to these values:"]
    for r in lin.thesis_comparison():
        out.append(
            f"  {r['output']:>5}/{r['input']}: thesis {r['thesis']:>8g}  quadlab "
            f"{r['quadlab']:>10.6g}  {r['remark']}"
        )
    return "\n".join(out)


#: Thesis chapter 6 (conclusions): overshoot %, settling time s, per experiment and loop.
THESIS_REPORTED = {
    ("z-step", "z"): (19.0, 2.6),
    ("roll-step", "roll"): (23.0, 0.7),
    ("pitch-step", "pitch"): (23.0, 0.7),
    ("yaw-step", "yaw"): (20.0, 0.8),
}


def _fmt(v: float, spec: str = ".3g") -> str:
    return "-" if v is None or (isinstance(v, float) and v != v) else format(v, spec)


def format_simulation(result: Any) -> str:
    """Status, notes, step metrics (next to the thesis where it reports them) and peaks."""
    from .figures import rotors_clipped, stepped_loops

    lines = [f"== {result.name}: {result.status.value} -- {result.message}"]
    metrics = result.metrics()
    loops = stepped_loops(result)
    tracking = result.tracking(skip=min(5.0, 0.25 * float(result.t[-1])))
    if tracking is not None:
        lines.append(f"  tracking (after the first quarter of the run or 5 s): RMS position error "
                     f"{tracking['rms_position_error']:.4g} m, max "
                     f"{tracking['max_position_error']:.4g} m, RMS heading error "
                     f"{tracking['rms_heading_error']:.3g} rad")
        loops = []
    header = (f"  {'loop':<6}{'rise s':>8}{'OS %':>8}{'ts2% s':>8}{'ts5% s':>8}{'dead s':>8}"
              f"{'peak s':>8}{'ss err':>10}{'ITAE':>9}   thesis (OS %, ts)")
    if loops:
        lines.append(header)
    for loop in loops:
        m = metrics[loop]
        th = THESIS_REPORTED.get((result.name, loop))
        thesis = f"   {th[0]:g} %, {th[1]:g} s" if th else ""
        lines.append(
            f"  {loop:<6}{_fmt(m.rise_time):>8}{_fmt(m.overshoot_pct, '.1f'):>8}"
            f"{_fmt(m.settling_time_2pct):>8}{_fmt(m.settling_time_5pct):>8}"
            f"{_fmt(m.dead_time):>8}{_fmt(m.peak_time):>8}{_fmt(m.steady_state_error, '.2e'):>10}"
            f"{_fmt(m.itae, '.3g'):>9}{thesis}"
        )
        if m.reason:
            lines.append(f"    {loop}: {m.reason}")
    peaks = result.peak_commands()
    parts = [f"{k} {v['peak_abs']:.3g} (rotors {v['rotor_min']:.3g}..{v['rotor_max']:.3g})"
             for k, v in peaks.items()]
    lines.append("  peak |command|: " + "; ".join(parts))
    frac = result.saturation_fraction()
    if frac > 0:
        ideal = result.config.actuators != "rotors"
        if rotors_clipped(result):
            lines.append(f"  rotors saturated (clipped to their limits) during {100 * frac:.1f} % "
                         "of the run" + (" (ideal actuators flown through the rotor layer, for "
                                         "a rotor fault or a battery)" if ideal else ""))
        else:
            lines.append(f"  rotors beyond their limits during {100 * frac:.1f} % of the run "
                         "(ideal actuators: applied anyway, as in the thesis)")
    return "\n".join(lines)


def _poly(c: np.ndarray) -> str:
    n = len(c) - 1
    terms = []
    for i, a in enumerate(c):
        if abs(a) < 1e-12 * max(1.0, float(np.abs(c).max())):
            continue
        p = n - i
        s = f"{a:.6g}" + ("" if p == 0 else " s" if p == 1 else f" s^{p}")
        terms.append(s)
    return " + ".join(terms).replace("+ -", "- ") or "0"


def format_operating_point(lin: Any) -> str:
    """The analysis at a trim point (:class:`quadlab.trim.Linearization`) as text: the
    condition, A, B, C, D, eigenvalues and stability, ranks, and G(s)'s non-zero entries.
    """
    import control

    p = lin.point
    v = p.vehicle
    n = lin.A.shape[0]
    ev = lin.eigenvalues()
    unstable = [e for e in ev if e.real > 1e-9]
    marginal = [e for e in ev if abs(e.real) <= 1e-9]
    env = p.environment
    out = [
        f"quadlab analysis at a trim point: vehicle '{v.name}', frame {p.frame}",
        f"  condition: {p.describe()}",
        f"  environment: wind {env.wind_velocity} m/s, drag_linear {env.drag_linear:g} N s/m, "
        f"drag_quadratic {env.drag_quadratic:g} N s^2/m^2; tilt {np.degrees(p.tilt):.3f} deg, "
        f"rotor speeds [{', '.join(f'{w:.5g}' for w in p.rotor_speeds)}] rad/s",
        f"  Jacobians: {lin.method}",
        "",
        format_matrix("A", lin.A, lin.state_names, lin.state_names),
        "",
        format_matrix("B", lin.B, lin.state_names, lin.input_names),
        "",
        format_matrix("C", lin.C, lin.output_names, lin.state_names),
        "",
        f"D = 0 ({lin.D.shape[0]}x{lin.D.shape[1]})",
        "",
        "Eigenvalues of A: " + ", ".join(f"{e.real:.6g}{e.imag:+.6g}j" for e in ev),
        "Stability: " + (
            f"unstable: {len(unstable)} eigenvalue(s) with a positive real part" if unstable
            else f"not asymptotically stable: {len(marginal)} eigenvalue(s) on the imaginary "
                 "axis" if marginal else "asymptotically stable"),
        "",
        f"Controllability rank: {lin.controllability_rank()} of {n}",
        f"Observability rank (outputs x, y, z, phi, theta, psi): {lin.observability_rank()} "
        f"of {n}",
        "",
        "Transfer-function matrix G(s) = C (sI - A)^-1 B, non-zero entries (minimal forms):",
    ]
    sys = control.ss(lin.A, lin.B, lin.C, lin.D)
    for i, yname in enumerate(lin.output_names):
        for j, uname in enumerate(lin.input_names):
            # repeated poles are found to about eps^(1/3): cancel within 1e-4
            g = control.minreal(control.ss2tf(sys[i, j]), tol=1e-4, verbose=False)
            num = np.atleast_1d(np.squeeze(g.num[0][0]))
            if np.all(np.abs(num) < 1e-12 * max(1.0, float(np.abs(lin.B).max()))):
                continue
            den = np.atleast_1d(np.squeeze(g.den[0][0]))
            out.append(f"  {yname:>5}/{uname}: ({_poly(num)}) / ({_poly(den)})")
    return "\n".join(out)


def format_loop_frequency(rows: list[dict[str, Any]], title: str) -> str:
    """Per loop: the loop model, gain/phase/delay margins, Ms and Mt."""
    def f(v: Any, spec: str) -> str:
        return "-" if v is None else format(v, spec)

    lines = [title, f"  {'loop':<6}{'GM dB':>8}{'PM deg':>8}{'DM s':>9}{'Ms':>7}{'Mt':>7}"
                    f"{'wc rad/s':>10}  stable  loop model"]
    for r in rows:
        lines.append(f"  {r['loop']:<6}{f(r['gain_margin_db'], '.2f'):>8}"
                     f"{f(r['phase_margin_deg'], '.2f'):>8}{f(r['delay_margin_s'], '.4g'):>9}"
                     f"{f(r['peak_sensitivity'], '.3f'):>7}"
                     f"{f(r['peak_complementary_sensitivity'], '.3f'):>7}"
                     f"{f(r['gain_crossover_rad_s'], '.4g'):>10}  "
                     f"{'yes' if r['stable'] else 'NO ':<6}  {r['loop_model']}")
    return "\n".join(lines)


def format_compare_table(rows: list[dict[str, Any]]) -> str:
    """The comparison as text, one line per case and controller."""
    def f(v: Any, spec: str = ".3g") -> str:
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)

    head = (f"{'case':<10}{'controller':<13}{'ts2% max':>14}{'OS %':>7}{'rms err m':>10}"
            f"{'max err m':>10}{'effort':>10}{'sat s':>7}{'chatter':>9}{'us/step':>9}  status")
    lines = [head]
    for r in rows:
        axes = [a for a in COMPARED_LOOPS if f"{a}.settling_2pct" in r]
        if axes:
            vals = [(r[f"{a}.settling_2pct"], a) for a in axes]
            worst = max(vals, key=lambda va: math.inf if math.isnan(va[0]) else va[0])
            ts = f"{f(worst[0])} ({worst[1]})"
        else:
            ts = "-"
        os_ = max((r[f"{a}.overshoot_pct"] for a in axes), default=None)
        lines.append(
            f"{r['case']:<10}{r['controller']:<13}{ts:>14}{f(os_, '.1f'):>7}"
            f"{f(r['rms_position_error']):>10}{f(r['max_position_error']):>10}"
            f"{f(r['effort']):>10}{f(r['saturated_s'], '.2f'):>7}{f(r['chattering']):>9}"
            f"{f(r['compute_us_per_step'], '.0f'):>9}  {r['status']}"
            + (" (ignores roll/pitch ref)" if r.get("note") else ""))
    lines += [f"  {r['case']} / {r['controller']}: {r['message']}" for r in rows
              if r["status"] != "completed" and r.get("message")]
    return "\n".join(lines)
