"""Sensors and estimators in the loop (issue 28): the sensor laws, the EKF's consistency and
convergence, the thesis position flight on the EKF, batches, and the bad input."""

import math
from pathlib import Path

import numpy as np
import pytest

import quadlab
from quadlab.config.scenarios import load_scenarios
from quadlab.errors import InputError, ScenarioError
from quadlab.estimation import Estimation, Estimator
from quadlab.sensors import BaroModel, GpsModel, ImuModel, MagModel, Sensors, SensorSim
from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.simulation.single import simulate_loop

ROOT = Path(__file__).resolve().parents[1]
SENSORS = Sensors(imu=ImuModel(), gps=GpsModel(), baro=BaroModel(), mag=MagModel())


@pytest.fixture(scope="module")
def position():
    return [s for s in load_scenarios("thesis") if s.name == "position"][0]


def _fly(sc, est, **kw):
    return simulate_loop(sc.vehicle, sc.make_controller(), sc.references, frame=sc.frame,
                         config=sc.config, x0=sc.x0, estimation=est, **kw)


@pytest.mark.parametrize("frame, up", [("ENU", 1.0), ("NED", -1.0)])
def test_imu_at_rest_reads_g_up(frame, up):
    sim = SensorSim(Sensors(imu=ImuModel(gyro_noise=0, accel_noise=0, gyro_bias_walk=0,
                                         accel_bias_walk=0)), frame)
    g = 9.80665
    # at rest the specific force is -gravity: +g along the world up axis
    _, acc = sim.imu([1, 0, 0, 0], [0, 0, 0], [0, 0, up * g])
    assert acc == pytest.approx([0, 0, up * g])
    # rolled 90 deg about x (FLU): the world up axis is the body's -y... read in the body
    c = math.cos(math.pi / 4)
    _, acc = sim.imu([c, c, 0, 0], [0, 0, 0], [0, 0, g])
    assert acc == pytest.approx([0, g, 0], abs=1e-12)


@pytest.mark.parametrize("rate", [250.0, 1000.0])
def test_sensor_sim_samples_at_its_imu_rate(rate):
    # the white noise of one sample is the density over the root of the sample period, so a
    # 250 Hz IMU (the SITL bridge's) is accepted and noisier per sample by sqrt(rate)
    imu = ImuModel(rate_hz=rate, gyro_noise=2e-3, gyro_bias_walk=0.0, accel_bias_walk=0.0)
    sim = SensorSim(Sensors(imu=imu), seed=3)
    g = np.array([sim.imu([1, 0, 0, 0], [0, 0, 0], [0, 0, 9.81])[0] for _ in range(4000)])
    assert g.std(axis=0) == pytest.approx([imu.gyro_noise * math.sqrt(rate)] * 3, rel=0.06)
    with pytest.raises(InputError, match="rate"):
        SensorSim(Sensors(imu=imu, gps=GpsModel(rate_hz=7.0)))  # 7 Hz does not divide it


