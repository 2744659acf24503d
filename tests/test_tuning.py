import math
import warnings
from dataclasses import replace

import control
import numpy as np
import pytest

from quadlab import Vehicle, load_scenarios
from quadlab.controllers import thesis_gains
from quadlab.controllers.cascade import THESIS_TABLE_5_1
from quadlab.controllers.pid import pid_transfer_function
from quadlab.linear import loop_gain
from quadlab.simulation.inputs import SimConfig
from quadlab.tuning import (
    Case,
    Constraints,
    LoopModel,
    NoUltimatePoint,
    UltimatePoint,
    apply_rule,
    default_experiment,
    experiments_from,
    loop_margins,
    loop_model,
    margins,
    optimize_gains,
    relay_experiment,
    sampled_loop_poles,
    tune,
    ultimate_point,
    ultimate_point_by_simulation,
    zn_tune,
)
from quadlab.tuning.frequency import frequency_response
from quadlab.tuning.optimize import _Evaluator, evaluate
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
    from quadlab.simulation.single import simulate_loop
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
    res = optimize_gains(V, start, exp, max_overshoot=5.0, maxiter=6, population=16, seed=3)
    v0, v1 = res.values["roll"]
    assert v1 < v0
    assert res.feasible and res.outcomes["roll"].feasible
    value, info = evaluate(V, "ENU", res.gains, exp["roll"], max_overshoot=5.0)
    assert value == pytest.approx(v1, rel=1e-9)
    assert info["metrics"].overshoot_pct <= 5.0 + 1e-9
    lo, hi = info["rotor_range"]
    assert lo <= info["command_range"][0] and info["command_range"][1] <= hi
    assert info["saturation_fraction"] == 0.0
    assert np.all(np.abs(sampled_loop_poles(V, "roll", res.gains.roll)) < 1)
    # the progress criterion is the table's: the ITAE of the response, not normalised
    assert res.outcomes["roll"].criterion == pytest.approx(info["metrics"].itae, rel=1e-9)
    again = optimize_gains(V, start, exp, max_overshoot=5.0, maxiter=6, population=16, seed=3)
    assert again.gains.roll == res.gains.roll  # seeded: reproducible
    assert res.n_simulations > 50


def test_structure_is_searched_and_can_be_fixed():
    start = thesis_gains("ENU")
    exp = {"roll": default_experiment("roll", SimConfig(duration=3.0))}
    fixed = optimize_gains(V, start, exp, maxiter=3, population=8, structure=())
    g = fixed.gains.roll
    assert (g.b, g.c, g.n) == (start.roll.b, start.roll.c, start.roll.n)
    free = optimize_gains(V, start, exp, maxiter=3, population=8)
    g = free.gains.roll
    assert 0 <= g.b <= 1 and 0 <= g.c <= 1 and 5.0 <= g.n <= 100.0 + 1e-9
    assert (g.b, g.c, g.n) != (start.roll.b, start.roll.c, start.roll.n)
    with pytest.raises(ValueError, match="structure"):
        optimize_gains(V, start, exp, structure=("d",))


def test_batch_and_one_at_a_time_score_the_same():
    """The population's batch and single simulations give the same objective values."""
    start = thesis_gains("ENU")
    exp = default_experiment("roll", SimConfig(duration=2.0))
    c = Constraints.nominal(max_overshoot=10.0, max_sensitivity=2.0)
    sets = [start.replace(roll=start.roll.with_gains(k * start.roll.kp, start.roll.ki,
                                                     f * start.roll.kd))
            for k, f in ((1, 1), (3, 2), (0.2, 5), (40, 0.1), (1e4, 1e-3))]
    sets += [start.replace(roll=replace(start.roll, kp=kp, ki=0.0, kd=kd, c=0.0))
             for kp, kd in ((8.0, 1.0), (20.0, 1.5))]  # feasible ones
    batch = _Evaluator("ENU", exp, [Case(V)], "itae", c, 50.0, batch=True)(sets)
    single = _Evaluator("ENU", exp, [Case(V)], "itae", c, 50.0, batch=False)(sets)
    assert any(b[0] >= 1e12 for b in batch)  # an unstable candidate is among them
    assert any(not b[2] for b in batch) and any(b[2] for b in batch)
    for b, s in zip(batch, single):
        assert b[0] == pytest.approx(s[0], rel=1e-9)
        assert set(b[2]) == set(s[2])
    # and with the robust defaults (the uncertainty set's extremes flown too)
    batch = _Evaluator("ENU", exp, [Case(V)], "itae", Constraints(), 50.0, batch=True)(sets)
    single = _Evaluator("ENU", exp, [Case(V)], "itae", Constraints(), 50.0,
                        batch=False)(sets)
    for b, s in zip(batch, single):
        assert b[0] == pytest.approx(s[0], rel=1e-9)
        assert set(b[2]) == set(s[2])


