"""The state estimators of the compiled engine (numba): an error-state EKF and a
complementary (Mahony) filter, fed by the sensor models of :mod:`.sensors`.

One law, used by the closed loop (:mod:`.loop`: every IMU sample inside the physics
interval, the covariance and the aiding sensors at the control instants) and by the Python
API (:mod:`quadlab.estimation`). Everything works on per-lane rows of a group's estimator
work arrays ``EG = (EP, EX, SX, PP, WK, WV, MV, GB, RNG)``:

* ``EP`` (lanes x ``N_EP``) the packed sensor and estimator parameters;
* ``EX`` (lanes x ``N_EX``) the nominal state: position, velocity (world), the attitude
  quaternion ``q`` (body to world), gyro and accelerometer biases, the last bias-corrected
  rates and specific force, their sums over the control interval, the unwrapped output
  angles and the complementary filter's magnetometer error;
* ``SX`` the sensor states (:mod:`.sensors`); ``PP`` (lanes x 15 x 15) the covariance of the
  error state ``[dp, dv, dtheta, dbg, dba]`` (``dtheta`` the attitude error in the body
  frame: ``R = R_est (I + [dtheta]x)``); ``WK``, ``WV``, ``MV`` scratch; ``GB`` the true
  position and velocity of the last ``NB`` control instants and the propagated motion
  (``X_DP``, ``X_DV``) at them (GPS latency); ``RNG`` the sensor generators.

The EKF (Sola 2017, "Quaternion kinematics for the error-state Kalman filter", local
angular error): the nominal state is integrated at the IMU rate with the bias-corrected
samples, ``a = R f + g``, ``p += v dt + a dt^2/2``, ``v += a dt``, ``q <- q (x) [1,
w dt/2]`` (renormalised); the covariance is propagated at the control instants over the
interval ``h`` with ``Phi = I + F h`` (``dp' = dv``, ``dv' = -R [f]x dtheta - R dba``,
``dtheta' = -[w]x dtheta - dbg``, biases random walks; the mean ``w`` and ``f`` of the
interval; ``dp`` also gets the second-order terms ``h^2/2``) and ``Q = diag(0, N_a^2 h,
N_g^2 h, K_g^2 h, K_a^2 h)``; GPS (a fix ``L`` seconds old against the estimate of its
time: the present one less the motion propagated since; ``H = [I, -L I, 0...]`` and ``[0, I,
0...]``), barometer (``sigma z``) and magnetometer (``R^T m``, ``H = [R^T m]x``)
are fused as sequential scalar updates when they arrive, the error injected into the
nominal state and reset.
"""

from __future__ import annotations

import math

from numba import njit

from .lanes import NL, qaccel_lane
from .layout import (
    P_G,
    P_SIGMA,
    Q_POS,
    Q_QUAT,
    Q_RATES,
    Q_VEL,
    R_P,
    R_Q,
    R_X,
)
from .sensors import (
    EP_A_ND,
    EP_A_RANGE,
    EP_A_RW,
    EP_ATT_ERR,
    EP_BARO_EVERY,
    EP_BARO_STD,
    EP_CONV_T,
    EP_G,
    EP_G_ND,
    EP_G_RANGE,
    EP_G_RW,
    EP_GPS_EVERY,
    EP_GPS_LAG,
    EP_GPS_LAG_S,
    EP_GPS_POS,
    EP_GPS_VEL,
    EP_GROUND,
    EP_H,
    EP_HAS_BARO,
    EP_HAS_GPS,
    EP_HAS_MAG,
    EP_IMU_DT,
    EP_IMU_EVERY,
    EP_KI,
    EP_KP,
    EP_KPOS,
    EP_MAG_EVERY,
    EP_MAG_FIELD,
    EP_MAG_STD,
    EP_NSF,
    EP_OUT_DECAY,
    EP_P0_ATT,
    EP_P0_BA,
    EP_P0_BG,
    EP_P0_POS,
    EP_P0_VEL,
    EP_SEED,
    EP_SIGMA,
    EP_TYPE,
    EST_EKF,
    SF_ACCEL,
    SF_BARO,
    SF_GPS,
    SF_GYRO,
    SF_MAG,
    SX_ACC,
    SX_BARO,
    SX_GPS,
    SX_GYRO,
    SX_MAG,
    _sat,
    baro_sample,
    contact_specific_force,
    gps_sample,
    imu_sample,
    mag_sample,
    rot,
    rot_t,
    sensor_walk,
    sf_apply,
    sf_state,
    sn_seed,
)

#: error-state size and the nominal state's offsets
N_ERR = 15
X_P, X_V, X_Q, X_BG, X_BA, X_W, X_F, X_WS, X_FS, X_NS, X_PHI, X_PSI, X_EM, X_CLA, X_CLG = (
    0, 3, 6, 10, 13, 16, 19, 22, 25, 28, 29, 30, 31, 34, 35)
#: the displacement and velocity change of the propagation alone (updates not counted),
#: summed from the start: the estimated motion over a GPS fix's latency
X_DP, X_DV = 36, 39
#: the last control instant whose interval had a clipped accelerometer sample
X_CLIP_I = 42
#: the output filter's offsets (position, velocity, attitude in the body frame): the
#: corrections of the filter not yet shown to the controllers (:func:`out_decay`)
X_OP, X_OV, X_OT = 43, 46, 49
N_EX = 52
#: GPS truth history (control instants)
NB = 64
#: trace columns (per control instant): estimate (12), one-sigma (12), NEES, the last IMU
#: sample (gyro 3, accelerometer 3; faults applied)
TR_EST, TR_STD, TR_NEES, TR_IMU = 0, 12, 24, 25
N_TR = 31
#: summary columns: samples after convergence, NEES sum, squared errors (12), samples within
#: two sigma (12)
ES_N, ES_NEES, ES_SQ, ES_IN2 = 0, 1, 2, 14
N_ES = 26