def test_gyro_allan_deviation_matches_noise_density():
    from quadlab._engine.sensors import EP_IMU_DT, imu_series, pack_estimation

    imu = ImuModel(gyro_noise=2e-3, gyro_bias_walk=0.0)
    ep = pack_estimation(Sensors(imu=imu), None, "ENU", 1000.0, 100.0, 9.81)[None]
    assert ep[0, EP_IMU_DT] == pytest.approx(1e-3)
    n = 400_000
    out = np.zeros((n, 6))
    imu_series(ep, 0, 7, n, np.zeros(3), np.zeros(3), out)
    m = 1000  # tau = 1 s
    for a in range(3):
        y = out[: n // m * m, a].reshape(-1, m).mean(axis=1)
        adev = math.sqrt(0.5 * np.mean(np.diff(y) ** 2))
        assert adev == pytest.approx(imu.gyro_noise, rel=0.1)


def test_baro_isa_round_trip_and_mag_field():
    sim = SensorSim(Sensors(baro=BaroModel(altitude_std=0.0, drift=0.0, ground_altitude=500.0),
                            mag=MagModel(heading_std=0.0)))
    assert sim.baro(12.5) == pytest.approx(12.5, abs=1e-6)
    m = sim.mag([1, 0, 0, 0])  # level, nose east (ENU): the field north and down
    assert m[0] == pytest.approx(0.0, abs=1e-12)
    assert m[1] > 0 and m[2] < 0


def test_ekf_consistent_on_the_thesis_position_flight(position):
    r = _fly(position, Estimation(SENSORS, Estimator(type="ekf")))
    assert r.ok, r.message
    m = r.estimation_metrics()
    assert m["nees_in_band"] > 0.85  # per-sample NEES inside the 95 % chi-square(9) band
    assert 9 * 0.6 < m["nees_mean"] < 9 * 1.6
    cov = [m["coverage_2sigma"][s] for s in ("x", "y", "z", "xd", "yd", "zd", "phi", "theta")]
    assert 0.8 < np.mean(cov) <= 1.0
    assert m["rms_horizontal"] < 0.5 * SENSORS.gps.position_std
    assert math.degrees(m["rms"]["phi"]) < 1.0 and math.degrees(m["rms"]["theta"]) < 1.0
    assert r.estimate.shape == r.x.shape and r.estimate_std.shape == r.x.shape
    # the estimate is not the truth (noise), but close to it
    assert 0 < np.abs(r.estimate[-1] - r.x[-1])[0] < 1.0
    names, data = r.columns()
    assert "est_theta" in names and "std_psid" in names and data.shape[1] == len(names)
    assert np.array_equal(data[:, names.index("est_x")], r.estimate[:, 0])


def test_truth_is_unchanged(position):
    a = quadlab.simulate(position)
    b = _fly(position, Estimation(SENSORS, Estimator(type="truth")))
    assert np.array_equal(a.x, b.x) and b.estimate is None


def test_converges_from_a_wrong_attitude_and_bias(position):
    imu = ImuModel(gyro_bias=(0.02, -0.015, 0.01), accel_bias=(0.15, -0.1, 0.2))
    est = Estimator(type="ekf", initial_attitude_error=(math.radians(20), 0.0, 0.0),
                    attitude_std=0.5, gyro_bias_std=0.05, accel_bias_std=0.4)
    sensors = Sensors(imu=imu, gps=GpsModel(), baro=BaroModel(), mag=MagModel())
    sc = position
    r = simulate_loop(sc.vehicle, sc.make_controller(), sc.references, frame=sc.frame,
                      config=sc.config, x0=sc.x0, estimation=Estimation(sensors, est))
    tr = r.estimation_trace
    # the 20 deg start is corrected from the first magnetometer and GPS updates on
    assert abs(tr["estimate"][0, 6] - tr["x"][0, 6]) < math.radians(20)
    late = tr["t"] > 5.0
    assert np.sqrt(np.mean((tr["estimate"][late, 6] - tr["x"][late, 6]) ** 2)) < math.radians(1)
    assert r.ok


def test_complementary_flies(position):
    r = _fly(position, Estimation(SENSORS, Estimator(type="complementary")))
    assert r.ok, r.message
    m = r.estimation_metrics()
    assert math.degrees(m["rms"]["phi"]) < 3.0 and np.isnan(m["nees_mean"])


def test_batch_equals_single_and_seeds_differ(position):
    sc = position
    est = Estimation(SENSORS, Estimator(type="ekf"))
    d0, d1 = sc.disturbances, quadlab.Disturbances(seed=5)
    mem = [BatchMember(sc.vehicle, sc.controller, sc.references, sc.x0, d, estimation=est)
           for d in (d0, d1)]
    b = simulate_batch(mem, config=sc.config, frame=sc.frame)
    r = _fly(sc, est)
    assert np.array_equal(b.final_state[0], r.x[-1])
    assert not np.array_equal(b.final_state[0], b.final_state[1])
    assert b.estimation["nees_mean"][0] == pytest.approx(r.estimation_metrics()["nees_mean"],
                                                         rel=1e-9)


def test_bad_scenario_exits_2(tmp_path, capsys):
    from quadlab.cli import main

    p = tmp_path / "bad.toml"
    p.write_text('vehicle = "benigno2015"\n[estimator]\ntype = "ekf"\n[sensors]\n'
                 'imu = { rate_hz = 300.0 }\ngps = {}\n')
    assert main(["simulate", str(p), "--no-figures", "--out", str(tmp_path / "o")]) == 2
    assert "sensors.imu.rate_hz" in capsys.readouterr().err


def test_bad_input(tmp_path, position):
    with pytest.raises(InputError, match="sensors.imu.rate_hz"):
        _fly(position, Estimation(Sensors(imu=ImuModel(rate_hz=300.0), gps=GpsModel()),
                                  Estimator(type="ekf")))
    with pytest.raises(InputError, match="gps"):
        _fly(position, Estimation(Sensors(imu=ImuModel()), Estimator(type="ekf")))
    with pytest.raises(InputError, match="sensors.imu.gyro_noise"):
        ImuModel(gyro_noise=-1.0)
    base = 'vehicle = "benigno2015"\n[estimator]\ntype = "ekf"\n[sensors]\n'
    cases = {
        "imu = { rate_hz = 300.0 }\ngps = {}\n": "sensors.imu.rate_hz",
        "imu = { gyro_noise = -0.1 }\ngps = {}\n": "gyro_noise",
        "imu = { accel_noise = nan }\ngps = {}\n": "accel_noise",
        "imu = {}\n": "gps",
        "imu = {}\ngps = { rate_hz = 7.0 }\n": "sensors.gps.rate_hz",
    }
    for text, key in cases.items():
        p = tmp_path / "s.toml"
        p.write_text(base + text)
        with pytest.raises(ScenarioError, match=key):
            load_scenarios(str(p))


def test_ekf_in_ned():
    """NED/FRD: gravity, the barometer's up axis and the magnetic field in the other axes."""
    scs = load_scenarios(str(ROOT / "examples" / "thesis_ned.toml"))
    (sc,) = [s for s in scs if s.name == "z-step-ned"]
    r = _fly(sc, Estimation(SENSORS, Estimator(type="ekf")))
    assert r.ok, r.message
    m = r.estimation_metrics()
    assert m["nees_in_band"] > 0.85 and 9 * 0.6 < m["nees_mean"] < 9 * 1.4
    assert abs(r.x[-1, 4] - r.reference[-1, 2]) < 0.3


def test_python_controller_flies_the_same_estimate(position):
    """A controller called from Python gets the estimate of the same kernels and numbers."""
    from quadlab.controllers import LQRController

    sc = position

    class Wrapped:
        def __init__(self):
            self.inner = LQRController(sc.vehicle)

        def reset(self):
            self.inner.reset()

        def step(self, t, x, reference):
            return self.inner.step(t, x, reference)

    est = Estimation(SENSORS, Estimator(type="ekf"))
    kw = dict(frame=sc.frame, config=sc.config, x0=sc.x0, estimation=est)
    a = simulate_loop(sc.vehicle, LQRController(sc.vehicle), sc.references, **kw)
    b = simulate_loop(sc.vehicle, Wrapped(), sc.references, **kw)
    assert a.ok and b.ok
    assert np.allclose(a.x, b.x, atol=1e-9) and np.allclose(a.estimate, b.estimate, atol=1e-9)


def test_gps_latency_is_compensated(position):
    """A fix 0.1 s old, fused as such (p - L v, v - L a): the filter stays consistent."""
    sensors = Sensors(imu=ImuModel(), gps=GpsModel(latency=0.1), baro=BaroModel(),
                      mag=MagModel())
    r = _fly(position, Estimation(sensors, Estimator(type="ekf")))
    m = r.estimation_metrics()
    assert r.ok and m["nees_in_band"] > 0.8 and m["rms_horizontal"] < 0.3
    with pytest.raises(InputError, match="sensors.gps.latency"):
        _fly(position, Estimation(Sensors(imu=ImuModel(), gps=GpsModel(latency=0.015)),
                                  Estimator(type="ekf")))


def test_covariance_prediction_is_phi_p_phi_t_plus_q():
    """The block-wise kernel against Phi P Phi^T + Q built here with numpy."""
    from scipy.spatial.transform import Rotation

    from quadlab._engine import estimator as ke
    from quadlab._engine.sensors import pack_estimation

    ep = pack_estimation(SENSORS, Estimator(type="ekf"), "ENU", 1000.0, 100.0, 9.81)[None]
    rng = np.random.default_rng(3)
    ex = np.zeros((1, ke.N_EX))
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    ex[0, ke.X_Q:ke.X_Q + 4] = q
    w, f, h = rng.normal(size=3), rng.normal(size=3) + [0, 0, 9.8], 0.01
    ex[0, ke.X_WS:ke.X_WS + 3], ex[0, ke.X_FS:ke.X_FS + 3], ex[0, ke.X_NS] = 10 * w, 10 * f, 10
    A = rng.normal(size=(15, 15))
    P = A @ A.T
    pp = P[None].copy()
    ke.ekf_predict(ep, ex, pp, np.zeros((1, 2, 15, 15)), 0, h)
    R = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()

    def skew(v):
        return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])

    F = np.zeros((15, 15))
    F[0:3, 3:6] = np.eye(3)
    F[3:6, 6:9], F[3:6, 12:15] = -R @ skew(f), -R
    F[6:9, 6:9], F[6:9, 9:12] = -skew(w), -np.eye(3)
    Phi = np.eye(15) + F * h
    Phi[0:3, 6:9], Phi[0:3, 12:15] = 0.5 * h * h * F[3:6, 6:9], 0.5 * h * h * F[3:6, 12:15]
    imu = SENSORS.imu
    Q = np.diag([0.0] * 3 + [imu.accel_noise ** 2 * h] * 3 + [imu.gyro_noise ** 2 * h] * 3
                + [imu.gyro_bias_walk ** 2 * h] * 3 + [imu.accel_bias_walk ** 2 * h] * 3)
    assert np.allclose(pp[0], Phi @ P @ Phi.T + Q, rtol=1e-12, atol=1e-12)


