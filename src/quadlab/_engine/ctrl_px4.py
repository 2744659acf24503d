"""Compiled kernel of PX4's multicopter cascade (:mod:`quadlab.controllers.px4`, whose
``step`` calls it): the one place its law is written. Written from PX4's equations
(mc_pos_control's PositionControl, mc_att_control's AttitudeControl, the rate_control
library, the control allocator's rotor effectiveness and pseudo-inverse, the motors' thrust
model); docs/px4.md says what differs.

Frames at the edge: the kernel converts the measured state and the reference of an ENU/FLU
scenario to PX4's NED/FRD (positions ``(e, n, u) -> (n, e, -u)``, body rates
``(p, q, r) -> (p, -q, -r)``, ``R_ned_frd = T R_enu_flu D`` with ``T`` the ENU/NED swap and
``D = diag(1, -1, -1)``) and runs PX4's law there; its output, rotor speeds from the motor
outputs, leaves through the vehicle's mixing matrix of the scenario's frame as U1..U4.

Loops: the rate loop runs at every call (the scenario's control rate: set ``control_hz``
to the IMU rate, 250-1000 Hz); the attitude and the position loops at their own periods
(``P[PX_ATT_PERIOD]``, ``P[PX_POS_PERIOD]``), decimated here on the control instants.

Offsets of the packed row ``P`` (``PX_*``) and of the state row ``Z`` (``PZ_*``) are below;
``P`` is packed by :func:`quadlab.controllers.px4.PX4Controller.pack`.
"""

from __future__ import annotations

import math

from numba import njit

from .layout import REF_ACC, REF_ATT, REF_POS, REF_VEL

# -- the packed row ------------------------------------------------------------------------
PX_SIGMA = 1        # +1: scenario ENU/FLU (converted here), -1: NED/FRD (as PX4)
PX_MODE = 2         # 0 position, 1 attitude (ref roll, pitch, yaw), 2 rates (ref body rates)
PX_DT = 3           # rate-loop period when the caller gives none (h = 0, a Python step)
PX_G = 4            # CONSTANTS_ONE_G
PX_HOVER = 5        # MPC_THR_HOVER
PX_POS_P = 6        # MPC_XY_P, MPC_XY_P, MPC_Z_P
PX_VEL_P = 9        # MPC_XY_VEL_P_ACC x2, MPC_Z_VEL_P_ACC
PX_VEL_I = 12       # ..._I_ACC
PX_VEL_D = 15       # ..._D_ACC
PX_THR_MIN = 18     # MPC_THR_MIN
PX_THR_MAX = 19     # MPC_THR_MAX
PX_TILT = 20        # MPC_TILTMAX_AIR (rad)
PX_VXY_MAX = 21     # MPC_XY_VEL_MAX
PX_VZ_UP = 22       # MPC_Z_VEL_MAX_UP
PX_VZ_DN = 23       # MPC_Z_VEL_MAX_DN
PX_ATT_P = 24       # MC_ROLL_P, MC_PITCH_P, MC_YAW_P / MC_YAW_WEIGHT
PX_YAW_W = 27       # MC_YAW_WEIGHT
PX_RATE_MAX = 28    # MC_*RATE_MAX (rad/s)
PX_RATE_P = 31      # K * P per axis
PX_RATE_I = 34      # K * I
PX_RATE_D = 37      # K * D
PX_RATE_FF = 40     # FF (not scaled by K)
PX_INT_LIM = 43     # MC_RR/PR/YR_INT_LIM
PX_DGYRO_HZ = 46    # IMU_DGYRO_CUTOFF (0: no filter)
PX_YAW_TQ_HZ = 47   # MC_YAW_TQ_CUTOFF (0: no filter)
PX_THR_FAC = 48     # THR_MDL_FAC (PX4's output model)
PX_MOTOR_FAC = 49   # the vehicle's motors' factor of the same model
PX_TMAX = 50        # thrust of one rotor at output 1 (N): b w_max^2
PX_B = 51           # thrust factor b (N s^2)
PX_POS_PERIOD = 52  # position loop period (s)
PX_ATT_PERIOD = 53  # attitude loop period (s)
PX_FF = 54          # 1: the reference's velocity and acceleration feed-forward used
PX_VELD_HZ = 55     # low-pass of the velocity derivative (Hz)
PX_MIX = 56         # 4 x 4: actuator i, columns roll, pitch, yaw torque, thrust z (normalised)
PX_M = 72           # 4 x 4: U = M w^2 (the vehicle's mixer in the scenario's frame)
PX_ALLOC = 88       # 3 x 4: normalised roll, pitch, yaw torque of output i (scale x effectiveness)
N_PX = 100

