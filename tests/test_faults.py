"""Rotor faults (issue 29): the exact physics of a partial loss, the instant it starts, stuck
rotors, single = batch, outcomes that name the fault, study parameters and validation."""

from dataclasses import replace

import numpy as np
import pytest

from quadlab import (
    BatchMember,
    Disturbances,
    RotorFault,
    SimConfig,
    Vehicle,
    simulate_batch,
    simulate_loop,
)
from quadlab.cli import main
from quadlab.controllers.cascade import thesis_gains
from quadlab.errors import InputError
from quadlab.faults import effectiveness_at, fault_note
from quadlab.mixer import mixing_matrix
from quadlab.simulation import ReferenceSchedule

V = Vehicle.preset("benigno2015")


class Hover:
    """Open loop: the healthy hover command, whatever happens."""

    def __init__(self, vehicle):
        self.u = [vehicle.m * vehicle.g, 0.0, 0.0, 0.0]

    def reset(self):
        pass

    def step(self, t, x, reference):
        return self.u


def _open_loop(faults, duration=0.05, vehicle=V, **cfg):
    return simulate_loop(vehicle, Hover(vehicle), config=SimConfig(duration=duration, **cfg),
                         disturbances=Disturbances(rotor_faults=tuple(faults)))


def test_half_rotor_1_accelerations_are_the_mixer_of_the_reduced_thrusts():
    r = _open_loop([RotorFault(1, 0.0, 0.5)])
    b, d, l, m, g = V.b, V.d, V.l, V.m, V.g  # noqa: E741
    w2 = r.w[0] ** 2
    assert np.allclose(r.w[0], r.w[0, 0]) and abs(b * 4 * w2[0] - m * g) < 1e-9  # hover speeds
    # hand calculation, "+" layout in FLU (docs/conventions.md), rotor 1's thrust AND drag
    # halved: U1 = b (w1^2/2 + w2^2 + w3^2 + w4^2), U2 = b (w2^2 - w4^2),
    # U3 = b (w3^2 - w1^2/2), U4 = d (w1^2/2 - w2^2 + w3^2 - w4^2)
    hand = np.array([b * (0.5 * w2[0] + w2[1] + w2[2] + w2[3]), b * (w2[1] - w2[3]),
                     b * (w2[2] - 0.5 * w2[0]), d * (0.5 * w2[0] - w2[1] + w2[2] - w2[3])])
    mixer = mixing_matrix(V) @ (np.array([0.5, 1.0, 1.0, 1.0]) * w2)
    assert np.allclose(r.u[0], hand, rtol=1e-12, atol=1e-12)
    assert np.allclose(r.u[0], mixer, rtol=1e-12, atol=1e-12)
    assert hand[3] < 0 and hand[2] > 0  # the lost drag yaws, the lost thrust pitches
    # the accelerations right after the fault (the first physics step, from rest and level)
    dt = r.t[1] - r.t[0]
    az = (r.x[1, 5] - r.x[0, 5]) / dt
    pd, qd, rd = ((r.x[1, c] - r.x[0, c]) / dt for c in (7, 9, 11))
    assert az == pytest.approx(hand[0] / m - g, rel=1e-6)
    assert qd == pytest.approx(l * hand[2] / V.Iyy, rel=1e-6)
    assert rd == pytest.approx(hand[3] / V.Izz, rel=1e-6)
    assert abs(pd) < 1e-3 * abs(qd)  # U2 = 0: only the second-order gyroscopic coupling


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_x_layout_and_ned_use_their_own_mixer(frame):
    vx = V.replace(layout="x")
    faults = Disturbances(rotor_faults=(RotorFault(3, 0.0, 0.25),))
    u = [vx.m * vx.g, 0.0, 0.0, 0.0]
    x0 = np.zeros(12)
    x0[4] = -1.0 if frame == "NED" else 1.0
    r = simulate_loop(vx, Hover(vx), frame=frame, config=SimConfig(duration=0.02), x0=x0,
                      disturbances=faults)
    w2 = r.w[0] ** 2
    expect = mixing_matrix(vx, frame) @ (np.array([1, 1, 0.25, 1]) * w2)
    assert np.allclose(r.u[0], expect, rtol=1e-12, atol=1e-12)
    assert r.u[0, 0] == pytest.approx(0.8125 * u[0], rel=1e-12)  # 3.25 of 4 rotors' thrust


