"""Write the numbers the docs show from a run, from the current code.

A page marks each generated block::

    <!-- numbers: NAME (written by scripts/docs_numbers.py; do not edit) -->
    ...
    <!-- /numbers: NAME -->

and this script rewrites what is between the marks::

    python scripts/docs_numbers.py              # every block
    python scripts/docs_numbers.py compare      # the blocks of one generator
    python scripts/docs_numbers.py --check      # compare only: exit 1 where they differ

``tests/test_docs_numbers.py`` runs the generators and fails when a page and a fresh run
differ beyond ``RTOL`` relative (``ATOL`` absolute, for numbers that are round-off) in any
number, except the timings, which depend on the machine and its load: those are masked
(``Generator.mask``) before the comparison, and only this script writes them.
"""

from __future__ import annotations

import argparse
import functools
import math
import re
import sys
import textwrap
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: relative and absolute tolerance of a number of a page against a fresh run: the pages print
#: 3-4 significant digits, so round-off can move the last one; a whole number (a count, a
#: percentage limit) must agree exactly
RTOL, ATOL = 0.01, 1e-9
_NUMBER = re.compile(r"[-+]?(?:\d[\d,]*\.?\d*|\.\d+)(?:e[-+]?\d+)?")


@dataclass(frozen=True)
class Generator:
    """A block's page, its text from a run and the mask of its timings."""

    page: str
    make: Callable[[], str]
    mask: Callable[[str], str] = lambda text: text
    #: run by tests/test_docs_numbers.py (False: too long for the suite, and all timings)
    in_tests: bool = True
    #: optional modules the run needs (the tests skip the block without them)
    needs: tuple[str, ...] = ()


def _block(name: str) -> re.Pattern[str]:
    return re.compile(rf"(<!-- numbers: {re.escape(name)} \(written by scripts/docs_numbers"
                      rf"\.py; do not edit\) -->\n)(.*?)(<!-- /numbers: {re.escape(name)} -->)",
                      re.S)


def read_block(name: str) -> str:
    """The text of the block ``name`` on its page."""
    text = (ROOT / GENERATORS[name].page).read_text(encoding="utf-8")
    found = _block(name).search(text)
    if found is None:
        raise KeyError(f"{GENERATORS[name].page} has no block {name!r}")
    return found.group(2)


def write_block(name: str, body: str) -> None:
    """Replace the block ``name`` of its page by ``body``."""
    path = ROOT / GENERATORS[name].page
    text = path.read_text(encoding="utf-8")
    pattern = _block(name)
    if not pattern.search(text):
        raise KeyError(f"{GENERATORS[name].page} has no block {name!r}")
    path.write_text(pattern.sub(lambda m: m.group(1) + body + m.group(3), text),
                    encoding="utf-8")


def numbers(text: str) -> list[str]:
    """Every number of ``text``, as written."""
    return [m for m in _NUMBER.findall(text) if re.search(r"\d", m)]


def _agree(a: str, b: str) -> bool:
    x, y = float(a.replace(",", "")), float(b.replace(",", ""))
    if not re.search(r"[.e]", a + b):  # whole numbers: exactly
        return x == y
    return math.isclose(x, y, rel_tol=RTOL, abs_tol=ATOL)


def differences(name: str, page: str, fresh: str) -> list[str]:
    """Where the page's block and a fresh one differ, beyond the tolerance (timings masked)."""
    mask = GENERATORS[name].mask
    a, b = mask(page), mask(fresh)
    if re.sub(_NUMBER, "#", a) != re.sub(_NUMBER, "#", b):
        return [f"{name}: the text around the numbers differs: regenerate the block"]
    out = []
    for k, (x, y) in enumerate(zip(numbers(a), numbers(b))):
        if not _agree(x, y):
            out.append(f"{name}: number {k + 1}: the page says {x}, a fresh run {y}")
    return out


# --- quadlab compare: docs/controllers.md ---------------------------------------------------

#: the columns of ``format_compare_table`` that hold the compute time per step
_US_STEP = slice(90, 99)


@functools.cache
def _comparison() -> tuple[str, ...]:
    from quadlab.controllers import REGISTRY
    from quadlab.report.tables import format_compare_table
    from quadlab.studies.compare import default_cases, run_comparison
    from quadlab.vehicle import Vehicle

    names = tuple(n for n, info in REGISTRY.items() if info.available() and info.compared)
    rows, _ = run_comparison(default_cases(Vehicle.preset("benigno2015"), "ENU"), names)
    return tuple(format_compare_table(rows).splitlines())


def _compare_table() -> str:
    return "```text\n" + "\n".join(_comparison()) + "\n```\n"


def _compare_circle() -> str:
    lines = _comparison()
    return "```text\n" + "\n".join([lines[0], *[ln for ln in lines[1:]
                                                if ln.startswith("circle ")]]) + "\n```\n"


def _mask_us_step(text: str) -> str:
    return "\n".join(ln[:_US_STEP.start] + " " * 9 + ln[_US_STEP.stop:]
                     if len(ln) > _US_STEP.stop and ln[_US_STEP].strip().isdigit() else ln
                     for ln in text.splitlines())


def _feedforward_table() -> str:
    """RMS error of the circle with the feed-forward on and off, ENU and NED."""
    from quadlab.controllers import BUILTIN
    from quadlab.simulation.single import simulate_loop
    from quadlab.simulation.trajectory import tracking_metrics
    from quadlab.studies.compare import _controller, default_cases
    from quadlab.vehicle import Vehicle

    names = ("pid", "lqr", "lqg", "fl", "backstepping", "smc", "se3")
    v = Vehicle.preset("benigno2015")
    cells: dict[tuple[bool, str], list[str]] = {}
    for feedforward in (True, False):
        for frame in ("ENU", "NED"):
            (case,) = [c for c in default_cases(v, frame) if c.name == "circle"]
            row = []
            for name in names:
                if name == "pid":
                    ctrl = _controller(name, case).replace(feedforward=feedforward)
                else:
                    ctrl = BUILTIN[name](case.model, case.frame, trajectory=case.trajectory,
                                         feedforward=feedforward)
                res = simulate_loop(case.vehicle, ctrl, case.references, frame=frame,
                                    config=case.config, x0=case.x0,
                                    controller_vehicle=case.model, trajectory=case.trajectory)
                rms = tracking_metrics(res.t, res.x[:, [0, 2, 4]], res.x[:, 10],
                                       case.trajectory, skip=5.0)["rms_position_error"]
                row.append(f"{rms:.2g}" if rms < 0.01 else f"{rms:.3f}")
            cells[feedforward, frame] = row
    lines = [f"| RMS error (m) | {' | '.join(names)} |", "|---" * (len(names) + 1) + "|"]
    for feedforward, label in ((True, "on"), (False, "off")):
        same = cells[feedforward, "ENU"] == cells[feedforward, "NED"]
        for frame in (("ENU and NED",) if same else ("ENU", "NED")):
            row = cells[feedforward, frame.split()[0]]
            lines.append(f"| feed-forward {label}, {frame} | {' | '.join(row)} |")
    return "\n".join(lines) + "\n"


# --- robust tuning: docs/tuning.md ----------------------------------------------------------

#: members the robust tuner sees, members both gain sets are judged on
ROBUST_MEMBERS, JUDGED = 16, 2000


@functools.cache
def _cli_tune(*args: str) -> tuple[object, float, str]:
    """``quadlab tune ARGS --out FILE`` as a user runs it: the thesis scenario with the
    file's gains, the seconds it took and the robustness file it wrote beside the gains.
    """
    import contextlib
    import io
    import tempfile

    from quadlab import load_scenarios
    from quadlab.cli import main
    from quadlab.config.gains import load_gains_file

    with tempfile.TemporaryDirectory(prefix="quadlab-docs-") as tmp:
        out = Path(tmp) / "gains.toml"
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            code = main(["tune", *args, "--out", str(out)])
        seconds = time.perf_counter() - t0
        if code != 0:
            raise RuntimeError(f"quadlab tune {' '.join(args)} exited {code}")
        robustness = out.with_name("gains-robustness.toml")
        table = robustness.read_text(encoding="utf-8") if robustness.exists() else ""
        scenario = load_scenarios("thesis", load_gains_file(out))[0]
    return scenario, seconds, table


def _robust_tuning() -> str:
    import numpy as np

    from quadlab.simulation.batch import simulate_batch
    from quadlab.studies.members import study_members
    from quadlab.studies.schema import load_study

    path = ROOT / "examples" / "studies" / "mass_inertia_mc.toml"
    study = load_study(path)
    members = study_members(study)[:JUDGED]
    tunes = (("nominal (`quadlab tune --nominal`)", ("--nominal",)),
             ("default `quadlab tune` (the standard uncertainty set)", ()),
             (f"`--robust`: p95 over {ROBUST_MEMBERS} members",
              ("--robust", str(path), "--robust-members", str(ROBUST_MEMBERS))))
    rows = []
    for label, args in tunes:
        scenario, seconds, _ = _cli_tune("--loops", "z", *args)
        gains = scenario.controller
        flown = simulate_batch([replace(m, gains=gains) for m in members],
                               frame=study.base.frame, config=study.base.config)
        z = flown.metrics["z"]
        os_, itae = z["overshoot_pct"], z["itae"]
        ts = np.where(np.isnan(z["settling_time_2pct"]), np.inf, z["settling_time_2pct"])
        g = gains.z
        rows.append(
            f"| {label} | {g.kp:.4g} | {g.ki:.4g} | {g.kd:.4g} | "
            f"{np.nanpercentile(os_, 50):.2f} / {np.nanpercentile(os_, 95):.2f} / "
            f"{np.nanmax(os_):.2f} % | {np.percentile(ts, 50):.2f} / "
            f"{np.percentile(ts, 95):.2f} s | {np.nanpercentile(itae, 50):.3f} / "
            f"{np.nanpercentile(itae, 95):.3f} | {int(np.sum(~(os_ <= 10.0)))} | "
            f"{int(np.sum(flown.saturation_fraction > 0))} |")
    return (textwrap.fill(f"Three tunes of the z loop, judged on the first {len(members):,} "
            f"members of `examples/studies/mass_inertia_mc.toml` (mass and inertia +-20 %, "
            f"the controller keeps the nominal `m g` feed-forward), of which the `--robust` "
            f"tuner saw {ROBUST_MEMBERS} (the `--robust` tune took {seconds:.0f} s here):",
            width=95) + "\n\n"
            "| z gains | kp | ki | kd | overshoot p50 / p95 / max | settling 2 % p50 / p95 "
            "| ITAE p50 / p95 | beyond 10 % | rotors exceeded |\n"
            "|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n")


