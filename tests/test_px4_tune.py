"""PX4's cascade tuned with the PID tuner's constraints: the loop models' margins against
independent computations (hand formulas, python-control, the nonlinear closed loop), the
scenario's controller period, and the issue's "done means" through the CLI."""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import PythonPath

from quadlab import load_scenarios
from quadlab.simulation.single import simulate

IRIS = "examples/iris_px4.toml"


def _iris(**config):
    sc = load_scenarios(IRIS)[0]
    return replace(sc, config=replace(sc.config, **config)) if config else sc


def test_scenario_controller_steps_at_the_control_period_from_python() -> None:
    sc = _iris(control_hz=500.0)
    ctrl = sc.make_controller()
    assert ctrl.h == pytest.approx(1 / 500.0)
    compiled = simulate(sc)
    python = simulate(sc, PythonPath(sc.make_controller()))
    assert compiled.ok and python.ok
    # the same flight: the Python steps integrate and differentiate over 2 ms, as the engine
    np.testing.assert_allclose(python.x, compiled.x, atol=1e-6)
    # an explicit h is kept (and then differs from the engine's: the flights differ)
    other = replace(sc, controller_options={"h": 0.004})
    assert other.make_controller().h == 0.004
    off = simulate(sc, PythonPath(other.make_controller()))
    assert np.max(np.abs(off.x - compiled.x)) > 1e-4


# ----------------------------------------------------------------- the loop models' margins
from quadlab.tuning.px4loops import px4_loop_model, px4_margins  # noqa: E402

H = 1 / 250.0


def _rate_only(params, vehicle=None):
    sc = _iris()
    ctrl = replace(sc, controller_options={"mode": "rates", "params": params}).make_controller()
    return sc, ctrl


@pytest.mark.parametrize("kp,d", [(0.1, 1), (0.3, 2), (0.05, 0)])
def test_pure_p_rate_loop_margins_are_the_hand_formulas(kp: float, d: int) -> None:
    """A P rate loop on the rigid body, no motor lag: ``L(z) = g0 z^-d / (z - 1)`` with
    ``g0 = kp k h / Ixx``, ``k = 2 b w_max^2 l`` the roll torque of a unit normalised torque
    on a quad-x (PX4's allocation: +-0.7071 on each rotor, lever l / sqrt 2)."""
    sc, ctrl = _rate_only({"MC_ROLLRATE_P": kp, "MC_ROLLRATE_I": 0.0, "MC_ROLLRATE_D": 0.0})
    v = sc.vehicle
    k = 2 * v.b * v.w_max**2 * v.l
    g0 = kp * k * H / v.Ixx
    # |L| = g0 / (2 sin(wh/2)), arg L = -(pi/2 + wh/2) - d wh
    tc = 2 * math.asin(g0 / 2)  # the gain crossover, w h
    pm = math.pi / 2 - tc * (0.5 + d)
    tp = math.pi / (2 * d + 1)  # the phase crossover
    gm = 2 * math.sin(tp / 2) / g0
    th = np.linspace(1e-4, math.pi, 200001)
    L = g0 * np.exp(-1j * d * th) / (np.exp(1j * th) - 1)
    ms = float(np.max(1 / np.abs(1 + L)))
    model = px4_loop_model(ctrl, H, 0.0, d)
    assert model.torque[0] == pytest.approx(k, rel=1e-9)
    m = px4_margins(ctrl, model)["roll rate"]
    assert m.stable
    assert m.phase_margin_deg == pytest.approx(math.degrees(pm), abs=0.05)
    assert m.gain_crossover_rad_s == pytest.approx(tc / H, rel=1e-3)
    assert m.delay_margin_s == pytest.approx(pm / (tc / H), rel=1e-3)
    assert m.peak_sensitivity == pytest.approx(ms, rel=1e-3)
    if d == 0:  # no phase crossover below Nyquist: no gain margin
        assert m.gain_margin is None
    else:
        assert m.gain_margin == pytest.approx(gm, rel=1e-3)


