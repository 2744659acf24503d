"""Benchmark: the Gymnasium vector environment against its two baselines, in one run.

Workload: ``quadlab/Hover-v0`` (the default options: the thesis vehicle, rotors, RK4 at
1 kHz, 100 Hz control, so one env-step is one control period of 10 physics steps) with
small random actions, ``--n`` vehicles. Prints env-steps/s of

* the vector environment (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``,
  one compiled call per control period for all N vehicles);
* (a) the same N single environments (``gymnasium.make``) stepped in a Python loop;
* (b) the engine's own batch throughput: ``quadlab.simulate_batch`` of N hovering vehicles
  with the compiled PID cascade, counted in control periods per second (the same physics
  per period, plus a controller, minus the Python round trip of every step);

and the ratios vector / (a) and vector / (b). With ``--estimator ekf`` (or
``complementary``) it measures instead the vector environment flying on that estimator
(the example sensors of ``examples/position_ekf.toml``: a 1 kHz IMU, 10 Hz GPS, 50 Hz
barometer and magnetometer; docs/envs.md, "Flying on the estimate") against the same
environment on the truth, alternated in the same run, and their ratio. Measure on a quiet
machine: the numbers scale with the free cores. The first line also gives the
``OMP_WAIT_POLICY`` the run had (``import quadlab.envs`` sets ``PASSIVE`` unless the
environment sets it) and numba's threading layer; compare the policies with two runs:

    python benchmarks/bench_envs.py [--n 1024] [--steps 300] [--threads K] [--tiny]
    python benchmarks/bench_envs.py --estimator ekf
    OMP_WAIT_POLICY=ACTIVE python benchmarks/bench_envs.py
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np

import quadlab.envs  # noqa: F401  (registers the environments)
from quadlab import BatchMember, ReferenceSchedule, SimConfig, Vehicle, simulate_batch, thesis_gains

ENV_ID = "quadlab/Hover-v0"
#: the sensors of examples/position_ekf.toml (its [sensors] table, less the constant biases)
SENSORS = {"imu": {"rate_hz": 1000.0}, "gps": {"rate_hz": 10.0, "position_std": 0.5,
                                               "velocity_std": 0.1},
           "baro": {"rate_hz": 50.0, "altitude_std": 0.3},
           "mag": {"rate_hz": 50.0, "heading_std": 0.02}}


def vector_rate(n: int, steps: int, seed: int = 0, **options: object) -> float:
    """Env-steps/s of the vector environment (after one warm-up step) with ``options``."""
    venv = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                        **options)
    venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-0.05, 0.05, (steps, n, 4)).astype(np.float32)
    venv.step(actions[0])
    t0 = time.perf_counter()
    for i in range(steps):
        venv.step(actions[i])
    dt = time.perf_counter() - t0
    venv.close()
    return n * steps / dt


def singles_rate(n: int, steps: int, seed: int = 0) -> float:
    """Env-steps/s of ``n`` single environments stepped one after the other in Python."""
    envs = [gym.make(ENV_ID) for _ in range(n)]
    for k, env in enumerate(envs):
        env.reset(seed=seed + k)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-0.05, 0.05, (steps, n, 4)).astype(np.float32)
    for env in envs[:1]:
        env.step(actions[0, 0])
    t0 = time.perf_counter()
    for i in range(steps):
        for k, env in enumerate(envs):
            _, _, term, trunc, _ = env.step(actions[i, k])
            if term or trunc:
                env.reset()
    dt = time.perf_counter() - t0
    return n * steps / dt


def engine_rate(n: int, steps: int) -> float:
    """Control periods per second of a batch of ``n`` hovering vehicles (the compiled PID
    cascade, rotors) through ``simulate_batch``, after a warm-up batch.
    """
    v = Vehicle.preset("benigno2015")
    gains = thesis_gains()
    refs = ReferenceSchedule(initial=(0.0, 0.0, 1.5, 0.0, 0.0, 0.0))
    x0 = np.zeros(12)
    x0[4] = 1.0
    members = [BatchMember(v, gains, refs, x0=x0) for _ in range(n)]
    config = SimConfig(duration=steps * 0.01, actuators="rotors")
    simulate_batch(members[:16], config=SimConfig(duration=0.1, actuators="rotors"))
    t0 = time.perf_counter()
    simulate_batch(members, config=config)
    dt = time.perf_counter() - t0
    return n * steps / dt


def omp_setting() -> str:
    """``OMP_WAIT_POLICY`` of this process and who set it (the environment or
    ``import quadlab.envs``); it matters for numba's ``omp`` threading layer only.
    """
    value = os.environ.get("OMP_WAIT_POLICY", "unset")
    return f"OMP_WAIT_POLICY={value} (from {quadlab.envs.OMP_WAIT_POLICY_SOURCE})"


def main(argv: list[str] | None = None) -> dict[str, float | str]:
    """Run the benchmark and print its table; returns the rates, ratios and the
    ``OMP_WAIT_POLICY`` setting it ran with.
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1024, help="vehicles (default 1024)")
    ap.add_argument("--steps", type=int, default=300, help="env-steps per vehicle (default 300)")
    ap.add_argument("--single-steps", type=int, default=20,
                    help="steps of the single-environment loop (default 20)")
    ap.add_argument("--threads", type=int, default=None,
                    help="numba threads for all three (default: every core)")
    ap.add_argument("--tiny", action="store_true", help="a few vehicles and steps (for the tests)")
    ap.add_argument("--estimator", choices=("complementary", "ekf"), default=None,
                    help="measure the vector env on this estimator against the truth instead")
    args = ap.parse_args(argv)
    if args.threads is not None:
        import numba

        numba.set_num_threads(args.threads)
    n, steps, single_steps = args.n, args.steps, args.single_steps
    if args.tiny:
        n, steps, single_steps = 32, 5, 2
    if args.estimator is not None:
        return estimator_main(n, steps, args.estimator)
    vec = vector_rate(n, steps)
    single = singles_rate(n, single_steps)
    engine = engine_rate(n, steps)
    out = {"vector": vec, "singles": single, "engine": engine,
           "vector_over_singles": vec / single, "vector_over_engine": vec / engine,
           "omp_wait_policy": omp_setting()}
    import numba

    print(f"quadlab/Hover-v0, N = {n} vehicles, one env-step = one control period (0.01 s, "
          f"10 physics steps), {numba.get_num_threads()} threads, threading layer "
          f"{numba.threading_layer()}, {out['omp_wait_policy']}")
    print(f"  vector env (one compiled call per step)   {vec:12.4g} env-steps/s")
    print(f"  (a) N single envs in a Python loop        {single:12.4g} env-steps/s   "
          f"vector / (a) = {vec / single:.3g}x")
    print(f"  (b) engine batch (simulate_batch, PID)    {engine:12.4g} periods/s     "
          f"vector / (b) = {vec / engine:.3g}x")
    return out


