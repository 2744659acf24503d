import json
import subprocess
import sys

import pytest

from quadlab.cli import main


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_analyze_default_text(capsys):
    code, out, _ = run(["analyze"], capsys)
    assert code == 0
    assert "Controllability rank: 12 of 12" in out
    assert "nilpotent" in out
    assert "z/U1:  1/m" in out  # ENU: +1/m


def test_analyze_ned_thesis_g(capsys):
    code, out, _ = run(["analyze", "--frame", "NED", "--set", "g=9.8"], capsys)
    assert code == 0
    assert "-310 / s^4" in out and "309.97" in out
    assert "-1/m" in out


def test_analyze_json(capsys):
    code, out, _ = run(["analyze", "--json", "--psi0", "0.5"], capsys)
    assert code == 0
    d = json.loads(out)
    assert d["psi0"] == 0.5 and d["jordan_block_sizes"] == [4, 4, 2, 2]
    assert len(d["A"]) == 12 and len(d["B"][0]) == 4
    zu1 = [e for e in d["transfer_matrix"] if e["output"] == "z" and e["input"] == "U1"]
    assert len(zu1) == 1 and zu1[0]["order"] == 2 and zu1[0]["gain"] > 0  # ENU: +1/m


def test_analyze_vehicle_file(tmp_path, capsys):
    f = tmp_path / "v.toml"
    f.write_text('m = 2.0\nl = "25 cm"\nIxx = 0.02\nIyy = 0.02\nIzz = 0.03\n')
    code, out, _ = run(["analyze", "--vehicle", str(f), "--json"], capsys)
    assert code == 0
    d = json.loads(out)
    assert d["vehicle"]["l"] == pytest.approx(0.25)


@pytest.mark.parametrize(
    "args, message",
    [
        (["analyze", "--vehicle", "nope"], "unknown vehicle preset 'nope'"),
        (["analyze", "--set", "m=-1"], "'m'"),
        (["analyze", "--set", "mass=1"], "unknown vehicle field 'mass'"),
        (["analyze", "--set", "l=3 kg"], "not a unit of length"),
        (["analyze", "--frame", "XYZ"], "XYZ"),
        (["analyze", "--psi0", "nan"], "psi0"),
        (["analyze", "--vehicle", "/no/such.toml"], "not found"),
    ],
)
def test_bad_input_exits_nonzero_with_message(args, message, capsys):
    code, out, err = run(args, capsys)
    assert code == 2
    assert message in err
    assert "Traceback" not in err


def test_console_script_runs():
    proc = subprocess.run(
        [sys.executable, "-m", "quadlab.cli", "analyze", "--frame", "NED"],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "Thesis eq. 4.21" in proc.stdout
