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

The default gains are thesis Table 5.1 with the z signs corrected for the frame:
the printed ``(-20, 0.75, -8)`` is unstable in both frames (errata 12); quadlab
uses ``(20, 0.75, 8)`` in ENU (z up) and ``(-20, -0.75, -8)`` in NED (z down).
The position gains are quadlab's own (the thesis never simulates x, y).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from ..frames import check_frame, frame_signs
from ..vehicle import Vehicle
from .pid import N_PID_PARAMS, PIDGains, pid_params_array, pid_step_at

__all__ = ["LOOPS", "CascadeGains", "CascadePID", "thesis_gains", "cascade_step",
           "tilt_setpoints",
           "THESIS_TABLE_5_1", "Z_SIGN_NOTE"]

#: Loop names, in the order of the compiled parameter arrays.
LOOPS = ("x", "y", "z", "roll", "pitch", "yaw")
_IDX = {name: i for i, name in enumerate(LOOPS)}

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

    def __post_init__(self) -> None:
        loops = tuple(self.loops)
        unknown = [name for name in loops if name not in LOOPS]
        if unknown:
            raise ValueError(
                f"unknown loop(s) {', '.join(map(repr, unknown))}; loops are {', '.join(LOOPS)}"
            )
        if ("x" in loops) != ("y" in loops):
            raise ValueError("the position loops 'x' and 'y' must be active together")
        if "x" in loops and not {"roll", "pitch"} <= set(loops):
            raise ValueError("the position loop needs the 'roll' and 'pitch' loops active")
        if not (0.0 < self.tilt_max < math.pi / 2):
            raise ValueError(f"tilt_max must be in (0, pi/2) rad, got {self.tilt_max!r}")
        hs = {self.loop(name).h for name in LOOPS}
        if len(hs) != 1:
            raise ValueError(f"all loops must share one sample time h, got {sorted(hs)}")
        object.__setattr__(self, "loops", loops)

    @property
    def h(self) -> float:
        """The common sample time, s."""
        return self.z.h

    def loop(self, name: str) -> PIDGains:
        """The gains of one loop by name."""
        if name not in LOOPS:
            raise KeyError(f"unknown loop {name!r}; loops are {', '.join(LOOPS)}")
        return getattr(self, name)

    def replace(self, **changes: object) -> CascadeGains:
        """A validated copy with some fields changed."""
        return replace(self, **changes)

    def param_arrays(self, m: float, g: float) -> tuple[NDArray[np.float64], NDArray[np.int64],
                                                        NDArray]:
        """Arrays for the compiled step: PID params (6 x 13), active flags, options.

        ``m`` and ``g`` are the controller's model of the vehicle (hover feed-forward
        ``m g`` and the position loop's ``g``), which may differ from the plant's.
        """
        cp = np.zeros((len(LOOPS), N_PID_PARAMS))
        for i, name in enumerate(LOOPS):
            cp[i] = pid_params_array(self.loop(name))
        active = np.array([1 if name in self.loops else 0 for name in LOOPS], dtype=np.int64)
        opts = np.array([1.0 if self.tilt_compensation else 0.0, self.tilt_max, m, g])
        return cp, active, opts


def thesis_gains(frame: str = "ENU", h: float = 0.01, **pid_options: object) -> CascadeGains:
    """Table 5.1 with the z signs corrected for ``frame``, on the default PID.

    ``pid_options`` (for example ``c=0.0`` for the derivative on the measurement)
    apply to the four thesis loops.
    """
    frame = check_frame(frame)
    sigma, _ = frame_signs(frame)
    loops = {}
    for name, (kp, ki, kd) in THESIS_TABLE_5_1.items():
        if name == "z":
            kp, ki, kd = sigma * abs(kp), sigma * abs(ki), sigma * abs(kd)
        loops[name] = PIDGains(kp=kp, ki=ki, kd=kd, h=h, **pid_options)  # type: ignore[arg-type]
    pos = _default_position_gains(h)
    return CascadeGains(x=pos, y=pos, **loops)


@njit(cache=True, error_model="numpy")
def tilt_setpoints(ax, ay, psi, sigma, g, tilt_max):
    """Roll and pitch set-points for desired world accelerations ``(ax, ay)``.

    The hover linearisation at heading ``psi`` inverted:
    ``theta_d = sigma (cos psi ax + sin psi ay) / g``,
    ``phi_d = sigma (sin psi ax - cos psi ay) / g``, each clipped to ``+-tilt_max``.
    """
    c = math.cos(psi)
    s = math.sin(psi)
    theta_d = min(max(sigma * (c * ax + s * ay) / g, -tilt_max), tilt_max)
    phi_d = min(max(sigma * (s * ax - c * ay) / g, -tilt_max), tilt_max)
    return phi_d, theta_d


