"""The physics step of several vehicles at once, in SIMD lanes (numba).

The compiled core advances vehicles in groups of up to :data:`NL` members in
lock-step: each group keeps one float array ``S`` (structure of arrays: row ``r``
of lane ``ln`` at ``S[r * NL + ln]``) holding the state, the held input, the
parameters and the external effects of its lanes. Each Runge-Kutta stage of
:func:`physics_step` is one loop over the lanes of straight-line arithmetic on
separate arrays with constant row offsets (:func:`_stage`), which LLVM's loop
vectoriser turns into SIMD instructions (4 vehicles per AVX2 instruction, 8 with
AVX-512). A single simulation is a group of one lane on a scalar path
(:func:`_step_one`) with the same operations in the same order, so member ``k`` of
a batch equals its single simulation bit for bit (no fast-math: no reassociation,
no contraction).

libm's ``sin`` and ``cos`` are calls, which stop vectorisation, so the lanes use
:func:`sincos`: Cody-Waite reduction by pi/2 in three parts and Taylor polynomials
on ``|r| <= pi/4`` (absolute error below 2.3e-16, tested against libm; the
reduction is exact for ``|x| < 1.6e6`` rad; a non-finite angle gives non-finite values).

Everything here also runs as plain Python under ``NUMBA_DISABLE_JIT=1``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..model import el_accel_sc, ne_accel_sc
from .layout import (  # noqa: F401 (the row names are part of this module's interface)
    N_Q,
    N_ROWS,
    P_G,
    P_IIXX,
    P_IIYY,
    P_IIZZ,
    P_IXX,
    P_IYY,
    P_IZZ,
    P_JR,
    P_L,
    P_M,
    P_MINV,
    P_SIGMA,
    Q_POS,
    Q_QUAT,
    Q_RATES,
    Q_VEL,
    R_CTH,
    R_F,
    R_P,
    R_Q,
    R_U,
    R_X,
    ST_DPHI,
    ST_DPSI,
    ST_DTHETA,
    ST_PHI,
    ST_PSI,
    ST_THETA,
    ST_Z,
    X_CLIN,
    X_CQUAD,
    X_FX,
    X_FY,
    X_FZ,
    X_GYRO,
    X_WX,
    X_WY,
    X_WZ,
)

#: lanes per group (the row stride of a group array): 16 measured faster than 8 or 32 here
#: (two 8-wide AVX-512 or four AVX2 vectors per loop iteration amortise the per-stage calls)
NL = 16

_PIO2_1 = 1.57079632673412561417e00  # the first 33 bits of pi/2
_PIO2_2 = 6.07710050630396597660e-11  # the next 33 bits
_PIO2_2T = 2.02226624879595063154e-21  # pi/2 - _PIO2_1 - _PIO2_2
_TWO_OVER_PI = 6.36619772367581382433e-01
# Taylor coefficients (-1)^k / (2k+1)! and (-1)^k / (2k)!, correctly rounded
_S3, _S5, _S7, _S9, _S11, _S13, _S15, _S17 = (
    (-1.0) ** k / math.factorial(2 * k + 1) for k in range(1, 9))
_C4, _C6, _C8, _C10, _C12, _C14, _C16 = ((-1.0) ** k / math.factorial(2 * k) for k in range(2, 9))


@njit(cache=True)
def runtime_int(x):
    """``x`` as a run-time integer (a constant argument would make numba compile the callee
    once more, specialised to that constant). The addition drops the literal type, which
    returning ``x`` itself would keep.
    """
    return x + 0


@njit(cache=True, error_model="numpy", inline="always")
def sincos(x):
    """``(sin x, cos x)`` without calls or data-dependent jumps (vectorisable)."""
    k = math.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_2T
    z = r * r
    # Taylor series to r^17 (sin) and r^16 (cos): truncation below 1e-19 on |r| <= pi/4
    s = r + r * z * (_S3 + z * (_S5 + z * (_S7 + z * (_S9 + z * (_S11 + z * (_S13 + z * (
        _S15 + z * _S17)))))))
    c = 1.0 - 0.5 * z + z * z * (_C4 + z * (_C6 + z * (_C8 + z * (_C10 + z * (_C12 + z * (
        _C14 + z * _C16))))))
    q = int(k) & 3
    odd = (q & 1) == 1
    sn = c if odd else s
    cs = s if odd else c
    sn = -sn if q >= 2 else sn
    cs = -cs if (q == 1 or q == 2) else cs
    return sn, cs


# atan on [0, 0.66] as x + x^3 P(x^2) / Q(x^2) (Cephes atan.c: 1 ulp in IEEE doubles)
_AP0, _AP1, _AP2, _AP3, _AP4 = (-8.750608600031904122785e-1, -1.615753718733365076637e1,
                                -7.500855792314704667340e1, -1.228866684490136173410e2,
                                -6.485021904942025371773e1)
_AQ0, _AQ1, _AQ2, _AQ3, _AQ4 = (2.485846490142306297962e1, 1.650270098316988542046e2,
                                4.328810604912902668951e2, 4.853903996359136964868e2,
                                1.945506571482613964425e2)
_T3P8 = 2.41421356237309504880  # tan(3 pi / 8)
_MOREBITS = 6.123233995736765886130e-17  # pi/2 - float(pi/2)


@njit(cache=True, error_model="numpy", inline="always")
def atan2v(y, x):
    """``atan2(y, x)`` without calls or data-dependent jumps (vectorisable): Cephes' atan
    reduction to [0, 0.66] and rational approximation, then the quadrant; within 1 ulp-ish
    of libm (tested), ``atan2(0, 0) = 0``.
    """
    ax, ay = abs(x), abs(y)
    big = ay > ax
    t = (ax / ay if big else (ay / ax if ax > 0.0 else 0.0))  # in [0, 1]
    hi = t > 0.66
    r = (t - 1.0) / (t + 1.0) if hi else t
    z = r * r
    num = (((_AP0 * z + _AP1) * z + _AP2) * z + _AP3) * z + _AP4
    den = ((((z + _AQ0) * z + _AQ1) * z + _AQ2) * z + _AQ3) * z + _AQ4
    a = r + r * (z * num / den)
    a = (0.25 * math.pi + (a + 0.5 * _MOREBITS)) if hi else a  # atan(t), t <= 1
    a = ((0.5 * math.pi - a) + _MOREBITS) if big else a  # atan(ay / ax)
    a = (math.pi - a) if x < 0.0 else a
    return -a if y < 0.0 else a


@njit(cache=True, error_model="numpy", inline="always")
def accel(model, q3, q4, q5, v0, v1, v2, v3, v4, v5, u1, u2, u3, u4, p, f):
    """Accelerations (6) and ``cos(theta)`` of one vehicle.

    ``p`` is the parameter tuple (12), ``f`` the external effects (9): the force, the
    drag ``-c_lin v_r - c_quad |v_r| v_r`` of the air velocity ``v_r = v - wind``, and
    the rotor gyroscopic torque ``-sigma Jr Omega_r (omega x e3)``. ``model`` 0 is
    Euler-Lagrange, 1 Newton-Euler. Terms that are off have zero coefficients (no
    branches, so that the lanes vectorise).
    """
    sphi, cphi = sincos(q3)
    sth, cth = sincos(q4)
    spsi, cpsi = sincos(q5)
    minv, arm = p[P_MINV], p[P_L]
    # rotor gyroscopic torque (-gyro wy, gyro wx, 0), as thrust differences (/ ln)
    gyro_l = f[X_GYRO] / arm
    wx = v3 - sth * v5
    wy = cphi * v4 + cth * sphi * v5
    u2 = u2 - gyro_l * wy
    u3 = u3 + gyro_l * wx
    if model == 0:
        a = el_accel_sc(sphi, cphi, sth, cth, spsi, cpsi, v3, v4, v5, u1, u2, u3, u4, minv,
                        p[P_G], arm, p[P_IXX], p[P_IYY], p[P_IZZ], p[P_SIGMA])
    else:
        a = ne_accel_sc(sphi, cphi, sth, cth, spsi, cpsi, v3, v4, v5, u1, u2, u3, u4, minv, p[P_G],
                        arm, p[P_IXX], p[P_IYY], p[P_IZZ], p[P_IIXX], p[P_IIYY], p[P_IIZZ],
                        p[P_SIGMA])
    rx, ry, rz = v0 - f[X_WX], v1 - f[X_WY], v2 - f[X_WZ]
    c = f[X_CLIN] + f[X_CQUAD] * math.sqrt(rx * rx + ry * ry + rz * rz)
    return (a[0] + (f[X_FX] - c * rx) * minv, a[1] + (f[X_FY] - c * ry) * minv,
            a[2] + (f[X_FZ] - c * rz) * minv, a[3], a[4], a[5], cth)


@njit(cache=True, error_model="numpy", inline="always")
def qaccel(v0, v1, v2, q0, q1, q2, q3, w0, w1, w2, u1, u2, u3, u4, p, f):
    """Derivatives of the quaternion plant: acceleration (3), quaternion rate (4), body
    angular acceleration (3) of one vehicle; no trigonometry.

    ``R(q)`` (``v_w = R v_b``) from the unit quaternion ``q = [w, x, y, z]``; ``xi_dd =
    sigma U1/m R e3 - sigma g e3`` plus the external force and drag of :func:`accel`;
    ``q_dot = q (x) [0, omega] / 2``; Euler's equations ``I omega_dot = tau - omega x I
    omega`` with ``tau = (l U2, l U3, U4)`` and the rotor gyroscopic torque
    ``-sigma Jr Omega_r (omega x e3)``. The same physics as the Newton-Euler right-hand side
    in Euler angles (docs/model.md), without its singularity at theta = +-90 deg.
    """
    minv, g, arm, sigma = p[P_MINV], p[P_G], p[P_L], p[P_SIGMA]
    # third column of R(q): the body thrust axis in the world
    r13 = 2.0 * (q1 * q3 + q0 * q2)
    r23 = 2.0 * (q2 * q3 - q0 * q1)
    r33 = 1.0 - 2.0 * (q1 * q1 + q2 * q2)
    su = sigma * u1 * minv
    rx, ry, rz = v0 - f[X_WX], v1 - f[X_WY], v2 - f[X_WZ]
    c = f[X_CLIN] + f[X_CQUAD] * math.sqrt(rx * rx + ry * ry + rz * rz)
    a0 = su * r13 + (f[X_FX] - c * rx) * minv
    a1 = su * r23 + (f[X_FY] - c * ry) * minv
    a2 = su * r33 - sigma * g + (f[X_FZ] - c * rz) * minv
    dq0 = -0.5 * (q1 * w0 + q2 * w1 + q3 * w2)
    dq1 = 0.5 * (q0 * w0 + q2 * w2 - q3 * w1)
    dq2 = 0.5 * (q0 * w1 - q1 * w2 + q3 * w0)
    dq3 = 0.5 * (q0 * w2 + q1 * w1 - q2 * w0)
    Ixx, Iyy, Izz = p[P_IXX], p[P_IYY], p[P_IZZ]
    tx = arm * u2 - f[X_GYRO] * w1
    ty = arm * u3 + f[X_GYRO] * w0
    dw0 = (tx - (Izz - Iyy) * w1 * w2) * p[P_IIXX]
    dw1 = (ty - (Ixx - Izz) * w2 * w0) * p[P_IIYY]
    dw2 = (u4 - (Iyy - Ixx) * w0 * w1) * p[P_IIZZ]
    return a0, a1, a2, dq0, dq1, dq2, dq3, dw0, dw1, dw2


@njit(cache=True, error_model="numpy", inline="always")
def _stage_q(Y, C, D, L):
    """The quaternion plant's derivative at the stage point ``Y`` (13 rows: position,
    velocity, quaternion, body rates) into ``D`` (13 rows), for lanes ``0..L-1``; the input,
    parameters and effects from ``C`` (a group array). As :func:`_stage`: constant offsets.
    """
    for ln in range(L):
        a = qaccel_lane(Y, C, ln)
        D[0 * NL + ln], D[1 * NL + ln], D[2 * NL + ln] = (Y[3 * NL + ln], Y[4 * NL + ln],
                                                          Y[5 * NL + ln])
        for i in range(10):
            D[(3 + i) * NL + ln] = a[i]


@njit(cache=True, error_model="numpy", inline="always")
def lane_pf(C, ln):
    """The parameter (12) and effect (9) tuples of lane ``ln`` of the group array ``C``, in
    the order :func:`accel` and :func:`qaccel` read them.
    """
    p = (C[(R_P + P_M) * NL + ln], C[(R_P + P_G) * NL + ln], C[(R_P + P_L) * NL + ln],
         C[(R_P + P_IXX) * NL + ln], C[(R_P + P_IYY) * NL + ln], C[(R_P + P_IZZ) * NL + ln],
         C[(R_P + P_SIGMA) * NL + ln], C[(R_P + P_MINV) * NL + ln], C[(R_P + P_IIXX) * NL + ln],
         C[(R_P + P_IIYY) * NL + ln], C[(R_P + P_IIZZ) * NL + ln], C[(R_P + P_JR) * NL + ln])
    f = (C[(R_F + X_FX) * NL + ln], C[(R_F + X_FY) * NL + ln], C[(R_F + X_FZ) * NL + ln],
         C[(R_F + X_WX) * NL + ln], C[(R_F + X_WY) * NL + ln], C[(R_F + X_WZ) * NL + ln],
         C[(R_F + X_CLIN) * NL + ln], C[(R_F + X_CQUAD) * NL + ln], C[(R_F + X_GYRO) * NL + ln])
    return p, f


@njit(cache=True, error_model="numpy", inline="always")
def qaccel_lane(Y, C, ln):
    """:func:`qaccel` of lane ``ln`` at the point ``Y`` (13 rows of the quaternion plant), its
    input, parameters and effects from the group array ``C``.
    """
    p, f = lane_pf(C, ln)
    return qaccel(Y[3 * NL + ln], Y[4 * NL + ln], Y[5 * NL + ln], Y[6 * NL + ln],
                  Y[7 * NL + ln], Y[8 * NL + ln], Y[9 * NL + ln], Y[10 * NL + ln],
                  Y[11 * NL + ln], Y[12 * NL + ln], C[(R_U + 0) * NL + ln],
                  C[(R_U + 1) * NL + ln], C[(R_U + 2) * NL + ln], C[(R_U + 3) * NL + ln], p, f)


@njit(cache=True, error_model="numpy")
def _stage_qn(Y, C, D, L):
    _stage_q(Y, C, D, L)


@njit(cache=True, error_model="numpy", _nrt=False)
def _step_one_q(S, dt, method):
    """:func:`physics_step` of the quaternion plant for lane 0 alone, on scalars: the same
    operations in the same order as the lanes (so the same bits).
    """
    y = (S[(R_Q + Q_POS) * NL], S[(R_Q + Q_POS + 1) * NL], S[(R_Q + Q_POS + 2) * NL],
         S[(R_Q + Q_VEL) * NL], S[(R_Q + Q_VEL + 1) * NL], S[(R_Q + Q_VEL + 2) * NL],
         S[(R_Q + Q_QUAT) * NL], S[(R_Q + Q_QUAT + 1) * NL], S[(R_Q + Q_QUAT + 2) * NL],
         S[(R_Q + Q_QUAT + 3) * NL], S[(R_Q + Q_RATES) * NL], S[(R_Q + Q_RATES + 1) * NL],
         S[(R_Q + Q_RATES + 2) * NL])
    u = (S[R_U * NL], S[(R_U + 1) * NL], S[(R_U + 2) * NL], S[(R_U + 3) * NL])
    p = (S[R_P * NL], S[(R_P + P_G) * NL], S[(R_P + P_L) * NL], S[(R_P + P_IXX) * NL],
         S[(R_P + P_IYY) * NL], S[(R_P + P_IZZ) * NL], S[(R_P + P_SIGMA) * NL],
         S[(R_P + P_MINV) * NL], S[(R_P + P_IIXX) * NL], S[(R_P + P_IIYY) * NL],
         S[(R_P + P_IIZZ) * NL], S[(R_P + P_JR) * NL])
    f = (S[R_F * NL], S[(R_F + X_FY) * NL], S[(R_F + X_FZ) * NL], S[(R_F + X_WX) * NL],
         S[(R_F + X_WY) * NL], S[(R_F + X_WZ) * NL], S[(R_F + X_CLIN) * NL],
         S[(R_F + X_CQUAD) * NL], S[(R_F + X_GYRO) * NL])
    k1 = _qderiv_one(y, u, p, f)
    if method == 0:
        for i in range(N_Q):
            S[(R_Q + i) * NL] = y[i] + dt * k1[i]
        return
    h2 = 0.5 * dt
    k2 = _qderiv_one(_axpy13(y, h2, k1), u, p, f)
    if method == 1:
        for i in range(N_Q):
            S[(R_Q + i) * NL] = y[i] + dt * k2[i]
        return
    k3 = _qderiv_one(_axpy13(y, h2, k2), u, p, f)
    k4 = _qderiv_one(_axpy13(y, dt, k3), u, p, f)
    c = dt / 6.0
    for i in range(N_Q):
        S[(R_Q + i) * NL] = y[i] + c * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, error_model="numpy")
def _qderiv_one(y, u, p, f):
    a = qaccel(y[3], y[4], y[5], y[6], y[7], y[8], y[9], y[10], y[11], y[12], u[0], u[1], u[2],
               u[3], p, f)
    return (y[3], y[4], y[5], a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9])


@njit(cache=True, error_model="numpy", inline="always")
def _axpy13(x, h, k):
    return (x[0] + h * k[0], x[1] + h * k[1], x[2] + h * k[2], x[3] + h * k[3],
            x[4] + h * k[4], x[5] + h * k[5], x[6] + h * k[6], x[7] + h * k[7],
            x[8] + h * k[8], x[9] + h * k[9], x[10] + h * k[10], x[11] + h * k[11],
            x[12] + h * k[12])


@njit(cache=True, error_model="numpy")
def _point_q(S, K, h, Y):
    """The quaternion plant's stage point ``Y = X + h K`` (X: the 13 rows at ``R_Q``)."""
    for j in range(N_Q * NL):
        Y[j] = S[R_Q * NL + j] + h * K[j]


