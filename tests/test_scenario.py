import math
from pathlib import Path

import numpy as np
import pytest

from quadlab.config.gains import load_gains_file
from quadlab.config.scenarios import load_scenarios
from quadlab.errors import ScenarioError
from quadlab.simulation.single import simulate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_thesis_scenario():
    scs = load_scenarios("thesis")
    assert [s.name for s in scs] == ["z-step", "roll-step", "pitch-step", "yaw-step", "position"]
    for s in scs:
        assert s.frame == "ENU" and s.vehicle.name == "benigno2015"
        assert (s.controller.z.kp, s.controller.z.ki, s.controller.z.kd) == (20.0, 0.75, 8.0)
        assert (s.controller.roll.kp, s.controller.roll.ki, s.controller.roll.kd) == (8, 0.75, 0.6)
        assert (s.controller.yaw.kp, s.controller.yaw.ki, s.controller.yaw.kd) == (6, 0.75, 1.0)
        assert s.controller.z.n == 100.0 and s.controller.z.c == 1.0 and s.controller.h == 0.01
        assert s.config.duration == 10.0 and s.config.actuators == "ideal"
        assert any("errata 12" in n for n in s.notes)
    assert scs[4].controller.loops == ("x", "y", "z", "roll", "pitch", "yaw")
    assert scs[0].references.at(0.0)[2] == 1.0
    assert scs[1].references.at(0.0)[3] == 0.1


def test_ned_example_gets_ned_z_gains():
    s = load_scenarios(EXAMPLES / "thesis_ned.toml")[0]
    assert s.frame == "NED"
    assert (s.controller.z.kp, s.controller.z.ki, s.controller.z.kd) == (-20.0, -0.75, -8.0)
    r = simulate(s)
    assert r.ok and r.x[-1, 4] == pytest.approx(-1.0, abs=1e-3)


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_examples_load_and_run(path):
    for s in load_scenarios(path):
        r = simulate(s)
        assert r.ok, r.message


def test_gains_override_and_unstable_warning(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[controller.gains.z]\nkp = -20.0\nki = 0.75\nkd = -8.0\n"
                 "[references]\nz = [[0.0, 1.0]]\n")
    (s,) = load_scenarios(f)
    assert s.controller.z.kp == -20.0
    assert any(n.startswith("WARNING: the z gains") for n in s.notes)
    assert not any("errata 12" in n for n in s.notes)  # the user chose z gains


def test_vehicle_forms(tmp_path):
    vf = tmp_path / "veh.toml"
    vf.write_text("m = 1.0\nl = 0.2\nIxx = 0.01\nIyy = 0.01\nIzz = 0.018\nb = 1e-5\n")
    f = tmp_path / "s.toml"
    f.write_text('vehicle = { file = "veh.toml" }\n')
    assert load_scenarios(f)[0].vehicle.m == 1.0
    f.write_text('vehicle = { preset = "benigno2015", m = "1.5 kg" }\n')
    assert load_scenarios(f)[0].vehicle.m == 1.5
    f.write_text("vehicle = { m = 2.0, l = 0.3, Ixx = 0.02, Iyy = 0.02, Izz = 0.03 }\n")
    assert load_scenarios(f)[0].vehicle.l == 0.3


def test_waypoints():
    (s,) = load_scenarios(EXAMPLES / "waypoints.toml")
    ref = s.references.at(13.0)
    np.testing.assert_allclose(ref[[0, 1, 2, 5]], [2.0, 2.0, 2.0, 1.5708])
    assert s.config.actuators == "rotors" and s.config.motor_tau == 0.02


def test_gains_file(tmp_path):
    g = tmp_path / "g.toml"
    g.write_text("[controller.gains.roll]\nkp = 5.0\nki = 0.5\nkd = 0.4\n")
    (s,) = load_scenarios("thesis", load_gains_file(g))[:1]
    assert s.controller.roll.kp == 5.0
    g.write_text("[controller.gains.rol]\nkp = 5.0\n")
    with pytest.raises(ScenarioError, match="unknown loop"):
        load_gains_file(g)


