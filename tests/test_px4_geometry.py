"""The control allocator's geometry PX4 needs for the vehicle (CA_*), in PX4's rotor order,
against hand values; written by ``quadlab export px4-params``, checked by the reader."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from quadlab import load_scenarios
from quadlab.cli import main
from quadlab.config.px4params import read_geometry, read_params, write_params
from quadlab.controllers.px4 import ParamsError, PX4Params, allocator_geometry

IRIS = "examples/iris_px4.toml"


def _iris():
    return load_scenarios(IRIS)[0].vehicle


def _hand(l: float, km: float, ct: float, layout: str) -> dict[str, float]:  # noqa: E741
    """PX4's Quadrotor X and + (airframe reference): outputs 1..4 are, for x, front-right
    CCW, rear-left CCW, front-left CW, rear-right CW; for +, right CCW, left CCW, front CW,
    rear CW. FRD: x forward, y right; KM positive counter-clockwise."""
    a = l / math.sqrt(2)
    pos = ([(a, a), (-a, -a), (a, -a), (-a, a)] if layout == "x"
           else [(0, l), (0, -l), (l, 0), (-l, 0)])
    out: dict[str, float] = {"CA_AIRFRAME": 0, "CA_ROTOR_COUNT": 4}
    for n, ((px, py), spin) in enumerate(zip(pos, (1, 1, -1, -1))):
        out.update({f"CA_ROTOR{n}_PX": px, f"CA_ROTOR{n}_PY": py, f"CA_ROTOR{n}_PZ": 0.0,
                    f"CA_ROTOR{n}_KM": spin * km, f"CA_ROTOR{n}_CT": ct})
    return out


@pytest.mark.parametrize("layout", ["x", "+"])
def test_geometry_is_pxs_rotor_order_in_frd(layout: str) -> None:
    v = _iris().replace(layout=layout)
    rows = {name: value for name, value, _ in allocator_geometry(v)}
    hand = _hand(0.25, 3.504e-7 / 5.84e-6, 5.84e-6 * 1100.0**2, layout)
    assert set(rows) == set(hand)
    for name, value in hand.items():
        assert rows[name] == pytest.approx(value, abs=1e-6), name


def test_export_writes_the_geometry_and_the_reader_checks_it(tmp_path, capsys) -> None:
    f = tmp_path / "iris.params"
    assert main(["export", "px4-params", IRIS, "--out", str(f)]) == 0
    capsys.readouterr()
    geo = read_geometry(f)
    hand = _hand(0.25, 3.504e-7 / 5.84e-6, 5.84e-6 * 1100.0**2, "x")
    assert geo == pytest.approx(hand, abs=1e-6)
    types = {ln.split("\t")[2]: ln.split("\t")[4] for ln in f.read_text().splitlines()
             if not ln.startswith("#")}
    assert types["CA_AIRFRAME"] == types["CA_ROTOR_COUNT"] == "6"  # int32 enums
    assert types["CA_ROTOR0_PX"] == "9"
    read_params(f)  # the cascade's parameters read as before
    # out of PX4's ranges: refused naming the parameter, the range and the file
    for name, value, word in (("CA_ROTOR1_KM", "1.5", "range"),
                              ("CA_ROTOR_COUNT", "9", "range"),
                              ("CA_AIRFRAME", "0.5", "whole number"),
                              ("CA_ROTOR2_PY", "-120", "range")):
        bad = tmp_path / "bad.params"
        bad.write_text("".join(
            ln.replace(ln.split("\t")[3], value) if ln.split("\t")[2:3] == [name] else ln
            for ln in f.read_text().splitlines(keepends=True)))
        with pytest.raises(ParamsError, match=f"{name}.*{word}"):
            read_params(bad)
        assert main(["simulate", IRIS, "--gains", str(bad), "--no-figures", "--out",
                     str(tmp_path / "o")]) == 2
        assert name in capsys.readouterr().err


def test_writer_refuses_geometry_outside_pxs_range(tmp_path) -> None:
    with pytest.raises(ParamsError, match="CA_ROTOR0_CT"):
        write_params(PX4Params.of(), tmp_path / "x.params",
                     geometry=[("CA_ROTOR0_CT", 250.0, "N")])


def test_geometry_refuses_an_airframe_the_layout_does_not_have() -> None:
    sc = load_scenarios(IRIS)[0]
    with pytest.raises(Exception, match="airframe"):
        allocator_geometry(replace(sc.vehicle, layout="+"), "px4-quad-x")
