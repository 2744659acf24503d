import math

import control
import numpy as np
import pytest

from quadlab import Vehicle, load_scenarios
from quadlab.controllers import thesis_gains
from quadlab.controllers.cascade import THESIS_TABLE_5_1
from quadlab.sim import SimConfig
from quadlab.tuning import (
    NoUltimatePoint,
    UltimatePoint,
    apply_rule,
    default_experiment,
    loop_margins,
    optimize_gains,
    relay_experiment,
    sampled_loop_poles,
    tune,
    ultimate_point,
    ultimate_point_by_simulation,
    zn_tune,
)
from quadlab.tuning.optimize import evaluate
from quadlab.tuning.zn import (
    combine_with_rate_loop,
    double_integrator_plant,
    oscillation_decay,
    rate_loop_plant,
)

V = Vehicle.preset("benigno2015")
K, TAU = 2.0, 0.5


def lag3():
    return control.tf([K], np.polymul(np.polymul([TAU, 1], [TAU, 1]), [TAU, 1]))


def test_third_order_lag_hand_values():
    p = ultimate_point(lag3())
    assert p.ku == pytest.approx(8 / K, rel=1e-6)
    assert p.pu == pytest.approx(2 * math.pi * TAU / math.sqrt(3), rel=1e-6)
    gm, _, wg, _ = control.margin(lag3())
    assert p.ku == pytest.approx(gm, rel=1e-4)


def test_third_order_lag_by_simulation():
    T = np.linspace(0, 40, 8001)

    def respond(kp):
        _, y = control.step_response(control.feedback(kp * lag3(), 1), T)
        return T, y

    p = ultimate_point_by_simulation(respond, 0.5, 20.0)
    assert p.ku == pytest.approx(8 / K, rel=5e-3)
    assert p.pu == pytest.approx(2 * math.pi * TAU / math.sqrt(3), rel=1e-2)


def simulate_relay(L, d, T=40.0, dt=1e-3):
    sys = control.ss(L)
    Ad = control.c2d(sys, dt, method="zoh")
    A, B, C = np.asarray(Ad.A), np.asarray(Ad.B), np.asarray(Ad.C)
    x = np.zeros((A.shape[0], 1))
    n = int(T / dt)
    t = np.arange(n) * dt
    y = np.zeros(n)
    for k in range(n):
        y[k] = (C @ x).item()
        u = d if -y[k] >= 0 else -d  # relay around the set-point 0
        x = A @ x + B * u
    return t, y


def test_relay_on_third_order_lag():
    p = relay_experiment(lambda d: simulate_relay(lag3(), d), d=0.5)
    # the describing function is an approximation: Pu is close, Ku a few percent low
    assert p.pu == pytest.approx(2 * math.pi * TAU / math.sqrt(3), rel=0.03)
    assert p.ku == pytest.approx(8 / K, rel=0.05)


def test_double_integrator_diagnosis():
    with pytest.raises(NoUltimatePoint, match="oscillates for every gain") as info:
        ultimate_point(double_integrator_plant(31.6))
    assert info.value.kind == "always-oscillates"
    with pytest.raises(NoUltimatePoint, match="unstable for every positive gain") as info:
        ultimate_point(double_integrator_plant(31.6, 0.01))
    assert info.value.kind == "never-stable"
    with pytest.raises(NoUltimatePoint, match="stays stable") as info:
        ultimate_point(control.tf([1], [1, 1]))
    assert info.value.kind == "always-stable"


def test_double_integrator_diagnosis_by_simulation():
    """The nonlinear roll loop under plain P control grows at every gain tried."""
    from quadlab.sim import simulate_loop
    from quadlab.tuning.loops import LoopController, _excite

    base = thesis_gains("ENU")

    def respond(kp):
        ctrl = LoopController(base, V, "ENU", "roll", lambda e, dy: kp * e)
        res = simulate_loop(V, ctrl, _excite("roll"), config=SimConfig(duration=8.0))
        return res.t, res.x[:, 6], res.ok

    with pytest.raises(NoUltimatePoint, match="ultimate gain is 0"):
        ultimate_point_by_simulation(respond, 1.0, 100.0)


def test_zn_rules_and_their_sources():
    p = UltimatePoint(10.0, 2.0, "test")
    classic = apply_rule("zn-classic", p)
    assert (classic.kp, classic.ki, classic.kd) == pytest.approx((6.0, 6.0, 1.5))
    # classic Ziegler-Nichols implies Ki * Kd = Kp^2 / 4 (Ti = 4 Td)
    assert classic.ki * classic.kd == pytest.approx(classic.kp**2 / 4)
    thesis = apply_rule("zn-thesis", p)
    assert thesis.to_standard()[2] == pytest.approx(0.12 * 2.0)  # Table 4.3 as printed
    assert apply_rule("zn-p", p).ki == 0 and apply_rule("zn-pi", p).kd == 0
    tl = apply_rule("tyreus-luyben-pid", p)
    assert tl.to_standard() == pytest.approx((10 / 2.2, 2.2 * 2.0, 2.0 / 6.3))
    with pytest.raises(ValueError, match="zn-classic"):
        apply_rule("zn-magic", p)


