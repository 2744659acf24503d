"""Geometric tracking control on SE(3) (Lee, Leok and McClamroch, CDC 2010).

With position error ``e_x = p - p_d`` and velocity error ``e_v = v - v_d`` (world frame),
the desired force ``F = -k_x e_x - k_v e_v + sigma m g e3 + m a_d`` (``sigma = +1`` for z
up, ``-1`` for z down) sets the thrust direction and magnitude::

    b3d = sigma F / |F|,   f = sigma F . (R e3)            (U1 = f)
    b1d from the desired heading psi_d: b2d = b3d x b1c / |b3d x b1c|, b1d = b2d x b3d
    R_d = [b1d b2d b3d]
    e_R = 1/2 vee(R_d^T R - R^T R_d),   e_W = W - R^T R_d W_d   (W_d = 0 here)
    M = -k_R e_R - k_W e_W + W x J W                         (U2, U3 = M_x/l, M_y/l, U4 = M_z)

Where the construction of ``R_d`` has no answer it keeps what it can: a zero desired force
(free fall asked for, ``f = 0``) keeps the body's z axis as ``b3d``, and ``b3d`` along
``b1c`` takes ``b2d = (-sin psi_d, cos psi_d, 0)`` (Lee et al. leave both undefined).

``R`` is built from the Euler angles of the state (``quadlab.frames.rotation_matrix``; they
are derived from the quaternion plant's attitude, which passes theta = +-90 deg) and the
body rates ``W`` (given by the simulator with the quaternion plant; otherwise
``W(eta) eta_dot``, singular at +-90 deg). The errors live on SO(3), so the attitude loop
does not go through the Euler angles: large attitude errors are handled without the
small-angle assumptions of the thesis's cascade. Feed-forward of velocity and acceleration
comes from a :class:`~quadlab.simulation.Trajectory` when one is given (``feedforward=False``
keeps its position and heading and drops ``v_d``, ``a_d``); otherwise the reference
position is a set-point. The desired angular velocity is taken as zero (it needs
the jerk).

Command level (``output``): ``"inputs"`` (default) returns U as above; ``"rates"`` returns
the thrust ``f`` and desired body rates ``omega_d = -k_att e_R`` (``k_att`` = the attitude
bandwidth, rad/s) as a :class:`~quadlab.controllers.commands.ThrustRates`, tracked by the
onboard rate loop (``rate_loop``, :class:`~quadlab.controllers.commands.RateLoopGains`): with
its P gain ``kp`` the attitude loop is ``s^2 + kp s + kp k_att`` (defaults 15 and 50 rad/s:
27 rad/s, damping 0.91); ``"rotors"`` returns the rotor speeds of U through the mixer
(``w^2 = M^-1 U``, a negative square floored at 0) as a
:class:`~quadlab.controllers.commands.RotorSpeeds`.

Default gains scale with the vehicle: ``k_x = m w_p^2``, ``k_v = 2 zeta m w_p`` (position
bandwidth ``w_p = 2`` rad/s, ``zeta = 0.9``), ``k_R = J w_a^2``, ``k_W = 2 zeta_a J w_a``
(attitude bandwidth ``w_a = 15`` rad/s, ``zeta_a = 0.8``), per axis of ``J``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._engine import layout
from .._engine.control import register
from .._engine.ctrl_se3 import se3_thrust_and_error
from ..frames import check_frame, frame_signs
from ..mixer import mixing_matrix
from ..vehicle import Vehicle
from .base import TrajectoryFunction
from .commands import COMMAND_LEVELS, RateLoopGains, RotorSpeeds, ThrustRates
from .compiled import CompiledController, step_inputs

__all__ = ["GeometricController"]


class GeometricController(CompiledController):
    """SE(3) tracking control as a :class:`~quadlab.controllers.base.Controller`; its law is
    the engine's kernel :func:`quadlab._engine.ctrl_se3.se3_step`.
    """

    def __init__(self, vehicle: Vehicle, frame: str = "ENU", *,
                 trajectory: TrajectoryFunction | None = None,
                 position_bandwidth: float = 2.0, attitude_bandwidth: float = 15.0,
                 damping: float = 0.9, attitude_damping: float = 0.8,
                 output: str = "inputs", rate_loop: RateLoopGains | dict | None = None,
                 feedforward: bool = True) -> None:
        if output not in COMMAND_LEVELS:
            raise ValueError(f"output must be one of {', '.join(COMMAND_LEVELS)}, got {output!r}")
        if rate_loop is not None and output != "rates":
            raise ValueError("rate_loop needs output = 'rates'")
        super().__init__()
        self.output = output
        #: the onboard rate loop's gains (read by the simulator for output = "rates")
        self.rate_loop = RateLoopGains.from_options(rate_loop) if output == "rates" else None
        self.k_att = attitude_bandwidth
        self._Minv = np.linalg.inv(mixing_matrix(vehicle, frame)) if output == "rotors" else None
        self.vehicle = vehicle
        self.frame = check_frame(frame)
        self.sigma, _ = frame_signs(self.frame)
        for name, v in (("position_bandwidth", position_bandwidth),
                        ("attitude_bandwidth", attitude_bandwidth), ("damping", damping),
                        ("attitude_damping", attitude_damping)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        m = vehicle.m
        self.J = np.array([vehicle.Ixx, vehicle.Iyy, vehicle.Izz])
        self.kx = m * position_bandwidth**2
        self.kv = 2 * damping * m * position_bandwidth
        self.kR = self.J * attitude_bandwidth**2
        self.kW = 2 * attitude_damping * self.J * attitude_bandwidth
        self.trajectory = trajectory
        #: use the trajectory's velocity and acceleration (``v_d``, ``a_d``)
        self.feedforward = bool(feedforward)

    def pack(self) -> NDArray[np.float64]:
        """The row of :func:`quadlab._engine.layout.pack_se3` (any ``output``)."""
        return layout.pack_se3(self)

    def step(self, t: float, x: ArrayLike, reference: ArrayLike,  # type: ignore[override]
             omega: ArrayLike | None = None) -> NDArray[np.float64] | ThrustRates | RotorSpeeds:
        """``U`` (or the command of ``output``) from the state and the reference (or the
        trajectory's feed-forward).

        ``omega``: the body rates (rad/s), which the quaternion plant gives (its Euler rates
        are singular at pitch +-90 deg); default ``W(eta) eta_dot`` from the state.
        """
        if self.output == "rates":
            xs, ref = step_inputs("GeometricController", t, x, reference, self.trajectory)
            f, *eR = se3_thrust_and_error(xs, ref, self.pack())
            return ThrustRates(f, *(-self.k_att * e for e in eR))
        U = super().step(t, x, reference, omega)
        if self.output == "rotors":
            assert self._Minv is not None
            return RotorSpeeds.of(np.sqrt(np.maximum(self._Minv @ U, 0.0)))
        return U


register(GeometricController,  # the engine flies U1..U4: the other outputs run in Python
         lambda c: c.pack() if c.output == "inputs" else None)