def _default_tune() -> str:
    """The robustness table that the default ``quadlab tune`` prints and writes, and its
    gains; the nominal ITAE beside the ``--nominal`` tune's.
    """
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib

    from quadlab import load_scenarios
    from quadlab.simulation.single import simulate

    scenario, _, table = _cli_tune()
    nominal, _, _ = _cli_tune("--nominal")
    rows = tomllib.loads(table)["case"]
    loops = list(dict.fromkeys(r["loop"] for r in rows))
    cases = list(dict.fromkeys(r["name"] for r in rows))
    cell = {}
    for r in rows:
        over, settle = r["overshoot_pct"], r["settling_time_2pct"]
        text = (f"{over:.1f} %, {settle:.2f} s" if r["status"] == "completed"
                and isinstance(settle, float) else f"{r['status']}")
        cell[r["name"], r["loop"]] = text + ("" if r["within_rotor_limits"] else
                                             " (rotors beyond)") + ("" if r["ok"] else " FAIL")
    same = "roll" in loops and "pitch" in loops and all(
        cell[c, "roll"] == cell[c, "pitch"] for c in cases)
    shown = [lp for lp in loops if not (same and lp == "pitch")]
    head = [("roll / pitch" if same and lp == "roll" else lp) for lp in shown]
    lines = [f"| default tune's gains | {' | '.join(head)} |", "|---" * (len(shown) + 1) + "|"]
    lines += [f"| {c} | {' | '.join(cell[c, lp] for lp in shown)} |" for c in cases]

    thesis = {s.name: s for s in load_scenarios("thesis")}

    def itae(sc: object, loop: str) -> float:
        flown = simulate(replace(thesis[f"{loop}-step"], controller=sc.controller))
        return float(flown.metrics()[loop].itae)

    def pid(loop: str) -> str:
        g = getattr(scenario.controller, loop)
        return f"kp {g.kp:.3g}, ki {g.ki:.3g}, kd {g.kd:.3g}, N {g.n:.3g}, b {g.b:.2g}, c {g.c:.2g}"

    gains = "; ".join(f"{lp} `{pid(lp)}`" for lp in shown)
    itaes = ", ".join(f"{lp} {itae(scenario, lp):.3g} (`--nominal`: {itae(nominal, lp):.3g})"
                      for lp in shown)
    return ("\n".join(lines) + "\n\n" + textwrap.fill(
        f"Gains (seed 0): {gains}. Nominal ITAE of each loop's thesis step: {itaes}.",
        width=95) + "\n")


def _mask_seconds(text: str) -> str:
    return re.sub(r"tune took \d+\s+s here", "tune took T s here", text)


# --- the thesis reproduction: docs/reproduction.md ------------------------------------------

#: what the thesis reports (quoted from it, not measured): overshoot and settling per experiment
_THESIS = {"z-step": ("19 %", "2.6 s"), "roll-step": ("23 %", "0.7 s"),
           "pitch-step": ("23 %", "0.7 s"), "yaw-step": ("20 %", "0.8 s"),
           "position": ("(not simulated)", "")}


def _reproduction() -> str:
    from quadlab import load_scenarios
    from quadlab.simulation.single import simulate

    lines = ["| experiment | loop | rise 10-90 % | overshoot | settling 2 % | settling 5 % | "
             "dead time | thesis overshoot | thesis settling |",
             "|---|---|---|---|---|---|---|---|---|"]
    for sc in load_scenarios("thesis"):
        m = simulate(sc).metrics()
        loops = ([("x, y", "x"), ("z", "z")] if sc.name == "position"
                 else [(sc.name.removesuffix("-step"), sc.name.removesuffix("-step"))])
        for k, (label, loop) in enumerate(loops):
            s = vars(m[loop])
            thesis = _THESIS[sc.name] if k == 0 else ("", "")
            lines.append(
                f"| {sc.name} | {label} | {s['rise_time']:.3f} s | {s['overshoot_pct']:.1f} % | "
                f"{s['settling_time_2pct']:.2f} s | {s['settling_time_5pct']:.2f} s | "
                f"{s['dead_time']:.3f} s | {thesis[0]} | {thesis[1]} |")
    return "\n".join(lines) + "\n"


# --- pid-nn: docs/pid-nn.md -----------------------------------------------------------------

def _pidnn_training() -> str:
    """The shipped weights' provenance: the command that wrote them and what it measured."""
    from quadlab.controllers.pidnn import load_weights

    _, prov = load_weights()
    if prov.get("stopped") != "generations" or not prov.get("command"):
        raise RuntimeError("the shipped pid-nn weights were not written by a training that "
                           "its command reproduces (stopped by its budget): retrain them")
    return ("```bash\n" + prov["command"] + " --out pid_nn.npz   # the shipped weights\n```\n\n"
            + textwrap.fill(
                f"wrote the shipped `src/quadlab/controllers/weights/pid_nn.npz` (its settings, "
                f"seed, command and the objective of each of its {prov['generations_run']} "
                f"generations are stored inside, key `provenance`): stopped by its "
                f"{prov['stopped']}, not by the budget, in {prov['elapsed_s']:.0f} s on this "
                f"project's 2-core machine; objective {prov['objective']:.4f} against the "
                f"PID's {prov['baseline_objective']:.3f}, RMS position error "
                f"{prov['rms_ratio']:.3f} x the PID's on the training flights.", width=95)
            + "\n")


def _mask_training_seconds(text: str) -> str:
    return re.sub(r"in \d+\s+s on this", "in T s on this", text)


@functools.cache
def _pidnn_run() -> tuple[dict[tuple[str, str], dict[str, object]], dict[tuple[str, str], object]]:
    """``quadlab compare --controllers pid,pid-nn --retune`` (ENU): rows and results by
    (case, controller).
    """
    from quadlab.studies.compare import default_cases, run_comparison
    from quadlab.vehicle import Vehicle

    rows, results = run_comparison(default_cases(Vehicle.preset("benigno2015"), "ENU"),
                                   ("pid", "pid-nn"), retune=True)
    return {(str(r["case"]), str(r["controller"])): r for r in rows}, dict(results)


def _pidnn_zero_start_circle() -> float:
    """pid-nn's RMS error on the circle from the thesis's zero start (``bumpless = false``)."""
    from quadlab.controllers.cascade import LOOPS, thesis_gains
    from quadlab.controllers.pidnn import PIDNN
    from quadlab.simulation.single import simulate_loop
    from quadlab.simulation.trajectory import tracking_metrics
    from quadlab.studies.compare import default_cases
    from quadlab.vehicle import Vehicle

    (case,) = [c for c in default_cases(Vehicle.preset("benigno2015"), "ENU")
               if c.name == "circle"]
    base = thesis_gains(case.frame).replace(loops=LOOPS, bumpless=False)
    ctrl = PIDNN(case.model, case.frame, trajectory=case.trajectory, base=base)
    res = simulate_loop(case.vehicle, ctrl, case.references, frame=case.frame,
                        config=case.config, x0=case.x0, controller_vehicle=case.model,
                        trajectory=case.trajectory)
    return float(tracking_metrics(res.t, res.x[:, [0, 2, 4]], res.x[:, 10], case.trajectory,
                                  skip=5.0)["rms_position_error"])


def _pidnn_position_hold(duration: float = 40.0) -> tuple[float, float]:
    """pid-nn's x at the end of the compare position case, and held to ``duration``."""
    from quadlab.controllers.pidnn import PIDNN
    from quadlab.simulation.single import simulate_loop
    from quadlab.studies.compare import default_cases
    from quadlab.vehicle import Vehicle

    (case,) = [c for c in default_cases(Vehicle.preset("benigno2015"), "ENU")
               if c.name == "position"]
    res = simulate_loop(case.vehicle, PIDNN(case.model, case.frame), case.references,
                        frame=case.frame, config=replace(case.config, duration=duration),
                        x0=case.x0, controller_vehicle=case.model)
    at = int(round(case.config.duration / (res.t[1] - res.t[0])))
    return float(res.x[at, 0]), float(res.x[-1, 0])


def _g(v: object) -> str:
    """A metric as the pid-nn tables print it: 3 significant digits ("0" for zero, whole
    numbers from 1,000 on).
    """
    x = float(v) if v is not None else math.nan  # type: ignore[arg-type]
    if not math.isfinite(x):
        return "-"
    if x == 0:
        return "0"
    return f"{x:#.3g}".rstrip(".") if abs(x) < 1000 else f"{x:,.0f}"


def _settle(v: object, duration: float = 10.0) -> str:
    x = float(v) if v is not None else math.nan  # type: ignore[arg-type]
    return f"{x:.2f} s" if math.isfinite(x) else f"not in {duration:g} s"


def _pct(v: object) -> str:
    x = float(v) if v is not None else math.nan  # type: ignore[arg-type]
    return f"{x:.1f}" if math.isfinite(x) else "undef."


def _secs(v: object, duration: float = 10.0) -> str:
    x = float(v) if v is not None else math.nan  # type: ignore[arg-type]
    return f"{x:.2f}" if math.isfinite(x) else f"> {duration:g}"


def _change(a: float, b: float) -> str:
    """``b`` against ``a`` in per cent, signed."""
    return f"{100.0 * (b / a - 1.0):+.0f} %" if a else "-"


def _better(a: float, b: float) -> bool:
    """``b`` lower than ``a`` by more than 1 % (the tolerance of the docs' numbers)."""
    return b < a * (1.0 - RTOL)


#: the loop of each case whose step the pid-nn tables describe
_PIDNN_AXIS = {"z-step": "z", "yaw-step": "yaw", "position": "x", "mismatch": "z"}


def _overshoot(case: str, name: str, axis: str | None = None) -> str:
    """The overshoot of the case's step in ``axis`` (default its :data:`_PIDNN_AXIS`), or
    where it ends when it has none (not within 5 % of the step at the end: no final value).
    """
    from quadlab.studies.compare import COMPARED_LOOPS

    rows, results = _pidnn_run()
    axis = axis or _PIDNN_AXIS[case]
    v = float(rows[case, name][f"{axis}.overshoot_pct"])  # type: ignore[arg-type]
    if math.isfinite(v):
        return f"{v:.3g} %"
    res, lp = results[case, name], COMPARED_LOOPS[axis]
    y = res.x[:, lp.state]  # type: ignore[attr-defined]
    end = float(res.reference[-1, lp.reference])  # type: ignore[attr-defined]
    step = abs(end - y[0])
    return (f"undefined ({axis} ends {100.0 * abs(y[-1] - end) / step:.3g} % of the step off "
            f"its reference at {res.t[-1]:g} s, after a peak "  # type: ignore[attr-defined]
            f"{100.0 * (y.max() - end) / step:.3g} % beyond it)")


