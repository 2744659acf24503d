"""Benchmark of the estimators in the loop (issue 28): python benchmarks/bench_estimation.py

A 10 s thesis position flight on the EKF against the truth path (the best and the median
of interleaved repeats, in the same run: on a shared machine the best is the cleaner
figure), and a Monte Carlo batch of EKF members against the same batch on the truth, in
vehicle-steps per second over the cores. Prints the ratios; the CPU is named because only a
ratio measured in the same run carries from one machine to the next.
"""

from __future__ import annotations

import platform
import statistics
import time

import numpy as np

import quadlab
from quadlab.config.scenarios import load_scenarios
from quadlab.estimation import Estimation, Estimator
from quadlab.sensors import BaroModel, GpsModel, ImuModel, MagModel, Sensors
from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.simulation.single import simulate_loop


def _cpu() -> str:
    try:
        for line in open("/proc/cpuinfo", encoding="utf-8"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def main(repeats: int = 15, members: int = 256) -> None:
    """Print the single-run and batch timings and their ratios."""
    sc = [s for s in load_scenarios("thesis") if s.name == "position"][0]
    est = Estimation(Sensors(imu=ImuModel(), gps=GpsModel(), baro=BaroModel(), mag=MagModel()),
                     Estimator(type="ekf"))
    ctrl = sc.make_controller()

    def fly(e: Estimation | None) -> object:
        return simulate_loop(sc.vehicle, ctrl, sc.references, frame=sc.frame, config=sc.config,
                             x0=sc.x0, estimation=e)

    fly(None), fly(est)  # compile
    times = {"truth": [], "ekf": []}
    for _ in range(repeats):
        for name, e in (("truth", None), ("ekf", est)):
            t0 = time.perf_counter()
            fly(e)
            times[name].append(time.perf_counter() - t0)
    print(f"CPU: {_cpu()}")
    for how, stat in (("best", min), ("median", statistics.median)):
        t_truth, t_ekf = stat(times["truth"]), stat(times["ekf"])
        print(f"single 10 s flight ({how} of {repeats}): truth {t_truth * 1e3:.2f} ms, ekf "
              f"{t_ekf * 1e3:.2f} ms, ratio {t_ekf / t_truth:.2f} (target <= 3)")
    steps = sc.config.n_ctrl * sc.config.n_sub
    rates = {}
    for name, e in (("truth", None), ("ekf", est)):
        mem = [BatchMember(sc.vehicle, sc.controller, sc.references, sc.x0,
                           quadlab.Disturbances(seed=i), estimation=e) for i in range(members)]
        simulate_batch(mem[:2], config=sc.config, frame=sc.frame)  # compile
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            simulate_batch(mem, config=sc.config, frame=sc.frame)
            best = min(best, time.perf_counter() - t0)
        rates[name] = members * steps / best
        print(f"batch of {members} ({name}): {rates[name] / 1e6:.2f} M vehicle-steps/s")
    print(f"batch ratio truth/ekf {rates['truth'] / rates['ekf']:.2f}; ekf "
          f"{rates['ekf'] / 1e6:.2f} M vehicle-steps/s (target >= 2)")


if __name__ == "__main__":
    main()