BAD = [
    ("colour = 'red'\n", ["field 'colour'", "unknown key", "allowed keys here"]),
    ("[simulation]\nphysics_rate = 10\n", ["simulation.physics_rate", "physics_hz"]),
    ("[controller.gains.z]\nkpp = 1\n", ["controller.gains.z.kpp", "kp"]),
    ("[controller.gains.thrust]\nkp = 1\n", ["controller.gains", "thrust"]),
    ("frame = 'NWU'\n", ["field 'frame'", "ENU", "NED"]),
    ("duration = -1\n", ["field 'duration'", "greater than 0"]),
    ("duration = 1.005\n", ["whole number of control periods"]),
    ("[simulation]\ncontrol_hz = 300\n", ["whole multiple"]),
    ("[simulation]\nintegrator = 'rk45'\n", ["simulation.integrator", "rk4"]),
    ("[actuators]\nmotor_tau = 0.1\n", ["needs actuators = 'rotors'"]),
    ("vehicle = 'nope'\n", ["field 'vehicle'", "benigno2015"]),
    ("vehicle = { m = -1, l = 0.2, Ixx = 0.01, Iyy = 0.01, Izz = 0.015 }\n", ["'m'", "> 0"]),
    ("vehicle = { file = 'missing.toml' }\n", ["not found"]),
    ("[controller]\nloops = ['x', 'z']\n", ["'x' and 'y'"]),
    ("[controller]\nloops = ['x', 'y', 'z']\n", ["needs the 'roll' and 'pitch'"]),
    ("[controller.pid]\nintegrator = 'magic'\n", ["controller.pid.integrator"]),
    ("[references]\nz = [[1.0, 1.0], [0.5, 2.0]]\n", ["references.z", "increase"]),
    ("[references]\nz = [[0.0, nan]]\n", ["references.z", "finite"]),
    ("[references]\nz = [[0.0, 1.0]]\nwaypoints = [[0, 1, 1, 1, 0]]\n", ["not both"]),
    ("[simulation]\nmodel = 'newton-euler'\n[initial]\nattitude = [0.0, 1.5707963267948966, "
     "0.0]\n", ["gimbal"]),  # the Euler-angle plant; the quaternion plant (default) has none
    ("[[experiment]]\nname = 'a'\n[[experiment]]\nname = 'a'\n", ["duplicate"]),
    ("duration = = 3\n", ["not valid TOML"]),
    ("[simulation]\ncontrol_hz = 50\n", ["controller", "unstable with forward Euler"]),
]


@pytest.mark.parametrize("text, expected", BAD, ids=[b[1][0] for b in BAD])
def test_bad_scenarios_have_clear_messages(tmp_path, text, expected):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenarios(f)
    msg = str(info.value)
    assert str(f) in msg
    for part in expected:
        assert part in msg, msg


def test_missing_and_unknown_sources():
    with pytest.raises(ScenarioError, match="not found"):
        load_scenarios("/no/such/file.toml")
    with pytest.raises(ScenarioError, match="thesis"):
        load_scenarios("nonexistent-builtin")


def test_experiment_names_in_messages(tmp_path):
    f = tmp_path / "multi.toml"
    f.write_text("[[experiment]]\nname = 'good'\n[[experiment]]\nname = 'bad'\nduration = 0\n")
    with pytest.raises(ScenarioError, match="experiment 'bad'"):
        load_scenarios(f)


def test_same_scenario_same_numbers():
    a = simulate(load_scenarios("thesis")[4])
    b = simulate(load_scenarios("thesis")[4])
    np.testing.assert_array_equal(a.x, b.x)
    assert not math.isnan(a.metrics()["x"].settling_time_2pct)


@pytest.mark.parametrize("kind", ["lqr", "lqg", "se3", "fl", "backstepping", "smc", "mpc"])
def test_scenarios_choose_any_builtin_controller(tmp_path, kind):
    f = tmp_path / "c.toml"
    f.write_text(f'duration = 5.0\n[controller]\ntype = "{kind}"\n[references]\n'
                 'z = [[0.0, 0.5]]\n')
    (s,) = load_scenarios(f)
    assert s.controller_type == kind
    r = simulate(s)
    assert r.ok and abs(r.x[-1, 4] - 0.5) < 0.01
    assert not any("errata 12" in n for n in s.notes)  # the z-sign note is about the PID


