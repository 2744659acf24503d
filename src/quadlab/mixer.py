"""The mixer: the one place where U = [U1, U2, U3, U4] meets rotor speeds.

Geometry, numbering and spin directions are those of ``docs/conventions.md``:
motor ``k`` (1..4) sits at azimuth ``(k - 1) * 90 deg + offset`` from body +x,
counter-clockwise seen from above, at distance ``l``; ``offset`` is 0 for the
"+" layout (thesis) and 45 deg for "x". Motors 1 and 3 spin clockwise seen
from above, 2 and 4 counter-clockwise. In FLU (ENU frame) the map is linear in
the squared speeds::

    U1 = b sum(w_k^2)
    U2 = (b / l) sum(y_k w_k^2)       (roll torque l*U2 = sum y_k T_k)
    U3 = -(b / l) sum(x_k w_k^2)      (pitch torque l*U3 = -sum x_k T_k)
    U4 = d sum(s_k w_k^2),  s = (+1, -1, +1, -1)

which for "+" is ``U2 = b (w2^2 - w4^2)``, ``U3 = b (w3^2 - w1^2)``. In the NED
frame (FRD body) U3 and U4 change sign (:func:`quadlab.frames.enu_to_ned_input`).

A command the rotors cannot produce (a negative squared speed, or one beyond
``w_min``/``w_max``) is clipped rotor by rotor; :meth:`Mixer.rotor_speeds` says
which rotors saturated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._engine.actuators import rotor_command_core
from .errors import ArgumentError, InputError
from .frames import frame_signs
from .vehicle import Vehicle

__all__ = ["Mixer", "mixing_matrix", "rotor_positions", "input_range", "SPIN", "PX4_AIRFRAMES",
           "px4_airframe_motors"]

#: Spin direction of motors 1..4 seen from above: -1 clockwise, +1 counter-clockwise.
#: A rotor's drag reaction on the body is opposite to its spin: its z torque in FLU is
#: ``-SPIN[k] * d * w_k^2``.
SPIN = (-1, 1, -1, 1)


def rotor_positions(vehicle: Vehicle) -> NDArray[np.float64]:
    """Rotor positions in the FLU body frame, shape (4, 2): (x_k, y_k), m."""
    offset = 0.0 if vehicle.layout == "+" else math.pi / 4
    ang = offset + np.arange(4) * math.pi / 2
    pos: NDArray[np.float64] = vehicle.l * np.column_stack([np.cos(ang), np.sin(ang)])
    return pos


def mixing_matrix(vehicle: Vehicle, frame: str = "ENU") -> NDArray[np.float64]:
    """The 4x4 matrix ``M`` with ``U = M @ w**2`` for the vehicle's layout and frame."""
    pos = rotor_positions(vehicle)
    b, d, l = vehicle.b, vehicle.d, vehicle.l  # noqa: E741
    M = np.empty((4, 4))
    M[0] = b
    M[1] = b * pos[:, 1] / l
    M[2] = -b * pos[:, 0] / l
    M[3] = -d * np.array(SPIN, dtype=float)
    M[np.abs(M) < 1e-15 * b] = 0.0  # exact zeros for cos(90 deg)
    sigma, _ = frame_signs(frame)
    if sigma < 0:  # FRD body: pitch and yaw torques reverse
        M[2] *= -1.0
        M[3] *= -1.0
    return M


