import json
import re
import shlex
import sys
from pathlib import Path

import pytest

from quadlab.cli import main

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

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


def _last_progress(err: str, loop: str) -> float:
    values = re.findall(rf"optimizing {loop}: best itae {loop} ([0-9.eE+-]+)", err)
    assert values, err
    return float(values[-1])


def test_tune_then_simulate_with_the_optimised_file(tmp_path, capsys):
    """The README's workflow: tune writes plain TOML numbers that simulate --gains reads,
    and the simulated loop meets the limit the tuner was given."""
    out = tmp_path / "opt.toml"
    code = main(["tune", str(EXAMPLES / "derivative_on_measurement.toml"), "--loops", "roll",
                 "--maxiter", "4", "--population", "16", "--max-overshoot", "5",
                 "--nominal", "--out", str(out)])  # a small nominal search
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert "simulations in" in cap.out and "every constraint met" in cap.out
    text = out.read_text()
    assert "np.float64" not in text
    table = tomllib.loads(text)["controller"]["gains"]["roll"]
    assert set(table) == {"kp", "ki", "kd", "n", "b", "c"}
    assert all(isinstance(table[k], float) for k in ("kp", "ki", "kd", "b", "c"))
    # the progress display ends on the value the final table and summary show
    final = float(re.search(r"roll: itae ([0-9.eE+-]+) \(nominal\)", cap.out).group(1))
    assert _last_progress(cap.err, "roll") == pytest.approx(final, rel=1e-3)
    for suffix in (".png", "-bode.png", "-nyquist.png"):
        png = out.with_name("opt" + suffix)
        assert png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 10_000
    res = tmp_path / "run"
    assert main(["simulate", str(EXAMPLES / "derivative_on_measurement.toml"), "--gains",
                 str(out), "--experiment", "roll-step-dom", "--out", str(res),
                 "--no-figures"]) == 0
    m = json.loads((res / "metrics.json").read_text())["roll-step-dom"]
    assert m["roll"]["overshoot_pct"] <= 5.0 + 1e-6
    assert m["roll"]["itae"] == pytest.approx(final, rel=1e-3)  # printed to 4 digits


def test_infeasible_tune_exits_3_and_writes_the_closest(tmp_path, capsys):
    out = tmp_path / "g.toml"
    code = main(["tune", "--loops", "roll", "--maxiter", "2", "--population", "8",
                 "--min-delay-margin", "100", "--out", str(out)])  # cannot settle in 10 s
    cap = capsys.readouterr()
    assert code == 3
    assert "INFEASIBLE" in cap.out and "no gains met every constraint" in cap.err
    assert "Traceback" not in cap.err
    assert "INFEASIBLE" in out.read_text() and tomllib.loads(out.read_text())


def test_robust_tune_over_a_study(tmp_path, capsys):
    out = tmp_path / "r.toml"
    code = main(["tune", "--loops", "roll", "--maxiter", "2", "--population", "8",
                 "--robust", str(EXAMPLES / "studies" / "mass_inertia_mc.toml"),
                 "--robust-members", "4", "--max-overshoot", "50", "--max-sensitivity", "inf",
                 "--out", str(out)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert "robust over 4 members" in cap.out and "p95 over 4 members" in cap.out


@pytest.mark.parametrize(
    "args, message",
    [(["--method", "magic"], "unknown --method"),
     (["--loops", "z,thrust"], "unknown loop"),
     (["--max-overshoot", "-1"], "max-overshoot"),
     (["--rate-bandwidth", "0"], "rate-bandwidth"),
     (["nosuch.toml"], "not found"),
     (["--structure", "b,d"], "--structure"),
     (["--max-sensitivity", "0.5"], "--max-sensitivity"),
     (["--min-phase-margin", "120"], "phase"),
     (["--population", "2"], "--population"),
     (["--robust", "nosuch.toml"], "not found"),
     (["--robust-members", "0"], "--robust-members")],
)
def test_bad_tune_input(args, message, tmp_path, capsys):
    assert main(["tune", *args, "--out", str(tmp_path / "g.toml")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


ROOT = Path(__file__).resolve().parents[1]


def _commands(path: Path, heading: str | None) -> list[list[str]]:
    text = path.read_text(encoding="utf-8")
    if heading is not None:
        text = text[text.index(heading):]
    block = re.search(r"```bash\n(.*?)```", text, flags=re.S).group(1)
    return [shlex.split(line, comments=True) for line in block.splitlines()
            if line.startswith("quadlab ")]


@pytest.mark.parametrize("doc, heading", [("README.md", "### Tune"), ("docs/tuning.md", None)])
def test_documented_tune_commands_run_as_chained(doc, heading, tmp_path, monkeypatch, capsys):
    """Each command of the block, in order, in one folder: the file one writes is the file the
    next one reads."""
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    monkeypatch.chdir(tmp_path)
    commands = _commands(ROOT / doc, heading)
    assert len(commands) >= 4
    for args in commands:
        code = main(args[1:])
        cap = capsys.readouterr()
        assert code == 0, (args, cap.err[-2000:])
        assert "Traceback" not in cap.err
    assert any(p.suffix == ".toml" for p in tmp_path.iterdir())


@pytest.mark.parametrize("args, message", [
    (["--controller", ""], "--controller: unknown controller ''"),
    (["--controller", "  "], "--controller: unknown controller ''"),
    (["--controller", "nosuch"], "--controller: unknown controller 'nosuch'"),
    (["--maxiter", "1000000000"], "--maxiter must be within 1..10000"),
    (["--maxiter", "0"], "--maxiter must be within 1..10000"),
    (["--maxiter", "-5"], "--maxiter must be within 1..10000"),
    (["--maxiter", "5000", "--population", "1000"], "candidates per search"),
])
def test_bad_search_settings_exit_2_before_any_work(tmp_path, capsys, args, message):
    import time

    t0 = time.perf_counter()
    assert main(["tune", *args, "--out", str(tmp_path / "g.toml")]) == 2
    assert time.perf_counter() - t0 < 30
    err = capsys.readouterr().err
    assert message in err and "internal error" not in err
    assert not (tmp_path / "g.toml").exists()