def test_monte_carlo_consistency(position):
    """Over seeded members (the compiled batch, a sensor seed each): the mean NEES near its 9
    degrees of freedom and two-sigma coverage near 95 % (at least 90 %) per estimated state.
    """
    sc = position
    est = Estimation(SENSORS, Estimator(type="ekf"))
    mem = [BatchMember(sc.vehicle, sc.controller, sc.references, sc.x0,
                       quadlab.Disturbances(seed=i), estimation=est) for i in range(32)]
    b = simulate_batch(mem, config=sc.config, frame=sc.frame)
    assert b.completed.all()
    e = b.estimation
    assert 9 * 0.7 < np.mean(e["nees_mean"]) < 9 * 1.3
    for s in ("x", "y", "z", "xd", "yd", "zd", "phi", "theta", "psi"):
        assert 0.9 <= np.mean(e["coverage_2sigma"][s]) <= 1.0, s
    assert len({round(float(v), 12) for v in e["nees_mean"]}) == len(mem)  # seeds differ


class _Thrust:
    """A Python controller commanding the thrust ``u1(t)`` alone (no torques)."""

    def __init__(self, u1):
        self.u1 = u1

    def reset(self):
        pass

    def step(self, t, x, reference):
        return [self.u1(t), 0.0, 0.0, 0.0]