def test_infeasible_returns_the_closest_and_says_why():
    start = thesis_gains("ENU")
    exp = {"roll": default_experiment("roll", SimConfig(duration=2.0))}
    res = optimize_gains(V, start, exp, maxiter=3, population=8,
                         constraints=Constraints(max_sensitivity=1.02))
    out = res.outcomes["roll"]
    assert not res.feasible and not out.feasible
    # Ms <= 1.02 needs a loop so slow that it cannot settle in the 2 s of the run
    assert set(out.violations) & {"peak sensitivity", "settling"}
    assert out.margins.peak_sensitivity > 1.02 or "settling" in out.violations
    note = next(n for n in res.notes if "closest" in n)
    assert all(v in note for v in out.violations)


def test_ideal_loops_share_one_normalised_optimum():
    """With ideal actuators every hover loop is k/s^2 and the criterion is normalised by the
    step: roll and yaw have the same optimum in (w, zeta, r) = (sqrt(kp k), kd k / 2w, ...).
    """
    kr, ky = abs(loop_gain(V, "roll", "ENU")), abs(loop_gain(V, "yaw", "ENU"))
    start = thesis_gains("ENU")
    g = start.roll
    start = start.replace(yaw=g.with_gains(g.kp * kr / ky, g.ki * kr / ky, g.kd * kr / ky))
    cfg = SimConfig(duration=2.0)
    exps = {lp: default_experiment(lp, cfg) for lp in ("roll", "yaw")}
    res = optimize_gains(V, start, exps, maxiter=4, population=8,
                         constraints=Constraints.nominal(actuator_limits=False))
    r, y = res.gains.roll, res.gains.yaw
    assert r.kp * kr == pytest.approx(y.kp * ky, rel=1e-6)
    assert r.kd * kr == pytest.approx(y.kd * ky, rel=1e-6)
    assert (r.b, r.c) == pytest.approx((y.b, y.c), rel=1e-6)
    assert r.kp != pytest.approx(y.kp, rel=0.1)  # the gains themselves differ (k differs)


@pytest.mark.parametrize("loop, tau, delay", [("z", 0.0, 0), ("roll", 0.02, 0),
                                              ("yaw", 0.0, 1), ("z", 0.05, 2)])
