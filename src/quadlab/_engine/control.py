"""One entry point for every compiled controller, and the registry that knows which
controller runs on which kernel.

:func:`control_step` dispatches on the kernel id in a packed controller row
(``P[CP_KIND]``, see :mod:`.layout`) to the engine's own kernels (the ``ctrl_*`` modules).
The engine knows no controller class: each controller module calls :func:`register` with
its class and its pack function (``pack(controller) -> row or None``), and
:func:`pack_controller` packs an object by its exact type (a subclass may change ``step``:
it runs in Python). A kernel written outside the engine registers too
(``register(cls, pack, kernel)``, the kernel compiled with :data:`KERNEL_SIGNATURE`): it gets
a kernel id from :data:`K_EXTENSION` up, and the loop calls it, passed as an argument (one
such kernel per run or batch; docs/controllers.md "Adding a controller").
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import numpy as np
from numba import njit, types

from .ctrl_cascade import cascade_kernel
from .ctrl_linear import lqg_step, lqr_step
from .ctrl_nn import pidnn_kernel
from .ctrl_nonlinear import backstepping_step, fl_step, smc_step
from .ctrl_px4 import px4_kernel
from .ctrl_se3 import se3_step
from .layout import (
    CP_KIND,
    K_BACKSTEPPING,
    K_CASCADE,
    K_FL,
    K_LQG,
    K_LQR,
    K_PIDNN,
    K_PX4,
    K_SE3,
    K_SMC,
    N_CP,
)

#: the signature every kernel compiled outside the engine is compiled with (see :mod:`.layout`)
KERNEL_SIGNATURE = types.void(types.float64, types.float64, *[types.float64[::1]] * 7)
#: the first kernel id of the kernels registered from outside the engine
K_EXTENSION = 64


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
    elif kind == K_PX4:
        px4_kernel(t, h, xm, om, ref, P, Z, u, att)
    else:
        for j in range(4):
            u[j] = np.nan


_PACKERS: dict[type, Callable[[Any], np.ndarray | None]] = {}
_KERNELS: list[Any] = []


def register(cls: type, pack: Callable[[Any], np.ndarray | None], kernel: Any = None) -> int:
    """Register ``pack(controller) -> row (N_CP) or None`` for the objects of type ``cls``.

    ``kernel``: a kernel compiled outside the engine (``numba.njit(KERNEL_SIGNATURE)``); its
    kernel id is returned, for ``pack`` to write at ``P[CP_KIND]``. Without one, the row's
    kernel is one of the engine's (``layout.K_*``) and the id returned is -1.

    Raises
    ------
    TypeError
        If ``kernel`` is not compiled with :data:`KERNEL_SIGNATURE`.
    """
    if kernel is not None and tuple(KERNEL_SIGNATURE.args) not in [
            tuple(s) for s in getattr(kernel, "signatures", ())]:
        raise TypeError(f"{cls.__name__}'s kernel must be compiled with "
                        "numba.njit(KERNEL_SIGNATURE)")
    _PACKERS[cls] = pack
    if kernel is None:
        return -1
    if kernel not in _KERNELS:
        _KERNELS.append(kernel)
    return K_EXTENSION + _KERNELS.index(kernel)


def pack_controller(controller: Any) -> np.ndarray | None:
    """The packed row of a registered controller object, or None when it has no compiled
    kernel (a user's controller, MPC, or a command level other than U1..U4).
    """
    pack = _PACKERS.get(type(controller))  # a subclass may change step(): it runs in Python
    P = None if pack is None else pack(controller)
    assert P is None or P.shape == (N_CP,)
    return P


def kernel_for(P: np.ndarray) -> Any:
    """The kernel that runs the row ``P`` from Python: :func:`control_step`, or the kernel
    registered for its id.
    """
    return control_step if P[CP_KIND] < K_EXTENSION else kernel_of((P,))


def kernel_of(rows: Iterable[np.ndarray]) -> Any:
    """The registered kernel the packed ``rows`` of one run or batch need, or None when they
    run the engine's own kernels only (the loop compiled with the package's cache). The loop
    takes a registered kernel as an argument: numba compiles it for that kernel once per
    process (it cannot cache a function of a function).

    Raises
    ------
    ValueError
        If they need more than one registered kernel.
    """
    kinds = {int(P[CP_KIND]) for P in rows if P[CP_KIND] >= K_EXTENSION}
    if len(kinds) > 1:
        raise ValueError("a run or batch flies one kernel registered outside the engine at "
                         f"most; these rows need {len(kinds)}")
    return _KERNELS[kinds.pop() - K_EXTENSION] if kinds else None
