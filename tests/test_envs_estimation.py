"""The Gymnasium environments flying on the estimate (issue 28): the sensors and estimators
of a scenario in ``quadlab.envs``. The estimate against simulate_loop's (the same kernels in
the same order), the observation's noise against the gyro's stated density, a PD hover on
the EKF, vector = single, the truth path unchanged, bad configurations, the docs' example.
"""

import math
import re
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import quadlab.envs  # noqa: E402
from quadlab import Disturbances, SimConfig, simulate_loop  # noqa: E402
from quadlab.envs import EnvError, QuadEnv, QuadVectorEnv, env_config  # noqa: E402
from quadlab.estimation import Estimation, Estimator  # noqa: E402
from quadlab.frames import euler_rates_matrix  # noqa: E402
from quadlab.sensors import GpsModel, ImuModel, Sensors  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: the example sensors of examples/position_ekf.toml (no constant biases), as tables
SENSORS = {"imu": {"rate_hz": 1000.0}, "gps": {"rate_hz": 10.0, "position_std": 0.5,
                                               "velocity_std": 0.1},
           "baro": {"rate_hz": 50.0}, "mag": {"rate_hz": 50.0}}


def pd_hover(obs, m, g, rate_max, target_psi=0.0):
    """A PD hover on the observation for ``action="rates"`` (ENU): the desired acceleration
    ``-2 e_p - 2.5 e_v + g e3``, its thrust along the body z axis, body rates turning z_b
    towards it (8 1/s) and the heading back (2 1/s).
    """
    e, ev = obs[0:3].astype(float), obs[3:6].astype(float)
    R = obs[6:15].astype(float).reshape(3, 3)
    acc = -2.0 * e - 2.5 * ev + np.array([0.0, 0.0, g])
    zb = R[:, 2]
    thrust = m * acc @ zb
    wd = 8.0 * (R.T @ np.cross(zb, acc / np.linalg.norm(acc)))
    wd[2] = -2.0 * (math.atan2(R[1, 0], R[0, 0]) - target_psi)
    hover = m * g
    return np.clip(np.concatenate([[(thrust - hover) / hover], wd / np.array(rate_max)]),
                   -1.0, 1.0)


def _true_rates(x):
    """Body rates of a thesis state: ``W(eta) eta_dot`` (docs/conventions.md)."""
    return euler_rates_matrix(x[6], x[8]) @ x[[7, 9, 11]]


def test_the_truth_is_the_default_and_unchanged_bit_for_bit():
    """estimator "truth" (with sensors or without) is the old observation path: the same
    observations and rewards as the environment without the options, for every action level.
    """
    for action in ("U", "rates", "rotors"):
        plain = QuadEnv("hover", action=action, randomize={"m": ("uniform", 0.9, 1.1)})
        truth = QuadEnv("hover", action=action, randomize={"m": ("uniform", 0.9, 1.1)},
                        sensors=SENSORS, estimator="truth")
        assert plain.config.estimation is None and truth.config.estimation is None
        rng = np.random.default_rng(4)
        o1, i1 = plain.reset(seed=4)
        o2, i2 = truth.reset(seed=4)
        assert np.array_equal(o1, o2) and i1 == i2 and "estimate_error" not in i1
        for _ in range(40):
            a = rng.uniform(-0.3, 0.3, 4)
            s1, s2 = plain.step(a), truth.step(a)
            assert np.array_equal(s1[0], s2[0]) and s1[1:4] == s2[1:4]


def _env_and_simulate_loop(env, a, seed, steps):
    """The env's first observation (as reset returns it) and its observations over ``steps``
    periods of the constant action ``a`` after ``reset(seed)`` (the first included), the
    same command flown by simulate_loop on the
    episode's vehicle, disturbances and estimation (a Python controller, which receives the
    estimate), its result and the estimates it received.
    """
    obs0, _ = env.reset(seed=seed)
    core = env.unwrapped._core
    x0 = env.state()
    cmd = env.physical_action(a)
    seen = [core.obs[0].copy()]
    for _ in range(steps):
        env.step(a)
        seen.append(core.obs[0].copy())

    class Constant:
        def __init__(self):
            self.x = []

        def reset(self):
            pass

        def step(self, t, x, reference):
            self.x.append(x)
            return cmd

    cfg = env.config.config
    ctrl = Constant()
    res = simulate_loop(env.config.vehicle, ctrl, x0=x0,
                        config=SimConfig(duration=steps / cfg.control_hz, actuators=cfg.actuators,
                                         ground_height=cfg.ground_height,
                                         max_distance=cfg.max_distance),
                        disturbances=core.episode_disturbances[0],
                        estimation=env.config.estimation)
    return obs0, np.array(seen), res, np.array(ctrl.x)


