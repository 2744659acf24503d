import math

import control
import numpy as np
import pytest

from quadlab import Vehicle, dynamics, linearize
from quadlab.frames import INPUT_NAMES, OUTPUT_NAMES, STATE_NAMES


def numerical_jacobians(v, frame, psi0, h=1e-6):
    x0 = np.zeros(12)
    x0[10] = psi0
    u0 = np.array([v.m * v.g, 0, 0, 0])
    A = np.zeros((12, 12))
    B = np.zeros((12, 4))
    for j in range(12):
        e = np.zeros(12)
        e[j] = h
        A[:, j] = (dynamics(x0 + e, u0, v, frame) - dynamics(x0 - e, u0, v, frame)) / (2 * h)
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        B[:, j] = (dynamics(x0, u0 + e, v, frame) - dynamics(x0, u0 - e, v, frame)) / (2 * h)
    return A, B


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("psi0", [0.0, 0.7, -2.0, math.pi / 2])
def test_analytic_jacobians_match_numerical(asym_vehicle, frame, psi0):
    lin = linearize(asym_vehicle, frame, psi0)
    A, B = numerical_jacobians(asym_vehicle, frame, psi0)
    np.testing.assert_allclose(lin.A, A, atol=1e-7)
    np.testing.assert_allclose(lin.B, B, atol=1e-7)


def test_operating_point_is_an_equilibrium(thesis_vehicle):
    for psi0 in (0.0, 1.0, -2.5):
        lin = linearize(thesis_vehicle, "ENU", psi0)
        np.testing.assert_allclose(dynamics(lin.x0, lin.u0, thesis_vehicle), 0, atol=1e-15)


def test_thesis_printed_signs_in_ned(thesis_vehicle):
    """Errata 8: the printed A and B are the z-down model: A(2,9)=-g, A(4,7)=+g, B(6,1)=-1/m."""
    v = thesis_vehicle.replace(g=9.8)
    ned = linearize(v, "NED")
    assert ned.A[1, 8] == pytest.approx(-9.8)
    assert ned.A[3, 6] == pytest.approx(9.8)
    assert ned.B[5, 0] == pytest.approx(-1 / 1.2)
    enu = linearize(v, "ENU")
    assert enu.A[1, 8] == pytest.approx(9.8)
    assert enu.A[3, 6] == pytest.approx(-9.8)
    assert enu.B[5, 0] == pytest.approx(1 / 1.2)
    # the rotational rows are the same in both frames (printed B(8,2), B(10,3), B(12,4))
    for lin in (ned, enu):
        assert lin.B[7, 1] == pytest.approx(0.31 / 9.8e-3)
        assert lin.B[9, 2] == pytest.approx(0.31 / 9.8e-3)
        assert lin.B[11, 3] == pytest.approx(1 / 16.3e-3)


def test_transfer_matrix_reproduces_eq_4_21(thesis_vehicle):
    lin = linearize(thesis_vehicle.replace(g=9.8), "NED")
    G = {(e.output, e.input): e for e in lin.transfer_entries()}
    assert set(G) == {("x", "U3"), ("y", "U2"), ("z", "U1"), ("phi", "U2"), ("theta", "U3"),
                      ("psi", "U4")}
    # hand values: g l / Iyy = 9.8 * 0.31 / 9.8e-3 = 310 exactly; 1/m; l/Ixx; 1/Izz
    assert G["x", "U3"].gain == pytest.approx(-310.0, rel=1e-12) and G["x", "U3"].order == 4
    assert G["y", "U2"].gain == pytest.approx(310.0, rel=1e-12)
    assert G["z", "U1"].gain == pytest.approx(-1 / 1.2) and G["z", "U1"].order == 2
    assert G["phi", "U2"].gain == pytest.approx(31.6326531, rel=1e-7)
    assert G["psi", "U4"].gain == pytest.approx(61.3496933, rel=1e-7)
    assert G["x", "U3"].symbolic == "-g*l/Iyy"
    rows = {(r["output"], r["input"]): r for r in lin.thesis_comparison()}
    assert "309.97" in rows["x", "U3"]["remark"]
    # with g = 9.81 the exact value is 310.3163
    g981 = linearize(thesis_vehicle, "NED")
    assert {(e.output, e.input): e.gain for e in g981.transfer_entries()}["y", "U2"] == (
        pytest.approx(310.3163265, rel=1e-9)
    )


def test_enu_flips_the_three_translational_signs(thesis_vehicle):
    enu = {(e.output, e.input): e.gain for e in linearize(thesis_vehicle, "ENU").transfer_entries()}
    ned = {(e.output, e.input): e.gain for e in linearize(thesis_vehicle, "NED").transfer_entries()}
    for key in enu:
        flip = key in {("x", "U3"), ("y", "U2"), ("z", "U1")}
        assert enu[key] == pytest.approx(-ned[key] if flip else ned[key])


def test_heading_couples_x_and_y(thesis_vehicle):
    lin = linearize(thesis_vehicle, "ENU", psi0=math.pi / 2)
    G = {(e.output, e.input): e for e in lin.transfer_entries()}
    # at psi = 90 deg, body x points along world y: pitch moves y, roll moves x
    assert ("x", "U3") not in G and ("y", "U3") in G and ("x", "U2") in G
    assert G["y", "U3"].gain == pytest.approx(thesis_vehicle.g * 0.31 / 9.8e-3)


def test_stability_structure(thesis_vehicle):
    for psi0 in (0.0, 0.9):
        lin = linearize(thesis_vehicle, "ENU", psi0)
        assert lin.nilpotency_index() == 4
        assert lin.jordan_block_sizes() == [4, 4, 2, 2]
        assert np.abs(lin.eigenvalues()).max() < 1e-3
        assert lin.controllability_rank() == 12
        assert lin.observability_rank() == 12
        assert "nilpotent" in lin.stability_statement()


def test_python_control_agrees_with_closed_form(asym_vehicle):
    lin = linearize(asym_vehicle, "NED", psi0=0.4)
    sys_ = lin.to_control()
    assert list(sys_.state_labels) == list(STATE_NAMES)
    assert list(sys_.input_labels) == list(INPUT_NAMES)
    assert list(sys_.output_labels) == list(OUTPUT_NAMES)
    for s in (0.5j, 2.0 + 1.0j, 7.0j):
        G_ss = control.evalfr(sys_, s)
        G_cf = np.zeros((6, 4), dtype=complex)
        for e in lin.transfer_entries():
            G_cf[OUTPUT_NAMES.index(e.output), INPUT_NAMES.index(e.input)] = e.gain / s**e.order
        np.testing.assert_allclose(G_ss, G_cf, rtol=1e-10)
    tf = control.ss2tf(sys_[0, 2])  # python-control's own conversion, x/U3
    mine = lin.transfer_function("x", "U3")
    for s in (0.5j, 3.0j):
        assert complex(tf(s)) == pytest.approx(complex(mine(s)), rel=1e-8)


def test_bad_linearize_input(thesis_vehicle):
    with pytest.raises(ValueError, match="frame"):
        linearize(thesis_vehicle, "XYZ")
    with pytest.raises(ValueError, match="psi0"):
        linearize(thesis_vehicle, "ENU", math.nan)


def test_to_dict_is_json_ready(thesis_vehicle):
    import json

    d = linearize(Vehicle.preset("crazyflie2")).to_dict()
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text)["controllability_rank"] == 12
