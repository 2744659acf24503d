"""Flight outcomes (issue 19): crashed, lost control, out of bounds, diverged, completed.

Every limit is checked against a flight whose answer follows from the physics (a held
tilt, a constant torque, a constant force), for single runs and batch members alike.
"""

import json
import math

import numpy as np
import pytest

from quadlab.cli import main
from quadlab.config.scenarios import load_scenarios
from quadlab.controllers.cascade import thesis_gains
from quadlab.errors import ScenarioError
from quadlab.frames import IX
from quadlab.simulation.batch import STATUS_NAMES, BatchMember, simulate_batch
from quadlab.simulation.inputs import Disturbances, ReferenceSchedule, SimConfig
from quadlab.simulation.results import OUTCOMES, SimStatus
from quadlab.simulation.single import simulate_loop
from quadlab.studies.run import run_study
from quadlab.studies.schema import load_study
from quadlab.vehicle import Vehicle

V = Vehicle.preset("benigno2015")

# the scenario of issue 19: it tumbles and falls (roll -4 rad, z -96 m), and used to be
# reported as completed. Its PIDs start from zero, as then: the bumpless start (the default
# since) initialises them from the first, noisy measurement, and this flight, on the edge of
# tumbling, then recovers
ISSUE_19 = """
vehicle = "benigno2015"
duration = 10.0
[actuators]
model = "rotors"
motor_tau = 0.05
[controller]
bumpless = false
[controller.pid]
c = 0.0
[references]
waypoints = [[0.0, 0.0, 0.0, 1.0, 0.0], [5.0, 1.0, 1.0, 1.0, 0.0]]
[disturbances]
wind_velocity = [2.0, 0.0, 0.0]
drag_linear = 0.3
gust_time = 3.0
gust_duration = 1.0
gust_velocity = [0.0, 3.0, 0.0]
turbulence_std = 0.2
sensor_noise = { position = 0.005, angles = 0.002 }
control_delay = 2
seed = 4
"""


class Constant:
    """An open-loop controller: the same U every control period."""

    def __init__(self, u):
        self.u = np.asarray(u, dtype=float)

    def reset(self):
        pass

    def step(self, t, x, reference):
        return self.u


def tilt_deg(x):
    return np.degrees(np.arccos(np.clip(np.cos(x[:, IX.phi]) * np.cos(x[:, IX.theta]), -1, 1)))


def stop_time(message):
    return float(message.split("at t = ")[1].split(" s")[0])


# ----------------------------------------------------------------- one enum
def test_one_status_table_for_single_and_batch():
    assert {st for st, _ in OUTCOMES.values()} == set(SimStatus)
    assert [s.value for s in SimStatus] == ["completed", "crashed", "lost control",
                                            "out of bounds", "diverged", "battery empty"]
    assert STATUS_NAMES == {code: st.value for code, (st, _) in OUTCOMES.items()}


# ----------------------------------------------------------------- the issue's scenario
def test_issue_scenario_ends_lost_control_and_exit_3(tmp_path, capsys):
    f = tmp_path / "tumble.toml"
    f.write_text(ISSUE_19)
    out = tmp_path / "out"
    assert main(["simulate", str(f), "--out", str(out), "--no-figures"]) == 3
    text = capsys.readouterr()
    assert "lost control at t =" in text.out and "did not complete" in text.err
    run = json.loads((out / "run.json").read_text())["experiment"]
    assert run["status"] == "lost control"
    # it used to fly on to 10 s; it stops when it starts to tumble (tilt > 90 deg near 6.3 s,
    # body rate through 50 rad/s before 7 s)
    t_stop = stop_time(run["message"])
    assert 6.0 < t_stop < 7.0
    res_csv = np.loadtxt(out / "experiment.csv", delimiter=",", skiprows=1)
    assert res_csv[-1, 0] < t_stop and res_csv[:, 1 + IX.z].min() > -10.0


# ----------------------------------------------------------------- lost control
def test_held_tilt_is_lost_control_after_the_dwell():
    """Free fall at a constant 120 deg roll: the tilt never changes, so the run stops at the
    first control instant after tilt_dwell (every 10 ms)."""
    x0 = np.zeros(12)
    x0[IX.phi] = math.radians(120.0)
    for dwell in (1.0, 0.5):
        res = simulate_loop(V, Constant([0, 0, 0, 0]), x0=x0,
                            config=SimConfig(duration=3.0, tilt_dwell=dwell))
        assert res.status is SimStatus.LOST_CONTROL
        assert "tilted 120 deg" in res.message
        assert stop_time(res.message) == pytest.approx(dwell + 0.01, abs=1e-9)
    # below the tilt limit nothing happens
    res = simulate_loop(V, Constant([0, 0, 0, 0]), x0=x0,
                        config=SimConfig(duration=3.0, max_tilt=math.radians(130.0)))
    assert res.ok