def test_margins_agree_with_python_control(loop, tau, delay):
    g = thesis_gains("ENU").loop(loop)
    base = loop_model(V, loop, "ENU", 0.01)
    model = LoopModel(loop, base.k, 0.01, tau, delay)
    m = margins(g, model)
    num, den = model.polynomials()
    L = pid_transfer_function(g) * control.tf(num, den, 0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _, _, wgc, _ = control.stability_margins(L)
    assert m.stable
    assert m.gain_margin == pytest.approx(gm, rel=1e-4)
    assert m.phase_margin_deg == pytest.approx(pm, rel=1e-4)
    assert m.gain_crossover_rad_s == pytest.approx(wgc, rel=1e-4)
    # Ms against a dense evaluation of |1/(1 + L)| (python-control's own is grid-limited)
    w = np.linspace(0.5, np.pi / 0.01 * 0.9999, 400_000)
    _, Lw = frequency_response(g, model, w)
    assert m.peak_sensitivity == pytest.approx(np.max(1 / np.abs(1 + Lw)), rel=1e-4)


def test_motor_lag_plant_is_the_zoh_discretisation():
    model = LoopModel("roll", 31.6, 0.01, 0.03, 0)
    num, den = model.polynomials()
    ref = control.c2d(control.tf([31.6], [0.03, 1.0, 0.0, 0.0]), 0.01, method="zoh")
    z = np.exp(1j * np.array([0.3, 3.0, 30.0, 200.0]) * 0.01)
    ours = np.polyval(num, z) / np.polyval(den, z)
    theirs = np.array([complex(ref(zz)) for zz in z])
    np.testing.assert_allclose(ours, theirs, rtol=1e-9)


def test_delay_and_gain_margins_mean_what_they_say():
    """Adding whole samples of delay up to the delay margin keeps the loop stable and one
    more makes it unstable; scaling the PID by the gain margin puts a pole on |z| = 1."""
    g = thesis_gains("ENU").z
    base = loop_model(V, "z", "ENU", 0.01)
    m = margins(g, base)
    n = int(m.delay_margin_s / 0.01)
    assert n >= 5
    assert margins(g, replace(base, delay=n)).stable
    assert not margins(g, replace(base, delay=n + 1)).stable
    lagged = replace(base, motor_tau=0.02)
    gm = margins(g, lagged).gain_margin
    for f, stable in ((0.99, True), (1.01, False)):
        k = f * gm
        assert margins(g.with_gains(k * g.kp, k * g.ki, k * g.kd), lagged).stable is stable


def test_constraints_are_checked():
    with pytest.raises(ValueError, match="max_sensitivity"):
        Constraints(max_sensitivity=0.5)
    with pytest.raises(ValueError, match="min_phase_margin_deg"):
        Constraints(min_phase_margin_deg=95)
    with pytest.raises(ValueError, match="max_overshoot"):
        Constraints(max_overshoot=float("nan"))


def test_robust_tuning_holds_on_every_case():
    start = thesis_gains("ENU")
    exp = {"roll": default_experiment("roll", SimConfig(duration=2.0))}
    cases = [Case(V.replace(Ixx=V.Ixx * f), controller_vehicle=V) for f in (0.7, 1.0, 1.4)]
    res = optimize_gains(V, start, exp, maxiter=3, population=8, cases=cases,
                         max_overshoot=10.0,
                         constraints=Constraints.nominal(max_sensitivity=1.8))
    assert res.outcomes["roll"].feasible
    for case in cases:
        _, info = evaluate(case.vehicle, "ENU", res.gains, exp["roll"], max_overshoot=10.0)
        assert info["metrics"].overshoot_pct <= 10.0 + 1e-9
        assert info["saturation_fraction"] == 0.0
        # the margins hold on each member's own plant (its inertia), not only the nominal
        m = margins(res.gains.roll, loop_model(case.vehicle, "roll", "ENU", 0.01))
        assert m.peak_sensitivity <= 1.8 + 1e-9
    # the reported margins are the nominal vehicle's
    assert res.outcomes["roll"].margins.peak_sensitivity == pytest.approx(
        margins(res.gains.roll, loop_model(V, "roll", "ENU", 0.01)).peak_sensitivity)


def test_tune_facade_picks_the_scenario_experiments():
    res = tune(load_scenarios("thesis"), "zn-thesis", ("roll",))
    assert res.experiments["roll"].step == pytest.approx(0.1)
    assert res.zn["roll"].rule == "zn-thesis"
    with pytest.raises(ValueError, match="methods"):
        tune(load_scenarios("thesis"), "magic", ("roll",))
    with pytest.raises(ValueError, match="tunable"):
        tune(load_scenarios("thesis"), "zn-classic", ("x",))


def test_default_tune_meets_the_limits_and_ideal_beats_table_5_1():
    """The issue's acceptance: the default tune of the four thesis loops meets 10 %
    overshoot with every rotor within its range; with ideal actuators every loop's ITAE is
    below Table 5.1's."""
    from quadlab.tuning.robustness import robustness_report

    scenarios = load_scenarios("thesis")
    loops = ("z", "roll", "pitch", "yaw")
    res = tune(scenarios, "optimize", loops)
    assert res.feasible
    rep = robustness_report(res.vehicle, res.frame, res.gains, res.experiments)
    for lp in loops:
        assert rep[lp]["metrics"]["overshoot_pct"] <= 10.0 + 1e-9
        assert rep[lp]["within_rotor_limits"] and rep[lp]["saturation_fraction"] == 0.0
        assert rep[lp]["peak_sensitivity"] <= 2.0 + 1e-9
    # the nominal tuner (--nominal) with the thesis's ideal actuators
    ideal = tune(scenarios, "optimize", loops,
                 constraints=Constraints.nominal(actuator_limits=False))
    table = robustness_report(ideal.vehicle, ideal.frame, ideal.start, ideal.experiments)
    got = robustness_report(ideal.vehicle, ideal.frame, ideal.gains, ideal.experiments)
    for lp in loops:
        assert got[lp]["metrics"]["itae"] < table[lp]["metrics"]["itae"]
        assert got[lp]["metrics"]["overshoot_pct"] <= 10.0 + 1e-9


def test_margins_agree_with_a_dense_evaluation_on_random_loops():
    """Gain and phase margins against a brute-force search on 200,000 frequencies, over
    random stable PID gain sets, motor lags and delays (python-control's own
    stability_margins is itself wrong on some of these)."""
    rng = np.random.default_rng(7)
    k = loop_gain(V, "roll", "ENU")
    checked = 0
    while checked < 25:
        w_bw, zeta, r = 10 ** rng.uniform(0, 1.5), 10 ** rng.uniform(-0.5, 0.7), \
            10 ** rng.uniform(-3, -0.3)
        g = thesis_gains("ENU").roll.with_gains(w_bw**2 / k, r * w_bw**3 / k,
                                                2 * zeta * w_bw / k)
        model = LoopModel("roll", k, 0.01, float(rng.choice([0.0, 0.02, 0.05])),
                          int(rng.integers(0, 3)))
        m = margins(g, model)
        if not m.stable:
            continue
        w = np.geomspace(1e-1, np.pi / 0.01 * 0.99999, 200_000)
        _, L = frequency_response(g, model, w)
        mag, ph = np.abs(L), np.angle(-L)  # 180 deg + arg L
        gc = np.nonzero(np.diff(np.sign(mag - 1.0)))[0]
        pm = np.degrees(np.min(ph[gc]))
        assert m.phase_margin_deg == pytest.approx(pm, abs=0.05)
        pc = np.nonzero((np.diff(np.sign(ph)) != 0) & (np.abs(np.diff(ph)) < np.pi))[0]
        above = [1 / mag[i] for i in pc if 1 / mag[i] > 1]
        if above:
            assert m.gain_margin == pytest.approx(min(above), rel=2e-3)
        else:
            assert m.gain_margin is None
        checked += 1


def test_a_doublet_is_scored_on_its_last_step(tmp_path):
    path = tmp_path / "doublet.toml"
    path.write_text('vehicle = "benigno2015"\nduration = 4.0\n[controller.pid]\nc = 0.0\n'
                    '[references]\nz = [[0.0, 1.0], [2.0, 0.0]]\n')
    base, exps = experiments_from(load_scenarios(path), ("z",))
    assert exps["z"].step == pytest.approx(-1.0)
    res = tune(load_scenarios(path), "optimize", ("z",), maxiter=2, population=8)
    assert math.isfinite(res.outcomes["z"].criterion)
    path.write_text('vehicle = "benigno2015"\nduration = 4.0\n'
                    '[references]\nz = [[0.0, 1.0], [2.0, 1.0]]\n')
    with pytest.raises(ValueError, match="last change"):
        experiments_from(load_scenarios(path), ("z",))
