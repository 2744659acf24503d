"""One control period of N members commanded from outside: the core of the Gymnasium
environments (:mod:`quadlab.envs`).

The members sit in groups of ``NL`` lanes (one group array ``S[g]`` each, as
:func:`.loop.run_group` keeps them), persistent from call to call. :func:`step_members`
advances every live member by one control period in ONE compiled call, the groups in
parallel over the cores (``prange``): per member the environment of that instant
(:func:`.loop.env_stage`: force steps, turbulence, wind and gust, payload), the command of
its level through the rotor layer (:func:`.actuators.rotor_command_at`), then the physics of
the interval with its checks (:func:`.loop.group_interval`: the same plant, motor lag,
ground and outcome checks as ``simulate_loop``), and finally the observation and reward of
the new instant. :func:`reset_members` puts members at a new initial state.

With an estimator (:class:`Estimators`, the arrays of :mod:`.estimator` by member), each
member also runs the kernels ``simulate_loop`` runs, in the same order: the sensors and the
filter start with the episode (:func:`.estimator.est_start`, seeded from the member's
disturbance seed plus ``sensors.seed``, as a scenario's), the IMU samples at its rate after
the physics steps (:func:`.estimator.imu_lanes`, inside :func:`.loop.group_interval`), and
the aiding sensors, the covariance and the estimate come at each control instant
(:func:`.estimator.est_control`). The observation is then the estimate's
(:func:`observe_estimate`); the reward stays the truth's; the rate loop of ``LEVEL_RATES``
reads the bias-corrected gyro.

A lane's numbers do not depend on its neighbours: member ``k`` of N equals the same member
stepped alone (a group of one lane on the scalar path) bit for bit.

Command levels (``cmd`` rows, physical units): ``LEVEL_U`` U1..U4 (N, N, N, N m);
``LEVEL_RATES`` collective thrust (N) and body rates (rad/s), tracked by the onboard rate
loop (:func:`rate_loop`, the law that :mod:`quadlab.controllers.commands` calls);
``LEVEL_ROTORS`` rotor speeds (rad/s), ``U = M w^2`` through the member's mixer.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit, prange

from .actuators import rotor_command_at
from .estimator import (
    N_ERR,
    N_EX,
    N_TR,
    NB,
    X_W,
    est_control,
    est_start,
    out_pv,
    out_q,
)
from .lanes import N_ROWS, NL, R_Q, R_X, runtime_int
from .layout import (
    A_ROTORS,
    A_W2MAX,
    A_W2MIN,
    N_COLS,
    N_MS,
    N_STATE,
    OK,
    Q_QUAT,
    Q_RATES,
    REF_ATT,
    REF_POS,
    REF_VEL,
)
from .loop import env_stage, env_start, group_interval, group_work, lane_start
from .sensors import EP_TYPE, N_EP, N_SX

#: command levels
LEVEL_U, LEVEL_RATES, LEVEL_ROTORS = 0, 1, 2

#: the rate loop's row ``RL``: gains kp, ki, kd (3 each, body x, y, z), the integral limit
#: (rad), the controller's model inertia (3, kg m^2) and arm (m), physics steps per sample
RL_KP, RL_KI, RL_KD, RL_ILIM, RL_J, RL_ARM, RL_NSUB = 0, 3, 6, 9, 10, 13, 14
N_RL = 15
#: a member's rate-loop state ``rls``: integral (3, rad), last measured rate (3, rad/s),
#: started (1.0 once it has a last rate)
RLS_I, RLS_W, RLS_ON = 0, 3, 6
N_RLS = 7

#: the observation row: position error (3, m, world), velocity error (3, m/s, world), the
#: rotation matrix R (body to world) row by row (9), body rates (3, rad/s), previous action (4)
O_POS, O_VEL, O_ROT, O_RATES, O_ACT = 0, 3, 6, 15, 18
N_OBS = 22

#: reward weights ``W``
(W_ALIVE, W_POS, W_VEL, W_TILT, W_YAW, W_RATE, W_ACT, W_SMOOTH, W_FAIL) = range(9)
N_W = 9

#: The persistent arrays of N members (member axis first). ``p``, ``act``, ``mm``, ``mminv``,
#: ``env``, ``steps``, ``sensor``: the packed rows of :mod:`.layout` (vehicle parameters,
#: actuators, mixer and inverse, environment, force steps, sensors); ``rng`` (uint64),
#: ``turb`` (5): random numbers and turbulence filter; ``w_state``, ``w_cmd`` (4, rad/s),
#: ``sat`` (4, int64), ``u_cmd`` (4), ``ref6`` (6), ``tilted`` (s): the loop's per-member
#: state; ``alive`` (bool), ``status`` (int64, the outcome code), ``kend`` (int64), ``xf``
#: (12, the state where it stopped); ``k`` (int64) control periods flown in the episode,
#: ``offs`` (int64) the member's first row of the reference table, ``rls`` (N_RLS) the rate
#: loop's state, ``prev`` (4) the previous normalised action.
Members = namedtuple("Members", "p act mm mminv env steps sensor rng turb w_state w_cmd sat "
                                "u_cmd ref6 tilted alive status kend xf k offs rls prev")


def new_members(n: int, n_force_steps: int = 1) -> Members:
    """Zeroed :class:`Members` for ``n`` members (the caller fills the packed rows)."""
    from .layout import N_ACT, N_ENV, N_PARAMS

    return Members(np.zeros((n, N_PARAMS)), np.zeros((n, N_ACT)), np.zeros((n, 4, 4)),
                   np.zeros((n, 4, 4)), np.zeros((n, N_ENV)), np.zeros((n, n_force_steps, 4)),
                   np.zeros((n, 2, N_STATE)), np.zeros(n, dtype=np.uint64), np.zeros((n, 5)),
                   np.zeros((n, 4)), np.zeros((n, 4)), np.zeros((n, 4), dtype=np.int64),
                   np.zeros((n, 4)), np.zeros((n, 6)), np.zeros(n),
                   np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.int64),
                   np.zeros(n, dtype=np.int64), np.zeros((n, N_STATE)),
                   np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64),
                   np.zeros((n, N_RLS)), np.zeros((n, 4)))


def group_arrays(n: int) -> np.ndarray:
    """The group arrays of ``n`` members: ``(ceil(n / NL), N_ROWS * NL)``."""
    return np.zeros(((n + NL - 1) // NL, N_ROWS * NL))


#: The sensors and estimators of N members (member axis first): the persistent part of the
#: estimator work arrays ``EG`` of :mod:`.estimator` (``ep`` the packed parameters, ``ex``
#: the nominal state, ``sx`` the sensor states, ``pp`` the covariance, ``gb`` the GPS
#: history, ``rng`` the sensor generators), kept from step to step, and ``err`` (N, N_EERR)
#: the estimate's errors at the last observation (:data:`EE_POS` ...). The scratch of ``EG``
#: (``WK``, ``WV``, ``MV``, written before read in every call) is a group's, made per call
#: (:func:`_scratch`), as :func:`.loop.est_group` makes it: 4.5 kB less per member.
Estimators = namedtuple("Estimators", "ep ex sx pp gb rng err")

#: ``Estimators.err`` columns: |position error| (m), |velocity error| (m/s), the attitude
#: error angle (rad), |body-rate error| (rad/s), estimate minus truth
EE_POS, EE_VEL, EE_ATT, EE_RATES = 0, 1, 2, 3
N_EERR = 4


def new_estimators(n: int, ep: np.ndarray) -> Estimators:
    """:class:`Estimators` of ``n`` members with the packed row ``ep`` (``N_EP``, of
    :func:`.sensors.pack_estimation`), the rest zero (:func:`reset_members` starts them).
    """
    if ep.shape != (N_EP,):
        raise ValueError(f"ep must have {N_EP} entries, got shape {ep.shape}")
    return Estimators(np.tile(ep, (n, 1)), np.zeros((n, N_EX)), np.zeros((n, N_SX)),
                      np.zeros((n, N_ERR, N_ERR)), np.zeros((n, NB, 12)),
                      np.zeros(n, dtype=np.uint64), np.zeros((n, N_EERR)))


@njit(cache=True, error_model="numpy")
def _scratch():
    """The scratch of a group's estimator work arrays (``WK``, ``WV``, ``MV``, by lane)."""
    return np.zeros((NL, 2, N_ERR, N_ERR)), np.zeros((NL, 4, N_ERR)), np.zeros((NL, 12))