def test_on_the_ground_the_estimate_is_simulate_loops():
    """A member resting on the ground (the env's default ground at 0 m, the lowest thrust)
    reads +g up in its accelerometer, in the env as in simulate_loop: the same estimate at
    every instant, and it does not sink (without the ground in the env's sensors the
    estimate fell to vz = -2 m/s in a second while the vehicle sat still).
    """
    spread = {"position": 0.0, "velocity": 0.0, "attitude": 0.0, "yaw": 0.0, "rates": 0.0}
    env = QuadEnv("hover", action="U", sensors=SENSORS, estimator="ekf", episode_seconds=2.0,
                  target=[0.0, 0.0, 0.0], init_spread=spread)
    assert env.config.config.ground_height == 0.0
    _, seen, res, est = _env_and_simulate_loop(env, -np.ones(4), 3, 100)
    assert abs(env.state()[4]) < 1e-9 and abs(env.state()[5]) < 1e-9  # it sat still
    assert res.status.value == "completed" and len(est) == 100
    assert np.abs(seen[:100, 0:3] - est[:, [0, 2, 4]]).max() <= 1e-12
    assert np.abs(seen[:100, 3:6] - est[:, [1, 3, 5]]).max() <= 1e-12
    assert np.abs(seen[:, 5]).max() < 0.2  # the estimate's vertical speed: no sinking


def test_the_estimate_is_simulate_loops():
    """A constant command flown by the env on the EKF and by simulate_loop (a Python
    controller, which receives the estimate): the same estimate at every control instant
    (the same kernels, seeds and order), and the env's observation is that estimate.
    """
    env = QuadEnv("hover", action="U", sensors=SENSORS, estimator="ekf")
    obs0, seen, res, est = _env_and_simulate_loop(env, np.array([0.02, 0.01, -0.01, 0.0]), 5,
                                                  40)
    target = np.array(env.config.target[:3])
    assert res.status.value == "completed"
    n = len(est)  # the estimate (thesis layout) at instants 0..39
    assert n == 40
    assert np.abs(seen[:n, 0:3] - (est[:, [0, 2, 4]] - target)).max() <= 1e-12
    assert np.abs(seen[:n, 3:6] - est[:, [1, 3, 5]]).max() <= 1e-12
    for k in range(n):  # the attitude: R of the estimated Euler angles
        R = quadlab.frames.rotation_matrix(est[k, 6], est[k, 8], est[k, 10])
        assert np.abs(seen[k, 6:15] - R.ravel()).max() <= 1e-9
    # the estimate is not the truth (it is noisy), and the first observation was returned
    assert np.abs(seen[:n, 0:3] - (res.x[:n * 10:10][:, [0, 2, 4]] - target)).max() > 1e-3
    assert np.allclose(obs0, seen[0].astype(np.float32))


def test_on_the_ekf_the_observation_has_the_sensors_noise_and_the_reward_is_the_truths():
    """A PD hover flown for 10 s on the EKF: the body rates observed differ from the true ones
    by the gyro's white noise of one sample (N_g sqrt(rate), 0.0107 rad/s for the ADIS16448
    class IMU), the position by a fraction of the GPS noise; the episode completes; the reward
    is the truth's (recomputed here from the true state).
    """
    env = QuadEnv("hover", action="rates", sensors=SENSORS, estimator="ekf",
                  episode_seconds=10.0)
    v, cfg = env.config.vehicle, env.config
    target = np.array(cfg.target[:3])
    obs, info = env.reset(seed=1)
    rate_err, pos_err, att, tilt = [], [], [], []
    prev = np.zeros(4)
    for _ in range(1000):
        a = pd_hover(obs, v.m, v.g, cfg.rate_max)
        obs, r, term, trunc, info = env.step(a)
        x = env.state()
        rate_err.append(obs[15:18] - _true_rates(x))
        pos_err.append(obs[0:3] - (x[[0, 2, 4]] - target))
        att.append(info["estimate_error"][2])
        z_true = quadlab.frames.rotation_matrix(x[6], x[8], x[10])[:, 2]
        tilt.append(math.acos(min(1.0, float(obs[6:15].astype(float).reshape(3, 3)[:, 2]
                                             @ z_true))))
        # the reward of the true state (RewardWeights' formula, the default weights)
        w = cfg.reward
        R = quadlab.frames.rotation_matrix(x[6], x[8], x[10])
        truth = (w.alive - w.pos * np.linalg.norm(x[[0, 2, 4]] - target)
                 - w.vel * np.linalg.norm(x[[1, 3, 5]]) - w.tilt * (1 - R[2, 2])
                 - w.yaw * (1 - math.cos(x[10])) - w.rate * np.linalg.norm(_true_rates(x))
                 - w.action * np.sum(np.clip(a, -1, 1) ** 2)
                 - w.smooth * np.sum((np.clip(a, -1, 1) - prev) ** 2))
        prev = np.clip(a, -1, 1)
        assert r == pytest.approx(truth, abs=1e-9)
        if term or trunc:
            break
    assert trunc and not term and info["status"] == "completed"
    rate_err, pos_err = np.array(rate_err)[100:], np.array(pos_err)[100:]
    sd = ImuModel().gyro_noise * math.sqrt(1000.0)
    assert np.all(np.abs(rate_err.std(axis=0) / sd - 1.0) < 0.15)   # 900 samples: +-5 %
    assert np.all(np.abs(rate_err) < 5.0 * sd)                          # within a few sigma
    # position: horizontal RMS well under the GPS noise (0.5 m), and never a metre off
    assert math.hypot(*np.sqrt(np.mean(pos_err[:, :2] ** 2, axis=0))) < 0.35
    assert np.abs(pos_err).max() < 1.0
    # roll and pitch (the tilt of the body z axis) under 1 deg; the whole attitude (with the
    # heading, of the magnetometer's 0.02 rad) within 4 of its sigma
    assert max(tilt[100:]) < math.radians(1.0)
    assert max(att[100:]) < 4 * 0.02
    # and it hovers: the true position ends near the target
    assert np.linalg.norm(env.state()[[0, 2, 4]] - target) < 0.5


