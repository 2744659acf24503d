import math

import control
import numpy as np
import pytest

from quadlab.metrics import METRIC_NAMES, step_metrics


def second_order(zeta=0.4, wn=5.0, T=12.0, n=120001):
    t = np.linspace(0, T, n)
    sys = control.tf([wn**2], [1, 2 * zeta * wn, wn**2])
    _, y = control.step_response(sys, t)
    return t, y


def test_second_order_hand_values():
    zeta, wn = 0.4, 5.0
    t, y = second_order(zeta, wn)
    m = step_metrics(t, y, 1.0)
    wd = wn * math.sqrt(1 - zeta**2)
    expected_os = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert m.overshoot_pct == pytest.approx(expected_os, rel=1e-6)
    assert m.peak_time == pytest.approx(math.pi / wd, abs=2e-4)
    # the last exit from the 2 % band, found independently on the analytic envelope-free curve
    dev = np.abs(y - 1)
    k = np.nonzero(dev > 0.02)[0][-1]
    assert m.settling_time_2pct == pytest.approx(t[k], abs=2e-4)
    assert m.steady_state_error == pytest.approx(0.0, abs=1e-6)
    assert m.dead_time < m.peak_time


def test_against_control_step_info():
    t, y = second_order(0.3, 3.0, T=15.0, n=30001)
    ours = step_metrics(t, y, 1.0)
    info = control.step_info(y, t, yfinal=1.0)
    dt = t[1] - t[0]
    # python-control reports sample times without interpolation: within one sample
    assert ours.rise_time == pytest.approx(info["RiseTime"], abs=2 * dt)
    assert ours.settling_time_2pct == pytest.approx(info["SettlingTime"], abs=2 * dt)
    assert ours.overshoot_pct == pytest.approx(info["Overshoot"], rel=1e-9)
    assert ours.peak_time == pytest.approx(info["PeakTime"], abs=dt)


def test_first_order_integrals():
    t = np.linspace(0, 40, 400001)
    m = step_metrics(t, 1 - np.exp(-t), 1.0)
    assert m.iae == pytest.approx(1.0, rel=1e-6)
    assert m.ise == pytest.approx(0.5, rel=1e-6)
    assert m.itae == pytest.approx(1.0, rel=1e-6)
    assert m.overshoot_pct == 0.0
    assert m.settling_time_5pct == pytest.approx(math.log(20), abs=1e-4)


def test_downward_step_and_offset():
    t = np.linspace(0, 20, 200001)
    y = 5.0 - 2.0 * (1 - np.exp(-t))  # 5 -> 3
    m = step_metrics(t, y, 3.0, initial=5.0)
    assert m.rise_time == pytest.approx(math.log(9), abs=1e-4)
    assert m.dead_time == pytest.approx(math.log(2), abs=1e-4)
    assert m.overshoot_pct == 0.0


def test_never_settles_gives_nan():
    t = np.linspace(0, 10, 1001)
    y = 1 - np.cos(3 * t)  # sustained oscillation about 1: no final value, not a step response
    m = step_metrics(t, y, 1.0)
    assert math.isnan(m.settling_time_2pct) and math.isnan(m.settling_time_5pct)
    assert math.isnan(m.rise_time) and math.isnan(m.overshoot_pct)
    assert "not a step response" in m.reason and "-15.4 %" in m.reason  # 1 - cos(30) = 0.846
    assert m.steady_state_error == pytest.approx(np.cos(30.0))


def test_ramp_is_not_a_step():
    """A ramp through the set-point (issue 19: it used to give 900 % overshoot)."""
    t = np.linspace(0, 10, 1001)
    m = step_metrics(t, t, 1.0)
    for name in ("rise_time", "overshoot_pct", "settling_time_2pct", "settling_time_5pct",
                 "dead_time", "peak_time"):
        assert math.isnan(getattr(m, name)), name
    assert "+900 %" in m.reason
    assert m.steady_state_error == pytest.approx(-9.0)
    assert m.iae == pytest.approx(0.5 * 1 + 0.5 * 81, rel=1e-9)  # integral of |1 - t|
    assert set(m.to_dict()) == set(METRIC_NAMES)  # the reason stays out of the numbers
    # a lag that ends inside the 5 % band is a step response: its criteria stay defined
    m = step_metrics(t, 1 - np.exp(-t), 1.0)
    assert m.reason == "" and m.overshoot_pct == 0.0 and m.rise_time > 0


def test_streaming_metrics_agree_on_a_response_that_is_not_a_step():
    """The batch's streaming metrics use the same rule: a yaw loop left oscillating."""
    from quadlab.controllers.cascade import thesis_gains
    from quadlab.simulation.batch import BatchMember, simulate_batch
    from quadlab.simulation.inputs import ReferenceSchedule, SimConfig
    from quadlab.simulation.single import simulate_loop
    from quadlab.vehicle import Vehicle

    v = Vehicle.preset("benigno2015")
    g = thesis_gains("ENU")
    slow = g.replace(yaw=g.yaw.with_gains(0.02, 0.0, 0.0))  # a slow P loop: not there at 2 s
    refs = ReferenceSchedule(steps={"psi": [(0.0, 0.1)]})
    cfg = SimConfig(duration=2.0)
    one = simulate_loop(v, slow, refs, config=cfg).metrics()["yaw"]
    assert "not a step response" in one.reason
    batch = simulate_batch([BatchMember(v, slow, refs)], config=cfg)
    for name in METRIC_NAMES:
        b = batch.metrics["yaw"][name][0]
        a = getattr(one, name)
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-9), name
    assert math.isnan(batch.metrics["yaw"]["overshoot_pct"][0])


def test_never_reaches_gives_nan():
    t = np.linspace(0, 10, 1001)
    m = step_metrics(t, 0.5 * (1 - np.exp(-t)), 1.0)
    assert math.isnan(m.rise_time)
    assert math.isnan(m.dead_time)  # 50 % is approached, never reached


def test_zero_step():
    t = np.linspace(0, 1, 11)
    m = step_metrics(t, np.zeros(11), 0.0)
    assert math.isnan(m.overshoot_pct) and math.isnan(m.rise_time)
    assert m.iae == 0.0
    d = m.to_dict()
    assert list(d) == list(METRIC_NAMES) and d["overshoot_pct"] is None


@pytest.mark.parametrize(
    "t, y",
    [([0, 1], [0]), ([0, 0], [0, 1]), ([0, np.nan], [0, 1]), ([0], [0])],
)
def test_bad_input(t, y):
    with pytest.raises(ValueError):
        step_metrics(t, y, 1.0)