@njit(cache=True, error_model="numpy")
def _combine_q(S, K1, K2, K3, K4, dt, method):
    """The quaternion plant's new state (the 13 rows at ``R_Q``) from the stages."""
    o = R_Q * NL
    if method == 2:
        c = dt / 6.0
        for j in range(N_Q * NL):
            S[o + j] = S[o + j] + c * (K1[j] + 2.0 * K2[j] + 2.0 * K3[j] + K4[j])
    elif method == 1:
        for j in range(N_Q * NL):
            S[o + j] = S[o + j] + dt * K2[j]
    else:
        for j in range(N_Q * NL):
            S[o + j] = S[o + j] + dt * K1[j]


@njit(cache=True, error_model="numpy", inline="always")
def _physics_step_q(S, Y, K1, K2, K3, K4, L, dt, method):
    """:func:`physics_step` of the quaternion plant (model 2) on the rows at ``R_Q``."""
    if L == 1:
        _step_one_q(S, dt, method)
    else:
        h2 = 0.5 * dt
        for j in range(N_Q * NL):
            Y[j] = S[R_Q * NL + j]
        _stage_qn(Y, S, K1, L)
        if method >= 1:
            _point_q(S, K1, h2, Y)
            _stage_qn(Y, S, K2, L)
        if method == 2:
            _point_q(S, K2, h2, Y)
            _stage_qn(Y, S, K3, L)
            _point_q(S, K3, dt, Y)
            _stage_qn(Y, S, K4, L)
        _combine_q(S, K1, K2, K3, K4, dt, method)
    for ln in range(NL):
        S[R_CTH * NL + ln] = 1.0  # no gimbal lock in this plant


