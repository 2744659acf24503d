"""Compiled kernels of the model-based nonlinear controllers (:mod:`quadlab.controllers.nonlinear`).

:func:`fl_step`, :func:`backstepping_step` and :func:`smc_step` are the laws of
:class:`~quadlab.controllers.FeedbackLinearization`, :class:`~quadlab.controllers.Backstepping`
and :class:`~quadlab.controllers.SlidingMode` (whose ``step`` calls them: the one place they
are written), in scalars with the engine's one kernel signature (:mod:`.layout`); their rows
are packed by :func:`.layout.pack_fl`, :func:`.layout.pack_backstepping` and
:func:`.layout.pack_smc`.

The kernels read ``ref[REF_POS:REF_POS + 3]``,
``ref[REF_ATT:REF_ATT + 3]`` and, with ``P[NL_FF]`` set, the feed-forward ``REF_VEL`` /
``REF_ACC`` (zero for a set-point): the position loop's ``a = a_ref + k_p (p_ref - p) + k_d
(v_ref - v)`` and the z axis's ``y_dot_d = v_ref_z``, ``y_dd_d = a_ref_z`` (the attitude
set-points are held between samples, ``y_dot_d = y_dd_d = 0``: their rates need the jerk).
The body rates are ``W(eta) eta_dot`` of the measured state, not ``om``. The controllers
keep no state: ``Z`` is not used. ``att`` receives the roll and pitch set-points (the classes'
``attitude_reference``).

The shared part (:func:`nl_errors`: the set-points and the errors ``e = y - y_d`` per axis
``[roll, pitch, yaw, z]``; :func:`nl_invert`: the model inversion) is written once; each
kernel adds only its per-axis law.
"""

from __future__ import annotations

import math

from numba import njit

from ..frames import IX
from .ctrl_cascade import tilt_setpoints
from .layout import (
    NL_ARM,
    NL_BS_C1,
    NL_BS_C2,
    NL_FF,
    NL_FL_KD,
    NL_FL_KP,
    NL_G,
    NL_INERTIA,
    NL_KD_POS,
    NL_KP_POS,
    NL_MASS,
    NL_POSITION,
    NL_SIGMA,
    NL_SMC_ETA,
    NL_SMC_K,
    NL_SMC_LAM,
    NL_SMC_PHI,
    NL_TILT_MAX,
    REF_ACC,
    REF_ATT,
    REF_POS,
    REF_VEL,
)

__all__ = ["fl_step", "backstepping_step", "smc_step", "nl_errors", "nl_z_rates", "nl_invert"]

# state indices (thesis order), frozen as compile-time constants
_X, _XD, _Y, _YD, _Z, _ZD = IX.x, IX.xd, IX.y, IX.yd, IX.z, IX.zd
_PHI, _PHID, _TH, _THD, _PSI, _PSID = IX.phi, IX.phid, IX.theta, IX.thetad, IX.psi, IX.psid


@njit(cache=True, error_model="numpy", _nrt=False)
def nl_errors(xm, ref, P, att):
    """The errors ``e = y - y_d`` of ``[roll, pitch, yaw, z]``; ``att`` gets the roll and
    pitch set-points (from the position loop if ``P[NL_POSITION]``, else from ``ref``).

    The yaw set-point is the reference heading unwrapped to within pi of the measured one.
    """
    phi_d = ref[REF_ATT]
    th_d = ref[REF_ATT + 1]
    if P[NL_POSITION] != 0.0:
        kp = P[NL_KP_POS]
        kd = P[NL_KD_POS]
        ax = kp * (ref[REF_POS] - xm[_X]) - kd * xm[_XD]
        ay = kp * (ref[REF_POS + 1] - xm[_Y]) - kd * xm[_YD]
        if P[NL_FF] != 0.0:  # a_ref + k_p (p_ref - p) + k_d (v_ref - v)
            ax = ax + kd * ref[REF_VEL] + ref[REF_ACC]
            ay = ay + kd * ref[REF_VEL + 1] + ref[REF_ACC + 1]
        phi_d, th_d = tilt_setpoints(ax, ay, xm[_PSI], P[NL_SIGMA], P[NL_G], P[NL_TILT_MAX])
    att[0] = phi_d
    att[1] = th_d
    d = ref[REF_ATT + 2] - xm[_PSI]
    psi_d = xm[_PSI] + math.atan2(math.sin(d), math.cos(d))
    return (xm[_PHI] - phi_d, xm[_TH] - th_d, xm[_PSI] - psi_d, xm[_Z] - ref[REF_POS + 2])


@njit(cache=True, error_model="numpy", _nrt=False)
def nl_z_rates(xm, ref, P):
    """The z axis's ``(e_dot, y_dd_d)``: ``(z_dot - v_ref_z, a_ref_z)`` with the
    feed-forward, ``(z_dot, 0)`` without.
    """
    if P[NL_FF] != 0.0:
        return xm[_ZD] - ref[REF_VEL + 2], ref[REF_ACC + 2]
    return xm[_ZD], 0.0


