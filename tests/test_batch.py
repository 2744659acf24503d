import math

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab.controllers import thesis_gains
from quadlab.frames import IX
from quadlab.metrics import METRIC_NAMES
from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.simulation.inputs import Disturbances, ReferenceSchedule, SimConfig
from quadlab.simulation.results import SimStatus
from quadlab.simulation.single import simulate_loop
from quadlab.tuning import loop_margins

V = Vehicle.preset("benigno2015")
ALL = ("x", "y", "z", "roll", "pitch", "yaw")


def mixed_members(n=6):
    g = thesis_gains("ENU").replace(loops=ALL)
    refs = ReferenceSchedule(steps={"z": [(0.0, 1.0)], "x": [(0.0, 0.5)], "psi": [(1.0, 0.3)]})
    rng = np.random.default_rng(4)
    out = []
    for k in range(n):
        f = 1 + 0.15 * rng.uniform(-1, 1, 2)
        dist = Disturbances(turbulence_std=0.2, force_steps=((2.0, 0.5, -0.3, 0.0),),
                            sensor_noise_std=(0.0,) * 6 + (1e-3, 0, 1e-3, 0, 1e-3, 0),
                            control_delay=k % 2, payload_time=2.5, payload_mass=0.1, seed=k)
        out.append(BatchMember(V.replace(m=V.m * f[0], Ixx=V.Ixx * f[1]), g, refs,
                               disturbances=dist, controller_vehicle=V))
    return out


@pytest.fixture(scope="module")
def batch():
    mem = mixed_members()
    return mem, simulate_batch(mem, config=SimConfig(duration=4.0), record="full")


def test_member_equals_single_simulation_bit_for_bit(batch):
    mem, res = batch
    for k, m in enumerate(mem):
        single = simulate_loop(m.vehicle, m.gains, m.references, config=SimConfig(duration=4.0),
                               disturbances=m.disturbances, controller_vehicle=V)
        member = res.member(k)
        np.testing.assert_array_equal(member.x, single.x)
        np.testing.assert_array_equal(member.u_cmd, single.u_cmd)
        assert member.status is single.status


def test_streaming_metrics_equal_step_metrics(batch):
    mem, res = batch
    for k, m in enumerate(mem):
        single = simulate_loop(m.vehicle, m.gains, m.references, config=SimConfig(duration=4.0),
                               disturbances=m.disturbances, controller_vehicle=V)
        single.position_loop = True
        ref = single.metrics()
        for loop in ("x", "y", "z", "yaw"):
            for name in METRIC_NAMES:
                a = res.metrics[loop][name][k]
                b = getattr(ref[loop], name)
                if math.isnan(b):
                    assert math.isnan(a), (loop, name)
                else:
                    assert a == pytest.approx(b, rel=1e-9, abs=1e-12), (loop, name)
        # roll and pitch follow the position loop: no final value known in advance
        assert math.isnan(res.metrics["roll"]["overshoot_pct"][k])


def test_summary_mode_matches_full(batch):
    mem, full = batch
    summ = simulate_batch(mem, config=SimConfig(duration=4.0))
    assert summ.records is None
    np.testing.assert_array_equal(summ.final_state, full.final_state)
    for name in METRIC_NAMES:
        np.testing.assert_array_equal(summ.metrics["z"][name], full.metrics["z"][name])


def test_seeded_and_independent_of_threads(batch):
    import numba

    mem, res = batch
    numba.set_num_threads(1)
    try:
        again = simulate_batch(mem, config=SimConfig(duration=4.0))
    finally:
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    np.testing.assert_array_equal(again.final_state, res.final_state)


def test_diverging_member_is_recorded_not_fatal():
    g = thesis_gains("ENU")
    bad = g.replace(z=g.z.with_gains(-20.0, 0.75, -8.0))
    refs = ReferenceSchedule(steps={"z": [(0.0, 1.0)]})
    res = simulate_batch([BatchMember(V, g, refs), BatchMember(V, bad, refs)],
                         config=SimConfig(duration=3.0))
    # it flies off (ideal actuators): 50 m from its reference after about half a second
    assert res.status_names() == ["completed", "out of bounds"]
    assert "max_distance 50 m" in res.messages()[1]
    assert res.t_end[1] < 3.0 and res.t_end[0] == pytest.approx(3.0)


