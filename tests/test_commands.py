"""Command levels of a Python controller: U1..U4, thrust + body rates, rotor speeds."""

import math

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab.config.scenarios import load_scenarios
from quadlab.controllers import GeometricController, RateLoopGains, RotorSpeeds, ThrustRates
from quadlab.controllers.commands import RateLoopState, rate_loop_step
from quadlab.frames import euler_rates_matrix
from quadlab.mixer import mixing_matrix
from quadlab.simulation.inputs import Disturbances, SimConfig
from quadlab.simulation.results import SimStatus
from quadlab.simulation.single import simulate, simulate_loop
from quadlab.simulation.trajectory import tracking_metrics
from quadlab.studies.compare import default_cases

V = Vehicle.preset("benigno2015")
HOVER = V.m * V.g


class Constant:
    """Returns the same command every step (and the rate loop gains, if given)."""

    def __init__(self, command, rate_loop=None):
        self.command = command
        self.rate_loop = rate_loop

    def reset(self):
        pass

    def step(self, t, x, reference):
        return self.command


def body_rates(res):
    """Body rates of every record (rad/s), from the Euler angles and rates."""
    return np.array([euler_rates_matrix(x[6], x[8]) @ x[[7, 9, 11]] for x in res.x])


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_a_roll_rate_step_is_the_first_order_response_of_the_p_loop(frame):
    # About one principal axis from rest the gyroscopic terms vanish and the torque is constant
    # over each physics step, so the sampled P loop is exactly e[k+1] = (1 - kp dt) e[k].
    # That is the continuous 1 - exp(-kp t) to within exp(-a k) - (1 - a)^k <=
    # k c exp(-a k) <= c / (a e), c = -ln(1 - a) - a (a = kp dt = 0.05: 0.0095 of the step).
    kp, dt, step = 50.0, 1e-3, 1.0
    cfg = SimConfig(duration=0.2)
    res = simulate_loop(V, Constant(ThrustRates(HOVER, step, 0.0, 0.0)), frame=frame, config=cfg)
    assert res.ok
    p = body_rates(res)[:, 0]
    k = np.arange(len(p))
    np.testing.assert_allclose(p, step * (1 - (1 - kp * dt) ** k), rtol=0, atol=1e-12)
    continuous = step * (1 - np.exp(-kp * res.t))
    a = kp * dt
    assert np.max(np.abs(p - continuous)) <= (-math.log(1 - a) - a) / (a * math.e) * step
    # the documented time constant 1/kp = 20 ms: 63.2 % reached within one physics step of it
    t63 = res.t[np.argmax(p >= (1 - math.exp(-1)) * step)]
    assert abs(t63 - 1 / kp) <= dt + 1e-12
    # the other axes stay at rest
    np.testing.assert_allclose(body_rates(res)[:, 1:], 0.0, atol=1e-12)


def test_a_slower_rate_loop_is_sampled_at_its_rate():
    # at rate_hz = control rate = 100 Hz the error halves every sample with kp h = 0.5, the
    # torque held over the sample's 10 physics steps (again exact about a principal axis)
    gains = RateLoopGains(kp=50.0, rate_hz=100.0)
    res = simulate_loop(V, Constant(ThrustRates(HOVER, 0.0, 0.8, 0.0), gains),
                        config=SimConfig(duration=0.1))
    q = body_rates(res)[::10, 1]
    np.testing.assert_allclose(q, 0.8 * (1 - 0.5 ** np.arange(len(q))), atol=1e-12)
    with pytest.raises(ValueError, match="rate_hz = 300 Hz must be a whole multiple"):
        simulate_loop(V, Constant(ThrustRates(HOVER, 0, 0, 0), RateLoopGains(rate_hz=300.0)),
                      config=SimConfig(duration=0.1))


