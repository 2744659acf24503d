"""The base of the controllers whose law is a compiled kernel of the engine: the class holds
the options, the design and the packing (:meth:`CompiledController.pack`); its ``step``
calls the kernel the simulator runs in its loop, so the law is written once (in
``quadlab._engine.ctrl_*``); the state (integrators, estimate) is the kernel's state row.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._engine.control import kernel_for
from .._engine.layout import N_REF, N_Z
from ..frames import euler_rates_matrix
from .base import TrajectoryFunction

__all__ = ["CompiledController", "step_inputs"]


def step_inputs(who: str, t: float, x: ArrayLike, reference: ArrayLike,
                trajectory: TrajectoryFunction | None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The state (checked, contiguous) and the engine's reference row of one ``step`` of the
    compiled controllers: ``[x, y, z, phi, theta, psi]``, then the trajectory's position,
    heading, velocity and acceleration at ``t`` over them when there is one.
    """
    x = np.ascontiguousarray(x, dtype=float)
    reference = np.asarray(reference, dtype=float)
    if x.shape != (12,) or reference.shape != (6,):  # the kernels do not check bounds
        raise ValueError(f"{who}.step needs a state of 12 and a reference of 6 values, got "
                         f"shapes {x.shape} and {reference.shape}")
    ref = np.zeros(N_REF)
    ref[:6] = reference
    if trajectory is not None:
        p, v, a, psi = trajectory(t)
        ref[0:3] = p
        ref[5] = psi
        ref[6:9] = v
        ref[9:12] = a
    return x, ref


class CompiledController:
    """A subclass sets its options in ``__init__`` (calling this one's) and defines
    :meth:`pack`; ``trajectory`` (``trajectory(t) -> (p, v, a, psi)``, or None) gives the
    position and heading references and the feed-forward, as the simulator's reference
    table does; ``attitude_reference`` holds the roll and pitch set-points of the last step.
    """

    trajectory: TrajectoryFunction | None = None

    def __init__(self) -> None:
        self._Z = np.zeros(N_Z)
        self.attitude_reference = np.zeros(2)

    def pack(self) -> NDArray[np.float64]:
        """The packed row of the kernel (``N_CP``), from the controller's current options."""
        raise NotImplementedError

    def reset(self) -> None:
        """Back to rest: the kernel's state row zeroed."""
        self._Z[:] = 0.0

    def step(self, t: float, x: ArrayLike, reference: ArrayLike,
             omega: ArrayLike | None = None) -> NDArray[np.float64]:
        """``U`` for state ``x`` and reference ``[x, y, z, phi, theta, psi]`` (the trajectory's
        position, heading and feed-forward over them when there is one).

        ``omega``: the body rates (rad/s) the quaternion plant measures; default ``W(eta)
        eta_dot`` of the state, as the engine gives the Euler-angle plants' kernels.
        """
        x, ref = step_inputs(type(self).__name__, t, x, reference, self.trajectory)
        om = (euler_rates_matrix(x[6], x[8]) @ x[[7, 9, 11]] if omega is None
              else np.asarray(omega, dtype=float))
        u = np.zeros(4)
        P = self.pack()
        kernel_for(P)(float(t), 0.0, x, np.ascontiguousarray(om), ref, P, self._Z, u,
                      self.attitude_reference)
        return u