def test_constant_roll_torque_is_lost_control_at_the_body_rate_limit():
    """A roll torque l U2 spins the vehicle about x alone: omega = l U2 / Ixx t, so it
    passes 50 rad/s at t = 50 Ixx / (l U2)."""
    u2 = 1.0
    res = simulate_loop(V, Constant([V.m * V.g, u2, 0, 0]), config=SimConfig(duration=5.0))
    t_limit = 50.0 * V.Ixx / (V.l * u2)
    assert res.status is SimStatus.LOST_CONTROL and "body rate" in res.message
    assert t_limit < stop_time(res.message) <= t_limit + 0.01 + 1e-9


@pytest.mark.parametrize("actuators", ["ideal", "rotors"])
def test_recoverable_upsets_are_not_failures(actuators):
    """A 25 rad/s yaw spin and a 100 deg roll that the thesis cascade corrects."""
    g = thesis_gains("ENU")
    cfg = SimConfig(duration=5.0, actuators=actuators)
    spin = np.zeros(12)
    spin[IX.psid] = 25.0
    res = simulate_loop(V, g, x0=spin, config=cfg)
    assert res.ok, res.message
    # the limit is what lets it through: at 20 rad/s the same flight is lost control
    res = simulate_loop(V, g, x0=spin, config=SimConfig(duration=5.0, actuators=actuators,
                                                        max_body_rate=20.0))
    assert res.status is SimStatus.LOST_CONTROL and "body rate 25" in res.message
    upset = np.zeros(12)
    upset[IX.phi] = math.radians(100.0)
    res = simulate_loop(V, g, x0=upset, config=cfg)
    assert res.ok, res.message
    beyond = np.count_nonzero(tilt_deg(res.x) > 90.0) * cfg.dt
    assert 0.0 < beyond < cfg.tilt_dwell
    assert tilt_deg(res.x)[-1] < 1.0


# ----------------------------------------------------------------- out of bounds
def test_pushed_away_is_out_of_bounds_at_max_distance():
    """A constant 20 N push at hover thrust: x = F t^2 / (2 m) reaches 50 m at
    t = sqrt(100 m / F)."""
    push = Disturbances(force_steps=((0.0, 20.0, 0.0, 0.0),))
    res = simulate_loop(V, Constant([V.m * V.g, 0, 0, 0]), disturbances=push,
                        config=SimConfig(duration=5.0))
    t50 = math.sqrt(2 * 50.0 * V.m / 20.0)
    assert res.status is SimStatus.OUT_OF_BOUNDS and "max_distance 50 m" in res.message
    assert t50 < stop_time(res.message) <= t50 + 0.01 + 1e-9
    res = simulate_loop(V, Constant([V.m * V.g, 0, 0, 0]), disturbances=push,
                        config=SimConfig(duration=5.0, max_distance=300.0))
    assert res.ok and res.x[-1, IX.x] == pytest.approx(20.0 * 25 / (2 * V.m), rel=1e-9)


# ----------------------------------------------------------------- batch = single
def test_batch_members_have_the_single_runs_outcomes():
    g = thesis_gains("ENU")
    zref = ReferenceSchedule(steps={"z": [(0.0, 1.0)]})
    yref = ReferenceSchedule(steps={"psi": [(0.0, 0.1)]})
    bad_z = g.replace(z=g.z.with_gains(-20.0, 0.75, -8.0))
    upset = np.zeros(12)
    upset[IX.phi] = math.radians(100.0)
    members = [
        BatchMember(V, g, zref),                                            # completed
        BatchMember(V, g, yref, disturbances=Disturbances(control_delay=2)),  # spins up
        BatchMember(V, bad_z, zref),                                        # flies off
        BatchMember(V, g, zref, x0=upset),                                  # recovers
    ]
    cfg = SimConfig(duration=4.0)
    res = simulate_batch(members, config=cfg)
    assert res.status_names() == ["completed", "lost control", "out of bounds", "completed"]
    messages = res.messages()
    for k, mb in enumerate(members):
        one = simulate_loop(mb.vehicle, mb.gains, mb.references, config=cfg, x0=mb.x0,
                            disturbances=mb.disturbances)
        assert one.status.value == res.status_names()[k]
        assert one.message == messages[k]
        assert one.t[-1] == pytest.approx(res.t_end[k], abs=1e-12)
    assert list(res.table()["message"]) == messages


def test_study_success_rate_counts_completed_members_only(tmp_path, capsys):
    """A sweep of the control delay on the yaw step: 0 and 1 sample fly, 2 spins up."""
    f = tmp_path / "delay.toml"
    f.write_text('[study]\nscenario = "thesis"\nexperiment = "yaw-step"\n'
                 '[sweep]\n"disturbances.control_delay" = [0, 1, 2]\n')
    res = run_study(load_study(f), "sweep")
    assert res.status == ["completed", "completed", "lost control"]
    assert res.success_rate() == pytest.approx(2 / 3)
    summary = res.summary()
    assert summary["status_counts"] == {"completed": 2, "lost control": 1}
    assert "body rate" in summary["failures"][0]["message"]
    out = tmp_path / "out"
    assert main(["sweep", str(f), "--out", str(out), "--no-figures"]) == 0
    rows = (out / "members.csv").read_text().splitlines()
    assert '"lost control"' in rows[3] and "body rate" in rows[3]
    assert "completed 2 of 3 (66.7 %)" in capsys.readouterr().out


