"""The compiled SE(3) kernel (quadlab._engine.ctrl_se3) against GeometricController.step."""

import math

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab._engine import layout as L
from quadlab._engine.ctrl_se3 import se3_step
from quadlab.controllers import GeometricController
from quadlab.frames import euler_rates_matrix
from quadlab.simulation.trajectory import Circle

V = Vehicle.preset("benigno2015")
RTOL = 1e-12
N_STATES = 320

GAINS = {
    "default": {},
    "custom": {"position_bandwidth": 3.3, "attitude_bandwidth": 22.0, "damping": 0.55,
               "attitude_damping": 1.3},
}


class _Table:
    """A 'trajectory' that returns the i-th row of given arrays at t = i h (any feed-forward)."""

    def __init__(self, h, p, v, a, psi):
        self.h, self.p, self.v, self.a, self.psi = h, p, v, a, psi

    def __call__(self, t):
        i = int(round(t / self.h))
        return self.p[i].copy(), self.v[i].copy(), self.a[i].copy(), float(self.psi[i])


def _walk(seed, n=N_STATES, frame="ENU"):
    """States (n, 12), body rates (n, 3), references (n, 12) of a seeded random walk.

    The attitudes wander over several turns of roll and yaw and the whole pitch range;
    some states sit at, or within 1e-9 rad of, pitch +-90 deg.
    """
    rng = np.random.default_rng(seed)
    up = 1.0 if frame == "ENU" else -1.0
    X = np.zeros((n, 12))
    om = np.zeros((n, 3))
    x = np.zeros(12)
    x[4] = up
    for i in range(n):
        x[[0, 2, 4]] += rng.normal(0.0, 0.3, 3)
        x[[1, 3, 5]] = 0.8 * x[[1, 3, 5]] + rng.normal(0.0, 1.0, 3)
        x[6] += rng.normal(0.0, 0.6)
        x[8] = float(np.clip(x[8] + rng.normal(0.0, 0.5), -math.pi / 2, math.pi / 2))
        x[10] += rng.normal(0.0, 0.6)
        x[[7, 9, 11]] = rng.normal(0.0, 4.0, 3)
        X[i] = x
        om[i] = rng.normal(0.0, 8.0, 3)
    # pitch at and next to +-90 deg, with large given body rates (a spin through the pole)
    for k, th in enumerate((math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-9, -math.pi / 2 + 1e-9,
                            math.pi / 2 - 1e-4, 1.5)):
        X[3 + 6 * k, 8] = th
        om[3 + 6 * k] = (25.0, -3.0, 2.0)
    ref = np.zeros((n, L.N_REF))
    ref[:, L.REF_POS:L.REF_POS + 3] = X[:, [0, 2, 4]] + rng.normal(0.0, 2.0, (n, 3))
    ref[:, L.REF_ATT:L.REF_ATT + 2] = rng.normal(0.0, 0.3, (n, 2))
    ref[:, L.REF_ATT + 2] = rng.uniform(-4.0, 4.0, n)
    return X, om, ref


def _kernel(ctrl, t, x, om, ref, fn=se3_step):
    P = L.pack_se3(ctrl)
    Z = np.zeros(L.N_Z)
    u = np.full(4, np.nan)
    att = np.full(2, np.nan)
    fn(float(t), 0.01, np.ascontiguousarray(x, dtype=float), np.asarray(om, dtype=float),
       np.asarray(ref, dtype=float), P, Z, u, att)
    assert not Z.any(), "the SE(3) kernel has no state"
    return u, att


def _assert_agree(U_kernel, U_py):
    U_kernel, U_py = np.asarray(U_kernel), np.asarray(U_py)
    assert np.all(np.isfinite(U_py))
    scale = np.abs(U_py).max(axis=0)  # per input: the command scale of this run
    np.testing.assert_allclose(U_kernel, U_py, rtol=RTOL, atol=1e-13 * scale.max())
    for j in range(4):
        np.testing.assert_allclose(U_kernel[:, j], U_py[:, j], rtol=RTOL, atol=1e-12 * scale[j])


