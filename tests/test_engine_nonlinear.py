"""The compiled kernels of feedback linearisation, backstepping and sliding mode
(``quadlab._engine.ctrl_nonlinear``) agree with the Python classes' ``step``."""

import math

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab._engine import layout as L
from quadlab._engine.ctrl_nonlinear import backstepping_step, fl_step, smc_step
from quadlab.controllers import BUILTIN, Backstepping, FeedbackLinearization, SlidingMode
from quadlab.frames import IX
from quadlab.simulation.inputs import ReferenceSchedule, SimConfig
from quadlab.simulation.single import simulate_loop

V = Vehicle.preset("benigno2015")
#: a controller model with three different moments (the gyroscopic terms do not cancel)
V_ASYM = V.replace(Ixx=7.1e-3, Iyy=9.8e-3, Izz=15.2e-3, m=1.35, l=0.27)

KERNEL = {FeedbackLinearization: (fl_step, L.pack_fl, L.K_FL),
          Backstepping: (backstepping_step, L.pack_backstepping, L.K_BACKSTEPPING),
          SlidingMode: (smc_step, L.pack_smc, L.K_SMC)}

# name -> factory(vehicle, frame): defaults, both position options, non-default options
DESIGNS = {
    "fl": BUILTIN["fl"],
    "fl-attitude": lambda v, f: FeedbackLinearization(v, f),
    "fl-options": lambda v, f: FeedbackLinearization(
        v, f, attitude_bandwidth=7.5, altitude_bandwidth=1.7, damping=0.65, position=True,
        position_bandwidth=1.6, tilt_max=0.2),
    "fl-options-attitude": lambda v, f: FeedbackLinearization(
        v, f, attitude_bandwidth=20.0, altitude_bandwidth=4.2, damping=1.1),
    "backstepping": BUILTIN["backstepping"],
    "backstepping-attitude": lambda v, f: Backstepping(v, f),
    "backstepping-options": lambda v, f: Backstepping(
        v, f, c1=(6.0, 7.0, 4.0, 1.5), c2=(9.0, 11.0, 5.0, 2.2), position=True,
        position_bandwidth=0.7, tilt_max=0.5),
    "backstepping-options-attitude": lambda v, f: Backstepping(
        v, f, c1=(14.0, 13.0, 9.0, 3.5), c2=(15.0, 16.0, 8.0, 4.0)),
    "smc": BUILTIN["smc"],
    "smc-attitude": lambda v, f: SlidingMode(v, f),
    "smc-options": lambda v, f: SlidingMode(
        v, f, lam=(6.0, 7.0, 5.0, 1.5), k=(3.0, 4.0, 2.0, 1.0), eta=(8.0, 9.0, 6.0, 2.0),
        phi=(0.2, 0.01, 0.1, 0.05), position=True, position_bandwidth=1.3, tilt_max=0.3),
    "smc-options-attitude": lambda v, f: SlidingMode(
        v, f, lam=(10.0, 9.0, 6.0, 2.5), k=(7.0, 6.0, 3.0, 3.0), eta=(12.0, 11.0, 7.0, 4.0),
        phi=(0.02, 0.5, 0.03, 0.3)),
}
FRAMES = ["ENU", "NED"]


class _Table:
    """A 'trajectory' that returns the i-th row of given arrays at t = i h (any feed-forward)."""

    def __init__(self, h, ref):
        self.h, self.ref = h, ref

    def __call__(self, t):
        r = self.ref[int(round(t / self.h))]
        return r[0:3].copy(), r[6:9].copy(), r[9:12].copy(), float(r[5])