def _on_ground(frame, u1, imu, duration=2.0):
    from quadlab.simulation.inputs import SimConfig

    v = quadlab.Vehicle.preset("benigno2015")
    sensors = Sensors(imu=imu, gps=GpsModel(), baro=BaroModel(), mag=MagModel())
    return v, simulate_loop(v, _Thrust(u1), frame=frame, x0=np.zeros(12),
                            config=SimConfig(duration=duration, ground_height=0.0),
                            estimation=Estimation(sensors, Estimator(type="ekf")))


@pytest.mark.parametrize("frame, up", [("ENU", 1.0), ("NED", -1.0)])
def test_accelerometer_on_the_ground_reads_g_up(frame, up):
    """Resting on the ground, rotors idle: the contact force holds the vehicle, so the
    accelerometer reads +g up (FLU; -g along z in FRD) within its noise, not free fall."""
    imu = ImuModel()
    v, r = _on_ground(frame, lambda t: 0.0, imu)
    assert r.ok, r.message
    assert np.all(r.x[:, 4] == 0.0)  # it never left the ground
    acc = r.estimation_trace["imu"][:, 3:]
    sd = imu.accel_noise * math.sqrt(imu.rate_hz)  # one sample's white noise
    assert np.all(np.abs(acc - [0.0, 0.0, up * v.g]) < 5 * sd)
    n = len(acc)
    assert np.abs(acc.mean(axis=0) - [0.0, 0.0, up * v.g]).max() < 5 * sd / math.sqrt(n)
    # the EKF sees the vehicle at rest where it is (not falling through the ground)
    assert np.abs(r.estimate[-1, [0, 2, 4]]).max() < 0.5