@njit(cache=True, error_model="numpy", inline="always")
def _stage(Y, C, D, L, model):
    """The derivative at the stage point ``Y`` (rows laid out as the state) into ``D``
    (13 rows: the derivative of the state, ``|cos theta|``), the input, parameters and
    effects from ``C`` (a group array), for lanes ``0..L-1``.

    Three arrays with constant row offsets: LLVM vectorises the loop after one run-time
    check that the arrays do not overlap (row offsets known only at run time would need a
    check per row pair, which it refuses).
    """
    for ln in range(L):
        p, f = lane_pf(C, ln)
        v0, v1, v2 = Y[1 * NL + ln], Y[3 * NL + ln], Y[5 * NL + ln]
        v3, v4, v5 = Y[7 * NL + ln], Y[9 * NL + ln], Y[11 * NL + ln]
        a = accel(model, Y[6 * NL + ln], Y[8 * NL + ln], Y[10 * NL + ln], v0, v1, v2, v3, v4, v5,
                  C[(R_U + 0) * NL + ln], C[(R_U + 1) * NL + ln], C[(R_U + 2) * NL + ln],
                  C[(R_U + 3) * NL + ln], p, f)
        D[0 * NL + ln], D[2 * NL + ln], D[4 * NL + ln] = v0, v1, v2
        D[6 * NL + ln], D[8 * NL + ln], D[10 * NL + ln] = v3, v4, v5
        D[1 * NL + ln], D[3 * NL + ln], D[5 * NL + ln] = a[0], a[1], a[2]
        D[7 * NL + ln], D[9 * NL + ln], D[11 * NL + ln] = a[3], a[4], a[5]
        D[12 * NL + ln] = abs(a[6])


