"""Robust against nominal tuning of the altitude loop, judged on the same Monte Carlo study.

1. Tune the z loop of the thesis vehicle on the nominal vehicle (the default ``quadlab
   tune``: ITAE, overshoot <= 10 %, rotor limits, Ms <= 2).
2. Tune it robustly over the first ``--members`` members of
   ``examples/studies/mass_inertia_mc.toml`` (mass and inertia +-20 %, the controller keeps
   the nominal model): the p95 ITAE, every constraint on every member.
3. Run both gain sets on the first ``--judge`` members of the same study (most of them not
   seen by the robust tuner) and print the distribution of overshoot, settling time and
   ITAE, and how many members violate the overshoot limit or the rotor limits.

    python benchmarks/robust_tuning.py [--members 16] [--judge 2000]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from quadlab import load_scenarios
from quadlab.simulation.batch import simulate_batch
from quadlab.studies.members import study_members
from quadlab.studies.schema import load_study
from quadlab.tuning import cases_from_study, tune

STUDY = Path(__file__).resolve().parents[1] / "examples" / "studies" / "mass_inertia_mc.toml"


def judge(label, gains, members, study):
    ms = [replace(mb, gains=gains) for mb in members]
    res = simulate_batch(ms, frame=study.base.frame, config=study.base.config)
    z = res.metrics["z"]
    os_ = z["overshoot_pct"]
    ts = z["settling_time_2pct"]
    unsettled = int(np.sum(np.isnan(ts)))
    ts_h = np.where(np.isnan(ts), np.inf, ts)  # not settled: beyond the horizon
    over = int(np.sum(~(os_ <= 10.0)))
    sat = int(np.sum(res.saturation_fraction > 0))
    print(f"  {label:<8} completed {int(res.completed.sum())}/{len(ms)}  overshoot % p50 "
          f"{np.nanpercentile(os_, 50):5.2f} p95 {np.nanpercentile(os_, 95):5.2f} max "
          f"{np.nanmax(os_):5.2f} (> 10 %: {over})  ts2 s p50 {np.percentile(ts_h, 50):.3g} "
          f"p95 {np.percentile(ts_h, 95):.3g} (not settled: {unsettled})  ITAE p50 "
          f"{np.nanpercentile(z['itae'], 50):.4g} p95 {np.nanpercentile(z['itae'], 95):.4g}  "
          f"rotor limits exceeded: {sat}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--members", type=int, default=16)
    ap.add_argument("--judge", type=int, default=2000)
    ap.add_argument("--maxiter", type=int, default=30)
    args = ap.parse_args()
    scenarios = load_scenarios("thesis")
    study = load_study(STUDY)
    t0 = time.perf_counter()
    nominal = tune(scenarios, "optimize", ("z",), maxiter=args.maxiter)
    t1 = time.perf_counter()
    cases = cases_from_study(STUDY)[: args.members]
    robust = tune(scenarios, "optimize", ("z",), cases=cases, percentile=95.0,
                  maxiter=args.maxiter)
    t2 = time.perf_counter()
    for label, res, dt in (("nominal", nominal, t1 - t0), ("robust", robust, t2 - t1)):
        g = res.gains.z
        print(f"{label}: kp {g.kp:.4g} ki {g.ki:.4g} kd {g.kd:.4g} N {g.n:.3g} b {g.b:.2f} "
              f"c {g.c:.2f}; {res.n_simulations} simulations in {dt:.1f} s; "
              f"feasible {res.feasible}")
        for note in res.notes:
            print(f"  note: {note}")
    members = study_members(study)[: args.judge]
    print(f"judged on {len(members)} members of {STUDY.name} (the robust tuner saw the first "
          f"{len(cases)}):")
    judge("nominal", nominal.gains, members, study)
    judge("robust", robust.gains, members, study)


if __name__ == "__main__":
    main()