# -- the state row ---------------------------------------------------------------------------
PZ_INIT = 0
PZ_NEXT_POS = 1
PZ_NEXT_ATT = 2
PZ_LAST_POS = 3
PZ_RATE_INT = 4
PZ_RATE_PREV = 7
PZ_ANG_ACC = 10
PZ_YAW_TQ = 13
PZ_VEL_INT = 14
PZ_VEL_PREV = 17
PZ_VEL_DOT = 20
PZ_RATE_SP = 23
PZ_THRUST = 26      # collective thrust set-point (normalised, >= 0)
PZ_QD = 27          # attitude set-point quaternion (NED/FRD)
PZ_SAT_POS = 31
PZ_SAT_NEG = 34
N_PZ = 37

__all__ = ["px4_kernel", "px4_rate_control", "px4_allocate", "px4_thrust_to_output",
           "px4_output_to_thrust", "N_PX", "N_PZ"]


@njit(cache=True, error_model="numpy", _nrt=False)
def _euler_matrix(phi, theta, psi):
    """``R = Rz(psi) Ry(theta) Rx(phi)`` as a row-major 9-tuple."""
    cx, sx = math.cos(phi), math.sin(phi)
    cy, sy = math.cos(theta), math.sin(theta)
    cz, sz = math.cos(psi), math.sin(psi)
    return (cz * cy, -sz * cx + cz * sy * sx, sz * sx + cz * sy * cx,
            sz * cy, cz * cx + sz * sy * sx, -cz * sx + sz * sy * cx,
            -sy, cy * sx, cy * cx)


@njit(cache=True, error_model="numpy", _nrt=False)
def _swap_frames(R):
    """``T R D`` (ENU/FLU <-> NED/FRD; its own inverse): rows (1, 0, -2), columns (0, -1, -2)."""
    return (R[3], -R[4], -R[5],
            R[0], -R[1], -R[2],
            -R[6], R[7], R[8])


@njit(cache=True, error_model="numpy", _nrt=False)
def _quat_of(R):
    """The unit quaternion ``[w, x, y, z]`` of a rotation matrix (row-major 9-tuple)."""
    tr = R[0] + R[4] + R[8]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (R[7] - R[5]) / s, (R[2] - R[6]) / s, (R[3] - R[1]) / s
    elif R[0] > R[4] and R[0] > R[8]:
        s = 2.0 * math.sqrt(1.0 + R[0] - R[4] - R[8])
        w, x, y, z = (R[7] - R[5]) / s, 0.25 * s, (R[1] + R[3]) / s, (R[2] + R[6]) / s
    elif R[4] > R[8]:
        s = 2.0 * math.sqrt(1.0 + R[4] - R[0] - R[8])
        w, x, y, z = (R[2] - R[6]) / s, (R[1] + R[3]) / s, 0.25 * s, (R[5] + R[7]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[8] - R[0] - R[4])
        w, x, y, z = (R[3] - R[1]) / s, (R[2] + R[6]) / s, (R[5] + R[7]) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


