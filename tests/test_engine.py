"""The compiled engine: one environment stage for both paths, every built-in controller
compiled, the pure public functions on their kernels, and the layout as the one
place that knows an offset."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import PythonPath, PythonPathOmega

from quadlab import Vehicle
from quadlab._engine import layout
from quadlab._engine.control import control_step, pack_controller
from quadlab.controllers import BUILTIN, CascadePID, thesis_gains
from quadlab.controllers.cascade import cascade_start, cascade_step
from quadlab.controllers.geometric import GeometricController
from quadlab.controllers.lqr import LQRController
from quadlab.controllers.px4 import PX4Controller
from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.simulation.inputs import Disturbances, ReferenceSchedule, SimConfig
from quadlab.simulation.results import SimStatus
from quadlab.simulation.single import simulate_loop
from quadlab.simulation.trajectory import Circle

V = Vehicle.preset("benigno2015")
ALL = ("x", "y", "z", "roll", "pitch", "yaw")
REFS = ReferenceSchedule(steps={"x": [(1.0, 0.5)], "y": [(1.5, -0.5)], "z": [(0.5, 1.0)],
                                "psi": [(2.0, 0.3)]})
#: every disturbance on, moderate enough for the flight to complete
DIST = Disturbances(turbulence_std=0.05, turbulence_tau=0.5,
                    force_steps=((2.0, 0.1, -0.05, 0.0), (3.0, 0.0, 0.0, 0.0)),
                    sensor_noise_std=(1e-3, 0.0) * 3 + (1e-4, 1e-3) * 3,
                    sensor_bias=(1e-3,) * 6 + (1e-4,) * 6, control_delay=1, payload_time=2.5,
                    payload_mass=0.05, wind_velocity=(0.5, -0.2, 0.0),
                    gust_velocity=(0.5, 0.5, 0.0), gust_time=1.0, gust_duration=1.0,
                    drag_linear=0.05, drag_quadratic=0.01, seed=11)


def _python_path(c):
    # the rate loops (SE(3)'s, PX4's) read the measured body rates the simulator passes
    rates = isinstance(c, (GeometricController, PX4Controller))
    return PythonPathOmega(c) if rates else PythonPath(c)


@pytest.mark.parametrize("model", ["quaternion", "newton-euler"])
@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_both_paths_share_one_environment_stage_and_generator(model, frame):
    """The compiled cascade and the same cascade called from Python, every disturbance on:
    the same numbers, bit for bit (one environment stage, one random generator)."""
    g = thesis_gains(frame).replace(loops=ALL)
    cfg = SimConfig(duration=5.0, model=model, actuators="rotors", rotor_gyroscopic=True)
    compiled = simulate_loop(V, g, REFS, frame=frame, config=cfg, disturbances=DIST)
    python = simulate_loop(V, _python_path(CascadePID(g, V, frame)), REFS, frame=frame,
                           config=cfg, disturbances=DIST)
    assert compiled.status is SimStatus.COMPLETED, compiled.message
    np.testing.assert_array_equal(compiled.x, python.x)
    np.testing.assert_array_equal(compiled.u_cmd, python.u_cmd)
    np.testing.assert_array_equal(compiled.w, python.w)
    # the disturbances did act: without them the flight differs
    quiet = simulate_loop(V, g, REFS, frame=frame, config=cfg)
    assert np.max(np.abs(quiet.x - compiled.x)) > 1e-3


@pytest.mark.parametrize("name", [n for n in BUILTIN if n != "mpc"])
@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_every_builtin_controller_runs_compiled_as_it_runs_in_python(name, frame):
    c = BUILTIN[name](V, frame)
    assert pack_controller(c) is not None
    # PX4's rate loop runs at the IMU rate, its sample time h = 1/250 s on both paths (the
    # Python path passes no h: the kernel reads the packed one)
    hz = 250.0 if name == "px4" else 100.0
    cfg = SimConfig(duration=4.0, actuators="rotors", control_hz=hz)
    compiled = simulate_loop(V, c, REFS, frame=frame, config=cfg, disturbances=DIST)
    python = simulate_loop(V, _python_path(BUILTIN[name](V, frame)), REFS, frame=frame,
                           config=cfg, disturbances=DIST)
    assert compiled.status is SimStatus.COMPLETED, compiled.message
    # numpy's matrix products round differently from the kernels' loops: 1e-9 m, not bits
    np.testing.assert_allclose(compiled.x, python.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(compiled.u_cmd, python.u_cmd, rtol=0, atol=1e-8)


def test_se3_follows_a_trajectory_with_its_feed_forward_compiled():
    circle = Circle(radius=1.0, period=10.0, z=1.0, ramp=2.0)
    cfg = SimConfig(duration=12.0)
    ref = ReferenceSchedule(initial=(1.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    x0 = np.zeros(12)
    x0[[0, 4]] = 1.0, 1.0
    c = GeometricController(V, trajectory=circle)
    compiled = simulate_loop(V, c, ref, config=cfg, x0=x0)
    python = simulate_loop(V, PythonPathOmega(GeometricController(V, trajectory=circle)), ref,
                           config=cfg, x0=x0)
    np.testing.assert_allclose(compiled.x, python.x, rtol=0, atol=1e-9)
    p_d = np.array([circle(t)[0] for t in compiled.t[-2000:]])
    err = np.linalg.norm(compiled.x[-2000:][:, [0, 2, 4]] - p_d, axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.01


def test_controllers_without_a_kernel_stay_in_python():
    assert pack_controller(BUILTIN["mpc"](V, "ENU")) is None
    assert pack_controller(GeometricController(V, output="rates")) is None
    assert pack_controller(PythonPath(LQRController(V))) is None


def test_a_batch_of_lqr_members_equals_their_single_runs():
    cfg = SimConfig(duration=3.0)
    members = []
    for k in range(5):
        v = V.replace(m=V.m * (1 + 0.05 * k))
        d = Disturbances(turbulence_std=0.05, seed=k)
        members.append(BatchMember(v, LQRController(V), REFS, disturbances=d,
                                   controller_vehicle=V))
    res = simulate_batch(members, config=cfg, record="full")
    for k, mb in enumerate(members):
        one = simulate_loop(mb.vehicle, LQRController(V), REFS, config=cfg,
                            disturbances=mb.disturbances, controller_vehicle=V)
        np.testing.assert_array_equal(res.member(k).x, one.x)
    assert np.all(res.completed)


def test_a_batch_refuses_a_controller_without_a_kernel():
    with pytest.raises(ValueError, match="no compiled kernel"):
        simulate_batch([BatchMember(V, BUILTIN["mpc"](V, "ENU"))],
                       config=SimConfig(duration=0.1))


# ------------------------------------------------------------ the pure functions
@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("ff", [False, True])
def test_cascade_step_threads_the_kernel_state_as_the_engine_does(frame, ff):
    """cascade_step (a pure function on the cascade's kernel) chained from cascade_start
    gives the commands of the engine's row and state (control_step, which starts itself),
    bit for bit: the state goes out and back in whole. Also with the feed-forward and a
    position loop whose derivative is partly on the error (c = 0.4)."""
    g = thesis_gains(frame).replace(loops=ALL, tilt_compensation=True, feedforward=ff)
    g = g.replace(x=dataclasses.replace(g.x, c=0.4))
    P = layout.pack_cascade(g, V.m, V.g, frame)
    Z = np.zeros(layout.N_Z)
    rng = np.random.default_rng(2)
    u, att, ref = np.zeros(4), np.zeros(2), np.zeros(layout.N_REF)
    state = None
    for i in range(100):
        x = rng.normal(0.0, 0.3, 12)
        ref[:] = rng.normal(0.0, 0.5, layout.N_REF)
        state = cascade_start(g, x) if state is None else state
        u_r, att_r, state = cascade_step(g, state, x, ref, V.m, V.g, frame)
        control_step(i * 0.01, 0.01, x, np.zeros(3), ref, P, Z, u, att)
        np.testing.assert_array_equal(u_r, u)
        assert att_r == tuple(att)
        np.testing.assert_array_equal(np.ravel(state), Z[:layout.CASZ_STARTED])


def test_a_lqr_designed_for_another_period_is_refused():
    with pytest.raises(ValueError, match="control period"):
        simulate_loop(V, LQRController(V, h=0.02), config=SimConfig(duration=0.1))


# ------------------------------------------------------------ the layout owns the offsets
_SRC = Path(__file__).resolve().parents[1] / "src" / "quadlab"
#: a packed array read through a number: S[(R_P + 7) * NL ...], p[7] (a row), P[ln, 3] (a
#: member's row); the U1..U4 rows (R_U + 0..3) are the inputs in their thesis order
_LITERAL = re.compile(
    r"\bS\[\(R_(?!U\b)\w+ \+ \d+\)"
    r"|\b(?:p|act|env|bounds|summary|cp|opts|sensor)\[\d+\]"
    r"|\b(?:P|p_l|ACT|act|ENV|env_l|CP|cp_l|OPTS|SENSOR|sensor_l|SUMMARY)\[\w+, \d+\]")


@pytest.mark.parametrize("path", ["simulation/single.py", "simulation/batch.py",
                                  "simulation/results.py", "simulation/inputs.py",
                                  "_engine/loop.py", "_engine/lanes.py", "_engine/control.py",
                                  "_engine/ctrl_cascade.py", "_engine/ctrl_nn.py",
                                  "_engine/step.py", "_engine/actuators.py"])
def test_no_literal_offset_into_a_packed_array_outside_the_layout(path):
    text = (_SRC / path).read_text()
    hits = [m.group(0) for m in _LITERAL.finditer(text)]
    assert not hits, f"{path}: {hits}"


# ------------------------------------------------------------ the one controller registry
def test_the_registry_says_which_controllers_run_compiled():
    from quadlab.controllers import REGISTRY

    for name, info in REGISTRY.items():
        c = info.factory(V, "ENU")
        assert isinstance(c, info.cls)
        assert (pack_controller(c) is not None) == info.compiled, name


def test_scenario_files_accept_exactly_the_registered_controllers(tmp_path):
    from quadlab.config.scenarios import load_scenarios
    from quadlab.controllers import REGISTRY
    from quadlab.errors import ScenarioError

    for name in REGISTRY:
        f = tmp_path / f"{name}.toml"
        f.write_text(f'duration = 0.1\n[controller]\ntype = "{name}"\n')
        assert load_scenarios(f)[0].controller_type == name
    f = tmp_path / "bad.toml"
    f.write_text('duration = 0.1\n[controller]\ntype = "pdi"\n')
    with pytest.raises(ScenarioError, match="controller.type") as err:
        load_scenarios(f)
    assert all(name in str(err.value) for name in REGISTRY)


def test_a_batch_flies_a_shared_trajectory_with_its_feed_forward_as_single_runs_do():
    circle = Circle(radius=1.0, period=10.0, z=1.0, ramp=2.0)
    cfg = SimConfig(duration=4.0)
    g = thesis_gains().replace(loops=ALL)
    ref = circle.schedule(cfg.duration, 0.01)
    x0 = np.zeros(12)
    x0[[0, 4]] = 1.0, 1.0
    for ctrl in (g, LQRController(V)):
        members = [BatchMember(V.replace(m=V.m * f), ctrl, ref, x0, controller_vehicle=V,
                               trajectory=circle) for f in (0.95, 1.05)]
        res = simulate_batch(members, config=cfg, record="full")
        for k, mb in enumerate(members):
            one = simulate_loop(mb.vehicle, ctrl, ref, config=cfg, x0=x0, controller_vehicle=V,
                                trajectory=circle)
            np.testing.assert_array_equal(res.member(k).x, one.x)
        # the feed-forward acts: without the trajectory the same members track worse
        plain = simulate_batch([BatchMember(mb.vehicle, ctrl, ref, x0, controller_vehicle=V)
                                for mb in members], config=cfg, record="full")
        p_d = np.array([circle(t)[0] for t in res.member(0).t])
        err_ff = np.linalg.norm(res.member(0).x[:, [0, 2, 4]] - p_d, axis=1)[-1000:]
        err_sp = np.linalg.norm(plain.member(0).x[:, [0, 2, 4]] - p_d, axis=1)[-1000:]
        assert np.sqrt(np.mean(err_ff**2)) < 0.5 * np.sqrt(np.mean(err_sp**2))


def test_a_batch_refuses_members_with_different_trajectories():
    a, b = Circle(radius=1.0, period=10.0), Circle(radius=2.0, period=10.0)
    with pytest.raises(ValueError, match="same trajectory"):
        simulate_batch([BatchMember(V, LQRController(V), trajectory=a),
                        BatchMember(V, LQRController(V), trajectory=b)],
                       config=SimConfig(duration=0.1))


def test_every_path_refuses_a_controller_designed_for_another_period():
    from quadlab.controllers import LQGController

    cfg = SimConfig(duration=0.1, control_hz=50.0)
    for c in (LQGController(V), CascadePID(thesis_gains(), V), LQRController(V)):
        with pytest.raises(ValueError, match="control period"):
            simulate_loop(V, c, config=cfg)
        with pytest.raises(ValueError, match="member 0: .*control period"):
            simulate_batch([BatchMember(V, c)], config=cfg)


def test_a_cascade_subclass_runs_its_own_step_and_new_gains_are_flown():
    class Off(CascadePID):
        def step(self, t, x, reference):
            return np.zeros(4)

    g = thesis_gains()
    assert pack_controller(Off(g, V)) is None
    fall = simulate_loop(V, Off(g, V), config=SimConfig(duration=0.3))
    assert fall.x[-1, 4] < -0.3  # no thrust: it falls
    c = CascadePID(g, V)
    c.gains = g.replace(loops=ALL, tilt_max=0.05)
    a = simulate_loop(V, c, REFS, config=SimConfig(duration=2.0))
    b = simulate_loop(V, _python_path(c), REFS, config=SimConfig(duration=2.0))
    np.testing.assert_array_equal(a.x, b.x)
    assert np.max(np.abs(a.reference[:, 4])) <= 0.05 + 1e-15  # the new tilt limit is flown
    with pytest.raises(ValueError, match="12"):
        c.step(0.0, np.zeros(6), np.zeros(6))


def test_a_trajectory_keeps_the_schedules_attitude_set_points_on_both_paths():
    from quadlab.controllers import FeedbackLinearization
    from quadlab.simulation.trajectory import Waypoints

    traj = Waypoints(((0, 0, 0, 0, 0), (2, 0, 0, 1.0, 0.3)), "min-snap")
    sched = ReferenceSchedule(steps={"phi": [(0.2, 0.1)]})
    cfg = SimConfig(duration=1.0)
    a = simulate_loop(V, FeedbackLinearization(V, trajectory=traj), sched, config=cfg)
    b = simulate_loop(V, PythonPath(FeedbackLinearization(V, trajectory=traj)), sched,
                      config=cfg)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
    assert abs(a.x[-1, 6] - 0.1) < 0.01  # it flew the schedule's roll set-point


def test_the_python_path_flies_the_trajectory_given_to_simulate_loop():
    seen = []

    class Probe:
        def reset(self):
            pass

        def step(self, t, x, reference):
            seen.append(np.array(reference))
            return np.array([V.m * V.g, 0.0, 0.0, 0.0])

    circle = Circle(radius=1.0, period=10.0, z=1.0)
    res = simulate_loop(V, Probe(), config=SimConfig(duration=4.01), trajectory=circle)
    np.testing.assert_allclose(seen[400][:3], circle(4.0)[0], atol=1e-12)
    np.testing.assert_allclose(res.reference[-1, :3], circle(4.0)[0], atol=1e-12)
