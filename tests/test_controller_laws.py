"""The laws of the built-in controllers, each written once in its compiled kernel: closed
forms, invariants and values computed by hand, through the classes' ``step`` (which calls
the kernel) and the packed rows the engine flies."""

import math

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab._engine import layout as L
from quadlab._engine.control import control_step, pack_controller
from quadlab.controllers import (
    Backstepping,
    FeedbackLinearization,
    GeometricController,
    LQGController,
)
from quadlab.errors import InputError
from quadlab.frames import rotation_matrix
from quadlab.mixer import mixing_matrix

V = Vehicle.preset("benigno2015")
FRAMES = ("ENU", "NED")


def _kernel(ctrl, x, ref=None, Z=None, om=None):
    """One call of the controller's packed kernel: ``(u, att, Z)``."""
    P = pack_controller(ctrl)
    Z = np.zeros(L.N_Z) if Z is None else Z
    r = np.zeros(L.N_REF) if ref is None else np.asarray(ref, dtype=float)
    u, att = np.full(4, np.nan), np.full(2, np.nan)
    control_step(0.0, 0.01, np.asarray(x, dtype=float), np.zeros(3) if om is None else om, r, P,
                 Z, u, att)
    return u, att, Z


def _hover(frame):
    x = np.zeros(12)
    x[4] = 1.0 if frame == "ENU" else -1.0
    return x


# ---------------------------------------------------------------- the four oddities
@pytest.mark.parametrize("frame", FRAMES)
def test_lqg_predicts_with_the_command_the_rotors_can_give(frame):
    """A set-point 50 m away asks for more thrust than the rotors have: the predictor steps
    x_hat with the command clipped rotor by rotor (``rotor_limits``, the default), the
    applied one under the rotor model; ``rotor_limits=False`` with the command computed."""
    x = _hover(frame)
    ref = np.zeros(L.N_REF)
    ref[2] = x[4] + (50.0 if frame == "ENU" else -50.0)
    got = {}
    for limits in (True, False):
        ctrl = LQGController(V, frame, rotor_limits=limits)
        u, _, Z = _kernel(ctrl, x, ref)
        got[limits] = Z[L.LQG_Z_XHAT:L.LQG_Z_XHAT + 12].copy()
        M = mixing_matrix(V, frame)
        w2 = np.linalg.solve(M, u)
        assert w2.max() > V.w_max**2  # the command saturates
        applied = M @ np.clip(w2, V.w_min**2, V.w_max**2) if limits else u
        # x_hat starts at the measurement (y - Cm x_hat = 0): x_hat+ = Ad x + Bd (u - u0)
        want = ctrl.Ad @ x + ctrl.Bd @ (applied - ctrl.u0)
        np.testing.assert_allclose(got[limits], want, rtol=1e-12, atol=1e-12)
    assert abs(got[True][5] - got[False][5]) > 1e-3  # the predicted climb rate


def test_lqg_below_the_rotor_limits_is_unchanged_by_them():
    x = _hover("ENU")
    ref = np.zeros(L.N_REF)
    ref[2] = 1.1
    a = _kernel(LQGController(V, rotor_limits=True), x, ref)[2]
    b = _kernel(LQGController(V, rotor_limits=False), x, ref)[2]
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("damping", [0.5, 0.7, 1.2])
def test_fl_damping_reaches_its_position_loop(damping):
    fl = FeedbackLinearization(V, position=True, position_bandwidth=1.5, damping=damping)
    assert fl.kd_pos == pytest.approx(2 * damping * 1.5) and fl.kp_pos == pytest.approx(2.25)
    assert pack_controller(fl)[L.NL_KD_POS] == fl.kd_pos
    fl = FeedbackLinearization(V, damping=damping, position_damping=0.9)
    assert fl.kd_pos == pytest.approx(1.8)  # unless the position loop's own is given
    # the other model-based laws keep the position loop's default
    assert Backstepping(V, position_bandwidth=1.5).kd_pos == pytest.approx(2 * 0.9 * 1.5)


@pytest.mark.parametrize("field", ["attitude_bandwidth", "altitude_bandwidth", "damping",
                                   "position_bandwidth", "position_damping"])
@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, "3"])
def test_fl_refuses_a_bandwidth_or_damping_that_is_not_positive(field, bad):
    with pytest.raises(InputError, match=f"FeedbackLinearization: {field} must be"):
        FeedbackLinearization(V, **{field: bad})


@pytest.mark.parametrize("frame", FRAMES)
def test_se3_asked_for_no_force_keeps_its_attitude(frame):
    """On the reference, with a feed-forward of free fall (a_d = -g up), the desired force
    is zero: the command is zero thrust and no moment (before: 0/0, a NaN command)."""
    sigma = 1.0 if frame == "ENU" else -1.0
    x = _hover(frame)
    x[10] = 0.4
    ref = np.zeros(L.N_REF)
    ref[:3] = x[[0, 2, 4]]
    ref[5] = 0.4
    ref[L.REF_ACC + 2] = -sigma * V.g
    u, _, _ = _kernel(GeometricController(V, frame), x, ref)
    np.testing.assert_allclose(u, 0.0, atol=1e-12)


@pytest.mark.parametrize("frame", FRAMES)
def test_se3_with_the_force_along_the_heading_stays_finite(frame):
    """b3d parallel to b1c (the force horizontal, along the heading): b2d from the body's
    x axis instead of a 0/0."""
    sigma = 1.0 if frame == "ENU" else -1.0
    x = _hover(frame)
    ref = np.zeros(L.N_REF)
    ref[:3] = x[[0, 2, 4]]
    ref[L.REF_ACC] = 5.0  # F = m (5, 0, 0): along b1c at psi_d = 0
    ref[L.REF_ACC + 2] = -sigma * V.g
    u, _, _ = _kernel(GeometricController(V, frame), x, ref)
    assert np.all(np.isfinite(u))
    R = rotation_matrix(0.0, 0.0, 0.0)
    assert u[0] == pytest.approx(sigma * (V.m * np.array([5.0, 0.0, 0.0])) @ R[:, 2], abs=1e-12)


@pytest.mark.parametrize("model", ["ideal", "rotors"])
def test_a_scenario_gives_its_lqg_the_command_its_actuators_apply(tmp_path, model):
    from quadlab import load_scenarios

    path = tmp_path / "lqg.toml"
    path.write_text(f'vehicle = "benigno2015"\nduration = 0.1\n[controller]\ntype = "lqg"\n'
                    f'[actuators]\nmodel = "{model}"\n', encoding="utf-8")
    (sc,) = load_scenarios(path)
    assert sc.make_controller().rotor_limits == (model == "rotors")
