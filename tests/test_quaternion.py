"""The quaternion plant (issue 19): attitude without gimbal lock.

It must be the thesis model (Euler-Lagrange) where that is regular, agree with an independent
rotation-matrix integration where it is not, keep batch members equal to single runs bit for
bit, and let SE(3) recover a flight that starts at pitch 90 deg with a 25 rad/s roll spin.
"""

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadlab.config.scenarios import load_scenarios
from quadlab.controllers.cascade import thesis_gains
from quadlab.errors import ScenarioError
from quadlab.frames import (
    IX,
    euler_to_quaternion,
    quaternion_matrix,
    quaternion_to_euler,
    rotation_matrix,
)
from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.simulation.inputs import Disturbances, ReferenceSchedule, SimConfig
from quadlab.simulation.results import SimStatus
from quadlab.simulation.single import simulate, simulate_loop
from quadlab.vehicle import Vehicle

V = Vehicle.preset("benigno2015")


def tilt_deg(x):
    return np.degrees(np.arccos(np.clip(np.cos(x[:, IX.phi]) * np.cos(x[:, IX.theta]), -1, 1)))


# ----------------------------------------------------------------- conversions
def test_quaternion_conversions_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(200):
        phi, psi = rng.uniform(-math.pi, math.pi, 2)
        theta = rng.uniform(-1.5, 1.5)
        q = euler_to_quaternion(phi, theta, psi)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(quaternion_matrix(q), rotation_matrix(phi, theta, psi),
                                   atol=1e-15)
        np.testing.assert_allclose(quaternion_to_euler(q), (phi, theta, psi), atol=1e-12)
    for theta in (math.pi / 2, -math.pi / 2):  # gimbal lock: some triple of the same rotation
        q = euler_to_quaternion(0.7, theta, -0.4)
        np.testing.assert_allclose(rotation_matrix(*quaternion_to_euler(q)),
                                   quaternion_matrix(q), atol=1e-12)
    with pytest.raises(ValueError, match="quaternion"):
        quaternion_to_euler([0.0, 0.0, 0.0, 0.0])


# ----------------------------------------------------------------- the thesis model
@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_quaternion_plant_equals_euler_lagrange_away_from_gimbal_lock(frame):
    """The thesis position flight with wind, drag and the rotor gyroscopic torque: the two
    plants differ by their integration error only, which falls as h^4."""
    sc = load_scenarios("thesis")[4]
    gains = thesis_gains(frame).replace(loops=sc.controller.loops)
    refs = ReferenceSchedule(steps={"x": [(0.0, 1.0)], "y": [(0.0, 1.0)],
                                    "z": [(0.0, 1.0 if frame == "ENU" else -1.0)]})
    dist = Disturbances(wind_velocity=(1.0, -0.5, 0.0), drag_linear=0.2, gust_time=2.0,
                        gust_duration=1.0, gust_velocity=(0.0, 2.0, 0.0))
    diffs = []
    for hz in (1000.0, 2000.0):
        runs = {}
        for model in ("euler-lagrange", "quaternion"):
            cfg = SimConfig(duration=10.0, physics_hz=hz, model=model, rotor_gyroscopic=True,
                            actuators="rotors")
            runs[model] = simulate_loop(V, gains, refs, frame=frame, config=cfg,
                                        disturbances=dist)
            assert runs[model].ok, runs[model].message
        assert np.abs(runs["euler-lagrange"].x[:, IX.theta]).max() > 0.05  # it does tilt
        d = np.abs(runs["quaternion"].x - runs["euler-lagrange"].x)
        diffs.append(d)
    angles = [IX.x, IX.y, IX.z, IX.phi, IX.theta, IX.psi]
    assert diffs[0][:, angles].max() < 1e-9  # positions and angles at 1 kHz
    assert diffs[1].max() < 1e-9  # everything at 2 kHz
    assert diffs[0].max() / diffs[1].max() > 8  # fourth order: 16x for half the step


