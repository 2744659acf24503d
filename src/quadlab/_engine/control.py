"""One entry point for every compiled controller: :func:`control_step` dispatches on the
kind in a packed controller row (``P[CP_KIND]``, see :mod:`.layout`), and
:func:`pack_controller` packs a built-in controller object into such a row.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .ctrl_cascade import cascade_kernel
from .ctrl_linear import lqg_step, lqr_step
from .ctrl_nn import pidnn_kernel
from .ctrl_nonlinear import backstepping_step, fl_step, smc_step
from .ctrl_se3 import se3_step
from .layout import (
    CP_KIND,
    K_BACKSTEPPING,
    K_CASCADE,
    K_FL,
    K_LQG,
    K_LQR,
    K_PIDNN,
    K_SE3,
    K_SMC,
    N_CP,
    pack_backstepping,
    pack_fl,
    pack_lqg,
    pack_lqr,
    pack_pidnn,
    pack_se3,
    pack_smc,
)


@njit(cache=True, error_model="numpy", _nrt=False)
def control_step(t, h, xm, om, ref, P, Z, u, att):
    """The command of the controller packed in ``P`` (the kernel signature of :mod:`.layout`)."""
    kind = P[CP_KIND]
    if kind == K_CASCADE:
        cascade_kernel(t, h, xm, om, ref, P, Z, u, att)
    elif kind == K_LQR:
        lqr_step(t, h, xm, om, ref, P, Z, u, att)
    elif kind == K_LQG:
        lqg_step(t, h, xm, om, ref, P, Z, u, att)
    elif kind == K_FL:
        fl_step(t, h, xm, om, ref, P, Z, u, att)
    elif kind == K_BACKSTEPPING:
        backstepping_step(t, h, xm, om, ref, P, Z, u, att)
    elif kind == K_SMC:
        smc_step(t, h, xm, om, ref, P, Z, u, att)
    elif kind == K_SE3:
        se3_step(t, h, xm, om, ref, P, Z, u, att)
    elif kind == K_PIDNN:
        pidnn_kernel(t, h, xm, om, ref, P, Z, u, att)
    else:
        for j in range(4):
            u[j] = np.nan


def _packers():
    from ..controllers.geometric import GeometricController
    from ..controllers.lqg import LQGController
    from ..controllers.lqr import LQRController
    from ..controllers.nonlinear import Backstepping, FeedbackLinearization, SlidingMode

    return ((LQGController, pack_lqg), (LQRController, pack_lqr),
            (FeedbackLinearization, pack_fl), (Backstepping, pack_backstepping),
            (SlidingMode, pack_smc), (GeometricController, pack_se3))


def pack_controller(controller) -> np.ndarray | None:
    """The packed row of a built-in controller object, or None when it has no compiled
    kernel (a user's controller, MPC, or a command level other than U1..U4).
    """
    from ..controllers.cascade import CascadePID
    from ..controllers.pidnn import PIDNN
    from .layout import pack_cascade

    if type(controller) is CascadePID:  # a subclass may change step(): it runs in Python
        return pack_cascade(controller.gains, controller.vehicle.m, controller.vehicle.g,
                            controller.frame)
    if type(controller) is PIDNN:  # a subclass may change step(): it runs in Python
        return pack_pidnn(controller.params, controller.vehicle.m, controller.vehicle.g,
                          controller.frame)
    for cls, pack in _packers():
        if type(controller) is cls:  # a subclass may change step(): it runs in Python
            if getattr(controller, "output", "inputs") != "inputs":
                return None
            P = pack(controller)
            assert P.shape == (N_CP,)
            return P
    return None
