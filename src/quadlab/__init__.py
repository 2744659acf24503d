"""quadlab: a Python laboratory for modelling, analysing, tuning and simulating quadrotors.

The workflow from this one namespace: a vehicle, its model and linearisation, scenarios
and their simulation, a single run of any controller, a batch, a study, tuning and the
comparison of controllers::

    >>> import quadlab as ql
    >>> v = ql.Vehicle.preset("benigno2015")             # thesis Table 4.1
    >>> lin = ql.linearize(v, frame="NED")                # thesis section 4.1
    >>> results = [ql.simulate(s) for s in ql.load_scenarios("thesis")]   # chapter 5
    >>> [r.status.value for r in results][:2]
    ['completed', 'completed']
    >>> gains = ql.thesis_gains().replace(loops=("x", "y", "z", "roll", "pitch", "yaw"))
    >>> refs = ql.ReferenceSchedule(steps={"x": [(0.0, 1.0)], "z": [(0.0, 1.0)]})
    >>> one = ql.simulate_loop(v, gains, refs, config=ql.SimConfig(duration=5.0))
    >>> lqr = ql.simulate_loop(v, ql.REGISTRY["lqr"].factory(v), refs)   # compiled too
    >>> batch = ql.simulate_batch([ql.BatchMember(v.replace(m=m), gains, refs)
    ...                            for m in (1.1, 1.2, 1.3)], config=ql.SimConfig(duration=5.0))
    >>> batch.status_names()
    ['completed', 'completed', 'completed']

``tune``, ``load_study``, ``run_study`` and ``run_comparison`` load their modules on first
use (``quadlab.tuning``, ``quadlab.studies``, ``quadlab.studies.compare``).
"""

from typing import Any

from . import _jitcache  # noqa: F401  (first: drops stale compiled code, see _jitcache)
from ._version import __version__
from .config.scenarios import Scenario, load_scenarios
from .controllers import REGISTRY, CascadeGains, PIDGains, thesis_gains
from .errors import ScenarioError
from .faults import RotorFault, SensorFault
from .frames import FRAMES, INPUT_NAMES, IX, OUTPUT_NAMES, STATE_NAMES, rotation_matrix
from .linear import HoverLinearization, TransferEntry, linearize
from .metrics import StepMetrics, step_metrics
from .model import (
    GimbalLockError,
    GimbalLockWarning,
    dynamics,
    dynamics_newton_euler,
)
from .simulation import (
    BatchMember,
    BatchResult,
    Disturbances,
    ReferenceSchedule,
    SimConfig,
    SimResult,
    SimStatus,
    simulate_batch,
    simulate_loop,
)
from .simulation.single import simulate
from .trim import Linearization, TrimError, TrimPoint, closed_loop_nlsys, plant_nlsys, trim
from .vehicle import Vehicle, VehicleError

__all__ = [
    "FRAMES",
    "INPUT_NAMES",
    "IX",
    "OUTPUT_NAMES",
    "STATE_NAMES",
    "GimbalLockError",
    "GimbalLockWarning",
    "HoverLinearization",
    "TransferEntry",
    "Vehicle",
    "VehicleError",
    "dynamics",
    "dynamics_newton_euler",
    "linearize",
    "load_scenarios",
    "simulate",
    "step_metrics",
    "Scenario",
    "ScenarioError",
    "SimConfig",
    "SimResult",
    "SimStatus",
    "StepMetrics",
    "rotation_matrix",
    "trim",
    "TrimPoint",
    "TrimError",
    "Linearization",
    "plant_nlsys",
    "closed_loop_nlsys",
    "Disturbances",
    "RotorFault",
    "SensorFault",
    "ReferenceSchedule",
    "simulate_loop",
    "BatchMember",
    "BatchResult",
    "simulate_batch",
    "REGISTRY",
    "CascadeGains",
    "PIDGains",
    "thesis_gains",
    "tune",
    "load_study",
    "run_study",
    "run_comparison",
    "__version__",
]

_LAZY = {"tune": "tuning", "load_study": "studies", "run_study": "studies",
         "run_comparison": "studies.compare"}


def __getattr__(name: str) -> Any:  # the heavier parts load on first use
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'quadlab' has no attribute {name!r}")