def test_open_loop_flip_agrees_with_a_rotation_matrix_integration():
    """Issue 19's flip: a full roll, then a pitch excursion through 90 deg, the inputs held
    10 ms each. The Euler-angle plant cannot fly it (it stops at 90 deg); the quaternion
    plant agrees with solve_ivp on R (3x3), omega, position and velocity."""
    rng = np.random.default_rng(7)
    h, n = 0.01, 120
    U = np.zeros((n, 4))
    U[:, 0] = V.m * V.g * (1 + 0.1 * rng.standard_normal(n))
    # a full roll (2 pi rad: spin up 0.3 s, spin down 0.3 s), then a pitch excursion of
    # 3 rad commanded the same way, through 90 deg
    a2 = 2 * math.pi / 0.3**2 * V.Ixx / V.l
    a3 = 3.0 / 0.25**2 * V.Iyy / V.l
    U[:30, 1], U[30:60, 1] = a2, -a2
    U[60:85, 2], U[85:110, 2] = a3, -a3

    class OpenLoop:
        def reset(self):
            self.k = 0

        def step(self, t, x, reference):
            return U[int(round(t / h))]

    euler = simulate_loop(V, OpenLoop(), config=SimConfig(duration=n * h, model="newton-euler"))
    assert euler.status is SimStatus.DIVERGED and "90 deg" in euler.message
    quat = simulate_loop(V, OpenLoop(), config=SimConfig(duration=n * h, model="quaternion"))
    assert quat.ok, quat.message
    assert np.abs(quat.x[:, IX.theta]).max() > math.radians(89.9)
    assert quat.x[:, IX.phi].max() == pytest.approx(2 * math.pi, abs=1e-6)

    J = np.array([V.Ixx, V.Iyy, V.Izz])

    def f(t, y, u):
        R = y[6:15].reshape(3, 3)
        w = y[15:18]
        a = u[0] / V.m * R[:, 2] - np.array([0.0, 0.0, V.g])
        tau = np.array([V.l * u[1], V.l * u[2], u[3]])
        wd = (tau - np.cross(w, J * w)) / J
        Rd = R @ np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        return np.concatenate([y[3:6], a, Rd.ravel(), wd])

    y = np.concatenate([np.zeros(6), np.eye(3).ravel(), np.zeros(3)])
    for k in range(n):
        y = solve_ivp(f, (0, h), y, args=(U[k],), method="DOP853", rtol=1e-12,
                      atol=1e-12).y[:, -1]
    xf = quat.x[-1]
    np.testing.assert_allclose(xf[[0, 2, 4]], y[0:3], atol=1e-8)
    np.testing.assert_allclose(xf[[1, 3, 5]], y[3:6], atol=1e-8)
    R = rotation_matrix(xf[IX.phi], xf[IX.theta], xf[IX.psi])
    np.testing.assert_allclose(R, y[6:15].reshape(3, 3), atol=1e-8)


# ----------------------------------------------------------------- batch = single
@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_batch_members_equal_single_runs_bit_for_bit(frame):
    g = thesis_gains(frame)
    up = 1.0 if frame == "ENU" else -1.0
    refs = ReferenceSchedule(steps={"z": [(0.0, up)], "phi": [(1.0, 0.2)],
                                    "theta": [(2.0, -0.1)], "psi": [(0.5, 0.3)]})
    x0 = np.zeros(12)
    x0[IX.phi], x0[IX.psid] = 1.2, 4.0
    members = [BatchMember(V.replace(m=m), g, refs, x0=x0 if k % 2 else None,
                           disturbances=Disturbances(seed=k, turbulence_std=0.2,
                                                     sensor_noise_std=(0.001,) * 12),
                           controller_vehicle=V)
               for k, m in enumerate((1.0, 1.1, 1.2, 1.3, 1.4))]
    for ground in (None, -0.5):
        cfg = SimConfig(duration=3.0, model="quaternion", actuators="rotors",
                        ground_height=ground)
        res = simulate_batch(members, frame=frame, config=cfg, record="full")
        for k, mb in enumerate(members):
            one = simulate_loop(mb.vehicle, mb.gains, mb.references, frame=frame, config=cfg,
                                x0=mb.x0, disturbances=mb.disturbances, controller_vehicle=V)
            np.testing.assert_array_equal(res.member(k).x, one.x)
            assert res.status_names()[k] == one.status.value


# ----------------------------------------------------------------- no gimbal lock
SPIN_AT_90 = """
duration = 4.0
frame = "{frame}"
[simulation]
model = "quaternion"
[controller]
type = "se3"
[initial]
position = [0.0, 0.0, {z}]
{attitude}
rates = [25.0, 0.0, 0.0]      # Euler rates; at pitch 90 deg phid is the body roll rate
[references]
x = [[0.0, 0.0]]
"""


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("attitude", ["attitude = [0.0, 1.5707963267948966, 0.0]",
                                      "quaternion = [0.7071067811865476, 0.0, "
                                      "0.7071067811865476, 0.0]"])
def test_se3_recovers_from_pitch_90_with_a_25_rad_s_roll_spin(tmp_path, frame, attitude):
    z = 10.0 if frame == "ENU" else -10.0
    f = tmp_path / "spin.toml"
    f.write_text(SPIN_AT_90.format(frame=frame, z=z, attitude=attitude))
    sc = load_scenarios(f)[0]
    assert sc.x0[IX.theta] == pytest.approx(math.pi / 2, abs=1e-12)
    res = simulate(sc)
    assert res.ok, res.message
    tilt = tilt_deg(res.x)
    assert tilt[0] == pytest.approx(90.0, abs=1e-6)
    level = res.t[np.argmax(tilt < 5.0)]
    assert 0.0 < level < 0.5 and np.all(tilt[res.t > 1.0] < 5.0)
    np.testing.assert_allclose(res.x[-1, [IX.x, IX.y, IX.z]], [0.0, 0.0, z], atol=0.01)
    assert np.abs(res.x[-1, [IX.phid, IX.thetad, IX.psid]]).max() < 0.01
    # the Euler-angle plant cannot even start there
    with pytest.raises(ScenarioError, match="gimbal lock"):
        load_scenarios(f, {"simulation": {"model": "newton-euler"}})


