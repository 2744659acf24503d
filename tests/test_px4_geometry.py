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
                              ("CA_ROTOR_COUNT", "13", "range"),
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


def test_a_dump_of_up_to_twelve_rotors_reads(tmp_path) -> None:
    """PX4's control allocator has up to 12 rotors (max_num_mc_motors): a dump of a
    dodecacopter's geometry reads (quadlab flies a quad, but the file is PX4's)."""
    rows = [("CA_AIRFRAME", "0", "6"), ("CA_ROTOR_COUNT", "12", "6")]
    rows += [(f"CA_ROTOR{i}_{a}", "0.25", "9") for i in range(12) for a in ("PX", "PY")]
    rows += [("CA_ROTOR11_KM", "-0.05", "9"), ("CA_ROTOR11_CT", "6.5", "9")]
    f = tmp_path / "dodeca.params"
    f.write_text("".join(f"1\t1\t{n}\t{v}\t{ty}\n" for n, v, ty in rows))
    g = read_geometry(f)
    assert g["CA_ROTOR_COUNT"] == 12 and g["CA_ROTOR11_PY"] == 0.25
    assert g["CA_ROTOR11_KM"] == -0.05 and len(g) == len(rows)


def test_writer_refuses_geometry_outside_pxs_range(tmp_path) -> None:
    with pytest.raises(ParamsError, match="CA_ROTOR0_CT"):
        write_params(PX4Params.of(), tmp_path / "x.params",
                     geometry=[("CA_ROTOR0_CT", 250.0, "N")])


def test_geometry_refuses_an_airframe_the_layout_does_not_have() -> None:
    sc = load_scenarios(IRIS)[0]
    with pytest.raises(Exception, match="airframe"):
        allocator_geometry(replace(sc.vehicle, layout="+"), "px4-quad-x")


# ------------------------------------------------ PX4's sequential desaturation (airmode off)
def _allocate(torque, thrust, layout="x"):
    import numpy as np

    from quadlab._engine import ctrl_px4 as k
    from quadlab._engine.layout import N_Z
    from quadlab.controllers.px4 import PX4Controller

    v = _iris().replace(layout=layout)
    P = PX4Controller(v).pack()
    Z = np.zeros(N_Z)
    out = k.px4_allocate(tuple(float(t) for t in torque), float(thrust), P, Z)
    sat_pos = Z[k.PZ_SAT_POS:k.PZ_SAT_POS + 3].copy()
    sat_neg = Z[k.PZ_SAT_NEG:k.PZ_SAT_NEG + 3].copy()
    return np.array(out), sat_pos, sat_neg


def test_unsaturated_command_is_the_normalised_inverse() -> None:
    import numpy as np

    out, sp, sn = _allocate((0.1, -0.05, 0.05), 0.5)
    from quadlab.controllers.px4 import allocation_matrix

    mix = allocation_matrix(_iris())
    ref = mix[:, 0] * 0.1 + mix[:, 1] * -0.05 + mix[:, 2] * 0.05 - mix[:, 5] * 0.5
    np.testing.assert_allclose(out, ref, atol=1e-12)
    assert not sp.any() and not sn.any()


def test_roll_saturating_a_rotor_lowers_the_thrust_not_the_roll() -> None:
    """Thrust 0.9 with a roll torque 0.3 on a quad-x (rotors +-0.7071 roll): two outputs
    would be 0.9 + 0.212 > 1. PX4 lowers the thrust to 1 - 0.212 (never raises it) and keeps
    the roll; clipping alone would lose roll torque instead."""
    import numpy as np

    tau, thrust = 0.3, 0.9
    out, sp, sn = _allocate((tau, 0.0, 0.0), thrust)
    d = tau / math.sqrt(2)
    assert sorted(out) == pytest.approx([1 - 2 * d] * 2 + [1.0] * 2, abs=1e-12)
    assert (out.max() - out.min()) / 2 == pytest.approx(d, abs=1e-12)  # the roll kept
    assert np.mean(out) == pytest.approx(1 - d, abs=1e-12)  # the thrust lowered
    assert not sp.any() and not sn.any()  # nothing reduced: no axis saturated


def test_yaw_is_reduced_to_fit_then_the_thrust() -> None:
    """Thrust 0.7, yaw 0.5 (outputs +-1 on yaw): 1.2 and 0.2. The yaw is reduced until the
    high outputs reach 1.15 (PX4 lets yaw use 15 % above the top), yaw 0.45, then the thrust
    lowered to bring them to 1: outputs 1 and 0.1, thrust 0.55; yaw flagged saturated."""
    out, sp, sn = _allocate((0.0, 0.0, 0.5), 0.7)
    assert sorted(out) == pytest.approx([0.1, 0.1, 1.0, 1.0], abs=1e-12)
    assert sp[2] == 1.0 and not sn.any() and not sp[:2].any()
    # without roll or pitch and thrust 0.5, a yaw of 0.8 ends at 0.5 (the low outputs at 0)
    out, sp, _ = _allocate((0.0, 0.0, 0.8), 0.5)
    assert sorted(out) == pytest.approx([0.0, 0.0, 1.0, 1.0], abs=1e-12)
    assert sp[2] == 1.0


def test_roll_beyond_what_the_rotors_give_is_reduced_on_quad_plus() -> None:
    """Quad-+: roll acts on the right and left rotors only (+-0.7071, PX4's scale of the two
    non-zero entries). Thrust 0.5, roll 0.8: 1.066 and -0.066; the thrust cannot help both,
    so the roll is reduced to 0.5 / 0.7071 (outputs 1 and 0) and flagged saturated
    positive."""
    out, sp, sn = _allocate((0.8, 0.0, 0.0), 0.5, layout="+")
    assert sorted(out) == pytest.approx([0.0, 0.5, 0.5, 1.0], abs=1e-12)
    assert sp[0] == 1.0 and not sn[0]


def test_saturation_flags_are_the_sign_of_the_unallocated_torque() -> None:
    """PX4's flags: the set-point less the torque the clipped outputs give. By hand, the
    quad-x mix's torque columns are orthogonal (to each other and to the thrust column), so
    the normalised torque of outputs c is (col . c) / |col|^2: roll and pitch
    (+-0.7071 . c) / 2, yaw (+-1 . c) / 4. Pitch 0.6, yaw 0.2, thrust 0.7, no roll: a rotor
    clipped, roll exactly allocated (not flagged: quadlab flagged it both ways, every axis
    of a clipped rotor), pitch and yaw short of their set-points (flagged positive)."""
    import numpy as np

    torque = np.array([0.0, 0.6, 0.2])
    out, sp, sn = _allocate(tuple(torque), 0.7)
    assert out.min() == 0.0 and out.max() == 1.0  # clipped
    s = 1 / math.sqrt(2)
    cols = np.array([[s, s, -s, -s], [s, -s, -s, s], [-1, 1, -1, 1]])  # quadlab's rotor order
    allocated = cols @ out / (cols * cols).sum(axis=1)
    un = torque - allocated
    assert abs(un[0]) < 1e-9 and un[1] > 0.01 and un[2] > 0.01
    np.testing.assert_array_equal(sp, [0.0, 1.0, 1.0])
    np.testing.assert_array_equal(sn, [0.0, 0.0, 0.0])
    # unsaturated: nothing unallocated, nothing flagged; yaw reduced: flagged its way
    _, sp, sn = _allocate((0.1, -0.05, 0.05), 0.5)
    assert not sp.any() and not sn.any()
    _, sp, sn = _allocate((0.0, 0.0, -0.5), 0.7)
    assert sn[2] == 1.0 and not sp.any() and not sn[:2].any()