def input_range(
    vehicle: Vehicle, frame: str = "ENU"
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Smallest and largest value of each of U1..U4 the rotors can give (the other inputs
    free): ``sum_k M_ik w_k^2`` with each ``w_k`` at ``w_min`` or ``w_max``.
    """
    M = mixing_matrix(vehicle, frame)
    lo, hi = vehicle.w_min**2, vehicle.w_max**2
    upper = np.sum(np.where(M > 0, M * hi, M * lo), axis=1)
    lower = np.sum(np.where(M > 0, M * lo, M * hi), axis=1)
    return lower, upper


@dataclass(frozen=True)
class Mixer:
    """Map between U and rotor speeds for one vehicle and frame.

    Examples
    --------
    >>> from quadlab import Vehicle
    >>> from quadlab.mixer import Mixer
    >>> v = Vehicle.preset("benigno2015")
    >>> mix = Mixer(v)
    >>> w, sat = mix.rotor_speeds([v.m * v.g, 0, 0, 0])
    >>> [round(float(x), 3) for x in w], bool(sat.any())
    ([58.37, 58.37, 58.37, 58.37], False)
    """

    vehicle: Vehicle
    frame: str = "ENU"

    def __post_init__(self) -> None:
        from ._args import instance
        from .frames import check_frame

        instance(self.vehicle, Vehicle, "vehicle", "a quadlab.Vehicle")
        object.__setattr__(self, "frame", check_frame(self.frame))

    @property
    def matrix(self) -> NDArray[np.float64]:
        """``M`` with ``U = M @ w**2``."""
        return mixing_matrix(self.vehicle, self.frame)

    @property
    def inverse(self) -> NDArray[np.float64]:
        """``M^-1`` with ``w**2 = M^-1 @ U``."""
        return np.linalg.inv(self.matrix)  # type: ignore[return-value]  # float64 in, float64 out

    def inputs(self, w: ArrayLike) -> NDArray[np.float64]:
        """``U`` produced by rotor speeds ``w`` (rad/s, shape (4,))."""
        w = np.asarray(w, dtype=float)
        if w.shape != (4,) or not np.all(np.isfinite(w)):
            raise InputError(f"rotor speeds must be 4 finite numbers in rad/s, got {w!r}")
        u: NDArray[np.float64] = self.matrix @ (w * w)
        return u

    def rotor_speeds(self, u: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Rotor speeds for a command ``U``, clipped to ``[w_min, w_max]``.

        Returns
        -------
        w : numpy.ndarray, shape (4,)
            Rotor speeds, rad/s.
        saturated : numpy.ndarray of bool, shape (4,)
            True where the command needed a speed outside the limits (or a negative
            squared speed) and was clipped.
        """
        u = np.ascontiguousarray(u, dtype=float)
        if u.shape != (4,) or not np.all(np.isfinite(u)):
            raise InputError(f"U must be 4 finite numbers [U1, U2, U3, U4], got {u!r}")
        w, saturated = np.zeros(4), np.zeros(4, dtype=np.int64)
        # the engine's rotor layer (the law written once)
        rotor_command_core(u, np.ascontiguousarray(self.inverse), self.vehicle.w_min**2,
                           self.vehicle.w_max**2, w, saturated)
        return w, saturated.astype(bool)


#: PX4's rotor order of its default airframes: for output 1..4, the rotor's direction from
#: the centre in FRD (forward, right) and its spin seen from above (+1 counter-clockwise,
#: -1 clockwise). quad-x (4001, iris): 1 front-right CCW, 2 rear-left CCW, 3 front-left CW,
#: 4 rear-right CW; quad-plus (5001): 1 right CCW, 2 left CCW, 3 front CW, 4 rear CW.
PX4_AIRFRAMES: dict[str, tuple[tuple[float, float, int], ...]] = {
    "px4-quad-x": ((1.0, 1.0, 1), (-1.0, -1.0, 1), (1.0, -1.0, -1), (-1.0, 1.0, -1)),
    "px4-quad-plus": ((0.0, 1.0, 1), (0.0, -1.0, 1), (1.0, 0.0, -1), (-1.0, 0.0, -1)),
}


def px4_airframe_motors(vehicle: Vehicle, airframe: str) -> tuple[int, int, int, int]:
    """The quadlab motor (0-based) each of PX4's outputs 1..4 of ``airframe`` drives: the
    rotor at the same direction from the centre with the same spin (:data:`PX4_AIRFRAMES`;
    quadlab's numbering and spin: :data:`SPIN`, :func:`rotor_positions`).

    Raises
    ------
    ArgumentError
        An unknown airframe, or a vehicle whose layout has no rotor at one of the airframe's
        positions with its spin (field ``airframe``).
    """
    if airframe not in PX4_AIRFRAMES:
        raise ArgumentError(f"airframe must be one of {', '.join(sorted(PX4_AIRFRAMES))}, got "
                            f"{airframe!r}", "airframe")
    pos = rotor_positions(vehicle)  # FLU (x, y)
    dirs = np.column_stack([pos[:, 0], -pos[:, 1]]) / vehicle.l  # FRD (forward, right)
    out: list[int] = []
    for k, (px, py, spin) in enumerate(PX4_AIRFRAMES[airframe]):
        d = np.array([px, py]) / math.hypot(px, py)
        hit = [j for j in range(4) if np.abs(dirs[j] - d).max() < 1e-9 and SPIN[j] == spin]
        if not hit:
            where = {(1, 1): "front-right", (-1, -1): "rear-left", (1, -1): "front-left",
                     (-1, 1): "rear-right", (0, 1): "right", (0, -1): "left", (1, 0): "front",
                     (-1, 0): "rear"}[(int(np.sign(px)), int(np.sign(py)))]
            raise ArgumentError(
                f"airframe {airframe}: its output {k + 1} is the {where} rotor, spinning "
                f"{'counter-clockwise' if spin > 0 else 'clockwise'}; vehicle "
                f"'{vehicle.name}' (layout '{vehicle.layout}') has no such rotor (use "
                f"{'px4-quad-x' if vehicle.layout == 'x' else 'px4-quad-plus'} for this "
                "layout, or a vehicle with the airframe's layout)", "airframe")
        out.append(hit[0])
    return out[0], out[1], out[2], out[3]