def test_member_k_of_a_vector_on_the_ekf_equals_a_single_env_seeded_seed_plus_k():
    n, seed, steps = 3, 11, 45
    kw = {"action": "rates", "sensors": SENSORS, "estimator": "ekf", "episode_seconds": 0.2,
          "randomize": {"m": ("uniform", 0.9, 1.1)}}
    venv = QuadVectorEnv(n, **kw)
    obs_v, infos = venv.reset(seed=seed)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.2, 0.2, (steps, n, 4))
    vec = [(obs_v, None, infos["estimate_error"])]
    for i in range(steps):
        o, r, te, tr, infos = venv.step(actions[i])
        vec.append((o, r, infos["estimate_error"]))
    for k in range(n):
        env = QuadEnv("hover", **kw)
        o, info = env.reset(seed=seed + k)
        assert np.array_equal(o, vec[0][0][k])
        assert np.array_equal(info["estimate_error"], vec[0][2][k])
        ended = False
        for i in range(steps):
            if ended:  # the vector's next-step autoreset
                o, info = env.reset()
                r = 0.0
                ended = False
            else:
                o, r, te, tr, info = env.step(actions[i, k])
                ended = te or tr
            assert np.array_equal(o, vec[i + 1][0][k]), (k, i)
            assert r == vec[i + 1][1][k]
            assert np.array_equal(info["estimate_error"], vec[i + 1][2][k])


def test_the_complementary_filter_flies_too_and_the_seed_offset_changes_the_noise():
    base = {"action": "U", "estimator": {"type": "complementary"}}
    one = QuadEnv("hover", sensors=SENSORS, **base)
    two = QuadEnv("hover", sensors={**SENSORS, "seed": 7}, **base)
    o1, i1 = one.reset(seed=0)
    o2, i2 = two.reset(seed=0)
    assert one.config.estimation.estimator.type == "complementary"
    assert not np.array_equal(o1, o2)  # other sensor noise, the same episode
    assert np.array_equal(one.state(), two.state())
    for _ in range(20):
        o1, *_ = one.step(np.zeros(4))
    assert np.all(np.isfinite(o1))


def test_the_dataclasses_and_the_tables_give_the_same_configuration():
    tables = env_config("hover", sensors={"imu": {"rate_hz": 500.0}, "gps": {"latency": 0.02}},
                        estimator={"type": "ekf", "position_std": 2.0})
    objects = env_config("hover", sensors=Sensors(imu=ImuModel(rate_hz=500.0),
                                                  gps=GpsModel(latency=0.02)),
                         estimator=Estimator(type="ekf", position_std=2.0))
    assert tables.estimation == objects.estimation == Estimation(
        Sensors(imu=ImuModel(rate_hz=500.0), gps=GpsModel(latency=0.02)),
        Estimator(type="ekf", position_std=2.0))


def test_a_scenario_with_an_estimator_flies_on_it():
    path = ROOT / "examples" / "position_ekf.toml"
    cfg = env_config("hover", scenario=str(path))
    assert cfg.estimation is not None and cfg.estimation.estimator.type == "ekf"
    assert cfg.estimation.sensors.imu.gyro_bias == (0.005, -0.003, 0.002)
    # an option replaces the scenario's
    assert env_config("hover", scenario=str(path), estimator="truth").estimation is None
    env = gym.make("quadlab/Hover-v0", scenario=str(path), action="rates")
    obs, info = env.reset(seed=0)
    assert info["estimate_error"].shape == (4,)
    for _ in range(50):
        obs, r, term, trunc, info = env.step(pd_hover(obs, 1.2, 9.81, (4.0, 4.0, 2.0)))
    assert info["status"] == "flying"