@pytest.mark.parametrize("frame, up", [("ENU", 1.0), ("NED", -1.0)])
def test_accelerometer_at_lift_off_is_continuous_with_thrust(frame, up):
    """The thrust ramps from 0 to 1.3 m g over 2 s: on the ground the reading is g, in the
    air U1 / m (the hand law of the contact: max(g, U1 / m) along body z), continuous at
    lift-off (U1 = m g, at t = 2 / 1.3 s)."""
    exact = ImuModel(gyro_noise=0.0, accel_noise=0.0, gyro_bias_walk=0.0, accel_bias_walk=0.0)
    m_g = quadlab.Vehicle.preset("benigno2015").m * quadlab.Vehicle.preset("benigno2015").g
    ramp = 1.3 * m_g / 2.0
    v, r = _on_ground(frame, lambda t: ramp * t, exact, duration=2.0)
    assert r.ok, r.message
    tr = r.estimation_trace
    t = tr["t"]
    # the command at instant i is applied over [t_i, t_i + h): the sample at t_i read the
    # thrust of the interval before it
    u1 = ramp * np.maximum(t - r.config.dt * r.config.n_sub, 0.0)
    want = np.maximum(v.g, u1 / v.m)
    fz = up * tr["imu"][:, 5]
    assert fz == pytest.approx(want, abs=1e-9)
    t_off = 2.0 / 1.3
    assert np.all(tr["x"][t < t_off, 4] == 0.0) and up * tr["x"][-1, 4] > 0.05
    assert np.abs(np.diff(fz)).max() < 2 * ramp / v.m * r.config.dt * r.config.n_sub


def test_flight_off_the_ground_unchanged_by_a_ground(position):
    """A ground that the flight never touches leaves the EKF flight bit for bit."""
    import dataclasses

    est = Estimation(SENSORS, Estimator(type="ekf"))
    a = _fly(position, est)
    sc = dataclasses.replace(position, config=dataclasses.replace(position.config,
                                                                  ground_height=-50.0))
    b = _fly(sc, est)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.estimate, b.estimate)


def test_sensor_sim_specific_force_has_the_contact():
    """SensorSim (the SITL bridge's) applies the loop's contact law: held at rest on the
    ground the reading is +g up; lifted, or in the air, a - g."""
    g = 9.81
    for frame, up in (("ENU", 1.0), ("NED", -1.0)):
        sim = SensorSim(Sensors(imu=ImuModel()), frame, ground_height=0.5, g=g)
        down = [0.0, 0.0, -up * g]  # free fall
        assert sim.specific_force(down, 0.5, True) == pytest.approx([0, 0, up * g])
        assert sim.specific_force(down, 0.5, False) == pytest.approx([0, 0, 0])
        assert sim.specific_force(down, 0.7, True) == pytest.approx([0, 0, 0])
        lift = [0.1, 0.0, up * 0.5]  # thrust beyond the weight lifts it: no contact force
        assert sim.specific_force(lift, 0.5, True) == pytest.approx([0.1, 0, up * (g + 0.5)])
        free = SensorSim(Sensors(imu=ImuModel()), frame, g=g)  # no ground
        assert free.specific_force(down, 0.5, True) == pytest.approx([0, 0, 0])


