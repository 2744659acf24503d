"""The ground (issue 19): rest, take-off, landing, a descent that stops, a crash.

Contact model (quadlab.simulation): after each physics step a vehicle below the ground is put back
on it with zero velocity and Euler rates, unless it arrived faster than crash_speed.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from quadlab.cli import main
from quadlab.config.scenarios import load_scenarios
from quadlab.errors import ScenarioError
from quadlab.frames import IX
from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.simulation.inputs import SimConfig
from quadlab.simulation.results import SimStatus
from quadlab.simulation.single import simulate, simulate_loop
from quadlab.vehicle import Vehicle

V = Vehicle.preset("benigno2015")
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "takeoff_landing.toml"


class MotorsOff:
    def reset(self):
        pass

    def step(self, t, x, reference):
        return [0.0, 0.0, 0.0, 0.0]


def stop_time(message):
    return float(message.split("at t = ")[1].split(" s")[0])


def up(frame, z):
    return z if frame == "ENU" else -z


# ----------------------------------------------------------------- falling
@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("ground", [0.0, 3.0])
def test_fall_from_2_m_crashes_at_the_free_fall_speed(frame, ground):
    """Motors off at 2 m above the ground: contact after sqrt(2 h / g) at sqrt(2 g h)."""
    x0 = np.zeros(12)
    x0[IX.z] = up(frame, ground + 2.0)
    res = simulate_loop(V, MotorsOff(), x0=x0, frame=frame,
                        config=SimConfig(duration=2.0, ground_height=ground))
    assert res.status is SimStatus.CRASHED
    t_hit = math.sqrt(2 * 2.0 / V.g)
    assert t_hit <= stop_time(res.message) <= t_hit + 1e-3 + 1e-9
    speed = float(res.message.split("ground at ")[1].split(" m/s")[0])
    assert speed == pytest.approx(math.sqrt(2 * V.g * 2.0), abs=V.g * 1e-3 + 5e-3)
    assert "crash_speed 2 m/s" in res.message


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_short_drop_lands_and_rests_on_the_ground(frame):
    """From 0.1 m the contact speed is 1.4 m/s < 2 m/s: it lands and stays, at rest."""
    x0 = np.zeros(12)
    x0[IX.z] = up(frame, 0.1)
    res = simulate_loop(V, MotorsOff(), x0=x0, frame=frame,
                        config=SimConfig(duration=2.0, ground_height=0.0))
    assert res.ok, res.message
    t_hit = math.sqrt(2 * 0.1 / V.g)
    k = int(np.argmax(up(frame, res.x[:, IX.z]) <= 0.0))
    assert res.t[k] == pytest.approx(t_hit, abs=1.5e-3)
    after = res.x[k:]
    np.testing.assert_array_equal(after[:, IX.z], 0.0)  # on the ground, not below it
    np.testing.assert_array_equal(after[:, [IX.xd, IX.yd, IX.zd]], 0.0)
    # without a ground the same fall goes on through z = 0 (the thesis scenario has none)
    free = simulate_loop(V, MotorsOff(), x0=x0, frame=frame, config=SimConfig(duration=2.0))
    assert up(frame, free.x[-1, IX.z]) == pytest.approx(0.1 - 0.5 * V.g * 4.0, rel=1e-9)


def test_descent_commanded_through_the_ground_stops_on_it(tmp_path):
    """The cascade told to go 1.5 m down from 0.5 m, through the ground: with the crash limit
    raised it hits the ground, bounces 5 mm on its braking thrust and stays there, however
    hard the loop pushes; with the default limit the same descent (8.5 m/s) is a crash."""
    f = tmp_path / "down.toml"
    f.write_text('duration = 8.0\n[ground]\nheight = 0.0\n[simulation]\ncrash_speed = 20.0\n'
                 '[initial]\nposition = [0.0, 0.0, 0.5]\n[references]\nz = [[1.0, -1.0]]\n')
    res = simulate(load_scenarios(f)[0])
    assert res.ok, res.message
    z = res.x[:, IX.z]
    k = int(np.argmax(z <= 0.0))
    assert z.min() == 0.0 and res.t[k] > 1.0  # never below the ground
    assert np.all(z[k:] < 0.01)
    assert np.all(res.x[res.t > 3.0][:, [IX.z, IX.xd, IX.yd, IX.zd]] == 0.0)  # at rest on it
    speed_in = float(np.sqrt(np.sum(res.x[k - 1, [IX.xd, IX.yd, IX.zd]] ** 2)))
    assert speed_in > 2.0
    f.write_text(f.read_text().replace("crash_speed = 20.0", "crash_speed = 2.0"))
    crash = simulate(load_scenarios(f)[0])
    assert crash.status is SimStatus.CRASHED
    assert stop_time(crash.message) == pytest.approx(res.t[k], abs=1.5e-3)
    hit = float(crash.message.split("ground at ")[1].split(" m/s")[0])
    assert hit == pytest.approx(speed_in, abs=0.1)  # one step of braking later


# ----------------------------------------------------------------- the example
@pytest.fixture(scope="module")
def takeoff():
    return simulate(load_scenarios(EXAMPLE)[0])


def test_takeoff_hover_landing_example(takeoff):
    res = takeoff
    assert res.ok, res.message
    z = res.x[:, IX.z]
    assert z.min() == 0.0  # never below the ground
    on = z < 1e-6  # on it (resting at hover thrust it may float by 1e-12 m)
    t = res.t
    # on the ground until the climb command at 1 s, then airborne, then landed for good
    assert np.all(on[t < 1.0]) and not on[(t > 1.2) & (t < 12.0)].any()
    k_land = int(np.nonzero(~on)[0][-1] + 1)
    assert 12.0 < t[k_land] < 15.0 and np.all(on[k_land:])
    v_in = float(np.sqrt(np.sum(res.x[k_land - 1, [IX.xd, IX.yd, IX.zd]] ** 2)))
    assert 0.0 < v_in < res.config.crash_speed  # a landing, not a crash
    hover = z[(t > 3.0) & (t < 10.0)]
    assert np.all(np.abs(hover - 1.5) < 0.1)
    assert np.all(res.x[k_land:, [IX.xd, IX.yd, IX.zd]] == 0.0)


def test_takeoff_example_in_ned_is_the_mirror_image(tmp_path, takeoff):
    """The same flight in NED (waypoints [t, x, -y, -z, -psi]): the NED state is the ENU one
    turned by 180 deg about x (x, -y, -z, phi, -theta, -psi)."""
    text = EXAMPLE.read_text().replace('frame = "ENU"', 'frame = "NED"')
    text = text.replace(", 1.5, 0.0]", ", -1.5, 0.0]").replace(", 0.5, 0.0]", ", -0.5, 0.0]")
    f = tmp_path / "ned.toml"
    f.write_text(text)
    sc = load_scenarios(f)[0]
    assert sc.frame == "NED"
    ned = simulate(sc)
    assert ned.ok, ned.message
    sign = np.array([1, 1, -1, -1, -1, -1, 1, 1, -1, -1, -1, -1], dtype=float)
    np.testing.assert_allclose(ned.x, takeoff.x * sign, atol=1e-6)
    assert ned.x[:, IX.z].max() == 0.0  # above the ground is z < 0 in NED


def test_takeoff_example_through_the_cli(tmp_path, capsys):
    out = tmp_path / "takeoff"
    assert main(["simulate", str(EXAMPLE), "--out", str(out)]) == 0  # as in docs/outcomes.md
    run = json.loads((out / "run.json").read_text())["takeoff-landing"]
    assert run["status"] == "completed"
    assert "takeoff-landing: completed" in capsys.readouterr().out
    assert (out / "takeoff-landing-response.png").stat().st_size > 10_000


def test_batch_member_on_the_ground_equals_its_single_run(takeoff):
    sc = load_scenarios(EXAMPLE)[0]
    heavy = sc.vehicle.replace(m=1.3)
    members = [BatchMember(sc.vehicle, sc.controller, sc.references, x0=sc.x0),
               BatchMember(heavy, sc.controller, sc.references, x0=sc.x0,
                           controller_vehicle=sc.vehicle)]
    res = simulate_batch(members, config=sc.config, record="full")
    np.testing.assert_array_equal(res.member(0).x, takeoff.x)
    single = simulate_loop(heavy, sc.controller, sc.references, config=sc.config, x0=sc.x0,
                           controller_vehicle=sc.vehicle)
    np.testing.assert_array_equal(res.member(1).x, single.x)
    assert res.status_names() == [takeoff.status.value, single.status.value]


# ----------------------------------------------------------------- input
def test_thesis_scenarios_have_no_ground():
    assert all(s.config.ground_height is None for s in load_scenarios("thesis"))


@pytest.mark.parametrize("text, needle", [
    ("[ground]\nheigth = 1.0\n", "unknown key 'heigth'; allowed keys here: height"),
    ("[ground]\nheight = \"low\"\n", "ground.height"),
    ("[ground]\nheight = nan\n", "ground.height"),
    ("[ground]\nheight = 1.0\n[initial]\nposition = [0.0, 0.0, 0.5]\n", "initial.position"),
    ('frame = "NED"\n[ground]\nheight = 0.0\n[initial]\nposition = [0.0, 0.0, 0.5]\n',
     "below the ground"),
])
def test_bad_ground_input_names_the_field(tmp_path, text, needle):
    f = tmp_path / "g.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match=needle):
        load_scenarios(f)


def test_start_below_the_ground_is_refused_in_python():
    x0 = np.zeros(12)
    x0[IX.z] = -0.5
    with pytest.raises(ValueError, match="below the ground"):
        simulate_loop(V, MotorsOff(), x0=x0, config=SimConfig(ground_height=0.0))
    with pytest.raises(ValueError, match="ground 'height'"):
        SimConfig(ground_height=math.inf)