@njit(cache=True, error_model="numpy")
def _group_est(E, b0, L, scratch):
    """The estimator work arrays ``EG`` of members ``b0..b0+L-1`` (views, by lane), with the
    group's ``scratch`` (:func:`_scratch`).
    """
    e = b0 + L
    return (E.ep[b0:e], E.ex[b0:e], E.sx[b0:e], E.pp[b0:e], scratch[0], scratch[1],
            scratch[2], E.gb[b0:e], E.rng[b0:e])


@njit(cache=True, error_model="numpy", inline="always")
def _rate_axis(RL, rls, b, a, wd, w, h, use_kd):
    """The angular acceleration command of axis ``a`` (rate_loop's ``alpha``)."""
    alpha = RL[RL_KP + a] * (wd - w) + RL[RL_KI + a] * rls[b, RLS_I + a]
    if rls[b, RLS_ON] == 1.0 and use_kd:
        alpha = alpha - RL[RL_KD + a] * (w - rls[b, RLS_W + a]) / h
    return alpha


@njit(cache=True, error_model="numpy", _nrt=False)
def rate_loop(RL, rls, b, wd0, wd1, wd2, w0, w1, w2, h, tau):
    """One sample of the onboard rate loop of member ``b`` (the law, written once here:
    :func:`quadlab.controllers.commands.rate_loop_step` calls this kernel for one sample
    from Python): the body torque (N m) into ``tau`` from the desired rates ``wd`` and the
    measured ``w`` (rad/s), sample time ``h``; ``rls[b]`` updated.
    """
    use_kd = RL[RL_KD] != 0.0 or RL[RL_KD + 1] != 0.0 or RL[RL_KD + 2] != 0.0
    al0 = _rate_axis(RL, rls, b, 0, wd0, w0, h, use_kd)
    al1 = _rate_axis(RL, rls, b, 1, wd1, w1, h, use_kd)
    al2 = _rate_axis(RL, rls, b, 2, wd2, w2, h, use_kd)
    jw0, jw1, jw2 = RL[RL_J] * w0, RL[RL_J + 1] * w1, RL[RL_J + 2] * w2
    tau[0] = RL[RL_J] * al0 + (w1 * jw2 - w2 * jw1)
    tau[1] = RL[RL_J + 1] * al1 + (w2 * jw0 - w0 * jw2)
    tau[2] = RL[RL_J + 2] * al2 + (w0 * jw1 - w1 * jw0)
    lim = RL[RL_ILIM]
    rls[b, RLS_I] = min(max(rls[b, RLS_I] + h * (wd0 - w0), -lim), lim)
    rls[b, RLS_I + 1] = min(max(rls[b, RLS_I + 1] + h * (wd1 - w1), -lim), lim)
    rls[b, RLS_I + 2] = min(max(rls[b, RLS_I + 2] + h * (wd2 - w2), -lim), lim)
    rls[b, RLS_W], rls[b, RLS_W + 1], rls[b, RLS_W + 2] = w0, w1, w2
    rls[b, RLS_ON] = 1.0