@pytest.mark.filterwarnings("ignore:stability_margins")
def test_rate_and_attitude_margins_equal_python_controls() -> None:
    """The roll rate PID (K, P, I, D on the measured rate low-passed at IMU_DGYRO_CUTOFF) and
    the attitude P on the closed rate loop, with the motor lag and delay, built as transfer
    functions with python-control and its stability_margins."""
    control = pytest.importorskip("control")
    params = {"MC_ROLLRATE_P": 0.2, "MC_ROLLRATE_I": 0.3, "MC_ROLLRATE_D": 0.004,
              "MC_ROLLRATE_K": 1.2, "MC_ROLL_P": 7.0, "IMU_DGYRO_CUTOFF": 40.0}
    sc, ctrl = _rate_only(params)
    v = sc.vehicle
    tau, d = 0.02, 1
    K = 1.2
    kp, ki, kd = K * 0.2, K * 0.3, K * 0.004
    a = H / (H + 1 / (2 * math.pi * 40.0))
    z = control.tf([1, 0], [1], H)
    k = 2 * v.b * v.w_max**2 * v.l / v.Ixx
    s = control.tf([1, 0], [1])
    rate = control.c2d(k / (s * (tau * s + 1)), H, "zoh") * z**-d
    angle = control.c2d(k / (s * s * (tau * s + 1)), H, "zoh") * z**-d
    c_sp = kp + ki * H / (z - 1)  # on the error
    c_fb = c_sp + kd * a * (z - 1) / (H * (z - (1 - a)))  # and the derivative on the rate
    L_rate = c_fb * rate
    L_att = 7.0 * c_sp * angle / (1 + c_fb * rate)
    m = px4_margins(ctrl, px4_loop_model(ctrl, H, tau, d))
    for name, L in (("roll rate", L_rate), ("roll", L_att)):
        gm, pm, _, wpc, wgc, _ = control.stability_margins(control.minreal(L, verbose=False))
        assert m[name].stable
        assert m[name].gain_margin == pytest.approx(gm, rel=2e-3), name
        assert m[name].phase_margin_deg == pytest.approx(pm, abs=0.1), name
        assert m[name].gain_crossover_rad_s == pytest.approx(wgc, rel=2e-3), name


def _rates_flight(params: dict, delay: int) -> tuple[float, float]:
    """The roll rate's oscillation (std) over t = 1.5..2.5 s and the last second of a rates-
    mode flight (a 0.2 rad/s roll-rate pulse at 0.5..1 s) with ``delay`` control periods."""
    from quadlab.simulation import ReferenceSchedule

    sc = _iris(duration=4.0)
    refs = ReferenceSchedule(initial=(0, 0, 1, 0, 0, 0),
                             steps={"phi": [(0.5, 0.2), (1.0, 0.0)]})
    sc = replace(sc, references=refs, controller_options={"mode": "rates", "params": params},
                 disturbances=replace(sc.disturbances, control_delay=delay))
    r = simulate(sc)
    assert r.ok
    om, t = r.x[:, 7], r.t
    return float(np.std(om[(t > 1.5) & (t < 2.5)])), float(np.std(om[t > t[-1] - 1.0]))