def test_the_gyroscopic_feed_forward_decouples_the_axes():
    # All three axes stepped at once on an asymmetric body: with the feed-forward each axis is
    # its own first-order loop, to the change of omega x J omega within a physics step (the
    # torque is held over it): measured 2.0e-3 rad/s of steps up to 4 rad/s.
    v = V.replace(Ixx=0.008, Iyy=0.012, Izz=0.02)
    wd = np.array([2.0, -3.0, 4.0])
    res = simulate_loop(v, Constant(ThrustRates(v.m * v.g, *wd)), config=SimConfig(duration=0.2))
    w = body_rates(res)
    ideal = wd * (1 - 0.95 ** np.arange(len(w)))[:, None]
    assert np.max(np.abs(w - ideal)) < 2.5e-3
    # the same P law without the feed-forward (Euler's equations by RK4, the torque held over
    # each 1 ms step) is coupled: 0.23 rad/s off on roll
    J = np.array([v.Ixx, v.Iyy, v.Izz])

    def f(w, tau):
        return (tau - np.cross(w, J * w)) / J

    h, w_nf, far = 1e-3, np.zeros(3), 0.0
    for k in range(1, 201):
        tau = J * 50.0 * (wd - w_nf)
        k1 = f(w_nf, tau)
        k2 = f(w_nf + h / 2 * k1, tau)
        k3 = f(w_nf + h / 2 * k2, tau)
        k4 = f(w_nf + h * k3, tau)
        w_nf = w_nf + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        far = max(far, np.max(np.abs(w_nf - ideal[k])))
    assert far > 0.2


