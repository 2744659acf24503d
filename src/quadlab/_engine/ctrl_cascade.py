"""The compiled kernels of the discrete PID and of the thesis's PID cascade.

The law of the PID and of the cascade is written here once; they run on packed rows
(:mod:`.layout`), updating the state in place, in the simulator's loop and from Python
(:func:`quadlab.controllers.pid.pid_step`, :func:`quadlab.controllers.cascade.cascade_step`
and :class:`~quadlab.controllers.cascade.CascadePID` call them). The cascade kernel has the
signature of every controller kernel (see :mod:`.layout`).

With ``P[CAS_FF]`` set, the cascade adds the trajectory's feed-forward (``ref[REF_VEL:]``,
``ref[REF_ACC:]``, zero for a set-point) after each position loop's PID, as the module
docstring of :mod:`quadlab.controllers.cascade` documents::

    a_x = PID_x + (1 - c_x) Kd_x v_ref_x + a_ref_x        (a_y alike)
    u_z = PID_z + (1 - c_z) Kd_z v_ref_z + sigma m a_ref_z

With ``P[CAS_BUMPLESS]`` set, the first sample (``Z[CASZ_STARTED] == 0``) first starts every
PID at its equilibrium at the measurement (:func:`start_loops`, the kernel of
:func:`quadlab.controllers.cascade.cascade_start`).
"""

from __future__ import annotations

import math

from numba import njit

from .layout import (
    CAS_ACTIVE,
    CAS_BUMPLESS,
    CAS_FF,
    CAS_G,
    CAS_M,
    CAS_PID,
    CAS_SIGMA,
    CAS_TILT_COMP,
    CAS_TILT_MAX,
    CASZ_PID,
    CASZ_STARTED,
    N_PID,
    N_PIDS,
    PID_AW,
    PID_B,
    PID_C,
    PID_CD,
    PID_CI,
    PID_H,
    PID_KB,
    PID_KD,
    PID_KI,
    PID_KP,
    PID_N,
    PID_UMAX,
    PID_UMIN,
    PIDS_D,
    PIDS_E,
    PIDS_I,
    REF_ACC,
    REF_ATT,
    REF_POS,
    REF_VEL,
    ST_PHI,
    ST_PSI,
    ST_THETA,
    ST_X,
    ST_Y,
    ST_Z,
)


@njit(cache=True, error_model="numpy", _nrt=False)
def pid_kernel(P, po, Z, zo, r, y):
    """One sample of the PID whose parameters start at ``P[po]`` and state at ``Z[zo]``:
    returns ``(u_sat, u_unsat)`` and writes the new state.
    """
    h = P[po + PID_H]
    e = r - y
    ed = P[po + PID_C] * r - y
    up = P[po + PID_KP] * (P[po + PID_B] * r - y)
    # integral: output s_i + c_i Ki h e, next state s_i + Ki h e
    ui = Z[zo + PIDS_I] + P[po + PID_CI] * P[po + PID_KI] * h * e
    n = P[po + PID_N]
    if n > 0.0:
        ud = n * (P[po + PID_KD] * ed - Z[zo + PIDS_D]) / (1.0 + n * h * P[po + PID_CD])
        new_sd = Z[zo + PIDS_D] + h * ud
    else:
        ud = P[po + PID_KD] * (ed - Z[zo + PIDS_E]) / h
        new_sd = Z[zo + PIDS_D]
    u = up + ui + ud
    u_sat = u
    if u_sat > P[po + PID_UMAX]:
        u_sat = P[po + PID_UMAX]
    elif u_sat < P[po + PID_UMIN]:
        u_sat = P[po + PID_UMIN]
    aw = P[po + PID_AW]
    di = P[po + PID_KI] * h * e
    if aw == 1.0:
        # clamping: no integration while saturated if it would push further out
        if u_sat != u and di * (u - u_sat) > 0.0:
            di = 0.0
    elif aw == 2.0:
        di += h * P[po + PID_KB] * (u_sat - u)
    Z[zo + PIDS_I] = Z[zo + PIDS_I] + di
    Z[zo + PIDS_D] = new_sd
    Z[zo + PIDS_E] = ed
    return u_sat, u


@njit(cache=True, error_model="numpy", _nrt=False)
def pid_start_kernel(P, po, Z, zo, y):
    """Start the PID at ``P[po]`` / ``Z[zo]`` at its equilibrium at the measurement ``y``
    (the kernel of :func:`quadlab.controllers.pid.pid_start`): with ``r = y`` its output is
    zero, the trim of every loop of the cascade.
    """
    ed = P[po + PID_C] * y - y
    Z[zo + PIDS_I] = -(P[po + PID_KP] * (P[po + PID_B] * y - y))
    Z[zo + PIDS_D] = P[po + PID_KD] * ed
    Z[zo + PIDS_E] = ed


@njit(cache=True, error_model="numpy", _nrt=False)
def start_loops(P, Z, xm):
    """The bumpless start: at the first sample with ``P[CAS_BUMPLESS]`` set, every loop
    (x, y, z, roll, pitch, yaw) starts at its equilibrium at the measured state ``xm``.
    """
    if P[CAS_BUMPLESS] == 0.0 or Z[CASZ_STARTED] != 0.0:
        return
    cols = (ST_X, ST_Y, ST_Z, ST_PHI, ST_THETA, ST_PSI)
    for c in range(6):
        pid_start_kernel(P, CAS_PID + c * N_PID, Z, CASZ_PID + c * N_PIDS, xm[cols[c]])
    Z[CASZ_STARTED] = 1.0


