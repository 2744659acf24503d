"""Conformance of every built-in controller, and the checks specific to each."""

import inspect
import math
import pkgutil

import control
import numpy as np
import pytest
import scipy.linalg

import quadlab.controllers as ctrl_pkg
from quadlab import Vehicle
from quadlab.controllers import (
    BUILTIN,
    Controller,
    LQRController,
    PIDGains,
    bryson,
    design_lqr,
    thesis_gains,
)
from quadlab.controllers.lqr import heading_frame_error
from quadlab.errors import ArgumentError, ArgumentKeyError, ArgumentTypeError
from quadlab.frames import IX
from quadlab.simulation.inputs import ReferenceSchedule, SimConfig
from quadlab.simulation.single import simulate_loop

V = Vehicle.preset("benigno2015")


def test_every_controller_class_is_registered():
    import importlib

    classes = set()
    for info in pkgutil.iter_modules(ctrl_pkg.__path__):
        mod = importlib.import_module(f"quadlab.controllers.{info.name}")
        for _, obj in inspect.getmembers(mod, inspect.isclass):
            if (obj.__module__ == mod.__name__ and hasattr(obj, "step") and hasattr(obj, "reset")
                    and not obj.__name__.startswith("_")):
                classes.add(obj)
    made = {type(factory(V, "ENU")) for factory in BUILTIN.values()}
    # PID (the one-loop helper) is not a vehicle controller, CompiledController is a base
    from quadlab.controllers.compiled import CompiledController

    assert classes - {ctrl_pkg.PID, ctrl_pkg.Controller, CompiledController} <= made, \
        classes - made


@pytest.mark.parametrize("name", sorted(BUILTIN))
@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_builtin_stabilises_hover_and_a_small_step(name, frame):
    ctrl = BUILTIN[name](V, frame)
    assert isinstance(ctrl, Controller)
    up = 1.0 if frame == "ENU" else -1.0
    refs = ReferenceSchedule(steps={"z": [(0.0, 0.2 * up)]})
    hz = 250.0 if name == "px4" else 100.0  # PX4's rate loop runs at the IMU rate
    res = simulate_loop(V, ctrl, refs, frame=frame,
                        config=SimConfig(duration=8.0, control_hz=hz))
    assert res.ok
    assert res.x[-1, IX.z] == pytest.approx(0.2 * up, abs=5e-3)
    assert np.max(np.abs(res.x[-1, 6:])) < 1e-2  # level and at rest