@njit(cache=True, error_model="numpy", _nrt=False)
def specific_force(S, ln, EP):
    """The true specific force of lane ``ln`` (world frame, m/s^2): the quaternion plant's
    acceleration (:func:`.lanes.qaccel_lane`, the input held) minus gravity ``-sigma g e3``,
    or, resting on the ground (:func:`.loop.ground_contact` holds it there), the contact's
    ``+g`` up (:func:`.sensors.contact_specific_force`).
    """
    a = qaccel_lane(S[R_Q * NL:], S, ln)
    sigma = S[(R_P + P_SIGMA) * NL + ln]
    sg = sigma * S[(R_P + P_G) * NL + ln]
    o = R_Q * NL + ln
    still = False  # (read only with a ground)
    if EP[ln, EP_GROUND] != 0.0:
        still = (S[o + Q_VEL * NL] == 0.0 and S[o + (Q_VEL + 1) * NL] == 0.0
                 and S[o + (Q_VEL + 2) * NL] == 0.0 and S[o + Q_RATES * NL] == 0.0
                 and S[o + (Q_RATES + 1) * NL] == 0.0 and S[o + (Q_RATES + 2) * NL] == 0.0)
    return contact_specific_force(EP, ln, a[0], a[1], a[2], sg,
                                  sigma * S[o + (Q_POS + 2) * NL], still)


@njit(cache=True, error_model="numpy", _nrt=False)
def _lane_q(S, ln):
    o = (R_Q + Q_QUAT) * NL + ln
    return S[o], S[o + NL], S[o + 2 * NL], S[o + 3 * NL]


@njit(cache=True, error_model="numpy", _nrt=False)
def q_turn(EX, ln, r0, r1, r2):
    """Turn lane ``ln``'s attitude by the small body rotation ``r``: ``q <- q (x) [1, r/2]``,
    renormalised (the propagation over an IMU period and the EKF's error injection).
    """
    EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3] = _q_small(
        EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3], r0, r1, r2)


@njit(cache=True, error_model="numpy", _nrt=False)
def _q_small(q0, q1, q2, q3, r0, r1, r2):
    """``q (x) [1, r/2]``, renormalised."""
    h0, h1, h2 = 0.5 * r0, 0.5 * r1, 0.5 * r2
    n0 = q0 - q1 * h0 - q2 * h1 - q3 * h2
    n1 = q1 + q0 * h0 + q2 * h2 - q3 * h1
    n2 = q2 + q0 * h1 - q1 * h2 + q3 * h0
    n3 = q3 + q0 * h2 + q1 * h1 - q2 * h0
    inv = 1.0 / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    return n0 * inv, n1 * inv, n2 * inv, n3 * inv


@njit(cache=True, error_model="numpy", _nrt=False)
def imu_lane(S, ln, EG, t):
    """The IMU sample of lane ``ln`` at the present physics step (time ``t``), under its
    faults (:func:`.sensors.sf_state`), and the estimator's propagation over the IMU period
    (nominal state; the complementary filter's correction).
    """
    EP, EX, SX, MV = EG[0], EG[1], EG[2], EG[6]
    q0, q1, q2, q3 = _lane_q(S, ln)
    o = (R_Q + Q_RATES) * NL + ln
    fw0, fw1, fw2 = specific_force(S, ln, EP)
    fb = rot_t(q0, q1, q2, q3, fw0, fw1, fw2)
    y = MV[ln]
    if EP[ln, EP_NSF] == 0.0:
        imu_sample(EP, ln, SX, ln, EG[8], S[o], S[o + NL], S[o + 2 * NL], fb[0], fb[1], fb[2],
                   y, 0, 1.0, 1.0)
    else:
        _, sg, kg, g0, g1, g2 = sf_state(EP, ln, SF_GYRO, t)
        _, sa, ka, a0, a1, a2 = sf_state(EP, ln, SF_ACCEL, t)
        imu_sample(EP, ln, SX, ln, EG[8], S[o], S[o + NL], S[o + 2 * NL], fb[0], fb[1], fb[2],
                   y, 0, kg, ka)
        sf_apply(SX, ln, SX_GYRO, sg, g0, g1, g2, y, 0, 3)
        sf_apply(SX, ln, SX_ACC, sa, a0, a1, a2, y, 3, 3)
        for a in range(3):  # a bias within the range
            y[a] = _sat(y[a], EP[ln, EP_G_RANGE])
            y[3 + a] = _sat(y[3 + a], EP[ln, EP_A_RANGE])
    nav_propagate(EP, EX, ln, MV[ln], EP[ln, EP_IMU_DT])


