"""The Gymnasium environments (quadlab.envs): spaces, seeding, the vector env against single
envs, the physics against simulate_loop, outcomes, time limits, bad configurations, the
docs' example and the benchmark.
"""

import importlib
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import quadlab.envs  # noqa: E402
from quadlab import SimConfig, simulate_loop  # noqa: E402
from quadlab.controllers.commands import ThrustRates  # noqa: E402
from quadlab.envs import EnvError, QuadEnv, QuadVectorEnv  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LEVELS = ("U", "rates", "rotors")
RANDOM = {"m": ("uniform", 0.8, 1.2), "inertia": ("uniform", 0.9, 1.1),
          "motor_tau": ("uniform", 0.0, 0.03), "wind_x": ("uniform", -2.0, 2.0),
          "drag_linear": ("uniform", 0.0, 0.3), "gust_y": ("normal", 0.0, 1.0),
          "gust_time": ("uniform", 0.1, 0.4), "gust_duration": ("uniform", 0.1, 0.3)}


@pytest.mark.parametrize("env_id", quadlab.envs.ENV_IDS)
@pytest.mark.parametrize("action", LEVELS)
def test_check_env_passes_for_both_envs_and_every_action_level(env_id, action):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, action=action, randomize=RANDOM)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == env.observation_space.shape
    assert info["status"] == "flying"
    # the attitude block is a rotation matrix
    R = obs[6:15].astype(float).reshape(3, 3)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.isclose(np.linalg.det(R), 1.0)


def _rollout(env, seed, steps=60):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    for _ in range(steps):
        obs, r, term, trunc, _ = env.step(rng.uniform(-0.2, 0.2, 4))
        out.append(obs)
        if term or trunc:
            obs, _ = env.reset()
            out.append(obs)
    return np.array(out)


def test_seeds_reproduce_episodes_and_differ_between_seeds():
    a = _rollout(gym.make("quadlab/Track-v0", randomize=RANDOM), 3)
    b = _rollout(gym.make("quadlab/Track-v0", randomize=RANDOM), 3)
    c = _rollout(gym.make("quadlab/Track-v0", randomize=RANDOM), 4)
    assert np.array_equal(a, b)
    assert not np.allclose(a[0], c[0])


def test_randomisation_draws_the_plant_from_the_study_distributions():
    env = QuadEnv("hover", randomize={"m": ("uniform", 0.8, 1.2),
                                      "Ixx": {"dist": "uniform", "rel": 0.1}})
    masses, ixx = [], []
    for s in range(8):
        env.reset(seed=s)
        masses.append(env.plant_vehicle.m)
        ixx.append(env.plant_vehicle.Ixx)
    v = env.config.vehicle
    assert all(0.8 * v.m <= m <= 1.2 * v.m for m in masses) and len(set(masses)) == 8
    assert all(0.9 * v.Ixx <= i <= 1.1 * v.Ixx for i in ixx)
    # the action map stays the nominal vehicle's: a = 0 is the nominal hover thrust
    assert env.physical_action(np.zeros(4))[0] == pytest.approx(v.m * v.g)


@pytest.mark.parametrize("action", LEVELS)
def test_the_vector_env_equals_single_envs_with_the_same_seeds(action):
    n, steps = 18, 70  # a full group of 16 lanes and a group of 2
    kw = dict(action=action, randomize=RANDOM, episode_seconds=0.3)
    venv = gym.make_vec("quadlab/Track-v0", num_envs=n, vectorization_mode="vector_entry_point",
                        **kw)
    assert isinstance(venv, gym.vector.VectorEnv) and isinstance(venv.unwrapped, QuadVectorEnv)
    singles = [gym.make("quadlab/Track-v0", **kw) for _ in range(n)]
    vobs, _ = venv.reset(seed=7)
    sobs = np.array([e.reset(seed=7 + k)[0] for k, e in enumerate(singles)])
    assert np.abs(vobs.astype(float) - sobs).max() <= 1e-12
    rng = np.random.default_rng(1)
    pending = np.zeros(n, dtype=bool)
    ends = 0
    for _ in range(steps):
        a = rng.uniform(-0.5, 0.5, (n, 4)).astype(np.float32)
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(a)
        for k, env in enumerate(singles):
            if pending[k]:  # next-step autoreset: the vector resets it now
                obs, _ = env.reset()
                rew, term, trunc, status = 0.0, False, False, "flying"
            else:
                obs, rew, term, trunc, info = env.step(a[k])
                status = info["status"]
            pending[k] = term or trunc
            assert np.abs(obs.astype(float) - vobs[k]).max() <= 1e-12
            assert abs(rew - vrew[k]) <= 1e-12
            assert (term, trunc, status) == (vterm[k], vtrunc[k], vinfo["status"][k])
        ends += int(vterm.sum() + vtrunc.sum())
    assert ends >= n  # every member ended (time limit 30 steps) and was reset at least once


