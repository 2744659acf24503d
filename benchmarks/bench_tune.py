"""Benchmark: optimisation-based tuning of the four attitude/altitude loops.

Tunes z, roll, pitch and yaw of the thesis vehicle (ITAE, overshoot <= 10 %, actuator limits
respected, seed 0) for the thesis scenario (derivative on the error) and for the same steps
with the derivative on the measurement, and prints the number of simulations, the wall time
(target: within 60 s), and the gains with their metrics.

    python benchmarks/bench_tune.py
"""

from __future__ import annotations

from pathlib import Path

from quadlab import load_scenarios
from quadlab.tuning import tune
from quadlab.tuning.report import robustness_report

ROOT = Path(__file__).resolve().parents[1]


def run(label, scenarios):
    res = tune(scenarios, "optimize", ("z", "roll", "pitch", "yaw"))
    rep = robustness_report(res.vehicle, res.frame, res.gains, res.experiments)
    print(f"{label}: {res.n_simulations} simulations in {res.seconds:.1f} s "
          f"({1e3 * res.seconds / res.n_simulations:.2f} ms each); target <= 60 s: "
          f"{'met' if res.seconds <= 60 else 'NOT met'}")
    for note in res.notes:
        print(f"  note: {note}")
    for loop, r in rep.items():
        m = r["metrics"]
        nan = float("nan")
        ts = m["settling_time_2pct"] or nan
        print(f"  {loop:<6} kp {r['kp']:9.4g} ki {r['ki']:9.4g} kd {r['kd']:8.4g} c {r['c']:.2g}"
              f"  OS {m['overshoot_pct']:5.1f} %  ts2 {ts:6.3f} s  ITAE {m['itae']:.3g}"
              f"  GM {r['gain_margin_db'] or nan:5.1f} dB  PM {r['phase_margin_deg'] or nan:5.1f}"
              " deg")


def main():
    run("thesis scenario (c = 1)", load_scenarios("thesis"))
    run("derivative on the measurement (c = 0)",
        load_scenarios(ROOT / "examples" / "derivative_on_measurement.toml"))


if __name__ == "__main__":
    main()
