import json
from pathlib import Path

import pytest

from quadlab.cli import main

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_zn_classic_writes_a_gains_file_simulate_accepts(tmp_path, capsys):
    out = tmp_path / "zn.toml"
    assert main(["tune", "--method", "zn-classic", "--loops", "roll,yaw", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "unstable for every positive gain" in text  # the double-integrator diagnosis
    assert "Ku =" in text and "start" in text and "tuned" in text and "GM dB" in text
    assert "[controller.gains.roll]" in out.read_text()
    png = out.with_suffix(".png")
    assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 10_000
    res = tmp_path / "run"
    assert main(["simulate", "--gains", str(out), "--experiment", "roll-step", "--out", str(res),
                 "--no-figures"]) == 0
    m = json.loads((res / "metrics.json").read_text())["roll-step"]["roll"]
    assert m["overshoot_pct"] > 40  # Ziegler-Nichols gains overshoot a lot (quarter decay)


def test_optimize_quick(tmp_path, capsys):
    out = tmp_path / "opt.toml"
    code = main(["tune", str(EXAMPLES / "derivative_on_measurement.toml"), "--loops", "roll",
                 "--maxiter", "4", "--max-overshoot", "5", "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "simulations in" in text and "itae" in text
    assert "kp = " in out.read_text()


@pytest.mark.parametrize(
    "args, message",
    [(["--method", "magic"], "unknown --method"),
     (["--loops", "z,thrust"], "unknown loop"),
     (["--max-overshoot", "-1"], "max-overshoot"),
     (["--rate-bandwidth", "0"], "rate-bandwidth"),
     (["nosuch.toml"], "not found")],
)
def test_bad_tune_input(args, message, tmp_path, capsys):
    assert main(["tune", *args, "--out", str(tmp_path / "g.toml")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
