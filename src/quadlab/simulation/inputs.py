"""What a run takes besides the vehicle and the controller: SimConfig (rates, integrator,
plant model, actuators, limits), ReferenceSchedule (steps) and Disturbances.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._engine import layout
from .._engine.loop import eval_ref
from ..battery import Battery
from ..controllers.base import REFERENCE_NAMES
from ..errors import InputError
from ..faults import RotorFault, check_faults
from ..vehicle import Vehicle

#: Fixed-step integrators.
INTEGRATORS = ("euler", "rk2", "rk4")
#: Actuator models.
ACTUATORS = ("ideal", "rotors")
#: Right-hand sides of the simulator, in the order of the compiled flag.
MODELS = ("euler-lagrange", "newton-euler", "quaternion")

@dataclass(frozen=True)
class ReferenceSchedule:
    """Piecewise-constant references: ``initial`` values, then steps at given times.

    Attributes
    ----------
    initial : tuple of 6 float
        Values before the first step, order ``[x, y, z, phi, theta, psi]`` (m, rad).
    steps : mapping
        Channel name -> sequence of ``(time_s, value)``; a value holds from its time on
        (stored as a dict of tuples).
    """

    initial: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    steps: Mapping[str, Sequence[tuple[float, float]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            initial = tuple(float(v) for v in self.initial)
        except (TypeError, ValueError, OverflowError):
            initial = ()  # not numbers: the message below
        if len(initial) != 6 or not all(math.isfinite(v) for v in initial):
            raise InputError(
                "reference 'initial' must be 6 finite numbers [x, y, z, phi, theta, psi]"
            )
        object.__setattr__(self, "initial", initial)
        if not isinstance(self.steps, Mapping):
            raise InputError(f"reference steps must be a mapping of channel -> [(t, value), "
                             f"...], got {type(self.steps).__name__}")
        clean = {}
        for name, seq in self.steps.items():
            if name not in REFERENCE_NAMES:
                raise InputError(
                    f"unknown reference channel {name!r}; channels: {', '.join(REFERENCE_NAMES)}"
                )
            try:
                pairs = tuple((float(t), float(v)) for t, v in seq)
            except (TypeError, ValueError, OverflowError):
                raise InputError(f"reference '{name}' must be a list of (time, value) pairs "
                                 f"of numbers, got {str(seq)[:60]!r}") from None
            times = [t for t, _ in pairs]
            if any(not (math.isfinite(t) and math.isfinite(v)) for t, v in pairs):
                raise InputError(f"reference '{name}': times and values must be finite")
            if any(t < 0 for t in times) or times != sorted(times):
                raise InputError(f"reference '{name}': step times must be >= 0 and increasing")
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
    rotor_faults : tuple of quadlab.RotorFault
        Rotors that lose effectiveness or stick from a time on (:mod:`quadlab.faults`,
        ``docs/faults.md``); at most 4. A run with faults flies the rotor layer (with
        "ideal" actuators: ideal motors, speeds clipped to their limits).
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
    rotor_faults: tuple[RotorFault, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "rotor_faults", check_faults(self.rotor_faults))
        steps = tuple(tuple(float(v) for v in row) for row in self.force_steps)
        for row in steps:
            if len(row) != 4 or not all(math.isfinite(v) for v in row):
                raise InputError("disturbance force_steps rows must be 4 finite numbers "
                                 "[t (s), Fx, Fy, Fz (N)]")
        if [r[0] for r in steps] != sorted(r[0] for r in steps):
            raise InputError("disturbance force_steps times must increase")
        object.__setattr__(self, "force_steps", steps)
        for name in ("sensor_noise_std", "sensor_bias"):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != 12 or not all(math.isfinite(x) for x in v):
                raise InputError(f"disturbance {name} must be 12 finite numbers (thesis order)")
            if name == "sensor_noise_std" and any(x < 0 for x in v):
                raise InputError("disturbance sensor_noise_std must be >= 0")
            object.__setattr__(self, name, v)
        if not (math.isfinite(self.turbulence_std) and self.turbulence_std >= 0):
            raise InputError(f"turbulence_std must be >= 0 N, got {self.turbulence_std!r}")
        if not (math.isfinite(self.turbulence_tau) and self.turbulence_tau > 0):
            raise InputError(f"turbulence_tau must be > 0 s, got {self.turbulence_tau!r}")
        if isinstance(self.control_delay, bool) or not isinstance(self.control_delay, int) \
                or self.control_delay < 0:
            raise InputError(f"control_delay must be a whole number of samples >= 0, got "
                             f"{self.control_delay!r}")
        if math.isnan(self.payload_time) or not math.isfinite(self.payload_mass):
            raise InputError("payload_time and payload_mass must be numbers")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"seed must be an integer >= 0, got {self.seed!r}")
        for name in ("wind_velocity", "gust_velocity"):
            try:
                v = tuple(float(c) for c in getattr(self, name))
            except (TypeError, ValueError, OverflowError):
                v = ()  # not numbers: the message below
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise InputError(f"disturbance {name} must be 3 finite numbers (m/s, world)")
            object.__setattr__(self, name, v)
        for name in ("drag_linear", "drag_quadratic", "gust_duration"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val >= 0):
                raise InputError(f"disturbance {name} must be >= 0, got {val!r}")
        if not math.isfinite(self.gust_time):
            raise InputError("disturbance gust_time must be finite")

    def check_mass(self, vehicle: Vehicle) -> None:
        """ValueError when the payload change would leave the plant a mass <= 0."""
        if self.payload_mass and not vehicle.m + self.payload_mass > 0:
            raise InputError(
                f"disturbance payload_mass: the plant's mass after the change would be "
                f"{vehicle.m:g} + ({self.payload_mass:g}) = {vehicle.m + self.payload_mass:g} "
                f"kg; it must stay > 0 (a drop is at most the vehicle's mass minus a little)")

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
    ground_effect_radius : float or None
        The rotors' radius (m) of the ground effect on their thrust (Cheeseman-Bennett, at
        the body's height above the ground, :mod:`quadlab._engine.aero`); None (default):
        none. Needs ``ground_height``.
    battery : quadlab.battery.Battery or None
        A battery whose voltage sags with current and charge, limiting the rotors' speed,
        and which ends the flight ("battery empty") when it runs out; None (default): none.
        A run with one flies the rotor layer (with "ideal" actuators: ideal motors).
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
    ground_effect_radius: float | None = None
    battery: Battery | None = None

    def __post_init__(self) -> None:
        if self.battery is not None and not isinstance(self.battery, Battery):
            raise InputError(f"battery must be a quadlab.battery.Battery or None, got "
                             f"{type(self.battery).__name__}")
        r = self.ground_effect_radius
        if r is not None:
            if isinstance(r, bool) or not isinstance(r, (int, float)) or not (
                    math.isfinite(r) and r > 0):
                raise InputError(f"ground 'rotor_radius' must be a finite number > 0 m, got "
                                 f"{r!r}")
            if self.ground_height is None:
                raise InputError("the ground effect (ground_effect_radius) needs a ground "
                                 "(ground_height)")
        if not isinstance(self.rotor_gyroscopic, bool):
            raise InputError("rotor_gyroscopic must be true or false")
        if not (isinstance(self.max_tilt, (int, float)) and 0 < self.max_tilt <= math.pi):
            raise InputError(f"simulation 'max_tilt' must be in (0, pi] rad, got "
                             f"{self.max_tilt!r}")
        if not (isinstance(self.tilt_dwell, (int, float)) and math.isfinite(self.tilt_dwell)
                and self.tilt_dwell >= 0):
            raise InputError(f"simulation 'tilt_dwell' must be a finite number >= 0 s, got "
                             f"{self.tilt_dwell!r}")
        if self.ground_height is not None and not (
                isinstance(self.ground_height, (int, float))
                and math.isfinite(self.ground_height)):
            raise InputError(f"ground 'height' must be a finite number (m), got "
                             f"{self.ground_height!r}")
        for name in ("duration", "physics_hz", "control_hz", "max_position", "max_speed",
                     "max_rate", "max_body_rate", "max_distance", "crash_speed"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"simulation '{name}' must be a finite number > 0, got {v!r}")
        ratio = self.physics_hz / self.control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise InputError(
                f"physics_hz ({self.physics_hz:g}) must be a whole multiple of control_hz "
                f"({self.control_hz:g})"
            )
        n = self.duration * self.control_hz
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise InputError(
                f"duration ({self.duration:g} s) must be a whole number of control periods "
                f"(1/control_hz = {1 / self.control_hz:g} s)"
            )
        if self.integrator not in INTEGRATORS:
            raise InputError(
                f"integrator must be one of {', '.join(INTEGRATORS)}, got {self.integrator!r}"
            )
        if self.model not in MODELS:
            raise InputError(f"model must be one of {', '.join(MODELS)}, got {self.model!r}")
        if self.actuators not in ACTUATORS:
            raise InputError(
                f"actuators must be one of {', '.join(ACTUATORS)}, got {self.actuators!r}"
            )
        if self.motor_tau is not None:
            if not (math.isfinite(self.motor_tau) and self.motor_tau >= 0):
                raise InputError(f"motor_tau must be >= 0 s, got {self.motor_tau!r}")
            if self.motor_tau > 0 and self.actuators != "rotors":
                raise InputError("a motor lag (motor_tau > 0) needs actuators = 'rotors'")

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


def initial_state(x0: Any) -> NDArray[np.float64]:
    """A checked copy of an initial state (zeros for None)."""
    try:
        x: NDArray[np.float64] = (np.zeros(12) if x0 is None
                                  else np.asarray(x0, dtype=float).copy())
    except (TypeError, ValueError, OverflowError):
        x = np.zeros(0)  # not numbers: the message below
    if x.shape != (12,) or not np.all(np.isfinite(x)):
        raise InputError("initial state must be 12 finite numbers in the thesis order")
    return x


