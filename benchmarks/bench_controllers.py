"""Benchmark: a Monte Carlo study with each compiled controller, as a ratio to the PID cascade.

Workload: the position flight (10 s, RK4 at 1 kHz, control at 100 Hz, fly to (1, 1, 1) m) of
the thesis vehicle, N members (default 2,000) with mass and roll inertia drawn +-10 %
(uniform), each controller designed once on the nominal vehicle. Every study runs through
``quadlab.run_study`` (sampling, packing, the compiled batch, the result tables),
after one warm-up run that compiles it. Prints the time of each study and its ratio to the
PID cascade's, measured in the same run (best of ``--repeat``).

    python benchmarks/bench_controllers.py [--samples 2000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from quadlab.controllers import REGISTRY
from quadlab.studies.run import run_study
from quadlab.studies.schema import load_study

SCENARIO = """name = "position"
duration = 10.0
[controller]
type = "{kind}"
{extra}
[references]
x = [[1.0, 1.0]]
y = [[1.0, 1.0]]
z = [[0.5, 1.0]]
"""

STUDY = """[study]
scenario = "{scenario}"
samples = {samples}
seed = 1
[parameters]
m = {{ dist = "uniform", rel = 0.1 }}
Ixx = {{ dist = "uniform", rel = 0.1 }}
"""


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    kinds = [name for name, info in REGISTRY.items() if info.compiled]
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in kinds:
            extra = 'loops = ["x", "y", "z", "roll", "pitch", "yaw"]' if kind == "pid" else ""
            scn = Path(tmp) / f"{kind}.toml"
            scn.write_text(SCENARIO.format(kind=kind, extra=extra))
            st = Path(tmp) / f"study_{kind}.toml"
            st.write_text(STUDY.format(scenario=scn.name, samples=args.samples))
            study = load_study(st)
            result = run_study(study, "montecarlo")  # warm-up (compiles on first use)
            best = float("inf")
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                result = run_study(study, "montecarlo")
                best = min(best, time.perf_counter() - t0)
            completed = sum(1 for s in result.status if s == "completed")
            times[kind] = (best, completed)
    load = os.getloadavg()[0]
    print(f"Monte Carlo, {args.samples} members, position flight 10 s at 1 kHz; "
          f"{os.cpu_count()} cores, load average {load:.2f}")
    print(f"  {'controller':<14}{'time s':>9}{'x PID':>8}{'completed':>11}")
    base = times["pid"][0]
    for kind, (t, done) in times.items():
        print(f"  {kind:<14}{t:9.3f}{t / base:8.2f}{done:>6}/{args.samples}")


if __name__ == "__main__":
    main()
