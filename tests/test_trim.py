"""Trim and linearisation anywhere, python-control interop, loop frequency responses."""

import math
import warnings

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from quadlab import Vehicle, linearize, load_scenarios, plant_nlsys, simulate, trim
from quadlab.cli import main
from quadlab.simulation.inputs import Disturbances
from quadlab.trim import TrimError, closed_loop_nlsys, flight_dynamics
from quadlab.tuning.frequency import scenario_loops

V = Vehicle.preset("benigno2015")


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("psi", [0.0, 0.7, -2.5])
def test_hover_trim_and_numerical_jacobians_match_the_analytic_ones(frame, psi):
    p = trim(V, frame, yaw=psi)
    assert p.residual == 0.0 or p.residual < 1e-14
    np.testing.assert_allclose(p.u, [V.m * V.g, 0, 0, 0], atol=1e-12)
    assert abs(p.x[6]) < 1e-15 and abs(p.x[8]) < 1e-15 and p.x[10] == psi
    num = linearize(V, frame, at=p)
    ana = linearize(V, frame, psi0=psi)
    np.testing.assert_allclose(num.A, ana.A, atol=1e-7)
    np.testing.assert_allclose(num.B, ana.B, atol=1e-7)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_forward_flight_with_linear_drag_closed_form(frame):
    c, v = 0.4, 6.0
    p = trim(V, frame, (v, 0.0, 0.0), environment=Disturbances(drag_linear=c))
    # the thrust tilts forward until it balances the drag: tan(tilt) = c v / (m g)
    assert p.tilt == pytest.approx(math.atan(c * v / (V.m * V.g)), rel=1e-10)
    assert p.u[0] == pytest.approx(math.hypot(V.m * V.g, c * v), rel=1e-12)
    lin = linearize(V, frame, at=p)
    for i in (1, 3, 5):  # d(v_dot)/dv = -c/m on each axis
        assert lin.A[i, i] == pytest.approx(-c / V.m, rel=1e-7)
    assert np.all(np.abs(flight_dynamics(p.x, p.u, V, frame, p.environment)
                         - p.xdot_expected) < 1e-12)


def test_climb_and_quadratic_drag_derivatives():
    c2, w = 0.2, (1.0, -0.5, 0.0)
    env = Disturbances(drag_quadratic=c2, wind_velocity=w)
    v = np.array([2.0, 1.0, 1.5])
    p = trim(V, "ENU", v, environment=env, yaw=0.4)
    vr = v - np.array(w)
    s = np.linalg.norm(vr)
    expected = -c2 * (s * np.eye(3) + np.outer(vr, vr) / s) / V.m
    lin = linearize(V, "ENU", at=p)
    np.testing.assert_allclose(lin.A[np.ix_([1, 3, 5], [1, 3, 5])], expected, rtol=1e-6)
    climb = trim(V, "ENU", (0.0, 0.0, 3.0), environment=Disturbances(drag_quadratic=c2))
    assert climb.u[0] == pytest.approx(V.m * V.g + c2 * 9.0, rel=1e-12)
    assert climb.tilt == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_steady_turn_holds_when_flown_open_loop(frame):
    """The trimmed inputs, held, keep the speed, the tilt and the turn rate."""
    env = Disturbances(drag_linear=0.2)
    r, v = 0.6, np.array([2.5, 0.0, 0.0])
    p = trim(V, frame, v, yaw_rate=r, environment=env)
    sol = solve_ivp(lambda t, x: flight_dynamics(x, p.u, V, frame, env), (0, 0.5), p.x,
                    rtol=1e-12, atol=1e-12)
    xe = sol.y[:, -1]
    assert np.linalg.norm(xe[[1, 3, 5]]) == pytest.approx(np.linalg.norm(v), abs=1e-6)
    assert xe[6] == pytest.approx(p.x[6], abs=1e-6) and xe[8] == pytest.approx(p.x[8], abs=1e-6)
    assert xe[10] == pytest.approx(r * 0.5, abs=1e-6) and xe[11] == pytest.approx(r, abs=1e-6)