def test_fault_starts_at_its_physics_step_not_at_a_control_instant():
    r = _open_loop([RotorFault(2, 0.0035, 0.0)], duration=0.02)
    healthy = r.u[0]
    assert np.array_equal(r.u[3], healthy)  # t = 3 ms: before
    w2 = r.w[4] ** 2
    assert np.allclose(r.u[4], mixing_matrix(V) @ (np.array([1, 0, 1, 1]) * w2), rtol=1e-12)
    assert not np.allclose(r.u[4], healthy)


def test_effectiveness_one_changes_nothing_with_rotors():
    base = dict(duration=1.0, actuators="rotors", motor_tau=0.02)
    refs = ReferenceSchedule(steps={"z": [(0.0, 1.0)]})
    g = thesis_gains()
    a = simulate_loop(V, g, refs, config=SimConfig(**base))
    b = simulate_loop(V, g, refs, config=SimConfig(**base),
                      disturbances=Disturbances(rotor_faults=(RotorFault(1, 0.3, 1.0),)))
    assert np.array_equal(a.x, b.x)
    c = simulate_loop(V, g, refs, config=SimConfig(**base),
                      disturbances=Disturbances(rotor_faults=(RotorFault(1, 0.3, 0.9),)))
    assert np.array_equal(c.x[:300], a.x[:300]) and not np.allclose(c.x[-1], a.x[-1])


@pytest.mark.parametrize("tau", [0.0, 0.03])
def test_stuck_rotor_keeps_its_speed(tau):
    refs = ReferenceSchedule(steps={"z": [(0.0, 1.0)]})
    cfg = SimConfig(duration=1.5, actuators="rotors", motor_tau=tau)
    r = simulate_loop(V, thesis_gains(), refs, config=cfg,
                      disturbances=Disturbances(rotor_faults=(RotorFault(2, 0.5, stuck=True),)))
    k = int(round(0.5 / cfg.dt))
    assert np.all(r.w[k:, 1] == r.w[k, 1])  # stuck at its speed at 0.5 s
    assert np.ptp(r.w[k:, 0]) > 1.0  # the others follow the controller
    assert np.ptp(r.w[:k + 1, 1]) > 1.0  # it moved before


def test_batch_member_equals_its_single_run_with_faults():
    g = thesis_gains()
    refs = ReferenceSchedule(steps={"z": [(0.0, 1.0)]})
    cfg = SimConfig(duration=2.0, actuators="rotors", motor_tau=0.02)
    dists = [Disturbances(), Disturbances(rotor_faults=(RotorFault(1, 0.5, 0.6),)),
             Disturbances(rotor_faults=(RotorFault(4, 0.25, stuck=True),
                                        RotorFault(3, 1.0, 0.8)))]
    members = [BatchMember(V, g, refs, disturbances=d) for d in dists]
    batch = simulate_batch(members, config=cfg, record="full")
    for k, d in enumerate(dists):
        single = simulate_loop(V, g, refs, config=cfg, disturbances=d)
        assert np.array_equal(batch.member(k).x, single.x)
        assert batch.messages()[k] == single.message


def test_a_lost_rotor_crash_names_the_fault():
    cfg = SimConfig(duration=5.0, actuators="rotors", ground_height=0.0)
    x0 = np.zeros(12)
    x0[4] = 2.0
    refs = ReferenceSchedule(initial=(0, 0, 2.0, 0, 0, 0))
    r = simulate_loop(V, thesis_gains(), refs, config=cfg, x0=x0,
                      disturbances=Disturbances(rotor_faults=(RotorFault(1, 1.0, 0.0),)))
    assert r.status.value != "completed"
    assert "after rotor 1 fell to 0 %" in r.message
    t_stop = float(r.message.split("t = ")[1].split(" s")[0])
    assert f"{t_stop - 1.0:.3g} s after" in r.message