@njit(cache=True, error_model="numpy", _nrt=False)
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(cache=True, error_model="numpy", _nrt=False)
def _zaxis(q0, q1, q2, q3):
    """The third column of the rotation matrix of ``q`` (the body z axis in the world)."""
    return (2.0 * (q0 * q2 + q1 * q3), 2.0 * (q2 * q3 - q0 * q1),
            q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3)


@njit(cache=True, error_model="numpy", _nrt=False)
def _lowpass(prev, x, dt, hz):
    """First-order low-pass at ``hz`` (0: none)."""
    if hz <= 0.0:
        return x
    a = dt / (dt + 1.0 / (2.0 * math.pi * hz))
    return prev + a * (x - prev)


@njit(cache=True, error_model="numpy", _nrt=False)
def px4_attitude_control(q, qd, P):
    """PX4's quaternion attitude P with the yaw weight: the rate set-point (FRD, rad/s,
    within the rate limits, a 3-tuple) for the attitude ``q`` and its set-point ``qd``
    (``[w, x, y, z]``, NED/FRD).
    """
    ez = _zaxis(q[0], q[1], q[2], q[3])
    ezd = _zaxis(qd[0], qd[1], qd[2], qd[3])
    # shortest rotation (world frame) from the body z axis to the desired one
    dot = ez[0] * ezd[0] + ez[1] * ezd[1] + ez[2] * ezd[2]
    c0 = ez[1] * ezd[2] - ez[2] * ezd[1]
    c1 = ez[2] * ezd[0] - ez[0] * ezd[2]
    c2 = ez[0] * ezd[1] - ez[1] * ezd[0]
    r0 = 1.0 + dot
    if r0 < 1e-10:  # opposite z axes: the full attitude error, no reduced one
        red = (qd[0], qd[1], qd[2], qd[3])
    else:
        n = math.sqrt(r0 * r0 + c0 * c0 + c1 * c1 + c2 * c2)
        red = _qmul(r0 / n, c0 / n, c1 / n, c2 / n, q[0], q[1], q[2], q[3])
    # the remaining yaw rotation qd = red * dyaw, scaled by the yaw weight
    dy = _qmul(red[0], -red[1], -red[2], -red[3], qd[0], qd[1], qd[2], qd[3])
    if dy[0] < 0.0:
        dy = (-dy[0], -dy[1], -dy[2], -dy[3])
    w0 = min(max(dy[0], -1.0), 1.0)
    w3 = min(max(dy[3], -1.0), 1.0)
    yw = P[PX_YAW_W]
    qn = _qmul(red[0], red[1], red[2], red[3], math.cos(yw * math.acos(w0)), 0.0, 0.0,
               math.sin(yw * math.asin(w3)))
    e = _qmul(q[0], -q[1], -q[2], -q[3], qn[0], qn[1], qn[2], qn[3])
    s = 2.0 if e[0] >= 0.0 else -2.0
    r0 = min(max(s * e[1] * P[PX_ATT_P], -P[PX_RATE_MAX]), P[PX_RATE_MAX])
    r1 = min(max(s * e[2] * P[PX_ATT_P + 1], -P[PX_RATE_MAX + 1]), P[PX_RATE_MAX + 1])
    r2 = min(max(s * e[3] * P[PX_ATT_P + 2], -P[PX_RATE_MAX + 2]), P[PX_RATE_MAX + 2])
    return r0, r1, r2