# ----------------------------------------------------------------- LQR / LQI
def test_lqr_gain_solves_the_riccati_equation():
    d = design_lqr(V, Q=bryson([1.0] * 14), R=bryson([2.0, 1.0, 1.0, 0.5]))
    S = scipy.linalg.solve_discrete_are(d.Ad, d.Bd, d.Q, d.R)
    K = np.linalg.solve(d.R + d.Bd.T @ S @ d.Bd, d.Bd.T @ S @ d.Ad)
    np.testing.assert_allclose(d.K, K, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(d.S, S, rtol=1e-6)
    assert np.all(np.abs(np.linalg.eigvals(d.Ad - d.Bd @ d.K)) < 1)


def test_lqr_plant_model_is_the_zoh_hover_model():
    d = design_lqr(V, integral=False)
    lin = control.ss(*[getattr(__import__("quadlab").linearize(V), k) for k in "ABCD"])
    plant = control.c2d(lin, 0.01, method="zoh")
    np.testing.assert_allclose(d.Ad, np.asarray(plant.A), atol=1e-14)


def test_small_step_follows_the_linear_design():
    """A 1 cm x step: the nonlinear closed loop equals the designed linear one."""
    ctrl = LQRController(V)
    res = simulate_loop(V, ctrl, ReferenceSchedule(steps={"x": [(0.0, 0.01)]}),
                        config=SimConfig(duration=3.0))
    d = ctrl.design
    Acl = d.Ad - d.Bd @ d.K
    e = np.zeros(14)
    e[0] = -0.01  # state minus reference at t = 0
    xs = []
    for _ in range(300):
        xs.append(e[0] + 0.01)
        e = Acl @ e
    np.testing.assert_allclose(res.x[::10, IX.x][:300], xs, atol=2e-6)


def test_lqr_is_yaw_equivariant():
    """At heading pi/2 with the target rotated by pi/2, the path is the rotated path."""
    runs = []
    for psi0, target in ((0.0, (1.0, 0.5)), (math.pi / 2, (-0.5, 1.0))):
        x0 = np.zeros(12)
        x0[IX.psi] = psi0
        refs = ReferenceSchedule(initial=(0, 0, 0, 0, 0, psi0),
                                 steps={"x": [(0.0, target[0])], "y": [(0.0, target[1])]})
        runs.append(simulate_loop(V, LQRController(V), refs, x0=x0,
                                  config=SimConfig(duration=5.0)))
    a, b = runs
    np.testing.assert_allclose(b.x[:, IX.x], -a.x[:, IX.y], atol=1e-9)
    np.testing.assert_allclose(b.x[:, IX.y], a.x[:, IX.x], atol=1e-9)


def test_integral_action_removes_a_mass_mismatch():
    heavy = V.replace(m=1.2 * V.m)
    refs = ReferenceSchedule(steps={"z": [(0.0, 1.0)]})
    lqi = simulate_loop(heavy, LQRController(V), refs, config=SimConfig(duration=15.0),
                        controller_vehicle=V)
    lqr = simulate_loop(heavy, LQRController(V, integral=False), refs,
                        config=SimConfig(duration=15.0), controller_vehicle=V)
    assert abs(lqi.x[-1, IX.z] - 1.0) < 1e-3
    assert lqr.x[-1, IX.z] < 0.98  # a proportional law keeps an offset


@pytest.mark.parametrize(
    "kwargs, match",
    [({"Q": np.eye(3)}, "Q must be 14x14"), ({"R": np.eye(4) * -1}, "positive definite"),
     ({"h": 0.0}, "sample time"), ({"Q": -np.eye(14)}, "semi-definite")],
)
def test_bad_lqr_designs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        design_lqr(V, **kwargs)


def test_bryson_rule():
    np.testing.assert_allclose(bryson([2.0, 0.5]), np.diag([0.25, 4.0]))
    with pytest.raises(ValueError):
        bryson([1.0, 0.0])


# ----------------------------------------------------------------- LQG
def test_kalman_error_covariance_is_the_riccati_solution():
    """Run the filter on the linear model with exactly the noise it was designed for:
    the empirical covariance of x - x_hat equals the steady-state P of dlqe."""
    from quadlab.controllers import LQGController

    mstd = np.array([0.02, 0.02, 0.02, 0.005, 0.005, 0.005, 0.02, 0.02, 0.02])
    pstd = np.array([0.3, 0.3, 0.3, 1.0, 1.0, 1.0])
    f = LQGController(V, measurement_std=mstd, process_std=pstd, integral=False)
    rng = np.random.default_rng(11)
    x = np.zeros(12)
    x_hat = np.zeros(12)
    errors = []
    for k in range(60000):
        y = f.Cm @ x + mstd * rng.standard_normal(9)
        # a stabilising feedback on the true state keeps the run bounded (no effect on P)
        u = f.u0 - f.lqr.design.K @ x
        if k > 2000:
            errors.append(x - x_hat)
        A, Lk = f.models(x_hat[10])  # the predictor the kernel runs
        x_hat = A @ x_hat + f.Bd @ (u - f.u0) + Lk @ (y - f.Cm @ x_hat)
        x = f.Ad @ x + f.Bd @ (u - f.u0) + f.G @ (pstd * rng.standard_normal(6))
    emp = np.cov(np.array(errors).T)
    np.testing.assert_allclose(np.diag(emp), np.diag(f.P), rtol=0.1)


def test_lqg_flies_with_noisy_sensors():
    from quadlab.controllers import LQGController
    from quadlab.simulation.inputs import Disturbances

    mstd = (0.01, 0.01, 0.01, 0.002, 0.002, 0.002, 0.01, 0.01, 0.01)
    noise = [0.0] * 12
    for i, s in zip((0, 2, 4, 6, 8, 10, 7, 9, 11), mstd):
        noise[i] = s
    dist = Disturbances(sensor_noise_std=tuple(noise), seed=2)
    refs = ReferenceSchedule(steps={"x": [(0.0, 1.0)], "z": [(0.0, 1.0)]})
    res = simulate_loop(V, LQGController(V, measurement_std=mstd), refs,
                        config=SimConfig(duration=10.0), disturbances=dist)
    assert res.ok
    assert abs(res.x[-1, IX.x] - 1.0) < 0.03 and abs(res.x[-1, IX.z] - 1.0) < 0.03

    class Logged(LQGController):
        def reset(self):
            super().reset()
            self.log = []

        def step(self, t, x, reference):
            self.log.append(self.x_hat.copy())
            return super().step(t, x, reference)

    ctrl = Logged(V, measurement_std=mstd)
    hover = simulate_loop(V, ctrl, config=SimConfig(duration=10.0), disturbances=dist)
    est = np.array(ctrl.log)
    true = hover.x[:-1:10][: len(est)]
    # the estimate filters the noise: its angle error is far below the sensor's 2 mrad
    assert np.std(true[200:, IX.phi] - est[200:, IX.phi]) < 0.5 * 0.002


def test_lqg_rejects_bad_noise():
    from quadlab.controllers import LQGController

    with pytest.raises(ValueError, match="measurement_std"):
        LQGController(V, measurement_std=[0.0] * 9)
    with pytest.raises(ValueError, match="process_std"):
        LQGController(V, process_std=[1.0] * 3)


# ----------------------------------------------------------------- model-based nonlinear
def test_feedback_linearisation_is_its_designed_linear_loop():
    """A roll step: the nominal closed loop equals the sampled double integrator under the
    designed PD law exactly (the inversion is exact on a single-axis motion)."""
    from quadlab.controllers import FeedbackLinearization

    fl = FeedbackLinearization(V)
    res = simulate_loop(V, fl, ReferenceSchedule(steps={"phi": [(0.0, 0.1)]}),
                        config=SimConfig(duration=2.0))
    h = 0.01
    kp, kd = fl.kp[0], fl.kd[0]
    Ad = np.array([[1.0, h], [0.0, 1.0]])
    Bd = np.array([0.5 * h * h, h])
    s = np.zeros(2)
    out = []
    for _ in range(200):
        out.append(s[0])
        v = -kd * s[1] - kp * (s[0] - 0.1)
        s = Ad @ s + Bd * v
    np.testing.assert_allclose(res.x[::10, IX.phi][:200], out, atol=1e-9)


def test_feedback_linearisation_under_mass_mismatch_has_the_predicted_offset():
    from quadlab.controllers import FeedbackLinearization

    fl = FeedbackLinearization(V)
    heavy = V.replace(m=1.2 * V.m)
    res = simulate_loop(heavy, fl, ReferenceSchedule(steps={"z": [(0.0, 1.0)]}),
                        config=SimConfig(duration=10.0))
    # z_dd = (m_model/m_plant)(v + g) - g = 0  =>  v = g (m_plant/m_model - 1) = -k_p e
    predicted = 1.0 - V.g * 0.2 / fl.kp[3]
    assert res.x[-1, IX.z] == pytest.approx(predicted, abs=1e-4)


def test_backstepping_lyapunov_function_decreases():
    from quadlab.controllers import Backstepping

    bs = Backstepping(V)
    res = simulate_loop(V, bs, ReferenceSchedule(steps={"phi": [(0.0, 0.2)], "z": [(0.0, 0.5)]}),
                        config=SimConfig(duration=3.0, physics_hz=1000.0, control_hz=1000.0))
    e = np.column_stack([res.x[:, IX.phi] - 0.2, res.x[:, IX.z] - 0.5])
    ed = np.column_stack([res.x[:, IX.phid], res.x[:, IX.zd]])
    zeros = np.zeros(len(e))
    V_roll = bs.lyapunov(np.c_[e[:, 0], zeros, zeros, e[:, 1]],
                         np.c_[ed[:, 0], zeros, zeros, ed[:, 1]])
    for axis in (0, 3):
        Vt = V_roll[:, axis]
        assert Vt[-1] < 1e-6 * Vt[0]
        assert np.all(np.diff(Vt) <= 1e-6 * Vt[0])  # non-increasing (up to sampling)


def test_sliding_mode_stays_in_its_boundary_layer_and_the_layer_cuts_chattering():
    from quadlab.controllers import SlidingMode
    from quadlab.metrics import total_variation

    smc = SlidingMode(V)
    res = simulate_loop(V, smc, ReferenceSchedule(steps={"phi": [(0.0, 0.1)]}),
                        config=SimConfig(duration=3.0))
    s = res.x[:, IX.phid] + smc.lam[0] * (res.x[:, IX.phi] - 0.1)
    reached = np.nonzero(np.abs(s) <= smc.phi[0])[0][0]
    assert res.t[reached] < 0.5
    assert np.all(np.abs(s[reached:]) <= 1.05 * smc.phi[0])
    # a vanishing boundary layer is the discontinuous law: it chatters at the sample rate
    refs = ReferenceSchedule(steps={"phi": [(0.0, 0.1)]})
    sharp = simulate_loop(V, SlidingMode(V, phi=(1e-4,) * 4), refs, config=SimConfig(duration=3.0))
    assert total_variation(sharp.u_cmd)[1] > 20 * total_variation(res.u_cmd)[1]


# ----------------------------------------------------------------- MPC
def test_unconstrained_mpc_is_the_lqr():
    from quadlab.controllers import MPCController

    pytest.importorskip("osqp")
    mpc = MPCController(V, horizon=15)
    rng = np.random.default_rng(8)
    for _ in range(5):
        x = np.zeros(12)
        x[[0, 2, 4, 6, 8]] = rng.normal(scale=[0.01, 0.01, 0.01, 0.002, 0.002])
        lqr_move = mpc.u0 - mpc.design.K @ heading_frame_error(x, np.zeros(6))
        np.testing.assert_allclose(mpc.step(0.0, x, np.zeros(6)), lqr_move, atol=1e-7)


def test_mpc_respects_the_rotor_range_and_the_tilt_limit():
    from quadlab.controllers import MPCController

    pytest.importorskip("osqp")
    mpc = MPCController(V, tilt_max=0.3)
    refs = ReferenceSchedule(steps={"x": [(0.0, 3.0)], "z": [(0.0, 1.0)]})
    res = simulate_loop(V, mpc, refs, config=SimConfig(duration=8.0))
    assert res.ok and abs(res.x[-1, IX.x] - 3.0) < 1e-3
    lo, hi = mpc.du_min + mpc.u0, mpc.du_max + mpc.u0
    assert np.all(res.u_cmd >= lo - 1e-6) and np.all(res.u_cmd <= hi + 1e-6)
    # the tilt limit is active: constrained at the samples, between them the nonlinear tilt
    # may exceed it by a hair
    tilt = np.max(np.abs(res.x[:, [IX.phi, IX.theta]]))
    assert 0.29 < tilt < 0.3 + 1e-3
    assert len(mpc.solve_times) == 800 and mpc.fallbacks == 0


@pytest.mark.parametrize("changes, error, field, words", [
    ({"loops": ("z", "thrust")}, ArgumentError, "loops", ["'thrust'", "x, y, z, roll"]),
    ({"loops": "yaw"}, ArgumentTypeError, "loops", ["'yaw'", "tuple of loop names"]),
    ({"loops": 5}, ArgumentTypeError, "loops", ["got 5"]),
    ({"loops": ("x", "z")}, ArgumentError, "loops", ["'x' and 'y'"]),
    ({"loops": ("x", "y", "z")}, ArgumentError, "loops", ["'roll'"]),
    ({"lops": ("z",)}, ArgumentTypeError, "lops", ["'lops'", "loops, tilt_compensation"]),
    ({"z": 3.0}, ArgumentTypeError, "z", ["'z'", "PIDGains", "float 3.0"]),
    ({"tilt_max": "a"}, ArgumentError, "tilt_max", ["'tilt_max'"]),
    ({"tilt_max": 2.0}, ArgumentError, "tilt_max", ["pi/2"]),
])
def test_cascade_gains_replace_names_the_field_and_the_known_names(changes, error, field,
                                                                    words):
    with pytest.raises(error) as info:
        thesis_gains().replace(**changes)
    assert info.value.argument == field
    for word in words:
        assert word in str(info.value)


@pytest.mark.parametrize("name", ["thrust", 3, None])
def test_cascade_gains_loop_names_the_known_loops(name):
    with pytest.raises(ArgumentKeyError, match=r"unknown loop .*; loops are x, y, z, roll, "
                                               r"pitch, yaw"):
        thesis_gains().loop(name)
    assert thesis_gains().loop("roll").kp == 8.0


def test_cascade_gains_with_two_sample_times_names_h():
    g = thesis_gains()
    with pytest.raises(ArgumentError, match=r"'h' must be the same sample time, got \[0.01, "
                                            r"0.02\]") as info:
        g.replace(z=PIDGains(kp=1.0, n=50.0, h=0.02))
    assert info.value.argument == "h"
