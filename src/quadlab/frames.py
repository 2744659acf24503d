"""Frames, rotations and the state layout: the one place quadlab defines them.

See ``docs/conventions.md`` for the picture. In short:

* World frame ``"ENU"`` (default): x east, y north, z up; body frame FLU
  (x forward, y left, z up). Thrust acts along +z_b, gravity along -z_w.
* World frame ``"NED"``: x north, y east, z down; body frame FRD (x forward,
  y right, z down), the aerospace pair. Thrust acts along -z_b, gravity +z_w.
* Euler angles Z-Y-X: ``R = Rz(psi) @ Ry(theta) @ Rx(phi)`` maps body to world
  (its columns are the body axes expressed in the world frame). Each
  single-axis matrix is the active, right-handed rotation.
* Euler rates to body rates: ``omega = W(eta) @ eta_dot`` (thesis eq. 3.24).
* State (thesis order): ``X = [x, xd, y, yd, z, zd, phi, phid, theta, thetad,
  psi, psid]``; input ``U = [U1, U2, U3, U4]``: total thrust (N), roll and
  pitch thrust differences (N, torques l*U2 and l*U3) and yaw torque (N m).

Both frame pairs obey equations of the same form; :func:`enu_to_ned_state`
maps one onto the other (a proper rotation), which the tests use to check the
NED model against the ENU one.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputError

__all__ = [
    "FRAMES",
    "STATE_NAMES",
    "STATE_LABELS",
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "REFERENCE_NAMES",
    "IX",
    "frame_signs",
    "check_frame",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotation_matrix",
    "euler_rates_matrix",
    "euler_rates_matrix_inv",
    "body_rates",
    "euler_to_quaternion",
    "quaternion_to_euler",
    "quaternion_matrix",
    "enu_to_ned_state",
    "ned_to_enu_state",
    "enu_to_ned_input",
    "ned_to_enu_input",
    "GIMBAL_LOCK_COS",
    "GIMBAL_WARN_COS",
]

#: Supported world frames.
FRAMES = ("ENU", "NED")

#: Names of the 12 states, thesis order (eq. 4.1).
STATE_NAMES = (
    "x", "xd", "y", "yd", "z", "zd", "phi", "phid", "theta", "thetad", "psi", "psid",
)  # fmt: skip
#: Human-readable state labels with units.
STATE_LABELS = (
    "x [m]", "x' [m/s]", "y [m]", "y' [m/s]", "z [m]", "z' [m/s]",
    "phi [rad]", "phi' [rad/s]", "theta [rad]", "theta' [rad/s]", "psi [rad]", "psi' [rad/s]",
)  # fmt: skip
#: Names of the 4 inputs.
INPUT_NAMES = ("U1", "U2", "U3", "U4")
#: Names of the 6 outputs selected by C (eq. 4.6).
OUTPUT_NAMES = ("x", "y", "z", "phi", "theta", "psi")
#: Order of the reference vector passed to a controller's ``step``: the outputs it sets.
REFERENCE_NAMES = OUTPUT_NAMES


class _Index:
    """Named indices into the state vector (use ``IX.z`` instead of ``x[4]``)."""

    x, xd, y, yd, z, zd, phi, phid, theta, thetad, psi, psid = range(12)
    position = (0, 2, 4)
    velocity = (1, 3, 5)
    angles = (6, 8, 10)
    rates = (7, 9, 11)


IX = _Index()

#: Below this |cos(theta)| the Euler-angle model is singular and quadlab raises.
GIMBAL_LOCK_COS = 1e-6
#: Below this |cos(theta)| (|theta| within about 1 degree of 90) quadlab warns.
GIMBAL_WARN_COS = math.sin(math.radians(1.0))


def check_frame(frame: str) -> str:
    """Return the frame name in upper case, or raise an InputError (a ``ValueError``) naming
    the choices.
    """
    if not isinstance(frame, str) or frame.upper() not in FRAMES:
        raise InputError(f"frame must be one of {', '.join(FRAMES)}, got {frame!r}")
    return frame.upper()


def frame_signs(frame: str) -> tuple[float, float]:
    """Return ``(sigma, gravity_sign)`` for a frame.

    ``sigma`` is the direction of the thrust along body z (+1 ENU/FLU, -1 NED/FRD);
    gravity acts along ``gravity_sign * z_w`` (-1 ENU, +1 NED); so the
    translational equation is ``pdd = sigma*U1/m * R e3 + gravity_sign * g * e3``.
    """
    frame = check_frame(frame)
    return (1.0, -1.0) if frame == "ENU" else (-1.0, 1.0)


def rot_x(a: float) -> NDArray[np.float64]:
    """Active rotation by ``a`` rad about x."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> NDArray[np.float64]:
    """Active rotation by ``a`` rad about y."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> NDArray[np.float64]:
    """Active rotation by ``a`` rad about z."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_matrix(phi: float, theta: float, psi: float) -> NDArray[np.float64]:
    """Body-to-world rotation ``R = Rz(psi) Ry(theta) Rx(phi)`` (Z-Y-X Euler angles).

    A vector with body-frame components ``v_b`` has world-frame components
    ``R @ v_b``. The third column, ``R e3``, is the one the thesis uses in eq. 3.21
    (errata item 1: the printed eq. 3.7 is a different matrix).
    """
    return rot_z(psi) @ rot_y(theta) @ rot_x(phi)


