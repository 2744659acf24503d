"""quadlab: a Python laboratory for modelling, analysing and simulating quadrotors.

The public API::

    from quadlab import Vehicle, dynamics, linearize
    v = Vehicle.preset("benigno2015")      # thesis Table 4.1
    lin = linearize(v, frame="NED")         # thesis section 4.1
"""

from .frames import FRAMES, INPUT_NAMES, IX, OUTPUT_NAMES, STATE_NAMES, rotation_matrix
from .linear import HoverLinearization, TransferEntry, linearize
from .model import (
    GimbalLockError,
    GimbalLockWarning,
    dynamics,
    dynamics_newton_euler,
)
from .vehicle import Vehicle, VehicleError

__version__ = "0.1.0"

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
    "rotation_matrix",
    "__version__",
]
