import math

import numpy as np
import pytest
from scipy import signal

from quadlab.controllers.pid import PID, PIDGains, PIDState, pid_step
from quadlab.errors import ArgumentError, ArgumentTypeError

H = 0.01


def run(gains, r, y):
    pid = PID(gains)
    return np.array([pid.step(ri, yi) for ri, yi in zip(r, y)])


def test_defaults_are_simulink_discrete_pid():
    g = PIDGains(kp=1.0)
    assert (g.n, g.b, g.c, g.h) == (100.0, 1.0, 1.0, 0.01)
    assert g.integrator == g.filter_method == "forward-euler"
    assert math.isinf(g.u_max) and math.isinf(g.u_min)


def test_proportional_only():
    out = run(PIDGains(kp=3.0), [1.0] * 5, [0.25] * 5)
    np.testing.assert_allclose(out, 3.0 * 0.75)


@pytest.mark.parametrize(
    "method, first",
    [("forward-euler", 0.0), ("backward-euler", 1.0), ("tustin", 0.5)],
)
def test_integrator_methods(method, first):
    ki = 2.0
    out = run(PIDGains(ki=ki, integrator=method), [1.0] * 4, [0.0] * 4)
    expected = ki * H * (np.arange(4) + first)
    np.testing.assert_allclose(out, expected, rtol=1e-12)


def pid_tf(kp, ki, kd, n, method_i, method_d, h=H):
    """Discrete PID as a transfer function in z (numerator, denominator), by hand."""
    def integ(method):
        # I(z) = num/den
        return {"forward-euler": ([h], [1, -1]), "backward-euler": ([h, 0], [1, -1]),
                "tustin": ([h / 2, h / 2], [1, -1])}[method]
    ni, di = integ(method_i)
    nd, dd = integ(method_d)
    # D(z) = kd n / (1 + n I(z)) = kd n dd / (dd + n nd)
    Dnum = kd * n * np.array(dd, dtype=float)
    Dden = np.polyadd(dd, n * np.array(nd, dtype=float))
    Inum = ki * np.array(ni, dtype=float)
    Iden = np.array(di, dtype=float)
    # kp + Inum/Iden + Dnum/Dden over a common denominator
    den = np.polymul(Iden, Dden)
    num = np.polyadd(np.polyadd(kp * den, np.polymul(Inum, Dden)), np.polymul(Dnum, Iden))
    return num, den


@pytest.mark.parametrize("mi", ["forward-euler", "backward-euler", "tustin"])
@pytest.mark.parametrize("md", ["forward-euler", "backward-euler", "tustin"])
def test_pid_matches_its_z_transfer_function(mi, md):
    kp, ki, kd, n = 8.0, 0.75, 0.6, 60.0
    rng = np.random.default_rng(7)
    e = rng.normal(size=200)
    out = run(PIDGains(kp=kp, ki=ki, kd=kd, n=n, integrator=mi, filter_method=md), e,
              np.zeros_like(e))
    num, den = pid_tf(kp, ki, kd, n, mi, md)
    # align orders: lfilter wants coefficients of z^-1
    m = max(len(num), len(den))
    num = np.r_[np.zeros(m - len(num)), num]
    den = np.r_[np.zeros(m - len(den)), den]
    ref = signal.lfilter(num, den, e)
    np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-9)


def test_forward_euler_filter_with_nh_1_is_the_backward_difference():
    kd = 0.6
    e = np.array([0.0, 1.0, 1.0, 3.0, 2.0])
    out = run(PIDGains(kd=kd, n=100.0), e, np.zeros(5))
    expected = kd * np.diff(np.r_[0.0, e]) / H
    np.testing.assert_allclose(out, expected, rtol=1e-12)


def test_unfiltered_derivative():
    e = np.array([0.0, 1.0, 1.5])
    out = run(PIDGains(kd=2.0, n=None), e, np.zeros(3))
    np.testing.assert_allclose(out, 2.0 * np.diff(np.r_[0.0, e]) / H)


