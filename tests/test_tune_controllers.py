"""The tuner of the other built-in controllers (LQR weights, nonlinear gains)."""

import numpy as np
import pytest

from quadlab import load_scenarios
from quadlab.cli import main
from quadlab.config.gains import load_gains_file
from quadlab.controllers.px4 import PX4Params
from quadlab.simulation.single import simulate
from quadlab.tuning.controllers import (
    KNOBS,
    _knob_values,
    _options,
    controller_options_toml,
    tracked_channels,
    tune_controller,
)

SCENARIO = """
vehicle = "benigno2015"
duration = 4.0
[controller]
type = "{kind}"
[[experiment]]
name = "z-step"
references = {{ z = [[0.0, 1.0]] }}
[[experiment]]
name = "roll-step"
references = {{ phi = [[0.0, 0.1]] }}
[[experiment]]
name = "hop"
references = {{ x = [[0.0, 0.5]], z = [[0.0, 0.5]] }}
"""


def scenario_file(tmp_path, kind):
    path = tmp_path / f"{kind}.toml"
    path.write_text(SCENARIO.format(kind=kind), encoding="utf-8")
    return path


def itae_sum(scenarios, res):
    total = 0.0
    for sc in res.experiments:
        run = simulate(next(s for s in scenarios if s.name == sc.name))
        m = run.metrics()
        steps = {"z-step": {"z": 1.0}, "hop": {"x": 0.5, "z": 0.5}}[sc.name]
        total += sum(m[ch].itae / size for ch, size in steps.items())
    return total


@pytest.mark.parametrize("kind", ["fl", "lqr"])
def test_tuned_parameters_improve_and_the_file_reproduces_them(tmp_path, kind):
    path = scenario_file(tmp_path, kind)
    scenarios = load_scenarios(path)
    res = tune_controller(scenarios, maxiter=2, population=6, seed=1)
    assert [sc.name for sc in res.experiments] == ["z-step", "hop"]  # roll is not followed
    assert any("roll-step" in n and "skipped" in n for n in res.notes)
    assert res.score[1] < res.score[0] and res.feasible
    assert set(res.knobs) == {k.name for k in KNOBS[kind]}
    for k in KNOBS[kind]:
        assert k.lo <= res.knobs[k.name] <= k.hi
    if kind == "lqr":
        assert len(res.options["Q"]) == 14 and len(res.options["R"]) == 4
        assert np.all(np.array(res.options["Q"]) > 0)
    out = tmp_path / "tuned.toml"
    out.write_text(controller_options_toml(res, "header"), encoding="utf-8")
    again = load_scenarios(path, overrides=load_gains_file(out))
    assert again[0].controller_type == kind
    # what the file holds flies exactly as scored
    assert itae_sum(again, res) == pytest.approx(res.score[1], rel=1e-9)


def test_channels_and_refusals():
    assert tracked_channels("lqr", {}) == ("x", "y", "z", "psi")
    assert tracked_channels("smc", {"position": False}) == ("z", "phi", "theta", "psi")
    sc = load_scenarios("thesis")
    with pytest.raises(ValueError, match="MPC is not tuned"):
        tune_controller(sc, "mpc")
    with pytest.raises(ValueError, match="criterion"):
        tune_controller(sc, "fl", criterion="bogus")


def test_cli_controller_tune_then_simulate(tmp_path, capsys):
    path = scenario_file(tmp_path, "se3")
    out = tmp_path / "se3-tuned.toml"
    assert main(["tune", str(path), "--maxiter", "2", "--population", "6", "--out",
                 str(out)]) == 0
    text = capsys.readouterr().out
    assert "position_bandwidth" in text and "every constraint met" in text
    run = tmp_path / "run"
    assert main(["simulate", str(path), "--gains", str(out), "--experiment", "hop",
                 "--no-figures", "--out", str(run)]) == 0
    assert main(["tune", "--controller", "lqr", "--method", "zn-classic", "--out",
                 str(out)]) == 2
    assert "Ziegler-Nichols tunes PID loops" in capsys.readouterr().err


@pytest.mark.parametrize("kind", sorted(KNOBS))
def test_knob_values_at_the_bounds_stay_inside_them(kind):
    """10 ** log10(12.0) is 12.000000000000002: the values at a bound are inside the bounds
    (PX4's range check refuses one an ulp beyond)."""
    knobs = KNOBS[kind]
    for end in ("lo", "hi"):
        x = np.log10([getattr(k, end) for k in knobs])
        values = _knob_values(knobs, x)
        for k in knobs:
            assert k.lo <= values[k.name] <= k.hi
            assert values[k.name] == pytest.approx(getattr(k, end), rel=1e-14)
        if kind == "px4":  # the polish's candidates at a bound are flyable parameters
            PX4Params.of(_options(kind, values, {})["params"])
    mid = np.log10([k.default for k in knobs])
    assert _knob_values(knobs, mid) == pytest.approx({k.name: k.default for k in knobs},
                                                     rel=1e-14)