@njit(cache=True, error_model="numpy", _nrt=False)
def nav_propagate(EP, EX, ln, y, dt):
    """The nominal state of lane ``ln`` over ``dt`` from the IMU sample ``y`` (gyro,
    accelerometer): bias-corrected, with the complementary filter's feedback when it runs.
    """
    c0 = c1 = c2 = 0.0
    ra, rg = EP[ln, EP_A_RANGE], EP[ln, EP_G_RANGE]
    if abs(y[3]) >= ra or abs(y[4]) >= ra or abs(y[5]) >= ra:
        EX[ln, X_CLA] += 1.0  # a clipped sample: its error is unknown (see ekf_predict)
    if abs(y[0]) >= rg or abs(y[1]) >= rg or abs(y[2]) >= rg:
        EX[ln, X_CLG] += 1.0
    w0 = y[0] - EX[ln, X_BG]
    w1 = y[1] - EX[ln, X_BG + 1]
    w2 = y[2] - EX[ln, X_BG + 2]
    f0 = y[3] - EX[ln, X_BA]
    f1 = y[4] - EX[ln, X_BA + 1]
    f2 = y[5] - EX[ln, X_BA + 2]
    q0, q1, q2, q3 = EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3]
    sigma = EP[ln, EP_SIGMA]
    if EP[ln, EP_TYPE] != EST_EKF:  # Mahony: the accelerometer's direction against "up"
        nf = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        if nf > 1e-6:
            u = rot_t(q0, q1, q2, q3, 0.0, 0.0, sigma)
            a0, a1, a2 = f0 / nf, f1 / nf, f2 / nf
            e0 = a1 * u[2] - a2 * u[1] + EX[ln, X_EM]
            e1 = a2 * u[0] - a0 * u[2] + EX[ln, X_EM + 1]
            e2 = a0 * u[1] - a1 * u[0] + EX[ln, X_EM + 2]
            kp, ki = EP[ln, EP_KP], EP[ln, EP_KI]
            c0, c1, c2 = kp * e0, kp * e1, kp * e2
            EX[ln, X_BG] -= ki * e0 * dt
            EX[ln, X_BG + 1] -= ki * e1 * dt
            EX[ln, X_BG + 2] -= ki * e2 * dt
    a = rot(q0, q1, q2, q3, f0, f1, f2)
    a2w = a[2] - sigma * EP[ln, EP_G]
    hd = 0.5 * dt * dt
    for i, ai in ((0, a[0]), (1, a[1]), (2, a2w)):
        dp = EX[ln, X_V + i] * dt + hd * ai
        EX[ln, X_P + i] += dp
        EX[ln, X_V + i] += ai * dt
        EX[ln, X_DP + i] += dp
        EX[ln, X_DV + i] += ai * dt
    # the trapezoid of the previous and this sample (an interval ending at this one): the
    # rectangle would leave the attitude half a sample late (omega dt / 2)
    q_turn(EX, ln, dt * (0.5 * (w0 + EX[ln, X_W]) + c0), dt * (0.5 * (w1 + EX[ln, X_W + 1]) + c1),
           dt * (0.5 * (w2 + EX[ln, X_W + 2]) + c2))
    EX[ln, X_W], EX[ln, X_W + 1], EX[ln, X_W + 2] = w0, w1, w2
    EX[ln, X_F], EX[ln, X_F + 1], EX[ln, X_F + 2] = f0, f1, f2
    EX[ln, X_WS] += w0
    EX[ln, X_WS + 1] += w1
    EX[ln, X_WS + 2] += w2
    EX[ln, X_FS] += f0
    EX[ln, X_FS + 1] += f1
    EX[ln, X_FS + 2] += f2
    EX[ln, X_NS] += 1.0


@njit(cache=True, error_model="numpy", _nrt=False)
def ekf_predict(EP, EX, PP, WK, ln, h):
    """The covariance of lane ``ln`` over the control interval ``h``: ``P <- Phi P Phi^T +
    Q`` with the mean rates and specific force of the interval (see the module's text).
    """
    n = EX[ln, X_NS]
    if n <= 0.0:
        return
    w0, w1, w2 = EX[ln, X_WS] / n, EX[ln, X_WS + 1] / n, EX[ln, X_WS + 2] / n
    f0, f1, f2 = EX[ln, X_FS] / n, EX[ln, X_FS + 1] / n, EX[ln, X_FS + 2] / n
    for i in range(3):
        EX[ln, X_WS + i] = 0.0
        EX[ln, X_FS + i] = 0.0
    EX[ln, X_NS] = 0.0
    q0, q1, q2, q3 = EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3]
    # the 3 x 3 blocks of Phi: A = -h R [f]x (dv/dtheta), B = -h R (dv/dba), Th = I - h [w]x
    # (dtheta/dtheta); dp gets h dv, A h/2 and B h/2; dtheta gets -h dbg
    F = WK[ln, 0]
    for j in range(3):
        e0, e1, e2 = (1.0 if j == 0 else 0.0), (1.0 if j == 1 else 0.0), (1.0 if j == 2 else 0.0)
        r = rot(q0, q1, q2, q3, e0, e1, e2)  # R e_j
        rf = rot(q0, q1, q2, q3, f1 * e2 - f2 * e1, f2 * e0 - f0 * e2, f0 * e1 - f1 * e0)
        for i in range(3):
            F[i, j] = -h * rf[i]
            F[3 + i, j] = -h * r[i]
    F[6, 0], F[6, 1], F[6, 2] = 1.0, w2 * h, -w1 * h
    F[7, 0], F[7, 1], F[7, 2] = -w2 * h, 1.0, w0 * h
    F[8, 0], F[8, 1], F[8, 2] = w1 * h, -w0 * h, 1.0
    P = PP[ln]
    T = WK[ln, 1]
    hh = 0.5 * h
    for c in range(N_ERR):  # T = Phi P, by blocks (no products with zeros)
        t0, t1, t2 = P[6, c], P[7, c], P[8, c]
        a0, a1, a2 = P[12, c], P[13, c], P[14, c]
        for i in range(3):
            ad = F[i, 0] * t0 + F[i, 1] * t1 + F[i, 2] * t2
            bd = F[3 + i, 0] * a0 + F[3 + i, 1] * a1 + F[3 + i, 2] * a2
            T[i, c] = P[i, c] + h * P[3 + i, c] + hh * (ad + bd)
            T[3 + i, c] = P[3 + i, c] + ad + bd
            T[6 + i, c] = F[6 + i, 0] * t0 + F[6 + i, 1] * t1 + F[6 + i, 2] * t2 - h * P[9 + i, c]
            T[9 + i, c] = P[9 + i, c]
            T[12 + i, c] = P[12 + i, c]
    for r in range(N_ERR):  # P = T Phi^T, the same blocks on the columns
        t0, t1, t2 = T[r, 6], T[r, 7], T[r, 8]
        a0, a1, a2 = T[r, 12], T[r, 13], T[r, 14]
        for i in range(3):
            ad = F[i, 0] * t0 + F[i, 1] * t1 + F[i, 2] * t2
            bd = F[3 + i, 0] * a0 + F[3 + i, 1] * a1 + F[3 + i, 2] * a2
            P[r, i] = T[r, i] + h * T[r, 3 + i] + hh * (ad + bd)
            P[r, 3 + i] = T[r, 3 + i] + ad + bd
            P[r, 6 + i] = F[6 + i, 0] * t0 + F[6 + i, 1] * t1 + F[6 + i, 2] * t2 - h * T[r, 9 + i]
            P[r, 9 + i] = T[r, 9 + i]
            P[r, 12 + i] = T[r, 12 + i]
    for r in range(N_ERR):  # exactly symmetric
        for c in range(r + 1, N_ERR):
            v = 0.5 * (P[r, c] + P[c, r])
            P[r, c] = v
            P[c, r] = v
    qa, qg = EP[ln, EP_A_ND] ** 2 * h, EP[ln, EP_G_ND] ** 2 * h
    # clipped samples: the velocity (attitude) may be off by a few times the range times
    # their duration (the excess beyond the range is unknown)
    dta = 4.0 * EX[ln, X_CLA] * EP[ln, EP_IMU_DT] * EP[ln, EP_A_RANGE]
    dtg = 4.0 * EX[ln, X_CLG] * EP[ln, EP_IMU_DT] * EP[ln, EP_G_RANGE]
    qa += dta * dta
    qg += dtg * dtg
    EX[ln, X_CLA] = 0.0
    EX[ln, X_CLG] = 0.0
    qbg, qba = EP[ln, EP_G_RW] ** 2 * h, EP[ln, EP_A_RW] ** 2 * h
    for i in range(3):
        P[3 + i, 3 + i] += qa
        P[6 + i, 6 + i] += qg
        P[9 + i, 9 + i] += qbg
        P[12 + i, 12 + i] += qba