@pytest.fixture(scope="module")
def example():
    (sc,) = load_scenarios(str(ROOT / "examples" / "position_ekf.toml"))
    return sc, _fly(sc, None)


def _with(sc, sensors=None, **estimator):
    import dataclasses

    e = sc.estimation
    return Estimation(sensors or e.sensors, dataclasses.replace(e.estimator, **estimator))


def test_output_filter_reduces_the_jitter_of_flying_on_the_ekf(example):
    """The thesis position flight on the EKF with the example sensors: with the output filter
    (the default) it completes, its estimate within the issue's bounds, and the true roll and
    pitch jitter (against the same flight on the truth) and the torque commands' noise are a
    fraction of those of the controllers reading the filter's state (output_tau = 0)."""
    from quadlab.estimation import flight_cost

    sc, truth = example
    assert sc.estimation.estimator.output_tau == 0.25  # the documented default
    on, off = _fly(sc, sc.estimation), _fly(sc, _with(sc, output_tau=0.0))
    assert on.ok and off.ok
    c_on, c_off = flight_cost(on, truth), flight_cost(off, truth)
    for a in ("roll", "pitch"):
        assert c_off[a + "_jitter"] > 1.0  # degrees: what flying on the estimate cost
        assert c_on[a + "_jitter"] < 0.4 * c_off[a + "_jitter"]
        assert c_on[a + "_jitter"] < 0.8 and c_on[a] < 0.7 * c_off[a]
    assert c_on["u2"] < 0.1 * c_off["u2"] and c_on["u3"] < 0.1 * c_off["u3"]
    m = on.estimation_metrics()
    assert m["rms_horizontal"] < 0.5 * sc.estimation.sensors.gps.position_std
    assert math.degrees(m["rms"]["phi"]) < 1.0 and math.degrees(m["rms"]["theta"]) < 1.0
    assert 0.85 < m["nees_in_band"] and 9 * 0.6 < m["nees_mean"] < 9 * 1.6


def test_the_jitter_comes_from_the_gps_not_the_gyro(example):
    """One thing at a time, the controllers on the filter's state: a perfect gyro leaves the
    jitter as it is; a near-perfect GPS removes most of it (its fixes step the position the
    x and y loops' derivative differences)."""
    import dataclasses

    from quadlab.estimation import flight_cost

    sc, truth = example
    s = sc.estimation.sensors
    base = flight_cost(_fly(sc, _with(sc, output_tau=0.0)), truth)
    gyro = dataclasses.replace(s, imu=dataclasses.replace(s.imu, gyro_noise=0.0,
                                                          gyro_bias_walk=0.0))
    gps = dataclasses.replace(s, gps=dataclasses.replace(s.gps, position_std=0.01,
                                                         velocity_std=0.01))
    no_gyro = flight_cost(_fly(sc, _with(sc, gyro, output_tau=0.0)), truth)
    no_gps = flight_cost(_fly(sc, _with(sc, gps, output_tau=0.0)), truth)
    for a in ("roll_jitter", "pitch_jitter"):
        assert no_gyro[a] == pytest.approx(base[a], rel=0.1)
        assert no_gps[a] < 0.2 * base[a]


