"""Controllers: the discrete PID, the thesis's cascade of SISO loops, LQR/LQI, ...

A Python controller's ``step`` returns one of the command levels of
:mod:`quadlab.controllers.commands`: U1..U4, :class:`ThrustRates` (with the onboard rate
loop) or :class:`RotorSpeeds`.

:data:`REGISTRY` is the one table of built-in controllers (name, class, default design,
compiled or not, what it requires); :data:`BUILTIN` maps a name to its factory
``(vehicle, frame) -> Controller``. Every built-in controller class is in it (the
conformance test ``tests/test_controllers.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .base import REFERENCE_NAMES, Controller
from .cascade import LOOPS, CascadeGains, CascadePID, thesis_gains
from .commands import COMMAND_LEVELS, RateLoopGains, RotorSpeeds, ThrustRates, rate_loop_step
from .geometric import GeometricController
from .lqg import LQGController
from .lqr import LQRController, LQRDesign, bryson, design_lqr
from .mpc import MPCController
from .nonlinear import Backstepping, FeedbackLinearization, SlidingMode
from .pid import PID, PIDGains, pid_step
from .pidnn import PIDNN, PIDNNParams
from .px4 import PX4Controller

if TYPE_CHECKING:  # annotations only
    from ..vehicle import Vehicle


def _pid(vehicle: Vehicle, frame: str = "ENU", feedforward: bool = True,
         **options: Any) -> CascadePID:
    gains = thesis_gains(frame).replace(feedforward=feedforward)
    return CascadePID(gains, vehicle, frame, **options)


def _fl(vehicle: Vehicle, frame: str = "ENU", **options: Any) -> FeedbackLinearization:
    return FeedbackLinearization(vehicle, frame, position=True, **options)


def _backstepping(vehicle: Vehicle, frame: str = "ENU", **options: Any) -> Backstepping:
    return Backstepping(vehicle, frame, position=True, **options)


def _smc(vehicle: Vehicle, frame: str = "ENU", **options: Any) -> SlidingMode:
    return SlidingMode(vehicle, frame, position=True, **options)


@dataclass(frozen=True)
class ControllerInfo:
    """One built-in controller: its name in scenario files and on the command line.

    Attributes
    ----------
    name : str
        ``[controller] type``, ``quadlab compare --controllers``.
    cls : type
        The controller class (for ``pid``, :class:`CascadePID`; a scenario gives its gains).
    factory : callable
        ``factory(vehicle, frame, **options)``: the default design (``options`` go to the
        class, for example ``trajectory=``).
    compiled : bool
        True when the engine runs it compiled (single runs, batches, studies, tuning);
        False: called from Python at the control rate (single runs only).
    requires : str or None
        A module it needs beyond quadlab's core dependencies (``"osqp"`` for MPC).
    position_default : bool
        A model-based law that flies its outer position loop unless ``position = false``.
    feedforward : bool
        It takes ``trajectory=`` and ``feedforward=``: tracks a trajectory with its velocity
        and acceleration feed-forward (the PID cascade through
        ``CascadeGains.feedforward``).
    compared : bool
        In ``quadlab compare``'s default set (``px4`` is not: its rate loop wants the IMU
        rate and a vehicle's real rotor limits, not the 100 Hz thesis cases; name it).
    """

    name: str
    cls: type
    factory: Callable[..., Any]
    compiled: bool = True
    requires: str | None = None
    position_default: bool = False
    feedforward: bool = True
    compared: bool = True

    def available(self) -> bool:
        """True when what it requires is installed."""
        if self.requires is None:
            return True
        import importlib.util

        return importlib.util.find_spec(self.requires) is not None


#: The one registry of built-in controllers: name -> ControllerInfo. Scenario validation,
#: the CLI's lists and ``quadlab compare`` read it.
REGISTRY: dict[str, ControllerInfo] = {info.name: info for info in (
    ControllerInfo("pid", CascadePID, _pid),
    ControllerInfo("lqr", LQRController, LQRController),
    ControllerInfo("lqg", LQGController, LQGController),
    ControllerInfo("se3", GeometricController, GeometricController),
    ControllerInfo("fl", FeedbackLinearization, _fl, position_default=True),
    ControllerInfo("backstepping", Backstepping, _backstepping, position_default=True),
    ControllerInfo("smc", SlidingMode, _smc, position_default=True),
    ControllerInfo("mpc", MPCController, MPCController, compiled=False, requires="osqp"),
    ControllerInfo("pid-nn", PIDNN, PIDNN),
    ControllerInfo("px4", PX4Controller, PX4Controller, compared=False),
)}

def design_period(controller: Any) -> float | None:
    """The sample time (s) a built-in controller was designed for, or None (a controller
    without one, or a user's): the PID cascade's gains and ``CascadePID`` (``h`` of the
    loops), LQR/LQI and MPC (``h``), LQG (its LQR's ``h``).
    """
    if isinstance(controller, CascadeGains):
        return controller.h
    if isinstance(controller, CascadePID):
        return controller.gains.h
    if isinstance(controller, PIDNN):
        return controller.h
    if isinstance(controller, LQGController):
        return controller.lqr.h
    if isinstance(controller, (LQRController, MPCController)):
        return controller.h
    return None


def check_design_period(controller: Any, control_hz: float) -> None:
    """Raise ValueError when a built-in controller was designed for another period than
    ``1 / control_hz`` (its integrators and discrete design would run at the wrong rate).
    """
    h = design_period(controller)
    if h is not None and abs(h - 1.0 / control_hz) > 1e-12:
        what = ("the PID sample time" if isinstance(controller, (CascadeGains, CascadePID))
                else f"{type(controller).__name__}'s design period")
        raise ValueError(f"{what} h = {h:g} s differs from the control period 1/control_hz = "
                         f"{1 / control_hz:g} s: design it with h = 1/control_hz")


#: name -> factory(vehicle, frame) of every built-in controller with its default design.
BUILTIN = {name: info.factory for name, info in REGISTRY.items()}

__all__ = [
    "BUILTIN",
    "design_period",
    "check_design_period",
    "REGISTRY",
    "ControllerInfo",
    "Controller",
    "REFERENCE_NAMES",
    "COMMAND_LEVELS",
    "ThrustRates",
    "RotorSpeeds",
    "RateLoopGains",
    "rate_loop_step",
    "LOOPS",
    "CascadeGains",
    "CascadePID",
    "thesis_gains",
    "PID",
    "PIDGains",
    "pid_step",
    "PIDNN",
    "PIDNNParams",
    "PX4Controller",
    "GeometricController",
    "FeedbackLinearization",
    "Backstepping",
    "SlidingMode",
    "MPCController",
    "LQGController",
    "LQRController",
    "LQRDesign",
    "bryson",
    "design_lqr",
]
