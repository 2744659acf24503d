"""Model-based nonlinear attitude/altitude controllers: feedback linearisation,
backstepping and sliding mode (thesis chapter 2: Mistler et al. 2001; Bouabdallah and
Siegwart 2005; Madani and Benallegue 2006; Xu and Ozguner 2006).

All three impose desired Euler-angle accelerations ``eta_dd = v`` and a desired vertical
acceleration ``z_dd = v_z`` by inverting the model (the controller's model of the vehicle,
which may differ from the plant)::

    tau = I (W(eta) v + W_dot(eta, eta_dot) eta_dot) + omega x I omega    (omega = W eta_dot)
    U1 = m (v_z + sigma g) / (sigma cos(phi) cos(theta)),  U2 = tau_x / l, U3 = tau_y / l,
    U4 = tau_z

which is exact on the nominal model: the closed loop of ``eta`` and ``z`` is then the
designed one. They differ in how ``v`` is chosen (per axis, error ``e = y - y_d``):

* **feedback linearisation**: ``v = y_dd_d - k_d e_dot - k_p e``: linear second-order error
  dynamics ``e_dd + k_d e_dot + k_p e = 0`` with ``k_p = w^2``, ``k_d = 2 zeta w``;
* **backstepping**: ``e1 = y_d - y``, virtual rate ``alpha = y_dot_d + c1 e1``,
  ``e2 = y_dot - alpha``, ``v = y_dd_d + c1 (y_dot_d - y_dot) + e1 - c2 e2``. With
  ``V = (e1^2 + e2^2) / 2``, ``V_dot = -c1 e1^2 - c2 e2^2 <= 0`` (Lyapunov);
* **sliding mode**: surface ``s = e_dot + lam e``; ``v = y_dd_d - lam e_dot - k sat(s / phi)
  - eta s`` drives ``s`` to the boundary layer ``|s| <= phi`` in finite time and keeps it
  there; ``phi -> 0`` is the discontinuous law (chattering), the boundary layer trades a
  small tracking error for smooth commands.

An optional outer position loop (``position=True``) turns x/y errors into roll/pitch
set-points as the PID cascade does (PD on the position, heading rotation, tilt limit):
``k_p = w_p^2``, ``k_d = 2 zeta_p w_p`` with ``w_p = position_bandwidth`` and ``zeta_p =
position_damping`` (0.9; feedback linearisation's ``damping`` unless given).

Feed-forward (``feedforward=True``, the default; it acts when a ``trajectory`` gives the
velocity ``v_ref`` and acceleration ``a_ref``, world frame): the outer law is the tracking
one, ``a = a_ref + k_p (p_ref - p) + k_d (v_ref - v)`` for x and y, turned into the
roll/pitch set-points as above, and the z axis tracks with ``y_d = z_ref``,
``y_dot_d = v_ref_z``, ``y_dd_d = a_ref_z`` (so ``e_dot = z_dot - v_ref_z`` in the laws
above, and ``y_dd_d`` is added to ``v_z``). The roll, pitch and yaw set-points are held
between samples (``y_dot_d = y_dd_d = 0``: their rates need the jerk and the yaw rate,
which the reference does not carry). ``feedforward=False`` uses the trajectory's position
and heading only (a moving set-point, as before).
"""

from __future__ import annotations

import math
import numbers

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._engine import layout
from .._engine.control import register
from ..errors import InputError
from ..frames import check_frame, frame_signs
from ..vehicle import Vehicle
from .base import TrajectoryFunction
from .compiled import CompiledController

__all__ = ["FeedbackLinearization", "Backstepping", "SlidingMode"]


def _check_positive(who: str, **values: float) -> None:
    """Raise InputError naming the first value that is not a finite number > 0."""
    for name, v in values.items():
        if not (isinstance(v, numbers.Real) and math.isfinite(v) and v > 0):
            raise InputError(f"{who}: {name} must be a finite number > 0, got {v!r}")


class _ModelBased(CompiledController):
    """Shared options: the controller's model, the optional position loop, the feed-forward;
    the law is the engine's kernel (:mod:`quadlab._engine.ctrl_nonlinear`).
    """

    def __init__(self, vehicle: Vehicle, frame: str = "ENU", *, position: bool = False,
                 position_bandwidth: float = 1.0, position_damping: float = 0.9,
                 tilt_max: float = 0.35,
                 trajectory: TrajectoryFunction | None = None, feedforward: bool = True) -> None:
        super().__init__()
        self.vehicle = vehicle
        #: a :class:`~quadlab.simulation.Trajectory` (``trajectory(t) -> (p, v, a, psi)``) or None
        self.trajectory = trajectory
        #: use the trajectory's velocity and acceleration (module docstring)
        self.feedforward = bool(feedforward)
        self.frame = check_frame(frame)
        self.sigma, _ = frame_signs(self.frame)
        self.position = position
        _check_positive(type(self).__name__, position_bandwidth=position_bandwidth,
                        position_damping=position_damping)
        self.kp_pos = position_bandwidth**2
        self.kd_pos = 2 * position_damping * position_bandwidth
        if not (0 < tilt_max < math.pi / 2):
            raise ValueError(f"tilt_max must be in (0, pi/2), got {tilt_max!r}")
        self.tilt_max = tilt_max


