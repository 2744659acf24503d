"""The bumpless start: every PID of the cascade, pid-nn and the exported C start at their
equilibrium at the first measurement, so that a vehicle that starts at its reference stays
there; ``bumpless = false`` keeps the thesis's zero start."""

import dataclasses
import shutil

import numpy as np
import pytest
from conftest import PythonPath

from quadlab import ReferenceSchedule, SimConfig, Vehicle, load_scenarios, simulate
from quadlab._engine import layout
from quadlab._engine.control import control_step
from quadlab.config.gains import load_gains_file
from quadlab.controllers import CascadePID, thesis_gains
from quadlab.controllers.cascade import LOOPS, cascade_start, cascade_step
from quadlab.controllers.pid import PIDGains, PIDState, pid_start, pid_step
from quadlab.controllers.pidnn import PIDNN
from quadlab.errors import GainsError
from quadlab.mixer import Mixer
from quadlab.simulation.single import simulate_loop

V = Vehicle.preset("benigno2015")
#: the z gains of the issue (a default tune before the robust defaults): b, c and a slow
#: filter, which kick hardest from a zero start away from the origin
Z_TUNED = PIDGains(kp=13.95, ki=12.24, kd=5.20, n=10.7, b=0.69, c=0.23)
CFG = SimConfig(duration=4.0, actuators="rotors")


@pytest.mark.parametrize("n", [None, 10.0, 100.0])
@pytest.mark.parametrize("method", ["forward-euler", "backward-euler", "tustin"])
def test_pid_start_commands_zero_at_its_reference(n, method):
    rng = np.random.default_rng(4)
    for _ in range(50):
        kp, ki, kd = rng.normal(0.0, 5.0, 3)
        b, c = rng.uniform(0.0, 1.0, 2)
        g = PIDGains(kp=kp, ki=ki, kd=kd, n=n, b=b, c=c, integrator=method,
                     filter_method=method if n is None or n * 0.01 < 2 else "tustin")
        y = float(rng.normal(0.0, 3.0))
        u, _, state = pid_step(g, pid_start(g, y), y, y)
        assert u == 0.0
        assert pid_step(g, state, y, y)[0] == pytest.approx(0.0, abs=1e-12)  # and stays
        if y != 0.0 and (b != 1.0 or c != 1.0):
            assert pid_step(g, PIDState(), y, y)[0] != 0.0  # the zero start kicks


def test_kernel_starts_like_cascade_start():
    """The kernel's own start at its first sample commands the trim, and equals the pure
    cascade_start then cascade_step (which hand the kernel a started state)."""
    g = thesis_gains("ENU").replace(loops=LOOPS, z=Z_TUNED)
    g = g.replace(x=dataclasses.replace(g.x, b=0.5, c=0.3))
    P = layout.pack_cascade(g, V.m, V.g, "ENU")
    Z, u, att = np.zeros(layout.N_Z), np.zeros(4), np.zeros(2)
    x = np.random.default_rng(1).normal(0.0, 0.5, 12)
    x[[6, 8]] = 0.0  # level: the position loop's attitude set-points (zero at its reference)
    ref = np.zeros(layout.N_REF)
    ref[:6] = x[[0, 2, 4, 6, 8, 10]]
    control_step(0.0, 0.01, x, np.zeros(3), ref, P, Z, u, att)
    np.testing.assert_array_equal(u, [V.m * V.g, 0.0, 0.0, 0.0])  # at the reference: trim
    assert Z[layout.CASZ_STARTED] == 1.0
    u_r, _, state = cascade_step(g, cascade_start(g, x), x, ref, V.m, V.g, "ENU")
    np.testing.assert_array_equal(u_r, u)
    np.testing.assert_array_equal(np.ravel(state), Z[:layout.CASZ_STARTED])
    off = layout.pack_cascade(g.replace(bumpless=False), V.m, V.g, "ENU")
    Z[:] = 0.0
    control_step(0.0, 0.01, x, np.zeros(3), ref, off, Z, u, att)
    assert abs(u[0] - V.m * V.g) > 1.0 and Z[layout.CASZ_STARTED] == 0.0  # the zero start


def _hover_start(gains, at, controller=None):
    """Start at rest at ``at`` = (x, y, z) with the references there; returns the result."""
    x0 = np.zeros(12)
    x0[[0, 2, 4]] = at
    refs = ReferenceSchedule(initial=(at[0], at[1], at[2], 0.0, 0.0, 0.0))
    return simulate_loop(V, controller if controller is not None else gains, refs, config=CFG,
                         x0=x0)


def _first_command_in_range(res):
    _, saturated = Mixer(V).rotor_speeds(res.u_cmd[0])
    return not saturated.any()