@njit(cache=True, error_model="numpy", _nrt=False)
def _rate_axis(i, rate, sp, dt, P, Z, first):
    """One axis of :func:`px4_rate_control`: its torque; its integral updated in ``Z``."""
    acc = 0.0 if first else (rate - Z[PZ_RATE_PREV + i]) / dt
    acc = acc if first else _lowpass(Z[PZ_ANG_ACC + i], acc, dt, P[PX_DGYRO_HZ])
    Z[PZ_ANG_ACC + i] = acc
    Z[PZ_RATE_PREV + i] = rate
    e = sp - rate
    torque = (P[PX_RATE_P + i] * e + Z[PZ_RATE_INT + i] - P[PX_RATE_D + i] * acc
              + P[PX_RATE_FF + i] * sp)
    if Z[PZ_SAT_POS + i] != 0.0:
        e = min(e, 0.0)
    if Z[PZ_SAT_NEG + i] != 0.0:
        e = max(e, 0.0)
    f = e / math.radians(400.0)
    f = max(0.0, 1.0 - f * f)
    v = Z[PZ_RATE_INT + i] + f * P[PX_RATE_I + i] * e * dt
    if math.isfinite(v):
        lim = P[PX_INT_LIM + i]
        Z[PZ_RATE_INT + i] = min(max(v, -lim), lim)
    return torque


@njit(cache=True, error_model="numpy", _nrt=False)
def px4_rate_control(rate, rate_sp, dt, P, Z):
    """PX4's rate PID (FRD): ``torque = K P e + integral - K D d(rate)/dt + FF rate_sp``
    (normalised, a 3-tuple), the derivative on the measured rate (low-passed at
    ``IMU_DGYRO_CUTOFF``), then the integral updated (``K I``, the rate-error factor, the
    allocator's saturation of the previous instant, the limit); the yaw torque low-passed
    at ``MC_YAW_TQ_CUTOFF``.
    """
    first = Z[PZ_INIT] == 0.0
    t0 = _rate_axis(0, rate[0], rate_sp[0], dt, P, Z, first)
    t1 = _rate_axis(1, rate[1], rate_sp[1], dt, P, Z, first)
    t2 = _rate_axis(2, rate[2], rate_sp[2], dt, P, Z, first)
    t2 = t2 if first else _lowpass(Z[PZ_YAW_TQ], t2, dt, P[PX_YAW_TQ_HZ])
    Z[PZ_YAW_TQ] = t2
    return t0, t1, t2


@njit(cache=True, error_model="numpy", _nrt=False)
def _column(P, j):
    """Column ``j`` of the normalised allocation (roll, pitch, yaw, thrust z) as a 4-tuple."""
    return (P[PX_MIX + j], P[PX_MIX + 4 + j], P[PX_MIX + 8 + j], P[PX_MIX + 12 + j])


@njit(cache=True, error_model="numpy", _nrt=False)
def _desaturation_gain(a, v, hi):
    """The gain ``k`` that moves the outputs ``a`` along ``v`` back into ``0..hi`` as far as
    one move can (the sum of the most negative and the most positive gains each saturated
    output asks for); outputs with ``|v_i| < 0.2`` do not count (their gain would be large).
    """
    k_min = 0.0
    k_max = 0.0
    for i in range(4):
        if abs(v[i]) < 0.2:
            continue
        k = 0.0
        if a[i] < 0.0:
            k = -a[i] / v[i]
        elif a[i] > hi:
            k = (hi - a[i]) / v[i]
        else:
            continue
        k_min = min(k_min, k)
        k_max = max(k_max, k)
    return k_min + k_max


@njit(cache=True, error_model="numpy", _nrt=False)
def _desaturate(a, v, hi, reduce_only):
    """``a`` moved along ``v`` by the desaturation gain, then by half the gain of the
    result; ``reduce_only``: not at all when the first gain is negative (along the thrust
    column, whose entries are negative: thrust is only reduced). Returns the outputs and
    the total gain.
    """
    g = _desaturation_gain(a, v, hi)
    if reduce_only and g < 0.0:
        return a, 0.0
    a = (a[0] + g * v[0], a[1] + g * v[1], a[2] + g * v[2], a[3] + g * v[3])
    g2 = 0.5 * _desaturation_gain(a, v, hi)
    a = (a[0] + g2 * v[0], a[1] + g2 * v[1], a[2] + g2 * v[2], a[3] + g2 * v[3])
    return a, g + g2


_FLT_EPSILON = 1.1920929e-07  # PX4's threshold on the unallocated torque (float32 epsilon)