@njit(cache=True, error_model="numpy", _nrt=False)
def ekf_scalar(PP, WV, ln, innov, r):
    """A sequential scalar update of lane ``ln``: measurement row ``H = WV[ln, 0]``, its
    innovation at the nominal state ``innov`` and variance ``r``; the error estimate
    accumulates in ``WV[ln, 1]`` (injected by :func:`ekf_inject`). Returns the normalised
    innovation squared.
    """
    P = PP[ln]
    H = WV[ln, 0]
    dx = WV[ln, 1]
    pht = WV[ln, 2]
    s = r
    y = innov
    for i in range(N_ERR):
        acc = 0.0
        for k in range(N_ERR):
            if H[k] != 0.0:
                acc += P[i, k] * H[k]
        pht[i] = acc
    for k in range(N_ERR):
        if H[k] != 0.0:
            s += H[k] * pht[k]
            y -= H[k] * dx[k]
    inv = 1.0 / s
    for i in range(N_ERR):
        dx[i] += pht[i] * inv * y
    for i in range(N_ERR):
        ki = pht[i] * inv
        for j in range(i, N_ERR):
            v = P[i, j] - ki * pht[j]
            P[i, j] = v
            P[j, i] = v
    return y * y * inv


@njit(cache=True, error_model="numpy", _nrt=False)
def _h_clear(WV, ln):
    for k in range(N_ERR):
        WV[ln, 0, k] = 0.0


@njit(cache=True, error_model="numpy", _nrt=False)
def ekf_inject(EX, WV, ln):
    """Add the error estimate ``WV[ln, 1]`` to the nominal state (and to the output
    filter's offsets) and reset it to zero.
    """
    dx = WV[ln, 1]
    for i in range(3):
        EX[ln, X_P + i] += dx[i]
        EX[ln, X_V + i] += dx[3 + i]
        EX[ln, X_BG + i] += dx[9 + i]
        EX[ln, X_BA + i] += dx[12 + i]
        EX[ln, X_OP + i] += dx[i]  # hidden from the controllers, let in by out_decay
        EX[ln, X_OV + i] += dx[3 + i]
        EX[ln, X_OT + i] += dx[6 + i]
    q_turn(EX, ln, dx[6], dx[7], dx[8])
    for i in range(N_ERR):
        dx[i] = 0.0


