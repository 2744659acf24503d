"""Benchmark: optimisation-based tuning of the four attitude/altitude loops.

Tunes z, roll, pitch and yaw of the thesis vehicle as ``quadlab tune --nominal`` does (ITAE,
overshoot <= 10 %, rotor limits respected, Ms <= 2, structure b, c, N and integral action
searched, the whole run simulated, seed 0), twice in the same run:

* each population evaluated as one batch (``simulate_batch``, the default), and
* one simulation at a time (``batch=False``): the same search, the baseline;

prints the wall times, their ratio (target: the batch path within 10 s on 2 cores), whether
both found the same gains, and the tuned gains with their metrics. Then the same tune with
ideal actuators (``--ignore-actuator-limits``) next to Table 5.1's ITAE.

    python benchmarks/bench_tune.py
"""

from __future__ import annotations

import math
import time

from quadlab import load_scenarios
from quadlab.tuning import Constraints, tune
from quadlab.tuning.robustness import robustness_report

LOOPS = ("z", "roll", "pitch", "yaw")


def _f(value, spec):
    """``value`` formatted, "-" (right-aligned to the spec's width) where it is undefined
    (None: no derivative filter, no overshoot without a final value, no crossover)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        width = spec.split(".")[0]
        return f"{'-':>{width}}" if width else "-"
    return format(value, spec)


def table(res, start_rep=None):
    rep = robustness_report(res.vehicle, res.frame, res.gains, res.experiments)
    for loop, r in rep.items():
        m = r["metrics"]
        extra = ""
        if start_rep is not None:
            extra = f"  (Table 5.1 ITAE {_f(start_rep[loop]['metrics']['itae'], '.3g')})"
        print(f"  {loop:<6} kp {_f(r['kp'], '8.4g')} ki {_f(r['ki'], '8.4g')} "
              f"kd {_f(r['kd'], '7.4g')} N {_f(r['n'], '5.3g')} b {_f(r['b'], '.2f')} "
              f"c {_f(r['c'], '.2f')}  OS {_f(m['overshoot_pct'], '4.1f')} %  "
              f"ts2 {_f(m['settling_time_2pct'], '6.3f')} s  ITAE {_f(m['itae'], '.3g')}  "
              f"PM {_f(r['phase_margin_deg'], '5.1f')}  Ms {_f(r['peak_sensitivity'], '.2f')}  "
              f"rotors {'ok' if r['within_rotor_limits'] else 'beyond'}{extra}")
    return rep


def main():
    scenarios = load_scenarios("thesis")
    tune(scenarios, "optimize", ("roll",), maxiter=1)  # compile / load the core first
    c = Constraints.nominal(max_overshoot=10.0, actuator_limits=True, max_sensitivity=2.0)
    t0 = time.perf_counter()
    fast = tune(scenarios, "optimize", LOOPS, constraints=c, horizon=None)
    t_fast = time.perf_counter() - t0
    t0 = time.perf_counter()
    slow = tune(scenarios, "optimize", LOOPS, constraints=c, batch=False, horizon=None)
    t_slow = time.perf_counter() - t0
    same = all(fast.gains.loop(lp) == slow.gains.loop(lp) for lp in LOOPS)
    print(f"four loops, batch per population: {fast.n_simulations} simulations in "
          f"{t_fast:.2f} s ({1e3 * t_fast / fast.n_simulations:.2f} ms each); target <= 10 s: "
          f"{'met' if t_fast <= 10 else 'NOT met'}")
    print(f"four loops, one at a time (baseline, same run): {slow.n_simulations} simulations "
          f"in {t_slow:.2f} s ({1e3 * t_slow / slow.n_simulations:.2f} ms each)")
    print(f"speed-up {t_slow / t_fast:.1f}x; same gains found by both paths: {same}")
    for note in fast.notes:
        print(f"  note: {note}")
    table(fast)
    print("ideal actuators (--ignore-actuator-limits), Ms <= 2:")
    ideal = tune(scenarios, "optimize", LOOPS, horizon=None,
                 constraints=Constraints.nominal(max_overshoot=10.0, actuator_limits=False,
                                                 max_sensitivity=2.0))
    start = robustness_report(ideal.vehicle, ideal.frame, ideal.start, ideal.experiments)
    rep = table(ideal, start)
    below = all(rep[lp]["metrics"]["itae"] < start[lp]["metrics"]["itae"] for lp in LOOPS)
    print(f"  every loop's ITAE below Table 5.1's: {below}; {ideal.n_simulations} simulations "
          f"in {ideal.seconds:.2f} s")


if __name__ == "__main__":
    main()
