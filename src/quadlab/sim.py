"""Fixed-step closed-loop simulation with a compiled (numba) core.

The physics is integrated at ``physics_hz`` (default 1 kHz) with RK4 (or RK2,
explicit Euler); the controller runs at ``control_hz`` (default 100 Hz) and its
command is held between control instants (zero-order hold). With the built-in
cascaded PID the whole loop runs compiled; a user's Python controller (any
object with ``reset()`` and ``step(t, x, reference)``) is called at the control
rate while the physics between control instants stays compiled.

Actuators: ``"ideal"`` applies ``U`` as commanded (the thesis's set-up); the
rotor speeds the mixer would need are still recorded, and ``saturated`` marks
where they exceed ``[w_min, w_max]``. ``"rotors"`` sends ``U`` through the
mixer, clips each rotor to its limits (``saturated`` then marks the clipped
rotors) and applies an optional first-order motor lag ``motor_tau`` (the rotor
speed follows its command exactly as ``w += (w_cmd - w)(1 - exp(-dt/tau))`` per
physics step, held over the step).

A simulation that produces NaN, diverges or leaves its bounds stops early and
says so in :attr:`SimResult.status` and :attr:`SimResult.message`; it never
raises from inside the compiled loop.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from .controllers.base import REFERENCE_NAMES, Controller
from .controllers.cascade import CascadeGains, cascade_step
from .frames import INPUT_NAMES, STATE_NAMES, check_frame
from .mixer import mixing_matrix, rotor_command_core
from .model import dynamics_el_core, dynamics_ne_core, vehicle_params
from .vehicle import Vehicle

__all__ = [
    "SimStatus",
    "SimResult",
    "SimConfig",
    "ReferenceSchedule",
    "simulate_loop",
    "INTEGRATORS",
    "ACTUATORS",
    "integrate_step",
]

#: Fixed-step integrators.
INTEGRATORS = ("euler", "rk2", "rk4")
#: Actuator models.
ACTUATORS = ("ideal", "rotors")
_MODELS = ("euler-lagrange", "newton-euler")

# status codes of the compiled loop
_OK, _NAN, _DIVERGED, _OUT, _GIMBAL, _CTRL = 0, 1, 2, 3, 4, 5


class SimStatus(enum.Enum):
    """How a simulation ended."""

    COMPLETED = "completed"
    DIVERGED = "diverged"
    NAN = "nan"
    OUT_OF_BOUNDS = "out of bounds"


@njit(cache=True, error_model="numpy", inline="always")
def _f(x, u, p, out, model):
    if model == 0:
        return dynamics_el_core(x, u, p, out)
    return dynamics_ne_core(x, u, p, out)


@njit(cache=True, error_model="numpy", inline="always")
def integrate_step(x, u, p, dt, method, model, k1, k2, k3, k4, tmp):
    """Advance ``x`` in place by one step ``dt`` with ``u`` held constant.

    ``method``: 0 explicit Euler, 1 RK2 (explicit midpoint), 2 RK4. ``k1..k4`` and
    ``tmp`` are scratch arrays of the 12 states (separate arrays rather than rows of
    one 2-D array: taking row views costs reference counting in every step). The
    right-hand side is the quadrotor model when ``model`` is 0 (Euler-Lagrange) or
    1 (Newton-Euler). Returns ``|cos(theta)|`` at the start of the step (the model
    computes it anyway; the simulator uses it to detect gimbal lock).
    """
    cth = abs(_f(x, u, p, k1, model))
    if method == 0:
        for i in range(12):
            x[i] += dt * k1[i]
        return cth
    if method == 1:
        for i in range(12):
            tmp[i] = x[i] + 0.5 * dt * k1[i]
        _f(tmp, u, p, k2, model)
        for i in range(12):
            x[i] += dt * k2[i]
        return cth
    for i in range(12):
        tmp[i] = x[i] + 0.5 * dt * k1[i]
    _f(tmp, u, p, k2, model)
    for i in range(12):
        tmp[i] = x[i] + 0.5 * dt * k2[i]
    _f(tmp, u, p, k3, model)
    for i in range(12):
        tmp[i] = x[i] + dt * k3[i]
    _f(tmp, u, p, k4, model)
    c = dt / 6.0
    for i in range(12):
        x[i] += c * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    return cth


@njit(cache=True, error_model="numpy", inline="always")
def _check(x, bounds):
    for i in range(12):
        if not math.isfinite(x[i]):
            return _NAN
    if abs(x[0]) > bounds[0] or abs(x[2]) > bounds[0] or abs(x[4]) > bounds[0]:
        return _OUT
    if abs(x[1]) > bounds[1] or abs(x[3]) > bounds[1] or abs(x[5]) > bounds[1]:
        return _DIVERGED
    if abs(x[7]) > bounds[2] or abs(x[9]) > bounds[2] or abs(x[11]) > bounds[2]:
        return _DIVERGED
    return _OK


@njit(cache=True, error_model="numpy", inline="always")
def _command_rotors(u_cmd, act, M, Minv, w_cmd, sat):
    return rotor_command_core(u_cmd, Minv, act[1], act[2], w_cmd, sat, act[0] == 1.0)


# Columns of the record array: t, x (12), u applied (4), u commanded (4), w (4), sat (4), ref (6)
C_T, C_X, C_UA, C_UC, C_W, C_S, C_R = 0, 1, 13, 17, 21, 25, 29
N_COLS = 35


@njit(cache=True, error_model="numpy", inline="always")
def _record(REC, k, dt, x, u_app, u_cmd, w, sat, ref6):
    REC[k, C_T] = k * dt
    for i in range(12):
        REC[k, C_X + i] = x[i]
    for i in range(4):
        REC[k, C_UA + i] = u_app[i]
        REC[k, C_UC + i] = u_cmd[i]
        REC[k, C_W + i] = w[i]
        REC[k, C_S + i] = sat[i]
    for i in range(6):
        REC[k, C_R + i] = ref6[i]


@njit(cache=True, error_model="numpy", inline="always")
def run_interval(x, u_cmd, p, dt, n_sub, method, model, act, M, w_cmd, w_state, ref6, sat,
                 k0, REC, bounds, u_app, scratch):
    """Integrate ``n_sub`` physics steps from step index ``k0``, recording each in ``REC``.

    ``scratch`` is a (5, 12) work array (allocated once by the caller).
    Returns ``(status, k)``: the status code and the index of the last valid record.
    """
    k1 = scratch[0]
    k2 = scratch[1]
    k3 = scratch[2]
    k4 = scratch[3]
    tmp = scratch[4]
    decay = 0.0
    if act[3] > 0.0:
        decay = math.exp(-dt / act[3])
    for j in range(n_sub):
        k = k0 + j
        if act[0] == 1.0:
            for i in range(4):
                u_app[i] = 0.0
            for r in range(4):
                wk = w_state[r]
                for i in range(4):
                    u_app[i] += M[i, r] * wk * wk
        else:
            for i in range(4):
                u_app[i] = u_cmd[i]
        _record(REC, k, dt, x, u_app, u_cmd, w_state if act[0] == 1.0 else w_cmd, sat, ref6)
        if integrate_step(x, u_app, p, dt, method, model, k1, k2, k3, k4, tmp) < 1e-3:
            return _GIMBAL, k
        if act[0] == 1.0:
            for i in range(4):
                w_state[i] = w_cmd[i] + (w_state[i] - w_cmd[i]) * decay
        status = _check(x, bounds)
        if status != _OK:
            return status, k
    return _OK, k0 + n_sub - 1


@njit(cache=True, error_model="numpy", inline="always")
def _eval_ref(t, ref0, ref_t, ref_v, ref_n, out):
    for c in range(6):
        val = ref0[c]
        for j in range(ref_n[c]):
            if t + 1e-9 >= ref_t[c, j]:
                val = ref_v[c, j]
        out[c] = val


@njit(cache=True, error_model="numpy")
def _eval_refs(n_ctrl, h, ref0, ref_t, ref_v, ref_n, out):
    """References at every control instant ``i h`` into ``out`` (n_ctrl x 6)."""
    for i in range(n_ctrl):
        _eval_ref(i * h, ref0, ref_t, ref_v, ref_n, out[i])


@njit(cache=True, error_model="numpy")
def _python_interval(x, u_new, p, dt, n_sub, method, model, act, M, Minv, w_cmd, w_state, ref6,
                     sat, k0, REC, bounds, u_app, scratch, u_cmd):
    """One control interval for a Python controller: rotor commands, then the physics."""
    for i in range(4):
        u_cmd[i] = u_new[i]
    _command_rotors(u_cmd, act, M, Minv, w_cmd, sat)
    return run_interval(x, u_cmd, p, dt, n_sub, method, model, act, M, w_cmd, w_state, ref6,
                        sat, k0, REC, bounds, u_app, scratch)


@njit(cache=True, error_model="numpy")
def run_builtin(x0, p, dt, n_sub, n_ctrl, method, model, act, M, Minv, w0, ref0, ref_t, ref_v,
                ref_n, cp, active, opts, bounds, REC):
    """The whole closed loop with the built-in cascade, compiled. Returns (status, k)."""
    x = x0.copy()
    cstate = np.zeros((6, 3))
    w_state = w0.copy()
    w_cmd = w0.copy()
    sat = np.zeros(4, dtype=np.int64)
    u_cmd = np.zeros(4)
    u_app = np.zeros(4)
    ref = np.zeros(6)
    ref6 = np.zeros(6)
    att = np.zeros(2)
    scratch = np.empty((5, 12))
    m = p[0]
    g = p[1]
    sigma = p[6]
    for i in range(n_ctrl):
        t = i * n_sub * dt
        _eval_ref(t, ref0, ref_t, ref_v, ref_n, ref)
        cascade_step(x, ref, cp, active, opts, cstate, m, g, sigma, u_cmd, att)
        for c in range(6):
            ref6[c] = ref[c]
        ref6[3] = att[0]
        ref6[4] = att[1]
        _command_rotors(u_cmd, act, M, Minv, w_cmd, sat)
        status, k = run_interval(x, u_cmd, p, dt, n_sub, method, model, act, M, w_cmd,
                                 w_state, ref6, sat, i * n_sub, REC, bounds, u_app, scratch)
        if status != 0:
            return status, k
    kf = n_ctrl * n_sub
    _record(REC, kf, dt, x, u_app, u_cmd, w_state if act[0] == 1.0 else w_cmd, sat, ref6)
    return 0, kf


# --------------------------------------------------------------------------- Python side
@dataclass(frozen=True)
class ReferenceSchedule:
    """Piecewise-constant references: ``initial`` values, then steps at given times.

    Attributes
    ----------
    initial : tuple of 6 float
        Values before the first step, order ``[x, y, z, phi, theta, psi]`` (m, rad).
    steps : dict
        Channel name -> sequence of ``(time_s, value)``; a value holds from its time on.
    """

    initial: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    steps: dict[str, tuple[tuple[float, float], ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.initial) != 6 or not all(math.isfinite(v) for v in self.initial):
            raise ValueError(
                "reference 'initial' must be 6 finite numbers [x, y, z, phi, theta, psi]"
            )
        clean = {}
        for name, seq in self.steps.items():
            if name not in REFERENCE_NAMES:
                raise ValueError(
                    f"unknown reference channel {name!r}; channels: {', '.join(REFERENCE_NAMES)}"
                )
            pairs = tuple((float(t), float(v)) for t, v in seq)
            times = [t for t, _ in pairs]
            if any(not (math.isfinite(t) and math.isfinite(v)) for t, v in pairs):
                raise ValueError(f"reference '{name}': times and values must be finite")
            if any(t < 0 for t in times) or times != sorted(times):
                raise ValueError(f"reference '{name}': step times must be >= 0 and increasing")
            clean[name] = pairs
        object.__setattr__(self, "steps", clean)

    def arrays(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """``(ref0, ref_t, ref_v, ref_n)`` for the compiled loop."""
        kmax = max([len(s) for s in self.steps.values()] + [1])
        ref_t = np.zeros((6, kmax))
        ref_v = np.zeros((6, kmax))
        ref_n = np.zeros(6, dtype=np.int64)
        for name, pairs in self.steps.items():
            c = REFERENCE_NAMES.index(name)
            ref_n[c] = len(pairs)
            for j, (t, v) in enumerate(pairs):
                ref_t[c, j] = t
                ref_v[c, j] = v
        return np.array(self.initial, dtype=float), ref_t, ref_v, ref_n

    def at(self, t: float) -> NDArray[np.float64]:
        """The reference vector at time ``t``."""
        out = np.zeros(6)
        _eval_ref(float(t), *self.arrays(), out)
        return out


@dataclass(frozen=True)
class SimConfig:
    """Numerical and actuator settings of one simulation.

    Attributes
    ----------
    duration : float
        Simulated time, s (a whole number of control periods).
    physics_hz, control_hz : float
        Integration and control rates, Hz; ``physics_hz`` must be a whole multiple.
    integrator : str
        "rk4" (default), "rk2" or "euler".
    model : str
        Right-hand side: "newton-euler" (default: cheaper, no 3x3 solve) or
        "euler-lagrange" (the thesis's route). The two agree to 1e-12 on random
        states (``tests/test_model.py``) and the simulator's tests compare both.
    actuators : str
        "ideal" (U applied as commanded, the thesis's set-up) or "rotors".
    motor_tau : float or None
        Motor time constant, s (None: the vehicle's); needs ``actuators="rotors"``.
    max_position, max_speed, max_rate : float
        Stop limits: |position| (m, "out of bounds"), |velocity| (m/s) and |Euler
        rate| (rad/s) ("diverged").
    """

    duration: float = 10.0
    physics_hz: float = 1000.0
    control_hz: float = 100.0
    integrator: str = "rk4"
    model: str = "newton-euler"
    actuators: str = "ideal"
    motor_tau: float | None = None
    max_position: float = 1e3
    max_speed: float = 1e3
    max_rate: float = 1e3

    def __post_init__(self) -> None:
        for name in ("duration", "physics_hz", "control_hz", "max_position", "max_speed",
                     "max_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"simulation '{name}' must be a finite number > 0, got {v!r}")
        ratio = self.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"physics_hz ({self.physics_hz:g}) must be a whole multiple of control_hz "
                f"({self.control_hz:g})"
            )
        n = self.duration * self.control_hz
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ValueError(
                f"duration ({self.duration:g} s) must be a whole number of control periods "
                f"(1/control_hz = {1 / self.control_hz:g} s)"
            )
        if self.integrator not in INTEGRATORS:
            raise ValueError(
                f"integrator must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}"
            )
        if self.model not in _MODELS:
            raise ValueError(f"model must be one of {', '.join(_MODELS)}, got {self.model!r}")
        if self.actuators not in ACTUATORS:
            raise ValueError(
                f"actuators must be one of {', '.join(ACTUATORS)}, got {self.actuators!r}"
            )
        if self.motor_tau is not None:
            if not (math.isfinite(self.motor_tau) and self.motor_tau >= 0):
                raise ValueError(f"motor_tau must be >= 0 s, got {self.motor_tau!r}")
            if self.motor_tau > 0 and self.actuators != "rotors":
                raise ValueError("a motor lag (motor_tau > 0) needs actuators = 'rotors'")

    @property
    def n_sub(self) -> int:
        """Physics steps per control period."""
        return int(round(self.physics_hz / self.control_hz))

    @property
    def n_ctrl(self) -> int:
        """Control periods in the run."""
        return int(round(self.duration * self.control_hz))

    @property
    def dt(self) -> float:
        """Physics step, s."""
        return 1.0 / self.physics_hz


@dataclass
class SimResult:
    """The outcome of one simulation, sampled at the physics rate.

    Attributes
    ----------
    t : numpy.ndarray, shape (n,)
        Time, s.
    x : numpy.ndarray, shape (n, 12)
        State, thesis order (:data:`quadlab.STATE_NAMES`).
    u : numpy.ndarray, shape (n, 4)
        Inputs applied to the model over ``[t_k, t_k+1)``: U1 N, U2 N, U3 N, U4 N m.
    u_cmd : numpy.ndarray, shape (n, 4)
        Controller commands (held between control instants).
    w : numpy.ndarray, shape (n, 4)
        Rotor speeds, rad/s (with ideal actuators: the speeds the mixer would need,
        floored at 0).
    saturated : numpy.ndarray of bool, shape (n, 4)
        Rotors clipped (``"rotors"``) or that would be (``"ideal"``).
    reference : numpy.ndarray, shape (n, 6)
        References ``[x, y, z, phi, theta, psi]`` in force; phi/theta are the
        set-points actually used (from the position loop when it is on).
    status : SimStatus
    message : str
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    u_cmd: NDArray[np.float64]
    w: NDArray[np.float64]
    saturated: NDArray[np.bool_]
    reference: NDArray[np.float64]
    status: SimStatus
    message: str
    vehicle: Vehicle
    frame: str
    config: SimConfig
    name: str = "simulation"
    position_loop: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True if the run completed."""
        return self.status is SimStatus.COMPLETED

    #: loop name -> (reference column, state column)
    LOOP_CHANNELS = {"x": (0, 0), "y": (1, 2), "z": (2, 4), "roll": (3, 6), "pitch": (4, 8),
                     "yaw": (5, 10)}

    def metrics(self) -> dict[str, Any]:
        """Step metrics per loop (``x, y, z, roll, pitch, yaw``), from the last reference step.

        Loops whose reference never changes get NaN for the relative criteria.
        """
        from .metrics import step_metrics

        out = {}
        for loop, (rc, sc) in self.LOOP_CHANNELS.items():
            r = self.reference[:, rc]
            y = self.x[:, sc]
            changes = np.nonzero(np.abs(np.diff(r)) > 0)[0]
            if changes.size == 0 or (loop in ("roll", "pitch") and self.position_loop):
                k0 = 0  # a set-point that moves continuously is measured from t = 0
            else:
                k0 = int(changes[-1] + 1)
            initial = float(y[k0])
            out[loop] = step_metrics(self.t[k0:] - self.t[k0], y[k0:], float(r[-1]),
                                     initial=initial)
        return out

    def peak_commands(self) -> dict[str, dict[str, float]]:
        """Largest |command| per input next to what the rotors can deliver."""
        M = mixing_matrix(self.vehicle, self.frame)
        lo, hi = self.vehicle.w_min**2, self.vehicle.w_max**2
        out = {}
        for i, name in enumerate(INPUT_NAMES):
            row = M[i]
            upper = float(np.sum(np.where(row > 0, row * hi, row * lo)))
            lower = float(np.sum(np.where(row > 0, row * lo, row * hi)))
            out[name] = {
                "peak_abs": float(np.max(np.abs(self.u_cmd[:, i]))) if len(self.t) else 0.0,
                "rotor_max": upper,
                "rotor_min": lower,
            }
        return out

    def saturation_fraction(self) -> float:
        """Fraction of samples with at least one rotor saturated (or needing to be)."""
        return float(np.mean(self.saturated.any(axis=1))) if len(self.t) else 0.0

    def columns(self) -> tuple[list[str], NDArray[np.float64]]:
        """Column names and the 2-D array behind :meth:`to_csv` / :meth:`to_dataframe`."""
        names = (
            ["t"] + list(STATE_NAMES) + list(INPUT_NAMES)
            + [f"{n}_cmd" for n in INPUT_NAMES] + [f"w{k}" for k in range(1, 5)]
            + [f"sat{k}" for k in range(1, 5)] + [f"ref_{n}" for n in REFERENCE_NAMES]
        )  # fmt: skip
        data = np.column_stack(
            [self.t, self.x, self.u, self.u_cmd, self.w, self.saturated.astype(float),
             self.reference]
        )
        return names, data

    def to_csv(self, path: str | Path) -> Path:
        """Write the time series as CSV (SI units; header names the columns)."""
        names, data = self.columns()
        path = Path(path)
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
        return path

    def to_dataframe(self) -> Any:
        """The time series as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("to_dataframe() needs pandas: pip install pandas") from exc
        names, data = self.columns()
        return pd.DataFrame(data, columns=names)


_MESSAGES = {
    _NAN: (SimStatus.NAN, "the state became NaN or infinite"),
    _DIVERGED: (SimStatus.DIVERGED, "a velocity or Euler rate exceeded its limit"),
    _OUT: (SimStatus.OUT_OF_BOUNDS, "the position left the bounds"),
    _GIMBAL: (SimStatus.OUT_OF_BOUNDS,
              "the pitch reached +-90 deg, where the Euler-angle model is singular"),
}


def _prepare(vehicle: Vehicle, frame: str, config: SimConfig, x0: Any):
    frame = check_frame(frame)
    p = vehicle_params(vehicle, frame)
    x0 = np.zeros(12) if x0 is None else np.asarray(x0, dtype=float).copy()
    if x0.shape != (12,) or not np.all(np.isfinite(x0)):
        raise ValueError("initial state must be 12 finite numbers in the thesis order")
    M = mixing_matrix(vehicle, frame)
    Minv = np.linalg.inv(M)
    tau = vehicle.motor_tau if config.motor_tau is None else config.motor_tau
    if config.actuators != "rotors":
        tau = 0.0
    act = np.array([1.0 if config.actuators == "rotors" else 0.0, vehicle.w_min**2,
                    vehicle.w_max**2 if math.isfinite(vehicle.w_max) else np.inf, tau])
    w0 = np.sqrt(np.clip(Minv @ np.array([vehicle.m * vehicle.g, 0, 0, 0]), 0, None))
    bounds = np.array([config.max_position, config.max_speed, config.max_rate])
    n = config.n_ctrl * config.n_sub + 1
    rec = np.zeros((n, N_COLS))
    method = INTEGRATORS.index(config.integrator)
    model = _MODELS.index(config.model)
    return frame, p, x0, M, Minv, act, w0, bounds, rec, method, model


def _finish(status: int, k: int, rec, vehicle, frame, config, name, extra_msg=""):
    n = k + 1
    T = rec[:, C_T]
    if status == _OK:
        st, msg = SimStatus.COMPLETED, f"completed {config.duration:g} s"
    elif status == _CTRL:
        st, msg = SimStatus.NAN, extra_msg
    else:
        st, what = _MESSAGES[status]
        msg = (f"stopped at t = {T[k] + config.dt:.4g} s: {what}"
               f"{' (' + extra_msg + ')' if extra_msg else ''}; the closed loop is probably "
               f"unstable (check the gains and their signs for the frame)")
    # views, not copies: the record arrays belong to this result alone
    rec = rec[:n]
    return SimResult(rec[:, C_T], rec[:, C_X:C_X + 12], rec[:, C_UA:C_UA + 4],
                     rec[:, C_UC:C_UC + 4], rec[:, C_W:C_W + 4], rec[:, C_S:C_S + 4] != 0.0,
                     rec[:, C_R:C_R + 6], st, msg, vehicle, frame, config, name)


def simulate_loop(
    vehicle: Vehicle,
    controller: CascadeGains | Controller,
    references: ReferenceSchedule | None = None,
    *,
    frame: str = "ENU",
    config: SimConfig | None = None,
    x0: Any = None,
    name: str = "simulation",
) -> SimResult:
    """Simulate the closed loop of ``vehicle`` with a controller.

    Parameters
    ----------
    vehicle : Vehicle
    controller : CascadeGains or Controller
        Built-in cascade gains (run compiled) or any object with ``reset()`` and
        ``step(t, x, reference) -> U`` (called from Python at the control rate).
    references : ReferenceSchedule, optional
        Defaults to holding the initial state's position and heading.
    frame : {"ENU", "NED"}
    config : SimConfig, optional
    x0 : array_like, shape (12,), optional
        Initial state (default: at rest at the origin, level).
    name : str
        Label carried by the result.

    Returns
    -------
    SimResult
    """
    config = config or SimConfig()
    frame, p, x0, M, Minv, act, w0, bounds, rec, method, model = _prepare(
        vehicle, frame, config, x0
    )
    if references is None:
        references = ReferenceSchedule(initial=(x0[0], x0[2], x0[4], 0.0, 0.0, x0[10]))
    ref0, ref_t, ref_v, ref_n = references.arrays()
    dt, n_sub, n_ctrl = config.dt, config.n_sub, config.n_ctrl
    if isinstance(controller, CascadeGains):
        if abs(controller.h - 1.0 / config.control_hz) > 1e-12:
            raise ValueError(
                f"the PID sample time h = {controller.h:g} s differs from the control period "
                f"1/control_hz = {1 / config.control_hz:g} s"
            )
        cp, active, opts = controller.param_arrays()
        status, k = run_builtin(x0, p, dt, n_sub, n_ctrl, method, model, act, M, Minv, w0,
                                ref0, ref_t, ref_v, ref_n, cp, active, opts, bounds, rec)
        result = _finish(status, k, rec, vehicle, frame, config, name)
        result.position_loop = "x" in controller.loops
        return result
    if not isinstance(controller, Controller):
        raise TypeError(
            "controller must be CascadeGains or an object with reset() and "
            f"step(t, x, reference); got {type(controller).__name__}"
        )
    return _simulate_python(controller, vehicle, frame, config, name, p, x0, M, Minv, act, w0,
                            bounds, rec, method, model, ref0, ref_t, ref_v, ref_n)


def _simulate_python(controller, vehicle, frame, config, name, p, x0, M, Minv, act, w0, bounds,
                     rec, method, model, ref0, ref_t, ref_v, ref_n):
    dt, n_sub, n_ctrl = config.dt, config.n_sub, config.n_ctrl
    controller.reset()
    x = x0.copy()
    w_state, w_cmd = w0.copy(), w0.copy()
    sat = np.zeros(4, dtype=np.int64)
    u_app = np.zeros(4)
    ref6 = np.zeros(6)
    u_cmd = np.zeros(4)
    scratch = np.zeros((5, 12))
    refs = np.empty((n_ctrl, 6))
    _eval_refs(n_ctrl, n_sub * dt, ref0, ref_t, ref_v, ref_n, refs)
    isfinite = math.isfinite
    has_att = hasattr(controller, "attitude_reference")
    for i in range(n_ctrl):
        t = i * n_sub * dt
        ref = refs[i]
        try:
            out = np.asarray(controller.step(t, x.copy(), ref.copy()), dtype=float)
        except Exception as exc:  # a user's controller failing is reported, not hidden
            raise RuntimeError(
                f"controller {type(controller).__name__}.step failed at t = {t:g} s: {exc}"
            ) from exc
        if out.shape != (4,) or not isfinite(out[0] + out[1] + out[2] + out[3]):
            k = i * n_sub
            _record(rec, k, dt, x, u_app, u_cmd, w_state if act[0] == 1.0 else w_cmd, sat, ref6)
            return _finish(_CTRL, k, rec, vehicle, frame, config, name,
                           f"stopped at t = {t:g} s: the controller returned {out!r}; it must "
                           "return 4 finite numbers [U1, U2, U3, U4]")
        ref6[:] = ref
        if has_att:
            att = controller.attitude_reference
            if len(att) == 2:
                ref6[3], ref6[4] = att[0], att[1]
        status, k = _python_interval(x, out, p, dt, n_sub, method, model, act, M, Minv, w_cmd,
                                     w_state, ref6, sat, i * n_sub, rec, bounds, u_app, scratch,
                                     u_cmd)
        if status != _OK:
            return _finish(status, k, rec, vehicle, frame, config, name)
    kf = n_ctrl * n_sub
    _record(rec, kf, dt, x, u_app, u_cmd, w_state if act[0] == 1.0 else w_cmd, sat, ref6)
    return _finish(_OK, kf, rec, vehicle, frame, config, name)

