"""Robustness reports of gain sets, gains files, and the tuning figure."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from ..controllers.cascade import CascadeGains
from ..controllers.pid import PIDGains
from ..metrics import step_metrics
from ..mixer import input_range
from ..sim import simulate_loop
from ..vehicle import Vehicle
from .loops import TUNABLE_LOOPS, loop_margins
from .optimize import LoopExperiment

__all__ = ["robustness_report", "format_comparison", "gains_toml", "plot_comparison"]

_REF_COL = {"z": 2, "roll": 3, "pitch": 4, "yaw": 5}


def robustness_report(vehicle: Vehicle, frame: str, gains: CascadeGains,
                      experiments: dict[str, LoopExperiment]) -> dict[str, dict[str, Any]]:
    """Per loop: margins and crossovers (sampled loop), closed-loop poles, step metrics,
    and whether the commands stayed within what the rotors can deliver.
    """
    lower, upper = input_range(vehicle, frame)
    out = {}
    for loop, exp in experiments.items():
        rep = loop_margins(vehicle, loop, gains.loop(loop), frame)
        res = simulate_loop(vehicle, gains, exp.references, frame=frame, config=exp.config,
                            x0=exp.x0)
        y = res.x[:, TUNABLE_LOOPS[loop][0]]
        m = step_metrics(res.t, y, float(res.reference[-1, _REF_COL[loop]]), initial=float(y[0]))
        g = gains.loop(loop)
        cmd = res.u_cmd[:, TUNABLE_LOOPS[loop][1]]
        inp = TUNABLE_LOOPS[loop][1]
        rep.update({"kp": g.kp, "ki": g.ki, "kd": g.kd, "c": g.c, "status": res.status.value,
                    "metrics": m.to_dict(), "command_range": [float(cmd.min()), float(cmd.max())],
                    "rotor_range": [float(lower[inp]), float(upper[inp])],
                    "within_rotor_limits": bool(cmd.min() >= lower[inp] - 1e-9
                                                and cmd.max() <= upper[inp] + 1e-9)})
        rep["_response"] = (res.t, y, res.reference[:, _REF_COL[loop]])
        out[loop] = rep
    return out


def _f(v: Any, spec: str = ".4g") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return format(v, spec)


def format_comparison(before: dict, after: dict, title: str) -> str:
    """A table of gains, step metrics and margins, before and after."""
    lines = [title,
             f"  {'loop':<6}{'':7}{'kp':>10}{'ki':>10}{'kd':>9}{'c':>6}{'OS %':>7}{'ts2% s':>8}"
             f"{'ITAE':>9}{'GM dB':>7}{'PM deg':>7}{'wc rad/s':>9}  rotors  status"]
    for loop in before:
        for label, rep in (("start", before[loop]), ("tuned", after[loop])):
            m = rep["metrics"]
            lines.append(
                f"  {loop if label == 'start' else '':<6}{label:7}{_f(rep['kp']):>10}"
                f"{_f(rep['ki']):>10}{_f(rep['kd']):>9}{_f(rep['c'], '.2g'):>6}"
                f"{_f(m['overshoot_pct'], '.1f'):>7}{_f(m['settling_time_2pct'], '.3g'):>8}"
                f"{_f(m['itae'], '.3g'):>9}{_f(rep['gain_margin_db'], '.1f'):>7}"
                f"{_f(rep['phase_margin_deg'], '.1f'):>7}"
                f"{_f(rep['gain_crossover_rad_s'], '.3g'):>9}"
                f"  {'ok' if rep['within_rotor_limits'] else 'beyond':6}"
                f"  {rep['status']}{'' if rep['stable'] else ' (UNSTABLE)'}"
            )
    return "\n".join(lines)


def gains_toml(gains: CascadeGains, loops: tuple[str, ...], header: str) -> str:
    """A gains file: ``[controller.gains.LOOP]`` tables that ``quadlab simulate --gains``
    (and a scenario's ``[controller.gains]``) accept.
    """
    lines = [f"# {line}" for line in header.splitlines()] + [""]
    for loop in loops:
        g: PIDGains = gains.loop(loop)
        lines += [f"[controller.gains.{loop}]",
                  f"kp = {g.kp!r}", f"ki = {g.ki!r}", f"kd = {g.kd!r}", f"c = {g.c!r}", ""]
    return "\n".join(lines)


def plot_comparison(before: dict, after: dict, path: str | Path, title: str = "") -> Path:
    """Step responses before and after tuning, one panel per loop."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loops = list(before)
    fig, axes = plt.subplots(len(loops), 1, figsize=(7.5, 2.6 * len(loops) + 0.6),
                             squeeze=False)
    for ax, loop in zip(axes[:, 0], loops):
        t0, y0, r0 = before[loop]["_response"]
        t1, y1, _ = after[loop]["_response"]
        ax.plot(t0, r0, "k--", lw=1.0, label="reference")
        ax.plot(t0, y0, lw=1.4, label="start")
        ax.plot(t1, y1, lw=1.4, label="tuned")
        ts = [v for v in (before[loop]["metrics"]["settling_time_2pct"],
                          after[loop]["metrics"]["settling_time_2pct"]) if v is not None]
        span = max(1.0, 3 * max(ts)) if ts else t0[-1]
        ax.set_xlim(0, min(float(t0[-1]), span))
        ax.set_ylabel(loop)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