def test_quaternion_plant_outcomes():
    """The loss-of-control checks read the quaternion plant's own tilt and body rates."""
    class Constant:
        def __init__(self, u):
            self.u = np.asarray(u, dtype=float)

        def reset(self):
            pass

        def step(self, t, x, reference):
            return self.u

    x0 = np.zeros(12)
    x0[IX.phi] = math.radians(120.0)
    res = simulate_loop(V, Constant([0, 0, 0, 0]), x0=x0,
                        config=SimConfig(duration=3.0, model="quaternion"))
    assert res.status is SimStatus.LOST_CONTROL and "tilted 120 deg" in res.message
    assert "t = 1.01 s" in res.message
    res = simulate_loop(V, Constant([V.m * V.g, 1.0, 0, 0]),
                        config=SimConfig(duration=5.0, model="quaternion"))
    t_limit = 50.0 * V.Ixx / V.l
    t_stop = float(res.message.split("at t = ")[1].split(" s")[0])
    assert res.status is SimStatus.LOST_CONTROL and t_limit < t_stop <= t_limit + 0.01 + 1e-9


def test_takeoff_example_with_the_quaternion_plant():
    path = Path(__file__).resolve().parents[1] / "examples" / "takeoff_landing.toml"
    sc = load_scenarios(path, {"simulation": {"model": "quaternion"}})[0]
    ref = load_scenarios(path)[0]
    a, b = simulate(sc), simulate(ref)
    assert a.ok and b.ok
    assert a.x[-1, IX.z] == 0.0 and a.x[:, IX.z].min() == 0.0
    assert np.abs(a.x[:, IX.z] - b.x[:, IX.z]).max() < 1e-6


@pytest.mark.parametrize("text, needle", [
    ("[initial]\nquaternion = [1.0, 0.1, 0.0, 0.0]\n", "initial.quaternion"),
    ("[initial]\nquaternion = [1.0, 0.0, 0.0]\n", "initial.quaternion"),
    ("[initial]\nattitude = [0.1, 0.0, 0.0]\nquaternion = [1.0, 0.0, 0.0, 0.0]\n",
     "'attitude' or 'quaternion'"),
    ("[simulation]\nmodel = \"quaternions\"\n", "simulation.model"),
])
def test_bad_quaternion_input_names_the_field(tmp_path, text, needle):
    f = tmp_path / "q.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match=needle):
        load_scenarios(f)


def test_yaw_is_unwrapped():
    """A torque-free spin about the body z axis (a principal axis) at hover thrust:
    psi = 5 t exactly, continuous through +-pi (the figures' axis)."""
    class Hover:
        def reset(self):
            pass

        def step(self, t, x, reference):
            return [V.m * V.g, 0.0, 0.0, 0.0]

    x0 = np.zeros(12)
    x0[IX.psid] = 5.0
    res = simulate_loop(V, Hover(), x0=x0, config=SimConfig(duration=3.0))
    np.testing.assert_allclose(res.x[:, IX.psi], 5.0 * res.t, atol=1e-9)
    np.testing.assert_allclose(res.x[:, IX.psid], 5.0, atol=1e-9)


def test_upset_recovery_example_through_the_cli(tmp_path, capsys):
    from quadlab.cli import main

    example = Path(__file__).resolve().parents[1] / "examples" / "upset_recovery_se3.toml"
    out = tmp_path / "upset"
    assert main(["simulate", str(example), "--out", str(out)]) == 0  # as in docs/outcomes.md
    assert "upset-recovery: completed" in capsys.readouterr().out
    data = np.loadtxt(out / "upset-recovery.csv", delimiter=",", skiprows=1)
    t, x = data[:, 0], data[:, 1:13]
    tilt = tilt_deg(x)
    assert tilt[0] == pytest.approx(90.0, abs=1e-6) and x[0, IX.phid] == 25.0
    assert t[np.argmax(tilt < 5.0)] < 0.3
    np.testing.assert_allclose(x[-1, [IX.x, IX.y, IX.z]], [0.0, 0.0, 10.0], atol=0.01)
    assert (out / "upset-recovery-response.png").stat().st_size > 10_000


def test_atan2v_agrees_with_libm():
    """The call-free atan2 of the vectorised Euler conversion, against numpy's (libm)."""
    from numba import njit

    from quadlab._engine.lanes import atan2v

    @njit
    def many(ys, xs, out):
        for i in range(ys.size):
            out[i] = atan2v(ys[i], xs[i])

    rng = np.random.default_rng(1)
    n = 400_000
    ys = np.concatenate([rng.normal(size=n), 10 ** rng.uniform(-8, 8, n) * rng.choice([-1, 1], n),
                         [0.0, 0.0, 1.0, -1.0, 1.0, 0.0, 1e-300, 1e300]])
    xs = np.concatenate([rng.normal(size=n), 10 ** rng.uniform(-8, 8, n) * rng.choice([-1, 1], n),
                         [0.0, 1.0, 0.0, 0.0, 1.0, -1.0, 1.0, -1.0]])
    out = np.empty_like(ys)
    many(ys, xs, out)
    assert np.abs(out - np.arctan2(ys, xs)).max() <= 4.5e-16
