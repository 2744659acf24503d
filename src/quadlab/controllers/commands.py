"""Command levels: what a Python controller's ``step`` may return, and the onboard rate loop.

A controller's ``step`` returns one of three command levels (``docs/controllers.md``):

* ``U = [U1, U2, U3, U4]`` (N, N, N, N m; any array-like of 4 numbers): total thrust and the
  torque inputs of ``docs/conventions.md``, applied as they are (the thesis's level).
* :class:`ThrustRates`: collective thrust (N, along the body thrust axis: +z_b in FLU, -z_b in
  FRD) and desired body rates ``(p, q, r)`` (rad/s, the body frame of the run's frame pair).
  The simulator closes an onboard rate loop (:func:`rate_loop_step`, gains
  :class:`RateLoopGains`) that turns the rate error into U2..U4; U1 is the thrust.
* :class:`RotorSpeeds`: the four rotor speeds (rad/s, the motor numbering of
  ``docs/conventions.md``). ``U = M w^2`` through the one mixer (:mod:`quadlab.mixer`); with
  ``actuators = "rotors"`` the speeds are the motor commands, clipped to ``[w_min, w_max]``
  like every command.

The rate loop, per axis ``i`` of the body frame, at the sample time ``h`` of the loop
(``1/rate_hz``, or the physics step when ``rate_hz`` is None)::

    e[k]     = omega_d - omega[k]                        (rad/s)
    alpha[k] = kp e[k] + ki I[k] - kd (omega[k] - omega[k-1]) / h
    tau[k]   = J alpha[k] + omega[k] x J omega[k]       (N m, gyroscopic feed-forward)
    I[k+1]   = clip(I[k] + h e[k], -integral_limit, integral_limit)

                 +-----+   e   +-----------------+ alpha +---+   +--------------+ tau
    omega_d ---->|  +  |------>| kp + ki h/(z-1)  |------>| J |-->| + w x J w    |-----> U2..U4
                 +-----+       +-----------------+   ^   +---+   +--------------+
                    ^ -                     - kd (1 - 1/z)/h omega |
    omega ----------+-----------------------------------------------+

(forward-Euler integrator as the PID's default; derivative on the measured rate, so a rate
step gives no kick). ``J`` is the controller's model of the inertia (diagonal). On the
nominal rigid body the P loop is first order: rotating about one principal axis,
``omega_dot = kp (omega_d - omega)``, time constant ``1/kp``; held over the sample,
``e[k+1] = (1 - kp h) e[k]`` exactly. ``U2 = tau_x / l``, ``U3 = tau_y / l``, ``U4 = tau_z``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._engine.step import (
    N_RL,
    N_RLS,
    RL_ILIM,
    RL_J,
    RL_KD,
    RL_KI,
    RL_KP,
    RLS_I,
    RLS_ON,
    RLS_W,
    rate_loop,
)

__all__ = ["ThrustRates", "RotorSpeeds", "RateLoopGains", "RateLoopState", "rate_loop_step",
           "rate_loop_row", "COMMAND_LEVELS"]

#: The names of the command levels, as the built-in controllers' ``output`` option spells them.
COMMAND_LEVELS = ("inputs", "rates", "rotors")


@dataclass(frozen=True)
class ThrustRates:
    """Collective thrust and desired body rates (tracked by the onboard rate loop).

    Attributes
    ----------
    thrust : float
        Collective thrust, N, along the body thrust axis (+z_b in FLU, -z_b in FRD); it is U1.
    p, q, r : float
        Desired body rates, rad/s: the angular velocity of the body relative to the world,
        expressed in the body frame (FLU or FRD) of ``docs/conventions.md``.

    A non-finite value ends the run as diverged, as a non-finite U does.
    """

    thrust: float
    p: float
    q: float
    r: float

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(self, f.name, float(getattr(self, f.name)))

    def as_array(self) -> NDArray[np.float64]:
        """``[thrust, p, q, r]``."""
        return np.array([self.thrust, self.p, self.q, self.r])


@dataclass(frozen=True)
class RotorSpeeds:
    """The four rotor speeds, rad/s (motor ``k`` of ``docs/conventions.md``), each >= 0.

    ``RotorSpeeds.of(w)`` builds one from an array of 4. A non-finite value ends the run as
    diverged; a negative speed is an error (a rotor's speed is its magnitude, the spin
    direction is fixed by the layout).
    """

    w1: float
    w2: float
    w3: float
    w4: float

    def __post_init__(self) -> None:
        w = tuple(float(getattr(self, f.name)) for f in fields(self))
        for f, v in zip(fields(self), w, strict=True):
            if v < 0:
                raise ValueError(f"rotor speed {f.name} must be >= 0 rad/s, got {v!r} "
                                 f"(RotorSpeeds{w})")
            object.__setattr__(self, f.name, v)

    @classmethod
    def of(cls, w: ArrayLike) -> RotorSpeeds:
        """From an array-like of 4 speeds, rad/s."""
        w = np.asarray(w, dtype=float)
        if w.shape != (4,):
            raise ValueError(f"rotor speeds must be 4 numbers in rad/s, got shape {w.shape}")
        return cls(*w)

    def as_array(self) -> NDArray[np.float64]:
        """``[w1, w2, w3, w4]``, rad/s."""
        return np.array([self.w1, self.w2, self.w3, self.w4])


def _axes(name: str, value: Any, lo: float = 0.0) -> tuple[float, float, float]:
    """A per-axis gain: a number (all axes) or 3 numbers (x, y, z of the body), each >= lo."""
    v = np.broadcast_to(np.asarray(value, dtype=float), (3,)) if np.ndim(value) == 0 \
        else np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.any(v < lo):
        raise ValueError(f"rate loop {name} must be a finite number >= {lo:g} or 3 of them "
                         f"(body x, y, z), got {value!r}")
    return float(v[0]), float(v[1]), float(v[2])


@dataclass(frozen=True)
class RateLoopGains:
    """Gains and rate of the onboard body-rate loop (the form in the module docstring).

    Attributes
    ----------
    kp : 3 floats, 1/s
        Proportional gain (angular acceleration per rate error); the P loop's time constant
        is ``1/kp`` (default 50 1/s: 20 ms, three times faster than SE(3)'s attitude loop).
    ki : 3 floats, 1/s^2
        Integral gain (default 0).
    kd : 3 floats, dimensionless
        Derivative gain on the measured rate (default 0).
    integral_limit : float, rad
        Clamp on the integral of the rate error (anti-windup; default no limit).
    rate_hz : float or None
        Rate of the loop, Hz: None (default) runs it at the physics rate; otherwise a whole
        multiple of the control rate that divides the physics rate.

    A number for ``kp``, ``ki`` or ``kd`` applies to the three axes. From a scenario:
    ``options = { output = "rates", rate_loop = { kp = [60, 60, 30], rate_hz = 500 } }``.
    """

    kp: tuple[float, float, float] = (50.0, 50.0, 50.0)
    ki: tuple[float, float, float] = (0.0, 0.0, 0.0)
    kd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    integral_limit: float = math.inf
    rate_hz: float | None = None

    def __post_init__(self) -> None:
        kp = _axes("kp", self.kp)
        if min(kp) <= 0:
            raise ValueError(f"rate loop kp must be > 0 1/s on every axis, got {self.kp!r}")
        object.__setattr__(self, "kp", kp)
        object.__setattr__(self, "ki", _axes("ki", self.ki))
        object.__setattr__(self, "kd", _axes("kd", self.kd))
        lim = float(self.integral_limit)
        if math.isnan(lim) or lim <= 0:
            raise ValueError(f"rate loop integral_limit must be > 0 rad, got "
                             f"{self.integral_limit!r}")
        object.__setattr__(self, "integral_limit", lim)
        if self.rate_hz is not None:
            r = float(self.rate_hz)
            if not (math.isfinite(r) and r > 0):
                raise ValueError(f"rate loop rate_hz must be > 0 Hz or None, got "
                                 f"{self.rate_hz!r}")
            object.__setattr__(self, "rate_hz", r)

    @classmethod
    def from_options(cls, value: RateLoopGains | Mapping[str, Any] | None) -> RateLoopGains:
        """Gains from a :class:`RateLoopGains`, a mapping of its fields (a TOML table) or None
        (the defaults); an unknown key is an error that lists the fields.
        """
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if not isinstance(value, Mapping):
            raise ValueError(f"rate_loop must be a table of {', '.join(_FIELDS)}, got {value!r}")
        unknown = sorted(set(value) - set(_FIELDS))
        if unknown:
            raise ValueError(f"unknown rate_loop field(s) {', '.join(map(repr, unknown))}; "
                             f"fields: {', '.join(_FIELDS)}")
        return cls(**dict(value))

    def sub_steps(self, physics_hz: float, control_hz: float) -> int:
        """Physics steps per rate-loop sample for these rates (checked)."""
        if self.rate_hz is None:
            return 1
        n_rate = self.rate_hz / control_hz
        n_phys = physics_hz / self.rate_hz
        if abs(n_rate - round(n_rate)) > 1e-9 or round(n_rate) < 1 \
                or abs(n_phys - round(n_phys)) > 1e-9 or round(n_phys) < 1:
            raise ValueError(f"rate loop rate_hz = {self.rate_hz:g} Hz must be a whole multiple "
                             f"of control_hz = {control_hz:g} Hz that divides physics_hz = "
                             f"{physics_hz:g} Hz")
        return int(round(n_phys))


_FIELDS = tuple(f.name for f in fields(RateLoopGains))


@dataclass(frozen=True)
class RateLoopState:
    """The rate loop's memory: the integral of the rate error (rad, 3) and the last measured
    rate (rad/s, 3; None before the first sample: no derivative then).
    """

    integral: tuple[float, float, float] = (0.0, 0.0, 0.0)
    last_omega: tuple[float, float, float] | None = None


def rate_loop_row(gains: RateLoopGains, J: ArrayLike) -> NDArray[np.float64]:
    """The rate loop's packed row (``quadlab._engine.step.RL_*``) for the gains and the
    diagonal ``J`` of the controller's model of the inertia (kg m^2); the arm and the physics
    steps per sample are the caller's (zero here).
    """
    row = np.zeros(N_RL)
    row[RL_KP:RL_KP + 3] = gains.kp
    row[RL_KI:RL_KI + 3] = gains.ki
    row[RL_KD:RL_KD + 3] = gains.kd
    row[RL_ILIM] = gains.integral_limit
    row[RL_J:RL_J + 3] = np.asarray(J, dtype=float)
    return row


def rate_loop_step(gains: RateLoopGains, state: RateLoopState, omega_d: ArrayLike,
                   omega: ArrayLike, J: ArrayLike, h: float
                   ) -> tuple[NDArray[np.float64], RateLoopState]:
    """One sample of the rate loop: the body torque (N m, 3) and the new state.

    ``omega_d`` and ``omega`` are the desired and measured body rates (rad/s), ``J`` the
    diagonal of the inertia (kg m^2), ``h`` the sample time (s). The law is written once, in
    the engine's kernel (``quadlab._engine.step.rate_loop``, which the environments run).
    """
    rls = np.zeros((1, N_RLS))
    rls[0, RLS_I:RLS_I + 3] = state.integral
    if state.last_omega is not None:
        rls[0, RLS_W:RLS_W + 3] = state.last_omega
        rls[0, RLS_ON] = 1.0
    wd = np.asarray(omega_d, dtype=float)
    w = np.asarray(omega, dtype=float)
    tau = np.zeros(3)
    rate_loop(rate_loop_row(gains, J), rls, 0, wd[0], wd[1], wd[2], w[0], w[1], w[2], float(h),
              tau)
    i, last = rls[0, RLS_I:RLS_I + 3].tolist(), rls[0, RLS_W:RLS_W + 3].tolist()
    return tau, RateLoopState((i[0], i[1], i[2]), (last[0], last[1], last[2]))
