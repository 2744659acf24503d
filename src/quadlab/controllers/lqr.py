"""LQR with integral action (LQI) on the hover linearisation.

Design (discrete, at the control period ``h``, as it runs):

1. the hover model ``A, B`` of :func:`quadlab.linearize` at heading 0, discretised with a
   zero-order hold (``c2d``) at ``h``;
2. with ``integral=True`` (LQI), two discrete integrator states
   ``xi_z[k+1] = xi_z[k] + h (z[k] - z_ref)`` and the same for ``psi`` (forward Euler,
   exactly as implemented), which remove the steady-state error of a mass mismatch or a
   constant force in z and of a yaw torque;
3. ``K = dlqr(Ad, Bd, Q, R)`` (python-control), with ``Q`` and ``R`` given or from
   Bryson's rule: ``Q_ii = 1 / x_i,max^2``, ``R_jj = 1 / u_j,max^2``.

Control law at each sample: ``U = u0 - K e`` with ``u0 = [m g, 0, 0, 0]`` and ``e`` the
augmented error. The position and velocity errors are rotated into the heading frame
(``Rz(-psi)``) before ``K`` is applied, so that the gain designed at heading 0 holds at
every heading (the attitude dynamics do not depend on the heading). The integrators use
forward Euler, like the default PID. The controller regulates the full state: it
tracks position and heading references; roll and pitch references are ignored (they
are outputs of the position regulation).

Feed-forward (``feedforward=True``, the default; it acts when a ``trajectory`` gives the
velocity ``v_ref`` and acceleration ``a_ref``, world frame): the state reference is the
trajectory's point of the hover model, and the input its hover input::

    x_ref = [p_ref, v_ref, phi_ref, 0, theta_ref, 0, psi_ref, 0]   (thesis order)
    theta_ref = sigma (cos psi a_x + sin psi a_y) / g
    phi_ref   = sigma (sin psi a_x - cos psi a_y) / g
    U = u0 + [sigma m a_z, 0, 0, 0] - K e(x - x_ref)

that is ``u_ff = u0 + B^+ a_ref``: the inverse of the hover input map for ``a_ref`` (the
tilt that gives ``a_x, a_y``, at the measured heading ``psi``; the thrust that gives
``a_z``); the velocity errors ``v - v_ref`` are rotated into the heading frame with the
position errors. The attitude rates of the reference (which need the jerk) are taken as
zero. ``feedforward=False`` uses the trajectory's position and heading only (the moving
set-point of before).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._engine import layout
from .._engine.control import register
from .._engine.ctrl_linear import heading_error
from .._engine.layout import N_REF, REF_ACC, REF_ATT, REF_POS, REF_VEL
from ..frames import check_frame, frame_signs
from ..linear import linearize
from ..vehicle import Vehicle
from .base import TrajectoryFunction
from .compiled import CompiledController

__all__ = ["LQRDesign", "LQRController", "bryson", "design_lqr", "heading_frame_error"]

#: Default Bryson limits: state (thesis order) and input maxima used when Q, R are not given.
DEFAULT_STATE_MAX = (0.5, 1.0, 0.5, 1.0, 0.3, 1.0, 0.3, 3.0, 0.3, 3.0, 0.5, 3.0)
DEFAULT_INTEGRAL_MAX = (0.5, 0.5)  # m s, rad s
DEFAULT_INPUT_MAX = (5.0, 2.0, 2.0, 0.5)  # N, N, N, N m


def bryson(maxima: ArrayLike) -> NDArray[np.float64]:
    """Bryson's rule: ``diag(1 / max_i^2)``."""
    m = np.asarray(maxima, dtype=float)
    if np.any(~np.isfinite(m)) or np.any(m <= 0):
        raise ValueError(f"Bryson maxima must be finite and > 0, got {m}")
    return np.diag(1.0 / m**2)


@dataclass(frozen=True)
class LQRDesign:
    """The matrices of an LQR/LQI design.

    Attributes
    ----------
    K : numpy.ndarray, shape (4, 12) or (4, 14)
        Feedback gain on ``[state error, xi_z, xi_psi]``.
    Ad, Bd : numpy.ndarray
        The discretised (augmented) hover model it was designed on.
    Q, R : numpy.ndarray
    S : numpy.ndarray
        Solution of the discrete Riccati equation.
    poles : numpy.ndarray
        Closed-loop eigenvalues of ``Ad - Bd K`` (inside the unit circle).
    h : float
    integral : bool
    """

    K: NDArray[np.float64]
    Ad: NDArray[np.float64]
    Bd: NDArray[np.float64]
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    S: NDArray[np.float64]
    poles: NDArray[np.complex128]
    h: float
    integral: bool