@njit(cache=True, error_model="numpy", _nrt=False)
def fuse_gps(EP, EX, PP, WV, ln, z, old):
    """A GPS fix ``z`` (position, velocity) of lane ``ln``, ``latency`` old: EKF updates, or
    the complementary filter's fixed-gain corrections. The fix is compared with the estimate
    of its time, the present one less the propagated motion since (``old``: the sums
    ``X_DP``, ``X_DV`` at the fix's time); the error of that estimate is ``dp - L dv`` and
    ``dv`` (``H = [I, -L I, 0...]``, ``[0, I, 0...]``).
    """
    lag = EP[ln, EP_GPS_LAG_S]
    if EP[ln, EP_TYPE] != EST_EKF:
        k = EP[ln, EP_KPOS]
        for i in range(3):
            ep = z[i] - (EX[ln, X_P + i] - (EX[ln, X_DP + i] - old[i]))
            ev = z[3 + i] - (EX[ln, X_V + i] - (EX[ln, X_DV + i] - old[3 + i]))
            EX[ln, X_P + i] += k * ep
            EX[ln, X_V + i] += k * ev
            EX[ln, X_OP + i] += k * ep
            EX[ln, X_OV + i] += k * ev
        return
    # the process noise over the latency adds to the fix's (velocity N_a^2 L, position
    # N_a^2 L^3 / 3); the error at the fix's time, Phi(-L) of the present one:
    # dp - L dv - L^2/2 (R [f]x dtheta + R dba), dv + L (R [f]x dtheta + R dba)
    na2 = EP[ln, EP_A_ND] ** 2
    rp = EP[ln, EP_GPS_POS] ** 2 + na2 * lag ** 3 / 3.0
    rv = EP[ln, EP_GPS_VEL] ** 2 + na2 * lag
    q0, q1, q2, q3 = EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3]
    f0, f1, f2 = EX[ln, X_F], EX[ln, X_F + 1], EX[ln, X_F + 2]
    for i in range(3):
        _h_clear(WV, ln)
        WV[ln, 0, i] = 1.0
        WV[ln, 0, 3 + i] = -lag
        _lag_rows(WV, ln, i, -0.5 * lag * lag, q0, q1, q2, q3, f0, f1, f2)
        ekf_scalar(PP, WV, ln, z[i] - (EX[ln, X_P + i] - (EX[ln, X_DP + i] - old[i])), rp)
    for i in range(3):
        _h_clear(WV, ln)
        WV[ln, 0, 3 + i] = 1.0
        _lag_rows(WV, ln, i, lag, q0, q1, q2, q3, f0, f1, f2)
        ekf_scalar(PP, WV, ln, z[3 + i] - (EX[ln, X_V + i] - (EX[ln, X_DV + i] - old[3 + i])),
                   rv)
    ekf_inject(EX, WV, ln)


@njit(cache=True, error_model="numpy", _nrt=False)
def _lag_rows(WV, ln, i, c, q0, q1, q2, q3, f0, f1, f2):
    """Add ``c`` times row ``i`` of ``R [f]x`` (attitude) and of ``R`` (accelerometer bias)
    to the measurement row ``WV[ln, 0]``.
    """
    if c == 0.0:
        return
    for j in range(3):
        e0, e1, e2 = (1.0 if j == 0 else 0.0), (1.0 if j == 1 else 0.0), (1.0 if j == 2 else 0.0)
        r = rot(q0, q1, q2, q3, e0, e1, e2)
        rf = rot(q0, q1, q2, q3, f1 * e2 - f2 * e1, f2 * e0 - f0 * e2, f0 * e1 - f1 * e0)
        WV[ln, 0, 6 + j] += c * rf[i]
        WV[ln, 0, 12 + j] += c * r[i]


@njit(cache=True, error_model="numpy", _nrt=False)
def fuse_baro(EP, EX, PP, WV, ln, alt):
    """A barometer altitude ``alt`` (along the world up axis ``sigma z``) of lane ``ln``."""
    sigma = EP[ln, EP_SIGMA]
    innov = alt - sigma * EX[ln, X_P + 2]
    if EP[ln, EP_TYPE] != EST_EKF:
        EX[ln, X_P + 2] += sigma * EP[ln, EP_KPOS] * innov
        EX[ln, X_OP + 2] += sigma * EP[ln, EP_KPOS] * innov
        return
    _h_clear(WV, ln)
    WV[ln, 0, 2] = sigma
    ekf_scalar(PP, WV, ln, innov, EP[ln, EP_BARO_STD] ** 2)
    ekf_inject(EX, WV, ln)


@njit(cache=True, error_model="numpy", _nrt=False)
def fuse_mag(EP, EX, PP, WV, ln, m):
    """A magnetometer field ``m`` (body) of lane ``ln``: EKF updates of ``h = R^T m_w`` (``H
    = [h]x`` on the attitude error), or the complementary filter's error term.
    """
    q0, q1, q2, q3 = EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3]
    hb = rot_t(q0, q1, q2, q3, EP[ln, EP_MAG_FIELD], EP[ln, EP_MAG_FIELD + 1],
               EP[ln, EP_MAG_FIELD + 2])
    if EP[ln, EP_TYPE] != EST_EKF:
        nm = math.sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2])
        nh = math.sqrt(hb[0] * hb[0] + hb[1] * hb[1] + hb[2] * hb[2])
        if nm > 0.0 and nh > 0.0:
            a0, a1, a2 = m[0] / nm, m[1] / nm, m[2] / nm
            b0, b1, b2 = hb[0] / nh, hb[1] / nh, hb[2] / nh
            EX[ln, X_EM] = a1 * b2 - a2 * b1
            EX[ln, X_EM + 1] = a2 * b0 - a0 * b2
            EX[ln, X_EM + 2] = a0 * b1 - a1 * b0
        return
    # [h]x rows: (0, -h2, h1), (h2, 0, -h0), (-h1, h0, 0)
    rm = EP[ln, EP_MAG_STD] ** 2
    rows = ((0.0, -hb[2], hb[1]), (hb[2], 0.0, -hb[0]), (-hb[1], hb[0], 0.0))
    for i in range(3):
        _h_clear(WV, ln)
        for j in range(3):
            WV[ln, 0, 6 + j] = rows[i][j]
        ekf_scalar(PP, WV, ln, m[i] - hb[i], rm)
    ekf_inject(EX, WV, ln)


@njit(cache=True, error_model="numpy", _nrt=False)
def _wrap(a):
    return a - 2.0 * math.pi * math.floor(a / (2.0 * math.pi) + 0.5)