# ------------------------------------------------------------------ packing
def test_pack_se3_row():
    ctrl = GeometricController(V, "NED", **GAINS["custom"])
    P = L.pack_se3(ctrl)
    assert P.dtype == np.float64 and P.shape == (L.N_CP,)
    assert P[L.CP_KIND] == L.K_SE3
    assert (P[L.SE3_M], P[L.SE3_G], P[L.SE3_SIGMA], P[L.SE3_L]) == (V.m, V.g, -1.0, V.l)
    np.testing.assert_array_equal(P[L.SE3_J:L.SE3_J + 3], [V.Ixx, V.Iyy, V.Izz])
    assert (P[L.SE3_KX], P[L.SE3_KV]) == (ctrl.kx, ctrl.kv)
    np.testing.assert_array_equal(P[L.SE3_KR:L.SE3_KR + 3], ctrl.kR)
    np.testing.assert_array_equal(P[L.SE3_KW:L.SE3_KW + 3], ctrl.kW)
    assert not P[L.N_SE3:].any()
    offsets = [L.SE3_M, L.SE3_G, L.SE3_SIGMA, L.SE3_L, *range(L.SE3_J, L.SE3_J + 3), L.SE3_KX,
               L.SE3_KV, *range(L.SE3_KR, L.SE3_KR + 3), *range(L.SE3_KW, L.SE3_KW + 3)]
    assert len(set(offsets)) == len(offsets) and max(offsets) < L.N_SE3 <= L.N_CP
    assert L.CP_KIND not in offsets
    assert L.pack_se3(GeometricController(V, "ENU"))[L.SE3_SIGMA] == 1.0


@pytest.mark.parametrize("output", ["rates", "rotors"])
def test_pack_se3_refuses_other_command_levels(output):
    with pytest.raises(ValueError, match="inputs"):
        L.pack_se3(GeometricController(V, output=output))


# ------------------------------------------------------------------ agreement
@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("gains", sorted(GAINS))
def test_kernel_matches_python_with_given_body_rates(frame, gains):
    ctrl = GeometricController(V, frame, **GAINS[gains])
    X, om, ref = _walk(1 + (frame == "NED") + 2 * (gains == "custom"), frame=frame)
    h = 0.01
    U_py = np.array([ctrl.step(i * h, X[i], ref[i, :6], omega=om[i]) for i in range(len(X))])
    U_k = np.empty_like(U_py)
    for i in range(len(X)):
        U_k[i], att = _kernel(ctrl, i * h, X[i], om[i], ref[i])
        np.testing.assert_array_equal(att, ref[i, L.REF_ATT:L.REF_ATT + 2])
    _assert_agree(U_k, U_py)
    # large attitudes and the pole are really in the sample, and the commands are not trivial
    assert np.abs(X[:, 8]).max() == math.pi / 2 and np.ptp(X[:, 6]) > 2 * math.pi
    assert np.all(np.abs(U_py).max(axis=0) > 1e-3)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("gains", sorted(GAINS))
def test_kernel_matches_python_with_euler_rates(frame, gains):
    """``omega=None`` in Python (``W(eta) eta_dot``) against that ``om`` given to the kernel."""
    ctrl = GeometricController(V, frame, **GAINS[gains])
    X, _, ref = _walk(11 + (frame == "NED") + 2 * (gains == "custom"), frame=frame)
    U_py = np.array([ctrl.step(0.0, X[i], ref[i, :6]) for i in range(len(X))])
    U_k = np.array([
        _kernel(ctrl, 0.0, X[i], euler_rates_matrix(X[i, 6], X[i, 8]) @ X[i, [7, 9, 11]],
                ref[i])[0]
        for i in range(len(X))])
    _assert_agree(U_k, U_py)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("gains", sorted(GAINS))