def test_output_filter_law():
    """The offsets against the hand law: the position's integrates the velocity's over h,
    then both decay by exp(-h / tau); the controllers read the state less them, the attitude
    turned back by the attitude's."""
    from quadlab._engine import estimator as ke
    from quadlab._engine.sensors import EP_OUT_DECAY, pack_estimation

    tau, h = 0.25, 0.01
    ep = pack_estimation(SENSORS, Estimator(type="ekf", output_tau=tau), "ENU", 1000.0, 100.0,
                         9.81)[None]
    assert ep[0, EP_OUT_DECAY] == pytest.approx(math.exp(-h / tau), rel=1e-15)
    assert pack_estimation(SENSORS, Estimator(type="ekf", output_tau=0.0), "ENU", 1000.0,
                           100.0, 9.81)[EP_OUT_DECAY] == 0.0
    ex = np.zeros((1, ke.N_EX))
    ex[0, ke.X_Q] = 1.0
    ex[0, ke.X_P:ke.X_P + 3] = [1.0, 2.0, 3.0]
    ex[0, ke.X_OP:ke.X_OP + 3] = [0.1, 0.0, -0.2]
    ex[0, ke.X_OV:ke.X_OV + 3] = [0.5, 0.0, 0.0]
    ex[0, ke.X_OT:ke.X_OT + 3] = [0.01, 0.0, 0.0]
    ke.out_decay(ep, ex, 0, h)
    e = math.exp(-h / tau)
    assert ex[0, ke.X_OP:ke.X_OP + 3] == pytest.approx([(0.1 + h * 0.5) * e, 0.0, -0.2 * e])
    assert ex[0, ke.X_OV] == pytest.approx(0.5 * e) and ex[0, ke.X_OT] == pytest.approx(0.01 * e)
    xm = np.zeros(12)
    xm[[0, 2, 4]] = [1.0, 2.0, 3.0]
    ke.out_apply(ep, ex, 0, xm)
    assert xm[[0, 2, 4]] == pytest.approx([1.0 - (0.1 + h * 0.5) * e, 2.0, 3.0 + 0.2 * e])
    assert xm[1] == pytest.approx(-0.5 * e)
    # q (x) [1, -d/2] renormalised turns by 2 atan(d / 2) about x
    assert xm[6] == pytest.approx(-2 * math.atan(0.01 * e / 2), rel=1e-12)
    assert xm[8] == pytest.approx(0.0)
    # without the output filter the controllers read the filter's own state
    ep0 = ep.copy()
    ep0[0, EP_OUT_DECAY] = 0.0
    assert ke.out_pv(ep0, ex, 0, 0) == (1.0, 0.0)
    assert ke.out_q(ep0, ex, 0) == (1.0, 0.0, 0.0, 0.0)
    assert ke.out_pv(ep, ex, 0, 0)[0] == pytest.approx(xm[0], rel=1e-15)


def test_output_tau_bad_input(tmp_path):
    for bad in (-0.1, math.nan):
        with pytest.raises(InputError, match="estimator.output_tau"):
            Estimator(type="ekf", output_tau=bad)
    p = tmp_path / "s.toml"
    p.write_text('vehicle = "benigno2015"\n[estimator]\ntype = "ekf"\noutput_tau = -1.0\n'
                 '[sensors]\nimu = {}\ngps = {}\n')
    with pytest.raises(ScenarioError, match="output_tau"):
        load_scenarios(str(p))


def test_stuck_gyro_through_the_output_filter(position):
    """docs/faults.md: the gyro stuck over 4-4.5 s loses the thesis flight when the
    controllers fly on the filter's own state, and not through the default output filter."""
    from quadlab.faults import SensorFault

    sensors = Sensors(imu=ImuModel(), gps=GpsModel(), baro=BaroModel(), mag=MagModel(),
                      faults=(SensorFault("gyro", 4.0, 4.5, "stuck"),))
    off = _fly(position, Estimation(sensors, Estimator(type="ekf", output_tau=0.0)))
    on = _fly(position, Estimation(sensors, Estimator(type="ekf")))
    assert not off.ok and off.message.startswith("lost control")
    assert "after gyro stuck" in off.message
    assert on.ok and on.message == "completed 10 s (gyro stuck at 4 s)"