def test_the_physics_is_simulate_loops_plant():
    """A constant command flown by the env and by simulate_loop (a Python controller):
    the same states (the same compiled plant, rotors and checks).
    """
    for action, as_command in (("U", lambda c: c), ("rates", lambda c: ThrustRates(*c))):
        env = QuadEnv("hover", action=action)
        env.reset(seed=2)
        x0 = env.state()
        a = np.array([0.05, 0.1, -0.1, 0.05])
        cmd = env.physical_action(a)
        states = []
        for _ in range(30):
            env.step(a)
            states.append(env.state())

        class Constant:
            def __init__(self, command):
                self.command = command

            def reset(self):
                pass

            def step(self, t, x, reference):
                return self.command

        cfg = env.config.config
        config = SimConfig(duration=0.3, actuators=cfg.actuators, ground_height=cfg.ground_height,
                           max_distance=cfg.max_distance)
        res = simulate_loop(env.config.vehicle, Constant(as_command(cmd)), x0=x0, config=config)
        assert res.status.value == "completed"
        assert np.abs(res.x[10::10][:30] - np.array(states)).max() <= 1e-12


def test_driven_into_the_ground_it_terminates_as_crashed():
    env = gym.make("quadlab/Hover-v0")
    env.reset(seed=0)
    for _ in range(200):
        obs, rew, term, trunc, info = env.step(np.array([-1.0, 0.0, 0.0, 0.0]))  # no thrust
        if term or trunc:
            break
    assert term and not trunc and info["status"] == "crashed"
    assert rew < -10  # the fail penalty
    with pytest.raises(RuntimeError, match="reset"):
        env.unwrapped.step(np.zeros(4))
    # in a vector the member reports it, then resets on the next step
    still = {"position": 0, "velocity": 0, "attitude": 0, "yaw": 0, "rates": 0}
    venv = QuadVectorEnv(3, init_spread=still)
    venv.reset(seed=0)
    a = np.zeros((3, 4))
    a[1, 0] = -1.0
    for _ in range(200):
        _, _, term, _, info = venv.step(a)
        if term[1]:
            break
    assert info["status"][1] == "crashed" and not term[0]
    obs, rew, term, trunc, info = venv.step(a)
    assert rew[1] == 0.0 and not term[1] and info["status"][1] == "flying"


def test_other_outcomes_terminate_with_their_status():
    # far from the hover point: out of bounds (max_distance 5 m)
    env = QuadEnv("hover", target=(0.0, 0.0, 3.0))
    env.reset(seed=0)
    for _ in range(300):
        _, _, term, trunc, info = env.step(np.array([1.0, 0.0, 0.0, 0.0]))
        if term or trunc:
            break
    assert term and info["status"] == "out of bounds"
    # rolled up beyond max_body_rate
    env = QuadEnv("hover", action="rates", rate_max=(60.0, 60.0, 60.0))
    env.reset(seed=0)
    for _ in range(300):
        _, _, term, trunc, info = env.step(np.array([0.0, 1.0, 0.0, 0.0]))
        if term or trunc:
            break
    assert term and info["status"] == "lost control"


def test_the_time_limit_truncates_with_status_completed():
    still = {"position": 0, "velocity": 0, "attitude": 0, "yaw": 0, "rates": 0}
    env = gym.make("quadlab/Hover-v0", episode_seconds=0.2, init_spread=still)
    obs, _ = env.reset(seed=0)
    assert np.abs(obs[:6]).max() == 0.0
    for i in range(1, 21):
        obs, rew, term, trunc, info = env.step(np.zeros(4))
        assert not term
        assert trunc == (i == 20)
    assert info["status"] == "completed" and info["time"] == pytest.approx(0.2)
    assert np.abs(obs[:3]).max() < 1e-6  # held the hover point