@njit(cache=True, error_model="numpy")
def _stage_el(Y, C, D, L):
    _stage(Y, C, D, L, 0)


@njit(cache=True, error_model="numpy")
def _stage_ne(Y, C, D, L):
    _stage(Y, C, D, L, 1)


@njit(cache=True, error_model="numpy")
def _accel_el(q3, q4, q5, v0, v1, v2, v3, v4, v5, u1, u2, u3, u4, p, f):
    return accel(0, q3, q4, q5, v0, v1, v2, v3, v4, v5, u1, u2, u3, u4, p, f)


@njit(cache=True, error_model="numpy")
def _accel_ne(q3, q4, q5, v0, v1, v2, v3, v4, v5, u1, u2, u3, u4, p, f):
    return accel(1, q3, q4, q5, v0, v1, v2, v3, v4, v5, u1, u2, u3, u4, p, f)


@njit(cache=True, error_model="numpy")
def _deriv_one(model, y, u, p, f):
    """The derivative (interleaved as the state) and |cos theta| of one vehicle at ``y``."""
    if model == 0:
        a = _accel_el(y[6], y[8], y[10], y[1], y[3], y[5], y[7], y[9], y[11], u[0], u[1], u[2],
                      u[3], p, f)
    else:
        a = _accel_ne(y[6], y[8], y[10], y[1], y[3], y[5], y[7], y[9], y[11], u[0], u[1], u[2],
                      u[3], p, f)
    return (y[1], a[0], y[3], a[1], y[5], a[2], y[7], a[3], y[9], a[4], y[11], a[5]), abs(a[6])