def test_bad_batches():
    g = thesis_gains("ENU")
    with pytest.raises(ValueError, match="at least one"):
        simulate_batch([])
    with pytest.raises(ValueError, match="same loops"):
        simulate_batch([BatchMember(V, g), BatchMember(V, g.replace(loops=("z",)))])
    with pytest.raises(ValueError, match="summary"):
        simulate_batch([BatchMember(V, g)], record="all")
    with pytest.raises(ValueError, match="GB"):
        simulate_batch([BatchMember(V, g)] * 10, record="full", max_record_bytes=1e3)


# ------------------------------------------------------------ disturbances (physics)
def test_constant_force_is_rejected_by_the_integral_and_moves_x_open_loop():
    """A 1 N force on a hovering vehicle without position control: x'' = F/m exactly."""
    g = thesis_gains("ENU")  # attitude/altitude loops only
    dist = Disturbances(force_steps=((0.0, 1.0, 0.0, 0.0),))
    res = simulate_loop(V, g, config=SimConfig(duration=1.0), disturbances=dist)
    t = res.t
    np.testing.assert_allclose(res.x[:, IX.x], 0.5 * (1.0 / V.m) * t**2, rtol=1e-9, atol=1e-12)


def test_payload_steps_the_mass_and_the_z_integral_recovers():
    g = thesis_gains("ENU")
    dist = Disturbances(payload_time=1.0, payload_mass=0.3)
    res = simulate_loop(V, g, config=SimConfig(duration=60.0, physics_hz=100.0),
                        disturbances=dist)
    z = res.x[:, IX.z]
    assert z[100] == pytest.approx(0.0, abs=1e-12)  # nothing happens before t = 1 s
    assert z[200] < -0.05  # the extra 0.3 kg pulls it down to about -dm g / Kp ...
    # ... and the integral action restores hover through the slow closed-loop pole:
    # (m + dm) s^3 + Kd s^2 + Kp s + Ki has a real root near -Ki/Kp
    roots = np.roots([V.m + 0.3, g.z.kd, g.z.kp, g.z.ki])
    slow = roots[np.argmin(np.abs(roots))].real
    predicted = -(0.3 * V.g / g.z.kp) * math.exp(slow * (res.t[-1] - 1.0))
    assert z[-1] == pytest.approx(predicted, rel=0.2)
    assert abs(z[-1]) < abs(z[200]) / 5


def test_turbulence_statistics_and_seed():
    g = thesis_gains("ENU").replace(loops=ALL)
    dist = Disturbances(turbulence_std=0.5, turbulence_tau=0.5, seed=7)
    a = simulate_loop(V, g, config=SimConfig(duration=20.0), disturbances=dist)
    b = simulate_loop(V, g, config=SimConfig(duration=20.0), disturbances=dist)
    np.testing.assert_array_equal(a.x, b.x)
    c = simulate_loop(V, g, config=SimConfig(duration=20.0),
                      disturbances=Disturbances(turbulence_std=0.5, turbulence_tau=0.5, seed=8))
    assert not np.array_equal(a.x, c.x)
    assert 0.001 < np.std(a.x[:, IX.x]) < 1.0


def test_rng_normal_moments():
    from quadlab._engine.loop import rng_normal, rng_seed

    st = np.zeros(1, dtype=np.uint64)
    rng_seed(st, 123)
    v = np.array([rng_normal(st) for _ in range(20000)])
    assert abs(v.mean()) < 0.03 and v.std() == pytest.approx(1.0, abs=0.03)