@pytest.mark.parametrize("options, field", [
    ({"action": "thrust"}, "action"),
    ({"randomize": {"m": ("uniform", -0.5, 1.2)}}, "randomize['m']"),
    ({"randomize": {"m": ("normal", 1.0, 0.1)}}, "randomize['m']"),
    ({"randomize": {"mass": ("uniform", 0.8, 1.2)}}, "randomize['mass']"),
    ({"randomize": {"m": ("uniform", 1.2, 0.8)}}, "randomize['m']"),
    ({"reward": {"speed": 1.0}}, "speed"),
    ({"vehicle": "no-such-vehicle"}, "vehicle"),
    ({"disturbances": quadlab.Disturbances(control_delay=2)}, "control_delay"),
    ({"disturbances": quadlab.Disturbances(rotor_faults=(quadlab.RotorFault(rotor=1, time=1.0),))},
     "rotor_faults"),
    # every option's type and shape (the review's values first)
    ({"target": "abc"}, "target"),
    ({"target": 5}, "target"),
    ({"target": (0.0, 0.0)}, "target"),
    ({"init_spread": 0.5}, "init_spread"),
    ({"init_spread": {"position": "far"}}, "init_spread['position']"),
    ({"rate_max": "fast"}, "rate_max"),
    ({"rate_max": (1, 2)}, "rate_max"),
    ({"rate_max": (1.0, 2.0, -3.0)}, "rate_max"),
    ({"config": "fast"}, "config"),
    ({"scenario": "nope"}, "scenario"),
    ({"scenario": 5}, "scenario"),
    ({"reward": 5}, "reward"),
    ({"disturbances": "windy"}, "disturbances"),
    ({"episode_seconds": "long"}, "episode_seconds"),
    ({"episode_seconds": 0.001}, "episode_seconds"),
    ({"frame": 5}, "frame"),
    ({"vehicle": 5}, "vehicle"),
    ({"rate_loop": {"kp": "x"}}, "rate_loop"),
    ({"randomize": ["m"]}, "randomize"),
    ({"trajectory": "circle"}, "trajectory"),
    ({"speed": 3.0}, "speed"),
])
def test_bad_configuration_is_a_quadlab_input_error_naming_the_field(options, field):
    from quadlab.errors import InputError

    with pytest.raises(EnvError) as exc:
        gym.make("quadlab/Hover-v0", **options)
    assert isinstance(exc.value, InputError) and field in str(exc.value)


def test_a_scenario_that_does_not_load_keeps_its_message_and_cause():
    with pytest.raises(EnvError, match=r"^scenario: .*'nope'.*built-in: thesis") as exc:
        QuadEnv("hover", scenario="nope")
    assert isinstance(exc.value.__cause__, quadlab.ScenarioError)


@pytest.mark.parametrize("options, where", [
    # the review's case: -5..-4 kg on the 1.2 kg vehicle
    ({"randomize": {"payload_mass": ("uniform", -5, -4), "payload_time": ("uniform", 0.5, 0.6)}},
     "randomize['payload_mass']"),
    ({"randomize": {"payload_mass": ("normal", 0.0, 0.1)}}, "randomize['payload_mass']"),
    ({"disturbances": quadlab.Disturbances(payload_mass=-1.2, payload_time=1.0)},
     "disturbances.payload_mass"),
    # each alone is fine; together the lightest vehicle (0.6 kg) drops all of its mass
    ({"randomize": {"m": ("uniform", 0.5, 1.0)},
      "disturbances": quadlab.Disturbances(payload_mass=-0.6, payload_time=1.0)},
     "disturbances.payload_mass"),
])
def test_a_payload_that_can_leave_no_mass_is_an_error_naming_it(options, where):
    with pytest.raises(EnvError) as exc:
        gym.make("quadlab/Hover-v0", **options)
    msg = str(exc.value)
    assert msg.startswith(where) and "payload_mass" in msg and "m = 1.2 kg" in msg


def test_a_payload_that_keeps_some_mass_draws_it():
    env = QuadEnv("hover", randomize={"m": ("uniform", 0.5, 1.0),
                                      "payload_mass": ("uniform", -0.55, -0.5)},
                  disturbances=quadlab.Disturbances(payload_time=0.1))
    env.reset(seed=0)
    total = env.plant_vehicle.m + env._core.episode_disturbances[0].payload_mass
    assert 0.0 < total < env.plant_vehicle.m