def test_table_5_1_is_not_a_ziegler_nichols_set():
    """Errata 13: Z-N implies Ki Kd = Kp^2/4; no loop of Table 5.1 satisfies it."""
    for kp, ki, kd in THESIS_TABLE_5_1.values():
        assert not math.isclose(ki * kd, kp * kp / 4, rel_tol=0.05)


@pytest.mark.parametrize("loop", ["z", "roll", "yaw"])
def test_quadrotor_loop_analytic_equals_simulation(loop):
    base = thesis_gains("ENU")
    a = zn_tune(V, loop, base, method="analytic")
    s = zn_tune(V, loop, base, method="simulation")
    assert s.point.ku == pytest.approx(a.point.ku, rel=2e-3)
    assert s.point.pu == pytest.approx(a.point.pu, rel=5e-3)
    r = zn_tune(V, loop, base, method="relay")
    assert r.point.ku == pytest.approx(a.point.ku, rel=0.25)  # describing-function estimate


def test_combined_pid_has_the_designed_closed_loop():
    """Outer PID + inner rate loop == one PID with c = Kd/(Kd + kv): same poles."""
    base = thesis_gains("ENU")
    res = zn_tune(V, "roll", base)
    k = V.l / V.Ixx
    outer = apply_rule("zn-classic", res.point, h=0.01)
    from quadlab.controllers.pid import pid_transfer_function

    designed = control.feedback(pid_transfer_function(outer) * rate_loop_plant(k, res.kv, 0.01), 1)
    p1 = np.sort_complex(np.asarray(designed.poles()))
    p2 = np.sort_complex(sampled_loop_poles(V, "roll", res.gains))
    # the combined form may carry a pole-zero pair at z = 0 the designed one cancelled
    p1 = p1[np.abs(p1) > 1e-9]
    p2 = p2[np.abs(p2) > 1e-9]
    np.testing.assert_allclose(p2, p1, atol=1e-6)
    combined = combine_with_rate_loop(outer, res.kv)
    assert combined.kd == pytest.approx(outer.kd + res.kv)
    assert combined.c == pytest.approx(outer.kd / (outer.kd + res.kv))


def test_ned_z_gains_have_the_ned_sign():
    r = zn_tune(V, "z", thesis_gains("NED"), frame="NED")
    assert r.gains.kp < 0 and r.gains.ki < 0 and r.gains.kd < 0
    assert np.all(np.abs(sampled_loop_poles(V, "z", r.gains, "NED")) < 1)


def test_gain_margin_means_what_it_says():
    g = thesis_gains("ENU").roll
    rep = loop_margins(V, "roll", g)
    assert rep["stable"]
    gm = rep["gain_margin"]
    scaled = g.with_gains(g.kp * gm, g.ki * gm, g.kd * gm)
    assert np.abs(sampled_loop_poles(V, "roll", scaled)).max() == pytest.approx(1.0, abs=1e-6)
    assert rep["phase_margin_deg"] > 0


def test_oscillation_decay():
    t = np.linspace(0, 10, 10001)
    ratio, period = oscillation_decay(t, np.exp(-0.1 * t) * np.sin(2 * np.pi * t))
    assert ratio == pytest.approx(math.exp(-0.1), rel=5e-3)
    assert period == pytest.approx(1.0, rel=1e-3)


def test_optimisation_improves_and_meets_constraints():
    start = thesis_gains("ENU", c=0.0)
    exp = {"roll": default_experiment("roll", SimConfig(duration=3.0))}
    res = optimize_gains(V, start, exp, max_overshoot=5.0, maxiter=6, popsize=6, seed=3)
    v0, v1 = res.values["roll"]
    assert v1 < v0
    value, info = evaluate(V, "ENU", res.gains, exp["roll"], max_overshoot=5.0)
    assert info["metrics"].overshoot_pct <= 5.0 + 1e-9
    lo, hi = info["rotor_range"]
    assert lo <= info["command_range"][0] and info["command_range"][1] <= hi
    assert np.all(np.abs(sampled_loop_poles(V, "roll", res.gains.roll)) < 1)
    again = optimize_gains(V, start, exp, max_overshoot=5.0, maxiter=6, popsize=6, seed=3)
    assert again.gains.roll == res.gains.roll  # seeded: reproducible
    assert res.n_simulations > 50


def test_infeasible_keeps_the_start_gains():
    start = thesis_gains("ENU")  # derivative on the error: the z kick exceeds the rotors
    exp = {"z": default_experiment("z", SimConfig(duration=3.0))}
    res = optimize_gains(V, start, exp, maxiter=3, popsize=5)
    assert res.gains.z == start.z
    assert any("start gains are kept" in n and "c = 0" in n for n in res.notes)


def test_tune_facade_picks_the_scenario_experiments():
    res = tune(load_scenarios("thesis"), "zn-thesis", ("roll",))
    assert res.experiments["roll"].step == pytest.approx(0.1)
    assert res.zn["roll"].rule == "zn-thesis"
    with pytest.raises(ValueError, match="methods"):
        tune(load_scenarios("thesis"), "magic", ("roll",))
    with pytest.raises(ValueError, match="tunable"):
        tune(load_scenarios("thesis"), "zn-classic", ("x",))