def test_fault_law_and_note():
    faults = (RotorFault(1, 1.0, 0.5), RotorFault(1, 2.0, 0.0), RotorFault(3, 0.0, stuck=True))
    assert effectiveness_at(faults, 0.5) == (1.0, 1.0, 1.0, 1.0)
    assert effectiveness_at(faults, 1.5) == (0.5, 1.0, 1.0, 1.0)
    assert effectiveness_at(faults, 2.5) == (0.0, 1.0, 1.0, 1.0)
    assert fault_note(faults, 3.2) == "1.2 s after rotor 1 fell to 0 %"
    assert fault_note(faults[:2], 0.5) == ""


@pytest.mark.parametrize("kwargs, word", [
    (dict(rotor=0, time=1.0), "rotor"), (dict(rotor=5, time=1.0), "rotor"),
    (dict(rotor=1, time=-1.0), "time"), (dict(rotor=1, time=1.0, effectiveness=1.5),
                                         "effectiveness"),
    (dict(rotor=1, time=1.0, effectiveness=-0.1), "effectiveness"),
    (dict(rotor=True, time=1.0), "rotor"), (dict(rotor=1, time=float("nan")), "time"),
])
def test_bad_fault_is_an_input_error(kwargs, word):
    with pytest.raises(InputError, match=word):
        RotorFault(**kwargs)


def test_at_most_four_faults():
    with pytest.raises(InputError, match="at most 4"):
        Disturbances(rotor_faults=(RotorFault(1, 1.0),) * 5)


SCENARIO = """
duration = 1.0
[[faults.rotor]]
{fault}
"""


@pytest.mark.parametrize("fault, field", [
    ("rotor = 5\ntime = 1.0", "faults.rotor.0.rotor"),
    ("rotor = 1\ntime = -1.0", "faults.rotor.0.time"),
    ("rotor = 1\ntime = 1.0\neffectiveness = 1.2", "faults.rotor.0.effectiveness"),
    ("rotor = 1\ntime = 1.0\nstrength = 0.5", "strength"),
])
def test_cli_rejects_bad_faults_naming_the_key(tmp_path, capsys, fault, field):
    f = tmp_path / "bad.toml"
    f.write_text(SCENARIO.format(fault=fault), encoding="utf-8")
    code = main(["simulate", str(f), "--out", str(tmp_path / "o"), "--no-figures"])
    err = capsys.readouterr().err
    assert code == 2
    assert field in err


def test_cli_flight_names_the_fault(tmp_path, capsys):
    f = tmp_path / "ok.toml"
    f.write_text(SCENARIO.format(fault="rotor = 2\ntime = 0.5\neffectiveness = 0.8"),
                 encoding="utf-8")
    code = main(["simulate", str(f), "--out", str(tmp_path / "o"), "--no-figures"])
    out = capsys.readouterr().out
    assert code == 0
    assert "rotor 2 fell to 80 % at 0.5 s" in out
    assert "rotor layer" in out  # the note: ideal actuators fly the rotor layer


def _study(tmp_path, sweep):
    (tmp_path / "base.toml").write_text(
        "duration = 2.0\n[actuators]\nmodel = \"rotors\"\n[references]\nz = [[0.0, 1.0]]\n"
        "[[faults.rotor]]\nrotor = 1\ntime = 0.5\neffectiveness = 0.5\n", encoding="utf-8")
    s = tmp_path / "study.toml"
    s.write_text(f"[study]\nscenario = \"base.toml\"\n[sweep]\n{sweep}\n", encoding="utf-8")
    return s


