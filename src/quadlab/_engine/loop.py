"""The compiled closed loop (numba): integrators, the run of a group of members, batches.

One source for every path: :func:`run_group` is the whole closed loop, with each member's
compiled controller (:mod:`.control`), of a group of up to ``NL`` vehicles advanced in
lock-step, their
physics in SIMD lanes (:mod:`.lanes`). :mod:`quadlab.simulation` runs a single
simulation as a group of one lane; :func:`run_batch` splits a batch into groups of
``NL`` and runs the groups in parallel over the cores (``prange``). A lane's numbers
do not depend on its neighbours, so member ``k`` of a batch equals its single
simulation bit for bit. A Python controller uses :func:`python_interval` (a one-lane
group) between its control instants. Everything runs as plain Python under
``NUMBA_DISABLE_JIT=1``.

Per member, the loop at every control instant ``t_i = i h``:

1. the reference at ``t_i`` (:func:`reference_at`);
2. the environment (:func:`env_stage`): the external force (force steps plus first-order
   Gauss-Markov turbulence, ``F <- a F + std sqrt(1 - a^2) n``, ``a = exp(-h/tau)``), the
   wind and gust, the payload change (plant mass ``m + dm`` from its time on), and the
   measurement ``x + bias + std * n`` (sensor noise and bias) with the body rates;
3. the controller's command from the measurement (:func:`.control.control_step`), through
   a delay of ``d`` samples (the hover command before the first one arrives);
4. rotor commands (mixer, limits), then ``n_sub`` physics steps with the
   command held, each recorded (``REC``) and/or folded into streaming step
   metrics (``MS``) and checked for NaN, divergence and bounds.

Random numbers come from a xorshift64* generator seeded per member, so a
member's numbers do not depend on which thread runs it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .actuators import rotor_command_at, rotor_command_core
from .aero import ground_effect_gain
from .control import K_EXTENSION, control_step
from .estimator import N_ERR, N_EX, NB, est_control, est_start, imu_lanes
from .faults import fault_state
from .lanes import (
    N_Q,
    N_ROWS,
    NL,
    R_CTH,
    R_F,
    R_P,
    R_Q,
    R_U,
    R_X,
    atan2v,
    physics_step,
    runtime_int,
    sincos,
    work_arrays,
)
from .layout import (
    A_BAT,
    A_NFAULT,
    A_ROTORS,
    A_TAU,
    A_W2MAX,
    A_W2MIN,
    B_BODY_RATE,
    B_COS_TILT,
    B_CRASH,
    B_DIST,
    B_DWELL,
    B_GE_R,
    B_GROUND,
    B_GROUND_H,
    B_POS,
    B_RATE,
    B_SPEED,
    B_TILT,
    C_R,
    C_S,
    C_T,
    C_UA,
    C_UC,
    C_W,
    C_X,
    CP_KIND,
    CRASH,
    DIVERGED,
    E_CLIN,
    E_CQUAD,
    E_DELAY,
    E_GUST_T,
    E_GUST_T0,
    E_GUST_X,
    E_GUST_Y,
    E_GUST_Z,
    E_GYRO,
    E_PAY_DM,
    E_PAY_T,
    E_SENSOR,
    E_TURB_STD,
    E_TURB_TAU,
    E_WX,
    E_WY,
    E_WZ,
    FAR,
    GIMBAL,
    K_PX4,
    K_SE3,
    LOOP_COLS,
    N_EXT,
    N_LOOPS,
    N_MET,
    N_MS,
    N_REF,
    N_STATE,
    N_Z,
    NAN,
    OK,
    OUT,
    P_JR,
    P_M,
    P_MINV,
    P_SIGMA,
    Q_POS,
    Q_QUAT,
    Q_RATES,
    Q_VEL,
    REF_ATT,
    S_MET,
    S_PEAK,
    S_SAT,
    S_STATUS,
    S_TEND,
    S_XF,
    SN_BIAS,
    SN_STD,
    SPIN,
    ST_DPHI,
    ST_DPSI,
    ST_DTHETA,
    ST_PHI,
    ST_PSI,
    ST_THETA,
    ST_Z,
    TILT,
    X_CLIN,
    X_CQUAD,
    X_FX,
    X_GYRO,
    X_WX,
    X_WY,
    X_WZ,
    Control,
    Outputs,
)
from .power import battery_step, rotor_current
from .sensors import EP_TYPE, N_SX

#: spin of motors 1..4 seen from above (+1 counter-clockwise), as quadlab.mixer.SPIN
_SPIN = (-1.0, 1.0, -1.0, 1.0)


# ----------------------------------------------------------------- random numbers
@njit(cache=True, error_model="numpy")
def rng_seed(state, seed):
    """Seed a xorshift64* state (uint64 array of 1) from any int via splitmix64."""
    z = np.uint64(seed) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    if z == np.uint64(0):
        z = np.uint64(0x2545F4914F6CDD1D)
    state[0] = z


@njit(cache=True, error_model="numpy", _nrt=False)
def rng_uniform(state):
    """A uniform number in [0, 1) (53 bits)."""
    x = state[0]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    state[0] = x
    r = x * np.uint64(0x2545F4914F6CDD1D)
    return float(r >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, error_model="numpy", _nrt=False)
def rng_normal(state):
    """A standard normal number (Box-Muller)."""
    u1 = rng_uniform(state)
    u2 = rng_uniform(state)
    if u1 < 1e-300:
        u1 = 1e-300
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


# ----------------------------------------------------------------- integration
@njit(cache=True, error_model="numpy")
def _put_lane(S, ln, x, u, p, fext):
    """Write one vehicle's state, input, parameters and effects into lane ``ln``."""
    for i in range(12):
        S[(R_X + i) * NL + ln] = x[i]
        S[(R_P + i) * NL + ln] = p[i]
    for i in range(4):
        S[(R_U + i) * NL + ln] = u[i]
    for i in range(N_EXT):
        S[(R_F + i) * NL + ln] = fext[i]
    q_from_euler(S, ln)


@njit(cache=True, error_model="numpy")
def q_from_euler(S, ln):
    """The quaternion plant's rows of lane ``ln`` (position, velocity, ``q = qz(psi) qy(theta)
    qx(phi)`` of ``R = Rz Ry Rx``, body rates ``omega = W(eta) eta_dot``) from its Euler
    rows.
    """
    phi, th, psi = (S[(R_X + ST_PHI) * NL + ln], S[(R_X + ST_THETA) * NL + ln],
                    S[(R_X + ST_PSI) * NL + ln])
    dphi, dth, dpsi = (S[(R_X + ST_DPHI) * NL + ln], S[(R_X + ST_DTHETA) * NL + ln],
                       S[(R_X + ST_DPSI) * NL + ln])
    for i in range(3):
        S[(R_Q + i) * NL + ln] = S[(R_X + 2 * i) * NL + ln]
        S[(R_Q + Q_VEL + i) * NL + ln] = S[(R_X + 2 * i + 1) * NL + ln]
    cf, sf = math.cos(0.5 * phi), math.sin(0.5 * phi)
    ct, st = math.cos(0.5 * th), math.sin(0.5 * th)
    cp, sp = math.cos(0.5 * psi), math.sin(0.5 * psi)
    S[(R_Q + Q_QUAT) * NL + ln] = cf * ct * cp + sf * st * sp
    S[(R_Q + Q_QUAT + 1) * NL + ln] = sf * ct * cp - cf * st * sp
    S[(R_Q + Q_QUAT + 2) * NL + ln] = cf * st * cp + sf * ct * sp
    S[(R_Q + Q_QUAT + 3) * NL + ln] = cf * ct * sp - sf * st * cp
    sphi, cphi, sth, cth = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th)
    S[(R_Q + Q_RATES) * NL + ln] = dphi - sth * dpsi
    S[(R_Q + Q_RATES + 1) * NL + ln] = cphi * dth + cth * sphi * dpsi
    S[(R_Q + Q_RATES + 2) * NL + ln] = -sphi * dth + cth * cphi * dpsi


def quaternion_state(x):
    """The quaternion plant's 13 values (position, velocity, ``q``, body rates) of a state in
    the thesis order (Euler angles and rates).
    """
    S = np.zeros(N_ROWS * NL)
    for i in range(12):
        S[(R_X + i) * NL] = x[i]
    q_from_euler(S, 0)
    return np.array([S[(R_Q + i) * NL] for i in range(N_Q)])