def test_controller_options_are_checked(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('[controller]\ntype = "smc"\noptions = { lam = [8, 8, 8, 2], kk = 1 }\n')
    with pytest.raises(ScenarioError, match="controller.options.*'kk'.*options: .*lam"):
        load_scenarios(f)
    f.write_text('[controller]\ntype = "lqr"\noptions = { R = [[1, 0], [0, 1]] }\n')
    with pytest.raises(ScenarioError, match="R must be 4x4"):
        load_scenarios(f)
    f.write_text('[controller]\ntype = "pid"\noptions = { x = 1 }\n')
    with pytest.raises(ScenarioError, match="pid controller takes"):
        load_scenarios(f)
    f.write_text('[controller]\ntype = "pd"\n')
    with pytest.raises(ScenarioError, match="controller.type"):
        load_scenarios(f)


def test_studies_run_compiled_controllers_and_pid_tuning_needs_the_pid(tmp_path):
    from quadlab.errors import StudyError
    from quadlab.studies.run import run_study
    from quadlab.studies.schema import load_study
    from quadlab.tuning import tune

    sc = tmp_path / "c.toml"
    sc.write_text('duration = 1.0\n[controller]\ntype = "lqr"\n[references]\nz = [[0.0, 0.5]]\n')
    st = tmp_path / "s.toml"
    st.write_text(f'[study]\nscenario = "{sc.name}"\n[sweep]\nm = [1.1, 1.3]\n')
    res = run_study(load_study(st), "sweep")  # LQR runs compiled in the batch
    assert res.status == ["completed", "completed"]
    st.write_text(f'[study]\nscenario = "{sc.name}"\n[sweep]\n"gains.z.kp" = [1.0]\n')
    with pytest.raises(StudyError, match="no PID gains"):
        load_study(st)
    mpc = tmp_path / "mpc.toml"
    mpc.write_text('[controller]\ntype = "mpc"\n')
    st.write_text(f'[study]\nscenario = "{mpc.name}"\n[sweep]\nm = [1.2]\n')
    with pytest.raises(StudyError, match="compiled controllers"):
        load_study(st)
    with pytest.raises(ValueError, match="PID cascade"):
        tune(load_scenarios(sc), "zn-classic", ("z",))


@pytest.mark.parametrize("table", [
    'type = "circle"\nradius = 0.5\nperiod = 12.0\nramp = 3.0',
    'type = "helix"\nradius = 0.5\nperiod = 12.0\nclimb_rate = 0.05',
    'type = "figure-eight"\nsize = 0.5\nperiod = 14.0',
    'type = "min-snap"\nwaypoints = [[0, 0, 0, 1, 0], [4, 1, 0, 1, 0], [8, 1, 1, 1, 0.5]]',
])
def test_trajectory_references(tmp_path, table):
    f = tmp_path / "t.toml"
    f.write_text(f'duration = 12.0\n[controller]\ntype = "se3"\n[initial]\nposition = '
                 f'[0.0, 0.0, 1.0]\n[references.trajectory]\n{table}\n')
    (s,) = load_scenarios(f)
    assert s.trajectory is not None
    r = simulate(s)
    assert r.ok
    track = r.tracking(skip=6.0)
    assert track["rms_position_error"] < 0.1  # SE(3) with feed-forward (the start is off-path)


def test_trajectory_and_steps_conflict(tmp_path):
    f = tmp_path / "t.toml"
    f.write_text('[references]\nz = [[0.0, 1.0]]\n[references.trajectory]\ntype = "circle"\n')
    with pytest.raises(ScenarioError, match="not both"):
        load_scenarios(f)
    f.write_text('[references.trajectory]\ntype = "spiral"\n')
    with pytest.raises(ScenarioError, match="references.trajectory.type"):
        load_scenarios(f)