@njit(cache=True, error_model="numpy", _nrt=False)
def _ref_row(TABLE, offs, k, b):
    """The reference table's row of member ``b`` at its current instant ``k[b]``."""
    r = offs[b] + k[b]
    return r if r < TABLE.shape[0] else TABLE.shape[0] - 1


@njit(cache=True, error_model="numpy", inline="always")
def _euler_rows(phi, th, psi, dphi, dth, dpsi):
    """``R = Rz(psi) Ry(theta) Rx(phi)`` row by row (9) and ``omega = W(eta) eta_dot`` (3)."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(th), math.cos(th)
    sp, cp = math.sin(psi), math.cos(psi)
    return (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
            sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
            -st, ct * sf, ct * cf,
            dphi - st * dpsi, cf * dth + ct * sf * dpsi, -sf * dth + ct * cf * dpsi)


@njit(cache=True, error_model="numpy", inline="always")
def _quat_rows(q0, q1, q2, q3, w0, w1, w2):
    """``R`` of the unit quaternion ``q`` (body to world) row by row (9), then the body rates
    ``w`` (3).
    """
    return (1.0 - 2.0 * (q2 * q2 + q3 * q3), 2.0 * (q1 * q2 - q0 * q3),
            2.0 * (q1 * q3 + q0 * q2), 2.0 * (q1 * q2 + q0 * q3),
            1.0 - 2.0 * (q1 * q1 + q3 * q3), 2.0 * (q2 * q3 - q0 * q1),
            2.0 * (q1 * q3 - q0 * q2), 2.0 * (q2 * q3 + q0 * q1),
            1.0 - 2.0 * (q1 * q1 + q2 * q2), w0, w1, w2)


@njit(cache=True, error_model="numpy", _nrt=False)
def observe(Sg, ln, b, alive, xf, offs, k, prev, TABLE, act, W, OBS, REW, failed, model):
    """Observation (and, with ``W``, reward) of member ``b`` in lane ``ln`` of ``Sg``: its
    live state from the group array (the quaternion plant's attitude and body rates with
    ``model`` 2), or ``xf[b]`` (Euler angles) when it has stopped (``alive``, ``xf``,
    ``offs``, ``k``, ``prev``: the arrays of :class:`Members`). ``act`` (N, 4) are
    the normalised actions just applied (the previous action of the next observation);
    ``failed``: the member ended this period (terminated).
    """
    live = alive[b]
    r = _ref_row(TABLE, offs, k, b)
    for a in range(3):
        pos = Sg[(R_X + 2 * a) * NL + ln] if live else xf[b, 2 * a]
        vel = Sg[(R_X + 2 * a + 1) * NL + ln] if live else xf[b, 2 * a + 1]
        OBS[b, O_POS + a] = pos - TABLE[r, REF_POS + a]
        OBS[b, O_VEL + a] = vel - TABLE[r, REF_VEL + a]
    if live and model == 2:
        q0, q1 = Sg[(R_Q + Q_QUAT) * NL + ln], Sg[(R_Q + Q_QUAT + 1) * NL + ln]
        q2, q3 = Sg[(R_Q + Q_QUAT + 2) * NL + ln], Sg[(R_Q + Q_QUAT + 3) * NL + ln]
        rows = _quat_rows(q0, q1, q2, q3, Sg[(R_Q + Q_RATES) * NL + ln],
                          Sg[(R_Q + Q_RATES + 1) * NL + ln], Sg[(R_Q + Q_RATES + 2) * NL + ln])
    elif live:  # an Euler-angle plant
        rows = _euler_rows(Sg[(R_X + 6) * NL + ln], Sg[(R_X + 8) * NL + ln],
                           Sg[(R_X + 10) * NL + ln], Sg[(R_X + 7) * NL + ln],
                           Sg[(R_X + 9) * NL + ln], Sg[(R_X + 11) * NL + ln])
    else:  # a stopped member: its last state
        rows = _euler_rows(xf[b, 6], xf[b, 8], xf[b, 10], xf[b, 7], xf[b, 9],
                           xf[b, 11])
    for j in range(9):
        OBS[b, O_ROT + j] = rows[j]
    for j in range(3):
        OBS[b, O_RATES + j] = rows[9 + j]
    for j in range(4):
        OBS[b, O_ACT + j] = act[b, j]
    if W.shape[0] == 0:
        return
    ep = math.sqrt(OBS[b, 0] ** 2 + OBS[b, 1] ** 2 + OBS[b, 2] ** 2)
    ev = math.sqrt(OBS[b, 3] ** 2 + OBS[b, 4] ** 2 + OBS[b, 5] ** 2)
    wr = math.sqrt(rows[9] ** 2 + rows[10] ** 2 + rows[11] ** 2)
    dpsi = math.atan2(rows[3], rows[0]) - TABLE[r, REF_ATT + 2]
    a2 = 0.0
    da2 = 0.0
    for j in range(4):
        a2 += act[b, j] * act[b, j]
        d = act[b, j] - prev[b, j]
        da2 += d * d
    rew = (W[W_ALIVE] - W[W_POS] * ep - W[W_VEL] * ev - W[W_TILT] * (1.0 - rows[8])
           - W[W_YAW] * (1.0 - math.cos(dpsi)) - W[W_RATE] * wr - W[W_ACT] * a2
           - W[W_SMOOTH] * da2)
    if failed:
        rew -= W[W_FAIL]
    REW[b] = rew


@njit(cache=True, error_model="numpy", _nrt=False)
def observe_estimate(EP, EX, ln, b, offs, k, TABLE, OBS, ERR):
    """Overwrite the true state in member ``b``'s observation ``OBS[b]`` (written by
    :func:`observe`) with its estimate as the controllers read it (lane ``ln`` of a group's
    estimator rows ``EP``, ``EX``, :mod:`.estimator`: through the output filter,
    :func:`.estimator.out_pv`, :func:`.estimator.out_q`): the estimated position and velocity
    less the reference's, ``R`` of the estimated attitude, the body rates of the last IMU
    sample less the estimated gyro bias (the previous action is kept). Estimate minus truth
    first into ``ERR[b]`` (:data:`EE_POS` ...).
    """
    r = _ref_row(TABLE, offs, k, b)
    ep = 0.0
    ev = 0.0
    for a in range(3):
        pe, ve = out_pv(EP, EX, ln, a)
        p = pe - TABLE[r, REF_POS + a]
        v = ve - TABLE[r, REF_VEL + a]
        ep += (p - OBS[b, O_POS + a]) ** 2
        ev += (v - OBS[b, O_VEL + a]) ** 2
        OBS[b, O_POS + a] = p
        OBS[b, O_VEL + a] = v
    q = out_q(EP, EX, ln)
    rows = _quat_rows(q[0], q[1], q[2], q[3], EX[ln, X_W], EX[ln, X_W + 1], EX[ln, X_W + 2])
    tr = 0.0  # trace(R_est^T R) = 1 + 2 cos(angle)
    for j in range(9):
        tr += rows[j] * OBS[b, O_ROT + j]
        OBS[b, O_ROT + j] = rows[j]
    ew = 0.0
    for j in range(3):
        ew += (rows[9 + j] - OBS[b, O_RATES + j]) ** 2
        OBS[b, O_RATES + j] = rows[9 + j]
    c = 0.5 * (tr - 1.0)
    ERR[b, EE_POS] = math.sqrt(ep)
    ERR[b, EE_VEL] = math.sqrt(ev)
    ERR[b, EE_ATT] = math.acos(1.0 if c > 1.0 else (-1.0 if c < -1.0 else c))
    ERR[b, EE_RATES] = math.sqrt(ew)


@njit(cache=True, error_model="numpy")
def reset_members(S, M, mask, X0, W0, SEEDS, TABLE, act, h, model, OBS, E=None):
    """Put every member ``b`` with ``mask[b]`` at its initial state ``X0[b]`` (thesis order)
    with its packed rows (written by the caller into ``M``), rotor speeds ``W0[b]`` and
    random seed ``SEEDS[b]``: its episode starts (``k = 0``, alive). Writes its observation
    into ``OBS[b]`` (``act``: the previous action shown, normally zeros). With ``E``
    (:class:`Estimators`), an estimating member's sensors and filter start too
    (:func:`.estimator.est_start` with the seed ``SEEDS[b]``, then the estimate of instant 0,
    :func:`.estimator.est_control`) and it observes the estimate.
    """
    n = M.p.shape[0]
    empty = np.zeros(0)
    rew = np.zeros(n)
    xm, om = np.zeros(N_STATE), np.zeros(3)
    tr0, es0 = np.zeros((1, 0, N_TR)), np.zeros((1, 0))
    scratch = _scratch()
    for b in range(n):
        if not mask[b]:
            continue
        g, ln = b // NL, b % NL
        Sg = S[g]
        lane_start(Sg, ln, X0[b], M.p[b], M.env[b])
        env_start(M.env, b, h, SEEDS[b], M.rng, M.turb)
        for i in range(4):
            M.w_state[b, i] = W0[b, i]
            M.w_cmd[b, i] = W0[b, i]
            M.sat[b, i] = 0
            M.u_cmd[b, i] = 0.0
            M.prev[b, i] = act[b, i]
        for i in range(6):
            M.ref6[b, i] = 0.0
        for i in range(N_RLS):
            M.rls[b, i] = 0.0
        M.tilted[b] = 0.0
        M.alive[b] = True
        M.status[b] = OK
        M.kend[b] = 0
        M.k[b] = 0
        observe(Sg, ln, b, M.alive, M.xf, M.offs, M.k, M.prev, TABLE, act, empty, OBS, rew,
                False, model)
        if E is not None:
            if E.ep[b, EP_TYPE] != 0.0:
                EG = _group_est(E, g * NL, min(NL, n - g * NL), scratch)
                est_start(Sg, ln, EG, SEEDS[b])
                est_control(Sg, ln, b, 0, 0.0, EG, tr0, es0, xm, om)
                observe_estimate(EG[0], EG[1], ln, b, M.offs, M.k, TABLE, OBS, E.err)


@njit(cache=True, error_model="numpy", parallel=True)
def step_members(S, M, cmd, act, level, RL, TABLE, bounds, dt, n_sub, method, model, W, OBS,
                 REW, E=None):
    """Advance every live member one control period (``n_sub`` physics steps of ``dt``) with
    its command ``cmd[b]`` of ``level`` (held over the period), the groups in parallel.

    ``act`` (N, 4) are the normalised actions (for the observation and the reward), ``RL``
    the rate loop's row, ``TABLE`` (n, N_REF) the reference table (member ``b`` at instant
    ``k`` reads row ``offs[b] + k``, the last row beyond its end), ``bounds`` the limits
    (:func:`.layout.pack_limits`), ``W`` the reward weights. A member that is not alive on
    entry is left alone (it waits for :func:`reset_members`). Writes the observation
    ``OBS[b]`` and reward ``REW[b]`` of each member stepped; a member that ends has
    ``alive[b]`` false and ``status[b]`` its outcome code. ``E``: the members'
    :class:`Estimators` (None: every member observes the truth, pruned at compile time).
    """
    full = runtime_int(NL)
    for g in prange(S.shape[0]):
        _step_group_g(g, full, S, M, cmd, act, level, RL, TABLE, bounds, dt, n_sub, method,
                      model, W, OBS, REW, E)


@njit(cache=True, error_model="numpy")
def step_members_serial(S, M, cmd, act, level, RL, TABLE, bounds, dt, n_sub, method, model, W,
                        OBS, REW, E=None):
    """:func:`step_members` on the calling thread alone (the same numbers): for one group,
    where waking the thread pool would cost more than the step.
    """
    full = runtime_int(NL)
    for g in range(S.shape[0]):
        _step_group_g(g, full, S, M, cmd, act, level, RL, TABLE, bounds, dt, n_sub, method,
                      model, W, OBS, REW, E)


@njit(cache=True, error_model="numpy")
def _step_group_g(g, full, S, M, cmd, act, level, RL, TABLE, bounds, dt, n_sub, method, model,
                  W, OBS, REW, E=None):
    """Group ``g`` of :func:`step_members` (``full``: the vector width, a run-time value)."""
    b0 = g * NL
    L = min(NL, M.p.shape[0] - b0)
    n_phys = 1 if L == 1 else full  # one member: the scalar path, as run_batch
    if E is not None:
        _step_group(S[g], b0, L, n_phys, M, cmd, act, level, RL, TABLE, bounds, dt, n_sub,
                    method, model, W, OBS, REW, _group_est(E, b0, L, _scratch()), E.err)
    else:
        _step_group(S[g], b0, L, n_phys, M, cmd, act, level, RL, TABLE, bounds, dt, n_sub,
                    method, model, W, OBS, REW)


@njit(cache=True, error_model="numpy", _nrt=False)
def _measured_rates(Sg, ln, model, EG):
    """The body rates (rad/s) the rate loop of lane ``ln`` reads: an estimating lane's
    bias-corrected gyro (the last IMU sample less the estimated bias, ``EG``), else the
    plant's (the quaternion plant's, or ``W(eta) eta_dot`` of an Euler-angle plant).
    """
    if EG is not None:
        if EG[0][ln, EP_TYPE] != 0.0:
            return EG[1][ln, X_W], EG[1][ln, X_W + 1], EG[1][ln, X_W + 2]
    if model == 2:
        return (Sg[(R_Q + Q_RATES) * NL + ln], Sg[(R_Q + Q_RATES + 1) * NL + ln],
                Sg[(R_Q + Q_RATES + 2) * NL + ln])
    sf, cf = math.sin(Sg[6 * NL + ln]), math.cos(Sg[6 * NL + ln])
    st, ct = math.sin(Sg[8 * NL + ln]), math.cos(Sg[8 * NL + ln])
    d0, d1, d2 = Sg[7 * NL + ln], Sg[9 * NL + ln], Sg[11 * NL + ln]
    return d0 - st * d2, cf * d1 + ct * sf * d2, -sf * d1 + ct * cf * d2


@njit(cache=True, error_model="numpy")
def _step_group(Sg, b0, L, n_phys, M, cmd, act, level, RL, TABLE, bounds, dt, n_sub, method,
                model, W, OBS, REW, EG=None, ERR=None):
    """One control period of group ``Sg`` (members ``b0..b0+L-1``), see step_members;
    ``EG`` the group's estimator work arrays (by lane) and ``ERR`` the members' estimate
    errors, or None.
    """
    e = b0 + L
    p_l, act_l = M.p[b0:e], M.act[b0:e]
    mm, mminv = M.mm[b0:e], M.mminv[b0:e]
    env_l, steps_l, sensor_l = M.env[b0:e], M.steps[b0:e], M.sensor[b0:e]
    rng, turb = M.rng[b0:e], M.turb[b0:e]
    w_state, w_cmd, sat, u_cmd = M.w_state[b0:e], M.w_cmd[b0:e], M.sat[b0:e], M.u_cmd[b0:e]
    ref6, tilted = M.ref6[b0:e], M.tilted[b0:e]
    alive, status, kend, XF = M.alive[b0:e], M.status[b0:e], M.kend[b0:e], M.xf[b0:e]
    Y, K1, K2, K3, K4, YB, LW, was_alive, EW = group_work(n_sub, False)
    RECS = np.zeros((1, 1, N_COLS))
    MS = np.zeros((0, N_MS))
    stats = np.zeros(NL)
    stepping = np.zeros(NL, dtype=np.bool_)
    fsteps, xm, om = np.zeros(3), np.zeros(N_STATE), np.zeros(3)
    tau = np.zeros(3)
    tr0, es0 = np.zeros((1, 0, N_TR)), np.zeros((1, 0))
    h = n_sub * dt
    n_live = 0
    for ln in range(L):
        b = b0 + ln
        stepping[ln] = alive[ln]
        if not alive[ln]:
            continue
        n_live += 1
        env_stage(Sg, ln, M.k[b] * h, p_l, env_l, steps_l, sensor_l, rng, turb, model, False,
                  fsteps, xm, om)
        r = _ref_row(TABLE, M.offs, M.k, b)
        for c in range(3):
            ref6[ln, c] = TABLE[r, REF_POS + c]
        ref6[ln, 3] = 0.0
        ref6[ln, 4] = 0.0
        ref6[ln, 5] = TABLE[r, REF_ATT + 2]
        if level == LEVEL_ROTORS:  # U = M w^2, the one mixer
            for i in range(4):
                acc = 0.0
                for k in range(4):
                    acc += mm[ln, i, k] * cmd[b, k] * cmd[b, k]
                u_cmd[ln, i] = acc
        else:
            for i in range(4):
                u_cmd[ln, i] = cmd[b, i]
        if level != LEVEL_RATES:
            rotor_command_at(u_cmd, mminv, ln, act_l[ln, A_W2MIN], act_l[ln, A_W2MAX], w_cmd,
                             sat, act_l[ln, A_ROTORS] == 1.0)
    if n_live > 0:
        if level != LEVEL_RATES:
            group_interval(Sg, L, n_phys, alive, status, kend, XF, dt, n_sub, method, model,
                           act_l, mm, w_cmd, w_state, u_cmd, ref6, sat, 0, RECS, b0, False, 1,
                           MS, stats, tilted, bounds, Y, K1, K2, K3, K4, YB, LW, was_alive, EW,
                           EG)
        else:  # thrust + body rates: the rate loop every RL_NSUB physics steps
            n_rl = int(RL[RL_NSUB])
            h_rl = n_rl * dt
            for j in range(0, n_sub, n_rl):
                live = 0
                for ln in range(L):
                    if not alive[ln]:
                        continue
                    live += 1
                    b = b0 + ln
                    w0, w1, w2 = _measured_rates(Sg, ln, model, EG)
                    rate_loop(RL, M.rls, b, cmd[b, 1], cmd[b, 2], cmd[b, 3], w0, w1, w2, h_rl,
                              tau)
                    u_cmd[ln, 0] = cmd[b, 0]
                    u_cmd[ln, 1] = tau[0] / RL[RL_ARM]
                    u_cmd[ln, 2] = tau[1] / RL[RL_ARM]
                    u_cmd[ln, 3] = tau[2]
                    rotor_command_at(u_cmd, mminv, ln, act_l[ln, A_W2MIN], act_l[ln, A_W2MAX],
                                     w_cmd, sat, act_l[ln, A_ROTORS] == 1.0)
                if live == 0:
                    break
                group_interval(Sg, L, n_phys, alive, status, kend, XF, dt, n_rl, method,
                               model, act_l, mm, w_cmd, w_state, u_cmd, ref6, sat, j, RECS, b0,
                               False, 1, MS, stats, tilted, bounds, Y, K1, K2, K3, K4, YB, LW,
                               was_alive, EW, EG)
    for ln in range(L):
        if not stepping[ln]:
            continue
        b = b0 + ln
        M.k[b] += 1
        observe(Sg, ln, b, M.alive, M.xf, M.offs, M.k, M.prev, TABLE, act, W, OBS, REW,
                not alive[ln], model)
        if EG is not None:
            if EG[0][ln, EP_TYPE] != 0.0:
                if alive[ln]:  # the instant's aiding sensors and estimate (a stopped
                    # member keeps its last, propagated to where it stopped)
                    est_control(Sg, ln, b, M.k[b], M.k[b] * h, EG, tr0, es0, xm, om)
                observe_estimate(EG[0], EG[1], ln, b, M.offs, M.k, TABLE, OBS, ERR)
        for j in range(4):
            M.prev[b, j] = act[b, j]
