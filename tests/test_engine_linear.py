"""The compiled LQR/LQI and LQG kernels (quadlab._engine.ctrl_linear) against the classes."""

import math

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab._engine import layout as L
from quadlab._engine.ctrl_linear import lqg_step, lqr_step
from quadlab.controllers import BUILTIN, LQGController, LQRController
from quadlab.simulation.inputs import ReferenceSchedule, SimConfig
from quadlab.simulation.single import simulate_loop

V = Vehicle.preset("benigno2015")
RTOL = 1e-12
N_STATES = 320

Q12 = (0.8, 2.0, 0.8, 2.0, 0.4, 1.5, 0.2, 2.0, 0.2, 2.0, 0.7, 2.5)
CASES = {
    "lqr-builtin": lambda f: BUILTIN["lqr"](V, f),
    "lqr-no-integral": lambda f: LQRController(V, f, integral=False),
    "lqr-custom-QR": lambda f: LQRController(
        V, f, Q=[1.0 / m**2 for m in Q12 + (0.3, 0.8)], R=np.diag([0.05, 0.4, 0.4, 3.0])),
    "lqr-custom-h": lambda f: LQRController(V, f, R=[0.1, 0.2, 0.3, 2.0], h=0.02),
    "lqr-no-integral-custom": lambda f: LQRController(
        V, f, integral=False, Q=[1.0 / m**2 for m in Q12], R=[0.05, 0.3, 0.3, 2.0]),
    "lqg-builtin": lambda f: BUILTIN["lqg"](V, f),
    "lqg-options": lambda f: LQGController(
        V, f, measurement_std=(0.02, 0.03, 0.01, 0.004, 0.003, 0.002, 0.02, 0.01, 0.03),
        process_std=(0.02, 0.01, 0.03, 0.1, 0.08, 0.02), integral=False,
        Q=[1.0 / m**2 for m in Q12], R=[0.05, 0.3, 0.3, 2.0]),
    "lqg-options-h": lambda f: LQGController(
        V, f, process_std=(0.05, 0.05, 0.02, 0.2, 0.2, 0.01), h=0.02,
        R=[0.1, 0.2, 0.3, 2.0]),
}


class _Table:
    """A 'trajectory' that returns the i-th row of given arrays at t = i h (any feed-forward)."""

    def __init__(self, h, ref):
        self.h, self.ref = h, ref

    def __call__(self, t):
        r = self.ref[int(round(t / self.h))]
        return r[0:3].copy(), r[6:9].copy(), r[9:12].copy(), float(r[5])


def _is_lqg(ctrl):
    return isinstance(ctrl, LQGController)


def _lqr_of(ctrl):
    return ctrl.lqr if _is_lqg(ctrl) else ctrl


def _pack(ctrl):
    return L.pack_lqg(ctrl) if _is_lqg(ctrl) else L.pack_lqr(ctrl)


def _state(ctrl):
    """The Python controller's state in the kernel's Z layout (the comparable entries)."""
    if _is_lqg(ctrl):
        return np.concatenate([ctrl.lqr.xi, [1.0 if ctrl._started else 0.0], ctrl.x_hat])
    return ctrl.xi.copy()


def _walk(seed, n=N_STATES, frame="ENU"):
    """States (n, 12) and references (n, 12) of a seeded random walk around hover.

    The heading wanders over several turns and the heading references jump across +-pi;
    the references carry feed-forward (used by a controller with a trajectory, zeroed for
    the kernel of one without, as the engine's set-point runs have it) and roll/pitch
    values, which the controllers ignore.
    """
    rng = np.random.default_rng(seed)
    up = 1.0 if frame == "ENU" else -1.0
    X = np.zeros((n, 12))
    x = np.zeros(12)
    x[4] = up
    for i in range(n):
        x[[0, 2, 4]] += rng.normal(0.0, 0.05, 3)
        x[[1, 3, 5]] = 0.9 * x[[1, 3, 5]] + rng.normal(0.0, 0.2, 3)
        x[[6, 8]] = 0.9 * x[[6, 8]] + rng.normal(0.0, 0.05, 2)
        x[10] += rng.normal(0.0, 0.4)
        x[[7, 9, 11]] = rng.normal(0.0, 0.5, 3)
        X[i] = x
    ref = np.zeros((n, L.N_REF))
    ref[:, L.REF_POS:L.REF_POS + 3] = X[:, [0, 2, 4]] + rng.normal(0.0, 0.5, (n, 3))
    ref[:, L.REF_ATT:L.REF_ATT + 2] = rng.normal(0.0, 0.2, (n, 2))
    ref[:, L.REF_ATT + 2] = rng.uniform(-4.0, 4.0, n)
    ref[:, L.REF_VEL:] = rng.normal(0.0, 1.0, (n, 6))
    return X, ref


