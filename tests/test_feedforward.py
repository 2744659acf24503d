"""Trajectory feed-forward of every built-in compiled controller (issue 15, part 1).

On ``quadlab compare``'s circle case (1 m radius, 10 s per lap, the first 5 s skipped as
compare does) every controller tracks within 5 cm RMS with its feed-forward, in ENU and NED;
with ``feedforward=False`` it flies exactly the moving set-point of before; on a perfectly
tracked state the position-loop error terms vanish and the command is the feed-forward's.
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import PythonPath

from quadlab import Vehicle
from quadlab._engine import layout as L
from quadlab._engine.control import control_step, pack_controller
from quadlab.config.scenarios import load_scenarios
from quadlab.controllers import (
    BUILTIN,
    REGISTRY,
    Backstepping,
    CascadePID,
    FeedbackLinearization,
    LQGController,
    LQRController,
    SlidingMode,
    thesis_gains,
)
from quadlab.controllers.cascade import tilt_setpoints
from quadlab.simulation.single import simulate, simulate_loop
from quadlab.simulation.trajectory import tracking_metrics
from quadlab.studies.compare import _controller, default_cases

V = Vehicle.preset("benigno2015")
ALL = ("x", "y", "z", "roll", "pitch", "yaw")
FRAMES = ["ENU", "NED"]
COMPILED = ["pid", "lqr", "lqg", "fl", "backstepping", "smc", "se3"]
#: circle RMS position error (m) without feed-forward, as measured on main before it
#: (issue 15: PID 0.86, LQR 0.54, FL/backstepping/SMC 0.86-0.93)
WITHOUT = {"pid": 0.859, "lqr": 0.542, "lqg": 0.542, "fl": 0.931, "backstepping": 0.931,
           "smc": 0.932}


def _circle_case(frame):
    (case,) = [c for c in default_cases(V, frame) if c.name == "circle"]
    return case


def _fly(name, frame, feedforward=True, trajectory=True):
    """The circle as ``quadlab compare`` flies it (``trajectory=False``: the set-point path,
    the schedule of the circle's positions alone)."""
    case = _circle_case(frame)
    traj = case.trajectory if trajectory else None
    if name == "pid":
        ctrl = _controller(name, case).replace(feedforward=feedforward)
    elif traj is None:
        ctrl = BUILTIN[name](case.model, case.frame)
    else:
        ctrl = BUILTIN[name](case.model, case.frame, trajectory=traj, feedforward=feedforward)
    res = simulate_loop(case.vehicle, ctrl, case.references, frame=frame, config=case.config,
                        x0=case.x0, controller_vehicle=case.model, trajectory=traj)
    assert res.ok, res.message
    tm = tracking_metrics(res.t, res.x[:, [0, 2, 4]], res.x[:, 10], case.trajectory, skip=5.0)
    return res, tm["rms_position_error"]


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("name", COMPILED)
def test_every_controller_tracks_the_circle_within_5_cm(name, frame):
    _, rms = _fly(name, frame)
    assert rms < (0.0065 if name == "se3" else 0.05), rms


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("name", sorted(WITHOUT))
def test_feedforward_off_is_the_moving_set_point_of_before(name, frame):
    """Off: bit for bit the run without a trajectory (the set-points alone), and the numbers
    of the issue."""
    off, rms = _fly(name, frame, feedforward=False)
    old, _ = _fly(name, frame, trajectory=False)
    np.testing.assert_allclose(off.x, old.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(off.u_cmd, old.u_cmd, rtol=0, atol=1e-12)
    assert rms == pytest.approx(WITHOUT[name], abs=0.005)


def test_compare_gives_the_trajectory_to_every_controller():
    case = _circle_case("ENU")
    for name in REGISTRY:
        if name == "pid" or not REGISTRY[name].feedforward:
            continue
        ctrl = _controller(name, case)
        assert ctrl.trajectory is case.trajectory and ctrl.feedforward, name
    assert _controller("pid", case).feedforward  # the table comes through simulate_loop


@pytest.mark.parametrize("kind", ["pid", "fl", "lqr"])
def test_a_scenario_trajectory_reaches_its_controller(tmp_path, kind):
    f = tmp_path / "t.toml"
    loops = 'loops = ["x", "y", "z", "roll", "pitch", "yaw"]\n' if kind == "pid" else ""
    body = (f'duration = 20.0\n[controller]\ntype = "{kind}"\n{loops}[initial]\n'
            'position = [1.0, 0.0, 1.0]\n[references.trajectory]\ntype = "circle"\n'
            'radius = 1.0\nperiod = 10.0\nramp = 3.0\nz = 1.0\n')
    f.write_text(body)
    (s,) = load_scenarios(f)
    on = simulate(s).tracking(skip=5.0)["rms_position_error"]
    f.write_text(body.replace("[initial]", "feedforward = false\n[initial]"))
    (s_off,) = load_scenarios(f)
    off = simulate(s_off).tracking(skip=5.0)["rms_position_error"]
    assert on < 0.05 < 0.3 < off, (on, off)


# ------------------------------------------------------------------ closed forms
def _ref(p, v, a, psi):
    ref = np.zeros(L.N_REF)
    ref[L.REF_POS:L.REF_POS + 3] = p
    ref[L.REF_ATT + 2] = psi
    ref[L.REF_VEL:L.REF_VEL + 3] = v
    ref[L.REF_ACC:L.REF_ACC + 3] = a
    return ref


P0 = np.array([0.3, -0.2, 1.0])
VEL = np.array([0.7, -0.4, 0.3])
ACC = np.array([0.5, -0.3, 0.2])
PSI = 0.3


def _on_the_line(t, sigma, g, att=(0.0, 0.0)):
    """A state exactly on ``p(t) = P0 + VEL t`` at heading PSI, with roll and pitch ``att``
    and zero attitude rates, and the reference of that point with feed-forward ACC."""
    p = P0 + VEL * t
    x = np.zeros(12)
    x[[0, 2, 4]] = p
    x[[1, 3, 5]] = VEL
    x[6], x[8] = att
    x[10] = PSI
    return x, _ref(p, VEL, ACC, PSI)


@pytest.mark.parametrize("frame", FRAMES)
def test_cascade_on_the_reference_commands_hover_plus_m_a_ref(frame):
    """On the reference (position and velocity exact) the PIDs' errors vanish: once the
    derivative filter has settled on the ramp, the tilt set-points are those of a_ref and
    U1 = m g + sigma m a_ref_z."""
    sigma = 1.0 if frame == "ENU" else -1.0
    g = thesis_gains(frame).replace(loops=ALL)
    P = L.pack_cascade(g, V.m, V.g, frame)
    Z = np.zeros(L.N_Z)
    u, att = np.zeros(4), np.zeros(2)
    for i in range(200):
        x, ref = _on_the_line(i * 0.01, sigma, V.g)
        control_step(i * 0.01, 0.01, x, np.zeros(3), ref, P, Z, u, att)
    phi_d, theta_d = tilt_setpoints(ACC[0], ACC[1], PSI, sigma, V.g, g.tilt_max)
    np.testing.assert_allclose(att, (phi_d, theta_d), rtol=0, atol=1e-12)
    assert u[0] == pytest.approx(V.m * V.g + sigma * V.m * ACC[2], abs=1e-12)
    # without the feed-forward the same state commands the moving set-point's hover
    P[L.CAS_FF] = 0.0
    Z[:] = 0.0
    for i in range(200):
        x, ref = _on_the_line(i * 0.01, sigma, V.g)
        control_step(i * 0.01, 0.01, x, np.zeros(3), ref, P, Z, u, att)
    assert u[0] == pytest.approx(V.m * V.g, abs=1e-12)
    assert abs(att[1] - theta_d) > 0.01


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("cls", [FeedbackLinearization, Backstepping, SlidingMode])
def test_model_based_on_the_reference_commands_the_feedforward(cls, frame):
    """On the reference, with the attitude at the set-points of a_ref and no rates, every
    error is zero: U = [m (a_z + sigma g) / (sigma cos phi cos theta), 0, 0, 0]."""
    sigma = 1.0 if frame == "ENU" else -1.0
    ctrl = cls(V, frame, position=True)
    phi_d, theta_d = tilt_setpoints(ACC[0], ACC[1], PSI, sigma, V.g, ctrl.tilt_max)
    x, ref = _on_the_line(0.7, sigma, V.g, att=(phi_d, theta_d))
    u, att = np.zeros(4), np.zeros(2)
    control_step(0.7, 0.01, x, np.zeros(3), ref, pack_controller(ctrl), np.zeros(L.N_Z), u,
                 att)
    np.testing.assert_allclose(att, (phi_d, theta_d), rtol=0, atol=1e-15)
    u1 = V.m * (ACC[2] + sigma * V.g) / (sigma * math.cos(phi_d) * math.cos(theta_d))
    np.testing.assert_allclose(u, [u1, 0.0, 0.0, 0.0], rtol=1e-14, atol=1e-13)


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("make", [lambda f: LQRController(V, f),
                                  lambda f: LQRController(V, f, integral=False),
                                  lambda f: LQGController(V, f)])
def test_lqr_on_the_reference_state_commands_u0_plus_the_input_feedforward(make, frame):
    """x = x_ref (position, velocity, the tilt of a_ref, no rates; the LQG's estimate on
    it): e = 0 and U = [m g + sigma m a_z, 0, 0, 0]; the integrators stay at zero."""
    sigma = 1.0 if frame == "ENU" else -1.0
    ctrl = make(frame)
    th = sigma * (math.cos(PSI) * ACC[0] + math.sin(PSI) * ACC[1]) / V.g
    ph = sigma * (math.sin(PSI) * ACC[0] - math.cos(PSI) * ACC[1]) / V.g
    x, ref = _on_the_line(0.7, sigma, V.g, att=(ph, th))
    u, att = np.zeros(4), np.zeros(2)
    Z = np.zeros(L.N_Z)
    if isinstance(ctrl, LQGController):  # an estimate that has converged on the state
        Z[L.LQG_Z_STARTED] = 1.0
        Z[L.LQG_Z_XHAT:L.LQG_Z_XHAT + 12] = x
    control_step(0.7, 0.01, x, np.zeros(3), ref, pack_controller(ctrl), Z, u, att)
    np.testing.assert_allclose(u, [V.m * V.g + sigma * V.m * ACC[2], 0, 0, 0], rtol=1e-13,
                               atol=1e-12)
    assert not Z[L.LQR_Z_XI:L.LQR_Z_XI + 2].any()


# ------------------------------------------------------------------ the switch
@pytest.mark.parametrize("name", COMPILED)
def test_switch_is_packed_and_off_ignores_the_feedforward(name):
    """``feedforward`` is packed at its named offset; off, the kernel's command does not
    depend on ref[REF_VEL:], ref[REF_ACC:]."""
    offset = {"pid": L.CAS_FF, "lqr": L.LQR_FF, "lqg": L.LQR_FF, "se3": L.SE3_FF}.get(name,
                                                                                     L.NL_FF)
    on = BUILTIN[name](V, "ENU")
    off = BUILTIN[name](V, "ENU", feedforward=False)
    P_on, P_off = pack_controller(on), pack_controller(off)
    assert P_on[offset] == 1.0 and P_off[offset] == 0.0
    np.testing.assert_array_equal(np.delete(P_on, offset), np.delete(P_off, offset))
    rng = np.random.default_rng(4)
    for _ in range(20):
        x = rng.normal(0.0, 0.2, 12)
        x[4] += 1.0
        ref = rng.normal(0.0, 0.5, L.N_REF)
        ref0 = ref.copy()
        ref0[L.REF_VEL:] = 0.0
        outs = []
        for P, r in ((P_off, ref), (P_off, ref0), (P_on, ref)):
            u, att = np.zeros(4), np.zeros(2)
            control_step(0.0, 0.01, x, np.zeros(3), r, P, np.zeros(L.N_Z), u, att)
            outs.append(np.concatenate([u, att]))
        np.testing.assert_array_equal(outs[0], outs[1])
        assert np.abs(outs[2] - outs[0]).max() > 1e-6


def test_cascade_pid_with_a_trajectory_equals_the_compiled_run():
    """CascadePID(trajectory=...) on the Python path equals the gains run compiled with the
    same trajectory (the reference table), bit for bit."""
    case = _circle_case("NED")
    g = _controller("pid", case)

    kw = dict(frame="NED", config=replace(case.config, duration=6.0), x0=case.x0)
    compiled = simulate_loop(V, g, case.references, trajectory=case.trajectory, **kw)
    python = simulate_loop(V, PythonPath(CascadePID(g, V, "NED", trajectory=case.trajectory)),
                           case.references, **kw)
    np.testing.assert_array_equal(compiled.x, python.x)
    np.testing.assert_array_equal(compiled.u_cmd, python.u_cmd)


def test_mpc_tracks_the_circle_with_the_same_feed_forward():
    """MPC (a Python controller, OSQP): the LQR's feed-forward around its moves, the input
    bounds shifted with it; within 5 cm on the circle (0.54 m without)."""
    pytest.importorskip("osqp")
    _, on = _fly("mpc", "ENU")
    assert on < 0.05
    assert REGISTRY["mpc"].feedforward