def test_gain_and_delay_margins_predict_where_the_nonlinear_rate_loop_diverges() -> None:
    """The roll rate loop's gain margin (as a factor of MC_ROLLRATE_K, which scales P, I and
    D) and its delay margin (in control periods) bound the nonlinear flight: 10 % below the
    gain margin, or two periods less delay, the oscillation dies out; 10 % above, or one
    period more, it grows or saturates."""
    base = {"MC_ROLLRATE_P": 0.25, "MC_ROLLRATE_I": 0.0, "MC_ROLLRATE_D": 0.003,
            "MC_ROLLRATE_K": 1.0}
    d = 2
    sc, ctrl = _rate_only(base)
    m = px4_margins(ctrl, px4_loop_model(ctrl, H, sc.vehicle.motor_tau, d))["roll rate"]
    kc = m.gain_margin
    assert 1.5 < kc < 4.5  # the test's gains: the critical K inside PX4's range
    early, late = _rates_flight({**base, "MC_ROLLRATE_K": 0.9 * kc}, d)
    assert late < 0.1 * early
    early, late = _rates_flight({**base, "MC_ROLLRATE_K": 1.1 * kc}, d)
    assert late > 0.5 * early and late > 0.1
    periods = m.delay_margin_s / H
    early, late = _rates_flight(base, d + math.floor(periods) - 1)
    assert late < 0.3 * early
    early, late = _rates_flight(base, d + math.ceil(periods))
    assert late > early


# ----------------------------------------------------------------- the "done means"
def _cli(args, capsys):
    from quadlab.cli import main

    code = main(args)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _tune_and_fly(tmp_path, capsys, name, *extra):
    f = tmp_path / f"{name}.params"
    code, out, err = _cli(["tune", IRIS, "--maxiter", "2", "--population", "8", "--out",
                           str(f), *extra], capsys)
    fly = tmp_path / f"{name}-fly"
    code2, _, err2 = _cli(["simulate", IRIS, "--gains", str(f), "--no-figures", "--out",
                           str(fly)], capsys)
    assert code2 == 0, err2
    import json

    metrics = json.loads((fly / "metrics.json").read_text())["iris-px4-step"]
    return code, out, err, f, metrics


def test_tune_writes_params_in_pxs_ranges_that_fly_within_10_percent(tmp_path, capsys) -> None:
    """``quadlab tune`` on the iris (X layout, rotors with motor lag) writes a .params file
    whose values are all inside PX4's ranges, that ``quadlab simulate --gains`` flies within
    10 % overshoot; its margins and robustness table meet the PID tuner's limits."""
    import tomllib

    from quadlab.config.px4params import read_geometry, read_params
    from quadlab.controllers.px4 import PX4_GEOMETRY, PX4_PARAMS

    code, out, err, f, metrics = _tune_and_fly(tmp_path, capsys, "px4")
    assert code == 0, out + err
    # every value inside PX4's range: the range-checking reader, and the tables directly
    params = read_params(f).as_dict()
    geometry = read_geometry(f)
    rows = [ln.split("\t") for ln in f.read_text().splitlines() if not ln.startswith("#")]
    assert {r[2] for r in rows} == set(PX4_PARAMS) | set(geometry)
    assert set(params) == set(PX4_PARAMS) and geometry["CA_ROTOR_COUNT"] == 4
    for r in rows:
        p, value = {**PX4_PARAMS, **PX4_GEOMETRY}[r[2]], float(r[3])
        assert (p.min is None or value >= p.min) and (p.max is None or value <= p.max), r
    assert params != {n: p.default for n, p in PX4_PARAMS.items()}
    # the position flight (1 m east and up) within 10 %, settled
    for loop in ("x", "z"):
        assert metrics[loop]["overshoot_pct"] <= 10.0, (loop, metrics[loop])
        assert metrics[loop]["settling_time_2pct"] is not None
    # the margins printed, for every loop of the cascade, within the constraints' defaults
    # (Ms <= 2, delay margin >= 2 periods of the loop)
    lines = [ln for ln in out.splitlines() if re.match(r"  \S+( \S+)?\s+GM ", ln)]
    assert len(lines) == 12, out
    for ln in lines:
        dm = float(re.search(r"DM (\S+) s", ln).group(1))
        ms = float(re.search(r"Ms (\S+)", ln).group(1))
        period = H if "rate" in ln or ln.split()[0] in ("roll", "pitch", "yaw") else 5 * H
        assert ms <= 2.005 and dm >= 2 * period * 0.999, ln
    assert "motor lag 0.02 s, control delay 1 sample(s)" in out
    # the robustness table, beside the .params: every case completed and settled, <= 15 %
    table = tomllib.loads((tmp_path / "px4-robustness.toml").read_text())
    cases = table["case"]
    assert {c["loop"] for c in cases} == {"x", "z"} and len(cases) == 2 * 7
    for c in cases:
        assert c["status"] == "completed" and c["overshoot_pct"] <= 15.0, c
        assert c["settling_time_2pct"] != "nan", c


