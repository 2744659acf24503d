"""Compiled kernels of the linear controllers: LQR/LQI and LQG.

:func:`lqr_step` and :func:`lqg_step` are the laws of
:class:`~quadlab.controllers.lqr.LQRController` and
:class:`~quadlab.controllers.lqg.LQGController` (whose ``step`` calls them: the one place
they are written), in scalars with the engine's one kernel signature (:mod:`.layout`).
Their parameters are packed by :func:`.layout.pack_lqr` and :func:`.layout.pack_lqg`; their
state (the LQI integrators,
and for the LQG the estimate ``x_hat`` and whether it has been initialised) lives in
``Z``, which the classes' ``reset()`` zeroes.

Both use ``ref[REF_POS:REF_POS + 3]``, the heading ``ref[REF_ATT + 2]`` and, with
``P[LQR_FF]`` set, the feed-forward ``ref[REF_VEL:]``, ``ref[REF_ACC:]`` (zero for a
set-point) (the error of :func:`heading_error`, which the MPC uses too: the
state reference holds ``v_ref`` and the roll and pitch of ``a_ref``, the command adds
``sigma m a_ref_z`` to U1); the roll and pitch references of ``ref`` are ignored and
recorded as given in ``att``. The integrators step by the controller's own sample time
``P[LQR_H]``, not by the ``h`` argument.

The LQG's heading-rotated model ``T Ad T^T`` and gain ``T L Tm^T`` are applied as
rotations of the vectors around the heading-0 matrices, so no matrix is formed per call.
"""

from __future__ import annotations

import math

from numba import njit

from ..frames import IX
from .layout import (
    LQG_AD,
    LQG_BD,
    LQG_L,
    LQG_MEAS,
    LQG_MIX,
    LQG_MIXINV,
    LQG_NX,
    LQG_NY,
    LQG_SAT,
    LQG_W2MAX,
    LQG_W2MIN,
    LQG_Z_NEXT,
    LQG_Z_STARTED,
    LQG_Z_U,
    LQG_Z_XHAT,
    LQR_FF,
    LQR_G,
    LQR_H,
    LQR_INTEGRAL,
    LQR_K,
    LQR_M,
    LQR_NK,
    LQR_SIGMA,
    LQR_U0,
    LQR_Z_XI,
    REF_ACC,
    REF_ATT,
    REF_POS,
    REF_VEL,
)

__all__ = ["lqr_step", "lqg_step", "heading_error"]

# state indices (thesis order) as compile-time constants
_X, _XD, _Y, _YD, _Z = IX.x, IX.xd, IX.y, IX.yd, IX.z
_PHI, _PHID, _THETA, _THETAD, _PSI, _PSID = IX.phi, IX.phid, IX.theta, IX.thetad, IX.psi, IX.psid
_ZD = IX.zd
# the measurement rows of the x and y positions, which the LQG's Tm rotates
_MX, _MY = 0, 1


@njit(cache=True, error_model="numpy", inline="always", _nrt=False)
def heading_error(x, i0, ref, ff, sigma, g):
    """The state error ``x[i0:i0 + 12] - x_ref`` with the position and velocity errors
    rotated into the heading frame (``Rz(-psi)``) and the heading error wrapped to (-pi, pi],
    as 12 scalars (thesis order): the error the LQR regulates (and the MPC,
    :func:`quadlab.controllers.lqr.heading_frame_error`). With ``ff`` nonzero the state
    reference holds ``v_ref`` and the roll and pitch of ``a_ref`` at the heading ``psi``
    (``sigma`` the frame's thrust sign, ``g`` in m/s^2); else zero velocities and attitudes.
    """
    psi = x[i0 + _PSI]
    e0 = x[i0 + _X] - ref[REF_POS]
    e2 = x[i0 + _Y] - ref[REF_POS + 1]
    e4 = x[i0 + _Z] - ref[REF_POS + 2]
    d = psi - ref[REF_ATT + 2]
    e10 = math.atan2(math.sin(d), math.cos(d))
    c = math.cos(psi)
    s = math.sin(psi)
    r0 = c * e0 + s * e2
    r2 = -s * e0 + c * e2
    v1 = x[i0 + _XD]
    v3 = x[i0 + _YD]
    e5 = x[i0 + _ZD]
    e6 = x[i0 + _PHI]
    e8 = x[i0 + _THETA]
    if ff != 0.0:  # the state reference of the trajectory: v_ref, tilt of a_ref
        v1 = v1 - ref[REF_VEL]
        v3 = v3 - ref[REF_VEL + 1]
        e5 = e5 - ref[REF_VEL + 2]
        ax = ref[REF_ACC]
        ay = ref[REF_ACC + 1]
        sg = sigma / g
        e8 = e8 - sg * (c * ax + s * ay)
        e6 = e6 - sg * (s * ax - c * ay)
    r1 = c * v1 + s * v3
    r3 = -s * v1 + c * v3
    return (r0, r1, r2, r3, e4, e5, e6, x[i0 + _PHID], e8, x[i0 + _THETAD], e10,
            x[i0 + _PSID])


