"""Benchmark: quadlab's compiled engine against a plain-C loop of the same workload.

Workload: the default position flight of bench_sim.py on quadlab's default plant and settings
(the quaternion plant, ideal actuators, RK4 at 1 kHz, 10 s, the thesis cascade PID plus the
x/y position loop at 100 Hz, fly to (1, 1, 1) m). ``benchmarks/c_loop.c`` is the same loop in
C99 (physics, PID, cascade, mixer, checks; the batch with quadlab's streaming step metrics),
compiled here at run time with the system C compiler (``cc -O3 -march=native -fno-builtin``,
plus ``-std=c99 -ffp-contract=off`` so that it computes quadlab's numbers, and ``-fopenmp``
for the batch). Prints, from one run:

* one flight through ``quadlab.simulate_loop`` (median of repeats after a warm-up) and the
  C loop's single flight (recording every step, as simulate_loop does);
* a batch of N members (mass and inertia drawn +-20 %, the nominal vehicle as the
  controller's model) through ``quadlab.simulate_batch`` on all cores and the C loop's
  OpenMP batch;
* times, vehicle-steps/s, the time ratios quadlab / C, and how far apart the final states are;
* the cold start (``quadlab simulate --no-figures`` in a fresh process with an empty
  ``NUMBA_CACHE_DIR``) and the warm start (the same again with that cache).

The C part is skipped with a message when no C compiler is found. Measure on a quiet
machine: both batches scale badly when other processes load the CPU.

    python benchmarks/bench_engine.py [--repeat 30] [--batch 4000] [--no-cold]
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from quadlab import SimConfig, Vehicle
from quadlab._engine.layout import N_SUMMARY, pack_pid
from quadlab.controllers import thesis_gains
from quadlab.mixer import Mixer
from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.simulation.inputs import ReferenceSchedule
from quadlab.simulation.single import simulate_loop

HERE = Path(__file__).resolve().parent
C_SOURCE = HERE / "c_loop.c"
#: the brief's flags, plus ISO C99 and no FMA contraction (quadlab's compiled core does not
#: contract a * b + c either, so the two compute the same bits)
C_FLAGS = ("-std=c99", "-O3", "-march=native", "-fno-builtin", "-ffp-contract=off", "-fPIC",
           "-shared")
LOOPS = ("x", "y", "z", "roll", "pitch", "yaw")

_D = ctypes.POINTER(ctypes.c_double)
_I64 = ctypes.POINTER(ctypes.c_int64)
_L = ctypes.c_long


# ----------------------------------------------------------------------------- the workload
def workload():
    """The vehicle, gains, references and config of the default position flight."""
    v = Vehicle.preset("benigno2015")
    gains = thesis_gains("ENU").replace(loops=LOOPS)
    refs = ReferenceSchedule(steps={"x": [(0.0, 1.0)], "y": [(0.0, 1.0)], "z": [(0.0, 1.0)]})
    return v, gains, refs, SimConfig(duration=10.0)


def batch_vehicles(n, seed=0):
    """``n`` plants: the thesis vehicle with mass and inertia drawn +-20 % (bench_batch.py)."""
    v = Vehicle.preset("benigno2015")
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        f = 1 + 0.2 * rng.uniform(-1, 1, size=4)
        ixx, iyy = v.Ixx * f[1], v.Iyy * f[2]
        izz = min(v.Izz * f[3], ixx + iyy)  # a physical inertia (triangle inequality)
        out.append(v.replace(m=v.m * f[0], Ixx=ixx, Iyy=iyy, Izz=izz))
    return out


# ----------------------------------------------------------------------------- packing
@dataclass
class CInputs:
    """The C loop's arrays (see the layout comment of c_loop.c); per-member arrays have a
    leading member axis.
    """

    plant: np.ndarray
    mix: np.ndarray
    act: np.ndarray
    ctrl: np.ndarray
    pid: np.ndarray
    active: np.ndarray
    ref: np.ndarray
    lim: np.ndarray
    env: np.ndarray
    x0: np.ndarray
    k0m: np.ndarray
    refm: np.ndarray
    dt: float
    n_sub: int
    n_ctrl: int


def _plant_row(v: Vehicle, config: SimConfig):
    sigma = 1.0  # ENU
    jr = v.Jr if config.rotor_gyroscopic else 0.0
    plant = [v.m, v.g, v.l, v.Ixx, v.Iyy, v.Izz, sigma, 1.0 / v.m, 1.0 / v.Ixx, 1.0 / v.Iyy,
             1.0 / v.Izz, jr]
    mixer = Mixer(v, "ENU")
    mix = np.concatenate([mixer.matrix.ravel(), mixer.inverse.ravel()])
    rotors = config.actuators == "rotors"
    tau = (v.motor_tau if config.motor_tau is None else config.motor_tau) if rotors else 0.0
    act = [1.0 if rotors else 0.0, v.w_min**2, v.w_max**2 if math.isfinite(v.w_max) else np.inf,
           tau]
    return plant, mix, act


def pack(vehicles, gains, refs, config, controller_vehicle=None):
    """The C loop's inputs for plants ``vehicles`` flown with ``gains`` to the (constant,
    from t = 0) references ``refs``, from rest at the origin, ENU. Public quadlab API only.
    """
    for name, steps in refs.steps.items():
        if any(t > 0.0 for t, _ in steps):
            raise ValueError(f"the C loop holds constant references; {name} steps later")
    ref = np.array(refs.initial, dtype=float)
    for name, steps in refs.steps.items():
        ref[("x", "y", "z", "phi", "theta", "psi").index(name)] = steps[-1][1]
    rows = [_plant_row(v, config) for v in vehicles]
    ctrl = []
    for v in vehicles:
        cv = controller_vehicle or v
        ctrl.append([1.0 if gains.tilt_compensation else 0.0, gains.tilt_max, cv.m, cv.g])
    pid = np.zeros((6, 13))
    for i, name in enumerate(LOOPS):
        g = gains.loop(name)
        pid[i] = pack_pid(g)  # the engine's PID row, the order c_loop.c reads
    active = np.array([1 if name in gains.loops else 0 for name in LOOPS], dtype=np.int64)
    lim = np.array([config.max_position, config.max_speed, config.max_rate,
                    math.cos(config.max_tilt), config.tilt_dwell, config.max_body_rate,
                    config.max_distance])
    # streaming metrics as simulate_batch: from t = 0 (references constant), roll and pitch
    # not measured with the position loop on
    pos = "x" in gains.loops
    k0m = np.array([-1.0 if pos and c in (3, 4) else 0.0 for c in range(6)])
    return CInputs(
        plant=np.array([r[0] for r in rows]), mix=np.array([r[1] for r in rows]),
        act=np.array([r[2] for r in rows]), ctrl=np.array(ctrl), pid=pid, active=active,
        ref=ref, lim=lim, env=np.zeros(8), x0=np.zeros(12), k0m=k0m, refm=ref.copy(),
        dt=config.dt, n_sub=config.n_sub, n_ctrl=config.n_ctrl)


# ----------------------------------------------------------------------------- the C loop
def find_cc():
    """The system C compiler, or None."""
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") \
        or shutil.which("clang")


class CLoop:
    """``c_loop.c`` compiled into a shared library in ``workdir`` and loaded with ctypes."""

    def __init__(self, workdir, openmp=True, libm_atan2=False, cc=None):
        cc = cc or find_cc()
        if cc is None:
            raise RuntimeError("no C compiler found (cc, gcc, clang or $CC)")
        tag = ("omp" if openmp else "serial") + ("-libm" if libm_atan2 else "")
        self.path = Path(workdir) / f"c_loop-{tag}.so"
        flags = [*C_FLAGS, *(["-fopenmp"] if openmp else []),
                 *(["-DQL_LIBM_ATAN2"] if libm_atan2 else [])]
        self.command = [cc, *flags, str(C_SOURCE), "-o", str(self.path), "-lm"]
        out = subprocess.run(self.command, capture_output=True, text=True)
        if out.returncode != 0:
            raise RuntimeError(f"{' '.join(self.command)} failed:\n{out.stderr}")
        lib = ctypes.CDLL(str(self.path))
        lib.ql_single.restype = ctypes.c_int
        lib.ql_single.argtypes = [_D] * 5 + [_I64] + [_D] * 4 + [ctypes.c_double, _L, _L, _D,
                                                                 ctypes.POINTER(_L), _D]
        lib.ql_batch.restype = None
        lib.ql_batch.argtypes = [_L] + [_D] * 5 + [_I64] + [_D] * 4 + [ctypes.c_double, _L, _L,
                                                                       _D, _D, _D]
        self.lib = lib
        self.openmp = bool(lib.ql_openmp())

    @staticmethod
    def _p(a):
        return a.ctypes.data_as(_D)

    def single(self, c: CInputs, record=True):
        """One flight (member 0 of ``c``): ``(status, k_end, final state, records or None)``."""
        p = self._p
        xf = np.zeros(12)
        kend = _L(0)
        rec = np.zeros((c.n_ctrl * c.n_sub + 1, 35)) if record else None
        status = self.lib.ql_single(
            p(c.plant[0]), p(c.mix[0]), p(c.act[0]), p(c.ctrl[0]), p(c.pid),
            c.active.ctypes.data_as(_I64), p(c.ref), p(c.lim), p(c.env), p(c.x0), c.dt,
            c.n_sub, c.n_ctrl, p(xf), ctypes.byref(kend),
            p(rec) if record else ctypes.cast(None, _D))
        return status, kend.value, xf, rec

    def batch(self, c: CInputs):
        """Every member of ``c``: the summary rows (N x 79, quadlab's summary layout)."""
        p = self._p
        n = c.plant.shape[0]
        out = np.zeros((n, N_SUMMARY))
        self.lib.ql_batch(n, p(c.plant), p(c.mix), p(c.act), p(c.ctrl), p(c.pid),
                          c.active.ctypes.data_as(_I64), p(c.ref), p(c.lim), p(c.env),
                          p(c.x0), c.dt, c.n_sub, c.n_ctrl, p(c.k0m), p(c.refm), p(out))
        return out


# ----------------------------------------------------------------------------- timing
def median_time(fn, repeat, warmup=2):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def start_time(cache_dir, out_dir):
    """Wall time of ``quadlab simulate --no-figures`` in a fresh process with this cache."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir), MPLBACKEND="Agg")
    exe = Path(sys.executable).with_name("quadlab")
    cmd = ([str(exe)] if exe.exists() else [sys.executable, "-m", "quadlab.cli"])
    t0 = time.perf_counter()
    subprocess.run([*cmd, "simulate", "--no-figures", "--out", str(out_dir)], env=env,
                   check=True, capture_output=True)
    return time.perf_counter() - t0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=30, help="single flights timed")
    parser.add_argument("--batch", type=int, default=4000, help="batch members N")
    parser.add_argument("--batch-repeat", type=int, default=3, help="batches timed")
    parser.add_argument("--no-cold", action="store_true", help="skip the cold/warm start")
    args = parser.parse_args(argv)

    import numba

    cores = numba.config.NUMBA_NUM_THREADS
    v, gains, refs, cfg = workload()
    steps = cfg.n_ctrl * cfg.n_sub
    n = args.batch
    vehicles = batch_vehicles(n)
    members = [BatchMember(pv, gains, refs, controller_vehicle=v) for pv in vehicles]
    print(f"engine benchmark: {cfg.duration:g} s, {cfg.integrator.upper()} @ "
          f"{cfg.physics_hz:g} Hz, plant '{cfg.model}', actuators '{cfg.actuators}', cascade "
          f"PID + position loop @ {cfg.control_hz:g} Hz; {cores} cores "
          f"(load average now {os.getloadavg()[0]:.2f})")

    rows = []  # (label, quadlab s, C s, vehicle-steps)
    res = simulate_loop(v, gains, refs, config=cfg)
    t_q1, _ = median_time(lambda: simulate_loop(v, gains, refs, config=cfg), args.repeat)
    numba.set_num_threads(cores)
    simulate_batch(members[:32], config=cfg)  # warm up
    tb = []
    for _ in range(args.batch_repeat):
        t0 = time.perf_counter()
        bres = simulate_batch(members, config=cfg)
        tb.append(time.perf_counter() - t0)
    t_qb = statistics.median(tb)

    cc = find_cc()
    t_c1 = t_cb = None
    notes = []
    if cc is None:
        print("  no C compiler found (cc, gcc, clang or $CC): the C baseline is skipped")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            try:
                loop = CLoop(tmp, openmp=True, cc=cc)
            except RuntimeError:
                loop = CLoop(tmp, openmp=False, cc=cc)
                notes.append("-fopenmp failed: the C batch runs on one thread")
            print(f"  C: {' '.join(loop.command[:-4])} (OpenMP: {loop.openmp})")
            ci1 = pack([v], gains, refs, cfg)
            st, _, xf_c, _ = loop.single(ci1)
            d1 = float(np.abs(xf_c - res.x[-1]).max())
            t_c1, _ = median_time(lambda: loop.single(ci1), args.repeat)
            cib = pack(vehicles, gains, refs, cfg, controller_vehicle=v)
            loop.batch(pack(vehicles[:32], gains, refs, cfg, controller_vehicle=v))
            tcb = []
            for _ in range(args.batch_repeat):
                t0 = time.perf_counter()
                summ = loop.batch(cib)
                tcb.append(time.perf_counter() - t0)
            t_cb = statistics.median(tcb)
            db = float(np.abs(summ[:, 7:19] - bres.final_state).max())
            same_status = bool(np.all(summ[:, 0] == bres.status))
            notes.append(f"final states quadlab vs C: single {d1:.1e}, batch max over "
                         f"{n} members {db:.1e}; statuses equal: {same_status} (C single "
                         f"status {st})")
    rows.append(("single flight (simulate_loop)", t_q1, t_c1, steps))
    rows.append((f"batch N = {n}, {cores} threads", t_qb, t_cb, n * steps))

    print(f"  {'':34} {'quadlab':>11} {'C':>11} {'quadlab/C':>10} "
          f"{'quadlab steps/s':>16} {'C steps/s':>11}")
    for label, tq, tc, ns in rows:
        unit, scale = ("ms", 1e3) if tq < 1.0 else ("s", 1.0)
        c_txt = f"{tc * scale:8.3f} {unit:2}" if tc else f"{'-':>11}"
        ratio = f"{tq / tc:9.2f}x" if tc else f"{'-':>10}"
        c_rate = f"{ns / tc:11.3e}" if tc else f"{'-':>11}"
        print(f"  {label:34} {tq * scale:8.3f} {unit:2} {c_txt} {ratio} {ns / tq:16.3e} "
              f"{c_rate}")
    print("  targets (time quadlab/C): single <= 2.0x (aim 1.5x); batch <= 1.0x (aim 0.5x, "
          "i.e. 2x the C throughput)")
    print("  (quadlab's times include its Python set-up: simulate_loop's checks, packing and "
          "result; simulate_batch's packing of the members; the C times are the ctypes call "
          "on packed arrays)")
    for note in notes:
        print(f"  {note}")
    if not args.no_cold:
        with tempfile.TemporaryDirectory() as tmp:
            cache, out = Path(tmp) / "numba-cache", Path(tmp) / "out"
            cold = start_time(cache, out)
            warm = start_time(cache, out)
        print(f"  quadlab simulate --no-figures, fresh process: cold (empty NUMBA_CACHE_DIR) "
              f"{cold:.1f} s, warm (same cache again) {warm:.2f} s")


if __name__ == "__main__":
    main()