def test_infeasible_and_bad_conditions():
    with pytest.raises(TrimError, match="tilt"):
        trim(V, "ENU", (60.0, 0.0, 0.0), environment=Disturbances(drag_linear=0.5))
    with pytest.raises(TrimError, match="beyond the rotors"):
        trim(V, "ENU", (0.0, 0.0, 15.0), environment=Disturbances(drag_quadratic=0.5))
    # within the total thrust but beyond one rotor: a turn's torques at a rotor's limit
    turn = trim(V, "ENU", (2.5, 0.0, 0.0), yaw_rate=0.6)
    assert np.ptp(turn.rotor_speeds) > 0  # the turn's torques spread the rotor speeds
    light = V.replace(w_max=math.sqrt(turn.u[0] / (4 * V.b) * (1 + 1e-5)))
    with pytest.raises(TrimError, match="rotor .* outside"):
        trim(light, "ENU", (2.5, 0.0, 0.0), yaw_rate=0.6)
    with pytest.raises(TrimError, match="velocity"):
        trim(V, "ENU", (float("nan"), 0.0, 0.0))
    with pytest.raises(TrimError, match="steady"):
        trim(V, "ENU", environment=Disturbances(turbulence_std=1.0))
    with pytest.raises(ValueError, match="trim point"):
        linearize(V, "ENU", rotors=True)


def test_rotor_and_motor_states():
    lagged = V.replace(motor_tau=0.03)
    p = trim(lagged, "ENU", (1.0, 0.0, 0.5), environment=Disturbances(drag_linear=0.1))
    lin = linearize(lagged, "ENU", at=p, rotors=True)
    assert lin.A.shape == (16, 16) and lin.B.shape == (16, 4)
    assert lin.state_names[-4:] == ("w1", "w2", "w3", "w4")
    np.testing.assert_allclose(np.diag(lin.A)[12:], -1 / 0.03, rtol=1e-7)
    np.testing.assert_allclose(lin.B[12:], np.eye(4) / 0.03, rtol=1e-7)
    # thrust per rotor speed: dU1/dw_k = 2 b w_k, so d(v_dot)/dw_k through the lag
    assert lin.controllability_rank() == 16
    ideal = linearize(V, "ENU", at=trim(V, "ENU"), rotors=True)
    assert ideal.A.shape == (12, 12)
    assert ideal.B[5, 0] == pytest.approx(2 * V.b * ideal.u0[0] / V.m, rel=1e-6)


