"""Benchmark: the default ``quadlab tune`` (robust to the standard uncertainty set) against the
previous default (nominal model only), in the same run.

The previous default: Ms <= 2 on the loop model without motor lag or extra delay, no delay
margin, no uncertainty set, the whole 10 s experiment simulated in the search, pitch searched
again. The default: Ms <= 2 and a delay margin of 2 control periods on the loop model with
20 ms of motor lag and one more period of delay, every candidate also flown on the
uncertainty set's extremes (criterion: the worst case), a 5 s search horizon, pitch taking
roll's gains on the symmetric vehicle. Prints both wall times and their ratio (target: the
default within 10 s on 2 cores) and the robustness table of both gain sets.

    python benchmarks/bench_tune_robust.py [--repeat N]
"""

from __future__ import annotations

import argparse
import time

from quadlab import load_scenarios
from quadlab.tuning import Constraints, optimize, tune
from quadlab.tuning.uncertainty import format_table, robustness_table, table_ok

LOOPS = ("z", "roll", "pitch", "yaw")
#: the previous release's defaults
OLD = Constraints.nominal()


def old_tune(scenarios):
    mirrored = optimize._mirrored
    optimize._mirrored = lambda *a: False  # the previous release searched pitch again
    try:
        return tune(scenarios, "optimize", LOOPS, constraints=OLD, horizon=None)
    finally:
        optimize._mirrored = mirrored


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    scenarios = load_scenarios("thesis")
    tune(scenarios, "optimize", ("roll",), maxiter=1)  # compile / load the core first
    times: dict[str, list[float]] = {"old": [], "new": []}
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        old = old_tune(scenarios)
        times["old"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        new = tune(scenarios, "optimize", LOOPS)
        times["new"].append(time.perf_counter() - t0)
    t_old, t_new = min(times["old"]), min(times["new"])
    print(f"previous default: {old.n_simulations} simulations in {t_old:.2f} s "
          f"(runs: {', '.join(f'{t:.2f}' for t in times['old'])})")
    print(f"robust default:   {new.n_simulations} simulations in {t_new:.2f} s "
          f"(runs: {', '.join(f'{t:.2f}' for t in times['new'])}); feasible {new.feasible}")
    print(f"ratio robust / previous: {t_new / t_old:.2f} (both in this run: the ratio, not the "
          f"seconds, carries to another machine or load)")
    for label, res in (("previous default", old), ("robust default", new)):
        rows = robustness_table(res.vehicle, res.frame, res.gains, res.experiments)
        print(format_table(rows, title=label))
        print(f"  within the limits: {table_ok(rows)}")
        for lp in LOOPS:
            g = res.gains.loop(lp)
            print(f"  {lp:<6} kp {g.kp:8.4g} ki {g.ki:8.4g} kd {g.kd:7.4g} N {g.n:5.3g} "
                  f"b {g.b:.2f} c {g.c:.2f}  ITAE {res.outcomes[lp].criterion:.3g}")


if __name__ == "__main__":
    main()