@njit(cache=True, error_model="numpy", _nrt=False)
def _flag_unallocated(torque, c, P, Z):
    """PX4's saturation flags: the unallocated torque, the set-point less the torque the
    clipped outputs ``c`` give (through the effectiveness, rescaled by the allocation's
    scale: ``P[PX_ALLOC]``); when it is not achieved (``|unallocated|^2 >= 1e-6``), an axis
    whose unallocated torque is beyond ``+-FLT_EPSILON`` is saturated that way.
    """
    m0, m1, m2 = PX_ALLOC, PX_ALLOC + 4, PX_ALLOC + 8
    un = (torque[0] - (P[m0] * c[0] + P[m0 + 1] * c[1] + P[m0 + 2] * c[2] + P[m0 + 3] * c[3]),
          torque[1] - (P[m1] * c[0] + P[m1 + 1] * c[1] + P[m1 + 2] * c[2] + P[m1 + 3] * c[3]),
          torque[2] - (P[m2] * c[0] + P[m2 + 1] * c[1] + P[m2 + 2] * c[2] + P[m2 + 3] * c[3]))
    if un[0] * un[0] + un[1] * un[1] + un[2] * un[2] >= 1e-6:
        for j in range(3):
            if un[j] > _FLT_EPSILON:
                Z[PZ_SAT_POS + j] = 1.0
            elif un[j] < -_FLT_EPSILON:
                Z[PZ_SAT_NEG + j] = 1.0


@njit(cache=True, error_model="numpy", _nrt=False)
def px4_allocate(torque, thrust, P, Z):
    """PX4's multirotor allocation with sequential desaturation (airmode off, PX4's
    default): the normalised pseudo-inverse of roll, pitch and thrust; the thrust reduced
    (never raised) to bring the outputs into 0..1, then roll and then pitch reduced; the yaw
    added and reduced to fit (its outputs allowed 15 % above 1), the thrust reduced again;
    the outputs clipped to 0..1 (a 4-tuple). The saturation flags in ``Z`` (a rate
    integrator does not grow the way its axis is flagged) are PX4's, of the unallocated
    torque (:func:`_flag_unallocated`).
    """
    for j in range(3):
        Z[PZ_SAT_POS + j] = 0.0
        Z[PZ_SAT_NEG + j] = 0.0
    r, p, y, t = _column(P, 0), _column(P, 1), _column(P, 2), _column(P, 3)
    a = (r[0] * torque[0] + p[0] * torque[1] - t[0] * thrust,
         r[1] * torque[0] + p[1] * torque[1] - t[1] * thrust,
         r[2] * torque[0] + p[2] * torque[1] - t[2] * thrust,
         r[3] * torque[0] + p[3] * torque[1] - t[3] * thrust)
    a, _ = _desaturate(a, t, 1.0, True)
    a, _ = _desaturate(a, r, 1.0, False)
    a, _ = _desaturate(a, p, 1.0, False)
    a = (a[0] + y[0] * torque[2], a[1] + y[1] * torque[2], a[2] + y[2] * torque[2],
         a[3] + y[3] * torque[2])
    a, _ = _desaturate(a, y, 1.15, False)
    a, _ = _desaturate(a, t, 1.0, True)
    c = (min(max(a[0], 0.0), 1.0), min(max(a[1], 0.0), 1.0), min(max(a[2], 0.0), 1.0),
         min(max(a[3], 0.0), 1.0))
    _flag_unallocated(torque, c, P, Z)
    return c


@njit(cache=True, error_model="numpy", _nrt=False)
def px4_thrust_to_output(t, f):
    """PX4's motor output for the normalised thrust ``t`` under ``THR_MDL_FAC = f``: the
    root of ``t = (1 - f) u + f u^2``.
    """
    if f <= 0.0:
        return t
    return (-(1.0 - f) + math.sqrt((1.0 - f) ** 2 + 4.0 * f * t)) / (2.0 * f)


