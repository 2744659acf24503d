"""Benchmark: one closed-loop simulation of the thesis vehicle.

Workload: 10 s simulated, RK4 at 1 kHz, the four thesis PID loops plus the position loop at
100 Hz (fly to (1, 1, 1) m). Prints the compiled time (best and median of repeated runs, after
compilation), the Newton-Euler right-hand side for comparison, a user's Python controller
driving the compiled physics, and a scipy.integrate.solve_ivp baseline (RK45, one call per
control interval, same controller) from the same run, with the ratios.

    python benchmarks/bench_sim.py [--repeat 50]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

from quadlab import Vehicle, dynamics
from quadlab.controllers import CascadePID, thesis_gains
from quadlab.simulation.inputs import ReferenceSchedule, SimConfig
from quadlab.simulation.single import simulate_loop


def timeit(fn, repeat):
    fn()  # compile / warm up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def solve_ivp_baseline(v, gains, refs, duration=10.0, h=0.01):
    ctrl = CascadePID(gains, v)
    ctrl.reset()
    x = np.zeros(12)
    n = int(round(duration / h))
    for i in range(n):
        t = i * h
        u = ctrl.step(t, x, refs.at(t))
        sol = solve_ivp(lambda _t, s, u=u: dynamics(s, u, v), (t, t + h), x, rtol=1e-6,
                        atol=1e-9)
        x = sol.y[:, -1]
    return x


_FIRST_RUN = (
    "import time; t = time.perf_counter()\n"
    "from quadlab import load_scenarios, simulate\n"
    "simulate(load_scenarios('thesis')[4])\n"
    "print(time.perf_counter() - t)\n"
)


def new_process_start():
    """Import + first simulation in a fresh process (uses numba's on-disk cache)."""
    out = subprocess.run([sys.executable, "-c", _FIRST_RUN], capture_output=True, text=True,
                         check=True)
    return float(out.stdout.strip())


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=50)
    args = parser.parse_args(argv)
    v = Vehicle.preset("benigno2015")
    gains = thesis_gains("ENU").replace(loops=("x", "y", "z", "roll", "pitch", "yaw"))
    refs = ReferenceSchedule(steps={"x": [(0.0, 1.0)], "y": [(0.0, 1.0)], "z": [(0.0, 1.0)]})
    cfg = SimConfig(duration=10.0, model="newton-euler")  # the default
    cfg_el = SimConfig(duration=10.0, model="euler-lagrange")

    best, med = timeit(lambda: simulate_loop(v, gains, refs, config=cfg), args.repeat)
    best_el, med_el = timeit(lambda: simulate_loop(v, gains, refs, config=cfg_el), args.repeat)
    py_ctrl = CascadePID(gains, v)
    best_py, med_py = timeit(lambda: simulate_loop(v, py_ctrl, refs, config=cfg), 5)
    t0 = time.perf_counter()
    x_ivp = solve_ivp_baseline(v, gains, refs)
    t_ivp = time.perf_counter() - t0
    x_ours = simulate_loop(v, gains, refs, config=cfg).x[-1]

    print("quadlab closed-loop benchmark: 10 s, RK4 @ 1 kHz, 5 PID loops @ 100 Hz, one core")
    print(f"  compiled, Newton-Euler RHS (default): best {best * 1e3:7.3f} ms   median "
          f"{med * 1e3:7.3f} ms")
    print(f"  compiled, Euler-Lagrange RHS        : best {best_el * 1e3:7.3f} ms   median "
          f"{med_el * 1e3:7.3f} ms")
    print(f"  Python controller + compiled physics: best {best_py * 1e3:7.2f} ms   median "
          f"{med_py * 1e3:7.2f} ms")
    print(f"  solve_ivp per control interval (baseline): {t_ivp * 1e3:8.1f} ms")
    print(f"  speed-up of the compiled loop over the baseline: {t_ivp / med:7.1f}x")
    print(f"  target: <= 5 ms -> {'met' if med <= 5e-3 else 'NOT met'}")
    print(f"  final-state difference compiled vs solve_ivp: {np.abs(x_ours - x_ivp).max():.2e}")
    new_process_start()  # make sure the cache is written
    print(f"  new process, import + first simulation (cached JIT): {new_process_start():.2f} s")


if __name__ == "__main__":
    main()