def test_derivative_on_measurement_has_no_kick():
    r = np.ones(5)
    y = np.zeros(5)
    on_error = run(PIDGains(kd=1.0), r, y)
    on_measurement = run(PIDGains(kd=1.0, c=0.0), r, y)
    assert on_error[0] == pytest.approx(100.0)  # N * kd * step
    np.testing.assert_allclose(on_measurement, 0.0)


def test_setpoint_weight_b():
    out = run(PIDGains(kp=2.0, b=0.5), [1.0], [0.2])
    assert out[0] == pytest.approx(2.0 * (0.5 - 0.2))


def test_standard_form_round_trip():
    g = PIDGains.from_standard(4.0, 2.0, 0.25)
    assert (g.kp, g.ki, g.kd) == (4.0, 2.0, 1.0)
    assert g.to_standard() == (4.0, 2.0, 0.25)
    pi = PIDGains.from_standard(1.0, math.inf, 0.0)
    assert pi.ki == 0.0 and math.isinf(pi.to_standard()[1])
    with pytest.raises(ValueError):
        PIDGains(ki=1.0).to_standard()


def integrator_after_saturation(anti_windup):
    g = PIDGains(kp=1.0, ki=5.0, u_min=-1.0, u_max=1.0, anti_windup=anti_windup)
    pid = PID(g)
    for _ in range(300):  # large error, output pinned at the limit
        u = pid.step(10.0, 0.0)
    assert u == 1.0
    return pid.state[0]


def test_anti_windup_limits_the_integrator():
    wound = integrator_after_saturation("none")
    clamped = integrator_after_saturation("clamping")
    back = integrator_after_saturation("back-calculation")
    assert wound == pytest.approx(5.0 * H * 10.0 * 300)
    assert clamped < 1e-9  # never integrated: P alone already saturates
    assert back < 0.1 * wound


def test_clamping_respects_negative_gains():
    """A negative-gain loop (z in NED) must not wind up either."""
    g = PIDGains(kp=-1.0, ki=-5.0, u_min=-1.0, u_max=1.0, anti_windup="clamping")
    pid = PID(g)
    for _ in range(100):
        pid.step(10.0, 0.0)
    assert abs(pid.state[0]) < 1e-9


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"integrator": "rk4"}, "integrator"),
        ({"filter_method": "euler"}, "filter_method"),
        ({"anti_windup": "magic"}, "anti_windup"),
        ({"n": 300.0}, "n"),
        ({"n": -1.0}, "n"),
        ({"n": math.nan}, "n"),
        ({"u_min": 1.0, "u_max": 0.0}, "u_min"),
        ({"u_max": math.nan}, "u_max"),
        ({"h": 0.0}, "h"),
        ({"kp": math.nan}, "kp"),
        ({"kd": math.inf}, "kd"),
        ({"kb": -1.0}, "kb"),
    ],
)
def test_bad_options_are_argument_errors_naming_the_field(kwargs, field):
    """A bad gain or option is quadlab's ArgumentError (still a ValueError) naming the field,
    in its message and as ``.argument``."""
    with pytest.raises(ArgumentError, match=f"PIDGains field.* '{field}'") as err:
        PIDGains(**kwargs)
    assert err.value.argument == field and isinstance(err.value, ValueError)


@pytest.mark.parametrize("kwargs, field", [({"ki": "1"}, "ki"), ({"b": True}, "b"),
                                           ({"n": "100"}, "n"), ({"u_max": None}, "u_max")])
def test_a_gain_that_is_no_number_is_an_argument_type_error(kwargs, field):
    with pytest.raises(ArgumentTypeError, match=f"'{field}' must be a number") as err:
        PIDGains(**kwargs)
    assert err.value.argument == field and isinstance(err.value, (TypeError, ValueError))


def test_the_standard_form_names_its_argument():
    with pytest.raises(ArgumentError, match="'kp'") as err:
        PIDGains(ki=1.0).to_standard()
    assert err.value.argument == "kp"
    with pytest.raises(ArgumentError, match="'ti'") as err:
        PIDGains.from_standard(1.0, 0.0, 0.0)
    assert err.value.argument == "ti"