def test_study_varies_the_fault(tmp_path):
    from quadlab.studies import load_study, run_study

    s = _study(tmp_path, '"faults.rotor.0.effectiveness" = [0.0, 0.6, 1.0]\n'
                         '"faults.rotor.0.time" = [0.5, 1.0]')
    res = run_study(load_study(s), "sweep")
    eff = res.values[:, res.names.index("faults.rotor.0.effectiveness")]
    ok = np.array([st == "completed" for st in res.status])
    assert ok[eff == 1.0].all() and not ok[eff == 0.0].any()
    lost = [m for m, e in zip(res.messages, eff) if e == 0.0]
    assert all("after rotor 1 fell to 0 %" in m for m in lost)


def test_study_rejects_a_fault_it_does_not_have(tmp_path, capsys):
    s = _study(tmp_path, '"faults.rotor.1.effectiveness" = [0.0, 1.0]')
    code = main(["sweep", str(s), "--out", str(tmp_path / "o"), "--no-figures"])
    err = capsys.readouterr().err
    assert code == 2 and "faults.rotor.1.effectiveness" in err and "0 to 0" in err


def test_study_member_outside_the_range_is_invalid(tmp_path):
    from quadlab.studies import load_study, run_study

    s = _study(tmp_path, '"faults.rotor.0.effectiveness" = [0.5, 1.5]')
    res = run_study(load_study(s), "sweep")
    assert res.status[1] == "invalid" and "effectiveness" in res.messages[1]
    assert replace(RotorFault(1, 1.0), time=2.0).time == 2.0


def test_failure_table_counts_and_wilson_interval():
    from quadlab.studies.failure import failure_grid, failure_table, wilson

    names = ["m", "faults.rotor.0.effectiveness", "faults.rotor.0.time"]
    eff = np.array([0.0, 0.0, 0.5, 0.5, 1.0, 1.0, 0.5])
    t = np.array([1.0, 2.0, 1.0, 2.0, 1.0, 2.0, 2.0])
    values = np.column_stack([np.ones(7), eff, t])
    status = ["crashed", "lost control", "completed", "lost control", "completed",
              "completed", "invalid"]
    rows = failure_table(names, values, status)
    by = {(r["parameter"], r["low"]): r for r in rows}
    assert [r["parameter"] for r in rows].count("m") == 0
    r = by[("faults.rotor.0.effectiveness", 0.5)]
    assert (r["members"], r["failed"], r["failure_probability"]) == (2, 1, 0.5)  # invalid out
    assert by[("faults.rotor.0.time", 2.0)]["failed"] == 2
    # Wilson's interval for 1 of 2 at 95 %: p = 0.5 -> 0.5 -+ 0.4056 (closed form)
    lo, hi = wilson(1, 2)
    z = 1.96
    half = z * np.sqrt(0.25 / 2 + z * z / 16) / (1 + z * z / 2)
    assert (lo, hi) == pytest.approx((0.5 - half, 0.5 + half))
    a, b, la, lb, rate = failure_grid(names, values, status)
    assert (a, b) == (names[1], names[2]) and rate[0].tolist() == [0.0, 0.0]
    assert rate[1].tolist() == [1.0, 0.0] and rate[2].tolist() == [1.0, 1.0]
    # a Monte Carlo draw: equal-count bins, every valid member in one bin
    rng = np.random.default_rng(3)
    many = np.column_stack([rng.uniform(0, 1, 400), rng.uniform(0, 5, 400)])
    st = ["completed" if e > 0.3 else "crashed" for e in many[:, 0]]
    rows = failure_table(["faults.rotor.0.effectiveness", "faults.rotor.0.time"], many, st)
    eff_rows = [r for r in rows if r["parameter"].endswith("effectiveness")]
    assert sum(r["members"] for r in eff_rows) == 400 and len(eff_rows) == 8
    assert eff_rows[0]["failure_probability"] == 1.0 and eff_rows[-1]["failed"] == 0


