"""LQG: the LQR/LQI of :mod:`quadlab.controllers.lqr` fed by a steady-state Kalman filter.

Measurements ``y = Cm x + v``: position, Euler angles and Euler rates (9 of the 12
states; at hover the Euler rates are the body rates). The filter runs on the same
zero-order-hold hover model the LQR was designed on, in predictor form::

    x_hat[k+1] = Ad x_hat[k] + Bd (u[k] - u0) + L (y[k] - Cm x_hat[k])

with ``L, P = dlqe(Ad, G, Cm, Qn, Rn)`` (python-control): ``G`` adds the process noise
``w`` (velocity increments per sample: 3 translational, 3 angular) to the velocity
states, ``Qn`` is its covariance and ``Rn`` the measurement noise covariance. ``P`` is then the
steady-state covariance of ``x - x_hat`` (a priori), which the tests check against the
empirical covariance of a simulated run. The heading enters the model only through the
x/y coupling, so at heading ``psi`` the filter uses ``T Ad T^T`` and ``T L Tm^T`` (``T``
rotating the x/y positions and velocities by ``psi``): the design at heading 0 holds at
every heading.

The controller applies ``U = u0 - K e`` with ``e`` built from ``x_hat`` instead of the
measured state.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._engine import layout
from .._engine.control import register
from ..frames import check_frame
from ..vehicle import Vehicle
from .base import TrajectoryFunction
from .compiled import CompiledController
from .lqr import LQRController

__all__ = ["LQGController", "MEASURED_STATES"]

#: States measured, thesis-order indices: x, y, z, phi, theta, psi and their rates.
MEASURED_STATES = (0, 2, 4, 6, 8, 10, 7, 9, 11)


def _rotation(psi: float, n: int, pairs: tuple[tuple[int, int], ...]) -> NDArray[np.float64]:
    T = np.eye(n)
    c, s = math.cos(psi), math.sin(psi)
    for i, j in pairs:
        T[i, i], T[i, j], T[j, i], T[j, j] = c, -s, s, c
    return T


class LQGController(CompiledController):
    """LQR/LQI on a steady-state Kalman estimate, a :class:`~quadlab.controllers.base.Controller`;
    its law is the engine's kernel :func:`quadlab._engine.ctrl_linear.lqg_step`.

    Parameters
    ----------
    vehicle : Vehicle
    frame : {"ENU", "NED"}
    measurement_std : array_like of 9
        Standard deviations of the measured position (m), angles (rad) and rates (rad/s),
        in :data:`MEASURED_STATES` order; they define ``Rn`` (use the values the simulator
        adds: ``Disturbances.sensor_noise_std``).
    process_std : array_like of 6
        Standard deviations of the unmodelled velocity increments per control sample (m/s
        for x, y, z; rad/s for roll, pitch, yaw); they define ``Qn``. Smaller values trust
        the model more (less noise, more lag).
    trajectory : Trajectory, optional
        The reference to track (``trajectory(t) -> (p, v, a, psi)``), given to the LQR.
    feedforward : bool
        The LQR's feed-forward of the trajectory's velocity and acceleration
        (:mod:`quadlab.controllers.lqr`); the law runs on ``x_hat``, so the attitude
        references of ``a_ref`` are at the estimated heading.
    rotor_limits : bool
        The predictor's command is the one the rotors of ``vehicle`` (the controller's model)
        can give: squared speeds clipped to ``[w_min^2, w_max^2]`` through the mixer, as the
        rotor model (``actuators = "rotors"``) applies it; a scenario with the rotor model
        sets it. False (default): the command as computed, what ideal actuators apply
        however large.
    **lqr_options
        ``Q``, ``R``, ``integral``, ``h`` of the LQR design.
    """

    def __init__(self, vehicle: Vehicle, frame: str = "ENU", *,
                 measurement_std: ArrayLike = (0.01, 0.01, 0.01, 0.002, 0.002, 0.002, 0.01, 0.01,
                                               0.01),
                 process_std: ArrayLike = (0.01, 0.01, 0.01, 0.05, 0.05, 0.05),
                 trajectory: TrajectoryFunction | None = None, feedforward: bool = True,
                 rotor_limits: bool = False, **lqr_options: object) -> None:
        import control

        super().__init__()
        self.frame = check_frame(frame)
        self.rotor_limits = bool(rotor_limits)
        lqr_options.update(trajectory=trajectory, feedforward=feedforward)
        self.lqr = LQRController(vehicle, self.frame, **lqr_options)  # type: ignore[arg-type]
        d = self.lqr.design
        mstd = np.asarray(measurement_std, dtype=float)
        pstd = np.asarray(process_std, dtype=float)
        if mstd.shape != (9,) or np.any(~np.isfinite(mstd)) or np.any(mstd <= 0):
            raise ValueError("measurement_std must be 9 finite numbers > 0 (x, y, z, phi, theta, "
                             "psi, phi', theta', psi')")
        if pstd.shape != (6,) or np.any(~np.isfinite(pstd)) or np.any(pstd < 0):
            raise ValueError("process_std must be 6 finite numbers >= 0")
        self.Ad = d.Ad[:12, :12]
        self.Bd = d.Bd[:12]
        self.Cm = np.zeros((9, 12))
        for r, c in enumerate(MEASURED_STATES):
            self.Cm[r, c] = 1.0
        self.G = np.zeros((12, 6))
        for j, c in enumerate((1, 3, 5, 7, 9, 11)):
            self.G[c, j] = 1.0
        self.Qn = np.diag(pstd**2)
        self.Rn = np.diag(mstd**2)
        L, P, _ = control.dlqe(self.Ad, self.G, self.Cm, self.Qn, self.Rn)
        self.L = np.asarray(L)
        self.P = np.asarray(P)
        self.u0 = self.lqr.u0

    @property
    def trajectory(self) -> TrajectoryFunction | None:  # type: ignore[override]
        """The LQR's trajectory (None for set-points)."""
        return self.lqr.trajectory

    @property
    def feedforward(self) -> bool:
        """The LQR's feed-forward switch."""
        return self.lqr.feedforward

    @property
    def x_hat(self) -> NDArray[np.float64]:
        """The estimate for the coming sample, a view of the kernel's state (zero before the
        first measurement initialises it).
        """
        return self._Z[layout.LQG_Z_XHAT:layout.LQG_Z_XHAT + 12]

    def models(self, psi: float) -> tuple[NDArray, NDArray]:
        """The predictor's ``T Ad T^T`` and ``T L Tm^T`` at heading ``psi`` (``T`` rotating the
        x/y positions and velocities, ``Tm`` the x/y position measurements, by ``psi``).
        """
        T = _rotation(psi, 12, ((0, 2), (1, 3)))
        Tm = _rotation(psi, 9, ((0, 1),))
        return T @ self.Ad @ T.T, T @ self.L @ Tm.T

    def pack(self) -> NDArray[np.float64]:
        """The row of :func:`quadlab._engine.layout.pack_lqg`."""
        return layout.pack_lqg(self)


register(LQGController, LQGController.pack)