@njit(cache=True, error_model="numpy", _nrt=False)
def px4_output_to_thrust(u, f):
    """The normalised thrust of the motor output ``u``: ``(1 - f) u + f u^2``."""
    return (1.0 - f) * u + f * u * u


@njit(cache=True, error_model="numpy", _nrt=False)
def _vel_axis(i, v, vsp, ff_acc, dt, P, Z, first):
    """One axis of the velocity PID: its acceleration set-point and velocity error."""
    d = 0.0 if first else (v - Z[PZ_VEL_PREV + i]) / dt
    d = d if first else _lowpass(Z[PZ_VEL_DOT + i], d, dt, P[PX_VELD_HZ])
    Z[PZ_VEL_DOT + i] = d
    Z[PZ_VEL_PREV + i] = v
    err = vsp - v
    acc = P[PX_VEL_P + i] * err + Z[PZ_VEL_INT + i] - P[PX_VEL_D + i] * d + ff_acc
    return acc, err


@njit(cache=True, error_model="numpy", _nrt=False)
def _rotor_w2(act, P):
    """The squared rotor speed of the allocated normalised thrust ``act``: PX4's output
    (``THR_MDL_FAC``), the motor's thrust of that output, ``w^2 = T / b``.
    """
    out = px4_thrust_to_output(act, P[PX_THR_FAC])
    return P[PX_TMAX] * px4_output_to_thrust(out, P[PX_MOTOR_FAC]) / P[PX_B]


@njit(cache=True, error_model="numpy", _nrt=False)
def _position_control(p, v, rn, P, Z, dt):
    """PX4's position P and velocity PID with acceleration output, hover thrust and tilt
    limit: the thrust vector (NED, normalised; a 3-tuple). ``rn``: the position set-point,
    the feed-forward velocity and acceleration (NED, 9 values).
    """
    g = P[PX_G]
    hover = P[PX_HOVER]
    vx = P[PX_POS_P] * (rn[0] - p[0]) + rn[3]
    vy = P[PX_POS_P + 1] * (rn[1] - p[1]) + rn[4]
    vz = P[PX_POS_P + 2] * (rn[2] - p[2]) + rn[5]
    nxy = math.hypot(vx, vy)
    if nxy > P[PX_VXY_MAX]:
        vx *= P[PX_VXY_MAX] / nxy
        vy *= P[PX_VXY_MAX] / nxy
    vz = min(max(vz, -P[PX_VZ_UP]), P[PX_VZ_DN])
    first = Z[PZ_INIT] == 0.0
    ax, ex = _vel_axis(0, v[0], vx, rn[6], dt, P, Z, first)
    ay, ey = _vel_axis(1, v[1], vy, rn[7], dt, P, Z, first)
    az, ez = _vel_axis(2, v[2], vz, rn[8], dt, P, Z, first)
    # acceleration -> thrust: body z from the horizontal acceleration and g, tilt limited
    bx, by, bz = -ax, -ay, g
    n = math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / n, by / n, bz / n
    if math.acos(min(max(bz, -1.0), 1.0)) > P[PX_TILT]:
        nh = math.hypot(bx, by)
        st = math.sin(P[PX_TILT])
        bx, by, bz = bx / nh * st, by / nh * st, math.cos(P[PX_TILT])
    coll = (az * (hover / g) - hover) / bz
    tx, ty, tz = bx * coll, by * coll, bz * coll
    tmin, tmax = P[PX_THR_MIN], P[PX_THR_MAX]
    if (tz >= -tmin and ez >= 0.0) or (tz <= -tmax and ez <= 0.0):
        ez = 0.0  # vertical anti-windup
    tz = min(max(tz, -tmax), -tmin)
    xy_max = math.sqrt(max(tmax * tmax - tz * tz, 0.0))
    nxy = math.hypot(tx, ty)
    if nxy > xy_max:  # horizontal saturation; tracking anti-windup (gain 2 / P)
        s = xy_max / nxy
        arw = 2.0 / P[PX_VEL_P]
        ex -= arw * (ax - tx * s * (g / hover))
        ey -= arw * (ay - ty * s * (g / hover))
        tx *= s
        ty *= s
    Z[PZ_VEL_INT] += ex * P[PX_VEL_I] * dt
    Z[PZ_VEL_INT + 1] += ey * P[PX_VEL_I + 1] * dt
    Z[PZ_VEL_INT + 2] = min(max(Z[PZ_VEL_INT + 2] + ez * P[PX_VEL_I + 2] * dt, -g), g)
    return tx, ty, tz


