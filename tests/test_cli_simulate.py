import json
from pathlib import Path

import pytest

from quadlab.cli import main
from quadlab.metrics import METRIC_NAMES

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def thesis_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("thesis")
    code = main(["simulate", "--out", str(out)])
    return code, out


def test_thesis_run_writes_everything(thesis_run, capsys):
    code, out = thesis_run
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert list(metrics) == ["z-step", "roll-step", "pitch-step", "yaw-step", "position"]
    for exp in metrics.values():
        assert set(exp) == {"x", "y", "z", "roll", "pitch", "yaw"}
        for loop in exp.values():
            assert list(loop) == list(METRIC_NAMES)
    z = metrics["z-step"]["z"]
    assert 0 < z["overshoot_pct"] < 100 and z["settling_time_2pct"] > 0
    assert metrics["z-step"]["roll"]["overshoot_pct"] is None  # no roll step: NaN -> null
    for name in metrics:
        assert (out / f"{name}.csv").stat().st_size > 1000
        for kind in ("response", "inputs"):
            png = out / f"{name}-{kind}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    assert (out / "position-trajectory.png").stat().st_size > 10_000
    run = json.loads((out / "run.json").read_text())
    assert run["z-step"]["status"] == "completed"
    assert run["z-step"]["peak_commands"]["U1"]["peak_abs"] > run["z-step"]["peak_commands"][
        "U1"]["rotor_max"]  # the derivative kick is beyond the rotors


def test_thesis_run_prints_table_next_to_thesis(capsys, tmp_path):
    code = main(["simulate", "--out", str(tmp_path), "--no-figures", "--experiment", "z-step"])
    out = capsys.readouterr().out
    assert code == 0
    assert "errata 12" in out  # the z-sign note
    assert "19 %, 2.6 s" in out  # thesis value next to ours
    assert "peak |command|" in out and "beyond their limits" in out and "applied anyway" in out
    assert not list(tmp_path.glob("*.png"))


def test_rotor_limits_option(capsys, tmp_path):
    code = main(["simulate", "--out", str(tmp_path), "--no-figures", "--rotor-limits",
                 "--experiment", "z-step"])
    assert code == 0
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["z-step"]["actuators"] == "rotors"
    assert "rotors saturated" in capsys.readouterr().out


def test_gains_file_option(tmp_path, capsys):
    g = tmp_path / "g.toml"
    g.write_text("[controller.gains.roll]\nkp = 4.0\nki = 0.5\nkd = 0.5\n")
    out = tmp_path / "out"  # an output folder is replaced whole: not the one holding g.toml
    code = main(["simulate", "--out", str(out), "--no-figures", "--gains", str(g),
                 "--experiment", "roll-step"])
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())["roll-step"]["roll"]
    assert m["overshoot_pct"] is not None


def test_bad_scenario_exit_2(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text("durration = 3\n")
    assert main(["simulate", str(f), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "durration" in err and "allowed keys" in err and "Traceback" not in err


def test_unknown_experiment_exit_2(tmp_path, capsys):
    assert main(["simulate", "--out", str(tmp_path), "--experiment", "nope"]) == 2
    assert "z-step" in capsys.readouterr().err


def test_diverging_scenario_exit_3(tmp_path, capsys):
    f = tmp_path / "div.toml"
    f.write_text("[controller.gains.z]\nkp = -20.0\nki = 0.75\nkd = -8.0\n"
                 "[references]\nz = [[0.0, 1.0]]\n")
    assert main(["simulate", str(f), "--out", str(tmp_path / "out"), "--no-figures"]) == 3
    out = capsys.readouterr()
    assert "out of bounds at t =" in out.out and "did not complete" in out.err


def test_custom_controller_example_runs():
    import importlib.util

    spec = importlib.util.spec_from_file_location("custom", EXAMPLES / "custom_controller.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    summary = mod.main()
    assert summary["z_overshoot_pct"] < 10 and summary["roll_settling_2pct_s"] < 2