def test_tustin_allows_a_fast_filter_that_forward_euler_refuses():
    """At N h = 3 the forward-Euler filter's pole 1 - N h = -2 is unstable (refused); the
    Tustin filter's, 1 - N h / (1 + N h / 2) = -0.2, is stable: its derivative kick decays
    by 0.2 per sample."""
    with pytest.raises(ValueError, match="filter"):
        PIDGains(kd=1.0, n=300.0, h=0.01, filter_method="forward-euler")
    g = PIDGains(kp=0.0, ki=0.0, kd=1.0, n=300.0, h=0.01, filter_method="tustin")
    state, outs = PIDState(), []
    for _ in range(12):
        u, _, state = pid_step(g, state, 1.0, 0.0)  # a unit step of the reference
        outs.append(u)
    assert outs[0] == pytest.approx(300.0 / 2.5)  # N kd / (1 + N h / 2)
    ratios = [b / a for a, b in zip(outs, outs[1:])]
    assert ratios == pytest.approx([-0.2] * len(ratios))


@pytest.mark.parametrize("method, c_d", [("forward-euler", 0.0), ("backward-euler", 1.0),
                                         ("tustin", 0.5)])
def test_derivative_filter_kick_decays_by_its_discrete_pole(method, c_d):
    """A unit step of the reference into a D-only loop: the first output is
    ``N Kd / (1 + N h c_d)`` and each next one the filter's pole times the last,
    ``1 - N h / (1 + N h c_d)`` (forward Euler 1 - N h, backward 1 / (1 + N h), Tustin
    (1 - N h / 2) / (1 + N h / 2))."""
    kd, n = 0.7, 50.0
    out = run(PIDGains(kd=kd, n=n, filter_method=method), [1.0] * 10, [0.0] * 10)
    pole = 1.0 - n * H / (1.0 + n * H * c_d)
    assert out[0] == pytest.approx(n * kd / (1.0 + n * H * c_d), rel=1e-12)
    np.testing.assert_allclose(out[1:] / out[:-1], pole, rtol=1e-9)
    assert pole == pytest.approx({"forward-euler": 1 - n * H, "backward-euler": 1 / (1 + n * H),
                                  "tustin": (1 - n * H / 2) / (1 + n * H / 2)}[method])


@pytest.mark.parametrize("anti_windup", ["none", "clamping", "back-calculation"])
def test_one_saturated_sample_of_each_anti_windup(anti_windup):
    """From s_i = 0.2 with e = 3 and Kp = 1: u = 3.2 + 0 (forward Euler) is clipped to 1;
    the integrator then gains Ki h e (none), nothing (clamping: it would push further out)
    or Ki h e + h kb (u_sat - u) (back-calculation)."""
    g = PIDGains(kp=1.0, ki=2.0, u_min=-1.0, u_max=1.0, anti_windup=anti_windup, kb=4.0)
    u_sat, u, state = pid_step(g, PIDState(0.2, 0.0, 0.0), 3.0, 0.0)
    assert (u_sat, u) == (1.0, pytest.approx(3.2))
    expected = {"none": 2.0 * H * 3.0, "clamping": 0.0,
                "back-calculation": 2.0 * H * 3.0 + H * 4.0 * (1.0 - 3.2)}[anti_windup]
    assert state.s_i == pytest.approx(0.2 + expected, rel=1e-12)


def test_pid_step_is_pure_and_the_stateful_pid_is_its_chain():
    g = PIDGains(kp=2.0, ki=1.0, kd=0.3, b=0.5, c=0.2)
    rng = np.random.default_rng(3)
    pid, state = PID(g), PIDState()
    for r, y in rng.normal(size=(50, 2)):
        before = state
        u, _, state = pid_step(g, before, r, y)
        assert pid_step(g, before, r, y)[2] == state  # the same input, the same answer
        assert pid.step(r, y) == u
    assert pid.state == state