@njit(cache=True, error_model="numpy", _nrt=False)
def _euler_into(q0, q1, q2, q3, w0, w1, w2, phi_ref, psi_ref, xm):
    """The Euler angles of ``q`` (``phi`` and ``psi`` unwrapped near ``phi_ref``,
    ``psi_ref``) and the Euler rates ``W(eta)^-1 w`` into ``xm[6:12]``; returns ``phi``,
    ``psi``, their sine and cosine terms for the one-sigma (``sin phi``, ``cos phi``, ``cos
    theta``, ``tan theta``).
    """
    r32 = 2.0 * (q0 * q1 + q2 * q3)
    r33 = 1.0 - 2.0 * (q1 * q1 + q2 * q2)
    sn = 2.0 * (q0 * q2 - q3 * q1)
    sn = 1.0 if sn > 1.0 else (-1.0 if sn < -1.0 else sn)
    phi = math.atan2(r32, r33)
    phi = phi_ref + _wrap(phi - phi_ref)
    th = math.asin(sn)
    psi = math.atan2(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
    psi = psi_ref + _wrap(psi - psi_ref)
    sphi, cphi = math.sin(phi), math.cos(phi)
    cth = math.cos(th)
    cth = cth if cth > 1e-9 else 1e-9
    tth = sn / cth
    a = (sphi * w1 + cphi * w2) / cth
    xm[6], xm[8], xm[10] = phi, th, psi
    xm[7] = w0 + a * sn
    xm[9] = cphi * w1 - sphi * w2
    xm[11] = a
    return phi, psi, sphi, cphi, cth, tth


@njit(cache=True, error_model="numpy", _nrt=False)
def out_decay(EP, EX, ln, h):
    """The output filter of lane ``ln`` over the control interval ``h``: the offsets (the
    corrections of the filter's position, velocity and attitude not yet shown to the
    controllers) decay by ``exp(-h / output_tau)``, the position's integrating the
    velocity's first (so that the output's position moves with the output's velocity).
    """
    for i in range(3):
        EX[ln, X_OP + i] += h * EX[ln, X_OV + i]
    e = EP[ln, EP_OUT_DECAY]
    for i in range(9):
        EX[ln, X_OP + i] *= e


@njit(cache=True, error_model="numpy", _nrt=False)
def out_pv(EP, EX, ln, i):
    """The controllers' position and velocity of lane ``ln`` along axis ``i``: the filter's
    less the output filter's offsets (the filter's own without the output filter).
    """
    if EP[ln, EP_OUT_DECAY] > 0.0:
        return EX[ln, X_P + i] - EX[ln, X_OP + i], EX[ln, X_V + i] - EX[ln, X_OV + i]
    return EX[ln, X_P + i], EX[ln, X_V + i]


@njit(cache=True, error_model="numpy", _nrt=False)
def out_q(EP, EX, ln):
    """The controllers' attitude quaternion of lane ``ln``: the filter's ``q (x) [1,
    -dtheta/2]`` less the output filter's attitude offset (``q`` without the filter).
    """
    if EP[ln, EP_OUT_DECAY] > 0.0:
        return _q_small(EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3],
                        -EX[ln, X_OT], -EX[ln, X_OT + 1], -EX[ln, X_OT + 2])
    return EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3]


@njit(cache=True, error_model="numpy", _nrt=False)
def out_apply(EP, EX, ln, xm):
    """The controllers' estimate of lane ``ln`` (with the output filter) into ``xm`` (the
    filter's, thesis layout): position and velocity :func:`out_pv`, the attitude
    :func:`out_q` (Euler angles and rates from it).
    """
    for i in range(3):
        xm[2 * i], xm[2 * i + 1] = out_pv(EP, EX, ln, i)
    q = out_q(EP, EX, ln)
    _euler_into(q[0], q[1], q[2], q[3], EX[ln, X_W], EX[ln, X_W + 1], EX[ln, X_W + 2],
                xm[6], xm[10], xm)


@njit(cache=True, error_model="numpy", _nrt=False)
def est_output(EP, EX, PP, SX, ln, xm, om, std):
    """The estimate of lane ``ln`` in the thesis layout into ``xm`` (12; ``phi`` and ``psi``
    unwrapped from the previous output), the bias-corrected body rates into ``om`` and the
    one-sigma of each state into ``std`` (NaN without a covariance: the complementary
    filter). Euler rates ``W(eta)^-1 (gyro - b_g)``.
    """
    phi, psi, sphi, cphi, cth, tth = _euler_into(
        EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3], EX[ln, X_W],
        EX[ln, X_W + 1], EX[ln, X_W + 2], EX[ln, X_PHI], EX[ln, X_PSI], xm)
    EX[ln, X_PHI], EX[ln, X_PSI] = phi, psi
    for i in range(3):
        xm[2 * i] = EX[ln, X_P + i]
        xm[2 * i + 1] = EX[ln, X_V + i]
        om[i] = EX[ln, X_W + i]
    if EP[ln, EP_TYPE] != EST_EKF:
        for i in range(12):
            std[i] = math.nan
        return
    P = PP[ln]
    for i in range(3):
        std[2 * i] = math.sqrt(P[i, i])
        std[2 * i + 1] = math.sqrt(P[3 + i, 3 + i])
    # W^-1 rows: (1, s t, c t), (0, c, -s), (0, s/c, c/c)
    Wi = ((1.0, sphi * tth, cphi * tth), (0.0, cphi, -sphi), (0.0, sphi / cth, cphi / cth))
    sd2 = EP[ln, EP_G_ND] ** 2 / EP[ln, EP_IMU_DT]
    for r in range(3):
        va = 0.0
        vr = 0.0
        for i in range(3):
            for j in range(3):
                wij = Wi[r][i] * Wi[r][j]
                va += wij * P[6 + i, 6 + j]
                vr += wij * (P[9 + i, 9 + j] + (sd2 if i == j else 0.0))
        std[6 + 2 * r] = math.sqrt(va)
        std[7 + 2 * r] = math.sqrt(vr)