def _random_walk(frame, n=400, seed=0):
    """States around hover (angles up to about 80 deg, headings over several turns) and
    12-entry references (feed-forward included: used by a controller with a trajectory,
    zeroed for the kernel of one without, as the engine's set-point runs have it)."""
    rng = np.random.default_rng(seed + (0 if frame == "ENU" else 1))
    up = 1.0 if frame == "ENU" else -1.0
    xs = np.zeros((n, 12))
    refs = np.zeros((n, 12))
    x = np.zeros(12)
    x[IX.z] = 1.0 * up
    r = np.zeros(12)
    for i in range(n):
        x += rng.normal(0.0, 0.15, 12)
        x[[IX.phi, IX.theta]] = np.clip(x[[IX.phi, IX.theta]], -1.4, 1.4)  # clear of +-pi/2
        x[[IX.phid, IX.thetad, IX.psid]] = np.clip(x[[IX.phid, IX.thetad, IX.psid]], -6, 6)
        x[[IX.x, IX.y, IX.z]] = np.clip(x[[IX.x, IX.y, IX.z]], -5, 5)
        x[[IX.xd, IX.yd, IX.zd]] = np.clip(x[[IX.xd, IX.yd, IX.zd]], -4, 4)
        r += rng.normal(0.0, 0.1, 12)
        r[:3] = np.clip(r[:3], -5, 5)
        r[3:5] = np.clip(r[3:5], -0.6, 0.6)
        if rng.random() < 0.05:  # heading jumps of whole and half turns
            r[5] += rng.choice([-2 * math.pi, -math.pi, math.pi, 2 * math.pi])
        xs[i] = x
        refs[i] = r
    return xs, refs


def _closed_loop(ctrl, frame):
    """The states and references of an actual closed-loop run of ``ctrl``."""
    up = 1.0 if frame == "ENU" else -1.0
    if ctrl.position:
        steps = {"x": [(0.5, 1.0)], "y": [(1.0, -0.7)], "z": [(0.0, 0.5 * up)],
                 "psi": [(1.5, 2.5), (2.5, -3.0)]}
    else:
        steps = {"z": [(0.0, 0.5 * up)], "phi": [(0.5, 0.2), (1.5, -0.1)],
                 "theta": [(1.0, -0.25)], "psi": [(1.2, 2.8), (2.4, -2.9)]}
    res = simulate_loop(V, ctrl, ReferenceSchedule(steps=steps), frame=frame,
                        config=SimConfig(duration=3.0))
    assert res.ok
    refs = np.zeros((len(res.t), 12))
    refs[:, :6] = res.reference  # roll/pitch columns: the recorded set-points, not used
    return res.x, refs


def _compare(ctrl, xs, refs, t=None):
    """Python ``step`` and the kernel over a sequence, Z carried: (U, att) of each."""
    kernel, pack, kind = KERNEL[type(ctrl)]
    P = pack(ctrl)
    assert P.shape == (L.N_CP,) and P.dtype == np.float64 and P[L.CP_KIND] == kind
    Z = np.zeros(L.N_Z)
    if ctrl.trajectory is None:  # a set-point run: no feed-forward in ref
        refs = refs.copy()
        refs[:, L.REF_VEL:] = 0.0
    n = len(xs)
    t = np.arange(n) * 0.01 if t is None else t
    U_py, A_py = np.zeros((n, 4)), np.zeros((n, 2))
    U_nb, A_nb = np.zeros((n, 4)), np.zeros((n, 2))
    om = np.array([0.3, -0.2, 0.1])  # the kernels take the rates from the state, as the class
    u, att = np.zeros(4), np.zeros(2)
    ctrl.reset()
    for i in range(n):
        U_py[i] = ctrl.step(t[i], xs[i].copy(), refs[i, :6].copy())
        A_py[i] = ctrl.attitude_reference
        kernel(t[i], 0.01, xs[i], om, refs[i], P, Z, u, att)
        U_nb[i] = u
        A_nb[i] = att
    assert not np.any(Z)  # stateless
    return U_py, A_py, U_nb, A_nb