def test_failure_figure_draws_the_series_of_the_table(tmp_path):
    """studies.failure gives the figure its data (each group's midpoint, probability and
    interval); report.figures draws it, with the grid's map beside."""
    from quadlab.report.figures import plot_failure
    from quadlab.studies.failure import failure_grid, failure_series, failure_table

    names = ["faults.rotor.0.effectiveness", "faults.rotor.0.time"]
    values = np.array([[0.0, 1.0], [0.0, 2.0], [0.5, 1.0], [0.5, 2.0], [1.0, 1.0], [1.0, 2.0]])
    status = ["crashed", "crashed", "completed", "lost control", "completed", "completed"]
    rows = failure_table(names, values, status)
    series = failure_series(rows)
    assert list(series) == names
    x, p, lo, hi = series[names[0]]
    assert x.tolist() == [0.0, 0.5, 1.0] and p.tolist() == [1.0, 0.5, 0.0]
    assert np.all(lo <= p) and np.all(p <= hi)
    png = plot_failure(series, failure_grid(names, values, status), tmp_path / "failure.png",
                       "faults")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5_000


# ----------------------------------------------------------------- ground effect
def _cheeseman_bennett(z, radius):
    """T / T_inf = 1 / (1 - (R / 4z)^2), R / 4z clamped at 1/2 (docs/faults.md)."""
    ratio = min(radius / (4 * z), 0.5) if z > 0 else 0.5
    return 1.0 / (1.0 - ratio**2)


@pytest.mark.parametrize("actuators", ["ideal", "rotors"])
@pytest.mark.parametrize("z", [0.03, 0.06, 0.1, 0.25, 1.0, 3.0])
def test_ground_effect_follows_cheeseman_bennett(actuators, z):
    x0 = np.zeros(12)
    x0[4] = z
    cfg = SimConfig(duration=0.01, actuators=actuators, ground_height=0.0,
                    ground_effect_radius=0.12)
    r = simulate_loop(V, Hover(V), config=cfg, x0=x0)
    free = simulate_loop(V, Hover(V), config=replace(cfg, ground_effect_radius=None), x0=x0)
    gain = _cheeseman_bennett(z, 0.12)
    assert r.u[0, 0] == pytest.approx(gain * free.u[0, 0], rel=1e-12)
    assert r.u[0, 3] == free.u[0, 3]  # the drag torque is not scaled
    assert gain > 1.0


def test_a_landing_shows_the_ground_effect():
    refs = ReferenceSchedule(initial=(0, 0, 1.0, 0, 0, 0), steps={"z": [(0.5, 0.04)]})
    x0 = np.zeros(12)
    x0[4] = 1.0
    cfg = SimConfig(duration=6.0, ground_height=0.0, ground_effect_radius=0.12)
    r = simulate_loop(V, thesis_gains(), refs, config=cfg, x0=x0)
    off = simulate_loop(V, thesis_gains(), refs, config=replace(cfg, ground_effect_radius=None),
                        x0=x0)
    assert r.status.value == "completed"
    ratio = r.u[:-1, 0] / r.u_cmd[:-1, 0]
    expect = np.array([_cheeseman_bennett(z, 0.12) for z in r.x[:-1, 4]])
    assert np.allclose(ratio, expect, rtol=1e-12)
    assert ratio[-1] > 1.05  # near the ground the same command lifts more
    # so the controller commands less thrust to hold the same height near the ground
    assert r.u_cmd[-1, 0] < off.u_cmd[-1, 0] - 0.5


def test_ground_effect_needs_its_radius(tmp_path, capsys):
    f = tmp_path / "ge.toml"
    f.write_text("duration = 1.0\n[ground]\neffect = true\n", encoding="utf-8")
    code = main(["simulate", str(f), "--out", str(tmp_path / "o"), "--no-figures"])
    assert code == 2 and "rotor_radius" in capsys.readouterr().err
    with pytest.raises(InputError, match="ground_height"):
        SimConfig(ground_effect_radius=0.1)


def test_docs_faults_python_example_runs(capsys):
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "faults.md").read_text("utf-8")
    block = text.split("```python\n")[1]  # the rotor faults' (the sensor faults': their test)
    exec(compile(block.split("```")[0], "docs/faults.md", "exec"), {})
    assert capsys.readouterr().out.strip() == "completed 8 s (rotor 1 fell to 50 % at 3 s)"
    for cmd in ("quadlab simulate examples/rotor_failure.toml",
                "quadlab sweep examples/studies/rotor_failure_study.toml"):
        assert cmd in text