def euler_rates_matrix(phi: float, theta: float) -> NDArray[np.float64]:
    """``W(eta)`` of thesis eq. 3.24: body angular velocity ``omega = W @ eta_dot``."""
    cp, sp, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cp, ct * sp], [0.0, -sp, ct * cp]])


def euler_rates_matrix_inv(phi: float, theta: float) -> NDArray[np.float64]:
    """``W(eta)^-1``: ``eta_dot = W^-1 @ omega``; singular at ``cos(theta) = 0``."""
    cp, sp, ct, st = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
    if abs(ct) < GIMBAL_LOCK_COS:
        raise InputError(
            f"gimbal lock: theta = {theta!r} rad is within {GIMBAL_LOCK_COS:g} of +-pi/2, where "
            "Z-Y-X Euler angles are singular"
        )
    return np.array(
        [[1.0, sp * st / ct, cp * st / ct], [0.0, cp, -sp], [0.0, sp / ct, cp / ct]]
    )


def body_rates(x: ArrayLike) -> NDArray[np.float64]:
    """Body angular velocity ``omega = W(eta) eta_dot`` of a state vector, rad/s."""
    x = np.asarray(x, dtype=float)
    eta_dot: NDArray[np.float64] = x[list(IX.rates)]
    return euler_rates_matrix(x[IX.phi], x[IX.theta]) @ eta_dot


def euler_to_quaternion(phi: float, theta: float, psi: float) -> NDArray[np.float64]:
    """The unit quaternion ``[w, x, y, z]`` of ``R = Rz(psi) Ry(theta) Rx(phi)``
    (``q = qz qy qx``; ``v_w = R v_b``, as :func:`rotation_matrix`).
    """
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * theta), math.sin(0.5 * theta)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    return np.array([cf * ct * cp + sf * st * sp, sf * ct * cp - cf * st * sp,
                     cf * st * cp + sf * ct * sp, cf * ct * sp - sf * st * cp])


def quaternion_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """The rotation matrix (body to world) of a quaternion ``[w, x, y, z]`` (normalised)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quaternion_to_euler(q: ArrayLike) -> tuple[float, float, float]:
    """Z-Y-X Euler angles ``(phi, theta, psi)`` of a quaternion ``[w, x, y, z]``
    (normalised; ``theta`` in [-pi/2, pi/2], ``phi`` and ``psi`` in (-pi, pi]). At
    ``theta = +-pi/2`` only ``phi -+ psi`` is defined; this gives ``psi`` from the
    quaternion's formula and ``phi`` from the rest.
    """
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if q.shape != (4,) or not (math.isfinite(n) and n > 0):
        raise InputError(f"a quaternion is 4 finite numbers [w, x, y, z], not all zero; got {q}")
    w, x, y, z = q / n
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    if abs(abs(theta) - math.pi / 2) < 1e-9:  # gimbal lock: the formulas give 0 / 0
        psi = 0.0
        R = quaternion_matrix(q)
        phi = math.atan2(R[0, 1], R[1, 1]) * (1.0 if theta > 0 else -1.0)
    return phi, theta, psi


# World ENU -> NED: (east, north, up) -> (north, east, down).
_P: NDArray[np.float64] = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Body FLU -> FRD: (forward, left, up) -> (forward, right, down).
_D: NDArray[np.float64] = np.diag([1.0, -1.0, -1.0])


def _wrap(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def enu_to_ned_state(x: ArrayLike) -> NDArray[np.float64]:
    """Map an ENU/FLU state to the NED/FRD state of the same physical motion.

    Positions and velocities: ``(e, n, u) -> (n, e, -u)``. Attitude: the NED
    rotation is ``P R D`` (P the world map, D the body map), which gives
    ``phi_ned = phi``, ``theta_ned = -theta``, ``psi_ned = pi/2 - psi`` (wrapped)
    and the rates ``(phid, -thetad, -psid)``.
    """
    x = np.asarray(x, dtype=float)
    out = np.empty(12)
    out[0:2] = x[2:4]
    out[2:4] = x[0:2]
    out[4:6] = -x[4:6]
    out[6] = x[6]
    out[7] = x[7]
    out[8] = -x[8]
    out[9] = -x[9]
    out[10] = _wrap(math.pi / 2 - x[10])
    out[11] = -x[11]
    return out


def ned_to_enu_state(x: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`enu_to_ned_state` (the map is its own inverse up to wrapping)."""
    return enu_to_ned_state(x)


def enu_to_ned_input(u: ArrayLike) -> NDArray[np.float64]:
    """Map ``[U1, U2, U3, U4]`` from FLU to FRD body axes: ``[U1, U2, -U3, -U4]``.

    U1 is a thrust magnitude in both; the roll torque is about the shared forward
    axis; the pitch and yaw torques change sign with the y and z body axes.
    """
    u = np.asarray(u, dtype=float)
    return np.array([u[0], u[1], -u[2], -u[3]])


def ned_to_enu_input(u: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`enu_to_ned_input` (it is its own inverse)."""
    return enu_to_ned_input(u)


def world_map_enu_to_ned() -> NDArray[np.float64]:
    """The 3x3 matrix ``P`` with ``v_ned = P @ v_enu`` for world vectors."""
    return np.copy(_P)


def body_map_flu_to_frd() -> NDArray[np.float64]:
    """The 3x3 matrix ``D`` with ``v_frd = D @ v_flu`` for body vectors."""
    return np.copy(_D)