@pytest.mark.parametrize("at", [(0.0, 0.0, 1.0), (1.0, 0.0, 1.0), (1.0, -1.0, 5.0)])
def test_a_vehicle_that_starts_at_its_reference_stays_there(at):
    g = thesis_gains("ENU").replace(loops=LOOPS, z=Z_TUNED)
    res = _hover_start(g, at)
    assert res.ok
    dev = np.max(np.linalg.norm(res.x[:, [0, 2, 4]] - np.array(at), axis=1))
    assert dev <= 0.02
    assert _first_command_in_range(res)
    # the Python controller path starts the same way
    py = _hover_start(g, at, CascadePID(g, V))
    np.testing.assert_array_equal(py.x, res.x)
    # the thesis's zero start kicks: the test can fail
    zero = _hover_start(g.replace(bumpless=False), at)
    assert not zero.ok or np.max(np.abs(zero.x[:, [0, 2, 4]] - np.array(at))) > 0.1
    assert not _first_command_in_range(zero)


def test_pidnn_starts_bumpless_on_both_paths():
    at = (1.0, 0.0, 1.0)
    g = thesis_gains("ENU").replace(loops=LOOPS, z=Z_TUNED)
    ctrl = PIDNN(V, "ENU", base=g)

    a = _hover_start(g, at, PIDNN(V, "ENU", base=g))
    b = _hover_start(g, at, PythonPath(ctrl))  # pid-nn's Python step
    for res in (a, b):
        assert res.ok and _first_command_in_range(res)
        assert np.max(np.linalg.norm(res.x[:, [0, 2, 4]] - np.array(at), axis=1)) <= 0.02
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-10)
    zero = _hover_start(g, at, PIDNN(V, "ENU", base=g.replace(bumpless=False)))
    assert not _first_command_in_range(zero)


def _scenario(tmp_path, bumpless=None, at=(1.0, 0.5, 2.0)):
    text = f"""
vehicle = "benigno2015"
duration = 3.0
actuators = {{ model = "rotors" }}
[controller]
loops = ["x", "y", "z", "roll", "pitch", "yaw"]
{"" if bumpless is None else f"bumpless = {str(bumpless).lower()}"}
gains.z = {{ kp = 13.95, ki = 12.24, kd = 5.2, n = 10.7, b = 0.69, c = 0.23 }}
[initial]
position = [{at[0]}, {at[1]}, {at[2]}]
[references]
psi = [[1.0, 0.3]]
"""
    path = tmp_path / "start.toml"
    path.write_text(text, encoding="utf-8")
    return load_scenarios(path)[0]


def test_scenario_bumpless_is_the_default_and_false_keeps_the_zero_start(tmp_path):
    on, off = _scenario(tmp_path), _scenario(tmp_path, bumpless=False)
    assert on.controller.bumpless and not off.controller.bumpless
    a, b = simulate(on), simulate(off)
    assert abs(a.x[:, 4] - 2.0).max() <= 0.02
    assert abs(b.x[:, 4] - 2.0).max() > 0.1


def test_gains_file_may_set_bumpless(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text("[controller]\nbumpless = true\n[controller.gains.z]\nkp = 3.0\n")
    over = load_gains_file(path)
    assert over["controller"]["bumpless"] is True
    sc = load_scenarios("thesis", over)[0]
    assert sc.controller.bumpless and sc.controller.z.kp == 3.0
    path.write_text("[controller]\nbumpless = 1\n")
    with pytest.raises(GainsError, match="bumpless"):
        load_gains_file(path)


def test_thesis_reproduction_keeps_the_zero_start():
    """The thesis scenarios start every PID from zero (bumpless = false), as the Simulink
    model does; each starts at rest at the origin, where the bumpless start is the same, bit
    for bit."""
    thesis = load_scenarios("thesis")
    bumpless = load_scenarios("thesis", {"controller": {"bumpless": True}})
    for a, b in zip(thesis, bumpless):
        assert not a.controller.bumpless and b.controller.bumpless
        np.testing.assert_array_equal(simulate(a).x, simulate(b).x)


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="no system C compiler")
@pytest.mark.parametrize("bumpless", [True, False])
def test_exported_c_starts_like_the_engine(tmp_path, bumpless):
    from quadlab.deploy.export_c import CController, export_c

    sc = _scenario(tmp_path, bumpless=bumpless)
    export_c(sc, tmp_path / "c")
    c = CController(tmp_path / "c")
    a = simulate_loop(sc.vehicle, c, sc.references, frame=sc.frame, config=sc.config, x0=sc.x0)
    own = simulate(sc)
    np.testing.assert_array_equal(a.u_cmd, own.u_cmd)  # bit for bit, the start included
    np.testing.assert_array_equal(a.x, own.x)
    assert (abs(own.x[:, 4] - 2.0).max() <= 0.02) == bumpless
    c.reset()  # init: the next step starts again
    u0 = c.step(0.0, sc.x0, [1.0, 0.5, 2.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(u0, own.u_cmd[0])