def test_montecarlo_of_a_fault_writes_the_failure_table(tmp_path, capsys):
    import json

    (tmp_path / "base.toml").write_text(
        "duration = 2.0\n[actuators]\nmodel = \"rotors\"\n[references]\nz = [[0.0, 1.0]]\n"
        "[[faults.rotor]]\nrotor = 1\ntime = 0.5\neffectiveness = 0.5\n", encoding="utf-8")
    s = tmp_path / "mc.toml"
    s.write_text("[study]\nscenario = \"base.toml\"\nsamples = 40\nseed = 2\n[parameters]\n"
                 "\"faults.rotor.0.effectiveness\" = { dist = \"uniform\", low = 0.0, "
                 "high = 1.0 }\n"
                 "\"faults.rotor.0.time\" = { dist = \"uniform\", low = 0.2, high = 1.5 }\n",
                 encoding="utf-8")
    out = tmp_path / "o"
    code = main(["montecarlo", str(s), "--out", str(out), "--no-figures"])
    text = capsys.readouterr().out
    assert code == 0 and "P(failure) faults.rotor.0.effectiveness = " in text
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    rows = [r for r in summary["failure_probability"]
            if r["parameter"] == "faults.rotor.0.effectiveness"]
    assert len(rows) == 8 and sum(r["members"] for r in rows) == 40
    assert rows[0]["failure_probability"] > rows[-1]["failure_probability"]
    assert (out / "failure.csv").read_text(encoding="utf-8").startswith("parameter,low,high")


def test_the_numbers_docs_faults_states():
    """docs/faults.md: the thesis vehicle's hover endurance on the default pack, and the
    example study's edge (survives at 40 % and above, fails at 35 % and below)."""
    from pathlib import Path

    from quadlab.battery import Battery
    from quadlab.studies import load_study, run_study

    root = Path(__file__).resolve().parents[1]
    text = " ".join((root / "docs" / "faults.md").read_text("utf-8").split())
    assert Battery().hover_summary(V) in text
    res = run_study(load_study(root / "examples" / "studies" / "rotor_failure_study.toml"),
                    "sweep")
    eff = res.values[:, res.names.index("faults.rotor.0.effectiveness")]
    ok = np.array([s == "completed" for s in res.status])
    assert ok[eff >= 0.4 - 1e-9].all() and not ok[eff <= 0.35 + 1e-9].any()
    assert "survives rotor 1 at 40 % and above" in text and "at 35 % and below" in text


@pytest.mark.parametrize("delay", [0, 2])
def test_the_report_says_whether_an_ideal_run_clipped_its_rotors(delay):
    """An "ideal" run with a fault flies the rotor layer and clips (its text says so); the
    same run without one applies the thesis's kick beyond the rotors, delayed or not."""
    from quadlab.report.figures import rotors_clipped
    from quadlab.report.tables import format_simulation

    refs = ReferenceSchedule(steps={"z": [(0.0, 1.0)]})
    cfg = SimConfig(duration=1.0)  # ideal actuators; the z step's derivative kick saturates
    bare = simulate_loop(V, thesis_gains(), refs, config=cfg,
                         disturbances=Disturbances(control_delay=delay))
    faulty = simulate_loop(V, thesis_gains(), refs, config=cfg,
                           disturbances=Disturbances(control_delay=delay, rotor_faults=(
                               RotorFault(1, 0.0, 1.0),)))  # changes nothing but the layer
    assert bare.saturation_fraction() > 0 and faulty.saturation_fraction() > 0
    assert not rotors_clipped(bare) and rotors_clipped(faulty)
    assert "beyond their limits" in format_simulation(bare)
    assert "applied anyway" in format_simulation(bare)
    text = format_simulation(faulty)
    assert "clipped to their limits" in text and "applied anyway" not in text
    assert np.all(faulty.w <= V.w_max) and np.any(bare.w > V.w_max)