def test_sensor_bias_shifts_the_equilibrium():
    g = thesis_gains("ENU")
    bias = [0.0] * 12
    bias[IX.phi] = 0.02  # the controller believes it is rolled by 0.02 rad
    res = simulate_loop(V, g, config=SimConfig(duration=20.0),
                        disturbances=Disturbances(sensor_bias=tuple(bias)))
    assert res.x[-1, IX.phi] == pytest.approx(-0.02, abs=1e-3)


def test_delay_margin_predicted_by_the_phase_margin():
    """The yaw loop's phase margin (~50 deg at ~61 rad/s) allows ~14 ms of delay: one
    sample (10 ms) is stable, two (20 ms) are not."""
    g = thesis_gains("ENU")
    rep = loop_margins(V, "yaw", g.yaw)
    delay_margin = math.radians(rep["phase_margin_deg"]) / rep["gain_crossover_rad_s"]
    assert 0.01 < delay_margin < 0.02
    refs = ReferenceSchedule(steps={"psi": [(0.0, 0.1)]})
    one = simulate_loop(V, g, refs, config=SimConfig(duration=10.0),
                        disturbances=Disturbances(control_delay=1))
    two = simulate_loop(V, g, refs, config=SimConfig(duration=10.0),
                        disturbances=Disturbances(control_delay=2))
    assert one.ok and abs(one.x[-1, IX.psi] - 0.1) < 1e-3
    # the unstable yaw loop spins the vehicle up until its body rate passes the 50 rad/s limit
    assert two.status is SimStatus.LOST_CONTROL and "body rate" in two.message


def test_bad_disturbances():
    with pytest.raises(ValueError, match="force_steps"):
        Disturbances(force_steps=((0.0, 1.0),))
    with pytest.raises(ValueError, match="control_delay"):
        Disturbances(control_delay=-1)
    with pytest.raises(ValueError, match="turbulence_tau"):
        Disturbances(turbulence_tau=0.0)
    with pytest.raises(ValueError, match="sensor_noise_std"):
        Disturbances(sensor_noise_std=(-1.0,) * 12)


def test_python_controller_sees_the_same_disturbance_models():
    """Delay, bias and forces act on a Python controller as on the compiled one."""
    from quadlab.controllers import CascadePID

    g = thesis_gains("ENU")
    bias = [0.0] * 12
    bias[IX.phi] = 0.02
    dist = Disturbances(control_delay=1, sensor_bias=tuple(bias),
                        force_steps=((1.0, 0.0, 0.3, 0.0),))
    compiled = simulate_loop(V, g, config=SimConfig(duration=3.0), disturbances=dist)
    python = simulate_loop(V, CascadePID(g, V), config=SimConfig(duration=3.0),
                           disturbances=dist)
    np.testing.assert_allclose(python.x, compiled.x, atol=1e-12)


# ------------------------------------------------------------ wind, drag, gyroscopic torque
def test_linear_drag_in_a_constant_wind_is_a_first_order_lag():
    """Level hover (no position loop) in a 2 m/s wind with linear drag c: v = W (1 - e^-ct/m)."""
    g = thesis_gains("ENU")
    c = 0.3
    dist = Disturbances(wind_velocity=(2.0, 0.0, 0.0), drag_linear=c)
    res = simulate_loop(V, g, config=SimConfig(duration=5.0), disturbances=dist)
    np.testing.assert_allclose(res.x[:, IX.xd], 2.0 * (1 - np.exp(-c * res.t / V.m)),
                               atol=1e-9)


def test_quadratic_drag_decay():
    """No wind, quadratic drag, initial speed r0: r(t) = r0 / (1 + (c2/m) r0 t)."""
    g = thesis_gains("ENU")
    c2 = 0.2
    x0 = np.zeros(12)
    x0[IX.yd] = 3.0
    res = simulate_loop(V, g, x0=x0, config=SimConfig(duration=4.0),
                        disturbances=Disturbances(drag_quadratic=c2))
    np.testing.assert_allclose(res.x[:, IX.yd], 3.0 / (1 + c2 / V.m * 3.0 * res.t), atol=1e-9)