def _pidnn_compare() -> str:
    """The pid against pid-nn table of docs/pid-nn.md and the sentences its numbers make."""
    rows, _ = _pidnn_run()
    cases = list(dict.fromkeys(c for c, _ in rows))
    pid = {c: rows[c, "pid"] for c in cases}
    nn = {c: rows[c, "pid-nn"] for c in cases}
    rms = {c: (float(pid[c]["rms_position_error"]), float(nn[c]["rms_position_error"]))  # type: ignore[arg-type]
           for c in cases}

    def verdict(c: str) -> str:
        a, b = rms[c]
        if a == b == 0:
            return "identical (the network sees no position error)"
        if _better(a, b):
            return _change(a, b)
        return f"**{'no better' if b <= a * (1 + RTOL) else 'worse'}** ({_change(a, b)})"

    def both(c: str, key: str, unit: str = "") -> str:
        return f"{_g(pid[c][key])} -> {_g(nn[c][key])}{unit}"

    zero = _pidnn_zero_start_circle()
    effort = (float(pid["gust"]["effort"]), float(nn["gust"]["effort"]))  # type: ignore[arg-type]
    more = f"{abs(100 * (effort[1] / effort[0] - 1)):.0f} % " \
           f"{'more' if effort[1] > effort[0] else 'less'} effort"
    detail = {
        "z-step": f"overshoot {_overshoot('z-step', 'pid')} -> {_overshoot('z-step', 'pid-nn')}"
                  f", settling {_settle(pid['z-step']['z.settling_2pct'])} -> "
                  f"{_settle(nn['z-step']['z.settling_2pct'])}",
        "yaw-step": f"yaw overshoot {_overshoot('yaw-step', 'pid')} -> "
                    f"{_overshoot('yaw-step', 'pid-nn')}",
        "position": f"x overshoot {_overshoot('position', 'pid')} -> "
                    f"{_overshoot('position', 'pid-nn')}, x settling "
                    f"{_settle(pid['position']['x.settling_2pct'])} -> "
                    f"{_settle(nn['position']['x.settling_2pct'])}, z overshoot "
                    f"{_overshoot('position', 'pid', 'z')} -> "
                    f"{_overshoot('position', 'pid-nn', 'z')}"
                    f", max error {both('position', 'max_position_error', ' m')}, "
                    f"chattering {both('position', 'chattering')}",
        "circle": f"from the zero start (`bumpless = false`) pid-nn's is {_g(zero)}, "
                  f"{zero / rms['circle'][0]:.2g} x the bumpless PID's",
        "gust": f"max error {both('gust', 'max_position_error', ' m')}, for {more} "
                f"({_g(effort[0])} -> {_g(effort[1])})",
        "mismatch": f"z step, plant 20 % heavier: z overshoot {_overshoot('mismatch', 'pid')} "
                    f"-> {_overshoot('mismatch', 'pid-nn')}",
    }
    lines = ["RMS position error (m), `quadlab compare` (the fixed cases of `quadlab compare`, "
             "ENU, ideal", "actuators, every PID starting bumpless; pid -> pid-nn in the last "
             "column):", "", "| case     | pid    | pid-nn | |", "|----------|--------|--------|-|"]
    for c in cases:
        lines.append(f"| {c:<8} | {_g(rms[c][0]):<6} | {_g(rms[c][1]):<6} | {verdict(c)}; "
                     f"{detail[c]} |")
    better = [c for c in cases if _better(*rms[c])]
    worse = [c for c in cases if _better(rms[c][1], rms[c][0])]
    same = [c for c in cases if c not in better and c not in worse]
    parts = [f"beats the PID on {_listed(better)}" if better else "beats the PID on no case",
             f"is worse on {_listed(worse)}" if worse else "",
             f"is the same (within 1 %) on {_listed(same)}" if same else ""]
    parts = [x for x in parts if x]
    text = (f"On the RMS position error pid-nn {', '.join(parts[:-1])} and {parts[-1]}; in the "
            f"gust case it uses {more} (`effort` of `quadlab compare`, the integral of the "
            f"squared rotor-speed deviation from hover).")
    x10, x40 = _pidnn_position_hold()
    lasting = abs(x40 - 1.0) > 0.02 and abs(x40 - x10) < 0.1 * abs(x10 - 1.0)
    text += (f" On the position step held longer, pid-nn's x is {_g(x10)} m at 10 s and "
             f"{_g(x40)} m at 40 s (the reference: 1 m): "
             + ("a lasting offset, not a slow settling." if lasting else
                "it goes on settling." if abs(x40 - 1.0) < abs(x10 - 1.0) else "it drifts."))
    return "\n".join(lines) + "\n\n" + textwrap.fill(text, width=95) + "\n"


def _listed(names: list[str]) -> str:
    if not names:
        return "no case"
    names = [f"the {n}" if n in ("circle", "gust", "mismatch") else n for n in names]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _pidnn_fair() -> str:
    """The pid, pid-retuned and pid-nn table of docs/pid-nn.md and its plain verdict."""
    rows, _ = _pidnn_run()
    names = ("pid", "pid-retuned", "pid-nn")
    cases = list(dict.fromkeys(c for c, _ in rows))

    def three(c: str, key: str, fmt: Callable[[object], str]) -> str:
        return " / ".join(fmt(rows[c, n].get(key, math.nan)) for n in names)

    lines = ["RMS position error (m), `quadlab compare --retune` (every PID starting bumpless; "
             "the last", "column gives pid / pid-retuned / pid-nn; \"undef.\": no final value "
             "within 5 % of the step at 10 s):", "",
             "| case     | pid    | pid-retuned | pid-nn | |",
             "|----------|--------|-------------|--------|-|"]
    for c in cases:
        r = [float(rows[c, n]["rms_position_error"]) for n in names]  # type: ignore[arg-type]
        if c in _PIDNN_AXIS:
            axis = _PIDNN_AXIS[c]
            what = (f"{axis} overshoot {three(c, f'{axis}.overshoot_pct', _pct)} %, "
                    f"settling 2 % {three(c, f'{axis}.settling_2pct', _secs)} s")
        else:
            what = f"max error {three(c, 'max_position_error', _g)} m"
        what += f"; effort {three(c, 'effort', _g)}"
        lines.append(f"| {c:<8} | {_g(r[0]):<6} | {_g(r[1]):<11} | {_g(r[2]):<6} | {what} |")
    rms = {c: (float(rows[c, "pid-retuned"]["rms_position_error"]),  # type: ignore[arg-type]
               float(rows[c, "pid-nn"]["rms_position_error"])) for c in cases}  # type: ignore[arg-type]
    wins = [c for c in cases if _better(*rms[c])]
    losses = [c for c in cases if _better(rms[c][1], rms[c][0])]
    ties = [c for c in cases if c not in wins and c not in losses]

    def pairs(cs: list[str]) -> str:
        return "; ".join(f"{c} {_g(rms[c][1])} against {_g(rms[c][0])}" for c in cs)

    verdict = ("Plainly: on the RMS position error **pid-nn beats the retuned PID on "
               f"{len(wins)} of the {len(cases)} cases**" + (f" ({pairs(wins)})" if wins else "")
               + (f", **loses on {_listed(losses)}** ({pairs(losses)})" if losses else "")
               + (f", and ties on {_listed(ties)} (within 1 %)" if ties else "") + ". On the "
               "issue's two cases, the gust and the mass mismatch, pid-nn "
               + _verdict_of(rms["gust"], "gust") + " and " + _verdict_of(rms["mismatch"],
                                                                         "mismatch") + ".")
    return "\n".join(lines) + "\n\n" + textwrap.fill(verdict, width=95) + "\n"


def _verdict_of(pair: tuple[float, float], case: str) -> str:
    retuned, nn = pair
    word = ("beats it" if _better(retuned, nn) else "loses to it" if _better(nn, retuned)
            else "ties with it")
    return f"{word} on the {case} ({_g(nn)} against {_g(retuned)})"


def _pidnn_montecarlo() -> str:
    """The Monte Carlo table of docs/pid-nn.md (examples/studies/pidnn_mc_*.toml) and the
    numbers of the paragraph after it.
    """
    import numpy as np

    from quadlab.studies.run import run_study
    from quadlab.studies.schema import load_study

    cols, n, seconds = {}, 0, []
    for name in ("pid", "nn"):
        study = load_study(ROOT / "examples" / "studies" / f"pidnn_mc_{name}.toml")
        t0 = time.perf_counter()
        res = run_study(study)
        seconds.append(time.perf_counter() - t0)
        cols[name] = res.columns()
        n = res.n
    duration = 10.0

    def col(name: str, key: str, where: object = None) -> object:
        v = np.asarray(cols[name][key], float)
        return v if where is None else v[where]

    def cell(v: object, over: bool = False) -> str:
        """Median [p95]; settling never reached as "> duration"; with ``over``, of the
        defined values only and how many they are.
        """
        v = np.asarray(v, float)
        if over:
            v = v[np.isfinite(v)]
            if not v.size:
                return "none defined"
        v = np.where(np.isnan(v), np.inf, v)
        with np.errstate(invalid="ignore"):  # inf - inf between two unsettled members
            out = [float(np.percentile(v, q)) for q in (50, 95)]
        text = [f"> {duration:g}" if not math.isfinite(x) else _g(x) for x in out]
        return f"{text[0]} [{text[1]}]" + (f" over {v.size}" if over else "")

    done = {k: int(np.sum(np.asarray(cols[k]["status"]) == "completed")) for k in cols}
    defined = {(k, ax): np.isfinite(col(k, f"{ax}.overshoot_pct")) for k in cols
               for ax in ("x", "z")}
    table = [("completed", f"{done['pid']} of {n}", f"{done['nn']} of {n}")]
    for axis in ("x", "z"):
        key = f"{axis}.overshoot_pct"
        table.append((f"{axis} overshoot %, where defined", cell(col("pid", key), True),
                      cell(col("nn", key), True)))
        same = defined["pid", axis]
        if 0 < same.sum() < n:
            table.append((f"{axis} overshoot %, the PID's {int(same.sum())}",
                          cell(col("pid", key, same), True),
                          cell(col("nn", key, same), True)))
        table.append((f"{axis} error at {duration:g} s, abs. (m)",
                      cell(np.abs(col("pid", f"{axis}.steady_state_error"))),
                      cell(np.abs(col("nn", f"{axis}.steady_state_error")))))
        table.append((f"{axis} settling 2 % (s)", cell(col("pid", f"{axis}.settling_time_2pct")),
                      cell(col("nn", f"{axis}.settling_time_2pct"))))
        table.append((f"{axis} ITAE", cell(col("pid", f"{axis}.itae")),
                      cell(col("nn", f"{axis}.itae"))))
    lines = ["| (median, [p95])       | pid                | pid-nn             |",
             "|-----------------------|--------------------|--------------------|"]
    lines += [f"| {a:<21} | {b:<18} | {c:<18} |" for a, b, c in table]
    pid_z = defined["pid", "z"]
    mass = col("pid", "m", pid_z)
    settled = {(k, ax): int(np.sum(np.isfinite(col(k, f"{ax}.settling_time_2pct"))))
               for k in cols for ax in ("x", "z")}
    itae = {(k, ax): float(np.median(col(k, f"{ax}.itae"))) for k in cols for ax in ("x", "z")}
    err = {(k, ax): float(np.median(np.abs(col(k, f"{ax}.steady_state_error")))) for k in cols
           for ax in ("x", "z")}
    text = (
        f"(y as x.) An overshoot needs a final value (the response within 5 % of the step at "
        f"{duration:g} s). {n - int(pid_z.sum()):,} of the PID's {n:,} flights end outside "
        f"that band in z (its slow integral leaves the plants far from the nominal mass off "
        f"the reference), so its z overshoot is defined for {int(pid_z.sum()):,} members only, "
        f"all with masses within {float(mass.min()):.3f}-{float(mass.max()):.3f} kg; pid-nn's "
        f"for {int(defined['nn', 'z'].sum()):,}. In z, {settled['nn', 'z']:,} of pid-nn's "
        f"members settle within 2 % in {duration:g} s (the PID's: {settled['pid', 'z']:,}), "
        f"its median z error (absolute) at {duration:g} s is {_g(err['nn', 'z'])} m (the PID's "
        f"{_g(err['pid', 'z'])} m) and its median z ITAE {itae['nn', 'z'] / itae['pid', 'z']:.2f}"
        f" x the PID's. In x, {settled['nn', 'x']:,} of pid-nn's members settle within 2 % in "
        f"{duration:g} s (the PID's: {settled['pid', 'x']:,}), its median x error (absolute) at "
        f"{duration:g} s is {_g(err['nn', 'x'])} m (the PID's {_g(err['pid', 'x'])} m) and its "
        f"median x ITAE {itae['nn', 'x'] / itae['pid', 'x']:.2f} x the PID's. {n:,} members "
        f"took {max(seconds):.0f} s per study here.")
    return "\n".join(lines) + "\n\n" + textwrap.fill(text, width=95) + "\n"


def _mask_study_seconds(text: str) -> str:
    return re.sub(r"took \d+\s+s per study", "took T s per study", text)


# --- install and first run: README.md -------------------------------------------------------