def _closed_loop(ctrl, frame):
    """States and references (12, zero feed-forward) at the control instants of a closed-loop
    run of the Python controller: a step in x, y, z and a heading turn through pi.
    """
    up = 1.0 if frame == "ENU" else -1.0
    refs = ReferenceSchedule(steps={"x": [(0.0, 1.0)], "y": [(0.5, -0.7)],
                                    "z": [(0.0, 0.8 * up)], "psi": [(1.0, 2.5), (2.5, -2.8)]})
    h = _lqr_of(ctrl).h  # the controller runs at its design rate
    config = SimConfig(duration=400 * h, control_hz=1.0 / h)
    res = simulate_loop(V, ctrl, refs, frame=frame, config=config)
    assert res.ok, res.message
    X = res.x[:-1:config.n_sub][:config.n_ctrl]
    ref = np.zeros((len(X), L.N_REF))
    ref[:, :6] = res.reference[:-1:config.n_sub][:config.n_ctrl]
    assert len(X) >= 300
    return X, ref


def _run_both(ctrl, X, ref):
    """Python step and kernel over the same sequence (the kernel's Z carried)."""
    P = _pack(ctrl)
    kernel = lqg_step if _is_lqg(ctrl) else lqr_step
    n_z = L.N_LQG_Z if _is_lqg(ctrl) else L.N_LQR_Z
    if _lqr_of(ctrl).trajectory is None:  # a set-point run: no feed-forward in ref
        ref = ref.copy()
        ref[:, L.REF_VEL:] = 0.0
    ctrl.reset()
    Z = np.zeros(L.N_Z)
    Up, Uk, Ak, Sp, Sk = [], [], [], [], []
    for i in range(len(X)):
        t = i * _lqr_of(ctrl).h
        Up.append(np.asarray(ctrl.step(t, X[i].copy(), ref[i, :6].copy()), dtype=float))
        u = np.full(4, np.nan)
        att = np.full(2, np.nan)
        kernel(t, 0.01, np.ascontiguousarray(X[i]), np.zeros(3), np.ascontiguousarray(ref[i]),
               P, Z, u, att)
        assert not Z[n_z:].any(), "the kernel wrote beyond its state row"
        Uk.append(u)
        Ak.append(att)
        Sp.append(_state(ctrl))
        Sk.append(Z[:len(Sp[-1])].copy())
    return np.array(Up), np.array(Uk), np.array(Ak), np.array(Sp), np.array(Sk)


def _check(ctrl, X, ref):
    Up, Uk, Ak, Sp, Sk = _run_both(ctrl, X, ref)
    scale = np.max(np.abs(Up))
    np.testing.assert_allclose(Uk, Up, rtol=RTOL, atol=1e-13 * scale)
    np.testing.assert_array_equal(Ak, ref[:, L.REF_ATT:L.REF_ATT + 2])
    np.testing.assert_allclose(Sk, Sp, rtol=RTOL, atol=1e-13 * (1.0 + np.max(np.abs(Sp))))
    return Up, Sp


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_kernel_equals_the_class_on_a_random_walk(case, frame):
    ctrl = CASES[case](frame)
    X, ref = _walk(7 + len(case), frame=frame)
    Up, Sp = _check(ctrl, X, ref)
    # the sequence exercises the law: commands far from hover, integrators that move
    assert np.ptp(Up[:, 1:], axis=0).min() > 0.01
    if _lqr_of(ctrl).design.integral:
        assert np.abs(Sp[:, :2]).max() > 0.01


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_kernel_equals_the_class_with_feedforward(case, frame):
    """Nonzero REF_VEL / REF_ACC: the class takes them (and the position and heading) from
    its trajectory, the kernel from ref; they agree, and the feed-forward changes U."""
    X, ref = _walk(17 + len(case), frame=frame)
    ctrl = CASES[case](frame)
    Up0, _ = _check(ctrl, X, ref)
    _lqr_of(ctrl).trajectory = _Table(_lqr_of(ctrl).h, ref)
    Up, _ = _check(ctrl, X, ref)
    assert np.abs(Up - Up0).max() > 0.01


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_kernel_equals_the_class_on_its_closed_loop(case, frame):
    ctrl = CASES[case](frame)
    X, ref = _closed_loop(ctrl, frame)
    _check(ctrl, X, ref)


