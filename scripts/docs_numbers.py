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

    names = tuple(n for n, info in REGISTRY.items() if info.available())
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


GENERATORS: dict[str, Generator] = {
    "compare": Generator("docs/controllers.md", _compare_table, _mask_us_step),
    "compare-circle": Generator("docs/controllers.md", _compare_circle, _mask_us_step),
    "feedforward": Generator("docs/controllers.md", _feedforward_table),
    "robust-tuning": Generator("docs/tuning.md", _robust_tuning, _mask_seconds),
    "default-tune": Generator("docs/tuning.md", _default_tune),
    "reproduction": Generator("docs/reproduction.md", _reproduction),
    # timings only (masked whole), and minutes to run: not run by the tests
    "install": Generator("README.md", _install, _mask_all, in_tests=False),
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