@njit(cache=True, error_model="numpy", _nrt=False)
def _step_one(S, dt, method, model):
    """:func:`physics_step` for lane 0 alone, on scalars: the same operations in the same
    order as the lanes (so the same bits), without the loop and array overheads.
    """
    x = (S[0 * NL], S[1 * NL], S[2 * NL], S[3 * NL], S[4 * NL], S[5 * NL], S[6 * NL],
         S[7 * NL], S[8 * NL], S[9 * NL], S[10 * NL], S[11 * NL])
    u = (S[R_U * NL], S[(R_U + 1) * NL], S[(R_U + 2) * NL], S[(R_U + 3) * NL])
    p = (S[R_P * NL], S[(R_P + P_G) * NL], S[(R_P + P_L) * NL], S[(R_P + P_IXX) * NL],
         S[(R_P + P_IYY) * NL], S[(R_P + P_IZZ) * NL], S[(R_P + P_SIGMA) * NL],
         S[(R_P + P_MINV) * NL], S[(R_P + P_IIXX) * NL], S[(R_P + P_IIYY) * NL],
         S[(R_P + P_IIZZ) * NL], S[(R_P + P_JR) * NL])
    f = (S[R_F * NL], S[(R_F + X_FY) * NL], S[(R_F + X_FZ) * NL], S[(R_F + X_WX) * NL],
         S[(R_F + X_WY) * NL], S[(R_F + X_WZ) * NL], S[(R_F + X_CLIN) * NL],
         S[(R_F + X_CQUAD) * NL], S[(R_F + X_GYRO) * NL])
    k1, cth = _deriv_one(model, x, u, p, f)
    S[R_CTH * NL] = cth
    if method == 0:
        for i in range(12):
            S[i * NL] = x[i] + dt * k1[i]
        return
    h2 = 0.5 * dt
    k2, _ = _deriv_one(model, _axpy12(x, h2, k1), u, p, f)
    if method == 1:
        for i in range(12):
            S[i * NL] = x[i] + dt * k2[i]
        return
    k3, _ = _deriv_one(model, _axpy12(x, h2, k2), u, p, f)
    k4, _ = _deriv_one(model, _axpy12(x, dt, k3), u, p, f)
    c = dt / 6.0
    for i in range(12):
        S[i * NL] = x[i] + c * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit(cache=True, error_model="numpy", inline="always")