def test_the_overshoot_limit_is_what_bounds_the_tuned_flight(tmp_path, capsys) -> None:
    """The same search without an overshoot limit ends on parameters that overshoot more
    than 1 %; with ``--max-overshoot 1`` the flown result stays within 1 % (or the tuner
    says it found none and exits 3)."""
    free = ("--max-overshoot", "1000", "--uncertainty", "none", "--max-sensitivity", "inf")
    code, out, _, _, metrics = _tune_and_fly(tmp_path, capsys, "free", *free)
    assert code == 0, out
    assert max(metrics["x"]["overshoot_pct"], metrics["z"]["overshoot_pct"]) > 1.0
    code, out, _, _, metrics = _tune_and_fly(tmp_path, capsys, "tight", "--max-overshoot", "1")
    if code == 0:
        assert max(metrics["x"]["overshoot_pct"], metrics["z"]["overshoot_pct"]) <= 1.0
    else:
        assert code == 3 and "INFEASIBLE" in out


def test_documented_commands_run_chained(tmp_path, monkeypatch, capsys) -> None:
    """docs/px4.md's commands, as a user types them, in order."""
    import shlex
    from pathlib import Path

    from quadlab.cli import main

    root = Path(__file__).resolve().parents[1]
    (tmp_path / "examples").symlink_to(root / "examples")
    monkeypatch.chdir(tmp_path)
    doc = (root / "docs" / "px4.md").read_text(encoding="utf-8")
    block = re.search(r"```bash\n(.*?)```", doc, re.S).group(1)
    commands = [shlex.split(ln, comments=True) for ln in block.splitlines()
                if ln.startswith("quadlab ")]
    assert [c[1] for c in commands] == ["simulate", "export", "tune", "simulate"]
    for args in commands:
        assert main(args[1:]) == 0, args
    capsys.readouterr()
    for path in ("iris/metrics.json", "iris.params", "px4.params", "px4-robustness.toml",
                 "tuned/metrics.json"):
        assert (tmp_path / path).exists(), path


def test_not_robust_parameters_exit_3_and_are_written(tmp_path, capsys) -> None:
    """An uncertainty set whose limit the tuned parameters cannot meet (1 % overshoot on
    every case: the lighter vehicle overshoots in z with the nominal hover thrust) makes the
    tune exit 3, as the PID's, writing the .params and the table that shows why; --nominal
    searches without the set and still prints the table, exiting 0."""
    import tomllib

    f = tmp_path / "px4.params"
    args = ["tune", IRIS, "--maxiter", "1", "--population", "5", "--uncertainty",
            "lag=40;delay=1;mass=20;overshoot=1", "--out", str(f)]
    code, out, err = _cli(args, capsys)
    assert code == 3, out + err
    assert f.exists() and ("NOT ROBUST" in out or "INFEASIBLE" in out)
    table = tomllib.loads((tmp_path / "px4-robustness.toml").read_text())
    assert table["all_ok"] is False
    assert any(c["overshoot_pct"] > 1.0 for c in table["case"] if not c["ok"])
    code, out, err = _cli(args + ["--nominal"], capsys)
    assert "robustness of the tuned parameters" in out
    assert code in (0, 3) and ("INFEASIBLE" in out) == (code == 3), out