@njit(cache=True, error_model="numpy", _nrt=False)
def _clip(a, lim):
    """``min(max(a, -lim), lim)`` with Python's semantics (NaN passes through)."""
    if -lim > a:
        a = -lim
    if lim < a:
        a = lim
    return a


@njit(cache=True, error_model="numpy", _nrt=False)
def tilt_setpoints(ax, ay, psi, sigma, g, tilt_max):
    """Roll and pitch set-points for desired world accelerations ``(ax, ay)``: the hover
    linearisation at heading ``psi`` inverted, each clipped to ``+-tilt_max`` (the kernel of
    :func:`quadlab.controllers.cascade.tilt_setpoints`, for the cascade and the model-based
    laws alike).
    """
    c = math.cos(psi)
    s = math.sin(psi)
    theta_d = _clip(sigma * (c * ax + s * ay) / g, tilt_max)
    phi_d = _clip(sigma * (s * ax - c * ay) / g, tilt_max)
    return phi_d, theta_d


@njit(cache=True, error_model="numpy", inline="always")
def _loop(P, Z, c, r, y):
    return pid_kernel(P, CAS_PID + c * N_PID, Z, CASZ_PID + c * N_PIDS, r, y)


@njit(cache=True, error_model="numpy", inline="always")
def _d_ff(P, c, v):
    """``(1 - c) Kd v``: the reference rate ``v`` in loop ``c``'s derivative, so that with
    the derivative on the measurement (c = 0) D acts on ``v_ref - v``.
    """
    po = CAS_PID + c * N_PID
    return (1.0 - P[po + PID_C]) * P[po + PID_KD] * v


@njit(cache=True, error_model="numpy", inline="always")
def position_commands(P, Z, xm, ref):
    """The x and y loops' accelerations (with their feed-forward when it is on)."""
    ax, _ = _loop(P, Z, 0, ref[REF_POS], xm[ST_X])
    ay, _ = _loop(P, Z, 1, ref[REF_POS + 1], xm[ST_Y])
    if P[CAS_FF] != 0.0:
        ax = ax + _d_ff(P, 0, ref[REF_VEL]) + ref[REF_ACC]
        ay = ay + _d_ff(P, 1, ref[REF_VEL + 1]) + ref[REF_ACC + 1]
    return ax, ay


@njit(cache=True, error_model="numpy", inline="always")
def altitude_command(P, Z, xm, ref):
    """The z loop's command beyond hover (with its feed-forward when it is on)."""
    uz, _ = _loop(P, Z, 2, ref[REF_POS + 2], xm[ST_Z])
    if P[CAS_FF] != 0.0:
        uz = uz + _d_ff(P, 2, ref[REF_VEL + 2]) + P[CAS_SIGMA] * P[CAS_M] * ref[REF_ACC + 2]
    return uz


@njit(cache=True, error_model="numpy", inline="always")
def thrust_and_attitude(P, Z, xm, ref, uz, phi_d, theta_d, u, att):
    """The rest of the cascade, from the altitude command ``uz`` and the attitude
    set-points: ``U1 = m g + uz`` (divided by the tilt when compensated), the roll, pitch
    and yaw loops into ``u``, the set-points into ``att``.
    """
    att[0] = phi_d
    att[1] = theta_d
    u1 = P[CAS_M] * P[CAS_G] + uz
    if P[CAS_TILT_COMP] != 0.0:
        tilt = math.cos(xm[ST_PHI]) * math.cos(xm[ST_THETA])
        if tilt < 0.5:
            tilt = 0.5
        u1 = u1 / tilt
    u[0] = u1
    u[1] = 0.0
    u[2] = 0.0
    u[3] = 0.0
    if P[CAS_ACTIVE + 3] == 1.0:
        u[1], _ = _loop(P, Z, 3, phi_d, xm[ST_PHI])
    if P[CAS_ACTIVE + 4] == 1.0:
        u[2], _ = _loop(P, Z, 4, theta_d, xm[ST_THETA])
    if P[CAS_ACTIVE + 5] == 1.0:
        u[3], _ = _loop(P, Z, 5, ref[REF_ATT + 2], xm[ST_PSI])


@njit(cache=True, error_model="numpy", _nrt=False)
def cascade_kernel(t, h, xm, om, ref, P, Z, u, att):
    """The cascade's command (loops x, y, z, roll, pitch, yaw in :data:`LOOPS` order)."""
    start_loops(P, Z, xm)
    phi_d = ref[REF_ATT]
    theta_d = ref[REF_ATT + 1]
    if P[CAS_ACTIVE] == 1.0:
        ax, ay = position_commands(P, Z, xm, ref)
        phi_d, theta_d = tilt_setpoints(ax, ay, xm[ST_PSI], P[CAS_SIGMA], P[CAS_G],
                                        P[CAS_TILT_MAX])
    uz = 0.0
    if P[CAS_ACTIVE + 2] == 1.0:
        uz = altitude_command(P, Z, xm, ref)
    thrust_and_attitude(P, Z, xm, ref, uz, phi_d, theta_d, u, att)