def _install() -> str:
    """``pip install .`` into a fresh virtual environment, then two ``quadlab simulate
    --no-figures``, timed (from a copy of the source: pip builds in the tree it is given).
    """
    import os
    import shutil
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory(prefix="quadlab-install-") as tmp:
        src = Path(tmp) / "quadlab-src"
        shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
            ".venv", ".git", "build", "__pycache__", "*.egg-info", "results"))
        venv = Path(tmp) / "venv"
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "QUADLAB_"))}
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        subprocess.run([str(venv / "bin" / "pip"), "install", "-q", str(src)], check=True,
                       env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        install = time.perf_counter() - t0
        runs = []
        for k in range(2):
            t0 = time.perf_counter()
            subprocess.run([str(venv / "bin" / "quadlab"), "simulate", "--no-figures", "--out",
                            str(Path(tmp) / f"run{k}")], check=True, env=env, cwd=tmp,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            runs.append(time.perf_counter() - t0)
    return textwrap.fill(
        f"Measured on this project's 2-core machine (`python scripts/docs_numbers.py install`, "
        f"{time.strftime('%Y-%m-%d')}, load average {load:.1f} at the start): `pip install .` "
        f"into a fresh virtual environment (its dependencies from pip's cache) took "
        f"{install:.0f} s, the first `quadlab simulate --no-figures` then {runs[0]:.1f} s and "
        f"the next {runs[1]:.1f} s.", width=95) + "\n"


def _mask_all(text: str) -> str:
    return _NUMBER.sub("T", text)


# --- the fuzzing run: docs/reliability.md ---------------------------------------------------

#: examples per property of the longer fuzzing run the page reports
FUZZ_EXAMPLES = 5000


def _fuzz_run(test_file: str, examples: int, events: str
              ) -> tuple[str, float, dict[str, tuple[int, dict[str, float]]]]:
    """``QUADLAB_FUZZ_EXAMPLES=EXAMPLES pytest TEST_FILE`` (hypothesis seed 0, this tree's
    ``src`` first): its output (with the test process's peak resident memory, kB, as
    ``maxrss N``), the seconds it took and per property the examples passing and the share
    (%) of each hypothesis event matching ``events``.
    """
    import os
    import subprocess

    env = {**os.environ, "QUADLAB_FUZZ_EXAMPLES": str(examples),
           "PYTHONPATH": os.pathsep.join([str(ROOT / "src"),
                                          *filter(None, [os.environ.get("PYTHONPATH")])])}
    # the test process reports its own peak resident memory (kB on Linux) as it ends
    measured = ("import resource, sys, pytest; code = pytest.main(sys.argv[1:]); "
                "print(f'maxrss {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}'); "
                "sys.exit(code)")
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-c", measured, test_file,
                          "-q", "-p", "no:cacheprovider", "--hypothesis-seed=0",
                          "--hypothesis-show-statistics"], cwd=ROOT, env=env,
                         capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if run.returncode != 0:
        raise RuntimeError(f"the fuzzing run failed:\n{run.stdout[-3000:]}")
    blocks = re.split(rf"\n{re.escape(test_file)}::(\w+):\n", run.stdout)[1:]
    stats = {}
    for name, body in zip(blocks[::2], blocks[1::2]):
        passing = sum(int(n) for n in re.findall(r"- (\d+) passing", body))
        shares = {what: float(p) for p, what in
                  re.findall(rf"\* ([\d.]+)%, ({events})", body)}
        stats[name] = (passing, shares)
    return run.stdout, seconds, stats


def _reliability_fuzz() -> str:
    """``QUADLAB_FUZZ_EXAMPLES=5000 pytest tests/test_reliability_fuzz.py`` (hypothesis seed
    0): the examples of each property, what the loaders made of them (hypothesis's events),
    the time and the test process's peak memory.
    """
    stdout, seconds, stats = _fuzz_run("tests/test_reliability_fuzz.py", FUZZ_EXAMPLES,
                                       r"loaded|refused: \w+")
    minutes = seconds / 60.0
    peak_mb = int(re.findall(r"maxrss (\d+)", stdout)[-1]) / 1024.0
    passed = re.search(r"(\d+) passed", stdout)
    binary = stats.get("test_binary_files", (0, {}))[0]
    files = sum(n for n, _ in stats.values())
    refused = [max(p for w, p in ev.items() if w.startswith("refused")) for _, ev in
               stats.values() if any(w.startswith("refused") for w in ev)]
    loaded = [ev.get("loaded", 0.0) for _, ev in stats.values()]
    errors = sorted({w.removeprefix("refused: ") for _, ev in stats.values() for w in ev
                     if w.startswith("refused")})
    return textwrap.fill(
        f"last run (`python scripts/docs_numbers.py reliability-fuzz`, "
        f"{time.strftime('%Y-%m-%d')}, hypothesis seed 0): {FUZZ_EXAMPLES:,} examples for each "
        f"of the {len(stats)} properties ({files:,} generated files; {files + 3 * binary:,} "
        f"loader calls, as each binary blob goes through all four loaders), all "
        f"{passed.group(1) if passed else '?'} tests passing in {minutes:.0f} minutes: "
        f"{min(refused):.0f} to {max(refused):.0f} % of the files were refused with the "
        f"loader's own error ({', '.join(errors)}), {min(loaded):.2g} to {max(loaded):.2g} % "
        f"loaded, none raised anything else. The test process peaked at {peak_mb:.0f} MB "
        f"resident: no load allocates more than a small file's worth.", width=95) + "\n"


#: examples per property of the longer run of the other surfaces' fuzzers
SURFACE_EXAMPLES = 400


def _fuzz_surfaces() -> str:
    """``QUADLAB_FUZZ_EXAMPLES=400 pytest tests/test_fuzz_surfaces.py`` (hypothesis seed 0):
    the tests passing, the time, the share of hostile motor logs refused with quadlab's error
    and of mutated Dash bodies answered 400.
    """
    stdout, seconds, stats = _fuzz_run("tests/test_fuzz_surfaces.py", SURFACE_EXAMPLES,
                                       r"refused: \w+|taken|HTTP \d+|flown")
    passed = re.search(r"(\d+) passed", stdout)
    logs = stats.get("test_hostile_motor_logs", (0, {}))[1]
    dash = stats.get("test_hostile_dash_bodies", (0, {}))[1]
    refused = max(((p, w) for w, p in logs.items() if w.startswith("refused")),
                  default=(0.0, "refused: none"))
    return textwrap.fill(
        f"Last longer run (`python scripts/docs_numbers.py fuzz-surfaces`, "
        f"{time.strftime('%Y-%m-%d')}, hypothesis seed 0): {SURFACE_EXAMPLES} examples each, "
        f"all {passed.group(1) if passed else '?'} tests passing in {seconds:.0f} s "
        f"({refused[0]:.0f} % of the hostile motor logs refused with an "
        f"`{refused[1].removeprefix('refused: ')}`; {dash.get('HTTP 400', 0.0):.0f} % of the "
        f"mutated Dash bodies answered 400).", width=95) + "\n"


# --- benchmarks: docs/batch.md, docs/tuning.md, docs/envs.md -------------------------------

def _benchmark(name: str, script: str, *args: str, env: dict[str, str] | None = None) -> str:
    """``python benchmarks/SCRIPT ARGS`` run as a user runs it (this tree's ``src`` first on
    the path), its output verbatim under a line saying where, when and at what load.
    """
    import os
    import subprocess

    environ = {**os.environ, **(env or {})}
    environ["PYTHONPATH"] = os.pathsep.join(
        [str(ROOT / "src"), *filter(None, [os.environ.get("PYTHONPATH")])])
    load = os.getloadavg()[0]
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args],
                         cwd=ROOT, env=environ, capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"benchmarks/{script} exited {run.returncode}:\n{run.stderr[-2000:]}")
    command = " ".join(["python", f"benchmarks/{script}", *args])
    prefix = " ".join(f"{k}={v}" for k, v in (env or {}).items())
    return (textwrap.fill(
        f"`{(prefix + ' ' if prefix else '') + command}` on this project's 2-core machine "
        f"(`python scripts/docs_numbers.py {name}`, {time.strftime('%Y-%m-%d')}, load average "
        f"{load:.1f} at the start, other jobs sharing it):", width=95)
        + "\n\n```text\n" + "\n".join(ln.rstrip() for ln in run.stdout.rstrip().splitlines())
        + "\n```\n")


def _masker(*patterns: str) -> Callable[[str], str]:
    """A mask of the numbers inside each match of ``patterns`` (the timings), and of the
    heading line's date and load average; the spaces around them (a column's padding, the
    heading's wrapping) count as one.
    """
    timing = re.compile("|".join([r"\d{4}-\d\d-\d\d", r"load average(?: now)? [\d.]+",
                                  *patterns]), re.M)
    def masked(m: re.Match[str]) -> str:  # a timing's verdict (NOT met, OVER) with it
        return _NUMBER.sub("T", m.group(0)).replace("NOT met", "met").replace(": OVER",
                                                                                ": within")

    return lambda text: re.sub(r"\s+", " ", timing.sub(masked, text))


#: timings of bench_engine's table (quadlab, C, their ratio, both rates) and of its start
_ENGINE_TIMES = (r"^  (?:single flight|batch N).*$", r"cold \(.*$", r"ms each")
#: bench_controllers: each row's time and its ratio to the PID's (not the members completed)
_CONTROLLER_TIMES = (r"^  [a-z0-9-]+ +[\d.]+ +[\d.]+(?= +\d+/)",)
#: bench_tune and bench_tune_robust: the seconds a tune took, ms each, speed-ups and time
#: ratios (not the responses' settling times)
_TUNE_TIMES = (r"in [\d.]+ s\b", r"[\d.]+ ms each", r"speed-up [\d.]+x", r"\(runs: [^)]*\)",
               r"ratio robust / previous: [\d.]+", r"took [\d.]+ s",
               r"target <= [\d.]+ s: (?:NOT )?met")
#: bench_envs: every rate and ratio
_ENVS_TIMES = (r"[\d.]+(?:e[-+]\d+)? (?:env-steps|periods)/s", r"= [\d.]+x")

#: bench_estimation: the flights' milliseconds, the ratios and the batch rates
_ESTIMATION_TIMES = (r"[\d.]+ ms", r"ratio [\d.]+", r"[\d.]+ M vehicle-steps/s",
                     r"truth/ekf [\d.]+")


# --- typed numbers made generated: reproduction, tuning, controllers, identification -------

@functools.cache
def _thesis_flights(overrides: tuple[tuple[str, str], ...] = (),
                    scenario: str = "thesis") -> dict[str, object]:
    """The flights of a scenario (the thesis's by default), each with its peak commands,
    as ``quadlab simulate`` flies them: ``overrides`` as ``--set``-style (table, TOML value).
    """
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib

    from quadlab import load_scenarios
    from quadlab.simulation.single import simulate

    over: dict[str, dict[str, object]] = {}
    for table, value in overrides:
        over.setdefault(table, {}).update(tomllib.loads(value))
    path = ROOT / "examples" / scenario if scenario.endswith(".toml") else scenario
    return {sc.name: simulate(sc) for sc in load_scenarios(path, over or None)}


