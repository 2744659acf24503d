"""PX4's cascade (quadlab.controllers.px4): the rate loop against the closed form of PX4's
rate PID on the rigid body, the allocation against PX4's normalised inverse worked by hand,
PX4's defaults flying a position step on an iris-like vehicle, the parameters' ranges and
the .params file.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadlab import Vehicle
from quadlab.config.px4params import read_params, write_params
from quadlab.controllers.px4 import (
    PX4_PARAMS,
    ParamsError,
    PX4Controller,
    PX4Params,
    allocation_matrix,
)
from quadlab.errors import InputError

IRIS = dict(m=1.5, l=0.25, Ixx=0.029125, Iyy=0.029125, Izz=0.055225, b=5.84e-6, d=3.504e-7,
            w_max=1100.0)


def iris(layout: str = "x") -> Vehicle:
    return Vehicle(**IRIS, layout=layout)


@pytest.mark.parametrize("kp,k", [(0.15, 1.0), (0.3, 0.5), (0.1, 2.0)])
def test_rate_step_is_the_closed_form_of_the_rate_pid(kp: float, k: float) -> None:
    """P-only rate loop on Ixx wdot = tau_x: with the torque held over each period h,
    w_{n+1} = w_n + h S K P (r - w_n) / Ixx, so w_n = r (1 - (1 - a)^n), a = h S K P / Ixx;
    S, the roll torque of a unit normalised roll command, is by hand for the x layout:
    each rotor's thrust moves by 0.7071 T_max, at 0.25 / sqrt(2) m from the roll axis, four
    rotors: S = 4 * 0.7071 * T_max * l / sqrt(2) = 2 T_max l.
    """
    v = iris("x")
    h = 0.002
    params = {"MC_ROLLRATE_P": kp, "MC_ROLLRATE_K": k, "MC_ROLLRATE_I": 0.0,
              "MC_ROLLRATE_D": 0.0}
    c = PX4Controller(v, params=params, mode="rates", h=h)
    r = 0.5
    S = 2 * v.b * v.w_max**2 * v.l
    a = h * S * k * kp / v.Ixx
    w = 0.0
    got, want = [], []
    for n in range(200):
        x = np.zeros(12)
        x[7] = w  # roll rate (level: the Euler rate is the body rate)
        U = c.step(n * h, x, [0, 0, 0, r, 0, 0], omega=[w, 0.0, 0.0])
        got.append(w)
        want.append(r * (1 - (1 - a) ** n))
        w += h * v.l * U[1] / v.Ixx
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    # and the continuous time constant Ixx / (S K P) within the discretisation
    tau = v.Ixx / (S * k * kp)
    n63 = next(i for i, g in enumerate(got) if g >= r * (1 - math.exp(-1)))
    assert abs(n63 * h - tau) < 2 * h + 0.05 * tau


def test_allocation_quad_x_and_plus_are_pxs_normalised_inverse() -> None:
    """By hand, PX4's scale of roll and pitch ``sqrt(|c|^2 / (n_c / 2))`` with ``n_c`` the
    column's non-zero entries: quad-x's pseudo-inverse has roll entries +-a, a =
    sqrt(2) / (4 CT l), on all four rotors: scale sqrt(4 a^2 / 2) = sqrt(2) a, entries
    +-1/sqrt(2); quad-+'s +-b, b = 1 / (2 CT l), on two: scale sqrt(2 b^2 / 1), entries
    +-1/sqrt(2) too (not +-1: dividing by n / 2 = 2 for every rotor would give that);
    yaw +-1 (the largest entry), thrust -1 (the mean norm), quadlab's numbering."""
    v = iris("+")
    ct = v.b * v.w_max**2
    b = 1 / (2 * ct * v.l)
    s = b / math.sqrt(2 * b**2 / (2 / 2))
    a = math.sqrt(2) / (4 * ct * v.l)
    assert a / math.sqrt(4 * a**2 / (4 / 2)) == pytest.approx(s, rel=1e-15)
    # x: rotors at 45, 135, 225, 315 deg (FLU); FRD y flips; spins CW, CCW, CW, CCW
    want_x = np.array([[s, s, -1, -1], [s, -s, 1, -1], [-s, -s, -1, -1], [-s, s, 1, -1]])
    want_p = np.array([[0, s, -1, -1], [s, 0, 1, -1], [0, -s, -1, -1], [-s, 0, 1, -1]])
    for layout, want in (("x", want_x), ("+", want_p)):
        mix = allocation_matrix(iris(layout))
        np.testing.assert_allclose(mix[:, [0, 1, 2, 5]], want, atol=1e-12)
        np.testing.assert_array_equal(mix[:, 3:5], 0.0)