@njit(cache=True, error_model="numpy", inline="always", _nrt=False)
def _lqr_law(x, i0, ref, P, Z, u):
    """``u = u0 - K e`` for the state ``x[i0:i0 + 12]`` and step the integrators in ``Z``.

    ``e`` is :func:`heading_error` augmented with the integrators (before their update).
    """
    r0, r1, r2, r3, e4, e5, e6, e7, e8, e9, e10, e11 = heading_error(
        x, i0, ref, P[LQR_FF], P[LQR_SIGMA], P[LQR_G])
    u1_ff = 0.0
    if P[LQR_FF] != 0.0:  # the thrust of the trajectory's vertical acceleration
        u1_ff = P[LQR_SIGMA] * P[LQR_M] * ref[REF_ACC + 2]
    xi0 = Z[LQR_Z_XI]
    xi1 = Z[LQR_Z_XI + 1]
    for r in range(4):
        k = LQR_K + r * LQR_NK
        acc = (P[k] * r0 + P[k + 1] * r1 + P[k + 2] * r2 + P[k + 3] * r3 + P[k + 4] * e4
               + P[k + 5] * e5 + P[k + 6] * e6 + P[k + 7] * e7 + P[k + 8] * e8
               + P[k + 9] * e9 + P[k + 10] * e10 + P[k + 11] * e11)
        if P[LQR_INTEGRAL] != 0.0:
            acc = acc + P[k + 12] * xi0 + P[k + 13] * xi1
        u[r] = P[LQR_U0 + r] - acc
    u[0] = u[0] + u1_ff
    if P[LQR_INTEGRAL] != 0.0:  # forward Euler, after the command
        h = P[LQR_H]
        Z[LQR_Z_XI] = xi0 + h * e4
        Z[LQR_Z_XI + 1] = xi1 + h * e10


@njit(cache=True, error_model="numpy", _nrt=False)
def lqr_step(t, h, xm, om, ref, P, Z, u, att):
    """U1..U4 of the LQR/LQI controller into ``u``; the reference roll and pitch into ``att``.

    Parameters
    ----------
    t, h : float
        Control instant and period (s); unused (the integrators step by ``P[LQR_H]``).
    xm : ndarray (12,)
        Measured state, thesis order.
    om : ndarray (3,)
        Measured body rates (rad/s); unused.
    ref : ndarray (N_REF,)
        Reference: the position, the heading and (with ``P[LQR_FF]``) the feed-forward.
    P : ndarray (N_CP,)
        Parameters packed by :func:`quadlab._engine.layout.pack_lqr`.
    Z : ndarray (N_Z,)
        Controller state: the integrators ``Z[LQR_Z_XI:LQR_Z_XI + 2]``, updated.
    u : ndarray (4,)
        Receives U1 (N), U2, U3 (N), U4 (N m).
    att : ndarray (2,)
        Receives ``ref[REF_ATT]``, ``ref[REF_ATT + 1]`` (the class has no attitude set-point).
    """
    _lqr_law(xm, 0, ref, P, Z, u)
    att[0] = ref[REF_ATT]
    att[1] = ref[REF_ATT + 1]


@njit(cache=True, error_model="numpy", inline="always", _nrt=False)
def _ad_row(P, i, Z, w0, w1, w2, w3):
    """Row ``i`` of ``Ad w`` with ``w = T^T x_hat``: ``w[0:4]`` given, the rest ``x_hat``."""
    a = LQG_AD + i * LQG_NX
    acc = P[a] * w0 + P[a + 1] * w1 + P[a + 2] * w2 + P[a + 3] * w3
    for j in range(4, LQG_NX):
        acc += P[a + j] * Z[LQG_Z_XHAT + j]
    return acc


@njit(cache=True, error_model="numpy", inline="always", _nrt=False)
def _l_row(P, i, Z, xm, g0, g1):
    """Row ``i`` of ``L g`` with ``g = Tm^T (y - Cm x_hat)``: ``g[0:2]`` given."""
    a = LQG_L + i * LQG_NY
    acc = P[a + _MX] * g0 + P[a + _MY] * g1
    for r in range(2, LQG_NY):
        m = int(P[LQG_MEAS + r])
        acc += P[a + r] * (xm[m] - Z[LQG_Z_XHAT + m])
    return acc


@njit(cache=True, error_model="numpy", inline="always", _nrt=False)
def _bd_row(P, i, u, o):
    """Row ``i`` of ``Bd (u - u0)``, ``u`` at ``u[o:o + 4]``."""
    a = LQG_BD + i * 4
    return (P[a] * (u[o] - P[LQR_U0]) + P[a + 1] * (u[o + 1] - P[LQR_U0 + 1])
            + P[a + 2] * (u[o + 2] - P[LQR_U0 + 2]) + P[a + 3] * (u[o + 3] - P[LQR_U0 + 3]))