def _reproduction_notes() -> str:
    """Items 3 to 5 of docs/reproduction.md's "Why the numbers differ": the derivative kick,
    the derivative on the measurement, the rotor limits and the position flight.
    """
    import numpy as np

    ideal = _thesis_flights()
    rotors = _thesis_flights((("actuators", 'model = "rotors"'),))
    dom = _thesis_flights(scenario="derivative_on_measurement.toml")
    z = ideal["z-step"]
    peaks = {name: z.peak_commands()[name] for name in ("U1", "U2", "U4")}
    roll_peak = ideal["roll-step"].peak_commands()["U2"]["peak_abs"]
    yaw_peak = ideal["yaw-step"].peak_commands()["U4"]["peak_abs"]
    m = {name: res.metrics() for name, res in rotors.items()}
    mz, myaw = m["z-step"]["z"], m["yaw-step"]["yaw"]
    pos = ideal["position"]
    xy_min = float(np.min(pos.x[:, [0, 2]]))
    x_min_rotors = float(np.min(rotors["position"].x[:, 0]))
    dom_z = dom["z-step-dom"].metrics()["z"].overshoot_pct
    dom_roll = dom["roll-step-dom"].metrics()["roll"].overshoot_pct
    w_max = rotors["z-step"].vehicle.w_max
    return (
        "3. **The overshoot comes from the derivative acting on the error.** The set-point "
        "step passes\n   through D (a \"derivative kick\": U1 peaks at "
        f"{z.peak_commands()['U1']['peak_abs']:.0f} N against the "
        f"{peaks['U1']['rotor_max']:.1f} N the rotors can give;\n"
        f"   U2 at {roll_peak:.1f} N, U4 at {yaw_peak:.1f} N m against "
        f"{peaks['U4']['rotor_max']:.2f} N m). With the derivative on the measurement\n"
        "   (`examples/derivative_on_measurement.toml`, setpoint weight c = 0) the z overshoot "
        f"falls to\n   {dom_z:.1f} % and the roll overshoot to {dom_roll:.1f} % (errata 15).\n"
        "4. **Real rotors change the picture.** `quadlab simulate --rotor-limits` sends U "
        f"through the\n   mixer with w_max = {w_max:g} rad/s (a quadlab assumption; Table 4.1 "
        "gives no limit): the z kick is\n   clipped, the z overshoot falls to "
        f"{mz.overshoot_pct:.1f} % and its rise time grows to {mz.rise_time:.2f} s; the yaw "
        f"loop,\n   limited to {peaks['U4']['rotor_max']:.2f} N m, barely overshoots "
        f"({myaw.overshoot_pct:.1f} %) and settles in {myaw.settling_time_2pct:.2f} s.\n"
        "5. **The position flight (not in the thesis) first moves away from the target.** "
        "With ideal\n   actuators the z loop's kick is followed by a negative total thrust "
        f"(U1 down to {float(np.min(pos.u_cmd[:, 0])):.1f} N) while\n   the vehicle is "
        f"already pitched towards (1, 1): x and y go to {xy_min:.2f} m before turning back. "
        "With\n   `--rotor-limits` thrust cannot be negative and the path is monotone "
        f"(min x = {round(x_min_rotors, 3) + 0.0:g}).\n")


def _previous_tune_margin() -> str:
    """The roll delay margin of the ``--nominal`` tune (the previous default) on its own loop
    model, and what the standard uncertainty set (its robustness file) makes of its gains.
    """
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib

    from quadlab.tuning.frequency import scenario_loops

    nominal, _, table = _cli_tune("--nominal")
    (roll,) = scenario_loops(nominal, ("roll",))
    dm, h = roll["delay_margin_s"], roll["_gains"].h
    rows = [r for r in tomllib.loads(table)["case"]
            if r["name"].startswith(("motor lag", "delay"))]
    failed = [lp for lp in dict.fromkeys(r["loop"] for r in rows)
              if all(not r["ok"] for r in rows if r["loop"] == lp)]
    lags = sorted({r["name"] for r in rows if r["name"].startswith("motor lag")},
                  key=lambda c: float(c.split()[2]))
    lost = [c for c in lags if all(r["status"] != "completed" for r in rows
                                   if r["name"] == c and r["loop"] in ("roll", "pitch"))]
    names = ", ".join(failed[:-1]) + (" and " if len(failed) > 1 else "") + failed[-1]
    return textwrap.fill(
        f"The previous default tune (Ms <= 2 on the loop without motor lag) had a roll delay "
        f"margin of {1e3 * dm:.1f} ms, {dm / h:.2g} control periods; flown on the nonlinear "
        f"plant through the rotor layer (`quadlab.tuning.uncertainty.robustness_table`; the "
        f"first table of the benchmark at the end of this section), its {names} loops fail "
        f"every motor-lag and delay case"
        + (f", roll and pitch losing control from {lost[0].removeprefix('motor lag ')} of "
           f"motor lag on." if lost else "."), width=95) + "\n"



def _se3_rates() -> str:
    """SE(3) through the rate loop on the compare circle, ENU and NED: its RMS error against
    the torque law's, "rotors" against "inputs", and the Python rate loop's cost.
    """
    import numpy as np

    from quadlab.controllers import GeometricController
    from quadlab.simulation.single import simulate_loop
    from quadlab.simulation.trajectory import tracking_metrics
    from quadlab.studies.compare import default_cases
    from quadlab.vehicle import Vehicle

    v = Vehicle.preset("benigno2015")
    rms, apart, seconds = {}, 0.0, {}
    for frame in ("ENU", "NED"):
        (case,) = [c for c in default_cases(v, frame) if c.name == "circle"]
        flown = {}
        for output, hz in (("inputs", None), ("rates", None), ("rates", 100), ("rotors", None)):
            ctrl = GeometricController(case.model, frame, trajectory=case.trajectory,
                                       output=output,
                                       rate_loop=None if hz is None else {"rate_hz": hz})
            t0 = time.perf_counter()
            res = simulate_loop(case.vehicle, ctrl, case.references, frame=frame,
                                config=case.config, x0=case.x0)
            seconds[frame, output, hz] = time.perf_counter() - t0
            if not res.ok:
                raise RuntimeError(f"SE(3) {output} on the circle ({frame}): {res.message}")
            flown[output] = res
            rms[frame, output, hz] = tracking_metrics(
                res.t, res.x[:, [0, 2, 4]], res.x[:, 10], case.trajectory,
                skip=5.0)["rms_position_error"]
        apart = max(apart, float(np.max(np.abs(flown["rotors"].x - flown["inputs"].x))))
    cfg = case.config
    rates = max(v for (_, out, _), v in rms.items() if out == "rates")
    torque = max(v for (_, out, _), v in rms.items() if out == "inputs")
    # the NED flights ran after the ENU ones had compiled everything: their times
    fast, slow = seconds["NED", "rates", 100], seconds["NED", "rates", None]
    per_step = (slow - fast) / (cfg.duration * cfg.physics_hz) * 1e6
    return textwrap.fill(
        f"On the compare circle (r = 1 m, 10 s per lap, {cfg.duration:g} s) SE(3) in rates "
        f"mode tracks within {1e3 * rates:.1f} mm RMS in ENU and NED (the rate loop at "
        f"{cfg.physics_hz / 1e3:g} kHz or at 100 Hz), against {1e3 * torque:.1f} mm with its "
        f"torque law; `\"rotors\"` flies the same path as `\"inputs\"` to "
        + ("1e-9 m" if apart < 1e-9 else f"{apart:.1e} m")
        + f". Cost: the {cfg.duration:g} s circle takes {slow:.1f} s with the rate loop at "
        f"{cfg.physics_hz / 1e3:g} kHz against {fast:.1f} s at the control rate (about "
        f"{per_step:.0f} us per physics step of Python; `python scripts/docs_numbers.py "
        f"se3-rates` on this project's 2-core machine).", width=95) + "\n"


def _mpc_cost() -> str:
    """The median and p95 solve time of the MPC on the 3 m step of its checks."""
    import numpy as np

    from quadlab.controllers import MPCController
    from quadlab.simulation import ReferenceSchedule, SimConfig
    from quadlab.simulation.single import simulate_loop
    from quadlab.vehicle import Vehicle

    v = Vehicle.preset("benigno2015")
    refs = ReferenceSchedule(steps={"x": [(0.0, 3.0)], "z": [(0.0, 1.0)]})
    mpc = MPCController(v, tilt_max=0.3)
    simulate_loop(v, mpc, refs, config=SimConfig(duration=1.0))  # compiled, solver built
    mpc = MPCController(v, tilt_max=0.3)
    res = simulate_loop(v, mpc, refs, config=SimConfig(duration=8.0))
    times = 1e3 * np.asarray(mpc.solve_times)
    return textwrap.fill(
        f"On the 3 m step of the checks ({res.t[-1]:g} s, {times.size} solves, "
        f"{mpc.fallbacks} fallbacks) the median solve took {np.median(times):.2f} ms "
        f"(`python scripts/docs_numbers.py mpc-cost` on this project's 2-core machine).",
        width=95) + "\n"


def _identified_flight() -> str:
    """docs/identification.md's table: the thesis steps through the rotors with the motors
    identified from examples/motor_log.csv, ideal motors against the identified lag.
    """
    from quadlab import Vehicle, load_scenarios, simulate
    from quadlab.identify import identify_motor, read_motor_log

    fit = identify_motor(read_motor_log(ROOT / "examples" / "motor_log.csv"))
    vehicle = Vehicle.preset("benigno2015").replace(**fit.vehicle_fields())
    steps = load_scenarios("thesis", {"actuators": {"model": "rotors"}}, vehicle=vehicle)[:4]
    cells = {}
    for sc in steps:
        loop = sc.name.removesuffix("-step")
        row = []
        for tau in (0.0, vehicle.motor_tau):
            m = simulate(replace(sc, vehicle=vehicle.replace(motor_tau=tau))).metrics()[loop]
            row.append(f"{m.overshoot_pct:.1f} %, {m.settling_time_2pct:.2f} s")
        cells[sc.name] = row
    if cells.get("roll-step") == cells.get("pitch-step"):
        cells = {("roll-step, pitch-step" if n == "roll-step" else n): c
                 for n, c in cells.items() if n != "pitch-step"}
    lines = ["| experiment | ideal motors: overshoot, settling | identified lag "
             f"({1e3 * vehicle.motor_tau:.0f} ms): overshoot, settling |", "|---|---|---|"]
    lines += [f"| {n} | {a} | {b} |" for n, (a, b) in cells.items()]
    return "\n".join(lines) + "\n"


def _montecarlo_mass_inertia() -> str:
    """``quadlab montecarlo examples/studies/mass_inertia_mc.toml --no-figures`` as a user runs
    it: the z lines of its summary, the time it took and the share not settled.
    """
    import contextlib
    import io
    import tempfile

    from quadlab.cli import main

    study = "examples/studies/mass_inertia_mc.toml"
    out = io.StringIO()
    with tempfile.TemporaryDirectory(prefix="quadlab-docs-") as tmp:
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
            code = main(["montecarlo", str(ROOT / study), "--no-figures", "--out",
                         str(Path(tmp) / "mc")])
        seconds = time.perf_counter() - t0
    if code != 0:
        raise RuntimeError(f"quadlab montecarlo {study} exited {code}")
    lines = [ln.rstrip() for ln in out.getvalue().splitlines()
             if re.match(r"  z +(overshoot_pct|settling_time_2pct) ", ln)]
    counts = re.search(r"(\d+) of (\d+) not settled", lines[-1])
    if len(lines) != 2 or counts is None:
        raise RuntimeError(f"quadlab montecarlo {study}: no z summary in\n{out.getvalue()}")
    unsettled, members = int(counts.group(1)), int(counts.group(2))
    return (textwrap.fill(f"The shipped mass/inertia study (`quadlab montecarlo {study}`, "
                          f"{members:,} members, {seconds:.0f} s here; `python "
                          f"scripts/docs_numbers.py montecarlo-mass-inertia`):", width=95)
            + "\n\n```\n" + "\n".join(lines) + "\n```\n\n"
            + textwrap.fill(
                "(the controller's hover feed-forward keeps the nominal mass, and its slow "
                "integral removes the mismatch's offset only after the 10 s of the run: "
                f"{100 * unsettled / members:.0f} % of the members are not within 2 % at the "
                "end; it used to print the median of the settled members alone).", width=95)
            + "\n")