def test_kernel_matches_python_with_random_feed_forward(frame, gains):
    """Arbitrary v_d, a_d, psi_d through the trajectory path of the class and ref of the kernel."""
    rng = np.random.default_rng(21 + (frame == "NED"))
    X, om, ref = _walk(31 + (frame == "NED") + 2 * (gains == "custom"), frame=frame)
    ref[:, L.REF_VEL:L.REF_VEL + 3] = rng.normal(0.0, 2.0, (len(X), 3))
    ref[:, L.REF_ACC:L.REF_ACC + 3] = rng.normal(0.0, 5.0, (len(X), 3))
    h = 0.01
    table = _Table(h, ref[:, L.REF_POS:L.REF_POS + 3], ref[:, L.REF_VEL:L.REF_VEL + 3],
                   ref[:, L.REF_ACC:L.REF_ACC + 3], ref[:, L.REF_ATT + 2])
    ctrl = GeometricController(V, frame, trajectory=table, **GAINS[gains])
    U_py = np.array([ctrl.step(i * h, X[i], np.zeros(6), omega=om[i]) for i in range(len(X))])
    U_k = np.array([_kernel(ctrl, i * h, X[i], om[i], ref[i])[0] for i in range(len(X))])
    _assert_agree(U_k, U_py)
    # the feed-forward matters: without it the kernel's commands differ
    ref0 = ref.copy()
    ref0[:, L.REF_VEL:] = 0.0
    U_0 = np.array([_kernel(ctrl, i * h, X[i], om[i], ref0[i])[0] for i in range(len(X))])
    assert np.abs(U_0 - U_py).max() > 1e-3


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_feedforward_off_drops_v_d_and_a_d(frame):
    """``feedforward=False``: the class keeps the trajectory's position and heading and drops
    its velocity and acceleration; the kernel (SE3_FF = 0) ignores ref[REF_VEL:]."""
    rng = np.random.default_rng(5)
    X, om, ref = _walk(51 + (frame == "NED"), n=80, frame=frame)
    ref[:, L.REF_VEL:L.REF_VEL + 6] = rng.normal(0.0, 2.0, (len(X), 6))
    h = 0.01
    table = _Table(h, ref[:, L.REF_POS:L.REF_POS + 3], ref[:, L.REF_VEL:L.REF_VEL + 3],
                   ref[:, L.REF_ACC:L.REF_ACC + 3], ref[:, L.REF_ATT + 2])
    ctrl = GeometricController(V, frame, trajectory=table, feedforward=False)
    assert L.pack_se3(ctrl)[L.SE3_FF] == 0.0
    U_py = np.array([ctrl.step(i * h, X[i], np.zeros(6), omega=om[i]) for i in range(len(X))])
    U_k = np.array([_kernel(ctrl, i * h, X[i], om[i], ref[i])[0] for i in range(len(X))])
    _assert_agree(U_k, U_py)
    ref0 = ref.copy()
    ref0[:, L.REF_VEL:] = 0.0
    plain = GeometricController(V, frame)
    U_0 = np.array([_kernel(plain, 0.0, X[i], om[i], ref0[i])[0] for i in range(len(X))])
    np.testing.assert_array_equal(U_k, U_0)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("gains", sorted(GAINS))
def test_kernel_matches_python_on_a_circle(frame, gains):
    up = 1.0 if frame == "ENU" else -1.0
    circle = Circle(radius=1.0, period=10.0, z=up, ramp=3.0, psi=0.4)
    ctrl = GeometricController(V, frame, trajectory=circle, **GAINS[gains])
    X, om, _ = _walk(41 + (frame == "NED"), frame=frame)
    h = 0.02  # 6.4 s: through the ramp and onto the circle
    U_py, U_k = [], []
    for i in range(len(X)):
        t = i * h
        p_d, v_d, a_d, psi_d = circle(t)
        ref = np.zeros(L.N_REF)
        ref[L.REF_POS:L.REF_POS + 3] = p_d
        ref[L.REF_ATT + 2] = psi_d
        ref[L.REF_VEL:L.REF_VEL + 3] = v_d
        ref[L.REF_ACC:L.REF_ACC + 3] = a_d
        U_py.append(ctrl.step(t, X[i], np.zeros(6), omega=om[i]))
        U_k.append(_kernel(ctrl, t, X[i], om[i], ref)[0])
    _assert_agree(U_k, U_py)


def test_the_comparison_can_fail():
    """A wrong parameter (one attitude gain 1e-9 off) is caught at this tolerance."""
    ctrl = GeometricController(V, "ENU")
    X, om, ref = _walk(5, n=40)
    U_py = np.array([ctrl.step(0.0, X[i], ref[i, :6], omega=om[i]) for i in range(len(X))])
    P = L.pack_se3(ctrl)
    P[L.SE3_KR + 1] *= 1.0 + 1e-9
    U_k = np.empty_like(U_py)
    for i in range(len(X)):
        se3_step(0.0, 0.01, X[i], om[i], ref[i], P, np.zeros(L.N_Z), U_k[i], np.zeros(2))
    with pytest.raises(AssertionError):
        _assert_agree(U_k, U_py)


def test_interpreted_kernel_matches_compiled():
    """The kernel's Python function (as under NUMBA_DISABLE_JIT=1) gives the same U."""
    ctrl = GeometricController(V, "NED", **GAINS["custom"])
    X, om, ref = _walk(7, n=60, frame="NED")
    U_c = np.array([_kernel(ctrl, 0.0, X[i], om[i], ref[i])[0] for i in range(len(X))])
    U_i = np.array([_kernel(ctrl, 0.0, X[i], om[i], ref[i], fn=se3_step.py_func)[0]
                    for i in range(len(X))])
    _assert_agree(U_c, U_i)