@njit(cache=True, error_model="numpy", inline="always", _nrt=False)
def _rotor_limited(P, u, out, o):
    """``out[o:o + 4]`` = the command ``u`` as the rotors of the row's model can give it:
    ``u`` itself unless a squared speed ``(M^-1 u)_k`` leaves ``[w_min^2, w_max^2]``, then
    ``u + M d`` with ``d`` the clipping of the squared speeds.
    """
    for i in range(4):
        out[o + i] = u[i]
    if P[LQG_SAT] == 0.0:
        return
    for k in range(4):
        a = LQG_MIXINV + 4 * k
        w2 = P[a] * u[0] + P[a + 1] * u[1] + P[a + 2] * u[2] + P[a + 3] * u[3]
        d = 0.0
        if w2 < P[LQG_W2MIN]:
            d = P[LQG_W2MIN] - w2
        elif w2 > P[LQG_W2MAX]:
            d = P[LQG_W2MAX] - w2
        if d != 0.0:
            for i in range(4):
                out[o + i] += P[LQG_MIX + 4 * i + k] * d


@njit(cache=True, error_model="numpy", _nrt=False)
def lqg_step(t, h, xm, om, ref, P, Z, u, att):
    """U1..U4 of the LQG controller into ``u``; the reference roll and pitch into ``att``.

    The command is the LQR/LQI law on the estimate ``x_hat`` (initialised from the first
    measurement, the unmeasured velocities zero); then the predictor steps ``x_hat`` to the
    next sample with the measurement ``Cm xm`` and that command as the rotors can give it
    (with ``P[LQG_SAT]``: :func:`_rotor_limited`).

    Parameters
    ----------
    t, h : float
        Control instant and period (s); unused (the integrators step by ``P[LQR_H]``).
    xm : ndarray (12,)
        Measured state, thesis order (only its measured components are used).
    om : ndarray (3,)
        Measured body rates (rad/s); unused.
    ref : ndarray (N_REF,)
        Reference: the position, the heading and (with ``P[LQR_FF]``) the feed-forward.
    P : ndarray (N_CP,)
        Parameters packed by :func:`quadlab._engine.layout.pack_lqg`.
    Z : ndarray (N_Z,)
        Controller state: integrators, started flag, ``x_hat`` (and a scratch block),
        updated.
    u : ndarray (4,)
        Receives U1 (N), U2, U3 (N), U4 (N m).
    att : ndarray (2,)
        Receives ``ref[REF_ATT]``, ``ref[REF_ATT + 1]`` (the class has no attitude set-point).
    """
    xh = LQG_Z_XHAT
    if Z[LQG_Z_STARTED] == 0.0:  # start the estimate at the first measurement, at rest
        for j in range(LQG_NX):
            Z[xh + j] = 0.0
        for r in range(LQG_NY):
            m = int(P[LQG_MEAS + r])
            Z[xh + m] = xm[m]
        Z[LQG_Z_STARTED] = 1.0
    _lqr_law(Z, xh, ref, P, Z, u)

    # x_hat <- T Ad T^T x_hat + Bd (u - u0) + T L Tm^T (y - Cm x_hat), T = T(psi_hat)
    psi = Z[xh + _PSI]
    c = math.cos(psi)
    s = math.sin(psi)
    # w = T^T x_hat (x/y positions and velocities rotated by -psi)
    x0, x1, x2, x3 = Z[xh + _X], Z[xh + _XD], Z[xh + _Y], Z[xh + _YD]
    w0 = c * x0 + s * x2
    w2 = -s * x0 + c * x2
    w1 = c * x1 + s * x3
    w3 = -s * x1 + c * x3
    # g = Tm^T (y - Cm x_hat) on the x/y position measurements
    mx = int(P[LQG_MEAS + _MX])
    my = int(P[LQG_MEAS + _MY])
    q0 = xm[mx] - Z[xh + mx]
    q1 = xm[my] - Z[xh + my]
    g0 = c * q0 + s * q1
    g1 = -s * q0 + c * q1
    nx = LQG_Z_NEXT
    _rotor_limited(P, u, Z, LQG_Z_U)
    for i in range(4, LQG_NX):
        Z[nx + i] = (_ad_row(P, i, Z, w0, w1, w2, w3) + _bd_row(P, i, Z, LQG_Z_U)) \
            + _l_row(P, i, Z, xm, g0, g1)
    for i, j in ((_X, _Y), (_XD, _YD)):  # T rotates the pairs back by +psi
        ai = _ad_row(P, i, Z, w0, w1, w2, w3)
        aj = _ad_row(P, j, Z, w0, w1, w2, w3)
        li = _l_row(P, i, Z, xm, g0, g1)
        lj = _l_row(P, j, Z, xm, g0, g1)
        Z[nx + i] = (c * ai - s * aj + _bd_row(P, i, Z, LQG_Z_U)) + (c * li - s * lj)
        Z[nx + j] = (s * ai + c * aj + _bd_row(P, j, Z, LQG_Z_U)) + (s * li + c * lj)
    for j in range(LQG_NX):
        Z[xh + j] = Z[nx + j]
    att[0] = ref[REF_ATT]
    att[1] = ref[REF_ATT + 1]