def _axpy12(x, h, k):
    return (x[0] + h * k[0], x[1] + h * k[1], x[2] + h * k[2], x[3] + h * k[3],
            x[4] + h * k[4], x[5] + h * k[5], x[6] + h * k[6], x[7] + h * k[7],
            x[8] + h * k[8], x[9] + h * k[9], x[10] + h * k[10], x[11] + h * k[11])


@njit(cache=True, error_model="numpy")
def _derivative(model, Y, C, D, L):
    if model == 0:
        _stage_el(Y, C, D, L)
    else:
        _stage_ne(Y, C, D, L)


@njit(cache=True, error_model="numpy")
def _point(X, K, h, Y):
    """The stage point ``Y = X + h K`` (12 rows, every lane: one flat vectorised loop)."""
    for j in range(12 * NL):
        Y[j] = X[j] + h * K[j]


@njit(cache=True, error_model="numpy")
def _combine(X, K1, K2, K3, K4, dt, method):
    """The new state from the stages (every lane): Euler, RK2 (midpoint) or RK4 weights."""
    if method == 2:
        c = dt / 6.0
        for j in range(12 * NL):
            X[j] = X[j] + c * (K1[j] + 2.0 * K2[j] + 2.0 * K3[j] + K4[j])
    elif method == 1:
        for j in range(12 * NL):
            X[j] = X[j] + dt * K2[j]
    else:
        for j in range(12 * NL):
            X[j] = X[j] + dt * K1[j]