@pytest.mark.parametrize("case", ["lqr-builtin", "lqg-builtin", "lqg-options"])
def test_zero_state_is_a_reset_controller(case):
    """After a run, a zero Z gives what the reset class gives (its first-step behaviour),
    and differs from the carried Z (the state is used).
    """
    ctrl = CASES[case]("ENU")
    X, ref = _walk(3)
    ref[:, L.REF_VEL:] = 0.0  # a set-point run (the class has no trajectory)
    P = _pack(ctrl)
    kernel = lqg_step if _is_lqg(ctrl) else lqr_step
    Z = np.zeros(L.N_Z)
    u, att = np.zeros(4), np.zeros(2)
    ctrl.reset()
    for i in range(50):
        ctrl.step(0.0, X[i], ref[i, :6])
        kernel(0.0, 0.01, X[i], np.zeros(3), ref[i], P, Z, u, att)
    carried = u.copy()
    kernel(0.0, 0.01, X[50], np.zeros(3), ref[50], P, Z, carried, att)
    ctrl.reset()
    fresh = np.asarray(ctrl.step(0.0, X[50], ref[50, :6]), dtype=float)
    Z0 = np.zeros(L.N_Z)
    kernel(0.0, 0.01, X[50], np.zeros(3), ref[50], P, Z0, u, att)
    np.testing.assert_allclose(u, fresh, rtol=RTOL, atol=1e-13 * np.abs(fresh).max())
    np.testing.assert_allclose(Z0[:len(_state(ctrl))], _state(ctrl), rtol=RTOL, atol=1e-15)
    assert np.abs(carried - fresh).max() > 1e-3


def test_lqg_first_step_starts_the_estimate_at_the_measurement():
    ctrl = LQGController(V)
    P = L.pack_lqg(ctrl)
    x = np.arange(1.0, 13.0) * 0.01
    ref = np.zeros(L.N_REF)
    Z = np.zeros(L.N_Z)
    u, att = np.zeros(4), np.zeros(2)
    lqg_step(0.0, 0.01, x, np.zeros(3), ref, P, Z, u, att)
    assert Z[L.LQG_Z_STARTED] == 1.0
    # the first command is the LQI law on the measured states with zero velocities
    xs = x.copy()
    xs[[1, 3, 5]] = 0.0
    lqr = LQRController(V)
    np.testing.assert_allclose(u, lqr.step(0.0, xs, ref[:6]), rtol=RTOL, atol=1e-14)


def test_packed_rows_fit_and_carry_their_kind():
    assert L.N_LQG_P <= L.N_CP and L.N_LQG_Z <= L.N_Z
    lqr, lqg = LQRController(V, integral=False), LQGController(V, "NED")
    P, Pg = L.pack_lqr(lqr), L.pack_lqg(lqg)
    assert P.shape == Pg.shape == (L.N_CP,) and P.dtype == Pg.dtype == np.float64
    assert P[L.CP_KIND] == L.K_LQR and Pg[L.CP_KIND] == L.K_LQG
    assert P[L.LQR_INTEGRAL] == 0.0 and Pg[L.LQR_INTEGRAL] == 1.0
    K = P[L.LQR_K:L.LQR_K + 4 * L.LQR_NK].reshape(4, L.LQR_NK)
    np.testing.assert_array_equal(K[:, :12], lqr.design.K)
    assert not K[:, 12:].any()
    np.testing.assert_array_equal(Pg[L.LQG_MEAS:L.LQG_MEAS + 9], (0, 2, 4, 6, 8, 10, 7, 9, 11))
    assert math.isclose(Pg[L.LQR_U0], V.m * V.g)


def test_pack_lqg_rejects_a_measurement_that_is_not_a_selection():
    ctrl = LQGController(V)
    ctrl.Cm = ctrl.Cm * 2.0
    with pytest.raises(ValueError, match="Cm must select"):
        L.pack_lqg(ctrl)
