"""The thesis's PID loops (chapter 5) and the position loop its title promises.

Loops (each a :class:`~quadlab.controllers.pid.PIDGains`):

* ``z``: altitude, ``U1 = m g + u_z`` (hover feed-forward), optionally divided
  by ``cos(phi) cos(theta)`` (tilt compensation);
* ``roll`` -> ``U2``, ``pitch`` -> ``U3``, ``yaw`` -> ``U4``: attitude loops on
  the Euler angles;
* ``x``, ``y``: the outer position loop. Their outputs are desired world-frame
  accelerations ``a_x, a_y`` (m/s^2), turned into roll and pitch set-points by
  inverting the hover linearisation at the current heading::

      theta_d = sigma (cos(psi) a_x + sin(psi) a_y) / g
      phi_d   = sigma (sin(psi) a_x - cos(psi) a_y) / g

  (``sigma = +1`` ENU, ``-1`` NED), each clipped to ``+-tilt_max``. With the
  position loop on, the roll/pitch references of the scenario are ignored.

A loop that is not active contributes nothing (``U1 = m g`` for z).

Feed-forward (``CascadeGains.feedforward``, on by default; it acts only when the reference
carries a trajectory's velocity ``v_ref`` and acceleration ``a_ref``, world frame, so a
set-point run is unchanged). After each position PID's output (its limits act on the
feedback part alone)::

    a_x = PID_x(x_ref, x) + (1 - c_x) Kd_x v_ref_x + a_ref_x        (a_y alike)
    u_z = PID_z(z_ref, z) + (1 - c_z) Kd_z v_ref_z + sigma m a_ref_z

The derivative of a PID acts on ``c r - y`` (set-point weight ``c``, filter ``N``), so
``(1 - c) Kd v_ref`` completes it to ``Kd (v_ref - v)``: with the derivative on the
measurement (``c = 0``, the position loops' default) D acts on ``v_ref - v``, the measured
``v`` through the filter ``N / (s + N)`` and the known ``v_ref`` unfiltered; with ``c = 1``
the derivative of the error already holds ``v_ref`` and nothing is added. ``a_ref``
enters the tilt set-points through the same hover inversion as the PID's output, and
``sigma m a_ref_z`` is the thrust of the vertical acceleration. The attitude and yaw
loops get no feed-forward (their references' rates need the jerk). ``feedforward=False``
ignores ``v_ref`` and ``a_ref``: the cascade then chases the moving set-point with its
position errors alone, as before.

Bumpless start (``CascadeGains.bumpless``, on by default): at the first sample every loop
starts at its equilibrium at the measured state (:func:`cascade_start`, each loop by
:func:`~quadlab.controllers.pid.pid_start`): a loop that starts at its reference commands its
trim, zero beyond the hover feed-forward ``m g`` in ``U1``, whatever its set-point weights,
so a vehicle that starts where its references are stays there. ``bumpless=False`` starts
every PID from zero as the thesis's Simulink model does (``[controller] bumpless = false``);
from rest at the origin, where every thesis experiment starts, the two are the same.

The default gains are thesis Table 5.1 with the z signs corrected for the frame:
the printed ``(-20, 0.75, -8)`` is unstable in both frames (errata 12); quadlab
uses ``(20, 0.75, 8)`` in ENU (z up) and ``(-20, -0.75, -8)`` in NED (z down).
The position gains are quadlab's own (the thesis never simulates x, y).

The law is written once, in the engine's kernel (``quadlab._engine.ctrl_cascade``); this
module holds the gains, their packing, and the Python entry points on that kernel:
:class:`CascadePID` (a controller) and the pure :func:`cascade_step` / :func:`cascade_start`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._args import describe
from .._engine.control import register
from .._engine.ctrl_cascade import cascade_kernel, start_loops
from .._engine.ctrl_cascade import tilt_setpoints as _tilt_kernel
from .._engine.layout import CAS_LOOPS, CASZ_STARTED, N_REF, N_Z, pack_cascade
from ..errors import ArgumentError, ArgumentKeyError, ArgumentTypeError, InputError
from ..frames import check_frame, frame_signs
from ..vehicle import Vehicle
from .base import TrajectoryFunction
from .compiled import CompiledController
from .pid import PIDGains, PIDState

__all__ = ["LOOPS", "CascadeGains", "CascadePID", "thesis_gains", "cascade_step",
           "cascade_rest", "cascade_start", "CascadeState", "tilt_setpoints",
           "THESIS_TABLE_5_1", "Z_SIGN_NOTE"]

#: Loop names, in the order of the compiled parameter arrays.
LOOPS = CAS_LOOPS

#: Table 5.1 as printed: (kp, ki, kd).
THESIS_TABLE_5_1 = {
    "z": (-20.0, 0.75, -8.0),
    "roll": (8.0, 0.75, 0.6),
    "pitch": (8.0, 0.75, 0.6),
    "yaw": (6.0, 0.75, 1.0),
}

Z_SIGN_NOTE = (
    "z gains: thesis Table 5.1 prints (Kp, Ki, Kd) = (-20, 0.75, -8), which is unstable in "
    "both frames (errata 12); quadlab uses (20, 0.75, 8) with z up (ENU) and "
    "(-20, -0.75, -8) with z down (NED)"
)


def _default_position_gains(h: float) -> PIDGains:
    # a PD on position with the derivative on the measurement (no kick);
    # about 1 rad/s closed-loop bandwidth, well inside the attitude loops (~15 rad/s)
    return PIDGains(kp=1.2, ki=0.0, kd=1.8, n=100.0, c=0.0, h=h)


@dataclass(frozen=True)
class CascadeGains:
    """Gains and structure of the built-in cascaded PID controller.

    Attributes
    ----------
    z, roll, pitch, yaw, x, y : PIDGains
    loops : tuple of str
        Active loops, a subset of :data:`LOOPS`; ``x`` and ``y`` go together.
    tilt_compensation : bool
        Divide ``U1`` by ``cos(phi) cos(theta)`` (floored at 0.5).
    tilt_max : float
        Limit on the roll and pitch set-points from the position loop, rad.
    feedforward : bool
        Add a trajectory's velocity and acceleration to the x, y and z loops (module
        docstring); without a trajectory the feed-forward is zero.
    bumpless : bool
        Start every loop at its equilibrium at the first measurement (:func:`cascade_start`);
        False: from zero (the thesis's Simulink start).
    """

    z: PIDGains
    roll: PIDGains
    pitch: PIDGains
    yaw: PIDGains
    x: PIDGains = field(default_factory=lambda: _default_position_gains(0.01))
    y: PIDGains = field(default_factory=lambda: _default_position_gains(0.01))
    loops: tuple[str, ...] = ("z", "roll", "pitch", "yaw")
    tilt_compensation: bool = False
    tilt_max: float = 0.35
    feedforward: bool = True
    bumpless: bool = True

    def __post_init__(self) -> None:
        for name in LOOPS:
            if not isinstance(getattr(self, name), PIDGains):
                raise ArgumentTypeError(f"CascadeGains field '{name}' must be a PIDGains, got "
                                        f"{describe(getattr(self, name))}", name)
        if isinstance(self.loops, str) or not all(isinstance(n, str) for n in _iter(self.loops)):
            raise ArgumentTypeError("CascadeGains field 'loops' must be a tuple of loop names "
                                    f"({', '.join(LOOPS)}), got {self.loops!r}", "loops")
        loops = tuple(self.loops)
        unknown = [name for name in loops if name not in LOOPS]
        if unknown:
            raise ArgumentError(f"CascadeGains field 'loops': unknown loop(s) "
                                f"{', '.join(map(repr, unknown))}; loops are {', '.join(LOOPS)}",
                                "loops")
        if ("x" in loops) != ("y" in loops):
            raise ArgumentError("CascadeGains field 'loops': the position loops 'x' and 'y' go "
                                "together", "loops")
        if "x" in loops and not {"roll", "pitch"} <= set(loops):
            raise ArgumentError("CascadeGains field 'loops': the position loop needs the 'roll' "
                                "and 'pitch' loops", "loops")
        tilt = self.tilt_max
        if isinstance(tilt, bool) or not isinstance(tilt, (int, float)) or not (
                0.0 < tilt < math.pi / 2):
            raise ArgumentError(f"CascadeGains field 'tilt_max' must be in (0, pi/2) rad, got "
                                f"{tilt!r}", "tilt_max")
        hs = {self.loop(name).h for name in LOOPS}
        if len(hs) != 1:
            raise ArgumentError(f"CascadeGains: every loop's field 'h' must be the same sample "
                                f"time, got {sorted(hs)}", "h")
        object.__setattr__(self, "loops", loops)

    @property
    def h(self) -> float:
        """The common sample time, s."""
        return self.z.h

    def loop(self, name: str) -> PIDGains:
        """The gains of one loop by name."""
        if not isinstance(name, str) or name not in LOOPS:
            raise ArgumentKeyError(f"unknown loop {name!r}; loops are {', '.join(LOOPS)}", "name")
        gains: PIDGains = getattr(self, name)
        return gains

    def replace(self, **changes: Any) -> CascadeGains:
        """A validated copy with some fields changed.

        Raises
        ------
        quadlab.errors.ArgumentTypeError
            For a field CascadeGains does not have (naming it and the fields it has).
        """
        unknown = sorted(set(changes) - set(_FIELDS))
        if unknown:
            raise ArgumentTypeError(f"CascadeGains has no field(s) {', '.join(map(repr, unknown))}"
                                    f"; its fields are {', '.join(_FIELDS)}", unknown[0])
        return replace(self, **changes)


#: the fields of :class:`CascadeGains`, in their order
_FIELDS = tuple(f.name for f in fields(CascadeGains))


def _iter(value: Any) -> tuple[Any, ...]:
    """``value``'s items, or ``(value,)`` when it is not iterable (to be refused)."""
    try:
        return tuple(value)
    except TypeError:
        return (value,)


def thesis_gains(frame: str = "ENU", h: float = 0.01, **pid_options: object) -> CascadeGains:
    """Table 5.1 with the z signs corrected for ``frame``, on the default PID.

    ``pid_options`` (for example ``c=0.0`` for the derivative on the measurement)
    apply to the four thesis loops.
    """
    frame = check_frame(frame)
    sigma, _ = frame_signs(frame)
    loops: dict[str, Any] = {}
    for name, (kp, ki, kd) in THESIS_TABLE_5_1.items():
        if name == "z":
            kp, ki, kd = sigma * abs(kp), sigma * abs(ki), sigma * abs(kd)
        loops[name] = PIDGains(kp=kp, ki=ki, kd=kd, h=h, **pid_options)  # type: ignore[arg-type]
    pos = _default_position_gains(h)
    return CascadeGains(x=pos, y=pos, **loops)


def tilt_setpoints(ax: float, ay: float, psi: float, sigma: float, g: float,
                   tilt_max: float) -> tuple[float, float]:
    """Roll and pitch set-points ``(phi_d, theta_d)`` for desired world accelerations
    ``(ax, ay)``: the hover linearisation at heading ``psi`` inverted,
    ``theta_d = sigma (cos psi ax + sin psi ay) / g``,
    ``phi_d = sigma (sin psi ax - cos psi ay) / g``, each clipped to ``+-tilt_max`` (the
    engine's kernel ``quadlab._engine.ctrl_cascade.tilt_setpoints``).
    """
    phi_d, theta_d = _tilt_kernel(float(ax), float(ay), float(psi), float(sigma), float(g),
                                  float(tilt_max))
    return phi_d, theta_d


#: the state of the cascade: one PIDState per loop of LOOPS
CascadeState = tuple[PIDState, ...]


def cascade_rest() -> CascadeState:
    """Every loop at rest."""
    return tuple(PIDState() for _ in LOOPS)


#: the packed rows of the pure functions (the frozen gains as the key; the kernels only read
#: them)
_packed = lru_cache(maxsize=64)(pack_cascade)


def _states(Z: NDArray[np.float64]) -> CascadeState:
    """The loops' states in the kernel's state row ``Z``."""
    return tuple(PIDState(*row) for row in Z[:CASZ_STARTED].reshape(len(LOOPS), -1).tolist())


def cascade_start(gains: CascadeGains, x: ArrayLike) -> CascadeState:
    """The state of the first sample at the measured state ``x`` (thesis order): with
    ``gains.bumpless`` every loop at its equilibrium at its measurement
    (:func:`~quadlab.controllers.pid.pid_start`: x, y, z, phi, theta, psi), else every loop at
    rest (:func:`cascade_rest`); the kernel's own start at its first sample
    (``quadlab._engine.ctrl_cascade.start_loops``).
    """
    Z = np.zeros(N_Z)
    start_loops(_packed(gains, 1.0, 1.0, "ENU"), Z, _row(x, 12, "x"))  # m, g, frame: unused
    return _states(Z)


def _row(values: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    """``values`` as a contiguous row of ``n`` floats (the kernels do not check bounds)."""
    row = np.ascontiguousarray(values, dtype=np.float64)
    if row.shape != (n,):
        raise InputError(f"'{name}' needs {n} values, got shape {row.shape}")
    return row


def cascade_step(gains: CascadeGains, state: CascadeState, x: ArrayLike, ref: ArrayLike,
                 m: float, g: float, frame: str = "ENU"
                 ) -> tuple[NDArray[np.float64], tuple[float, float], CascadeState]:
    """One control sample of the cascade: ``(U, (phi_d, theta_d), new_state)``.

    ``x`` the state (thesis order), ``ref`` ``[x, y, z, phi, theta, psi]`` (optionally
    followed by the feed-forward ``v_ref`` (3, m/s) and ``a_ref`` (3, m/s^2), world frame,
    used when ``gains.feedforward``), ``m`` and ``g`` the controller's model of the vehicle;
    ``(phi_d, theta_d)`` are the roll and pitch set-points used (the scenario's, or the
    position loop's). The first sample's ``state`` is :func:`cascade_start` at the first
    measurement. A pure function on the engine's kernel
    (``quadlab._engine.ctrl_cascade.cascade_kernel``, the law the simulator runs), started
    with ``state`` (it does not start itself again).
    """
    ref = np.asarray(ref, dtype=np.float64)
    row = np.zeros(N_REF)
    row[:ref.size] = _row(ref, 6 if ref.size <= 6 else N_REF, "ref")
    Z = np.zeros(N_Z)
    Z[:CASZ_STARTED] = np.ravel(np.asarray(state, dtype=np.float64))
    Z[CASZ_STARTED] = 1.0
    u, att = np.zeros(4), np.zeros(2)
    cascade_kernel(0.0, gains.h, _row(x, 12, "x"), np.zeros(3), row,
                   _packed(gains, float(m), float(g), frame), Z, u, att)
    return u, (float(att[0]), float(att[1])), _states(Z)


class CascadePID(CompiledController):
    """The built-in cascaded PID as a :class:`~quadlab.controllers.base.Controller`.

    Its ``step`` (:class:`~quadlab.controllers.compiled.CompiledController`'s) runs the
    engine's compiled kernel (``quadlab._engine.ctrl_cascade``, the one the simulator runs
    inside its loop), so that a run through the Python-controller path equals the compiled
    run bit for bit; ``reset`` zeroes every integrator, filter and previous error (with
    ``gains.bumpless`` the next ``step`` starts them at its measurement).

    ``trajectory``: a :class:`~quadlab.simulation.Trajectory` (``trajectory(t) -> (p, v, a,
    psi)``); when given, ``step`` takes the position and heading references and the
    feed-forward from it, as the simulator's reference table does.
    """

    def __init__(self, gains: CascadeGains, vehicle: Vehicle, frame: str = "ENU", *,
                 trajectory: TrajectoryFunction | None = None) -> None:
        super().__init__()
        self.trajectory = trajectory
        self.vehicle = vehicle
        self.frame = check_frame(frame)
        self.gains = gains  # packed for the kernel (the setter)

    @property
    def gains(self) -> CascadeGains:
        """The gains; setting them packs them again (Python path and compiled run alike)."""
        return self._gains

    @gains.setter
    def gains(self, gains: CascadeGains) -> None:
        self._gains = gains
        self._P = pack_cascade(gains, self.vehicle.m, self.vehicle.g, self.frame)

    def pack(self) -> NDArray[np.float64]:
        """The packed row of the current gains."""
        return self._P


register(CascadePID, lambda c: c._P.copy())
