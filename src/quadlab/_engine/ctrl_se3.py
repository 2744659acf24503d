"""Compiled kernel of the geometric SE(3) controller (:mod:`quadlab.controllers.geometric`,
whose ``step`` calls it): the one place its law is written.

:func:`se3_step` gives U1..U4 (``output = "inputs"``) with the engine's one kernel
signature (:mod:`.layout`); :func:`se3_thrust_and_error` is its thrust and attitude error,
which ``output = "rates"`` turns into a thrust and body-rate command. The parameters are
packed by :func:`.layout.pack_se3`. The reference carries the desired position
``ref[REF_POS:REF_POS + 3]``, velocity ``ref[REF_VEL:REF_VEL + 3]`` and acceleration
``ref[REF_ACC:REF_ACC + 3]`` (world frame) and the heading ``ref[REF_ATT + 2]``; a set-point
has zero feed-forward, and ``P[SE3_FF] = 0`` ignores it (``feedforward=False``). The body
rates ``om`` are the ``W`` of the law. The controller has no state: ``Z`` is not used.
"""

from __future__ import annotations

import math

from numba import njit

from .layout import (
    REF_ACC,
    REF_ATT,
    REF_POS,
    REF_VEL,
    SE3_FF,
    SE3_G,
    SE3_J,
    SE3_KR,
    SE3_KV,
    SE3_KW,
    SE3_KX,
    SE3_L,
    SE3_M,
    SE3_SIGMA,
)

__all__ = ["se3_step", "se3_thrust_and_error"]


@njit(cache=True, error_model="numpy", _nrt=False)
def se3_thrust_and_error(xm, ref, P):
    """``(f, e_R)`` of the SE(3) law: the thrust ``f = sigma F . (R e3)`` (N) and the
    attitude error ``e_R = 1/2 vee(R_d^T R - R^T R_d)`` (3, rad) for the state ``xm``, the
    reference ``ref`` and the row ``P`` (see :func:`se3_step`).
    """
    m = P[SE3_M]
    g = P[SE3_G]
    sigma = P[SE3_SIGMA]
    kx = P[SE3_KX]
    kv = P[SE3_KV]

    # R = Rz(psi) Ry(theta) Rx(phi), with the products grouped as (Rz Ry) Rx
    cx, sx = math.cos(xm[6]), math.sin(xm[6])
    cy, sy = math.cos(xm[8]), math.sin(xm[8])
    cz, sz = math.cos(xm[10]), math.sin(xm[10])
    czsy = cz * sy
    szsy = sz * sy
    r00 = cz * cy
    r01 = -sz * cx + czsy * sx
    r02 = sz * sx + czsy * cx
    r10 = sz * cy
    r11 = cz * cx + szsy * sx
    r12 = -cz * sx + szsy * cx
    r20 = -sy
    r21 = cy * sx
    r22 = cy * cx

    # desired force (world frame)
    vr0 = vr1 = vr2 = ar0 = ar1 = ar2 = 0.0
    if P[SE3_FF] != 0.0:
        vr0, vr1, vr2 = ref[REF_VEL], ref[REF_VEL + 1], ref[REF_VEL + 2]
        ar0, ar1, ar2 = ref[REF_ACC], ref[REF_ACC + 1], ref[REF_ACC + 2]
    mgs = sigma * m * g
    F0 = -kx * (xm[0] - ref[REF_POS]) - kv * (xm[1] - vr0) + m * ar0
    F1 = -kx * (xm[2] - ref[REF_POS + 1]) - kv * (xm[3] - vr1) + m * ar1
    F2 = -kx * (xm[4] - ref[REF_POS + 2]) - kv * (xm[5] - vr2) + mgs + m * ar2
    f = sigma * (F0 * r02 + F1 * r12 + F2 * r22)

    # desired frame [b1d b2d b3d]
    nF = math.sqrt(F0 * F0 + F1 * F1 + F2 * F2)
    if nF != 0.0:
        b30 = sigma * F0 / nF
        b31 = sigma * F1 / nF
        b32 = sigma * F2 / nF
    else:  # no force asked for (f = 0): keep the body's z axis, no tilt error from it
        b30, b31, b32 = r02, r12, r22
    psi_d = ref[REF_ATT + 2]
    c0 = math.cos(psi_d)
    c1 = math.sin(psi_d)
    # b2d = b3d x b1c (b1c = (c0, c1, 0)), normalised
    b20 = b31 * 0.0 - b32 * c1
    b21 = b32 * c0 - b30 * 0.0
    b22 = b30 * c1 - b31 * c0
    n2 = math.sqrt(b20 * b20 + b21 * b21 + b22 * b22)
    if n2 == 0.0:  # b3d along b1c: b2d = b2c, the heading's horizontal normal
        b20, b21, b22, n2 = -c1, c0, 0.0, 1.0
    b20 /= n2
    b21 /= n2
    b22 /= n2
    # b1d = b2d x b3d
    b10 = b21 * b32 - b22 * b31
    b11 = b22 * b30 - b20 * b32
    b12 = b20 * b31 - b21 * b30

    # e_R = 1/2 vee(Rd^T R - R^T Rd)
    eR0 = 0.5 * ((b30 * r01 + b31 * r11 + b32 * r21) - (r02 * b20 + r12 * b21 + r22 * b22))
    eR1 = 0.5 * ((b10 * r02 + b11 * r12 + b12 * r22) - (r00 * b30 + r10 * b31 + r20 * b32))
    eR2 = 0.5 * ((b20 * r00 + b21 * r10 + b22 * r20) - (r01 * b10 + r11 * b11 + r21 * b12))

    return f, eR0, eR1, eR2