def estimator_main(n: int, steps: int, estimator: str, rounds: int = 3) -> dict[str, float | str]:
    """The vector environment on ``estimator`` against the truth: ``rounds`` alternated runs
    of each, the best of each (the least disturbed by the machine's other jobs).
    """
    import numba

    truth, est = [], []
    options = {"sensors": SENSORS, "estimator": estimator}
    for _ in range(rounds):
        truth.append(vector_rate(n, steps))
        est.append(vector_rate(n, steps, **options))
    vec, vec_e = max(truth), max(est)
    out = {"vector": vec, f"vector_{estimator}": vec_e, f"{estimator}_over_truth": vec_e / vec,
           "omp_wait_policy": omp_setting()}
    print(f"quadlab/Hover-v0, N = {n} vehicles, one env-step = one control period (0.01 s, "
          f"10 physics steps), {numba.get_num_threads()} threads, threading layer "
          f"{numba.threading_layer()}, {out['omp_wait_policy']}; best of {rounds} alternated "
          "runs each")
    print(f"  vector env on the truth                   {vec:12.4g} env-steps/s")
    print(f"  vector env on the {estimator:<13s}          {vec_e:12.4g} env-steps/s   "
          f"{estimator} / truth = {vec_e / vec:.3g}x")
    print("  (sensors: IMU 1 kHz, GPS 10 Hz, barometer 50 Hz, magnetometer 50 Hz)")
    return out


if __name__ == "__main__":
    main()