# ----------------------------------------------------------------- settings
def test_limits_are_set_in_the_simulation_table(tmp_path):
    f = tmp_path / "lim.toml"
    f.write_text('[simulation]\nmax_tilt = "60 deg"\ntilt_dwell = 0.25\nmax_body_rate = 30.0\n'
                 'max_distance = 10.0\ncrash_speed = 1.5\n')
    cfg = load_scenarios(f)[0].config
    assert cfg.max_tilt == pytest.approx(math.pi / 3)
    assert (cfg.tilt_dwell, cfg.max_body_rate, cfg.max_distance, cfg.crash_speed) == (
        0.25, 30.0, 10.0, 1.5)
    assert cfg.ground_height is None


@pytest.mark.parametrize("text, needle", [
    ("[simulation]\nmax_tilt_deg = 60\n", "unknown key 'max_tilt_deg'"),
    ("[simulation]\nmax_tilt = 4.0\n", "simulation.max_tilt"),
    ("[simulation]\nmax_tilt = \"60 m\"\n", "simulation.max_tilt"),
    ("[simulation]\ncrash_speed = -1.0\n", "simulation.crash_speed"),
    ("[simulation]\ntilt_dwell = -0.1\n", "simulation.tilt_dwell"),
    ("[simulation]\nmax_body_rate = 0\n", "simulation.max_body_rate"),
])
def test_bad_limits_name_the_field(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match=needle):
        load_scenarios(f)


def test_bad_limits_in_python():
    with pytest.raises(ValueError, match="max_tilt"):
        SimConfig(max_tilt=0.0)
    with pytest.raises(ValueError, match="max_distance"):
        SimConfig(max_distance=math.inf)
    with pytest.raises(ValueError, match="tilt_dwell"):
        SimConfig(tilt_dwell=math.nan)


def test_flight_check_decides_as_the_exact_tilt_and_body_rate():
    """The compiled check skips its sines and cosines when cheap bounds decide; its decisions
    must be those of the exact tilt acos(cos phi cos theta) and |omega| = |W(eta) eta_dot|."""
    from quadlab._engine import loop as core
    from quadlab._engine.lanes import N_ROWS, NL, R_X
    from quadlab._engine.layout import pack_limits

    rng = np.random.default_rng(3)
    ref6 = np.zeros((NL, 6))
    for _ in range(3000):
        x = np.zeros(12)
        x[[6, 8, 10]] = rng.uniform(-7, 7, 3) * rng.choice([0.05, 1.0])
        x[[7, 9, 11]] = rng.normal(0, 30, 3)
        phi, th = x[6], x[8]
        W = np.array([[1, 0, -np.sin(th)], [0, np.cos(phi), np.cos(th) * np.sin(phi)],
                      [0, -np.sin(phi), np.cos(th) * np.cos(phi)]])
        rate = np.linalg.norm(W @ x[[7, 9, 11]])
        tilt = np.arccos(np.clip(np.cos(phi) * np.cos(th), -1, 1))
        for f_rate, f_tilt in ((1 + 1e-6, 1 + 1e-6), (1 - 1e-6, 1 + 1e-6),
                               (1 + 1e-6, 1 - 1e-6)):
            cfg = SimConfig(max_body_rate=rate * f_rate, max_tilt=min(tilt * f_tilt, math.pi),
                            tilt_dwell=0.0)
            expect = core.TILT if f_tilt < 1 and tilt * f_tilt < math.pi else (
                core.SPIN if f_rate < 1 else core.OK)
            for model in (1, 2):  # Euler rows; the quaternion plant's rows
                S = np.zeros(N_ROWS * NL)
                S[(R_X + np.arange(12)) * NL] = x
                core.q_from_euler(S, 0)
                st = core.flight_check(S, 0, pack_limits(cfg), ref6, np.zeros(NL), 0.01,
                                       model)
                assert st == expect, (model, x, rate, tilt, f_rate, f_tilt)


def test_compare_reports_the_outcome_and_its_message(tmp_path, capsys):
    import csv

    f = tmp_path / "tumble.toml"
    f.write_text(ISSUE_19)
    out = tmp_path / "cmp"
    # a run that did not complete: exit 3 (docs/reliability.md), the comparison still written
    assert main(["compare", str(f), "--only-scenarios", "--controllers", "pid", "--out",
                 str(out), "--no-figures"]) == 3
    captured = capsys.readouterr()
    text = captured.out
    assert "lost control" in text and "body rate" in text
    assert "did not complete" in captured.err
    with (out / "comparison.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0]["status"] == "lost control"
    assert rows[0]["message"].startswith("lost control at t = ")
    data = json.loads((out / "comparison.json").read_text())
    assert data[0]["message"] == rows[0]["message"]