def test_a_bad_trajectory_names_the_class_that_exists():
    with pytest.raises(EnvError) as exc:
        QuadEnv("track", trajectory=5)
    path = re.search(r"\((quadlab\.[\w.]+)\)", str(exc.value)).group(1)
    module, name = path.rsplit(".", 1)
    from quadlab.simulation.trajectory import Trajectory

    assert getattr(importlib.import_module(module), name) is Trajectory


def test_track_follows_the_scenarios_waypoints_or_trajectory():
    from quadlab.simulation.trajectory import Circle, Waypoints

    still = {"position": 0, "velocity": 0, "attitude": 0, "yaw": 0, "rates": 0}
    env = gym.make("quadlab/Track-v0", scenario=str(ROOT / "examples" / "waypoints.toml"),
                   init_spread=still)
    traj = env.unwrapped.config.trajectory
    assert isinstance(traj, Waypoints)
    assert traj.points[1] == (6.0, 2.0, 0.0, 2.0, 0.0)  # the file's second waypoint
    assert np.allclose(traj(12.0)[0], (2.0, 2.0, 2.0))
    env.reset(seed=0)
    assert np.allclose(env.unwrapped.state()[[0, 2, 4]], (0.0, 0.0, 2.0))  # the first one
    # a smooth [references.trajectory] is used as it is, with the scenario's SimConfig
    cfg = quadlab.envs.env_config("track", scenario=str(ROOT / "examples" / "circle_se3.toml"))
    assert cfg.trajectory == Circle(radius=1.0, period=10.0, z=1.0, ramp=3.0)
    assert (cfg.config.actuators, cfg.config.ground_height, cfg.config.max_distance) == \
        ("ideal", None, 50.0)
    # a trajectory given explicitly wins; steps alone are no trajectory
    cfg = quadlab.envs.env_config("track", scenario="thesis", trajectory="figure-eight")
    assert type(cfg.trajectory).__name__ == "FigureEight"
    with pytest.raises(EnvError, match="no trajectory the tracking environment can follow"):
        quadlab.envs.env_config("track", scenario="thesis")


def test_without_gymnasium_the_import_says_how_to_install_it(monkeypatch):
    saved = {k: v for k, v in sys.modules.items() if k.startswith("quadlab.envs")}
    for k in saved:
        monkeypatch.delitem(sys.modules, k)
    monkeypatch.setitem(sys.modules, "gymnasium", None)
    try:
        hint = "pip install 'gymnasium>=1.0' (or pip install '.[gym]'"
        with pytest.raises(ImportError, match=re.escape(hint)):
            importlib.import_module("quadlab.envs")
    finally:
        for k in [k for k in sys.modules if k.startswith("quadlab.envs")]:
            del sys.modules[k]
        sys.modules.update(saved)


