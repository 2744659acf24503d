import json

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab.cli import main
from quadlab.report.tables import format_compare_table
from quadlab.simulation.inputs import ReferenceSchedule, SimConfig
from quadlab.studies.compare import Case, default_cases, run_comparison

V = Vehicle.preset("benigno2015")


def test_default_cases_cover_the_issue():
    names = [c.name for c in default_cases(V)]
    assert names == ["z-step", "yaw-step", "position", "circle", "gust", "mismatch"]
    mismatch = default_cases(V)[-1]
    assert mismatch.vehicle.m == pytest.approx(1.2 * V.m) and mismatch.model.m == V.m


def test_comparison_rows_and_metrics():
    case = Case("z", V, V, references=ReferenceSchedule(steps={"z": [(0.0, 0.5)]}),
                config=SimConfig(duration=4.0))
    rows, results = run_comparison([case], ("pid", "lqr", "fl"))
    assert [r["controller"] for r in rows] == ["pid", "lqr", "fl"]
    for r in rows:
        assert r["status"] == "completed"
        assert r["z.overshoot_pct"] >= 0 and r["effort"] > 0
        assert r["compute_us_per_step"] > 0
    # the pid's derivative kick shows as effort and saturation; the others do not saturate
    pid, lqr = rows[0], rows[1]
    assert pid["saturated_s"] > lqr["saturated_s"]
    # the effort is the integral of the squared rotor-speed deviation (checked by hand)
    res = results[("z", "fl")]
    w = res.w - V.hover_rotor_speed
    assert rows[2]["effort"] == pytest.approx(np.trapezoid(np.sum(w**2, axis=1), res.t))
    assert "z" in format_compare_table(rows)


def test_unknown_controllers_are_named():
    with pytest.raises(ValueError, match=r"unknown controller\(s\) nope; available: pid"):
        run_comparison(default_cases(V)[:1], ("nope",))


def test_cli_compare(tmp_path, capsys):
    out = tmp_path / "cmp"
    sc = tmp_path / "s.toml"
    sc.write_text('duration = 3.0\n[references]\nz = [[0.0, 0.5]]\n')
    assert main(["compare", str(sc), "--only-scenarios", "--controllers", "pid,se3", "--out",
                 str(out)]) == 0
    text = capsys.readouterr().out
    assert "se3" in text and "pid" in text
    data = json.loads((out / "comparison.json").read_text())
    assert {d["controller"] for d in data} == {"pid", "se3"}
    assert (out / "comparison.csv").read_text().startswith("case,controller,status")
    assert (out / "compare-experiment.png").stat().st_size > 10_000
    assert main(["compare", "--controllers", "mpcc", "--out", str(out)]) == 2
    assert "unknown controller(s) mpcc; available:" in capsys.readouterr().err


def test_a_controller_that_ignores_the_cases_attitude_step_says_so(tmp_path):
    from quadlab.config.scenarios import load_scenarios
    from quadlab.report.tables import format_compare_table
    from quadlab.studies.compare import cases_from_scenarios, run_comparison

    f = tmp_path / "roll.toml"
    f.write_text('name = "roll"\nduration = 2.0\n[references]\nphi = [[0.5, 0.2]]\n')
    cases = cases_from_scenarios(load_scenarios(f))
    rows, _ = run_comparison(cases, ("pid", "lqr"))
    by = {r["controller"]: r for r in rows}
    assert "note" not in by["pid"]  # the cascade flies the roll set-point
    assert "not tracked" in by["lqr"]["note"]
    assert "ignores roll/pitch ref" in format_compare_table(rows)


def test_compare_says_which_default_controller_it_leaves_out_and_draws_quietly(
        tmp_path, capsys, monkeypatch, caplog):
    """Without OSQP the default set leaves MPC out with a note (not silently), and the
    figures draw without matplotlib's warnings."""
    import importlib.util
    import logging

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "osqp" else real(name, *a))
    sc = tmp_path / "s.toml"
    sc.write_text('duration = 2.0\n[references]\nx = [[0.0, 0.5]]\ny = [[0.0, 0.3]]\n')
    out = tmp_path / "cmp"
    with caplog.at_level(logging.WARNING):
        assert main(["compare", str(sc), "--only-scenarios", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "note: mpc is left out: it needs the Python package osqp (pip install osqp)" in \
        cap.err
    assert "mpc" not in {d["controller"] for d in json.loads(
        (out / "comparison.json").read_text())}
    assert not [r for r in caplog.records if r.name.startswith("matplotlib")], caplog.text
    assert "Ignoring fixed" not in cap.err


def test_retune_flies_the_pid_tuned_on_each_case(tmp_path, capsys):
    """--retune: 'pid-retuned' beside 'pid', its z, roll, pitch and yaw tuned on the case's own
    plant (here 20 % heavier than the controller's model) by the default tune, its position
    loops the case's; the table and comparison.json carry it."""
    from quadlab.controllers.cascade import thesis_gains
    from quadlab.studies.compare import RETUNED, retuned_pid

    path = tmp_path / "heavy.toml"
    path.write_text('vehicle = "benigno2015"\nduration = 6.0\n[controller]\n'
                    'loops = ["z", "roll", "pitch", "yaw"]\n'
                    '[references]\nz = [[0.0, 1.0]]\n')
    code = main(["compare", str(path), "--only-scenarios", "--controllers", "pid", "--retune",
                 "--no-figures", "--out", str(tmp_path / "cmp")])
    out = capsys.readouterr().out
    assert code == 0 and RETUNED in out
    rows = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert [r["controller"] for r in rows] == ["pid", RETUNED]
    pid, retuned = rows
    assert retuned["z.overshoot_pct"] <= 10.0 + 1e-6 < pid["z.overshoot_pct"]  # Table 5.1: 18.6
    # on a heavier plant the tune runs on that plant (the controller keeps its model)
    case = default_cases(V)[-1]
    assert case.name == "mismatch"
    cache: dict = {}
    g = retuned_pid(case, cache)
    thesis = thesis_gains("ENU")
    assert g.loops == ("x", "y", "z", "roll", "pitch", "yaw")
    assert g.x == thesis.x and g.y == thesis.y and g.z != thesis.z
    assert retuned_pid(case, cache) is g and len(cache) == 1  # one tune per distinct plant