def design_lqr(vehicle: Vehicle, frame: str = "ENU", *, Q: ArrayLike | None = None,
               R: ArrayLike | None = None, integral: bool = True, h: float = 0.01) -> LQRDesign:
    """Design the discrete LQR/LQI gain for ``vehicle`` (see the module docstring)."""
    import control

    frame = check_frame(frame)
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"sample time h must be > 0 s, got {h!r}")
    lin = linearize(vehicle, frame)
    n = 14 if integral else 12
    if Q is None:
        Q = bryson(DEFAULT_STATE_MAX + (DEFAULT_INTEGRAL_MAX if integral else ()))
    if R is None:
        R = bryson(DEFAULT_INPUT_MAX)
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    if Q.shape == (1, n):
        Q = np.diag(Q[0])
    if R.shape == (1, 4):
        R = np.diag(R[0])
    if Q.shape != (n, n):
        raise ValueError(f"Q must be {n}x{n} (or a diagonal of {n}), got {Q.shape}")
    if R.shape != (4, 4):
        raise ValueError(f"R must be 4x4 (or a diagonal of 4), got {R.shape}")
    if not np.allclose(Q, Q.T) or np.min(np.linalg.eigvalsh(Q)) < -1e-12:
        raise ValueError("Q must be symmetric positive semi-definite")
    if not np.allclose(R, R.T) or np.min(np.linalg.eigvalsh(R)) <= 0:
        raise ValueError("R must be symmetric positive definite")
    plant = control.c2d(control.ss(lin.A, lin.B, np.eye(12), np.zeros((12, 4))), h,
                        method="zoh")
    Ad = np.zeros((n, n))
    Bd = np.zeros((n, 4))
    Ad[:12, :12] = np.asarray(plant.A)
    Bd[:12] = np.asarray(plant.B)
    if integral:
        Ad[12, 12] = Ad[13, 13] = 1.0
        Ad[12, 4] = h  # xi_z[k+1] = xi_z[k] + h z[k]
        Ad[13, 10] = h  # xi_psi[k+1] = xi_psi[k] + h psi[k]
    K, S, E = control.dlqr(Ad, Bd, Q, R)
    return LQRDesign(np.asarray(K), Ad, Bd, Q, R, np.asarray(S), np.asarray(E), h, integral)


def heading_frame_error(x: NDArray, ref: NDArray, v_ref: ArrayLike | None = None,
                        a_ref: ArrayLike | None = None, sigma: float = 1.0,
                        g: float = 9.81) -> NDArray[np.float64]:
    """The state error ``x - x_ref`` with the position and velocity errors rotated into the
    heading frame (``Rz(-psi)``) and the heading error wrapped to (-pi, pi]: the error the
    MPC (:mod:`quadlab.controllers.mpc`, a Python law) regulates, from the LQR kernel's
    (``quadlab._engine.ctrl_linear.heading_error``, the law written once).

    With ``v_ref`` and ``a_ref`` (m/s, m/s^2, world frame) the state reference holds the
    velocity ``v_ref`` and the roll and pitch of ``a_ref`` at the heading ``psi = x[10]``
    (``sigma`` the frame's thrust sign, ``g`` in m/s^2; module docstring); without them,
    zero velocities and attitudes.
    """
    ref = np.asarray(ref, dtype=float)
    row = np.zeros(N_REF)
    row[REF_POS:REF_POS + 3] = ref[0:3]
    row[REF_ATT + 2] = ref[5]
    ff = v_ref is not None and a_ref is not None
    if ff:
        row[REF_VEL:REF_VEL + 3] = np.asarray(v_ref, dtype=float)
        row[REF_ACC:REF_ACC + 3] = np.asarray(a_ref, dtype=float)
    e = heading_error(np.ascontiguousarray(x, dtype=float), 0, row, 1.0 if ff else 0.0,
                      float(sigma), float(g))
    return np.array(e)


class LQRController(CompiledController):
    """LQR/LQI state feedback as a :class:`~quadlab.controllers.base.Controller`; its law is
    the engine's kernel :func:`quadlab._engine.ctrl_linear.lqr_step`.

    Examples
    --------
    >>> from quadlab import Vehicle
    >>> ctrl = LQRController(Vehicle.preset("benigno2015"))
    >>> ctrl.design.K.shape
    (4, 14)
    """

    def __init__(self, vehicle: Vehicle, frame: str = "ENU", *, Q: ArrayLike | None = None,
                 R: ArrayLike | None = None, integral: bool = True, h: float = 0.01,
                 trajectory: TrajectoryFunction | None = None, feedforward: bool = True) -> None:
        super().__init__()
        self.vehicle = vehicle
        self.frame = check_frame(frame)
        self.sigma, _ = frame_signs(self.frame)  # thrust along body z: +1 ENU, -1 NED
        #: a :class:`~quadlab.simulation.Trajectory` (``trajectory(t) -> (p, v, a, psi)``) or None
        self.trajectory = trajectory
        #: use the trajectory's velocity and acceleration (module docstring)
        self.feedforward = bool(feedforward)
        self.design = design_lqr(vehicle, self.frame, Q=Q, R=R, integral=integral, h=h)
        self.h = h
        self.u0 = np.array([vehicle.m * vehicle.g, 0.0, 0.0, 0.0])

    @property
    def xi(self) -> NDArray[np.float64]:
        """The integrators ``xi_z`` (m s), ``xi_psi`` (rad s), a view of the kernel's state."""
        return self._Z[layout.LQR_Z_XI:layout.LQR_Z_XI + 2]

    def pack(self) -> NDArray[np.float64]:
        """The row of :func:`quadlab._engine.layout.pack_lqr`."""
        return layout.pack_lqr(self)


register(LQRController, LQRController.pack)