class FeedbackLinearization(_ModelBased):
    """Exact feedback linearisation with linear error dynamics ``e_dd + k_d e_dot + k_p e = 0``.

    ``attitude_bandwidth`` / ``altitude_bandwidth`` (rad/s) and ``damping`` set
    ``k_p = w^2``, ``k_d = 2 zeta w``; ``damping`` is the position loop's too (its
    ``position_bandwidth``), unless ``position_damping`` is given.
    """

    def __init__(self, vehicle: Vehicle, frame: str = "ENU", *, attitude_bandwidth: float = 12.0,
                 altitude_bandwidth: float = 3.0, damping: float = 0.9, **kw: object) -> None:
        _check_positive("FeedbackLinearization", attitude_bandwidth=attitude_bandwidth,
                        altitude_bandwidth=altitude_bandwidth, damping=damping)
        kw.setdefault("position_damping", damping)
        super().__init__(vehicle, frame, **kw)  # type: ignore[arg-type]
        w = np.array([attitude_bandwidth] * 3 + [altitude_bandwidth])
        self.kp = w**2
        self.kd = 2 * damping * w

    def pack(self) -> NDArray[np.float64]:
        """The row of :func:`quadlab._engine.layout.pack_fl`."""
        return layout.pack_fl(self)


class Backstepping(_ModelBased):
    """Integrator backstepping with ``V = (e1^2 + e2^2)/2`` and ``V_dot = -c1 e1^2 - c2 e2^2``.

    ``c1`` and ``c2`` (1/s) per axis ``[roll, pitch, yaw, z]``.
    """

    def __init__(self, vehicle: Vehicle, frame: str = "ENU", *,
                 c1: ArrayLike = (10.0, 10.0, 10.0, 2.5), c2: ArrayLike = (12.0, 12.0, 12.0, 3.0),
                 **kw: object) -> None:
        super().__init__(vehicle, frame, **kw)  # type: ignore[arg-type]
        self.c1 = np.asarray(c1, dtype=float)
        self.c2 = np.asarray(c2, dtype=float)
        if self.c1.shape != (4,) or self.c2.shape != (4,) or np.any(self.c1 <= 0) or np.any(
                self.c2 <= 0):
            raise ValueError("c1 and c2 must be 4 positive gains [roll, pitch, yaw, z]")

    def lyapunov(self, e: NDArray, e_dot: NDArray) -> NDArray:
        """``V`` per axis for errors ``e = y - y_d`` and rates (set-points at rest)."""
        e1 = -e
        e2 = e_dot - self.c1 * e1
        return 0.5 * (e1**2 + e2**2)

    def pack(self) -> NDArray[np.float64]:
        """The row of :func:`quadlab._engine.layout.pack_backstepping`."""
        return layout.pack_backstepping(self)


class SlidingMode(_ModelBased):
    """Sliding mode with a boundary layer: ``s = e_dot + lam e``,
    ``v = -lam e_dot - k sat(s/phi) - eta s``.

    ``lam`` (1/s), ``k`` (switching gain, per axis units/s^2), ``eta`` (1/s) and the
    boundary-layer width ``phi`` per axis ``[roll, pitch, yaw, z]``.
    """

    def __init__(self, vehicle: Vehicle, frame: str = "ENU", *,
                 lam: ArrayLike = (8.0, 8.0, 8.0, 2.0), k: ArrayLike = (5.0, 5.0, 5.0, 2.0),
                 eta: ArrayLike = (10.0, 10.0, 10.0, 3.0),
                 phi: ArrayLike = (0.05, 0.05, 0.05, 0.1), **kw: object) -> None:
        super().__init__(vehicle, frame, **kw)  # type: ignore[arg-type]
        self.lam, self.k, self.eta, self.phi = (np.asarray(a, dtype=float) for a in
                                                (lam, k, eta, phi))
        for name in ("lam", "k", "eta", "phi"):
            a = getattr(self, name)
            if a.shape != (4,) or np.any(a <= 0) or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be 4 positive numbers [roll, pitch, yaw, z]")

    def surface(self, e: NDArray, e_dot: NDArray) -> NDArray:
        """The sliding variable ``s = e_dot + lam e``."""
        return e_dot + self.lam * e

    def pack(self) -> NDArray[np.float64]:
        """The row of :func:`quadlab._engine.layout.pack_smc`."""
        return layout.pack_smc(self)


for _cls in (FeedbackLinearization, Backstepping, SlidingMode):
    register(_cls, _cls.pack)