@njit(cache=True, error_model="numpy", _nrt=False)
def nees9(EX, PP, WK, ln, S):
    """The normalised estimation error squared of lane ``ln`` over position, velocity and
    attitude (9 degrees of freedom) against the true state in the group array ``S``:
    ``e^T P9^-1 e`` (Cholesky), ``e = [p - p_est, v - v_est, dtheta]`` with ``dtheta = 2 vec(
    q_est^* (x) q)``.
    """
    e = WK[ln, 1, 0]
    for i in range(3):
        e[i] = S[(R_Q + i) * NL + ln] - EX[ln, X_P + i]
        e[3 + i] = S[(R_Q + Q_VEL + i) * NL + ln] - EX[ln, X_V + i]
    a0, a1, a2, a3 = EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3]
    b0, b1, b2, b3 = _lane_q(S, ln)
    w = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3
    v0 = a0 * b1 - b0 * a1 - (a2 * b3 - a3 * b2)
    v1 = a0 * b2 - b0 * a2 - (a3 * b1 - a1 * b3)
    v2 = a0 * b3 - b0 * a3 - (a1 * b2 - a2 * b1)
    sgn = 2.0 if w >= 0.0 else -2.0
    e[6], e[7], e[8] = sgn * v0, sgn * v1, sgn * v2
    L = WK[ln, 0]
    P = PP[ln]
    for i in range(9):
        for j in range(i + 1):
            s = P[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                L[i, i] = math.sqrt(s) if s > 0.0 else 1e-300
            else:
                L[i, j] = s / L[j, j]
    # solve L z = e; NEES = |z|^2
    z = WK[ln, 1, 1]
    acc = 0.0
    for i in range(9):
        s = e[i]
        for k in range(i):
            s -= L[i, k] * z[k]
        z[i] = s / L[i, i]
        acc += z[i] * z[i]
    return acc


@njit(cache=True, error_model="numpy")
def est_start(S, ln, EG, seed):
    """Start lane ``ln``'s sensors and estimator at the initial state in ``S``: seed the
    sensor generator, the nominal state at the true position, velocity and attitude (the
    attitude turned by the initial error ``EP_ATT_ERR``), zero biases, the initial covariance,
    and a first IMU sample (the controller reads it at t = 0).
    """
    EP, EX, SX, PP, WV = EG[0], EG[1], EG[2], EG[3], EG[5]
    sn_seed(EG[8], ln, seed + int(EP[ln, EP_SEED]))
    for i in range(EX.shape[1]):
        EX[ln, i] = 0.0
    for i in range(SX.shape[1]):
        SX[ln, i] = 0.0
    for i in range(3):
        EX[ln, X_P + i] = S[(R_Q + i) * NL + ln]
        EX[ln, X_V + i] = S[(R_Q + Q_VEL + i) * NL + ln]
    q0, q1, q2, q3 = _lane_q(S, ln)
    EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3] = q0, q1, q2, q3
    for i in range(N_ERR):
        WV[ln, 1, i] = 0.0
    for i in range(3):
        WV[ln, 1, 6 + i] = EP[ln, EP_ATT_ERR + i]
    ekf_inject(EX, WV, ln)  # q_est = q (x) exp(error): the error leaves dtheta = -error
    EX[ln, X_PHI] = S[(R_X + 6) * NL + ln]
    EX[ln, X_PSI] = S[(R_X + 10) * NL + ln]
    P = PP[ln]
    for i in range(N_ERR):
        for j in range(N_ERR):
            P[i, j] = 0.0
    for i in range(3):
        P[i, i] = EP[ln, EP_P0_POS] ** 2
        P[3 + i, 3 + i] = EP[ln, EP_P0_VEL] ** 2
        P[6 + i, 6 + i] = EP[ln, EP_P0_ATT] ** 2
        P[9 + i, 9 + i] = EP[ln, EP_P0_BG] ** 2
        P[12 + i, 12 + i] = EP[ln, EP_P0_BA] ** 2
    imu_lane(S, ln, EG, 0.0)
    # the first sample starts the filter: no propagation before t = 0
    for i in range(3):
        EX[ln, X_P + i] = S[(R_Q + i) * NL + ln]
        EX[ln, X_V + i] = S[(R_Q + Q_VEL + i) * NL + ln]
    EX[ln, X_Q], EX[ln, X_Q + 1], EX[ln, X_Q + 2], EX[ln, X_Q + 3] = q0, q1, q2, q3
    for i in range(3):
        WV[ln, 1, 6 + i] = EP[ln, EP_ATT_ERR + i]
    ekf_inject(EX, WV, ln)
    for i in range(3):
        EX[ln, X_WS + i] = 0.0
        EX[ln, X_FS + i] = 0.0
        EX[ln, X_DP + i] = 0.0
        EX[ln, X_DV + i] = 0.0
    EX[ln, X_NS] = 0.0
    EX[ln, X_CLIP_I] = -1e9
    for i in range(9):  # the start's attitude error is the estimate's, not a correction
        EX[ln, X_OP + i] = 0.0
    for r in range(EG[7].shape[1]):
        for i in range(3):
            EG[7][ln, r, i] = S[(R_Q + i) * NL + ln]
            EG[7][ln, r, 3 + i] = S[(R_Q + Q_VEL + i) * NL + ln]
            EG[7][ln, r, 6 + i] = 0.0
            EG[7][ln, r, 9 + i] = 0.0


@njit(cache=True, error_model="numpy", _nrt=False)
def imu_lanes(S, L, alive, k, EG):
    """After physics step ``k - 1``: the IMU sample and propagation of every live
    estimating lane whose IMU samples at step ``k``.
    """
    EP = EG[0]
    for ln in range(L):
        if alive[ln] and EP[ln, EP_TYPE] != 0.0 and k % int(EP[ln, EP_IMU_EVERY]) == 0:
            imu_lane(S, ln, EG, k * (EP[ln, EP_IMU_DT] / EP[ln, EP_IMU_EVERY]))