def test_python_control_plant_linearises_like_quadlab():
    sys = plant_nlsys(V, "NED")
    p = trim(V, "NED", yaw=0.3)
    ss = control.linearize(sys, p.x, p.u, eps=1e-8)  # its forward differences: O(eps) error
    lin = linearize(V, "NED", psi0=0.3)
    np.testing.assert_allclose(ss.A, lin.A, atol=1e-6)
    np.testing.assert_allclose(ss.B, lin.B, atol=1e-6)
    assert list(sys.state_labels)[:2] == ["x", "xd"] and list(sys.input_labels) == [
        "U1", "U2", "U3", "U4"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        xe, ue = control.find_eqpt(sys, np.zeros(12), [V.m * V.g, 0, 0, 0])
    np.testing.assert_allclose(ue, [V.m * V.g, 0, 0, 0], atol=1e-9)


class _Held:
    def __init__(self, u):
        self.u = np.asarray(u, dtype=float)

    def reset(self):
        pass

    def step(self, t, x, reference):
        return self.u.copy()


def test_python_control_response_equals_quadlab_simulation():
    u = np.array([V.m * V.g * 1.02, 0.002, -0.001, 0.0005])
    sys = plant_nlsys(V, "ENU")
    T = np.linspace(0.0, 1.0, 11)
    resp = control.input_output_response(sys, T, np.tile(u, (T.size, 1)).T, np.zeros(12),
                                         solve_ivp_kwargs={"rtol": 1e-10, "atol": 1e-12,
                                                           "method": "DOP853"})
    from quadlab.simulation.inputs import SimConfig
    from quadlab.simulation.single import simulate_loop

    ours = simulate_loop(V, _Held(u), config=SimConfig(duration=1.0, model="euler-lagrange"))
    np.testing.assert_allclose(resp.states[:, -1], ours.x[-1], atol=1e-7)


def test_closed_loop_system_flies_like_the_simulator():
    sc = [s for s in load_scenarios("thesis") if s.name == "roll-step"][0]
    sc = sc.__class__(**{**sc.__dict__, "config": sc.config.__class__(
        **{**sc.config.__dict__, "duration": 1.0, "model": "euler-lagrange"})})
    cl = closed_loop_nlsys(sc)
    h = 0.01
    T = np.arange(101) * h
    refs = np.array([sc.references.at(t) for t in T]).T
    x0 = np.zeros(cl.nstates)
    resp = control.input_output_response(cl, T, refs, x0)
    ours = simulate(sc)
    np.testing.assert_allclose(resp.outputs[:12, :], ours.x[::sc.config.n_sub].T, atol=1e-9)


def test_loop_frequency_table_and_cli(tmp_path, capsys):
    rows = scenario_loops(load_scenarios("thesis")[0])
    assert [r["loop"] for r in rows] == ["z", "roll", "pitch", "yaw"]
    for r in rows:
        assert r["stable"] and r["peak_sensitivity"] >= 1.0
        assert r["peak_complementary_sensitivity"] > 0.9  # integrators: |T| -> 1 at low w
    assert main(["analyze", "thesis", "--loops", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "Ms" in out and "DM s" in out and "roll" in out
    assert (tmp_path / "loops-frequency.png").stat().st_size > 20_000
    assert main(["analyze", "--velocity", "4,0,0", "--drag-linear", "0.3"]) == 0
    out = capsys.readouterr().out
    assert "trim point" in out and "Controllability rank: 12 of 12" in out
    assert main(["analyze", "--velocity", "60,0,0", "--drag-linear", "0.5"]) == 2
    assert "tilt" in capsys.readouterr().err
    assert main(["analyze", "--rotors"]) == 2
    assert main(["analyze", "--velocity", "1,2"]) == 2
    assert main(["analyze", "thesis"]) == 2 and "--loops" in capsys.readouterr().err


def test_documented_commands_run(tmp_path, monkeypatch, capsys):
    import re
    import shlex
    from pathlib import Path

    doc = Path(__file__).resolve().parents[1] / "docs" / "analysis.md"
    text = doc.read_text(encoding="utf-8")
    block = re.search(r"```bash\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    for line in block.splitlines():
        if line.startswith("quadlab "):
            assert main(shlex.split(line)[1:]) == 0, line
    assert (tmp_path / "loops" / "loops-frequency.png").exists()
    capsys.readouterr()
    # the table of the page is what --loops prints
    assert main(["analyze", "--loops", "thesis"]) == 0  # the flag may come first too
    for row in capsys.readouterr().out.splitlines()[2:]:
        cells = row.split()
        if cells[0] in ("z", "yaw"):
            assert f"| {cells[0]} | {' | '.join(cells[1:7])} |" in text, row


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_turn_in_wind_holds_on_the_simulators_plant(frame):
    """With wind, a steady turn turns the air-relative velocity: held on the simulator's own
    plant (drag and wind of the disturbance model) the air speed, the climb rate and the tilt
    stay constant."""
    from quadlab.simulation.inputs import SimConfig
    from quadlab.simulation.single import simulate_loop

    env = Disturbances(wind_velocity=(1.0, 0.5, 0.2), drag_linear=0.3, drag_quadratic=0.05)
    p = trim(V, frame, (4.0, -1.0, 0.5), yaw=0.7, yaw_rate=0.4, environment=env)

    class Hold:
        def reset(self):
            pass

        def step(self, t, x, ref):
            return p.u.copy()

    res = simulate_loop(V, Hold(), frame=frame, x0=p.x, disturbances=env,
                        config=SimConfig(duration=2.0, model="euler-lagrange"))
    air = res.x[:, [1, 3, 5]] - np.array(env.wind_velocity)
    speed = np.linalg.norm(air, axis=1)
    assert np.ptp(speed) < 1e-6 and np.ptp(res.x[:, 5]) < 1e-6
    assert np.ptp(res.x[:, 6]) < 1e-6 and np.ptp(res.x[:, 8]) < 1e-6


def test_jacobian_zeroing_is_per_row():
    """A fast turn makes some rows of A large; the kinematic rows keep their exact 1s."""
    p = trim(V, "ENU", (0.0, 0.0, 0.0), yaw_rate=40.0)
    lin = linearize(V, "ENU", at=p)
    for i in (0, 2, 4, 6, 8, 10):
        assert lin.A[i, i + 1] == pytest.approx(1.0, abs=1e-9)
        assert lin.A[i, i + 1] != 0.0
    with pytest.raises(TrimError, match="yaw_rate"):
        trim(V, "ENU", yaw_rate=1e6)
    with pytest.raises(TrimError, match="thrust"):
        trim(V, "ENU", (1e4, 0.0, 0.0), environment=Disturbances(drag_quadratic=0.1))
    with pytest.raises(TrimError, match="velocity: every value must be within"):
        trim(V, "ENU", (1e300, 0.0, 0.0), environment=Disturbances(drag_quadratic=0.1))