# ------------------------------------------------ the horizontal loop model against the flight
from quadlab.simulation import simulate_loop  # noqa: E402
from quadlab.tuning.px4loops import px4_loops  # noqa: E402


@pytest.mark.parametrize("hover,control_hz", [(0.35, 250.0), (0.7, 250.0), (0.35, 800.0)])
def test_small_position_step_of_the_loop_model_is_the_nonlinear_flight(
        hover: float, control_hz: float) -> None:
    """A 0.1 m x step with ``MPC_THR_HOVER`` far from the iris's true hover thrust (0.52):
    the vertical integrator makes up the thrust, so the tilt gives ``g tan(tilt)`` whatever
    ``MPC_THR_HOVER``; the linear position loop's step (no feed-forward: the loop alone) is
    the nonlinear flight's within 3 mm, its overshoot within 1.5 points (with the tilt gain
    g MPC_THR_HOVER / hover: 14.5 mm, 24 % against 13 % flown at 0.35). At 800 Hz the
    attitude period is 3.2 control periods: the model runs it when the kernel does."""
    step, t_step = 0.1, 1.0
    sc = load_scenarios(IRIS, {"simulation": {"control_hz": control_hz,
                                              "physics_hz": 4 * control_hz},
                               "references": {"x": [[t_step, step]], "z": [[0.0, 1.0]]},
                               "controller": {"feedforward": False,
                                              "options": {"params": {"MPC_THR_HOVER": hover}}}}
                        )[0]
    ctrl = sc.make_controller()
    r = simulate_loop(sc.vehicle, ctrl, sc.references, frame=sc.frame,
                      config=replace(sc.config, duration=8.0), x0=sc.x0,
                      disturbances=sc.disturbances)
    model = px4_loop_model(ctrl, 1 / sc.config.control_hz, sc.vehicle.motor_tau, 0)
    assert abs(model.thrust_gain - 1) > 0.3  # the vertical loop's gain: far from 1
    lp = next(lp for lp in px4_loops(ctrl, model) if lp.name == "x position")
    s = lp.closed
    n = int(7.0 / lp.h)
    xs, lin = np.zeros(s.A.shape[0]), np.zeros(n)
    for k in range(n):
        lin[k] = (s.C @ xs)[3]
        xs = s.A @ xs + s.B[:, 0] * step
    flown = np.interp(t_step + lp.h * np.arange(n), r.t, r.x[:, 0])
    assert np.max(np.abs(flown - lin)) < 0.03 * step
    overshoot = (lin.max() - step) / step * 100, (flown.max() - step) / step * 100
    assert overshoot[0] == pytest.approx(overshoot[1], abs=1.5)


def test_loop_model_refuses_a_position_period_the_kernel_runs_irregularly(tmp_path, capsys
                                                                         ) -> None:
    """position_hz 60 at control_hz 800: 13.3 control periods, the kernel's position
    instants 14, 13, 13 periods apart; the model cannot be lifted to one position period:
    refused naming the rates and the fix (exit 2 through the CLI, before any flight)."""
    from quadlab.errors import InputError

    sc = load_scenarios(IRIS, {"controller": {"options": {"position_hz": 60.0}}})[0]
    with pytest.raises(InputError, match=r"position_hz 60.*control_hz 800.*Fix:"):
        px4_loop_model(sc.make_controller(), 1 / 800.0)
    path = tmp_path / "odd.toml"
    path.write_text(Path(IRIS).read_text("utf-8").replace(
        "control_hz = 250.0", "control_hz = 800.0\nphysics_hz = 1600.0").replace(
        'type = "px4"', 'type = "px4"\n[controller.options]\nposition_hz = 60.0'),
        encoding="utf-8")
    code, out, err = _cli(["tune", str(path), "--out", str(tmp_path / "odd.params")], capsys)
    assert code == 2 and "position_hz 60" in err and "control_hz 800" in err, (out, err)
    assert not (tmp_path / "odd.params").exists()