@njit(cache=True, error_model="numpy", _nrt=False)
def est_control(S, ln, b, i, t, EG, TRACE, SUMMARY, xm, om):
    """Lane ``ln`` (member ``b``) at control instant ``i`` (time ``t``): the sensor walks,
    the covariance over the interval, the aiding sensors due now (GPS ``latency`` old, from
    the truth history), then the estimate in the thesis layout into ``xm`` and the body
    rates into ``om`` (the controller's measurement), its trace row and statistics.
    """
    EP, EX, SX, PP, WK, WV, MV, GB, RNG = EG
    h = EP[ln, EP_H]
    ekf = EP[ln, EP_TYPE] == EST_EKF
    if EX[ln, X_CLA] > 0.0:
        EX[ln, X_CLIP_I] = i
        if not ekf:  # (the EKF's prediction reads and clears the count)
            EX[ln, X_CLA] = 0.0
    out = EP[ln, EP_OUT_DECAY] > 0.0
    if i > 0:
        sensor_walk(EP, ln, SX, ln, RNG, h)
        if ekf:
            ekf_predict(EP, EX, PP, WK, ln, h)
        if out:
            out_decay(EP, EX, ln, h)
    nb = GB.shape[1]
    slot = i % nb
    for a in range(3):
        GB[ln, slot, a] = S[(R_Q + a) * NL + ln]
        GB[ln, slot, 3 + a] = S[(R_Q + Q_VEL + a) * NL + ln]
        GB[ln, slot, 6 + a] = EX[ln, X_DP + a]
        GB[ln, slot, 9 + a] = EX[ln, X_DV + a]
    z = MV[ln]
    lag_i = int(EP[ln, EP_GPS_LAG])
    # a fix older than a clipped accelerometer sample is not fused: the motion propagated since
    # is unknown (with latency only)
    clipped = lag_i > 0 and i - EX[ln, X_CLIP_I] <= lag_i
    faulty = EP[ln, EP_NSF] != 0.0
    # a sensor's faults (:func:`.sensors.sf_state`): a dropped sample is drawn (the noise of
    # the others is unchanged) and not fused
    drop, stuck, kn, b0, b1, b2 = False, False, 1.0, 0.0, 0.0, 0.0
    if EP[ln, EP_HAS_GPS] != 0.0 and i % int(EP[ln, EP_GPS_EVERY]) == 0 and not clipped:
        j = i - lag_i
        old = (j if j > 0 else 0) % nb
        if faulty:
            drop, stuck, kn, b0, b1, b2 = sf_state(EP, ln, SF_GPS, t)
        gps_sample(EP, ln, ln, RNG, GB[ln, old, 0:3], GB[ln, old, 3:6], z, 6, kn)
        if faulty and not drop:
            sf_apply(SX, ln, SX_GPS, stuck, b0, b1, b2, z, 6, 6)
        if not drop:
            fuse_gps(EP, EX, PP, WV, ln, z[6:12], GB[ln, old, 6:12])
    if EP[ln, EP_HAS_BARO] != 0.0 and i % int(EP[ln, EP_BARO_EVERY]) == 0:
        up = EP[ln, EP_SIGMA] * S[(R_Q + 2) * NL + ln]
        if faulty:
            drop, stuck, kn, b0, b1, b2 = sf_state(EP, ln, SF_BARO, t)
        z[6] = baro_sample(EP, ln, SX, ln, RNG, up, kn)
        if faulty and not drop:
            sf_apply(SX, ln, SX_BARO, stuck, b0, b1, b2, z, 6, 1)
        if not drop:
            fuse_baro(EP, EX, PP, WV, ln, z[6])
    if EP[ln, EP_HAS_MAG] != 0.0 and i % int(EP[ln, EP_MAG_EVERY]) == 0:
        q0, q1, q2, q3 = _lane_q(S, ln)
        if faulty:
            drop, stuck, kn, b0, b1, b2 = sf_state(EP, ln, SF_MAG, t)
        mag_sample(EP, ln, ln, RNG, q0, q1, q2, q3, z, 6, kn)
        if faulty and not drop:
            sf_apply(SX, ln, SX_MAG, stuck, b0, b1, b2, z, 6, 3)
        if not drop:
            fuse_mag(EP, EX, PP, WV, ln, z[6:9])
    std = WV[ln, 3]
    est_output(EP, EX, PP, SX, ln, xm, om, std)
    xf = xm  # the filter's estimate: the trace's and the statistics'
    if out:  # the controllers read the output filter's (WV[ln, 2]: free after the updates)
        xf = WV[ln, 2]
        for c in range(12):
            xf[c] = xm[c]
        out_apply(EP, EX, ln, xm)
    # the NEES (a 9 x 9 Cholesky) only for a trace or the statistics (the envs keep neither)
    wanted = TRACE.shape[1] > 0 or SUMMARY.shape[1] > 0
    nees = nees9(EX, PP, WK, ln, S) if ekf and wanted else math.nan
    if TRACE.shape[1] > 0:
        for c in range(12):
            TRACE[b, i, TR_EST + c] = xf[c]
            TRACE[b, i, TR_STD + c] = std[c]
        TRACE[b, i, TR_NEES] = nees
        for c in range(6):
            TRACE[b, i, TR_IMU + c] = MV[ln, c]
    if SUMMARY.shape[1] > 0 and t >= EP[ln, EP_CONV_T] - 1e-9:
        SUMMARY[b, ES_N] += 1.0
        SUMMARY[b, ES_NEES] += nees
        for c in range(12):
            e = xf[c] - S[(R_X + c) * NL + ln]
            if c == 6 or c == 10:
                e = _wrap(e)
            SUMMARY[b, ES_SQ + c] += e * e
            if abs(e) <= 2.0 * std[c]:
                SUMMARY[b, ES_IN2 + c] += 1.0
