"""`quadlab export px4-params` and `quadlab simulate --gains FILE.params`: the parameters of a
scenario's PX4 controller written, read back and flown; a value outside PX4's range exits 2.
"""

from __future__ import annotations

import json
import re

from quadlab.cli import main
from quadlab.config.px4params import read_params
from quadlab.controllers.px4 import PX4_GEOMETRY, PX4_PARAMS, hover_thrust
from quadlab.vehicle import Vehicle

SCENARIO = "examples/iris_px4.toml"


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_export_then_fly_the_params(tmp_path, capsys) -> None:
    f = tmp_path / "iris.params"
    code, out, err = run(["export", "px4-params", SCENARIO, "--out", str(f)], capsys)
    assert code == 0, err
    params = read_params(f)
    for name, p in PX4_PARAMS.items():
        if name != "MPC_THR_HOVER":
            assert params[name] == p.default
    v = Vehicle(m=1.5, l=0.25, Ixx=0.029125, Iyy=0.029125, Izz=0.055225, b=5.84e-6,
                d=3.504e-7, w_max=1100.0, layout="x")
    assert abs(params["MPC_THR_HOVER"] - hover_thrust(v)) < 1e-4  # the vehicle's hover
    # a slower position loop from the file flies, and differently from the defaults
    text = f.read_text().replace("\tMPC_XY_P\t0.95\t", "\tMPC_XY_P\t0.5\t")
    f.write_text(text)
    code, out, err = run(["simulate", SCENARIO, "--gains", str(f), "--no-figures", "--out",
                          str(tmp_path / "slow")], capsys)
    assert code == 0, err
    code, out, err = run(["simulate", SCENARIO, "--no-figures", "--out",
                          str(tmp_path / "dflt")], capsys)
    assert code == 0, err
    slow = json.loads((tmp_path / "slow" / "metrics.json").read_text())
    dflt = json.loads((tmp_path / "dflt" / "metrics.json").read_text())
    assert json.dumps(slow, sort_keys=True) != json.dumps(dflt, sort_keys=True)


def test_out_of_range_params_exit_2(tmp_path, capsys) -> None:
    f = tmp_path / "bad.params"
    f.write_text("1\t1\tMC_PITCH_P\t20\t9\n")
    code, out, err = run(["simulate", SCENARIO, "--gains", str(f), "--no-figures", "--out",
                          str(tmp_path / "o")], capsys)
    assert code == 2
    assert "MC_PITCH_P" in err and "12" in err and "bad.params" in err


def test_params_on_a_pid_scenario_exit_2(tmp_path, capsys) -> None:
    f = tmp_path / "ok.params"
    f.write_text("1\t1\tMC_PITCH_P\t5\t9\n")
    code, out, err = run(["simulate", "thesis", "--gains", str(f), "--no-figures", "--out",
                          str(tmp_path / "o")], capsys)
    assert code == 2 and "px4" in err


def test_tune_writes_params_inside_pxs_ranges_that_fly(tmp_path, capsys) -> None:
    f = tmp_path / "px4.params"
    code, out, err = run(["tune", SCENARIO, "--maxiter", "2", "--population", "6", "--out",
                          str(f)], capsys)
    assert code == 0, err
    lines = [ln.split("\t") for ln in f.read_text().splitlines() if not ln.startswith("#")]
    # the cascade's parameters and the control allocator's geometry of the vehicle
    rotor = {n: re.match(r"CA_ROTOR(\d+)_", n) for n in PX4_GEOMETRY}
    assert {c[2] for c in lines} == set(PX4_PARAMS) | {
        n for n, m in rotor.items() if m is None or int(m.group(1)) < 4}  # 4 rotors
    for c in lines:  # every value inside PX4's range (read_params would refuse it too)
        {**PX4_PARAMS, **PX4_GEOMETRY}[c[2]].check(float(c[3]))
    params = read_params(f)
    assert params["MC_PITCHRATE_P"] == params["MC_ROLLRATE_P"]
    code, out, err = run(["simulate", SCENARIO, "--gains", str(f), "--no-figures", "--out",
                          str(tmp_path / "fly")], capsys)
    assert code == 0, err
    m = json.loads((tmp_path / "fly" / "metrics.json").read_text())
    assert "iris-px4-step" in json.dumps(m)
