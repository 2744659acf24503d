"""The extension point for controllers."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ..frames import REFERENCE_NAMES

__all__ = ["Controller", "REFERENCE_NAMES", "Loop", "LOOP_TABLE", "loop_of_channel",
           "TrajectoryFunction"]

#: what a controller's ``trajectory`` option accepts: ``trajectory(t) -> (p, v, a, psi)``,
#: position (m), velocity (m/s) and acceleration (m/s^2) in the world frame and the heading
#: (rad) at time ``t`` (s); every :class:`quadlab.simulation.Trajectory` is one
TrajectoryFunction = Callable[
    [float], tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]
]



@dataclass(frozen=True)
class Loop:
    """One control loop of the cascade and where its signals sit (the one loop table).

    Attributes
    ----------
    name : str
        The loop's name in gains files, metrics and the CLI (``"z"``, ``"roll"``...).
    channel : str
        Its reference channel, the name in :data:`REFERENCE_NAMES` (``"phi"`` for roll).
    state : int
        Index of the controlled output in the state vector (thesis order).
    reference : int
        Column of the reference vector (:data:`REFERENCE_NAMES`).
    command : int or None
        The input ``U1..U4`` (0-3) the loop drives directly; None for the position loops,
        which drive the attitude set-points.
    unit : str
        Unit of the controlled output (SI).
    """

    name: str
    channel: str
    state: int
    reference: int
    command: int | None
    unit: str


#: loop name -> :class:`Loop`, in the cascade's order (x, y outermost).
LOOP_TABLE: dict[str, Loop] = {
    lp.name: lp for lp in (
        Loop("x", "x", 0, 0, None, "m"),
        Loop("y", "y", 2, 1, None, "m"),
        Loop("z", "z", 4, 2, 0, "m"),
        Loop("roll", "phi", 6, 3, 1, "rad"),
        Loop("pitch", "theta", 8, 4, 2, "rad"),
        Loop("yaw", "psi", 10, 5, 3, "rad"),
    )
}


def loop_of_channel(channel: str) -> Loop:
    """The loop whose reference channel is ``channel`` (``"phi"`` -> roll)."""
    for lp in LOOP_TABLE.values():
        if lp.channel == channel:
            return lp
    raise KeyError(f"no loop has the reference channel {channel!r}; channels: "
                   f"{', '.join(REFERENCE_NAMES)}")


@runtime_checkable
class Controller(Protocol):
    """What the simulator needs from a controller.

    A controller is called at the control rate (``1/h``) with the time, the full
    state in the thesis order (``quadlab.frames.STATE_NAMES``) and the reference
    ``[x, y, z, phi, theta, psi]`` (m, rad) of that instant; it returns the
    command ``U = [U1, U2, U3, U4]`` (N, N, N, N m), which the simulator holds
    until the next control instant (zero-order hold), or another command level of
    :mod:`quadlab.controllers.commands`: :class:`~quadlab.controllers.commands.ThrustRates`
    (collective thrust and body rates, tracked by the onboard rate loop) or
    :class:`~quadlab.controllers.commands.RotorSpeeds`. ``reset()`` puts it back at
    rest before a run. Write one in plain Python::

        class Hover:
            def __init__(self, vehicle):
                self.u = [vehicle.m * vehicle.g, 0.0, 0.0, 0.0]
            def reset(self):
                pass
            def step(self, t, x, reference):
                return self.u

    The built-in controllers satisfy this protocol too.
    """

    def reset(self) -> None:
        """Return to the initial (rest) state."""
        ...

    def step(self, t: float, x: NDArray[np.float64], reference: NDArray[np.float64]) -> Any:
        """Compute the command (``U``, ``ThrustRates`` or ``RotorSpeeds``) from the time, the
        state and the reference.
        """
        ...
