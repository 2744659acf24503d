"""Controllers: the discrete PID and the thesis's cascade of SISO loops."""

from .base import REFERENCE_NAMES, Controller
from .cascade import LOOPS, CascadeGains, CascadePID, thesis_gains
from .pid import PID, PIDGains, pid_step

__all__ = [
    "Controller",
    "REFERENCE_NAMES",
    "LOOPS",
    "CascadeGains",
    "CascadePID",
    "thesis_gains",
    "PID",
    "PIDGains",
    "pid_step",
]