@njit(cache=True, error_model="numpy")
def work_arrays():
    """The stage point (13 rows; the Euler-angle plants use 12) and the four stages (14 rows:
    the derivative of the state and ``|cos theta|``, or the quaternion plant's 13) of a
    group: separate arrays, see :func:`_stage`.
    """
    return (np.zeros(N_Q * NL), np.zeros(14 * NL), np.zeros(14 * NL), np.zeros(14 * NL),
            np.zeros(14 * NL))


@njit(cache=True, error_model="numpy", inline="always")
def physics_step(S, Y, K1, K2, K3, K4, L, dt, method, model):
    """Advance lanes ``0..L-1`` of the group array ``S`` by one step ``dt`` in place.

    ``Y, K1..K4`` are the group's :func:`work_arrays`; ``method``: 0 explicit Euler,
    1 RK2 (explicit midpoint), 2 RK4; ``model``: 0 Euler-Lagrange, 1 Newton-Euler. The
    input and the effects are held over the step. Row ``R_CTH`` receives
    ``|cos(theta)|`` at the start of the step. One lane runs on scalars
    (:func:`_step_one`), several in SIMD lanes: the same operations in the same order,
    so the same bits. ``model`` 2 is the quaternion plant (:func:`qaccel`), which advances
    the rows at ``R_Q`` only (the caller derives the Euler rows, see
    :func:`.loop.euler_from_q`).
    """
    if model == 2:
        _physics_step_q(S, Y, K1, K2, K3, K4, L, dt, method)
        return
    if L == 1:
        _step_one(S, dt, method, model)
        return
    h2 = 0.5 * dt
    _derivative(model, S, S, K1, L)
    if method >= 1:
        _point(S, K1, h2, Y)
        _derivative(model, Y, S, K2, L)
    if method == 2:
        _point(S, K2, h2, Y)
        _derivative(model, Y, S, K3, L)
        _point(S, K3, dt, Y)
        _derivative(model, Y, S, K4, L)
    for ln in range(NL):
        S[R_CTH * NL + ln] = K1[12 * NL + ln]
    _combine(S, K1, K2, K3, K4, dt, method)