def test_one_minus_cosine_gust_acts_through_the_drag():
    g = thesis_gains("ENU")
    c = 0.5
    dist = Disturbances(drag_linear=c, gust_time=1.0, gust_duration=2.0,
                        gust_velocity=(0.0, 3.0, 0.0))
    res = simulate_loop(V, g, config=SimConfig(duration=4.0), disturbances=dist)
    # the exact solution with the wind held over each control period
    h, a = 0.01, math.exp(-c * 0.01 / V.m)
    v = 0.0
    expected = []
    for k in range(400):
        t = k * h
        w = 1.5 * (1 - math.cos(2 * math.pi * (t - 1.0) / 2.0)) if 1.0 <= t <= 3.0 else 0.0
        expected.append(v)
        v = w + (v - w) * a
    np.testing.assert_allclose(res.x[:-1:10, IX.yd], expected, atol=1e-9)
    assert max(expected) > 0.2


def test_gyroscopic_torque_sign_and_size():
    """With body roll rate wx and signed rotor-speed sum Omega_r, the pitch acceleration
    changes by sigma Jr Omega_r wx / Iyy (and roll by -sigma Jr Omega_r wy / Ixx)."""
    from quadlab._engine import lanes
    from quadlab.model import vehicle_params

    for frame, sigma in (("ENU", 1.0), ("NED", -1.0)):
        p = tuple(vehicle_params(V, frame))
        q = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        v = (0.0, 0.0, 0.0, 1.5, -0.7, 0.0)  # roll and pitch rates at level attitude
        u = (V.m * V.g, 0.0, 0.0, 0.0)
        omega_r = 40.0
        off = lanes.accel(1, q[3], q[4], q[5], *v, *u, p, (0.0,) * 9)
        on = lanes.accel(1, q[3], q[4], q[5], *v, *u, p, (0.0,) * 8 + (sigma * V.Jr * omega_r,))
        assert on[4] - off[4] == pytest.approx(sigma * V.Jr * omega_r * 1.5 / V.Iyy, rel=1e-12)
        assert on[3] - off[3] == pytest.approx(sigma * V.Jr * omega_r * 0.7 / V.Ixx, rel=1e-12)


def test_gyroscopic_option_changes_nothing_at_hover_and_couples_a_roll_step():
    g = thesis_gains("ENU")
    refs = ReferenceSchedule(steps={"phi": [(0.0, 0.1)]})
    off = simulate_loop(V, g, refs, config=SimConfig(duration=2.0))
    on = simulate_loop(V, g, refs, config=SimConfig(duration=2.0, rotor_gyroscopic=True))
    hover_on = simulate_loop(V, g, config=SimConfig(duration=2.0, rotor_gyroscopic=True))
    np.testing.assert_array_equal(hover_on.x, simulate_loop(V, g, config=SimConfig(
        duration=2.0)).x)
    assert np.max(np.abs(off.x[:, IX.theta])) == 0.0
    assert np.max(np.abs(on.x[:, IX.theta])) > 1e-6  # the roll manoeuvre couples into pitch


def test_lane_count_does_not_change_the_numbers():
    """Full groups, groups of 3 or one vehicle at a time (the scalar path): the same bits."""
    mem = mixed_members(11)
    cfg = SimConfig(duration=1.5)
    ref = simulate_batch(mem, config=cfg)
    for lanes in (1, 3):
        other = simulate_batch(mem, config=cfg, lanes=lanes)
        np.testing.assert_array_equal(other.final_state, ref.final_state)
        for loop in ("x", "z"):
            np.testing.assert_array_equal(other.metrics[loop]["itae"], ref.metrics[loop]["itae"])


@pytest.mark.parametrize("lanes", [0, 17, 2.0])
def test_lane_count_is_checked(lanes):
    with pytest.raises(ValueError, match="lanes must be an integer from 1 to 16"):
        simulate_batch(mixed_members(1), config=SimConfig(duration=0.1), lanes=lanes)
