"""The compiled kernel of the PID cascade complemented by a neural network (``pid-nn``).

The one place its law is written (:class:`quadlab.controllers.pidnn.PIDNN` calls it), on
the packed row of :func:`.layout.pack_pidnn`, updating the state in place. It is the
cascade of :mod:`.ctrl_cascade` (the same PID kernel on the same ``CAS_*`` offsets) with
one addition after each position loop's PID and feed-forward, before the tilt set-points
and the thrust::

    a_x = PID_x + ff_x + A   tanh(MLP_xy(k * [e_x, ev_x, s_x]))       (a_y alike)
    u_z = PID_z + ff_z + m T tanh(MLP_z(k * [e_z, ev_z, s_z]))        (z positive up)

``e`` the position error, ``ev`` the velocity error (reference velocity minus velocity;
the reference velocity is zero for a set-point or with the feed-forward off), ``s`` the
clipped integral of ``e``; ``MLP(f) = w2 . (tanh(W1 f + b1) - tanh(b1))``, zero at
``f = 0`` (no residual in hover at the reference). With every weight zero the additions
are exactly zero and the kernel is the cascade's.
"""

from __future__ import annotations

import math

from numba import njit

from .ctrl_cascade import (
    _clip,
    altitude_command,
    position_commands,
    start_loops,
    thrust_and_attitude,
    tilt_setpoints,
)
from .layout import (
    CAS_ACTIVE,
    CAS_FF,
    CAS_G,
    CAS_M,
    CAS_PID,
    CAS_SIGMA,
    CAS_TILT_MAX,
    NN_ACC_MAX,
    NN_HIDDEN,
    NN_IN,
    NN_INT_MAX,
    NN_NET_XY,
    NN_NET_Z,
    NN_SCALE,
    NN_THRUST_MAX,
    NNW_B1,
    NNW_W1,
    NNW_W2,
    NNZ_INT,
    PID_H,
    REF_ATT,
    REF_POS,
    REF_VEL,
    ST_PSI,
    ST_VX,
    ST_VY,
    ST_VZ,
    ST_X,
    ST_Y,
    ST_Z,
)


@njit(cache=True, error_model="numpy", _nrt=False)
def mlp_kernel(P, net, hidden, f0, f1, f2):
    """``tanh(w2 . (tanh(W1 f + b1) - tanh(b1)))`` of the network whose block starts at
    ``P[net]``.
    """
    o = 0.0
    for k in range(hidden):
        w = net + NNW_W1 + k * NN_IN
        b = P[net + NNW_B1 + k]
        a = P[w] * f0 + P[w + 1] * f1 + P[w + 2] * f2 + b
        o += P[net + NNW_W2 + k] * (math.tanh(a) - math.tanh(b))
    return math.tanh(o)


@njit(cache=True, error_model="numpy", _nrt=False)
def _residual(P, net, hidden, Z, j, e, ev, h):
    """One axis's network output (in [-1, 1]) for error ``e``, velocity error ``ev`` and the
    integral ``Z[NNZ_INT + j]``, which then advances by ``h e`` (clipped).
    """
    s = Z[NNZ_INT + j]
    r = mlp_kernel(P, net, hidden, P[NN_SCALE] * e, P[NN_SCALE + 1] * ev, P[NN_SCALE + 2] * s)
    Z[NNZ_INT + j] = _clip(s + h * e, P[NN_INT_MAX])
    return r


@njit(cache=True, error_model="numpy", _nrt=False)
def pidnn_kernel(t, h, xm, om, ref, P, Z, u, att):
    """The command of the PID cascade plus its networks (the kernel signature of
    :mod:`.layout`; loops x, y, z, roll, pitch, yaw in :data:`LOOPS` order).
    """
    start_loops(P, Z, xm)
    ff = P[CAS_FF] != 0.0
    hidden = int(P[NN_HIDDEN])
    hs = P[CAS_PID + PID_H]  # the loops' sample time, as the Python class uses
    sigma = P[CAS_SIGMA]
    vx = ref[REF_VEL] if ff else 0.0
    vy = ref[REF_VEL + 1] if ff else 0.0
    vz = ref[REF_VEL + 2] if ff else 0.0
    phi_d = ref[REF_ATT]
    theta_d = ref[REF_ATT + 1]
    if P[CAS_ACTIVE] == 1.0:
        ax, ay = position_commands(P, Z, xm, ref)
        rx = _residual(P, NN_NET_XY, hidden, Z, 0, ref[REF_POS] - xm[ST_X], vx - xm[ST_VX], hs)
        ry = _residual(P, NN_NET_XY, hidden, Z, 1, ref[REF_POS + 1] - xm[ST_Y],
                       vy - xm[ST_VY], hs)
        ax = ax + P[NN_ACC_MAX] * rx
        ay = ay + P[NN_ACC_MAX] * ry
        phi_d, theta_d = tilt_setpoints(ax, ay, xm[ST_PSI], sigma, P[CAS_G], P[CAS_TILT_MAX])
    uz = 0.0
    if P[CAS_ACTIVE + 2] == 1.0:
        uz = altitude_command(P, Z, xm, ref)
        rz = _residual(P, NN_NET_Z, hidden, Z, 2, sigma * (ref[REF_POS + 2] - xm[ST_Z]),
                       sigma * (vz - xm[ST_VZ]), hs)
        uz = uz + P[CAS_M] * P[NN_THRUST_MAX] * rz
    thrust_and_attitude(P, Z, xm, ref, uz, phi_d, theta_d, u, att)