@njit(cache=True, error_model="numpy", _nrt=False)
def _attitude_of_thrust(thr, yaw):
    """PX4's attitude set-point of a thrust vector and a heading (NED): body z along
    ``-thr``, body x in the heading's vertical plane; its quaternion.
    """
    n = math.sqrt(thr[0] ** 2 + thr[1] ** 2 + thr[2] ** 2)
    if n < 1e-9:
        z0, z1, z2 = 0.0, 0.0, 1.0
    else:
        z0, z1, z2 = -thr[0] / n, -thr[1] / n, -thr[2] / n
    yc0, yc1 = -math.sin(yaw), math.cos(yaw)
    x0, x1, x2 = yc1 * z2, -yc0 * z2, yc0 * z1 - yc1 * z0  # y_C x z
    if z2 < 0.0:
        x0, x1, x2 = -x0, -x1, -x2
    nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
    y0, y1, y2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    return _quat_of((x0, y0, z0, x1, y1, z1, x2, y2, z2)), n


@njit(cache=True, error_model="numpy", _nrt=False)
def px4_kernel(t, h, xm, om, ref, P, Z, u, att):
    """U1..U4 of PX4's cascade into ``u``; the roll and pitch set-points (scenario frame)
    into ``att`` (the engine's kernel signature, :mod:`.layout`).
    """
    dt = h if h > 0.0 else P[PX_DT]
    enu = P[PX_SIGMA] > 0.0
    Rs = _euler_matrix(xm[6], xm[8], xm[10])
    R = _swap_frames(Rs) if enu else Rs
    q = _quat_of(R)
    rate = (om[0], -om[1], -om[2]) if enu else (om[0], om[1], om[2])
    mode = P[PX_MODE]
    first = Z[PZ_INIT] == 0.0
    if first:
        Z[PZ_NEXT_POS] = t
        Z[PZ_NEXT_ATT] = t
        Z[PZ_LAST_POS] = t - P[PX_POS_PERIOD]
        Z[PZ_THRUST] = P[PX_HOVER]
        Z[PZ_QD], Z[PZ_QD + 1], Z[PZ_QD + 2], Z[PZ_QD + 3] = q[0], q[1], q[2], q[3]
    eps = 1e-9 * max(dt, 1e-6)
    if mode == 0.0 and t >= Z[PZ_NEXT_POS] - eps:
        dtp = t - Z[PZ_LAST_POS]
        Z[PZ_LAST_POS] = t
        while Z[PZ_NEXT_POS] <= t + eps:
            Z[PZ_NEXT_POS] += P[PX_POS_PERIOD]
        if enu:
            p = (xm[2], xm[0], -xm[4])
            v = (xm[3], xm[1], -xm[5])
            r = (ref[REF_POS + 1], ref[REF_POS], -ref[REF_POS + 2])
            yaw = 0.5 * math.pi - ref[REF_ATT + 2]
        else:
            p = (xm[0], xm[2], xm[4])
            v = (xm[1], xm[3], xm[5])
            r = (ref[REF_POS], ref[REF_POS + 1], ref[REF_POS + 2])
            yaw = ref[REF_ATT + 2]
        f = P[PX_FF]
        V, A = REF_VEL, REF_ACC
        if enu:
            rn = (r[0], r[1], r[2], f * ref[V + 1], f * ref[V], -f * ref[V + 2],
                  f * ref[A + 1], f * ref[A], -f * ref[A + 2])
        else:
            rn = (r[0], r[1], r[2], f * ref[V], f * ref[V + 1], f * ref[V + 2],
                  f * ref[A], f * ref[A + 1], f * ref[A + 2])
        thr = _position_control(p, v, rn, P, Z, max(dtp, 1e-6))
        qd, coll = _attitude_of_thrust(thr, yaw)
        Z[PZ_THRUST] = coll
        Z[PZ_QD], Z[PZ_QD + 1], Z[PZ_QD + 2], Z[PZ_QD + 3] = qd[0], qd[1], qd[2], qd[3]
    elif mode == 1.0:
        Rd = _euler_matrix(ref[REF_ATT], ref[REF_ATT + 1], ref[REF_ATT + 2])
        qd = _quat_of(_swap_frames(Rd) if enu else Rd)
        Z[PZ_THRUST] = P[PX_HOVER]
        Z[PZ_QD], Z[PZ_QD + 1], Z[PZ_QD + 2], Z[PZ_QD + 3] = qd[0], qd[1], qd[2], qd[3]
    if mode == 2.0:  # the reference's attitude entries are body-rate set-points
        s = -1.0 if enu else 1.0
        rsp = (ref[REF_ATT], s * ref[REF_ATT + 1], s * ref[REF_ATT + 2])
        Z[PZ_THRUST] = P[PX_HOVER]
    else:
        if t >= Z[PZ_NEXT_ATT] - eps:
            while Z[PZ_NEXT_ATT] <= t + eps:
                Z[PZ_NEXT_ATT] += P[PX_ATT_PERIOD]
            qd4 = (Z[PZ_QD], Z[PZ_QD + 1], Z[PZ_QD + 2], Z[PZ_QD + 3])
            ra = px4_attitude_control(q, qd4, P)
            Z[PZ_RATE_SP], Z[PZ_RATE_SP + 1], Z[PZ_RATE_SP + 2] = ra[0], ra[1], ra[2]
        rsp = (Z[PZ_RATE_SP], Z[PZ_RATE_SP + 1], Z[PZ_RATE_SP + 2])
    torque = px4_rate_control(rate, rsp, dt, P, Z)
    act = px4_allocate(torque, Z[PZ_THRUST], P, Z)
    # outputs -> the motors' thrust -> rotor speeds -> U through the vehicle's mixer
    w2_0 = _rotor_w2(act[0], P)
    w2_1 = _rotor_w2(act[1], P)
    w2_2 = _rotor_w2(act[2], P)
    w2_3 = _rotor_w2(act[3], P)
    for j in range(4):
        m = PX_M + 4 * j
        u[j] = P[m] * w2_0 + P[m + 1] * w2_1 + P[m + 2] * w2_2 + P[m + 3] * w2_3
    # the attitude set-point, back in the scenario's frame, for the records
    d0, d1, d2, d3 = Z[PZ_QD], Z[PZ_QD + 1], Z[PZ_QD + 2], Z[PZ_QD + 3]
    Rd_n = (1 - 2 * (d2 * d2 + d3 * d3), 2 * (d1 * d2 - d0 * d3), 2 * (d1 * d3 + d0 * d2),
            2 * (d1 * d2 + d0 * d3), 1 - 2 * (d1 * d1 + d3 * d3), 2 * (d2 * d3 - d0 * d1),
            2 * (d1 * d3 - d0 * d2), 2 * (d2 * d3 + d0 * d1), 1 - 2 * (d1 * d1 + d2 * d2))
    Ro = _swap_frames(Rd_n) if enu else Rd_n
    att[0] = math.atan2(Ro[7], Ro[8])
    att[1] = -math.asin(min(max(Ro[6], -1.0), 1.0))
    Z[PZ_INIT] = 1.0