@njit(cache=True, error_model="numpy", inline="always")
def _euler_lane(S, E, ln):
    """The Euler rows (12) and the renormalised quaternion (4) of lane ``ln`` of ``S`` into
    rows 0..15 of ``E`` (a separate array, so that the loop over the lanes vectorises).
    """
    q0, q1 = S[(R_Q + Q_QUAT) * NL + ln], S[(R_Q + Q_QUAT + 1) * NL + ln]
    q2, q3 = S[(R_Q + Q_QUAT + 2) * NL + ln], S[(R_Q + Q_QUAT + 3) * NL + ln]
    inv = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    q0, q1, q2, q3 = q0 * inv, q1 * inv, q2 * inv, q3 * inv
    E[12 * NL + ln], E[13 * NL + ln], E[14 * NL + ln], E[15 * NL + ln] = q0, q1, q2, q3
    E[0 * NL + ln], E[2 * NL + ln], E[4 * NL + ln] = (S[R_Q * NL + ln],
                                                      S[(R_Q + Q_POS + 1) * NL + ln],
                                                      S[(R_Q + Q_POS + 2) * NL + ln])
    E[1 * NL + ln], E[3 * NL + ln], E[5 * NL + ln] = (S[(R_Q + Q_VEL) * NL + ln],
                                                      S[(R_Q + Q_VEL + 1) * NL + ln],
                                                      S[(R_Q + Q_VEL + 2) * NL + ln])
    two_pi = 2.0 * math.pi
    # R32 = cos(theta) sin(phi), R33 = cos(theta) cos(phi), R31 = -sin(theta)
    r32 = 2.0 * (q0 * q1 + q2 * q3)
    r33 = 1.0 - 2.0 * (q1 * q1 + q2 * q2)
    sn = 2.0 * (q0 * q2 - q3 * q1)
    phi = atan2v(r32, r33)
    phi -= two_pi * np.floor((phi - S[(R_X + ST_PHI) * NL + ln]) / two_pi + 0.5)
    cth = math.sqrt(r32 * r32 + r33 * r33)
    th = atan2v(sn, cth)
    psi = atan2v(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
    psi -= two_pi * np.floor((psi - S[(R_X + ST_PSI) * NL + ln]) / two_pi + 0.5)
    E[6 * NL + ln], E[8 * NL + ln], E[10 * NL + ln] = phi, th, psi
    w0, w1, w2 = (S[(R_Q + Q_RATES) * NL + ln], S[(R_Q + Q_RATES + 1) * NL + ln],
                  S[(R_Q + Q_RATES + 2) * NL + ln])
    # sin and cos of phi from R; within 1e-12 rad of +-90 deg, where phi is undefined, 0 and 1
    # (a sincos here would stop the loop's vectorisation)
    ok = cth > 1e-12
    sphi = r32 / cth if ok else 0.0
    cphi = r33 / cth if ok else 1.0
    a = (sphi * w1 + cphi * w2) / (cth if ok else 1e-12)
    E[7 * NL + ln] = w0 + a * sn
    E[9 * NL + ln] = cphi * w1 - sphi * w2
    E[11 * NL + ln] = a


@njit(cache=True, error_model="numpy", inline="always")
def euler_lanes(S, E, L):
    """After a step of the quaternion plant: renormalise the quaternions of lanes
    ``0..L-1`` and derive their Euler rows (thesis order): position and velocity as they
    are, Z-Y-X angles with ``phi`` and ``psi`` unwrapped from their previous values
    (continuous, like the Euler-angle plants'), ``theta`` in [-pi/2, pi/2], and ``eta_dot =
    W(eta)^-1 omega`` (singular at theta = +-90 deg: ``cos theta`` is floored at 1e-12
    there, so the Euler rates are huge but finite; the plant itself is regular). ``E`` is a
    work array of 16 rows. Without calls (:func:`.lanes.atan2v`, the sines and
    cosines from ``R``'s third row): one vectorised loop, then row copies.
    """
    for ln in range(L):
        _euler_lane(S, E, ln)
    for i in range(12):
        for ln in range(L):
            S[(R_X + i) * NL + ln] = E[i * NL + ln]
    for i in range(4):
        for ln in range(L):
            S[(R_Q + Q_QUAT + i) * NL + ln] = E[(12 + i) * NL + ln]


@njit(cache=True, error_model="numpy")
def euler_from_q(S, ln):
    """:func:`euler_lanes` for lane ``ln`` alone (the same arithmetic)."""
    E = np.zeros(16 * NL)
    _euler_lane(S, E, ln)
    for i in range(12):
        S[(R_X + i) * NL + ln] = E[i * NL + ln]
    for i in range(4):
        S[(R_Q + Q_QUAT + i) * NL + ln] = E[(12 + i) * NL + ln]


@njit(cache=True, error_model="numpy", inline="always")
def _check_q(S, ln, bounds):
    """:func:`_check` for the quaternion plant: NaN or infinity in its rows, |position|,
    |velocity|, and the body rates (not the Euler rates, singular at +-90 deg) against
    ``max_rate``.
    """
    total = 0.0
    for i in range(N_Q):
        total += S[(R_Q + i) * NL + ln]
    if not math.isfinite(total):
        return NAN
    for i in range(3):
        if abs(S[(R_Q + i) * NL + ln]) > bounds[B_POS]:
            return OUT
    for i in range(3):
        if abs(S[(R_Q + Q_VEL + i) * NL + ln]) > bounds[B_SPEED]:
            return DIVERGED
    for i in range(3):
        if abs(S[(R_Q + Q_RATES + i) * NL + ln]) > bounds[B_RATE]:
            return DIVERGED
    return OK


@njit(cache=True, error_model="numpy")
def integrate_step(x, u, p, dt, method, model, fext):
    """Advance ``x`` in place by one step ``dt`` with ``u`` and the effects ``fext`` held.

    ``method``: 0 explicit Euler, 1 RK2 (explicit midpoint), 2 RK4; ``model`` 0
    Euler-Lagrange, 1 Newton-Euler, 2 the quaternion plant (from and back to Euler angles:
    one step); ``p`` the 12 parameters of
    :func:`quadlab.model.vehicle_params`; ``fext`` (length ``N_EXT``) the force, wind
    and drag, and rotor gyroscopic torque. The step of a one-lane group
    (:func:`.lanes.physics_step`), the arithmetic every simulation uses.
    Returns ``|cos(theta)|`` at the start of the step.
    """
    S = np.zeros(N_ROWS * NL)
    _put_lane(S, 0, x, u, p, fext)
    Y, K1, K2, K3, K4 = work_arrays()
    physics_step(S, Y, K1, K2, K3, K4, runtime_int(1), dt, method, model)
    if model == 2:
        euler_from_q(S, 0)
    for i in range(12):
        x[i] = S[(R_X + i) * NL]
    return S[R_CTH * NL]


@njit(cache=True, error_model="numpy", inline="always")
def _check(x, o, st, bounds):
    """The status of the state ``x[o + i st]`` (i = 0..11): NaN, out of bounds or OK."""
    total = 0.0
    for i in range(12):
        total += x[o + i * st]
    if not math.isfinite(total):  # a NaN or an infinity anywhere makes the sum non-finite
        return NAN
    for i in (0, 2, 4):
        if abs(x[o + i * st]) > bounds[B_POS]:
            return OUT
    for i in (1, 3, 5):
        if abs(x[o + i * st]) > bounds[B_SPEED]:
            return DIVERGED
    for i in (7, 9, 11):
        if abs(x[o + i * st]) > bounds[B_RATE]:
            return DIVERGED
    return OK


@njit(cache=True, error_model="numpy", inline="always")
def ground_contact(S, ln, bounds):
    """The ground of lane ``ln`` after a physics step: OK in the air; an impact faster than
    the crash speed gives CRASH (the state is left as it hit); otherwise the contact holds
    the vehicle: height on the ground, velocity and Euler rates zero (rigid, inelastic,
    without sliding). Heights are along the world up axis (``sigma z``).
    """
    sigma = S[(R_P + P_SIGMA) * NL + ln]
    if sigma * S[4 * NL + ln] >= bounds[B_GROUND_H]:
        return OK
    v2 = 0.0
    for i in (1, 3, 5):
        v2 += S[(R_X + i) * NL + ln] * S[(R_X + i) * NL + ln]
    if v2 > bounds[B_CRASH] * bounds[B_CRASH]:
        return CRASH
    S[(R_X + ST_Z) * NL + ln] = sigma * bounds[B_GROUND_H]
    for i in (1, 3, 5, 7, 9, 11):
        S[(R_X + i) * NL + ln] = 0.0
    # the quaternion plant's rows alike (unused by the Euler-angle plants)
    S[(R_Q + Q_POS + 2) * NL + ln] = sigma * bounds[B_GROUND_H]
    for i in (3, 4, 5, 10, 11, 12):
        S[(R_Q + i) * NL + ln] = 0.0
    return OK


@njit(cache=True, error_model="numpy", _nrt=False)
def _distance_check(S, ln, bounds, ref6):
    """FAR if lane ``ln`` is farther than ``max_distance`` from its reference position."""
    d2 = 0.0
    for a in range(3):
        d = S[(R_X + 2 * a) * NL + ln] - ref6[ln, a]
        d2 += d * d
    if d2 > bounds[B_DIST] * bounds[B_DIST]:
        return FAR
    return OK


@njit(cache=True, error_model="numpy", _nrt=False)
def flight_check(S, ln, bounds, ref6, tilted, h, model):
    """Loss of control and distance from the reference of lane ``ln``, once per control
    period ``h``: the tilt (angle between the body and world vertical axes, ``cos = cos phi
    cos theta``) beyond its limit for longer than the dwell time (``tilted[ln]`` counts the
    time), the body angular rate ``|omega|`` beyond its limit, or the position further than
    its limit from the reference position ``ref6[ln, 0:3]``.

    ``|omega|^2 = phid^2 + thetad^2 + psid^2 - 2 sin(theta) phid psid`` (``omega = W
    eta_dot``, docs/conventions.md) and the tilt is at most ``|phi| + |theta|``: the sines
    and cosines are computed only when these bounds cannot decide (the usual flight needs
    none; the decisions are those of the exact tests). The quaternion plant (``model``
    2) gives them directly: ``cos tilt = R33 = 1 - 2 (q1^2 + q2^2)`` and its body rates.
    """
    if model == 2:
        return _flight_check_q(S, ln, bounds, ref6, tilted, h)
    phi, theta = S[(R_X + ST_PHI) * NL + ln], S[(R_X + ST_THETA) * NL + ln]
    dphi, dth, dpsi = (S[(R_X + ST_DPHI) * NL + ln], S[(R_X + ST_DTHETA) * NL + ln],
                       S[(R_X + ST_DPSI) * NL + ln])
    if abs(phi) + abs(theta) <= bounds[B_TILT]:
        tilted[ln] = 0.0
    else:
        _, cphi = sincos(phi)
        _, cth = sincos(theta)
        if cphi * cth < bounds[B_COS_TILT]:
            tilted[ln] += h
            if tilted[ln] > bounds[B_DWELL] + 1e-9:
                return TILT
        else:
            tilted[ln] = 0.0
    lim2 = bounds[B_BODY_RATE] * bounds[B_BODY_RATE]
    r2 = dphi * dphi + dth * dth + dpsi * dpsi
    cross = 2.0 * dphi * dpsi
    if r2 + abs(cross) > lim2:
        sth, _ = sincos(theta)
        if r2 - sth * cross > lim2:
            return SPIN
    return _distance_check(S, ln, bounds, ref6)


@njit(cache=True, error_model="numpy", _nrt=False)
def _flight_check_q(S, ln, bounds, ref6, tilted, h):
    q1, q2 = S[(R_Q + Q_QUAT + 1) * NL + ln], S[(R_Q + Q_QUAT + 2) * NL + ln]
    if 1.0 - 2.0 * (q1 * q1 + q2 * q2) < bounds[B_COS_TILT]:
        tilted[ln] += h
        if tilted[ln] > bounds[B_DWELL] + 1e-9:
            return TILT
    else:
        tilted[ln] = 0.0
    r2 = 0.0
    for i in range(3):
        r2 += S[(R_Q + Q_RATES + i) * NL + ln] * S[(R_Q + Q_RATES + i) * NL + ln]
    if r2 > bounds[B_BODY_RATE] * bounds[B_BODY_RATE]:
        return SPIN
    return _distance_check(S, ln, bounds, ref6)


# ----------------------------------------------------------------- streaming metrics
# state layout per loop
(_A, _K0, _REF, _INI, _DEL, _PE, _PE2, _PTE, _IAE, _ISE, _ITAE, _PS, _PTAU, _T10, _T50, _T90,
 _MAXS, _TMAX, _LOTAU, _LODEV, _AFTAU, _AFDEV, _LASTOUT, _LASTE,
 _LOTAU5, _LODEV5, _AFTAU5, _AFDEV5, _LASTOUT5, _IDEL) = range(30)


@njit(cache=True, error_model="numpy")
def metrics_init(MS, r0, k0, ref):
    """Prepare the streaming metrics of 6 loops in rows ``r0..r0+5`` of ``MS``: start
    indices ``k0`` (-1: not measured), references ``ref``.
    """
    for c in range(6):
        r = r0 + c
        for j in range(N_MS):
            MS[r, j] = 0.0
        MS[r, _A] = 1.0 if k0[c] >= 0 else 0.0
        MS[r, _K0] = k0[c]
        MS[r, _REF] = ref[c]
        MS[r, _T10] = np.nan
        MS[r, _T50] = np.nan
        MS[r, _T90] = np.nan
        MS[r, _MAXS] = -np.inf
        MS[r, _LOTAU] = np.nan
        MS[r, _AFTAU] = np.nan
        MS[r, _LOTAU5] = np.nan
        MS[r, _AFTAU5] = np.nan


@njit(cache=True, error_model="numpy", inline="always")
def _crossing(t_cross, s, s0, tau, tau0, level):
    """The first time the normalised response reaches ``level`` (interpolated between
    samples), once it has; NaN before.
    """
    if math.isnan(t_cross) and s >= level:
        if tau == 0.0:
            return 0.0
        frac = (level - s0) / (s - s0) if s != s0 else 1.0
        return tau0 + frac * (tau - tau0)
    return t_cross


@njit(cache=True, error_model="numpy", inline="always")
def _band(dev, tau, band, out, t_out, dev_out, t_after, dev_after):
    """Track the last sample outside ``band`` (deviation ``dev`` at ``tau``) and the one
    after it; ``out`` is 1.0 while the latest sample is outside.
    """
    if out == 1.0:
        t_after, dev_after = tau, dev
    out = 0.0
    if dev > band:
        t_out, dev_out, out = tau, dev, 1.0
    return out, t_out, dev_out, t_after, dev_after


@njit(cache=True, error_model="numpy", _nrt=False)
def metrics_update(MS, r0, k_first, n, dt, YB, ln):
    """Fold samples ``k_first .. k_first + n - 1`` (time ``k dt``) into the streaming metrics
    (rows ``r0..r0+5`` of ``MS``); the output of loop ``c`` at sample ``k_first + j`` is
    ``YB[ln, j, c]``.

    The same definitions as :func:`quadlab.metrics.step_metrics` on the samples from
    ``k0`` on (trapezoidal integrals, interpolated crossings, last exit from the band).
    A block of samples at a time, with the state of a loop in local variables.
    """
    for c in range(6):
        r = r0 + c
        if MS[r, _A] == 0.0:
            continue
        k0 = int(MS[r, _K0])
        ref = MS[r, _REF]
        ini, dlt, idel = MS[r, _INI], MS[r, _DEL], MS[r, _IDEL]
        pe, pe2, pte = MS[r, _PE], MS[r, _PE2], MS[r, _PTE]
        iae, ise, itae = MS[r, _IAE], MS[r, _ISE], MS[r, _ITAE]
        ps, ptau = MS[r, _PS], MS[r, _PTAU]
        t10, t50, t90 = MS[r, _T10], MS[r, _T50], MS[r, _T90]
        maxs, tmax = MS[r, _MAXS], MS[r, _TMAX]
        lotau, lodev, aftau, afdev, lastout = (MS[r, _LOTAU], MS[r, _LODEV], MS[r, _AFTAU],
                                               MS[r, _AFDEV], MS[r, _LASTOUT])
        lotau5, lodev5, aftau5, afdev5, lastout5 = (MS[r, _LOTAU5], MS[r, _LODEV5],
                                                    MS[r, _AFTAU5], MS[r, _AFDEV5],
                                                    MS[r, _LASTOUT5])
        laste = MS[r, _LASTE]
        for j in range(n):
            k = k_first + j
            if k < k0:
                continue
            y = YB[ln, j, c]
            tau = k * dt - k0 * dt
            if k == k0:
                ini = y
                dlt = ref - y
                idel = 1.0 / (ref - y) if ref != y else 0.0
            e = ref - y
            ae = abs(e)
            if k > k0:
                h = tau - ptau
                iae += 0.5 * h * (pe + ae)
                ise += 0.5 * h * (pe2 + e * e)
                itae += 0.5 * h * (pte + tau * ae)
            pe = ae
            pe2 = e * e
            pte = tau * ae
            laste = e
            if dlt != 0.0:
                s = (y - ini) * idel
                t10 = _crossing(t10, s, ps, tau, ptau, 0.1)
                t50 = _crossing(t50, s, ps, tau, ptau, 0.5)
                t90 = _crossing(t90, s, ps, tau, ptau, 0.9)
                if s > maxs:
                    maxs = s
                    tmax = tau
                dev = abs(s - 1.0)
                # settling: the last exit from the 2 % and 5 % bands, and the sample after it
                lastout, lotau, lodev, aftau, afdev = _band(dev, tau, 0.02, lastout, lotau,
                                                            lodev, aftau, afdev)
                lastout5, lotau5, lodev5, aftau5, afdev5 = _band(dev, tau, 0.05, lastout5,
                                                                 lotau5, lodev5, aftau5, afdev5)
                ps = s
            ptau = tau
        MS[r, _INI], MS[r, _DEL], MS[r, _IDEL] = ini, dlt, idel
        MS[r, _PE], MS[r, _PE2], MS[r, _PTE] = pe, pe2, pte
        MS[r, _IAE], MS[r, _ISE], MS[r, _ITAE] = iae, ise, itae
        MS[r, _PS], MS[r, _PTAU] = ps, ptau
        MS[r, _T10], MS[r, _T50], MS[r, _T90] = t10, t50, t90
        MS[r, _MAXS], MS[r, _TMAX] = maxs, tmax
        MS[r, _LOTAU], MS[r, _LODEV], MS[r, _AFTAU], MS[r, _AFDEV] = lotau, lodev, aftau, afdev
        MS[r, _LASTOUT] = lastout
        MS[r, _LOTAU5], MS[r, _LODEV5], MS[r, _AFTAU5] = lotau5, lodev5, aftau5
        MS[r, _AFDEV5], MS[r, _LASTOUT5] = afdev5, lastout5
        MS[r, _LASTE] = laste


@njit(cache=True, error_model="numpy", inline="always")
def _settling(still_out, t_last_out, dev_last_out, t_after, dev_after, band):
    """Settling time into ``band``: NaN while outside at the end, 0 if never outside, else
    the band crossing interpolated between the last sample outside and the one after.
    """
    if still_out == 1.0:
        return np.nan
    if math.isnan(t_last_out):
        return 0.0
    frac = (dev_last_out - band) / (dev_last_out - dev_after) if dev_last_out != dev_after else 1.0
    return t_last_out + frac * (t_after - t_last_out)


@njit(cache=True, error_model="numpy")
def metrics_final(MS, c, out):
    """The 10 metrics of loop ``c`` into ``out`` (NaN where undefined)."""
    nan = np.nan
    if MS[c, _A] == 0.0:
        for j in range(N_MET):
            out[j] = nan
        return
    out[7] = MS[c, _IAE]
    out[8] = MS[c, _ISE]
    out[9] = MS[c, _ITAE]
    out[6] = MS[c, _LASTE]
    if MS[c, _DEL] == 0.0 or MS[c, _LASTOUT5] == 1.0:
        # no step, or not a step response (it ends outside the 5 % band: no final value),
        # as quadlab.metrics.step_metrics
        for j in range(6):
            out[j] = nan
        return
    t10, t90 = MS[c, _T10], MS[c, _T90]
    out[0] = t90 - t10 if not (math.isnan(t10) or math.isnan(t90)) else nan
    out[1] = max(0.0, MS[c, _MAXS] - 1.0) * 100.0
    out[2] = _settling(MS[c, _LASTOUT], MS[c, _LOTAU], MS[c, _LODEV], MS[c, _AFTAU],
                       MS[c, _AFDEV], 0.02)
    out[3] = _settling(MS[c, _LASTOUT5], MS[c, _LOTAU5], MS[c, _LODEV5], MS[c, _AFTAU5],
                       MS[c, _AFDEV5], 0.05)
    out[4] = MS[c, _T50]
    out[5] = MS[c, _TMAX]


# ----------------------------------------------------------------- the member loop
# Inside a group, per-lane data sit in the group's own arrays, indexed [lane, ...]: a view of
# a row (A[b]) costs an atomic reference-count update, which threads sharing an input array
# contend for, so the hot loops index without views.
@njit(cache=True, error_model="numpy", inline="always")
def _record(RECS, b, k, dt, S, ln, u_cmd, w_state, w_cmd, rotors, sat, ref6):
    """Row ``k`` of ``RECS[b]`` from lane ``ln`` (state and input applied from ``S``;
    command, rotor speeds (the motors' with ``rotors``, else the commanded), saturation
    flags and references from row ``ln`` of the others).
    """
    RECS[b, k, C_T] = k * dt
    for i in range(12):
        RECS[b, k, C_X + i] = S[(R_X + i) * NL + ln]
    for i in range(4):
        RECS[b, k, C_UA + i] = S[(R_U + i) * NL + ln]
        RECS[b, k, C_UC + i] = u_cmd[ln, i]
        RECS[b, k, C_W + i] = w_state[ln, i] if rotors else w_cmd[ln, i]
        RECS[b, k, C_S + i] = sat[ln, i]
    for i in range(6):
        RECS[b, k, C_R + i] = ref6[ln, i]


@njit(cache=True, error_model="numpy", inline="always")
def _apply(S, ln, rotors, mm, w_state, u_cmd):
    """The input the model sees, into lane ``ln``: ``M w^2`` of the rotors, or the command."""
    for i in range(4):
        if rotors:
            acc = 0.0
            for r in range(4):
                acc += mm[ln, i, r] * w_state[ln, r] * w_state[ln, r]
            S[(R_U + i) * NL + ln] = acc
        else:
            S[(R_U + i) * NL + ln] = u_cmd[ln, i]


# rows of a group's per-lane flags (group_work's LW): a rotor saturated in the interval, the
# motor decay over a step, rotors on, motor lag (1.0 / 0.0)
_W_SAT, _W_DECAY, _W_ROTORS, _W_LAG = range(4)
# then: rotor faults (1.0 / 0.0), the rotors' effectiveness (4), stuck flags (4) and the
# start of the fault in force (4, scratch) at the current step (.faults.fault_state)
_W_FAULT = 4
_W_EFF = 5
_W_STUCK = _W_EFF + 4
_W_START = _W_STUCK + 4
_N_W = _W_START + 4


@njit(cache=True, error_model="numpy", inline="always")
def _apply_faulted(S, ln, mm, w_state, LW):
    """The input of a lane with rotor faults, into lane ``ln``: ``M diag(e) w^2`` with the
    rotors' effectiveness ``e`` (rows ``_W_EFF`` of ``LW``): thrust and drag torque alike.
    """
    for i in range(4):
        acc = 0.0
        for r in range(4):
            acc += mm[ln, i, r] * LW[_W_EFF + r, ln] * w_state[ln, r] * w_state[ln, r]
        S[(R_U + i) * NL + ln] = acc


@njit(cache=True, error_model="numpy")
def group_work(n_sub, metrics):
    """Work arrays of a group, allocated once per run: the Runge-Kutta stages
    (:func:`.lanes.work_arrays`), the loops' outputs over an interval (for the
    metrics), per-lane flags (saturated, motor decay, rotors, lag), a lane mask and the
    quaternion plant's Euler work rows.
    """
    Y, K1, K2, K3, K4 = work_arrays()
    return (Y, K1, K2, K3, K4, np.zeros((NL, n_sub if metrics else 0, 6)), np.zeros((_N_W, NL)),
            np.zeros(NL, dtype=np.bool_), np.zeros(16 * NL))


@njit(cache=True, error_model="numpy")
def _stop(S, ln, st, k, alive, status, kend, XF):
    """Stop lane ``ln`` with status ``st`` after step ``k``: keep its state, idle it."""
    alive[ln] = False
    status[ln] = st
    kend[ln] = k
    for i in range(12):
        XF[ln, i] = S[(R_X + i) * NL + ln]
        S[(R_X + i) * NL + ln] = 0.0  # an idle lane from now on
    for i in range(4):
        S[(R_U + i) * NL + ln] = 0.0
    for i in range(N_Q):
        S[(R_Q + i) * NL + ln] = 1.0 if i == 6 else 0.0  # the quaternion rows at rest, level


@njit(cache=True, error_model="numpy", _nrt=False)
def group_interval(S, L, n_phys, alive, status, kend, XF, dt, n_sub, method, model, act, mm,
                   w_cmd, w_state, u_cmd, ref6, sat, k0, RECS, b0, record, rec_every, MS,
                   stats, tilted, bounds, Y, K1, K2, K3, K4, YB, LW, was_alive, EW, EG=None):
    """Integrate ``n_sub`` physics steps from step index ``k0`` for the live lanes of a group.

    Lanes ``0..L-1`` are members ``b0..b0+L-1`` (``RECS`` is indexed by member, the
    other arrays by lane: ``act`` actuator options, ``mm`` mixers); the physics runs on
    ``n_phys >= L`` lanes (the vector width; the extra lanes are idle). Before each
    step, every ``rec_every``-th sample is recorded in ``RECS[b]`` (if ``record``) and
    folded into the streaming metrics (rows ``6 ln .. 6 ln + 5`` of ``MS``, if it has
    rows); ``stats[ln]`` counts steps with a saturated rotor. After each step the ground
    (:func:`ground_contact`, if ``bounds`` has one) and the limits (:func:`_check`) are
    applied; after the interval, loss of control and the distance from the reference
    (:func:`flight_check`, ``tilted[ln]`` the time spent beyond the tilt limit). The rotor
    layer's effects act at every physics step: rotor faults (``act``'s fault slots,
    :mod:`.faults`: ``U = M diag(e) w^2``, stuck rotors keep their speed), the ground effect
    (``bounds[B_GE_R]``, :mod:`.aero`) and the battery (``act``'s battery slots, updated in
    place, :mod:`.power`: it ends the lane as BATTERY*). A lane
    that fails stops: ``alive[ln]`` false, ``status[ln]``, its last step index
    ``kend[ln]`` and its state ``XF[ln]``. Returns the number of live lanes. The last
    nine arguments are the :func:`group_work` arrays. Compiled without reference counting
    (``_nrt=False``: it allocates nothing): a one-lane run took 1.5x as long with it.
    ``EG``: the estimator work arrays of the group (:mod:`.estimator`), whose IMUs sample
    after the physics steps (None: no sensors, pruned at compile time).
    """
    do_metrics = MS.shape[0] > 0
    ground = bounds[B_GROUND] != 0.0
    ge_radius = bounds[B_GE_R]  # > 0: the ground effect on the thrust at every step
    for ln in range(L):
        was_alive[ln] = alive[ln]
        LW[_W_SAT, ln] = 0.0
        if not alive[ln]:
            continue
        LW[_W_ROTORS, ln] = 1.0 if act[ln, A_ROTORS] == 1.0 else 0.0
        LW[_W_LAG, ln] = 1.0 if (act[ln, A_ROTORS] == 1.0 and act[ln, A_TAU] > 0.0) else 0.0
        LW[_W_FAULT, ln] = 1.0 if act[ln, A_NFAULT] > 0.0 else 0.0
        if LW[_W_FAULT, ln] == 1.0:  # rotor faults: the rotors' state at the interval's start
            fault_state(act, ln, k0 * dt, LW, _W_EFF, _W_STUCK, _W_START)
        if LW[_W_LAG, ln] == 1.0:  # first-order motor lag over one step
            LW[_W_DECAY, ln] = math.exp(-dt / act[ln, A_TAU])
        elif LW[_W_ROTORS, ln] == 1.0:  # ideal motors follow their command at once
            for i in range(4):
                if LW[_W_FAULT, ln] == 0.0 or LW[_W_STUCK + i, ln] == 0.0:  # stuck: kept
                    w_state[ln, i] = w_cmd[ln, i]
        for i in range(4):
            if sat[ln, i] != 0:
                LW[_W_SAT, ln] = 1.0
        _apply(S, ln, LW[_W_ROTORS, ln] == 1.0, mm, w_state, u_cmd)
    n_alive = L
    for j in range(n_sub):
        k = k0 + j
        for ln in range(L):
            if not alive[ln]:
                continue
            if LW[_W_FAULT, ln] == 1.0:  # the faults at this step, exactly
                fault_state(act, ln, k * dt, LW, _W_EFF, _W_STUCK, _W_START)
                _apply_faulted(S, ln, mm, w_state, LW)
            elif LW[_W_LAG, ln] == 1.0:
                _apply(S, ln, True, mm, w_state, u_cmd)
            elif ge_radius > 0.0:
                _apply(S, ln, LW[_W_ROTORS, ln] == 1.0, mm, w_state, u_cmd)
            if ge_radius > 0.0:  # thrust (U1) and its differences (U2, U3); drag (U4) not
                sigma = S[(R_P + P_SIGMA) * NL + ln]
                gain = ground_effect_gain(sigma * S[(R_X + ST_Z) * NL + ln]
                                          - bounds[B_GROUND_H], ge_radius)
                for i in range(3):
                    S[(R_U + i) * NL + ln] *= gain
            jr_sigma = S[(R_P + P_JR) * NL + ln] * S[(R_P + P_SIGMA) * NL + ln]
            if jr_sigma != 0.0:
                omega_r = 0.0
                for r in range(4):
                    w_r = w_state[ln, r] if LW[_W_ROTORS, ln] == 1.0 else w_cmd[ln, r]
                    omega_r += _SPIN[r] * w_r
                S[(R_F + X_GYRO) * NL + ln] = jr_sigma * omega_r
            if record and (rec_every == 1 or k % rec_every == 0):  # (no division per step)
                row = k if rec_every == 1 else k // rec_every
                _record(RECS, b0 + ln, row, dt * rec_every, S, ln, u_cmd,
                        w_state, w_cmd, LW[_W_ROTORS, ln] == 1.0, sat, ref6)
            if do_metrics:
                for c in range(6):
                    YB[ln, j, c] = S[LOOP_COLS[c][0] * NL + ln]
            stats[ln] += LW[_W_SAT, ln]
        physics_step(S, Y, K1, K2, K3, K4, n_phys, dt, method, model)
        if model == 2:
            euler_lanes(S, EW, L)
        n_alive = 0
        for ln in range(L):
            if not alive[ln]:
                continue
            bat = OK
            if act[ln, A_BAT] == 1.0:  # the battery over the step, at the speeds it flew
                bat = battery_step(act, ln, rotor_current(act, ln, w_state), dt)
            if LW[_W_LAG, ln] == 1.0:
                decay = LW[_W_DECAY, ln]
                if LW[_W_FAULT, ln] == 0.0:
                    for i in range(4):
                        w_state[ln, i] = w_cmd[ln, i] + (w_state[ln, i] - w_cmd[ln, i]) * decay
                else:  # a stuck rotor keeps its speed
                    for i in range(4):
                        if LW[_W_STUCK + i, ln] == 0.0:
                            w_state[ln, i] = (w_cmd[ln, i]
                                              + (w_state[ln, i] - w_cmd[ln, i]) * decay)
            if model == 2:
                st = _check_q(S, ln, bounds)
            else:
                st = GIMBAL if S[R_CTH * NL + ln] < 1e-3 else _check(S, ln, NL, bounds)
            if st == OK and ground:
                st = ground_contact(S, ln, bounds)
            if st == OK:
                st = bat
            if st != OK:
                _stop(S, ln, st, k, alive, status, kend, XF)
            else:
                n_alive += 1
        if EG is not None:
            imu_lanes(S, L, alive, k + 1, EG)
        if n_alive == 0:
            break
    if n_alive > 0:
        for ln in range(L):
            if alive[ln]:
                st = flight_check(S, ln, bounds, ref6, tilted, n_sub * dt, model)
                if st != OK:
                    _stop(S, ln, st, k0 + n_sub - 1, alive, status, kend, XF)
                    n_alive -= 1
    if do_metrics:
        for ln in range(L):
            if was_alive[ln]:
                n = n_sub if alive[ln] else kend[ln] - k0 + 1
                metrics_update(MS, 6 * ln, k0, n, dt, YB, ln)
    return n_alive


@njit(cache=True, error_model="numpy", _nrt=False)
def eval_ref_at(t, ref0, ref_t, ref_v, ref_n, b, out):
    """The piecewise-constant references of member ``b`` at time ``t`` (a step at ``t_s``
    holds from the first instant ``t >= t_s - 1e-9``); the arrays have a member axis.
    """
    tt = t + 1e-9
    for c in range(6):
        # binary search for the last step time <= t (times are sorted; equal times: last wins)
        lo = 0
        hi = ref_n[b, c]
        while lo < hi:
            mid = (lo + hi) // 2
            if ref_t[b, c, mid] <= tt:
                lo = mid + 1
            else:
                hi = mid
        out[c] = ref_v[b, c, lo - 1] if lo > 0 else ref0[b, c]


@njit(cache=True, error_model="numpy")
def eval_ref(t, ref0, ref_t, ref_v, ref_n, out):
    """The piecewise-constant references of one schedule at time ``t`` (see eval_ref_at)."""
    eval_ref_at(t, ref0.reshape((1, 6)), ref_t.reshape((1,) + ref_t.shape),
                ref_v.reshape((1,) + ref_v.shape), ref_n.reshape((1, 6)), 0, out)


@njit(cache=True, error_model="numpy")
def eval_refs(n_ctrl, h, ref0, ref_t, ref_v, ref_n, out):
    """References at every control instant ``i h`` into ``out`` (n_ctrl x 6)."""
    for i in range(n_ctrl):
        eval_ref(i * h, ref0, ref_t, ref_v, ref_n, out[i])


@njit(cache=True, error_model="numpy", _nrt=False)
def force_at_lane(t, FORCE_STEPS, ln, out):
    """Force steps of lane ``ln``: ``FORCE_STEPS[ln]`` rows [t, Fx, Fy, Fz]; the last row with
    time <= t holds.
    """
    out[0] = 0.0
    out[1] = 0.0
    out[2] = 0.0
    for j in range(FORCE_STEPS.shape[1]):
        if t + 1e-9 >= FORCE_STEPS[ln, j, 0]:
            out[0] = FORCE_STEPS[ln, j, 1]
            out[1] = FORCE_STEPS[ln, j, 2]
            out[2] = FORCE_STEPS[ln, j, 3]


@njit(cache=True, error_model="numpy")
def force_at(t, gust, out):
    """Force steps: ``gust`` rows [t, Fx, Fy, Fz]; the last row with time <= t holds."""
    force_at_lane(t, gust.reshape((1,) + gust.shape), 0, out)


@njit(cache=True, error_model="numpy")
def lane_start(S, ln, x0, p, env):
    """Put a member at its initial state in lane ``ln``: state, parameters (the rotors'
    gyroscopic torque off unless ``env`` asks for it), drag coefficients.
    """
    nofext = np.zeros(N_EXT)
    _put_lane(S, ln, x0, np.zeros(4), p, nofext)
    S[(R_F + X_CLIN) * NL + ln] = env[E_CLIN]
    S[(R_F + X_CQUAD) * NL + ln] = env[E_CQUAD]
    if env[E_GYRO] == 0.0:
        S[(R_P + P_JR) * NL + ln] = 0.0


@njit(cache=True, error_model="numpy")
def env_start(ENV, ln, h, seed, rng, turb):
    """Seed lane ``ln``'s generator and set its turbulence filter ``turb[ln] = [a, b, Fx,
    Fy, Fz]`` (``F <- a F + b n``, ``a = exp(-h / tau)``, ``b = std sqrt(1 - a^2)``).
    """
    rng_seed(rng[ln:ln + 1], seed)
    tau = ENV[ln, E_TURB_TAU]
    a = math.exp(-h / tau) if tau > 0.0 else 0.0
    turb[ln, 0] = a
    turb[ln, 1] = ENV[ln, E_TURB_STD] * math.sqrt(1.0 - a * a)
    turb[ln, 2] = 0.0
    turb[ln, 3] = 0.0
    turb[ln, 4] = 0.0


@njit(cache=True, error_model="numpy", _nrt=False)
def env_stage(S, ln, t, P, ENV, STEPS, SENSOR, rng, turb, model, want_om, fsteps, xm, om):
    """The environment of lane ``ln`` at the control instant ``t``, for the compiled and the
    Python-controller paths alike.

    1. the external force: force steps plus first-order Gauss-Markov turbulence;
    2. the wind plus a 1-cosine gust;
    3. the payload change (plant mass ``m + dm`` from its time on);
    4. the measurement ``xm = x + bias + std * n`` and the body rates ``om`` (the
       quaternion plant's, or ``W(eta) eta_dot`` of the measurement), with the bias and
       noise of the rate channels when ``want_om`` (the controller reads them).

    The random numbers come from lane ``ln``'s xorshift64* generator: 3 for the
    turbulence (when on), then 12 for the sensors and 3 for the rates (when on).
    """
    force_at_lane(t, STEPS, ln, fsteps)
    if ENV[ln, E_TURB_STD] > 0.0:
        for a in range(3):
            turb[ln, 2 + a] = turb[ln, 0] * turb[ln, 2 + a] + turb[ln, 1] * rng_normal(
                rng[ln:ln + 1])
    for a in range(3):
        S[(R_F + X_FX + a) * NL + ln] = fsteps[a] + turb[ln, 2 + a]
    g = 0.0
    t0g, tg = ENV[ln, E_GUST_T0], ENV[ln, E_GUST_T]
    if tg > 0.0 and t0g <= t <= t0g + tg:
        g = 0.5 * (1.0 - math.cos(2.0 * math.pi * (t - t0g) / tg))
    S[(R_F + X_WX) * NL + ln] = ENV[ln, E_WX] + g * ENV[ln, E_GUST_X]
    S[(R_F + X_WY) * NL + ln] = ENV[ln, E_WY] + g * ENV[ln, E_GUST_Y]
    S[(R_F + X_WZ) * NL + ln] = ENV[ln, E_WZ] + g * ENV[ln, E_GUST_Z]
    if ENV[ln, E_PAY_DM] != 0.0 and t + 1e-9 >= ENV[ln, E_PAY_T]:
        S[(R_P + P_M) * NL + ln] = P[ln, P_M] + ENV[ln, E_PAY_DM]
        S[(R_P + P_MINV) * NL + ln] = 1.0 / S[(R_P + P_M) * NL + ln]
    sensing = ENV[ln, E_SENSOR] != 0.0
    if sensing:
        for j in range(N_STATE):
            xm[j] = (S[(R_X + j) * NL + ln] + SENSOR[ln, SN_BIAS, j]
                     + SENSOR[ln, SN_STD, j] * rng_normal(rng[ln:ln + 1]))
    else:
        for j in range(N_STATE):
            xm[j] = S[(R_X + j) * NL + ln]
    if model == 2:
        for j in range(3):
            om[j] = S[(R_Q + Q_RATES + j) * NL + ln]
        if want_om:
            for j in range(3):
                c = (ST_DPHI, ST_DTHETA, ST_DPSI)[j]
                om[j] += SENSOR[ln, SN_BIAS, c]
                if sensing:
                    om[j] += SENSOR[ln, SN_STD, c] * rng_normal(rng[ln:ln + 1])
    else:  # W(eta) eta_dot of the measurement
        sp, cp = math.sin(xm[ST_PHI]), math.cos(xm[ST_PHI])
        st, ct = math.sin(xm[ST_THETA]), math.cos(xm[ST_THETA])
        om[0] = xm[ST_DPHI] + (-st) * xm[ST_DPSI]
        om[1] = cp * xm[ST_DTHETA] + ct * sp * xm[ST_DPSI]
        om[2] = (-sp) * xm[ST_DTHETA] + ct * cp * xm[ST_DPSI]


@njit(cache=True, error_model="numpy", _nrt=False)
def reference_at(i, t, b, REFS, ref):
    """The reference vector (``layout.N_REF``) of member ``b`` at control instant ``i``: the
    schedule's set-points; with a reference table (``REFS.table``: one for every member, or
    one per member), its position, heading, velocity and acceleration over them (the roll
    and pitch set-points stay the schedule's, as a Python controller sees them).
    """
    eval_ref_at(t, REFS.ref0, REFS.ref_t, REFS.ref_v, REFS.ref_n, b, ref)
    for c in range(6, N_REF):
        ref[c] = 0.0
    table = REFS.table
    if table.shape[1] > 0:
        m = b if table.shape[0] > 1 else 0
        r = i if i < table.shape[1] else table.shape[1] - 1
        for c in range(N_REF):
            if c != REF_ATT and c != REF_ATT + 1:
                ref[c] = table[m, r, c]


@njit(cache=True, error_model="numpy", _nrt=False)
def delayed_command(i, delay, u_new, hist, ln, hover, u_cmd):
    """The command computed ``delay`` samples ago (the hover command before the first one
    arrives) into ``u_cmd[ln]``; ``u_new`` enters the history ``hist[ln]``.
    """
    slot = i % (delay + 1)
    for j in range(4):
        hist[ln, slot, j] = u_new[j]
    old = (i + 1) % (delay + 1) if delay > 0 else slot
    for j in range(4):
        u_cmd[ln, j] = hover[ln, j] if (delay > 0 and i < delay) else hist[ln, old, j]


@njit(cache=True, error_model="numpy", _nrt=False)
def _control_loop(L, n_phys, n_ctrl, h, dt, n_sub, method, model, b0, record, rec_every, bounds,
                  REFS, RECS, p_l, act, mm, mminv, cp_l, env_l, steps_l, sensor_l, S, cz,
                  w_state, w_cmd, sat, u_cmd, ref6, turb, stats, tilted, peak, hover, rng, alive,
                  status, kend, XF, MS, u_new, ref, att, fsteps, xm, om, hist, Y, K1, K2, K3, K4,
                  YB, LW, was_alive, EW, kernel, EG=None, TRACE=None, ESUM=None):
    """The control instants of a group (:func:`run_group` allocates its arrays): the
    reference, the environment, the controller kernel, the delay and the rotor layer of
    each live lane, then the physics of the interval. Compiled without reference counting
    (``_nrt=False``: it allocates nothing), whose atomic updates on every array passed to a
    callee or viewed took a third of a single run. With the estimator work ``EG``
    (:mod:`.estimator`), the controller of an estimating lane reads the estimate
    (:func:`.estimator.est_control`) in place of the measurement.
    """
    for i in range(n_ctrl):
        t = i * h
        for ln in range(L):
            if not alive[ln]:
                continue
            b = b0 + ln
            reference_at(i, t, b, REFS, ref)
            kind = cp_l[ln, CP_KIND]  # the rate loops (SE(3)'s, PX4's) read noisy body rates
            env_stage(S, ln, t, p_l, env_l, steps_l, sensor_l, rng, turb, model,
                      kind == K_SE3 or kind == K_PX4, fsteps, xm, om)
            if EG is not None:
                if EG[0][ln, EP_TYPE] != 0.0:
                    est_control(S, ln, b, i, t, EG, TRACE, ESUM, xm, om)
            if kernel is None:  # (pruned at compile time: the engine's kernels only)
                control_step(t, h, xm, om, ref, cp_l[ln], cz[ln], u_new, att)
            elif cp_l[ln, CP_KIND] >= K_EXTENSION:  # a kernel registered outside the engine
                kernel(t, h, xm, om, ref, cp_l[ln], cz[ln], u_new, att)
            else:
                control_step(t, h, xm, om, ref, cp_l[ln], cz[ln], u_new, att)
            delayed_command(i, int(env_l[ln, E_DELAY]), u_new, hist, ln, hover, u_cmd)
            for c in range(6):
                ref6[ln, c] = ref[c]
            ref6[ln, REF_ATT] = att[0]
            ref6[ln, REF_ATT + 1] = att[1]
            for j in range(4):
                if abs(u_cmd[ln, j]) > peak[ln, j]:
                    peak[ln, j] = abs(u_cmd[ln, j])
            rotor_command_at(u_cmd, mminv, ln, act[ln, A_W2MIN], act[ln, A_W2MAX], w_cmd, sat,
                             act[ln, A_ROTORS] == 1.0)
        if group_interval(S, L, n_phys, alive, status, kend, XF, dt, n_sub, method, model, act,
                          mm, w_cmd, w_state, u_cmd, ref6, sat, i * n_sub, RECS, b0, record,
                          rec_every, MS, stats, tilted, bounds, Y, K1, K2, K3, K4, YB, LW,
                          was_alive, EW, EG) == 0:
            break


@njit(cache=True, error_model="numpy")
def run_group(b0, L, n_phys, PLANT, REFS, CTRL, ENVS, OUT, dt, n_sub, n_ctrl, method, model,
              bounds, record, rec_every, EST=None):
    """Members ``b0..b0+L-1`` in lock-step, each with its compiled controller (one group).

    ``PLANT``, ``REFS``, ``CTRL``, ``ENVS`` and ``OUT`` are the named tuples of
    :mod:`.layout` (:class:`~.layout.Plant`, ...); each row of their arrays is one member.
    The physics of the group runs on ``n_phys`` lanes (``L`` for a single run, the vector
    width ``NL`` in batches); the control, the environment and the metrics run member by
    member. ``OUT.recs[b]`` receives the samples of member ``b`` when ``record`` is true;
    ``OUT.summary[b]`` (``N_SUMMARY`` columns, or none) the status, the end time, the
    saturation fraction, the peak |commands|, the final state and the streaming step
    metrics of the 6 loops (start indices ``OUT.k0m[b]``, -1 for none; final references
    ``OUT.refm[b]``). Returns the status, the last step index and the final state of the
    first member. ``EST`` (:class:`~.layout.Estimation`, or None) the members' sensors and
    estimators, their traces and statistics.
    """
    e = b0 + L
    # the group's own copies of its members' inputs (see the note above _record)
    p_l, act = PLANT.p[b0:e].copy(), PLANT.act[b0:e].copy()
    mm, mminv = PLANT.mixer[b0:e].copy(), PLANT.mixer_inv[b0:e].copy()
    cp_l, env_l = CTRL.params[b0:e].copy(), ENVS.env[b0:e].copy()
    steps_l, sensor_l = ENVS.steps[b0:e].copy(), ENVS.sensor[b0:e].copy()
    RECS, SUMMARY = OUT.recs, OUT.summary
    S = np.zeros(N_ROWS * NL)
    cz = np.zeros((NL, N_Z))
    w_state = np.zeros((NL, 4))
    w_cmd = np.zeros((NL, 4))
    sat = np.zeros((NL, 4), dtype=np.int64)
    u_cmd = np.zeros((NL, 4))
    ref6 = np.zeros((NL, 6))
    turb = np.zeros((NL, 5))
    stats = np.zeros(NL)
    tilted = np.zeros(NL)
    peak = np.zeros((NL, 4))
    hover = np.zeros((NL, 4))
    rng = np.zeros(NL, dtype=np.uint64)
    alive = np.zeros(NL, dtype=np.bool_)
    status = np.zeros(NL, dtype=np.int64)
    kend = np.zeros(NL, dtype=np.int64)
    XF = np.zeros((NL, N_STATE))
    do_summary = SUMMARY.shape[1] > 0
    MS = np.zeros((N_LOOPS * NL if do_summary else 0, N_MS))
    u_new = np.zeros(4)
    ref = np.zeros(N_REF)
    att = np.zeros(2)
    fsteps = np.zeros(3)
    xm = np.zeros(N_STATE)
    om = np.zeros(3)
    Y, K1, K2, K3, K4, YB, LW, was_alive, EW = group_work(n_sub, do_summary)
    dmax = 0
    for ln in range(L):
        dmax = max(dmax, int(env_l[ln, E_DELAY]))
    hist = np.zeros((NL, dmax + 1, 4))
    h = n_sub * dt
    for ln in range(n_phys):
        # idle lanes (beyond L) fly the first member's vehicle from rest, unobserved
        if ln >= L:
            _put_lane(S, ln, np.zeros(N_STATE), np.zeros(4), p_l[0], np.zeros(N_EXT))
            continue
        b = b0 + ln
        lane_start(S, ln, PLANT.x0[b], p_l[ln], env_l[ln])
        alive[ln] = True
        for i in range(4):
            w_state[ln, i] = PLANT.w0[b, i]
            w_cmd[ln, i] = PLANT.w0[b, i]
            hover[ln, i] = CTRL.hover[b, i]
        if do_summary:
            metrics_init(MS, N_LOOPS * ln, OUT.k0m[b], OUT.refm[b])
        env_start(env_l, ln, h, ENVS.seeds[b], rng, turb)
        for r in range(dmax + 1):
            for i in range(4):
                hist[ln, r, i] = hover[ln, i]
    if EST is not None:
        EG = est_group(EST, b0, L)
        for ln in range(L):
            if EG[0][ln, EP_TYPE] != 0.0:
                est_start(S, ln, EG, ENVS.seeds[b0 + ln])
        _control_loop(L, n_phys, n_ctrl, h, dt, n_sub, method, model, b0, record, rec_every,
                      bounds, REFS, RECS, p_l, act, mm, mminv, cp_l, env_l, steps_l, sensor_l, S,
                      cz, w_state, w_cmd, sat, u_cmd, ref6, turb, stats, tilted, peak, hover, rng,
                      alive, status, kend, XF, MS, u_new, ref, att, fsteps, xm, om, hist, Y, K1,
                      K2, K3, K4, YB, LW, was_alive, EW, CTRL.kernel, EG, EST.trace, EST.summary)
    else:
        _control_loop(L, n_phys, n_ctrl, h, dt, n_sub, method, model, b0, record, rec_every,
                      bounds, REFS, RECS, p_l, act, mm, mminv, cp_l, env_l, steps_l, sensor_l, S,
                      cz, w_state, w_cmd, sat, u_cmd, ref6, turb, stats, tilted, peak, hover, rng,
                      alive, status, kend, XF, MS, u_new, ref, att, fsteps, xm, om, hist, Y, K1,
                      K2, K3, K4, YB, LW, was_alive, EW, CTRL.kernel)
    kf = n_ctrl * n_sub
    for ln in range(L):
        b = b0 + ln
        if alive[ln]:
            status[ln] = OK
            kend[ln] = kf
            if record and kf % rec_every == 0:
                _record(RECS, b, kf // rec_every, dt * rec_every, S, ln, u_cmd,
                        w_state, w_cmd, act[ln, A_ROTORS] == 1.0, sat, ref6)
            if do_summary:
                yb = np.zeros((1, 1, N_LOOPS))
                for c in range(N_LOOPS):
                    yb[0, 0, c] = S[LOOP_COLS[c][0] * NL + ln]
                metrics_update(MS, N_LOOPS * ln, kf, 1, dt, yb, 0)
            for j in range(N_STATE):
                XF[ln, j] = S[(R_X + j) * NL + ln]
        if do_summary:
            summary = SUMMARY[b]
            summary[S_STATUS] = status[ln]
            summary[S_TEND] = kend[ln] * dt
            summary[S_SAT] = stats[ln] / (kend[ln] + 1)
            for j in range(4):
                summary[S_PEAK + j] = peak[ln, j]
            for j in range(N_STATE):
                summary[S_XF + j] = XF[ln, j]
            row = np.zeros(N_MET)
            for c in range(N_LOOPS):
                metrics_final(MS, N_LOOPS * ln + c, row)
                for j in range(N_MET):
                    summary[S_MET + c * N_MET + j] = row[j]
    return status[0], kend[0], XF[0].copy()


def run_single(plant, refs, ctrl, envs, rec, dt, n_sub, n_ctrl, method, model, bounds,
               est=None):
    """A single recorded run (a group of one lane, no streaming metrics): ``plant``, ``refs``,
    ``ctrl`` and ``envs`` are the named tuples of :mod:`.layout` for one member (no member
    axis; ``refs.table`` (n, N_REF) or empty). Returns ``(status, k, x)``: the status, the
    last valid step index and the final state. ``est``: the member's
    :class:`~.layout.Estimation` (with a member axis), or None.
    """
    # a member axis on every array (np.asarray: a scalar seed becomes shape (1,))
    one = [type(a)(*(np.asarray(v)[None] for v in a)) for a in (plant, envs)]
    r = type(refs)(*(np.asarray(v)[None] for v in refs))
    c = Control(ctrl.params[None], ctrl.hover[None], ctrl.kernel)
    out = Outputs(np.full((1, N_LOOPS), -1.0), np.zeros((1, N_LOOPS)), rec[None],
                  np.zeros((1, 0)))
    if est is not None:
        return run_group(0, 1, 1, one[0], r, c, one[1], out, dt, n_sub, n_ctrl, method, model,
                         bounds, True, 1, est)
    return run_group(0, 1, 1, one[0], r, c, one[1], out, dt, n_sub, n_ctrl, method, model,
                     bounds, True, 1)


@njit(cache=True, error_model="numpy", parallel=True)
def run_batch(PLANT, REFS, CTRL, ENVS, OUT, dt, n_sub, n_ctrl, method, model, bounds, record,
              rec_every, group, EST=None):
    """Members ``0..N-1`` in groups of ``group`` (1..NL) lanes, the groups in parallel over
    the cores. ``group = 1`` runs every member alone on the scalar path (the baseline
    the benchmark compares against); the results are the same bits either way.

    Each row of every input array is one member. ``OUT.recs`` is (N, n, N_COLS) when
    ``record`` (otherwise unused); ``OUT.summary`` is (N, N_SUMMARY).
    """
    n = PLANT.x0.shape[0]
    n_groups = (n + group - 1) // group
    n_phys = runtime_int(NL)  # a run-time value: one compiled run_group for every caller
    for g in prange(n_groups):
        b0 = g * group
        L = min(group, n - b0)
        lanes_run = 1 if L == 1 else n_phys  # one member: the scalar path
        if EST is not None:
            run_group(b0, L, lanes_run, PLANT, REFS, CTRL, ENVS, OUT, dt, n_sub, n_ctrl, method,
                      model, bounds, record, rec_every, EST)
        else:
            run_group(b0, L, lanes_run, PLANT, REFS, CTRL, ENVS, OUT, dt, n_sub, n_ctrl, method,
                      model, bounds, record, rec_every)


@njit(cache=True, error_model="numpy")
def python_start(S, x0, p, ENV, h, seed, rng, turb):
    """The one-lane group of a Python-controller run at its start (as :func:`run_group`)."""
    lane_start(S, 0, x0, p, ENV[0])
    env_start(ENV, 0, h, seed, rng, turb)


@njit(cache=True, error_model="numpy")
def python_interval(S, u_new, dt, n_sub, method, model, act, M, Minv, w_cmd, w_state, ref6,
                    sat, k0, REC, bounds, u_cmd, tilted, x, EG=None):
    """One control interval of a Python controller's run: rotor commands, then the physics of
    the one-lane group ``S`` (from :func:`python_start`, carried from interval to interval,
    the environment written by :func:`env_stage`).

    ``w_state``, ``u_cmd``, ``tilted`` (array of 1: time beyond the tilt limit) are updated
    in place, and ``x`` receives the state. Returns ``(status, k)``. ``EG``: the run's
    estimator work arrays (:func:`est_group`; its IMU samples in the interval), or None.
    """
    for i in range(4):
        u_cmd[i] = u_new[i]
    rotor_command_core(u_cmd, Minv, act[A_W2MIN], act[A_W2MAX], w_cmd, sat, act[A_ROTORS] == 1.0)
    alive = np.ones(1, dtype=np.bool_)
    status = np.zeros(1, dtype=np.int64)
    kend = np.zeros(1, dtype=np.int64)
    XF = np.zeros((1, N_STATE))
    one, zero = runtime_int(1), runtime_int(0)
    Y, K1, K2, K3, K4, YB, LW, was_alive, EW = group_work(n_sub, False)
    # the per-member arrays as one-lane views: w_state is updated in place
    group_interval(S, one, one, alive, status, kend, XF, dt, n_sub, method, model,
                   act.reshape((1, act.shape[0])), M.reshape((1, 4, 4)), w_cmd.reshape((1, 4)),
                   w_state.reshape((1, 4)), u_cmd.reshape((1, 4)), ref6.reshape((1, 6)),
                   sat.reshape((1, 4)), k0, REC.reshape((1, REC.shape[0], REC.shape[1])), zero,
                   one == 1, one, np.zeros((0, N_MS)), np.zeros(1), tilted, bounds, Y, K1, K2, K3,
                   K4, YB, LW, was_alive, EW, EG)
    if not alive[0]:
        for i in range(N_STATE):
            x[i] = XF[0, i]
        return status[0], kend[0]
    for i in range(N_STATE):
        x[i] = S[(R_X + i) * NL]
    return OK, k0 + n_sub - 1


@njit(cache=True, error_model="numpy")
def record_final(REC, k, dt, S, u_cmd, w, sat, ref6):
    """Write the last sample of a Python-controller run from its one-lane group ``S``."""
    w1 = w.reshape((1, 4))
    zero = runtime_int(0)
    _record(REC.reshape((1, REC.shape[0], REC.shape[1])), zero, k, dt, S, zero,
            u_cmd.reshape((1, 4)), w1, w1, zero == 0, sat.reshape((1, 4)), ref6.reshape((1, 6)))


@njit(cache=True, error_model="numpy")
def est_group(EST, b0, L):
    """The estimator work arrays of a group (:mod:`.estimator`): its members' packed
    parameters (a copy, by lane), nominal states, sensor states, covariances, scratch, GPS
    history and sensor generators.
    """
    EP = np.zeros((NL, EST.ep.shape[1]))
    for ln in range(L):
        for j in range(EST.ep.shape[1]):
            EP[ln, j] = EST.ep[b0 + ln, j]
    return (EP, np.zeros((NL, N_EX)), np.zeros((NL, N_SX)), np.zeros((NL, N_ERR, N_ERR)),
            np.zeros((NL, 2, N_ERR, N_ERR)), np.zeros((NL, 4, N_ERR)), np.zeros((NL, 12)),
            np.zeros((NL, NB, 12)), np.zeros(NL, dtype=np.uint64))