@njit(cache=True, error_model="numpy", _nrt=False)
def nl_invert(xm, v0, v1, v2, vz, P, u):
    """``u`` that gives ``eta_dd = (v0, v1, v2)`` and ``z_dd = vz`` on the row's model:

    ``tau = I (W v + W_dot eta_dot) + omega x I omega`` with ``omega = W eta_dot``,
    ``U1 = m (vz + sigma g) / (sigma max(cos phi cos theta, 0.2))``,
    ``U2 = tau_x / l``, ``U3 = tau_y / l``, ``U4 = tau_z``.
    """
    phi = xm[_PHI]
    th = xm[_TH]
    dphi = xm[_PHID]
    dth = xm[_THD]
    dpsi = xm[_PSID]
    cp = math.cos(phi)
    sp = math.sin(phi)
    ct = math.cos(th)
    st = math.sin(th)
    # W = [[1, 0, -st], [0, cp, ct sp], [0, -sp, ct cp]]
    w12 = ct * sp
    w22 = ct * cp
    wd0 = -ct * dth * dpsi
    wd1 = -sp * dphi * dth + (-st * sp * dth + ct * cp * dphi) * dpsi
    wd2 = -cp * dphi * dth + (-st * cp * dth - ct * sp * dphi) * dpsi
    o0 = dphi - st * dpsi
    o1 = cp * dth + w12 * dpsi
    o2 = -sp * dth + w22 * dpsi
    ixx = P[NL_INERTIA]
    iyy = P[NL_INERTIA + 1]
    izz = P[NL_INERTIA + 2]
    h0 = ixx * o0
    h1 = iyy * o1
    h2 = izz * o2
    tau0 = ixx * (v0 - st * v2 + wd0) + (o1 * h2 - o2 * h1)
    tau1 = iyy * (cp * v1 + w12 * v2 + wd1) + (o2 * h0 - o0 * h2)
    tau2 = izz * (-sp * v1 + w22 * v2 + wd2) + (o0 * h1 - o1 * h0)
    tilt = cp * ct
    if 0.2 > tilt:  # as Python's max(cp ct, 0.2), NaN passing through
        tilt = 0.2
    sigma = P[NL_SIGMA]
    u[0] = P[NL_MASS] * (vz + sigma * P[NL_G]) / (sigma * tilt)
    u[1] = tau0 / P[NL_ARM]
    u[2] = tau1 / P[NL_ARM]
    u[3] = tau2


@njit(cache=True, error_model="numpy", _nrt=False)
def _fl_axis(P, i, e, ed):
    return -P[NL_FL_KD + i] * ed - P[NL_FL_KP + i] * e


@njit(cache=True, error_model="numpy", _nrt=False)
def _bs_axis(P, i, e, ed):
    c1 = P[NL_BS_C1 + i]
    e1 = -e  # y_d - y
    e2 = ed - c1 * e1  # y_dot - alpha, alpha = y_dot_d + c1 e1 (ed = y_dot - y_dot_d)
    return c1 * (-ed) + e1 - P[NL_BS_C2 + i] * e2


@njit(cache=True, error_model="numpy", _nrt=False)
def _smc_axis(P, i, e, ed):
    lam = P[NL_SMC_LAM + i]
    s = ed + lam * e
    r = s / P[NL_SMC_PHI + i]
    if r < -1.0:
        r = -1.0
    elif r > 1.0:
        r = 1.0
    return -lam * ed - P[NL_SMC_K + i] * r - P[NL_SMC_ETA + i] * s


@njit(cache=True, error_model="numpy", _nrt=False)
def fl_step(t, h, xm, om, ref, P, Z, u, att):
    """Feedback linearisation: ``v = -k_d e_dot - k_p e`` per axis, then the inversion."""
    e0, e1, e2, e3 = nl_errors(xm, ref, P, att)
    zd, zdd = nl_z_rates(xm, ref, P)
    nl_invert(xm, _fl_axis(P, 0, e0, xm[_PHID]), _fl_axis(P, 1, e1, xm[_THD]),
              _fl_axis(P, 2, e2, xm[_PSID]), _fl_axis(P, 3, e3, zd) + zdd, P, u)


@njit(cache=True, error_model="numpy", _nrt=False)
def backstepping_step(t, h, xm, om, ref, P, Z, u, att):
    """Backstepping: ``v = -c1 e_dot + e1 - c2 e2`` per axis, then the inversion."""
    e0, e1, e2, e3 = nl_errors(xm, ref, P, att)
    zd, zdd = nl_z_rates(xm, ref, P)
    nl_invert(xm, _bs_axis(P, 0, e0, xm[_PHID]), _bs_axis(P, 1, e1, xm[_THD]),
              _bs_axis(P, 2, e2, xm[_PSID]), _bs_axis(P, 3, e3, zd) + zdd, P, u)


@njit(cache=True, error_model="numpy", _nrt=False)
def smc_step(t, h, xm, om, ref, P, Z, u, att):
    """Sliding mode: ``v = -lam e_dot - k sat(s / phi) - eta s`` per axis, then the inversion."""
    e0, e1, e2, e3 = nl_errors(xm, ref, P, att)
    zd, zdd = nl_z_rates(xm, ref, P)
    nl_invert(xm, _smc_axis(P, 0, e0, xm[_PHID]), _smc_axis(P, 1, e1, xm[_THD]),
              _smc_axis(P, 2, e2, xm[_PSID]), _smc_axis(P, 3, e3, zd) + zdd, P, u)