def test_pxs_defaults_fly_an_iris_position_step() -> None:
    from quadlab.config.scenarios import load_scenarios
    from quadlab.simulation import simulate

    (sc,) = load_scenarios("examples/iris_px4.toml")
    assert isinstance(sc.make_controller(), PX4Controller)
    res = simulate(sc)
    assert res.status.value == "completed"
    m = res.metrics()
    assert abs(res.x[-1, 0] - 1.0) < 0.02 and abs(res.x[-1, 4] - 2.0) < 0.02
    assert m["x"].overshoot_pct < 20.0
    assert m["z"].overshoot_pct < 10.0


def test_parameter_outside_range_refused(tmp_path) -> None:
    f = tmp_path / "bad.params"
    f.write_text("# comment\n1\t1\tMC_ROLLRATE_P\t0.9\t9\n")
    with pytest.raises(ParamsError) as e:
        read_params(f)
    msg = str(e.value)
    assert "MC_ROLLRATE_P" in msg and "0.01" in msg and "0.5" in msg and str(f) in msg
    assert isinstance(e.value, InputError)
    with pytest.raises(ParamsError, match="MPC_TILTMAX_AIR"):
        PX4Params.of({"MPC_TILTMAX_AIR": 10.0})
    with pytest.raises(ParamsError, match="unknown"):
        PX4Params.of({"MC_ROLLRATE_Q": 1.0})


def test_params_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(31)
    vals = {}
    for name, p in PX4_PARAMS.items():
        lo = p.min if p.min is not None else 0.0
        hi = p.max if p.max is not None else lo + 10.0
        vals[name] = float(rng.uniform(lo, hi))
    params = PX4Params.of(vals)
    f = tmp_path / "x.params"
    write_params(params, f)
    back = read_params(f)
    for name in PX4_PARAMS:
        assert back[name] == pytest.approx(vals[name], rel=1e-8)
    # other vehicles' parameters in the file are ignored; defaults fill what is missing
    f.write_text("1\t1\tSYS_AUTOSTART\t4001\t6\n1\t1\tMPC_XY_P\t1.2\t9\n")
    got = read_params(f)
    assert got["MPC_XY_P"] == 1.2 and got["MC_ROLL_P"] == PX4_PARAMS["MC_ROLL_P"].default


def test_batch_equals_single_runs() -> None:
    import quadlab

    v = iris("x")
    cfg = quadlab.SimConfig(duration=3.0, control_hz=250.0)
    refs = [quadlab.ReferenceSchedule(steps={"x": [(0.5, dx)], "z": [(0.0, 0.0)]})
            for dx in (0.5, 1.0)]
    members = [quadlab.BatchMember(v, PX4Controller(v, params={"MPC_XY_P": p}), r)
               for p, r in zip((0.95, 1.5), refs)]
    batch = quadlab.simulate_batch(members, config=cfg)
    for i, (p, r) in enumerate(zip((0.95, 1.5), refs)):
        one = quadlab.simulate_loop(v, PX4Controller(v, params={"MPC_XY_P": p}), r, config=cfg)
        np.testing.assert_allclose(batch.final_state[i], one.x[-1], atol=1e-9)
    assert batch.final_state[1, 0] > 0.5  # the second member moved further
