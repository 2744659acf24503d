"""Robust by default: the default ``quadlab tune`` gives gains that fly the standard
uncertainty set (motor lag through the rotor layer, an extra period of delay, mass and
inertia +-20 %) on the nonlinear plant, checked here by simulating the written gains file
(``simulate`` with the Python controller object, not the tuner's batches or loop model)."""

import contextlib
import dataclasses
import io
import math
import sys

import numpy as np
import pytest

from quadlab import load_scenarios, simulate
from quadlab.cli import main
from quadlab.config.gains import load_gains_file
from quadlab.controllers import CascadePID
from quadlab.mixer import input_range
from quadlab.tuning import Constraints, optimize, tune
from quadlab.tuning.loops import TUNABLE_LOOPS
from quadlab.tuning.uncertainty import STANDARD, Uncertainty, robustness_table, table_ok

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

STEPS = {"z": "z-step", "roll": "roll-step", "pitch": "pitch-step", "yaw": "yaw-step"}
#: the previous default tune's gains (issue 26): fine nominally, lost at 20 ms of motor lag
PREVIOUS = {"z": dict(kp=13.95, ki=12.24, kd=5.204, n=10.73, b=0.687, c=0.232),
            "roll": dict(kp=28.76, ki=260.7, kd=1.218, n=80.45, b=0.661, c=0.326),
            "pitch": dict(kp=28.76, ki=260.7, kd=1.218, n=80.45, b=0.661, c=0.326),
            "yaw": dict(kp=3.177, ki=21.87, kd=0.3527, n=40.32, b=0.673, c=0.638)}


def fly_the_set(scenarios, unc=STANDARD):
    """Every loop's thesis step on every case of ``unc``, by ``simulate`` on the nonlinear
    plant through the rotor layer (the controller keeps the nominal model); returns the
    failures as strings, and checks the nominal limits (10 %, rotors in range)."""
    failures = []
    by_name = {s.name: s for s in scenarios}
    for loop, name in STEPS.items():
        sc = by_name[name]
        nominal = simulate(sc)
        m = nominal.metrics()[loop]
        lower, upper = input_range(sc.vehicle, sc.frame)
        u = nominal.u_cmd[:, TUNABLE_LOOPS[loop].command]
        inp = TUNABLE_LOOPS[loop].command
        if not (nominal.ok and m.overshoot_pct <= 10.0 and u.min() >= lower[inp] - 1e-9
                and u.max() <= upper[inp] + 1e-9):
            failures.append(f"nominal {loop}: {m.overshoot_pct} %, U {u.min()}..{u.max()}")
        for case in unc.cases(sc.vehicle):
            dist = dataclasses.replace(
                sc.disturbances, control_delay=sc.disturbances.control_delay + case.extra_delay)
            flown = dataclasses.replace(sc, vehicle=case.vehicle, disturbances=dist,
                                        config=dataclasses.replace(sc.config, actuators="rotors"))
            res = simulate(flown, CascadePID(sc.controller, sc.vehicle, sc.frame))
            m = res.metrics()[loop]
            over, settle = m.overshoot_pct, m.settling_time_2pct
            if not res.ok or settle is None or math.isnan(settle) or over is None \
                    or over > unc.max_overshoot:
                failures.append(f"{case.name} {loop}: {res.status.value}, {over} %, {settle} s")
    return failures


@pytest.fixture(scope="module")
def default_tune(tmp_path_factory):
    """``quadlab tune --out gains.toml`` with every default: (the file, what it printed)."""
    out = tmp_path_factory.mktemp("tune") / "gains.toml"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
        code = main(["tune", "--out", str(out)])
    assert code == 0, buf.getvalue()
    return out, buf.getvalue()


def test_default_tune_flies_the_standard_uncertainty_set(default_tune):
    out, text = default_tune
    assert "robustness of the tuned gains" in text and "every case within the limits" in text
    for case in ("motor lag 40 ms", "delay +1", "mass, inertia -20 %"):
        assert case in text
    table = tomllib.loads(out.with_name("gains-robustness.toml").read_text())
    assert table["all_ok"] is True and len(table["case"]) == 4 * 7
    scenarios = load_scenarios("thesis", load_gains_file(out))
    assert fly_the_set(scenarios) == []