def _ultimate_points() -> str:
    """docs/tuning.md's ultimate points of the outer loops (analytic, simulated on the
    nonlinear model, relay) and what the classic Ziegler-Nichols rule makes of them.
    """
    from quadlab import load_scenarios
    from quadlab.controllers import thesis_gains
    from quadlab.simulation.single import simulate
    from quadlab.tuning.frequency import scenario_loops
    from quadlab.tuning.loops import zn_tune
    from quadlab.vehicle import Vehicle

    v = Vehicle.preset("benigno2015")
    base = thesis_gains("ENU")
    rows, found = [], {}
    for loop in ("z", "roll", "yaw"):
        found[loop] = {m: zn_tune(v, loop, base, method=m)
                       for m in ("analytic", "simulation", "relay")}
        a, sim, relay = (found[loop][m] for m in ("analytic", "simulation", "relay"))
        rows.append(f"| {'roll, pitch' if loop == 'roll' else loop} | {a.kv:#.3g} | "
                    f"{a.point.ku:#.5g} | {sim.point.ku:#.5g} | {relay.point.ku:.4g} | "
                    f"{a.point.pu:.4f} s | {sim.point.pu:.4f} s | {relay.point.pu:.3f} s |")
    ku_low = [1 - r["relay"].point.ku / r["analytic"].point.ku for r in found.values()]
    pu_long = [r["relay"].point.pu / r["analytic"].point.pu - 1 for r in found.values()]
    samples = {round(r["relay"].point.pu / base.h) for r in found.values()}
    thesis = {sc.name: sc for sc in load_scenarios("thesis")}
    flown = {}
    for loop in ("z", "roll", "yaw"):
        g = found[loop]["analytic"].gains
        sc = replace(thesis[f"{loop}-step"],
                     controller=thesis[f"{loop}-step"].controller.replace(**{loop: g}))
        m = simulate(sc).metrics()[loop]
        (margin,) = scenario_loops(sc, (loop,))
        flown[loop] = (g, m.overshoot_pct, m.settling_time_2pct, margin["phase_margin_deg"])
    same = len({(f"{o:.0f}", f"{t:.2f}", f"{pm:.0f}") for _, o, t, pm in flown.values()}) == 1
    gz, gr, gy = (flown[lp][0] for lp in ("z", "roll", "yaw"))
    _, over, settle, pm = flown["roll"]
    dynamics = (f"Every loop then has the same normalised dynamics: {over:.0f} % overshoot, "
                f"2 % settling in {settle:.2f} s, phase margin {pm:.0f} degrees" if same else
                "The loops then overshoot " + ", ".join(
                    f"{lp} {o:.0f} % (2 % settling {t:.2f} s, phase margin {p_:.0f} degrees)"
                    for lp, (_, o, t, p_) in flown.items()))
    return (
        "| loop | kv | Ku analytic | Ku simulation (nonlinear model) | Ku relay | Pu analytic "
        "| Pu simulation | Pu relay |\n|---|---|---|---|---|---|---|---|\n" + "\n".join(rows)
        + "\n\n" + textwrap.fill(
            "The analytic and simulated values agree to the bisection tolerance (1e-3): a "
            "single-axis motion about hover is exactly the linear model. The relay experiment "
            "(Åström-Hägglund, `Ku = 4 d / (π a)`) is a describing-function estimate: here it "
            f"reads Ku about {100 * min(ku_low):.0f}"
            + (f"-{100 * max(ku_low):.0f}" if f"{100 * min(ku_low):.0f}" !=
               f"{100 * max(ku_low):.0f}" else "")
            + f" % low and Pu {100 * max(pu_long):.0f} % long, because the limit cycle of a "
            "sampled loop locks to a whole number of samples ("
            + ", ".join(str(n) for n in sorted(samples)) + " here). On a continuous "
            "third-order lag `K/(τ s + 1)^3` the same code is within a few percent of the "
            "exact `Ku = 8/K`, `Pu = 2 π τ / √3` (tests).", width=95) + "\n\n"
        + textwrap.fill(
            "The Ziegler-Nichols classic rule on those points (`quadlab tune --method "
            f"zn-classic`) gives, for roll, `Kp = {gr.kp:.3g}, Ki = {gr.ki:.3g}, Kd = "
            f"{gr.kd:.3g}, c = {gr.c:.2g}` (z: {gz.kp:.4g}, {gz.ki:.5g}, {gz.kd:.3g}; yaw: "
            f"{gy.kp:.3g}, {gy.ki:.3g}, {gy.kd:.3g}). {dynamics}: the quarter-decay response "
            "Ziegler and Nichols aimed at, far more aggressive than the thesis's hand-adjusted "
            "gains.", width=95) + "\n")


def _se3_upset() -> str:
    """SE(3) in rates mode from examples/upset_recovery_se3.toml (pitch 90 deg, a 25 rad/s
    roll spin), ENU and NED: when it is first level within 5 deg, how far it tilts again and
    how far from its set-point it ends.
    """
    import numpy as np

    from quadlab import load_scenarios
    from quadlab.simulation.single import simulate

    path = ROOT / "examples" / "upset_recovery_se3.toml"
    first, again, off, ends = [], [], [], set()
    for frame in ("ENU", "NED"):
        (sc,) = load_scenarios(path, {"frame": frame,
                                      "controller": {"options": {"output": "rates"}}})
        res = simulate(sc)
        if not res.ok:
            raise RuntimeError(f"the upset in rates mode ({frame}): {res.message}")
        tilt = np.degrees(np.arccos(np.clip(np.cos(res.x[:, 6]) * np.cos(res.x[:, 8]), -1, 1)))
        k = int(np.argmax(tilt < 5.0))
        first.append(float(res.t[k]))
        again.append(float(np.max(tilt[k:])))
        off.append(float(np.linalg.norm(res.x[-1, [0, 2, 4]] - res.x[0, [0, 2, 4]])))
        ends.add(float(res.t[-1]))
    return textwrap.fill(
        f"In rates mode it also recovers the upset of [outcomes.md](outcomes.md) "
        f"(`examples/upset_recovery_se3.toml` with `output = \"rates\"`: pitch 90 deg with a "
        f"25 rad/s roll spin), in ENU and NED: first within 5 deg of level at "
        f"{max(first):.2f} s (then tilting again by up to {max(again):.0f} deg), "
        f"{1e3 * max(off):.1f} mm from its start point at the end of the {max(ends):g} s run.",
        width=95) + "\n"


