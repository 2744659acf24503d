"""Fixed-step closed-loop simulation with a compiled (numba) core.

The physics is integrated at ``physics_hz`` (default 1 kHz) with RK4 (or RK2,
explicit Euler); the controller runs at ``control_hz`` (default 100 Hz) and its
command is held between control instants (zero-order hold). With the built-in
cascaded PID the whole loop runs compiled; a user's Python controller (any
object with ``reset()`` and ``step(t, x, reference)``) is called at the control
rate while the physics between control instants stays compiled. Such a controller may
return U1..U4, collective thrust + body rates (``ThrustRates``, tracked by an onboard rate
loop at the physics rate or at its ``rate_hz``) or rotor speeds (``RotorSpeeds``, mixed by
the one mixer): :mod:`quadlab.controllers.commands`, ``docs/controllers.md``.

Actuators: ``"ideal"`` applies ``U`` as commanded (the thesis's set-up); the
rotor speeds the mixer would need are still recorded, and ``saturated`` marks
where they exceed ``[w_min, w_max]``. ``"rotors"`` sends ``U`` through the
mixer, clips each rotor to its limits (``saturated`` then marks the clipped
rotors) and applies an optional first-order motor lag ``motor_tau`` (the rotor
speed follows its command exactly as ``w += (w_cmd - w)(1 - exp(-dt/tau))`` per
physics step, held over the step).

A flight that does not complete stops early and says so in
:attr:`SimResult.status` (a :class:`SimStatus`) and :attr:`SimResult.message` (the
time and the cause); it never raises from inside the compiled loop. The outcomes,
checked in single runs and in every batch member alike:

* **crashed**: with a ground (``SimConfig.ground_height``), contact faster than
  ``crash_speed`` (|velocity| at the physics step that reaches the ground);
* **lost control**: the tilt (the angle between the body's and the world's vertical
  axes) beyond ``max_tilt`` for longer than ``tilt_dwell``, or the body angular rate
  ``|omega|`` beyond ``max_body_rate`` (checked at the end of every control period);
* **out of bounds**: the position further than ``max_distance`` from the reference
  position (checked every control period), or ``|x|, |y|, |z|`` beyond ``max_position``;
* **diverged**: a NaN or an infinity in the state, a speed beyond ``max_speed`` or a body
  rate (Euler-angle plants: an Euler rate) beyond ``max_rate`` (checked every physics
  step), with the Euler-angle plants the pitch at +-90 deg where they are singular, or a
  Python controller's non-finite command.

The defaults let a recoverable upset through (a 25 rad/s spin, a 90 deg tilt corrected
within a second: ``tests/test_outcomes.py``).

The ground (``ground_height``, m along the world up axis; None: no ground) is a rigid,
inelastic contact without sliding: after each physics step, a vehicle below the ground
is put back on it with zero velocity and zero Euler rates (its angles unchanged), so
that it rests while its thrust does not lift it and takes off when it does.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._engine import layout
from ._engine import loop as core
from ._engine.control import pack_controller
from ._engine.layout import C_R, C_S, C_T, C_UA, C_UC, C_W, C_X, N_COLS
from ._engine.loop import eval_ref, integrate_step
from .controllers.base import REFERENCE_NAMES, Controller
from .controllers.cascade import CascadeGains
from .controllers.commands import (
    RateLoopGains,
    RateLoopState,
    RotorSpeeds,
    ThrustRates,
    rate_loop_step,
)
from .frames import INPUT_NAMES, STATE_NAMES, check_frame, euler_rates_matrix, frame_signs
from .mixer import input_range
from .vehicle import Vehicle

__all__ = [
    "Disturbances",
    "SimStatus",
    "OUTCOMES",
    "status_of",
    "outcome_message",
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
#: Right-hand sides of the simulator, in the order of the compiled flag.
MODELS = ("euler-lagrange", "newton-euler", "quaternion")

_OK, _CTRL = layout.OK, layout.CTRL


class SimStatus(enum.Enum):
    """How a simulation (or a batch member) ended: the one status of single and batch runs."""

    COMPLETED = "completed"
    CRASHED = "crashed"
    LOST_CONTROL = "lost control"
    OUT_OF_BOUNDS = "out of bounds"
    DIVERGED = "diverged"


#: Status code of the compiled core -> (status, cause). The one table behind single runs,
#: batch members and studies.
OUTCOMES: dict[int, tuple[SimStatus, str]] = {
    layout.OK: (SimStatus.COMPLETED, ""),
    layout.NAN: (SimStatus.DIVERGED, "the state became NaN or infinite"),
    layout.DIVERGED: (SimStatus.DIVERGED, "a speed or an Euler rate exceeded its limit"),
    layout.OUT: (SimStatus.OUT_OF_BOUNDS, "the position left the bounds"),
    layout.GIMBAL: (SimStatus.DIVERGED,
                  "the pitch reached +-90 deg, where the Euler-angle plant is singular"),
    layout.CTRL: (SimStatus.DIVERGED, "the controller returned a non-finite command"),
    layout.CRASH: (SimStatus.CRASHED, "hit the ground too fast"),
    layout.TILT: (SimStatus.LOST_CONTROL, "tilted beyond the limit for too long"),
    layout.SPIN: (SimStatus.LOST_CONTROL, "the body rate exceeded its limit"),
    layout.FAR: (SimStatus.OUT_OF_BOUNDS, "too far from the reference position"),
}


def status_of(code: int) -> SimStatus:
    """The :class:`SimStatus` of a status code of the compiled core."""
    return OUTCOMES[int(code)][0]


def _tilt_deg(x: NDArray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(x[6]) * math.cos(x[8])))))


def _body_rate(x: NDArray) -> float:
    sphi, cphi, sth, cth = math.sin(x[6]), math.cos(x[6]), math.sin(x[8]), math.cos(x[8])
    wx = x[7] - sth * x[11]
    wy = cphi * x[9] + cth * sphi * x[11]
    wz = -sphi * x[9] + cth * cphi * x[11]
    return math.sqrt(wx * wx + wy * wy + wz * wz)


def outcome_message(code: int, t_stop: float, x: NDArray, config: SimConfig) -> str:
    """The message of an outcome: the time and the cause, with the values that tripped it.

    ``t_stop`` is the time of the state ``x`` (thesis order) where the run stopped.
    """
    code = int(code)
    if code == _OK:
        return f"completed {config.duration:g} s"
    status, cause = OUTCOMES[code]
    if code == layout.CRASH:
        cause = (f"hit the ground at {math.sqrt(x[1]**2 + x[3]**2 + x[5]**2):.3g} m/s "
                 f"(crash_speed {config.crash_speed:g} m/s)")
    elif code == layout.TILT:
        cause = (f"tilted {_tilt_deg(x):.0f} deg, beyond max_tilt "
                 f"{math.degrees(config.max_tilt):g} deg for more than tilt_dwell "
                 f"{config.tilt_dwell:g} s")
    elif code == layout.SPIN:
        cause = (f"body rate {_body_rate(x):.3g} rad/s beyond max_body_rate "
                 f"{config.max_body_rate:g} rad/s")
    elif code == layout.FAR:
        cause = f"more than max_distance {config.max_distance:g} m from the reference position"
    msg = f"{status.value} at t = {t_stop:.4g} s: {cause}"
    if status is SimStatus.DIVERGED:
        msg += "; the closed loop is probably unstable (check the gains and their signs)"
    return msg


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

    def at(self, t: float) -> NDArray[np.float64]:
        """The reference vector at time ``t``."""
        out = np.zeros(6)
        r = layout.pack_references(self)
        eval_ref(float(t), r.ref0, r.ref_t, r.ref_v, r.ref_n, out)
        return out


@dataclass(frozen=True)
class Disturbances:
    """External disturbances and imperfections of one run (all off by default).

    Attributes
    ----------
    force_steps : tuple of (t, Fx, Fy, Fz)
        A world-frame external force (N) that holds from each time on (gusts as
        force steps); before the first step it is zero.
    wind_velocity, drag_linear, drag_quadratic : 3 floats, float, float
        A constant wind (m/s, world) and the aerodynamic drag on the air-relative
        velocity ``v_r = v - wind``: ``F = -drag_linear v_r - drag_quadratic |v_r| v_r``
        (N s/m and N s^2/m^2).
    gust_time, gust_duration, gust_velocity : float, float, 3 floats
        A 1-cosine gust added to the wind: ``wind += gust_velocity (1 - cos(2 pi (t -
        gust_time) / gust_duration)) / 2`` for ``gust_time <= t <= gust_time +
        gust_duration`` (it acts through the drag coefficients).
    turbulence_std, turbulence_tau : float
        First-order Gauss-Markov force per world axis, N and s (a Dryden-like
        filtered noise: standard deviation and correlation time), updated at the
        control rate.
    sensor_noise_std, sensor_bias : tuple of 12 float
        Noise standard deviation and bias added to each measured state (thesis
        order, SI) before the controller sees it.
    control_delay : int
        Samples between the controller's computation and its application.
    payload_time, payload_mass : float
        From ``payload_time`` (s) on the plant's mass is ``m + payload_mass`` (kg);
        the controller keeps its model mass.
    seed : int
        Seed of this run's random numbers (turbulence, sensor noise).
    """

    force_steps: tuple[tuple[float, float, float, float], ...] = ()
    turbulence_std: float = 0.0
    turbulence_tau: float = 1.0
    sensor_noise_std: tuple[float, ...] = (0.0,) * 12
    sensor_bias: tuple[float, ...] = (0.0,) * 12
    control_delay: int = 0
    payload_time: float = math.inf
    payload_mass: float = 0.0
    seed: int = 0
    wind_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drag_linear: float = 0.0
    drag_quadratic: float = 0.0
    gust_time: float = 0.0
    gust_duration: float = 0.0
    gust_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        steps = tuple(tuple(float(v) for v in row) for row in self.force_steps)
        for row in steps:
            if len(row) != 4 or not all(math.isfinite(v) for v in row):
                raise ValueError("disturbance force_steps rows must be 4 finite numbers "
                                 "[t (s), Fx, Fy, Fz (N)]")
        if [r[0] for r in steps] != sorted(r[0] for r in steps):
            raise ValueError("disturbance force_steps times must increase")
        object.__setattr__(self, "force_steps", steps)
        for name in ("sensor_noise_std", "sensor_bias"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 12 or not all(math.isfinite(x) for x in v):
                raise ValueError(f"disturbance {name} must be 12 finite numbers (thesis order)")
            if name == "sensor_noise_std" and any(x < 0 for x in v):
                raise ValueError("disturbance sensor_noise_std must be >= 0")
            object.__setattr__(self, name, v)
        if not (math.isfinite(self.turbulence_std) and self.turbulence_std >= 0):
            raise ValueError(f"turbulence_std must be >= 0 N, got {self.turbulence_std!r}")
        if not (math.isfinite(self.turbulence_tau) and self.turbulence_tau > 0):
            raise ValueError(f"turbulence_tau must be > 0 s, got {self.turbulence_tau!r}")
        if isinstance(self.control_delay, bool) or not isinstance(self.control_delay, int) \
                or self.control_delay < 0:
            raise ValueError(f"control_delay must be a whole number of samples >= 0, got "
                             f"{self.control_delay!r}")
        if math.isnan(self.payload_time) or not math.isfinite(self.payload_mass):
            raise ValueError("payload_time and payload_mass must be numbers")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        for name in ("wind_velocity", "gust_velocity"):
            v = tuple(float(c) for c in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ValueError(f"disturbance {name} must be 3 finite numbers (m/s, world)")
            object.__setattr__(self, name, v)
        for name in ("drag_linear", "drag_quadratic", "gust_duration"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f"disturbance {name} must be >= 0, got {val!r}")
        if not math.isfinite(self.gust_time):
            raise ValueError("disturbance gust_time must be finite")

    @property
    def active(self) -> bool:
        """True if anything is switched on."""
        return self != Disturbances(seed=self.seed)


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
        The plant. "quaternion" (default) integrates the attitude as a unit quaternion
        (renormalised every step) with body rates, without gimbal lock; the Euler angles
        (phi and psi unwrapped) and Euler rates of the records and of the controllers'
        measurements are derived from it after every step (the Euler rates are singular at
        +-90 deg; a Python controller whose ``step`` takes an ``omega`` keyword receives the
        body rates too). It equals the thesis's Euler-Lagrange plant to the integration
        error away from +-90 deg (``tests/test_quaternion.py``). "newton-euler" and
        "euler-lagrange" (the thesis's route) integrate Euler angles (the run stops at
        pitch +-90 deg); the two agree to 1e-12 on random states (``tests/test_model.py``).
    actuators : str
        "ideal" (U applied as commanded, the thesis's set-up) or "rotors".
    motor_tau : float or None
        Motor time constant, s (None: the vehicle's); needs ``actuators="rotors"``.
    max_position, max_speed, max_rate : float
        Stop limits: |position| (m, "out of bounds"), |velocity| (m/s) and |body rate|
        (rad/s; |Euler rate| with the Euler-angle plants) ("diverged").
    max_tilt, tilt_dwell, max_body_rate : float
        "lost control": tilt beyond ``max_tilt`` (rad, default pi/2) for longer than
        ``tilt_dwell`` (s, default 1), or ``|omega|`` beyond ``max_body_rate`` (rad/s,
        default 50).
    max_distance : float
        "out of bounds": position further than this from the reference position (m,
        default 50).
    ground_height : float or None
        A ground at this height along the world up axis (m; ``z`` in ENU, ``-z`` in
        NED); None (default): no ground.
    crash_speed : float
        "crashed": ground contact faster than this (m/s, default 2).
    rotor_gyroscopic : bool
        Add the rotors' gyroscopic torque ``-sigma Jr Omega_r (omega x e3)`` with
        ``Omega_r`` the signed sum of the rotor speeds (off by default: the thesis model
        leaves it out, errata 6; it is zero at hover).
    """

    duration: float = 10.0
    physics_hz: float = 1000.0
    control_hz: float = 100.0
    integrator: str = "rk4"
    model: str = "quaternion"
    actuators: str = "ideal"
    motor_tau: float | None = None
    max_position: float = 1e3
    max_speed: float = 1e3
    max_rate: float = 1e3
    rotor_gyroscopic: bool = False
    max_tilt: float = math.pi / 2
    tilt_dwell: float = 1.0
    max_body_rate: float = 50.0
    max_distance: float = 50.0
    ground_height: float | None = None
    crash_speed: float = 2.0

    def __post_init__(self) -> None:
        if not isinstance(self.rotor_gyroscopic, bool):
            raise ValueError("rotor_gyroscopic must be true or false")
        if not (isinstance(self.max_tilt, (int, float)) and 0 < self.max_tilt <= math.pi):
            raise ValueError(f"simulation 'max_tilt' must be in (0, pi] rad, got "
                             f"{self.max_tilt!r}")
        if not (isinstance(self.tilt_dwell, (int, float)) and math.isfinite(self.tilt_dwell)
                and self.tilt_dwell >= 0):
            raise ValueError(f"simulation 'tilt_dwell' must be a finite number >= 0 s, got "
                             f"{self.tilt_dwell!r}")
        if self.ground_height is not None and not (
                isinstance(self.ground_height, (int, float))
                and math.isfinite(self.ground_height)):
            raise ValueError(f"ground 'height' must be a finite number (m), got "
                             f"{self.ground_height!r}")
        for name in ("duration", "physics_hz", "control_hz", "max_position", "max_speed",
                     "max_rate", "max_body_rate", "max_distance", "crash_speed"):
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
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {', '.join(MODELS)}, got {self.model!r}")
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
    trajectory: Any = None

    def tracking(self, skip: float = 0.0) -> dict[str, float] | None:
        """RMS/maximum position error and RMS heading error against the trajectory (None
        without one); see :func:`quadlab.trajectory.tracking_metrics`.
        """
        if self.trajectory is None:
            return None
        from .trajectory import tracking_metrics

        return tracking_metrics(self.t, self.x[:, [0, 2, 4]], self.x[:, 10], self.trajectory,
                                skip=skip)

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
        from .metrics import StepMetrics, step_metrics

        out = {}
        for loop, (rc, sc) in self.LOOP_CHANNELS.items():
            r = self.reference[:, rc]
            y = self.x[:, sc]
            changes = np.nonzero(np.abs(np.diff(r)) > 0)[0]
            if changes.size == 0 or (loop in ("roll", "pitch") and self.position_loop):
                k0 = 0  # a set-point that moves continuously is measured from t = 0
            else:
                k0 = int(changes[-1] + 1)
            initial = float(y[k0]) if k0 < y.size else math.nan
            n = y.size - k0
            if n < 2 or not (math.isfinite(initial) and math.isfinite(float(r[-1]))):
                # a run that stopped at its first step (or before the last reference step)
                nan = math.nan
                out[loop] = StepMetrics(nan, nan, nan, nan, nan, nan, nan, nan, nan, nan,
                                        reason=f"the run stopped after {max(n, 0)} sample(s) "
                                        "of this step: no response to measure")
                continue
            out[loop] = step_metrics(self.t[k0:] - self.t[k0], y[k0:], float(r[-1]),
                                     initial=initial)
        return out

    def peak_commands(self) -> dict[str, dict[str, float]]:
        """Largest |command| per input next to what the rotors can deliver."""
        lower, upper = input_range(self.vehicle, self.frame)
        out = {}
        for i, name in enumerate(INPUT_NAMES):
            out[name] = {
                "peak_abs": float(np.max(np.abs(self.u_cmd[:, i]))) if len(self.t) else 0.0,
                "rotor_max": float(upper[i]),
                "rotor_min": float(lower[i]),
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


def initial_state(x0: Any) -> NDArray[np.float64]:
    """A checked copy of an initial state (zeros for None)."""
    x0 = np.zeros(12) if x0 is None else np.asarray(x0, dtype=float).copy()
    if x0.shape != (12,) or not np.all(np.isfinite(x0)):
        raise ValueError("initial state must be 12 finite numbers in the thesis order")
    return x0


def _prepare(vehicle: Vehicle, frame: str, config: SimConfig, x0: Any):
    frame = check_frame(frame)
    x0 = initial_state(x0)
    plant = layout.pack_plant(vehicle, frame, config, x0)
    bounds = layout.pack_limits(config)
    if config.ground_height is not None:
        sigma, _ = frame_signs(frame)
        if sigma * x0[4] < config.ground_height - 1e-9:
            raise ValueError(f"the initial position is below the ground (height "
                             f"{sigma * x0[4]:g} m < ground height {config.ground_height:g} m)")
    n = config.n_ctrl * config.n_sub + 1
    rec = np.zeros((n, N_COLS))
    method = INTEGRATORS.index(config.integrator)
    model = MODELS.index(config.model)
    return frame, plant, x0, bounds, rec, method, model


def _finish(status: int, k: int, rec, vehicle, frame, config, name, extra_msg="", xf=None):
    """The result of a run that ended with ``status`` after step ``k`` (``xf``: the state
    where it stopped; default the last recorded one).
    """
    n = k + 1
    T = rec[:, C_T]
    if extra_msg:
        msg = extra_msg
    else:
        xs = rec[k, C_X:C_X + 12] if xf is None else xf
        t_stop = config.duration if status == _OK else T[k] + config.dt
        msg = outcome_message(status, t_stop, xs, config)
    # views, not copies: the record arrays belong to this result alone
    rec = rec[:n]
    return SimResult(rec[:, C_T], rec[:, C_X:C_X + 12], rec[:, C_UA:C_UA + 4],
                     rec[:, C_UC:C_UC + 4], rec[:, C_W:C_W + 4], rec[:, C_S:C_S + 4] != 0.0,
                     rec[:, C_R:C_R + 6], status_of(status), msg, vehicle, frame, config, name)


def simulate_loop(
    vehicle: Vehicle,
    controller: CascadeGains | Controller,
    references: ReferenceSchedule | None = None,
    *,
    frame: str = "ENU",
    config: SimConfig | None = None,
    x0: Any = None,
    name: str = "simulation",
    disturbances: Disturbances | None = None,
    controller_vehicle: Vehicle | None = None,
    trajectory: Any = None,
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
    disturbances : Disturbances, optional
        Gusts, turbulence, sensor noise and bias, control delay, payload change. With a
        Python controller the same models apply, with numpy's generator for the random
        numbers (so the noise sequence differs from the compiled path's).
    controller_vehicle : Vehicle, optional
        The built-in controller's model of the vehicle (its hover feed-forward uses
        this ``m g``); defaults to ``vehicle``. Give the nominal vehicle to simulate a
        plant that differs from the model (parameter mismatch).
    trajectory : Trajectory, optional
        A compiled controller's reference (position, heading) and feed-forward (velocity,
        acceleration) at every control instant; default the controller's ``trajectory``
        attribute (the way to give one to the PID cascade's gains).

    Returns
    -------
    SimResult
    """
    config = config or SimConfig()
    dist = disturbances or Disturbances()
    frame, plant, x0, bounds, rec, method, model = _prepare(vehicle, frame, config, x0)
    if references is None:
        references = ReferenceSchedule(initial=(x0[0], x0[2], x0[4], 0.0, 0.0, x0[10]))
    model_v = controller_vehicle or vehicle
    from .controllers import check_design_period

    check_design_period(controller, config.control_hz)
    trajectory = flown_trajectory(controller, trajectory)
    if isinstance(controller, CascadeGains):
        params = layout.pack_cascade(controller, model_v.m, model_v.g, frame)
        position_loop = "x" in controller.loops
    elif isinstance(controller, Controller):
        params = pack_controller(controller)
        if params is None:  # a user's controller (or MPC): called from Python
            return _simulate_python(controller, vehicle, frame, config, name, plant, bounds,
                                    rec, method, model, references, dist,
                                    model_v.m * model_v.g, model_v, trajectory)
        position_loop = False
    else:
        raise TypeError(
            "controller must be CascadeGains or an object with reset() and "
            f"step(t, x, reference); got {type(controller).__name__}"
        )
    dt, n_sub, n_ctrl = config.dt, config.n_sub, config.n_ctrl
    table = None
    if trajectory is not None:  # the set-points and feed-forward of a trajectory
        table = layout.reference_table(trajectory, n_ctrl, lambda i: i * n_sub * dt)
    refs = layout.pack_references(references, table)
    env, steps, sensor, seed = layout.pack_environment(dist, config.rotor_gyroscopic)
    ctrl = layout.Control(params, np.array([model_v.m * model_v.g, 0.0, 0.0, 0.0]))
    envs = layout.Environment(env, steps, sensor, seed)
    status, k, xf = core.run_single(plant, refs, ctrl, envs, rec, dt, n_sub, n_ctrl, method,
                                    model, bounds)
    result = _finish(status, k, rec, vehicle, frame, config, name, xf=xf)
    result.position_loop = position_loop
    return result


def flown_trajectory(controller: Any, trajectory: Any = None) -> Any:
    """The trajectory a run flies: the one given, else the controller's own ``trajectory``
    (None: the reference schedule's set-points).
    """
    if trajectory is not None:
        return trajectory
    return getattr(controller, "trajectory", None)


def _takes_omega(controller: Any) -> bool:
    """True if ``controller.step`` accepts an ``omega`` keyword (body rates)."""
    import inspect

    try:
        return "omega" in inspect.signature(controller.step).parameters
    except (TypeError, ValueError):
        return False


_LEVEL_U, _LEVEL_RATES, _LEVEL_ROTORS = 0, 1, 2
_LEVEL_RULES = {
    _LEVEL_U: "4 finite numbers [U1, U2, U3, U4] (or a ThrustRates or RotorSpeeds command)",
    _LEVEL_RATES: "a finite thrust and finite body rates",
    _LEVEL_ROTORS: "4 finite rotor speeds",
}


def _as_inputs(raw: Any, controller: Any, t: float) -> NDArray[np.float64]:
    """A returned U as an array; a value that is not numbers is an error naming it."""
    try:
        return np.asarray(raw, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(
            f"controller {type(controller).__name__}.step returned {raw!r} (a "
            f"{type(raw).__name__}) at t = {t:g} s, which is not a command: return U1..U4 "
            "(4 numbers), quadlab.controllers.ThrustRates or quadlab.controllers.RotorSpeeds"
        ) from exc


class _RateLoop:
    """The onboard rate loop of one run: gains (the controller's ``rate_loop`` attribute, or
    the defaults), its sample, the model's inertia and arm, and its state.
    """

    def __init__(self, controller: Any, vehicle: Vehicle, config: SimConfig, dt: float):
        gains = getattr(controller, "rate_loop", None)
        try:
            self.gains = RateLoopGains.from_options(gains)
        except ValueError as exc:
            raise ValueError(f"controller {type(controller).__name__}.rate_loop: {exc}") from None
        self.n_phys = self.gains.sub_steps(config.physics_hz, config.control_hz)
        self.h = self.n_phys * dt
        self.J = np.array([vehicle.Ixx, vehicle.Iyy, vehicle.Izz])
        self.arm = vehicle.l
        self.state = RateLoopState()


def _simulate_python(controller, vehicle, frame, config, name, plant, bounds, rec, method,
                     model, references, dist, hover_thrust, model_vehicle, trajectory=None):
    """A Python controller's run: the engine's environment stage and physics between its
    control instants, in a one-lane group carried from interval to interval (the same
    operations and the same random numbers as the compiled loop).
    """
    dt, n_sub, n_ctrl = config.dt, config.n_sub, config.n_ctrl
    h = n_sub * dt
    controller.reset()
    p, M, Minv, act = plant.p, plant.mixer, plant.mixer_inv, plant.act
    w_state, w_cmd = plant.w0.copy(), plant.w0.copy()
    sat = np.zeros(4, dtype=np.int64)
    ref6 = np.zeros(6)
    u_cmd = np.zeros(4)
    table = None
    if trajectory is not None:  # its positions and heading, as the compiled path flies them
        table = layout.reference_table(trajectory, n_ctrl, lambda i: i * n_sub * dt)
    # a member axis on every array, as the compiled loop reads them
    REFS = layout.References(*(np.asarray(a)[None]
                               for a in layout.pack_references(references, table)))
    env, steps, sensor, seed = layout.pack_environment(dist, config.rotor_gyroscopic)
    ENV, STEPS, SENSOR, P = env[None], steps[None], sensor[None], p[None]
    S = np.zeros(layout.N_ROWS * core.NL)
    rng = np.zeros(1, dtype=np.uint64)
    turb = np.zeros((1, 5))
    core.python_start(S, plant.x0, p, ENV, h, seed, rng, turb)
    x = plant.x0.copy()
    xm, om, fsteps = np.zeros(12), np.zeros(3), np.zeros(3)
    ref = np.zeros(layout.N_REF)
    isfinite = math.isfinite
    has_att = hasattr(controller, "attitude_reference")
    wants_omega = model == 2 and _takes_omega(controller)
    delayed = [(_LEVEL_U, np.array([hover_thrust, 0.0, 0.0, 0.0]))] * dist.control_delay
    rate_loop = None  # the onboard rate loop, made at the first thrust + rates command
    tilted = np.zeros(1)
    for i in range(n_ctrl):
        t = i * h
        core.reference_at(i, t, 0, REFS, ref)
        core.env_stage(S, 0, t, P, ENV, STEPS, SENSOR, rng, turb, model, wants_omega, fsteps,
                       xm, om)
        try:
            if wants_omega:  # body rates, with the noise and bias of the rate channels
                raw = controller.step(t, xm.copy(), ref[:6].copy(), omega=om.copy())
            else:
                raw = controller.step(t, xm.copy(), ref[:6].copy())
        except Exception as exc:  # a user's controller failing is reported, not hidden
            raise RuntimeError(
                f"controller {type(controller).__name__}.step failed at t = {t:g} s: {exc}"
            ) from exc
        kind = _LEVEL_U
        if isinstance(raw, ThrustRates):
            kind, out = _LEVEL_RATES, raw.as_array()
        elif isinstance(raw, RotorSpeeds):
            kind, out = _LEVEL_ROTORS, raw.as_array()
        else:
            out = _as_inputs(raw, controller, t)
        if out.shape != (4,) or not isfinite(out[0] + out[1] + out[2] + out[3]):
            k = i * n_sub
            core.record_final(rec, k, dt, S, u_cmd, w_state if act[layout.A_ROTORS] == 1.0
                              else w_cmd, sat, ref6)
            what = _LEVEL_RULES[kind]
            shown = raw if kind != _LEVEL_U else out
            return _finish(_CTRL, k, rec, vehicle, frame, config, name,
                           f"diverged at t = {t:g} s: the controller returned {shown!r}; it "
                           f"must return {what}")
        if kind == _LEVEL_ROTORS:  # the one mixer; the rotor layer clips them as any command
            kind, out = _LEVEL_U, M @ (out * out)
        ref6[:] = ref[:6]
        if has_att:
            att = controller.attitude_reference
            if len(att) == 2:
                ref6[3], ref6[4] = att[0], att[1]
        if delayed:
            delayed.append((kind, out))
            kind, out = delayed.pop(0)
        if kind == _LEVEL_U:
            status, k = core.python_interval(S, out, dt, n_sub, method, model, act, M, Minv,
                                             w_cmd, w_state, ref6, sat, i * n_sub, rec, bounds,
                                             u_cmd, tilted, x)
            if status != _OK:
                return _finish(status, k, rec, vehicle, frame, config, name, xf=x)
            continue
        # thrust + body rates: the onboard rate loop, every rate_loop.n_phys physics steps
        if rate_loop is None:
            rate_loop = _RateLoop(controller, model_vehicle, config, dt)
        u_rl = np.empty(4)
        u_rl[0] = out[0]
        for j in range(0, n_sub, rate_loop.n_phys):
            if model == 2:
                w_body = np.array([S[(layout.R_Q + layout.Q_RATES + c) * core.NL]
                                   for c in range(3)])
            else:
                w_body = euler_rates_matrix(x[6], x[8]) @ x[[7, 9, 11]]
            tau, rate_loop.state = rate_loop_step(rate_loop.gains, rate_loop.state, out[1:],
                                                  w_body, rate_loop.J, rate_loop.h)
            u_rl[1], u_rl[2], u_rl[3] = tau[0] / rate_loop.arm, tau[1] / rate_loop.arm, tau[2]
            status, k = core.python_interval(S, u_rl, dt, rate_loop.n_phys, method, model, act,
                                             M, Minv, w_cmd, w_state, ref6, sat, i * n_sub + j,
                                             rec, bounds, u_cmd, tilted, x)
            if status != _OK:
                return _finish(status, k, rec, vehicle, frame, config, name, xf=x)
    kf = n_ctrl * n_sub
    core.record_final(rec, kf, dt, S, u_cmd, w_state if act[layout.A_ROTORS] == 1.0 else w_cmd,
                      sat, ref6)
    return _finish(_OK, kf, rec, vehicle, frame, config, name)