def test_the_previous_default_gains_do_not_fly_the_set():
    """The check can fail: the previous default's gains lose roll and pitch at 20 ms."""
    over = {"controller": {"gains": PREVIOUS}}
    failures = fly_the_set(load_scenarios("thesis", over))
    assert any(f.startswith("motor lag 20 ms roll: lost") for f in failures), failures
    sc = load_scenarios("thesis", over)
    base = sc[0]
    from quadlab.tuning import experiments_from

    _, exps = experiments_from(sc, tuple(STEPS))
    rows = robustness_table(base.vehicle, base.frame, base.controller, exps)
    assert not table_ok(rows)
    assert {(r["case"], r["loop"]) for r in rows if not r["ok"]} >= {
        ("motor lag 10 ms", "roll"), ("delay +1", "yaw"), ("motor lag 40 ms", "pitch")}


def test_uncertainty_parse_and_errors():
    u = Uncertainty.parse("lag=20,50;delay=2;mass=10;overshoot=20")
    assert u.motor_lags == (0.02, 0.05) and u.extra_delay == 2
    assert u.mass_inertia == pytest.approx(0.1) and u.max_overshoot == 20.0
    assert Uncertainty.parse("delay=0") == dataclasses.replace(STANDARD, extra_delay=0)
    assert Uncertainty.parse("none").empty
    names = [c.name for c in STANDARD.cases(load_scenarios("thesis")[0].vehicle)]
    assert names == ["nominal", "motor lag 10 ms", "motor lag 20 ms", "motor lag 40 ms",
                     "delay +1", "mass, inertia +20 %", "mass, inertia -20 %"]
    for bad, field in (("lag=-5", "motor_lags"), ("delay=1.5", "delay"), ("mass=100", "mass"),
                       ("speed=3", "KEY")):
        with pytest.raises(ValueError, match=field):
            Uncertainty.parse(bad)


def test_cli_uncertainty_option(tmp_path, capsys):
    out = tmp_path / "g.toml"
    assert main(["tune", "--loops", "yaw", "--maxiter", "2", "--population", "8",
                 "--uncertainty", "bogus", "--out", str(out)]) == 2
    assert "--uncertainty" in capsys.readouterr().err


def test_pitch_takes_rolls_gains_only_when_the_search_would_repeat(monkeypatch):
    scenarios = load_scenarios("thesis")
    kw = dict(loops=("roll", "pitch"), maxiter=2, population=8)
    mirrored = tune(scenarios, **kw)
    assert any("the same problem as roll" in n for n in mirrored.notes)
    monkeypatch.setattr(optimize, "_mirrored", lambda *a: False)
    searched = tune(scenarios, **kw)
    assert searched.gains.pitch == searched.gains.roll == mirrored.gains.pitch
    # only a symmetric vehicle's mirrored experiments are the same problem
    from quadlab.tuning import experiments_from

    monkeypatch.undo()
    base, exps = experiments_from(scenarios, ("roll", "pitch"))
    v = base.vehicle
    assert optimize._mirrored(v, "ENU", base.controller, exps)
    assert not optimize._mirrored(v.replace(Iyy=1.3 * v.Iyy), "ENU", base.controller, exps)
    other = base.controller.replace(pitch=dataclasses.replace(base.controller.pitch, kp=1.0))
    assert not optimize._mirrored(v, "ENU", other, exps)


def test_the_search_horizon_keeps_the_objective(default_tune):
    """The search simulates 5 s of each 10 s experiment: the tuned responses have settled
    well before it, so the ITAE cut at the horizon is the whole run's to 1 %."""
    from quadlab.simulation import simulate_loop
    from quadlab.tuning import experiments_from

    scenarios = load_scenarios("thesis", load_gains_file(default_tune[0]))
    base, exps = experiments_from(scenarios, tuple(STEPS))
    for loop, exp in exps.items():
        runs = [simulate_loop(base.vehicle, base.controller, exp.references, frame=base.frame,
                              config=dataclasses.replace(exp.config, duration=d), x0=exp.x0)
                .metrics()[loop] for d in (exp.config.duration, 5.0)]
        assert exp.config.duration == 10.0
        assert runs[0].settling_time_2pct < 3.0
        assert runs[1].itae == pytest.approx(runs[0].itae, rel=0.01)


def test_constraints_validate_the_robust_model():
    with pytest.raises(ValueError, match="model_extra_delay"):
        Constraints(model_extra_delay=-1)
    with pytest.raises(ValueError, match="model_motor_tau"):
        Constraints(model_motor_tau=-0.01)
    c = Constraints()
    assert "delay margin >= 2 periods" in c.describe() and "motor lag >= 20 ms" in c.describe()
    from quadlab.tuning.frequency import LoopModel

    m = c.robust_model(LoopModel("roll", 31.6, 0.01))
    assert m.motor_tau == 0.02 and m.delay == 1
    assert np.isclose(c.robust_model(LoopModel("roll", 31.6, 0.01, 0.05, 2)).motor_tau, 0.05)