def _assert_agree(U_py, A_py, U_nb, A_nb):
    assert np.all(np.isfinite(U_py))
    scale = np.max(np.abs(U_py), axis=0)
    np.testing.assert_allclose(U_nb, U_py, rtol=1e-12, atol=1e-13 * float(np.max(scale)))
    for j in range(4):  # and per channel, relative to that channel's scale
        np.testing.assert_allclose(U_nb[:, j], U_py[:, j], rtol=1e-12, atol=1e-13 * scale[j])
    np.testing.assert_allclose(A_nb, A_py, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("design", sorted(DESIGNS))
def test_kernel_matches_step_on_a_random_walk(design, frame):
    ctrl = DESIGNS[design](V, frame)
    xs, refs = _random_walk(frame)
    _assert_agree(*_compare(ctrl, xs, refs))


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("design", sorted(DESIGNS))
def test_kernel_matches_step_with_feedforward(design, frame):
    """Nonzero REF_VEL / REF_ACC: the class takes them (and the position and heading) from
    its trajectory, the kernel from ref; they agree, and the feed-forward changes U."""
    ctrl = DESIGNS[design](V, frame)
    xs, refs = _random_walk(frame, seed=3)
    U0 = _compare(ctrl, xs, refs)[0]
    ctrl.trajectory = _Table(0.01, refs)
    out = _compare(ctrl, xs, refs)
    _assert_agree(*out)
    assert np.abs(out[0] - U0).max() > 1e-3


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("design", sorted(DESIGNS))
def test_kernel_matches_step_along_a_closed_loop_run(design, frame):
    ctrl = DESIGNS[design](V, frame)
    xs, refs = _closed_loop(ctrl, frame)
    assert len(xs) >= 300
    _assert_agree(*_compare(ctrl, xs, refs))


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("design", ["fl-options", "backstepping-options-attitude", "smc"])
def test_kernel_uses_the_controllers_own_vehicle_model(design, frame):
    ctrl = DESIGNS[design](V_ASYM, frame)
    P = KERNEL[type(ctrl)][1](ctrl)
    assert P[L.NL_MASS] == V_ASYM.m and P[L.NL_ARM] == V_ASYM.l and P[L.NL_G] == V_ASYM.g
    assert tuple(P[L.NL_INERTIA:L.NL_INERTIA + 3]) == (V_ASYM.Ixx, V_ASYM.Iyy, V_ASYM.Izz)
    assert P[L.NL_SIGMA] == (1.0 if frame == "ENU" else -1.0)
    xs, refs = _random_walk(frame, seed=7)
    _assert_agree(*_compare(ctrl, xs, refs))


def test_the_random_walk_reaches_the_branches():
    """The sequences exercise the tilt floor of U1, the tilt limit of the position loop,
    the heading unwrap and both sides of the sliding-mode boundary layer."""
    xs, refs = _random_walk("ENU")
    tilt = np.cos(xs[:, IX.phi]) * np.cos(xs[:, IX.theta])
    assert np.any(tilt < 0.2) and np.any(tilt > 0.9)
    assert np.any(np.abs(refs[:, 5] - xs[:, IX.psi]) > math.pi)
    ctrl = DESIGNS["fl"](V, "ENU")
    _, A, _, _ = _compare(ctrl, xs, refs)
    assert np.any(np.abs(A) == ctrl.tilt_max) and np.any(np.abs(A) < ctrl.tilt_max)
    smc = DESIGNS["smc-options-attitude"](V, "ENU")
    s = xs[:, IX.phid] + smc.lam[0] * (xs[:, IX.phi] - refs[:, 3])
    inside = np.abs(s) < smc.phi[0]
    assert np.any(inside) and np.any(~inside)


def test_a_changed_gain_changes_the_kernel_output():
    """The comparison is not vacuous: every packed gain reaches the command."""
    xs, refs = _random_walk("NED", n=200)
    for design in ("fl-options", "backstepping-options", "smc-options"):
        ctrl = DESIGNS[design](V, "NED")
        kernel, pack, _ = KERNEL[type(ctrl)]
        P0 = pack(ctrl)
        u0, u1, att = np.zeros(4), np.zeros(4), np.zeros(2)
        Z = np.zeros(L.N_Z)
        om = np.zeros(3)
        for off in range(L.NL_MASS, L.NL_N):
            if off in (L.NL_POSITION, L.NL_FF) or (type(ctrl) is not SlidingMode
                                                   and off >= L.NL_GAINS + 8):
                continue
            changed = False
            for factor in (0.5, 20.0):  # a limit may be inactive on one side
                P1 = P0.copy()
                P1[off] *= factor
                for i in range(len(xs)):
                    kernel(0.0, 0.01, xs[i], om, refs[i], P0, Z, u0, att)
                    kernel(0.0, 0.01, xs[i], om, refs[i], P1, Z, u1, att)
                    changed = changed or not np.array_equal(u0, u1)
            assert changed, (design, off)
