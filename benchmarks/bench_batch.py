"""Benchmark: batch simulation throughput (vehicle-steps per second) and parallel efficiency.

Workload per member: the thesis vehicle with its mass and inertia drawn +-20 %, 10 s at 1 kHz
RK4, the four thesis PID loops plus the position loop at 100 Hz, a step to (1, 1, 1) m,
summaries only (streaming step metrics). Prints vehicle-steps per second for N = 1, 100, 1,000
and 10,000 on all cores and on one thread, the parallel efficiency, and a baseline in the
same run: N = 1,000 one vehicle at a time (``lanes=1``, no SIMD). Measure on a quiet
machine: prange scales badly when other processes load the CPU.

    python benchmarks/bench_batch.py [--max-n 10000]
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np

from quadlab import Vehicle
from quadlab._engine.lanes import NL
from quadlab.controllers import thesis_gains
from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.simulation.inputs import ReferenceSchedule, SimConfig


def members(n, seed=0):
    v = Vehicle.preset("benigno2015")
    g = thesis_gains("ENU").replace(loops=("x", "y", "z", "roll", "pitch", "yaw"))
    refs = ReferenceSchedule(steps={"x": [(0.0, 1.0)], "y": [(0.0, 1.0)], "z": [(0.0, 1.0)]})
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        f = 1 + 0.2 * rng.uniform(-1, 1, size=4)
        ixx, iyy = v.Ixx * f[1], v.Iyy * f[2]
        izz = min(v.Izz * f[3], ixx + iyy)  # keep a physical inertia (triangle inequality)
        out.append(BatchMember(v.replace(m=v.m * f[0], Ixx=ixx, Iyy=iyy, Izz=izz), g, refs,
                               controller_vehicle=v))
    return out


def throughput(n, threads, cfg, lanes=NL):
    mem = members(n)
    numba.set_num_threads(threads)
    simulate_batch(mem[: min(n, 2)], config=cfg, lanes=lanes)  # warm up
    t0 = time.perf_counter()
    res = simulate_batch(mem, config=cfg, lanes=lanes)
    dt = time.perf_counter() - t0
    steps = n * cfg.n_ctrl * cfg.n_sub
    return steps / dt, dt, int(res.completed.sum())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-n", type=int, default=10_000)
    args = parser.parse_args(argv)
    cfg = SimConfig(duration=10.0)
    cores = numba.config.NUMBA_NUM_THREADS
    print(f"batch benchmark: 10 s @ 1 kHz RK4, 5 PID loops @ 100 Hz, {cores} threads available")
    print(f"{'N':>7} {'threads':>7} {'wall s':>9} {'vehicle-steps/s':>16} {'completed':>10}")
    for n in [x for x in (1, 100, 1000, 10_000) if x <= args.max_n]:
        rates = {}
        for threads in sorted({1, cores}):
            if threads == 1 and n > 1000:
                continue  # the single-thread rate is known from N = 1,000
            rate, wall, ok = throughput(n, threads, cfg)
            rates[threads] = rate
            print(f"{n:>7} {threads:>7} {wall:>9.3f} {rate:>16.3e} {ok:>10}")
        if 1 in rates and cores in rates and cores > 1:
            eff = rates[cores] / (cores * rates[1])
            print(f"{'':>7} parallel efficiency on {cores} threads: {eff:.0%}")
    n = min(1000, args.max_n)
    rate, wall, ok = throughput(n, cores, cfg, lanes=1)
    print(f"baseline in the same run, one vehicle at a time (lanes=1), N = {n}, {cores} "
          f"threads: {rate:.3e} vehicle-steps/s ({wall:.3f} s, {ok} completed)")
    print("target: >= 1e7 vehicle-steps/s at N = 10,000 on this 2-core machine")


if __name__ == "__main__":
    main()