@njit(cache=True, error_model="numpy", _nrt=False)
def se3_step(t, h, xm, om, ref, P, Z, u, att):
    """U1..U4 of the SE(3) controller into ``u``; the reference roll and pitch into ``att``.

    Parameters
    ----------
    t, h : float
        Control instant and period (s); unused (the controller is static).
    xm : ndarray (12,)
        Measured state, thesis order.
    om : ndarray (3,)
        Measured body rates (rad/s, body frame).
    ref : ndarray (N_REF,)
        Reference: position, attitude (only psi is used), feed-forward velocity and
        acceleration.
    P : ndarray (N_CP,)
        Parameters packed by :func:`quadlab._engine.layout.pack_se3`.
    Z : ndarray (N_Z,)
        Controller state; unused.
    u : ndarray (4,)
        Receives U1 (N), U2, U3 (N), U4 (N m).
    att : ndarray (2,)
        Receives ``ref[REF_ATT]``, ``ref[REF_ATT + 1]`` (the class has no attitude
        reference of its own).
    """
    f, eR0, eR1, eR2 = se3_thrust_and_error(xm, ref, P)
    # M = -kR e_R - kW W + W x J W   (desired angular velocity zero)
    w0 = om[0]
    w1 = om[1]
    w2 = om[2]
    Jw0 = P[SE3_J] * w0
    Jw1 = P[SE3_J + 1] * w1
    Jw2 = P[SE3_J + 2] * w2
    M0 = -P[SE3_KR] * eR0 - P[SE3_KW] * w0 + (w1 * Jw2 - w2 * Jw1)
    M1 = -P[SE3_KR + 1] * eR1 - P[SE3_KW + 1] * w1 + (w2 * Jw0 - w0 * Jw2)
    M2 = -P[SE3_KR + 2] * eR2 - P[SE3_KW + 2] * w2 + (w0 * Jw1 - w1 * Jw0)

    arm = P[SE3_L]
    u[0] = f
    u[1] = M0 / arm
    u[2] = M1 / arm
    u[3] = M2
    att[0] = ref[REF_ATT]
    att[1] = ref[REF_ATT + 1]