def test_rate_loop_integral_and_derivative():
    g = RateLoopGains(kp=10.0, ki=100.0, kd=0.5, integral_limit=0.01)
    J = np.ones(3)
    s = RateLoopState()
    tau, s = rate_loop_step(g, s, [1.0, 0, 0], [0.0, 0, 0], J, 0.01)
    assert tau[0] == pytest.approx(10.0)  # P only: the integral starts at 0, no derivative yet
    assert s.integral[0] == pytest.approx(0.01)
    tau, s = rate_loop_step(g, s, [1.0, 0, 0], [0.2, 0, 0], J, 0.01)
    # kp e + ki I - kd (omega - omega_prev) / h = 8 + 1 - 10; the integral clamped at 0.01
    assert tau[0] == pytest.approx(8.0 + 1.0 - 10.0)
    assert s.integral[0] == pytest.approx(0.01)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_hover_on_thrust_and_zero_rates_holds_position(frame):
    up = 1.0 if frame == "ENU" else -1.0
    x0 = np.zeros(12)
    x0[4] = 2.0 * up
    res = simulate_loop(V, Constant(ThrustRates(HOVER, 0.0, 0.0, 0.0)), frame=frame, x0=x0,
                        config=SimConfig(duration=5.0))
    assert res.ok
    np.testing.assert_allclose(res.x[:, [0, 2, 4]], [[0.0, 0.0, 2.0 * up]] * len(res.t),
                               atol=1e-9)
    np.testing.assert_allclose(res.u[:, 0], HOVER, rtol=0, atol=0)
    # a thrust short of hover descends (the thrust axis and its sign are right in both frames)
    res = simulate_loop(V, Constant(ThrustRates(0.9 * HOVER, 0.0, 0.0, 0.0)), frame=frame,
                        x0=x0, config=SimConfig(duration=1.0))
    assert up * (res.x[-1, 4] - x0[4]) == pytest.approx(-0.5 * 0.1 * V.g, rel=1e-6)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_rotor_speeds_are_mixed_exactly_and_clipped_with_rotors(frame):
    w = np.array([60.0, 57.0, 58.5, 59.0])
    M = mixing_matrix(V, frame)
    cfg = SimConfig(duration=0.05)
    res = simulate_loop(V, Constant(RotorSpeeds.of(w)), frame=frame, config=cfg)
    assert res.ok
    assert np.array_equal(res.u[:-1], np.tile(M @ (w * w), (len(res.t) - 1, 1)))
    assert not res.saturated.any()
    # with the rotor layer the speeds are the motor commands, clipped to [w_min, w_max]
    v = V.replace(w_min=20.0, w_max=70.0)
    w = np.array([80.0, 10.0, 58.0, 62.0])
    res = simulate_loop(v, Constant(RotorSpeeds.of(w)), frame=frame,
                        config=SimConfig(duration=0.05, actuators="rotors", motor_tau=0.0))
    clipped = np.clip(w, 20.0, 70.0)
    np.testing.assert_allclose(res.w[:-1], np.tile(clipped, (len(res.t) - 1, 1)), rtol=1e-12)
    assert res.saturated[:-1].tolist() == [[True, True, False, False]] * (len(res.t) - 1)
    np.testing.assert_allclose(res.u[1:-1], np.tile(M @ clipped**2, (len(res.t) - 2, 1)),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_se3_in_rates_mode_flies_the_circle(frame):
    case = next(c for c in default_cases(V, frame) if c.name == "circle")
    rms, first = {}, None
    for output, rate_loop in (("inputs", None), ("rates", None), ("rates", {"rate_hz": 100}),
                              ("rotors", None)):
        ctrl = GeometricController(case.model, frame, trajectory=case.trajectory, output=output,
                                   rate_loop=rate_loop)
        res = simulate_loop(case.vehicle, ctrl, case.references, frame=frame,
                            config=case.config, x0=case.x0)
        assert res.ok
        tm = tracking_metrics(res.t, res.x[:, [0, 2, 4]], res.x[:, 10], case.trajectory,
                              skip=5.0)
        rms[(output, rate_loop is None)] = tm["rms_position_error"]
        if output == "rotors":  # the same U through the mixer and back (ideal actuators)
            assert np.max(np.abs(res.x - first.x)) < 1e-9
        first = first or res
    # measured: 6.2 mm with torques, 3.9 mm through the rate loop (1 kHz and 100 Hz)
    assert rms[("inputs", True)] < 0.0065
    assert rms[("rates", True)] < 0.005
    assert rms[("rates", False)] < 0.005


def test_se3_rates_from_a_scenario(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text('duration = 5.0\n[controller]\ntype = "se3"\n'
                 'options = { output = "rates", rate_loop = { kp = [60, 60, 30], '
                 'rate_hz = 500 } }\n[references]\nz = [[0.0, 0.5]]\n')
    (s,) = load_scenarios(f)
    ctrl = s.make_controller()
    assert ctrl.rate_loop == RateLoopGains(kp=(60, 60, 30), rate_hz=500.0)
    r = simulate(s)
    assert r.ok and abs(r.x[-1, 4] - 0.5) < 0.01
    f.write_text('[controller]\ntype = "se3"\noptions = { output = "rates", '
                 'rate_loop = { kq = 1 } }\n')
    with pytest.raises(Exception, match="unknown rate_loop field.*'kq'.*fields: kp"):
        load_scenarios(f)
    f.write_text('[controller]\ntype = "se3"\noptions = { output = "speeds" }\n')
    with pytest.raises(Exception, match="output must be one of inputs, rates, rotors"):
        load_scenarios(f)


def test_thrust_rates_with_a_control_delay():
    # the delay holds the command objects: hover first, then the rate command two samples late
    res = simulate_loop(V, Constant(ThrustRates(HOVER, 1.0, 0.0, 0.0)),
                        config=SimConfig(duration=0.05),
                        disturbances=Disturbances(control_delay=2))
    p = body_rates(res)[:, 0]
    assert np.all(p[:21] == 0.0) and p[25] > 0


@pytest.mark.parametrize("command, pattern", [
    ([1.0, 2.0, 3.0], r"returned array\(\[1\., 2\., 3\.\]\); it must return 4 finite numbers"),
    (ThrustRates(HOVER, math.nan, 0.0, 0.0),
     r"returned ThrustRates\(thrust=11\.77.*p=nan.*must return a finite thrust"),
    (RotorSpeeds(60.0, math.inf, 60.0, 60.0),
     r"returned RotorSpeeds\(w1=60\.0, w2=inf.*must return 4 finite rotor speeds"),
])
def test_non_finite_or_ill_shaped_commands_end_the_run_as_diverged(command, pattern):
    res = simulate_loop(V, Constant(command), config=SimConfig(duration=0.1))
    assert res.status is SimStatus.DIVERGED
    assert res.message.startswith("diverged at t = 0 s")
    import re

    assert re.search(pattern, res.message), res.message


def test_invalid_commands_are_errors_that_name_them():
    with pytest.raises(ValueError, match=r"rotor speed w2 must be >= 0 rad/s, got -1\.0"):
        RotorSpeeds(60.0, -1.0, 60.0, 60.0)

    class Negative(Constant):
        def step(self, t, x, reference):
            return RotorSpeeds.of([60.0, -1.0, 60.0, 60.0])

    with pytest.raises(RuntimeError, match=r"Negative\.step failed at t = 0 s: rotor speed w2"):
        simulate_loop(V, Negative(None), config=SimConfig(duration=0.1))
    for bad, shown in (("hover", "'hover' \\(a str\\)"),
                       ({"U1": 1.0}, "\\{'U1': 1.0\\} \\(a dict\\)"),
                       (object(), "object object")):
        with pytest.raises(TypeError, match=f"Constant.step returned .*{shown}.*not a command: "
                           "return U1..U4 \\(4 numbers\\), quadlab.controllers.ThrustRates"):
            simulate_loop(V, Constant(bad), config=SimConfig(duration=0.1))
    with pytest.raises(ValueError, match="rotor speeds must be 4 numbers"):
        RotorSpeeds.of([1.0, 2.0])
    with pytest.raises(ValueError, match="kp must be > 0"):
        RateLoopGains(kp=(50.0, 0.0, 50.0))
    with pytest.raises(ValueError, match="ki must be a finite number >= 0 or 3"):
        RateLoopGains(ki=(1.0, 2.0))
    with pytest.raises(ValueError, match="Constant.rate_loop: rate_loop must be a table"):
        simulate_loop(V, Constant(ThrustRates(HOVER, 0, 0, 0), rate_loop=3.0),
                      config=SimConfig(duration=0.1))
    with pytest.raises(ValueError, match="rate_loop needs output = 'rates'"):
        GeometricController(V, rate_loop={"kp": 40})


SPIN_AT_90 = """
duration = 4.0
frame = "{frame}"
[controller]
type = "se3"
options = {{ output = "rates" }}
[initial]
position = [0.0, 0.0, {z}]
attitude = [0.0, 1.5707963267948966, 0.0]
rates = [25.0, 0.0, 0.0]
[references]
x = [[0.0, 0.0]]
"""


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_se3_in_rates_mode_recovers_from_pitch_90_with_a_25_rad_s_roll_spin(tmp_path, frame):
    # the upset of tests/test_quaternion.py (pitch 90 deg, 25 rad/s body roll), flown through
    # the rate loop (measured: level within 5 deg at 0.15 s, 0.6 deg after 1 s, 0.1 mm off
    # at 4 s)
    z = 10.0 if frame == "ENU" else -10.0
    f = tmp_path / "spin.toml"
    f.write_text(SPIN_AT_90.format(frame=frame, z=z))
    res = simulate(load_scenarios(f)[0])
    assert res.ok, res.message
    tilt = np.degrees(np.arccos(np.clip(np.cos(res.x[:, 6]) * np.cos(res.x[:, 8]), -1, 1)))
    assert tilt[0] == pytest.approx(90.0, abs=1e-6)
    assert res.t[np.argmax(tilt < 5.0)] < 0.3 and np.all(tilt[res.t > 1.0] < 2.0)
    np.testing.assert_allclose(res.x[-1, [0, 2, 4]], [0.0, 0.0, z], atol=0.01)
