"""Running the closed loop: what a run takes (``inputs``), how it ended (``results``), single
runs (``single``), many at once (``batch``) and smooth references (``trajectory``).

Every run returns its outcome as a :class:`SimStatus`; a single run gives a
:class:`SimResult`, a batch a :class:`BatchResult` whose ``member(k)`` is the
:class:`SimResult` of member ``k``.
"""

from .._engine.loop import integrate_step  # one physics step (the integrators' order tests)
from .batch import BatchMember, BatchResult, simulate_batch
from .inputs import (
    ACTUATORS,
    INTEGRATORS,
    MODELS,
    Disturbances,
    ReferenceSchedule,
    SimConfig,
    initial_state,
)
from .results import OUTCOMES, SimResult, SimStatus, outcome_message, status_of
from .single import flown_trajectory, simulate, simulate_loop
from .trajectory import Circle, FigureEight, Helix, Trajectory, Waypoints, tracking_metrics

__all__ = [
    "ACTUATORS", "INTEGRATORS", "MODELS", "OUTCOMES",
    "BatchMember", "BatchResult", "Disturbances", "ReferenceSchedule", "SimConfig",
    "SimResult", "SimStatus",
    "flown_trajectory", "initial_state", "integrate_step", "outcome_message",
    "simulate", "simulate_batch", "simulate_loop", "status_of",
    "Trajectory", "Waypoints", "Circle", "Helix", "FigureEight", "tracking_metrics",
]