@njit(cache=True, error_model="numpy")
def cascade_step_at(x, ref, CP, CS, ln, active, OPTS, m, g, sigma, u_out, att_ref):
    """:func:`cascade_step` for lane ``ln`` of 3-D parameter and state arrays ``CP[ln]``,
    ``CS[ln]`` and options ``OPTS[ln]`` (indexed in place, no views).

    ``att_ref`` receives the roll and pitch set-points actually used (from the
    scenario, or from the position loop). Returns the number of loops whose output
    hit its limits.
    """
    n_lim = 0
    phi_d = ref[3]
    theta_d = ref[4]
    if active[0] == 1:
        ax, ax_raw = pid_step_at(CP, CS, ln, 0, ref[0], x[0])
        ay, ay_raw = pid_step_at(CP, CS, ln, 1, ref[1], x[2])
        if ax != ax_raw:
            n_lim += 1
        if ay != ay_raw:
            n_lim += 1
        phi_d, theta_d = tilt_setpoints(ax, ay, x[10], sigma, g, OPTS[ln, 1])
    att_ref[0] = phi_d
    att_ref[1] = theta_d
    uz = 0.0
    if active[2] == 1:
        uz, raw = pid_step_at(CP, CS, ln, 2, ref[2], x[4])
        if uz != raw:
            n_lim += 1
    u1 = m * g + uz
    if OPTS[ln, 0] != 0.0:
        tilt = math.cos(x[6]) * math.cos(x[8])
        if tilt < 0.5:
            tilt = 0.5
        u1 = u1 / tilt
    u_out[0] = u1
    u_out[1] = 0.0
    u_out[2] = 0.0
    u_out[3] = 0.0
    if active[3] == 1:
        u_out[1], raw = pid_step_at(CP, CS, ln, 3, phi_d, x[6])
        if u_out[1] != raw:
            n_lim += 1
    if active[4] == 1:
        u_out[2], raw = pid_step_at(CP, CS, ln, 4, theta_d, x[8])
        if u_out[2] != raw:
            n_lim += 1
    if active[5] == 1:
        u_out[3], raw = pid_step_at(CP, CS, ln, 5, ref[5], x[10])
        if u_out[3] != raw:
            n_lim += 1
    return n_lim


@njit(cache=True, error_model="numpy")
def cascade_step(x, ref, cp, active, opts, cstate, m, g, sigma, u_out, att_ref):
    """One control sample of the cascade: writes ``U`` into ``u_out``.

    ``att_ref`` receives the roll and pitch set-points actually used (from the
    scenario, or from the position loop). Returns the number of loops whose output
    hit its limits.
    """
    return cascade_step_at(x, ref, cp.reshape((1,) + cp.shape), cstate.reshape((1,) + cstate.shape),
                           0, active, opts.reshape((1, opts.shape[0])), m, g, sigma, u_out,
                           att_ref)


class CascadePID:
    """The built-in cascaded PID as a :class:`~quadlab.controllers.base.Controller`.

    The simulator runs the same :func:`cascade_step` inside its compiled loop;
    this class exposes it to Python (and to tests that compare the two paths).
    """

    def __init__(self, gains: CascadeGains, vehicle: Vehicle, frame: str = "ENU") -> None:
        self.gains = gains
        self.vehicle = vehicle
        self.frame = check_frame(frame)
        self._cp, self._active, self._opts = gains.param_arrays(vehicle.m, vehicle.g)
        self._sigma, _ = frame_signs(self.frame)
        self.state = np.zeros((len(LOOPS), 3))
        self.attitude_reference = np.zeros(2)

    def reset(self) -> None:
        """Zero every integrator, filter and previous error."""
        self.state[:] = 0.0

    def step(self, t: float, x: ArrayLike, reference: ArrayLike) -> NDArray[np.float64]:
        """``U`` for state ``x`` and reference ``[x, y, z, phi, theta, psi]``."""
        u = np.zeros(4)
        cascade_step(
            np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(reference, dtype=float),
            self._cp,
            self._active, self._opts, self.state, self.vehicle.m, self.vehicle.g, self._sigma,
            u, self.attitude_reference,
        )  # fmt: skip
        return u