def test_the_docs_example_training_loop_runs(capsys):
    text = (ROOT / "docs" / "envs.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks
    for code in blocks:
        exec(compile(code, "docs/envs.md", "exec"), {})
    assert "mean reward" in capsys.readouterr().out


def test_the_benchmark_runs_tiny(capsys):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import bench_envs
    finally:
        sys.path.pop(0)
    out = bench_envs.main(["--tiny"])
    assert out["vector"] > 0 and out["singles"] > 0 and out["engine"] > 0
    text = capsys.readouterr().out
    assert "vector / (a)" in text
    policy = os.environ["OMP_WAIT_POLICY"]  # set on import unless the environment did
    assert f"OMP_WAIT_POLICY={policy} (from {quadlab.envs.OMP_WAIT_POLICY_SOURCE})" in text


def test_an_explicit_omp_wait_policy_is_kept_and_the_benchmark_prints_it():
    """The docs' override, run as a user would: the variable set before the import wins,
    and the benchmark's first line says so; unset, importing quadlab.envs sets PASSIVE.
    """
    env = dict(os.environ, OMP_WAIT_POLICY="ACTIVE")
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_envs.py"), "--tiny"],
                         env=env, capture_output=True, text=True, check=True).stdout
    assert "OMP_WAIT_POLICY=ACTIVE (from environment)" in out.splitlines()[0]
    env.pop("OMP_WAIT_POLICY")
    code = ("import os, quadlab.envs; print(os.environ['OMP_WAIT_POLICY'], "
            "quadlab.envs.OMP_WAIT_POLICY_SOURCE)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout
    assert out.split() == ["PASSIVE", "quadlab.envs"]


@pytest.mark.parametrize("action, what", [
    (np.zeros(3), "got shape (3,)"), (np.zeros((4, 4)), "got shape (4, 4)"),
    ("abc", "got str 'abc'"), (None, "got NoneType"), ({"a": 1}, "got dict"),
    ([0, 0, "x", 0], "got list"), (np.zeros((2, 4)), "got shape (2, 4)"),
    ([0.0, math.nan, 0.0, 0.0], "finite"), ([0.0, 0.0, math.inf, 0.0], "finite"),
    (np.array([1j, 0, 0, 0]), "got ndarray"), (True, "got bool"),
])
def test_a_bad_action_is_an_env_error_naming_the_action(action, what):
    env = QuadEnv("hover")
    env.reset(seed=0)
    with pytest.raises(EnvError, match=r"^action must be") as exc:
        env.step(action)
    assert what in str(exc.value)
    obs, *_ = env.step(np.zeros(4))  # the episode goes on after the refused action
    assert np.all(np.isfinite(obs))
    assert env.step(np.zeros((1, 4)))[0].shape == obs.shape


def test_a_bad_vector_action_is_refused_before_any_member_changes():
    venv = QuadVectorEnv(3)
    venv.reset(seed=1)
    before = venv._core.obs.copy()
    for bad in (np.zeros(4), np.zeros((3, 3)), "abc", None, np.full((3, 4), np.nan)):
        with pytest.raises(EnvError, match=r"^action must be .*\(3, 4\)|finite"):
            venv.step(bad)
    assert np.array_equal(venv._core.obs, before)
    venv.step(np.zeros((3, 4)))


@pytest.mark.parametrize("target", [(0, 0, 1e9), (1e5, 0, 1.5), (0, 0, 1.5, 1e6),
                                    (0, 0, math.inf), (0, 0, "up")])
def test_an_absurd_target_is_refused(target):
    with pytest.raises(EnvError, match="target"):
        QuadEnv("hover", target=target)


@pytest.mark.parametrize("seed", ["abc", -1, 1.5, True])
def test_a_bad_seed_is_an_env_error_naming_it(seed):
    with pytest.raises(EnvError, match=r"^seed must be None or a whole number"):
        QuadEnv("hover").reset(seed=seed)
    with pytest.raises(EnvError, match=r"^seed\[1\] must be"):
        QuadVectorEnv(2).reset(seed=[0, seed])


def test_a_step_out_of_order_is_an_env_error_and_still_a_runtime_error():
    from quadlab.envs import EnvStateError

    for env, action in ((QuadEnv("hover"), np.zeros(4)), (QuadVectorEnv(2), np.zeros((2, 4)))):
        with pytest.raises(EnvStateError, match="reset") as info:
            env.step(action)
        assert isinstance(info.value, RuntimeError) and isinstance(info.value, EnvError)


def test_a_vector_env_beyond_the_memory_limit_is_refused_before_allocating(monkeypatch):
    import time

    t0 = time.perf_counter()
    with pytest.raises(EnvError, match=r"^num_envs = 1000000000: .* memory"):
        QuadVectorEnv(10**9)
    assert time.perf_counter() - t0 < 5
    monkeypatch.setenv("QUADLAB_MAX_MEMORY", "1M")
    with pytest.raises(EnvError, match="num_envs = 1000"):
        QuadVectorEnv(1000)


def test_absurd_body_rates_and_physical_actions_are_refused():
    with pytest.raises(EnvError, match="rate_max"):
        QuadEnv("hover", action="rates", rate_max=(1e300, 1.0, 1.0))
    env = QuadEnv("hover")
    with pytest.raises(EnvError, match="^action must be"):
        env.physical_action("abc")
    assert env.physical_action(np.zeros(4)).shape == (4,)


def test_a_tracking_episode_too_long_for_its_table_is_refused():
    import time

    t0 = time.perf_counter()
    with pytest.raises(EnvError, match="episode_seconds = 1e.09 s: the tracking task's"):
        QuadEnv("track", episode_seconds=1e9)
    assert time.perf_counter() - t0 < 5