def _bumpless() -> str:
    """The zero start against the bumpless one, with the ``--nominal`` tune's z loop: a
    vehicle hovering at 1 m with its reference there (ideal actuators).
    """
    import numpy as np

    from quadlab.controllers import thesis_gains
    from quadlab.controllers.cascade import LOOPS
    from quadlab.simulation import ReferenceSchedule, SimConfig
    from quadlab.simulation.single import simulate_loop
    from quadlab.vehicle import Vehicle

    v = Vehicle.preset("benigno2015")
    nominal, _, _ = _cli_tune("--nominal")
    z = nominal.controller.z
    gains = thesis_gains("ENU").replace(loops=LOOPS, z=z)
    x0 = np.zeros(12)
    x0[4] = 1.0
    refs = ReferenceSchedule(initial=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    flown = {on: simulate_loop(v, gains.replace(bumpless=on), refs, x0=x0,
                               config=SimConfig(duration=4.0)) for on in (True, False)}
    zero, start = flown[False], flown[True]
    drop = 1.0 - float(np.min(zero.x[:, 4]))
    dev = float(np.max(np.linalg.norm(start.x[:, [0, 2, 4]] - [0.0, 0.0, 1.0], axis=1)))
    return textwrap.fill(
        f"The zero start kicks whenever `b` or `c` is below 1: with the `--nominal` tune's z "
        f"loop (`b = {z.b:.2g}, c = {z.c:.2g}`) a vehicle hovering at 1 m with its reference "
        f"at 1 m commands U1 = {zero.u_cmd[0, 0]:.1f} N at t = 0 and drops {drop:.2f} m "
        f"(ideal actuators); bumpless, it commands U1 = m g "
        f"({start.u_cmd[0, 0]:.2f} N) and stays "
        + ("where it is (to 1e-9 m)." if dev < 1e-9 else f"within {1e3 * dev:.2g} mm."),
        width=95) + "\n"


def _yaw_delay_margin() -> str:
    """The Table 5.1 yaw loop's margins (tests/test_batch.py flies it with one and two samples
    of control delay) and what those delays do to it.
    """
    import math

    from quadlab.controllers import thesis_gains
    from quadlab.simulation import Disturbances, ReferenceSchedule, SimConfig
    from quadlab.simulation.single import simulate_loop
    from quadlab.tuning import loop_margins
    from quadlab.vehicle import Vehicle

    v = Vehicle.preset("benigno2015")
    g = thesis_gains("ENU")
    rep = loop_margins(v, "yaw", g.yaw)
    dm = math.radians(rep["phase_margin_deg"]) / rep["gain_crossover_rad_s"]
    refs = ReferenceSchedule(steps={"psi": [(0.0, 0.1)]})
    ok = [simulate_loop(v, g, refs, config=SimConfig(duration=10.0),
                        disturbances=Disturbances(control_delay=n)).ok for n in (1, 2)]
    verdict = {(True, False): "stays stable with a one-sample delay and loses stability with "
               "two", (True, True): "stays stable with one and with two samples of delay",
               (False, False): "loses stability with one sample of delay already",
               (False, True): "loses stability with one sample of delay, not with two"}
    return textwrap.fill(
        f"The yaw loop of Table 5.1 (phase margin {rep['phase_margin_deg']:.1f}° at "
        f"{rep['gain_crossover_rad_s']:.1f} rad/s, a delay margin of {1e3 * dm:.0f} ms, "
        f"{dm / g.yaw.h:.1f} samples) {verdict[ok[0], ok[1]]}.", width=95) + "\n"


def _identified_margins() -> str:
    """The Table 5.1 roll loop's phase margin without motor lag and with the identified lag
    and 20 ms, on the loop model the tuner uses.
    """
    from quadlab.controllers import thesis_gains
    from quadlab.identify import identify_motor, read_motor_log
    from quadlab.simulation import SimConfig
    from quadlab.tuning.frequency import loop_model, margins
    from quadlab.vehicle import Vehicle

    fit = identify_motor(read_motor_log(ROOT / "examples" / "motor_log.csv"))
    vehicle = Vehicle.preset("benigno2015").replace(**fit.vehicle_fields())
    g = thesis_gains("ENU").roll
    pm = {tau: margins(g, loop_model(vehicle, "roll", "ENU", g.h, SimConfig(
        actuators="rotors", motor_tau=tau))).phase_margin_deg
        for tau in (0.0, 0.02, vehicle.motor_tau)}
    return textwrap.fill(
        f"A {1e3 * vehicle.motor_tau:.0f} ms motor lag, small next to the loops' settling "
        f"times, nearly destabilises the Table 5.1 roll and pitch loops (their derivative acts "
        f"on the error, and the lag eats their phase margin: {pm[0.0]:.0f}° without it, "
        f"{pm[0.02]:.0f}° with 20 ms, {pm[vehicle.motor_tau]:.0f}° with "
        f"{1e3 * vehicle.motor_tau:.0f} ms; `quadlab tune` reports it), which the thesis's "
        f"ideal actuators could not show.", width=95) + "\n"


def _reproduction_signs() -> str:
    """Item 1 of docs/reproduction.md's "Why the numbers differ": the thesis step with the
    printed z gains (-20, 0.75, -8) in ENU and NED.
    """
    import numpy as np

    from quadlab.controllers import thesis_gains
    from quadlab.simulation import ReferenceSchedule, SimConfig
    from quadlab.simulation.single import simulate_loop
    from quadlab.tuning import loop_margins
    from quadlab.vehicle import Vehicle

    v = Vehicle.preset("benigno2015")
    flown, pole = {}, 0.0
    for frame, up in (("ENU", 1.0), ("NED", -1.0)):
        g = thesis_gains(frame)
        printed = g.z.with_gains(-20.0, 0.75, -8.0)
        if frame == "NED":
            pole = max(p[0] for p in loop_margins(v, "z", printed, frame)["poles_s"])
        res = simulate_loop(v, g.replace(z=printed), ReferenceSchedule(steps={"z": [(0.0, up)]}),
                            frame=frame, config=SimConfig(duration=600.0))
        flown[frame] = (res, np.abs(res.x[:, 4] - up))
    enu, _ = flown["ENU"]
    ned, err = flown["NED"]
    late = ned.t > 5.0
    if enu.ok or not np.any(err[late] > 0.02):
        raise RuntimeError("the printed z gains: ENU should fail and NED drift; "
                           f"{enu.status.value}, {ned.status.value}")
    at10 = float(err[np.searchsorted(ned.t, 10.0)])
    leaves = float(ned.t[late][np.argmax(err[late] > 0.02)])
    return (
        "1. **The z overshoot agrees (the table's first row)**, but only with the corrected z "
        "signs. With\n" + textwrap.indent(textwrap.fill(
            f"the printed signs the loop is unstable: in ENU it is {enu.status.value} after "
            f"{enu.t[-1]:.2f} s; in NED its unstable pole (+{pole:.3f} 1/s) is almost cancelled "
            f"by a zero, so a 10 s run looks fine ({at10:.1g} m off at 10 s) and the drift "
            f"leaves the 2 % band only after {leaves / 60:.1f} minutes (errata 12). `quadlab` "
            "warns when a scenario's gains make a hover-linearised loop unstable (Routh test), "
            "and stops a diverging run with a status and a message.", width=92), "   ") + "\n")


def _cli_output(*args: str) -> str:
    """What ``quadlab ARGS --out FILE`` prints on stdout, run in a temporary folder."""
    import contextlib
    import io
    import tempfile

    from quadlab.cli import main

    out = io.StringIO()
    with tempfile.TemporaryDirectory(prefix="quadlab-docs-") as tmp:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
            code = main([*args, "--out", str(Path(tmp) / "identified.toml")])
    if code != 0:
        raise RuntimeError(f"quadlab {' '.join(args)} exited {code}")
    return out.getvalue()


def _estimates(text: str, fields: tuple[str, ...]) -> list[str]:
    """The lines of ``quadlab identify`` output from the first estimate (``fields``) to the
    validation's last line (indented under it).
    """
    lines = text.splitlines()
    first = next(k for k, ln in enumerate(lines) if ln.split()[:1] == [fields[0]])
    kept = []
    for ln in lines[first:]:
        word = ln.split()[0] if ln.strip() else ""
        if not (word in fields or word == "validation" or ln.startswith("    ")):
            break
        kept.append(ln.rstrip())
    return kept


def _identify_motor() -> str:
    """``quadlab identify motor examples/motor_log.csv --vehicle benigno2015``: its estimates."""
    text = _cli_output("identify", "motor", str(ROOT / "examples" / "motor_log.csv"),
                       "--vehicle", "benigno2015")
    lines = _estimates(text, ("b", "d", "motor_tau", "w_min", "w_max"))
    return "```\n" + "\n".join(lines) + "\n```\n"


def _identify_vehicle() -> str:
    """``quadlab identify vehicle examples/vehicle_log.csv --vehicle benigno2015``: its
    estimates and validation, and their errors against the log's truth
    (``examples/make_vehicle_log.py``'s ``truth_vehicle``).
    """
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_vehicle_log",
                                                  ROOT / "examples" / "make_vehicle_log.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    truth = module.truth_vehicle()
    text = _cli_output("identify", "vehicle", str(ROOT / "examples" / "vehicle_log.csv"),
                       "--vehicle", "benigno2015")
    lines = _estimates(text, ("b", "Ixx", "Iyy", "d_over_Izz", "d", "motor_tau"))
    found = {}
    for ln in lines:
        m = re.match(r"  (\w+) +([-\d.e+]+) .*\(SE ([-\d.e+]+),", ln)
        if m:
            found[m.group(1)] = (float(m.group(2)), float(m.group(3)))
    err = {k: abs(found[k][0] / getattr(truth, k) - 1.0) for k in ("b", "Ixx", "Iyy", "d")}
    ses = [abs(found[k][0] - getattr(truth, k)) / found[k][1] for k in ("Ixx", "Iyy", "d")]
    tau = abs(found["motor_tau"][0] / truth.motor_tau - 1.0)
    return ("```\n" + "\n".join(lines) + "\n```\n\n" + textwrap.fill(
        f"`b` is within {100 * err['b']:.2g} % of the truth, `Ixx` {100 * err['Ixx']:.1f} %, "
        f"`Iyy` {100 * err['Iyy']:.1f} %, `d` {100 * err['d']:.1f} % ({min(ses):.1f}-"
        f"{max(ses):.1f} standard errors: at 100 Hz the derivative window is 7 samples and "
        f"the filter's small bias shows), `motor_tau` "
        + ("exact" if tau < 1e-4 else f"within {100 * tau:.2g} %")
        + " (the speeds are logged without noise); on 60 s at 200 Hz the errors are a few "
        "tenths of a percent (the tests).", width=95) + "\n")


#: docs/reports.md's sizes (bytes) with the previous ``report/html.py``, measured once before
#: it changed (plotly.js 4 815 765 bytes then): quoted, not re-measured
_REPORT_BEFORE = {"report": 9_740_761, "plotly": 4_815_765, "z": 5_696_909}


def _report_size() -> str:
    """The size of the thesis's report (``quadlab simulate --report --no-figures``), of its
    inlined plotly.js and of the z step's report alone, against the quoted previous sizes.
    """
    import contextlib
    import io
    import tempfile

    import plotly.offline

    from quadlab.cli import main

    sizes = {}
    with tempfile.TemporaryDirectory(prefix="quadlab-docs-") as tmp:
        for key, extra in (("report", []), ("z", ["--experiment", "z-step"])):
            out = Path(tmp) / key
            with contextlib.redirect_stdout(io.StringIO()), \
                    contextlib.redirect_stderr(io.StringIO()):
                code = main(["simulate", "--out", str(out), "--report", "--no-figures", *extra])
            if code != 0:
                raise RuntimeError(f"quadlab simulate --report {' '.join(extra)} exited {code}")
            sizes[key] = (out / "report.html").stat().st_size
    sizes["plotly"] = len(plotly.offline.get_plotlyjs().encode("utf-8"))
    before, kb = _REPORT_BEFORE, lambda n: f"{n / 1e3:,.1f} kB"
    data_before, data = before["report"] - before["plotly"], sizes["report"] - sizes["plotly"]
    return (
        "| | previous `html.py` (measured once) | now |\n| --- | --- | --- |\n"
        f"| report.html | {kb(before['report'])} | {kb(sizes['report'])} |\n"
        f"| of which plotly.js (inlined once) | {kb(before['plotly'])} | {kb(sizes['plotly'])} "
        f"(plotly {plotly.__version__}) |\n"
        f"| figures' data (the rest) | {kb(data_before)} | {kb(data)} "
        f"({100 * (data / data_before - 1):+.0f} %) |\n"
        f"| the z step alone | {kb(before['z'])} | {kb(sizes['z'])} |\n")

# --- PX4's cascade tuned: docs/px4.md -------------------------------------------------------

#: the tune docs/px4.md shows (its commands block runs the same one)
_PX4_TUNE = ("examples/iris_px4.toml",)


def _px4_tune() -> str:
    """``quadlab tune`` of examples/iris_px4.toml as docs/px4.md shows it: the tuned
    parameters, the flights of PX4's defaults and of the tuned .params, the margins the
    tuner printed and its robustness table.
    """
    import contextlib
    import io
    import tempfile

    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib

    from quadlab import load_scenarios
    from quadlab.cli import main
    from quadlab.config.px4params import read_params
    from quadlab.simulation.single import simulate
    from quadlab.tuning.controllers import KNOBS

    sc = load_scenarios(str(ROOT / _PX4_TUNE[0]))[0]
    with tempfile.TemporaryDirectory(prefix="quadlab-docs-") as tmp:
        out = Path(tmp) / "px4.params"
        buf = io.StringIO()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
            code = main(["tune", str(ROOT / _PX4_TUNE[0]), *_PX4_TUNE[1:], "--out", str(out)])
        seconds = time.perf_counter() - t0
        if code != 0:
            raise RuntimeError(f"quadlab tune {' '.join(_PX4_TUNE)} exited {code}")
        params = read_params(out).as_dict()
        rows = tomllib.loads(out.with_name("px4-robustness.toml").read_text("utf-8"))["case"]
    text = buf.getvalue()
    flights = {}
    for label, options in (("defaults", {}), ("tuned", {"params": params})):
        m = simulate(replace(sc, controller_options=options)).metrics()
        flights[label] = (m["x"], m["z"])

    def flown(label: str) -> str:
        x, z = flights[label]
        return (f"x {x.overshoot_pct:.1f} %, z {z.overshoot_pct:.1f} % (ITAE sum "
                f"{x.itae + z.itae:.2f})")

    sims = re.search(r"(\d+) simulations", text).group(1)
    knobs = ", ".join(f"`{k.name}` {params[k.name]:.3g}" for k in KNOBS["px4"])
    intro = textwrap.fill(
        f"`quadlab tune {' '.join(_PX4_TUNE)}` flew {int(sims):,} flights (in {seconds:.0f} s "
        f"here) and wrote {knobs}. Overshoot of the 1 m steps, flown by `quadlab simulate`: "
        f"PX4's defaults {flown('defaults')}, the tuned .params {flown('tuned')}.", width=95)
    margins = [m.groups() for m in (re.match(r"  (\S+(?: \S+)?)\s+GM (.*)$", ln)
                                    for ln in text.splitlines()) if m]
    table = ["| loop | margins of the tuned parameters |", "|---|---|"]
    table += [f"| {name} | GM {rest.strip()} |" for name, rest in margins]
    model = next(ln for ln in text.splitlines() if ln.startswith("margins (GM")).split(": ", 1)[1]
    cell = {}
    for r in rows:
        cell[r["name"], r["loop"]] = (f"{r['overshoot_pct']:.1f} %, {r['settling_time_2pct']:.2f} s"
                                      if r["status"] == "completed" else r["status"])
        cell[r["name"], r["loop"]] += "" if r["ok"] else " FAIL"
    cases = list(dict.fromkeys(r["name"] for r in rows))
    rob = ["| case | x | z |", "|---|---|---|"]
    rob += [f"| {c} | {cell[c, 'x']} | {cell[c, 'z']} |" for c in cases]
    return (intro + "\n\n" + textwrap.fill(
        f"The margins (GM dB, PM deg, DM s, Ms) it printed, of the loop model the constraints "
        f"apply to ({model}):", width=95) + "\n\n" + "\n".join(table) + "\n\n"
        "The robustness table it printed and wrote beside the .params (overshoot, 2 % "
        "settling):\n\n" + "\n".join(rob) + "\n")


def _mask_px4_seconds(text: str) -> str:
    """The tune's seconds masked, and the line breaks (the seconds' digits move them)."""
    return re.sub(r"\s+", " ", re.sub(r"in \d+\s+s\s+here", "in T s here", text))
# --- flying on the estimate: docs/estimation.md ---------------------------------------------

def _estimation_flight() -> str:
    """examples/position_ekf.toml on the EKF: its estimate, a seeded batch of it, and what
    flying on the estimate costs (against the truth path), one thing changed at a time.
    """
    import numpy as np

    import quadlab
    from quadlab.estimation import Estimation, flight_cost
    from quadlab.simulation.batch import BatchMember, simulate_batch
    from quadlab.simulation.single import simulate_loop

    (sc,) = quadlab.load_scenarios(str(ROOT / "examples" / "position_ekf.toml"))
    est, sens = sc.estimation.estimator, sc.estimation.sensors

    def fly(estimation: object) -> object:
        return simulate_loop(sc.vehicle, sc.make_controller(), sc.references, frame=sc.frame,
                             config=sc.config, x0=sc.x0, estimation=estimation)

    truth = fly(None)
    r = fly(sc.estimation)
    m = r.estimation_metrics()
    tau0 = replace(est, output_tau=0.0)

    def members(estimation: Estimation) -> dict[str, object]:
        mem = [BatchMember(sc.vehicle, sc.controller, sc.references, sc.x0,
                           quadlab.Disturbances(seed=i), estimation=estimation)
               for i in range(64)]
        return simulate_batch(mem, config=sc.config, frame=sc.frame).estimation

    e, e0 = members(sc.estimation), members(Estimation(sens, tau0))
    cov = {k: float(np.mean(e["coverage_2sigma"][k])) for k in ("phi", "x", "zd", "theta", "psi")}
    pitch = [np.percentile(np.degrees(x["rms"]["theta"]), [50, 95]) for x in (e, e0)]
    text = textwrap.fill(
        f"On this seed the mean NEES is {m['nees_mean']:.1f} with "
        f"{100 * m['nees_in_band']:.0f} % of the samples inside the band, the horizontal RMS "
        f"{m['rms_horizontal']:.3f} m (GPS {sens.gps.position_std:g} m), roll and pitch RMS "
        f"{math.degrees(m['rms']['phi']):.2f} and {math.degrees(m['rms']['theta']):.2f} deg. "
        f"Over 64 seeded members (a compiled batch of the same flight) the mean NEES is "
        f"{np.mean(e['nees_mean']):.1f} (9 expected) and the two-sigma coverage "
        f"{cov['phi']:.2f} (roll), {cov['x']:.2f} (x), {cov['zd']:.2f} (vertical speed), "
        f"{cov['theta']:.3f} (pitch), {cov['psi']:.3f} (yaw); the pitch RMS median "
        f"{pitch[0][0]:.2f} deg, 95th percentile {pitch[0][1]:.2f} deg ({pitch[1][0]:.2f} and "
        f"{pitch[1][1]:.2f} deg with `output_tau = 0`).", 92) + "\n\n"
    imu, gps = sens.imu, sens.gps
    cases = [
        ("the filter's estimate (`output_tau = 0`)", sens, tau0),
        ("the same, a perfect gyro (no noise, no walk)", replace(
            sens, imu=replace(imu, gyro_noise=0.0, gyro_bias_walk=0.0)), tau0),
        ("the same, a perfect accelerometer", replace(
            sens, imu=replace(imu, accel_noise=0.0, accel_bias_walk=0.0)), tau0),
        ("the same, GPS noise 0.01 m and 0.01 m/s", replace(
            sens, gps=replace(gps, position_std=0.01, velocity_std=0.01)), tau0),
        (f"the output filter (`output_tau = {est.output_tau:g}`, the default)", sens, est),
    ]
    rows = ["| the controllers fly on | roll | pitch | roll jitter | pitch jitter | U2 | U3 | "
            "estimate: horizontal, pitch RMS |", "|---|---|---|---|---|---|---|---|"]
    for label, s, es in cases:
        f = fly(Estimation(s, es))
        c, mm = flight_cost(f, truth), f.estimation_metrics()
        rows.append(f"| {label} | {c['roll']:.2f} deg | {c['pitch']:.2f} deg | "
                    f"{c['roll_jitter']:.2f} deg | {c['pitch_jitter']:.2f} deg | "
                    f"{c['u2']:.3f} N | {c['u3']:.3f} N | {mm['rms_horizontal']:.3f} m, "
                    f"{math.degrees(mm['rms']['theta']):.2f} deg |")
    return text + "\n".join(rows) + "\n"


GENERATORS: dict[str, Generator] = {
    "compare": Generator("docs/controllers.md", _compare_table, _mask_us_step),
    "compare-circle": Generator("docs/controllers.md", _compare_circle, _mask_us_step),
    "feedforward": Generator("docs/controllers.md", _feedforward_table),
    "robust-tuning": Generator("docs/tuning.md", _robust_tuning, _mask_seconds),
    "default-tune": Generator("docs/tuning.md", _default_tune),
    "reproduction": Generator("docs/reproduction.md", _reproduction),
    "pidnn-training": Generator("docs/pid-nn.md", _pidnn_training, _mask_training_seconds),
    "pidnn-compare": Generator("docs/pid-nn.md", _pidnn_compare),
    "pidnn-fair": Generator("docs/pid-nn.md", _pidnn_fair),
    "pidnn-montecarlo": Generator("docs/pid-nn.md", _pidnn_montecarlo, _mask_study_seconds),
    # timings only (masked whole), and minutes to run: not run by the tests
    "install": Generator("README.md", _install, _mask_all, in_tests=False),
    # benchmarks: minutes of timings on a shared machine (masked), run by this script only
    "bench-engine": Generator("docs/batch.md", lambda: _benchmark(
        "bench-engine", "bench_engine.py"), _masker(*_ENGINE_TIMES), in_tests=False),
    "bench-controllers": Generator("docs/batch.md", lambda: _benchmark(
        "bench-controllers", "bench_controllers.py", "--repeat", "2"),
        _masker(*_CONTROLLER_TIMES), in_tests=False),
    "bench-tune": Generator("docs/tuning.md", lambda: _benchmark(
        "bench-tune", "bench_tune.py"), _masker(*_TUNE_TIMES), in_tests=False),
    "bench-tune-robust": Generator("docs/tuning.md", lambda: _benchmark(
        "bench-tune-robust", "bench_tune_robust.py", "--repeat", "2"),
        _masker(*_TUNE_TIMES), in_tests=False),
    "bench-envs": Generator("docs/envs.md", lambda: _benchmark(
        "bench-envs", "bench_envs.py"), _masker(*_ENVS_TIMES), in_tests=False),
    "reliability-fuzz": Generator("docs/reliability.md", _reliability_fuzz,
                                  _masker(r"in \d+ minutes", r"at \d+ MB"), in_tests=False),
    "bench-lab": Generator("docs/lab.md", lambda: _benchmark(
        "bench-lab", "bench_lab.py", "--repeat", "60", "--browser", "15"),
        _masker(r"^.*$"), in_tests=False),
    "bench-envs-1": Generator("docs/envs.md", lambda: _benchmark(
        "bench-envs-1", "bench_envs.py", "--threads", "1"), _masker(*_ENVS_TIMES),
        in_tests=False),
    "bench-estimation": Generator("docs/estimation.md", lambda: _benchmark(
        "bench-estimation", "bench_estimation.py"), _masker(*_ESTIMATION_TIMES),
        in_tests=False),
    "reproduction-notes": Generator("docs/reproduction.md", _reproduction_notes),
    "reproduction-signs": Generator("docs/reproduction.md", _reproduction_signs),
    "identify-motor": Generator("docs/identification.md", _identify_motor),
    "identify-vehicle": Generator("docs/identification.md", _identify_vehicle),
    # plotly.js's size is plotly's (masked, with the totals that hold it); the data is quadlab's
    "report-size": Generator("docs/reports.md", _report_size, _masker(
        r"^\| report\.html .*$", r"^\| of which plotly.*$", r"^\| the z step alone.*$"),
        needs=("plotly",)),
    "previous-tune": Generator("docs/tuning.md", _previous_tune_margin),
    "se3-rates": Generator("docs/controllers.md", _se3_rates, _masker(
        r"takes [\d.]+ s", r"against [\d.]+ s at the control rate", r"about \d+ us")),
    "mpc-cost": Generator("docs/controllers.md", _mpc_cost, _masker(r"solve took [\d.]+ ms"),
                          needs=("osqp",)),
    "identified-flight": Generator("docs/identification.md", _identified_flight),
    "ultimate-points": Generator("docs/tuning.md", _ultimate_points),
    "se3-upset": Generator("docs/controllers.md", _se3_upset),
    "bumpless": Generator("docs/controllers.md", _bumpless),
    "yaw-delay-margin": Generator("docs/batch.md", _yaw_delay_margin),
    "identified-margins": Generator("docs/identification.md", _identified_margins),
    # a minute of fuzzing: run by this script only
    "fuzz-surfaces": Generator("docs/reliability.md", _fuzz_surfaces,
                               _masker(r"in \d+ s\b"), in_tests=False),
    "bench-envs-active": Generator("docs/envs.md", lambda: _benchmark(
        "bench-envs-active", "bench_envs.py", env={"OMP_WAIT_POLICY": "ACTIVE"}),
        _masker(*_ENVS_TIMES), in_tests=False),
    # 10,000 members, half a minute: run by this script only (its time masked)
    "montecarlo-mass-inertia": Generator("docs/batch.md", _montecarlo_mass_inertia,
                                         _masker(r"\d+ s here"), in_tests=False),
    "px4-tune": Generator("docs/px4.md", _px4_tune, _mask_px4_seconds),
    "bench-envs-ekf": Generator("docs/envs.md", lambda: _benchmark(
        "bench-envs-ekf", "bench_envs.py", "--estimator", "ekf"), _masker(*_ENVS_TIMES),
        in_tests=False),
    "estimation-flight": Generator("docs/estimation.md", _estimation_flight),
}


def main(argv: list[str] | None = None) -> int:
    """Rewrite (or with ``--check`` compare) the blocks named, or all."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help=f"blocks (default: all): {', '.join(GENERATORS)}")
    ap.add_argument("--check", action="store_true", help="compare only; exit 1 on a difference")
    args = ap.parse_args(argv)
    unknown = [n for n in args.names if n not in GENERATORS]
    if unknown:
        ap.error(f"unknown block(s) {', '.join(unknown)}; the blocks: {', '.join(GENERATORS)}")
    failed = []
    for name in args.names or list(GENERATORS):
        fresh = GENERATORS[name].make()
        if args.check:
            failed += differences(name, read_block(name), fresh)
        else:
            write_block(name, fresh)
            print(f"wrote {name} in {GENERATORS[name].page}")
    for line in failed:
        print(line, file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