@pytest.mark.parametrize("options, pattern", [
    ({"estimator": "ekf"}, r"estimator\.type = 'ekf' needs \[sensors\] imu"),
    ({"estimator": "ekf", "sensors": {"imu": {}}}, r"needs \[sensors\] gps"),
    ({"estimator": "ekf", "sensors": {"imu": {"rate_hz": 300.0}, "gps": {}}},
     r"sensors\.imu\.rate_hz = 300 Hz must divide the physics rate"),
    ({"estimator": "ekf", "sensors": {"imu": {"rate_hz": 200.0}, "gps": {"rate_hz": 40.0}}},
     r"sensors\.gps\.rate_hz = 40 Hz must divide the control rate"),
    ({"estimator": "ekf", "sensors": {"imu": {"rate_hz": -1.0}, "gps": {}}},
     r"sensors\.imu\.rate_hz: Input should be greater than 0"),
    ({"estimator": "ekf", "sensors": {"imu": {"rat_hz": 1.0}}},
     r"sensors\.imu\.rat_hz: Extra inputs are not permitted"),
    ({"estimator": "kalman"}, r"estimator\.type: Input should be 'truth'"),
    ({"estimator": 3}, r"estimator must be a quadlab\.estimation\.Estimator or a mapping"),
    ({"sensors": [1]}, r"sensors must be a quadlab\.sensors\.Sensors or a mapping"),
    ({"estimator": "ekf", "sensors": SENSORS, "config": SimConfig(model="newton-euler")},
     r"runs with simulation\.model = 'quaternion'"),
])
def test_bad_sensor_and_estimator_options_raise_env_errors_naming_the_key(options, pattern):
    with pytest.raises(EnvError, match=pattern):
        gym.make("quadlab/Hover-v0", **options)
    with pytest.raises(EnvError, match=pattern):
        gym.make_vec("quadlab/Hover-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     **options)


def test_a_scenario_file_with_a_bad_estimator_names_its_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[sensors]\nimu = { rate_hz = 300.0 }\ngps = {}\n[estimator]\ntype = "ekf"\n',
                   encoding="utf-8")
    with pytest.raises(EnvError, match=r"^scenario: .*sensors\.imu\.rate_hz"):
        gym.make("quadlab/Hover-v0", scenario=str(bad))


def test_sensor_faults_are_refused():
    from quadlab.faults import SensorFault

    sensors = Sensors(imu=ImuModel(), gps=GpsModel(),
                      faults=(SensorFault(sensor="gps", kind="dropout", start=0.1, end=0.2),))
    with pytest.raises(EnvError, match=r"faults\.sensor"):
        env_config("hover", sensors=sensors, estimator="ekf")


def test_the_docs_toml_example_flies_on_the_ekf(tmp_path):
    text = (ROOT / "docs" / "envs.md").read_text(encoding="utf-8")
    section = text.split("## Flying on the estimate", 1)[1].split("\n## ", 1)[0]
    (toml,) = re.findall(r"```toml\n(.*?)```", section, flags=re.S)
    path = tmp_path / "hover_ekf.toml"
    path.write_text(toml, encoding="utf-8")
    env = gym.make("quadlab/Hover-v0", scenario=str(path), action="rates")
    assert env.unwrapped.config.estimation.estimator.type == "ekf"
    obs, info = env.reset(seed=0)
    assert "estimate_error" in info


def test_the_ekf_benchmark_runs_tiny():
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import bench_envs
    finally:
        sys.path.pop(0)
    out = bench_envs.main(["--tiny", "--estimator", "ekf"])
    assert out["vector"] > 0 and out["vector_ekf"] > 0 and out["ekf_over_truth"] > 0


def test_disturbance_seed_drives_the_sensors_as_in_a_scenario():
    """The sensors are seeded from the episode's disturbance seed plus sensors.seed, as
    simulate_loop seeds them from [disturbances] seed: no other draw from the member's
    generator, so the episode (vehicle, initial state) is the truth's.
    """
    a = QuadEnv("hover", sensors=SENSORS, estimator="ekf",
                randomize={"m": ("uniform", 0.8, 1.2)})
    b = QuadEnv("hover", randomize={"m": ("uniform", 0.8, 1.2)})
    a.reset(seed=9)
    b.reset(seed=9)
    assert np.array_equal(a.state(), b.state())
    assert a.plant_vehicle == b.plant_vehicle
    assert isinstance(a.unwrapped._core.episode_disturbances[0], Disturbances)
