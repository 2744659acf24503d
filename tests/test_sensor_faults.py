"""Sensor faults (issue 29 item 2): a GPS dropout grows the EKF's position covariance and the
first fix after it shrinks it, a barometer bias shifts the estimated altitude, a stuck gyro
repeats its sample, a noise fault scales the noise; outcomes name them; batch members are the
single runs bit for bit; bad input is refused naming the key."""

from dataclasses import replace

import numpy as np
import pytest

import quadlab
from quadlab.config.scenarios import load_scenarios
from quadlab.errors import InputError, ScenarioError
from quadlab.estimation import Estimation, Estimator
from quadlab.faults import SensorFault, fault_note
from quadlab.sensors import BaroModel, GpsModel, ImuModel, MagModel, Sensors
from quadlab.simulation.batch import BatchMember, simulate_batch
from quadlab.simulation.single import simulate_loop

SENSORS = Sensors(imu=ImuModel(), gps=GpsModel(), baro=BaroModel(), mag=MagModel())


@pytest.fixture(scope="module")
def position():
    return [s for s in load_scenarios("thesis") if s.name == "position"][0]


def _est(*faults):
    return Estimation(replace(SENSORS, faults=tuple(faults)), Estimator(type="ekf"))


def _fly(sc, est):
    r = simulate_loop(sc.vehicle, sc.make_controller(), sc.references, frame=sc.frame,
                      config=sc.config, x0=sc.x0, estimation=est)
    return r, r.estimation_trace


@pytest.fixture(scope="module")
def clean(position):
    return _fly(position, _est())


def _rows(tr, a, b):
    t = tr["t"]
    return (t >= a - 1e-9) & (t < b - 1e-9)


def test_gps_dropout_grows_then_shrinks_the_position_std(position, clean):
    r, tr = _fly(position, _est(SensorFault("gps", 5.0, 8.0, "dropout")))
    _, tr0 = clean
    assert r.message.startswith("completed") and "gps dropped out at 5 s" in r.message
    before = tr["t"] < 5.0 - 1e-9
    assert np.array_equal(tr["std"][before], tr0["std"][before])  # nothing before its start
    inside = _rows(tr, 5.0, 8.0)
    for c in (0, 2):  # x, y (z has the barometer): dead reckoning, then the first fix
        assert np.all(np.diff(tr["std"][inside, c]) > 0.0), c
        s_end = tr["std"][inside, c][-1]
        assert s_end > 2.5 * tr0["std"][inside, c][-1]
        after = _rows(tr, 8.0, 8.5)
        assert tr["std"][after, c][-1] < 0.75 * s_end
        err = tr["estimate"][inside, c] - tr["x"][inside, c]
        assert np.all(np.abs(err) <= 3.0 * tr["std"][inside, c])


def test_baro_bias_shifts_the_estimated_altitude(position, clean):
    _, tr = _fly(position, _est(SensorFault("baro", 5.0, 8.0, "bias", 2.0)))
    _, tr0 = clean
    up = 1.0 if position.frame == "ENU" else -1.0
    err = up * (tr["estimate"][:, 4] - tr["x"][:, 4])
    err0 = up * (tr0["estimate"][:, 4] - tr0["x"][:, 4])
    before = tr["t"] < 5.0 - 1e-9
    assert np.array_equal(err[before], err0[before])
    late = _rows(tr, 7.0, 8.0)  # the barometer outweighs the GPS in z: most of the 2 m
    shift = float(np.mean(err[late] - err0[late]))
    assert 1.2 < shift < 2.3, shift
    tail = _rows(tr, 9.5, 10.0)
    assert abs(float(np.mean(err[tail]))) < 0.5  # gone after its end


def test_stuck_gyro_repeats_its_sample(position, clean):
    r, tr = _fly(position, _est(SensorFault("gyro", 4.0, 4.5, "stuck")))
    _, tr0 = clean
    inside = _rows(tr, 4.0, 4.5)
    g = tr["imu"][inside, :3]
    assert inside.sum() == 50 and np.all(g == g[0])
    assert not np.array_equal(tr0["imu"][:len(inside)][inside, :3], g)
    assert "gyro stuck" in r.message  # the outcome names the fault
    assert np.unique(tr["imu"][inside, 3]).size == inside.sum()  # the accelerometer: live
    assert not np.array_equal(tr["imu"][_rows(tr, 4.5, 4.51), :3][0], g[0])


def test_noise_fault_scales_the_noise(position, clean):
    _, tr = _fly(position, _est(SensorFault("accel", 6.0, 9.0, "noise", 10.0)))
    _, tr0 = clean
    w = _rows(tr, 6.2, 9.0)
    d = tr["imu"][w, 3:6] - tr0["imu"][w, 3:6]  # the flights differ little: the noise
    sd, sd0 = np.std(tr["imu"][w, 3]), np.std(tr0["imu"][w, 3])
    assert 6.0 < sd / sd0 < 14.0, (sd, sd0, np.std(d))


def test_outcome_names_the_sensor_fault(position):
    est = _est(SensorFault("gyro", 2.0, 9.0, "bias", (0.0, 3.0, 0.0)))
    r, _ = _fly(position, est)
    assert r.status is not quadlab.SimStatus.COMPLETED
    assert "s after gyro biased by [+0, +3, +0] rad/s" in r.message, r.message
    f = SensorFault("baro", 5.0, 8.0, "bias", 2.0)
    assert fault_note([f], 6.5) == "1.5 s after baro biased by +2 m"


def test_batch_member_equals_single_run(position):
    sc = position
    est = _est(SensorFault("gps", 5.0, 8.0, "dropout"), SensorFault("imu", 3.0, 3.5, "noise", 3))
    mem = [BatchMember(sc.vehicle, sc.controller, sc.references, sc.x0, d, estimation=e)
           for d, e in ((sc.disturbances, est), (quadlab.Disturbances(seed=3), _est()))]
    b = simulate_batch(mem, config=sc.config, frame=sc.frame)
    r, _ = _fly(sc, est)
    assert np.array_equal(b.final_state[0], r.x[-1])
    assert b.messages()[0] == r.message
    assert b.estimation["nees_mean"][0] == pytest.approx(r.estimation_metrics()["nees_mean"],
                                                         rel=1e-12)


def test_bad_sensor_faults():
    cases = [
        (("lidar", 1.0, 2.0, "dropout"), "'sensor'"),
        (("gps", 1.0, 2.0, "frozen"), "'kind'"),
        (("gps", 3.0, 2.0, "dropout"), "'end'"),
        (("gps", -1.0, 2.0, "dropout"), "'start'"),
        (("gps", 1.0, 2.0, "dropout", 1.0), "'value' does not apply"),
        (("gps", 1.0, 2.0, "bias"), "'value' is required"),
        (("gps", 1.0, 2.0, "noise", -2.0), "'value'"),
        (("baro", 1.0, 2.0, "bias", (1.0, 2.0, 3.0)), "'value'"),
        (("gps", 1.0, 2.0, "bias", (1.0, 2.0)), "'value'"),
        (("imu", 1.0, 2.0, "bias", 0.1), "'sensor' = 'imu'"),
        (("gyro", 1.0, 2.0, "dropout"), "'dropout'"),
    ]
    for args, msg in cases:
        with pytest.raises(InputError, match=msg):
            SensorFault(*args)
    with pytest.raises(InputError, match="needs \\[sensors\\] baro"):
        Sensors(imu=ImuModel(), gps=GpsModel(), faults=(SensorFault("baro", 1, 2, "stuck"),))
    with pytest.raises(InputError, match="at most 4"):
        Sensors(imu=ImuModel(), faults=(SensorFault("gyro", 1, 2, "stuck"),) * 5)
    with pytest.raises(InputError, match="faults.sensor needs"):
        Estimation(Sensors(gps=GpsModel(), faults=(SensorFault("gps", 1, 2, "stuck"),)),
                   Estimator()).check("quaternion")


BASE = ('vehicle = "benigno2015"\n[estimator]\ntype = "ekf"\n[sensors]\nimu = {}\n'
        'gps = {}\n[[faults.sensor]]\n')


@pytest.mark.parametrize("text, key", [
    ('sensor = "baro"\nstart = 1.0\nend = 2.0\nkind = "stuck"\n', "faults.sensor.0.sensor"),
    ('sensor = "gps"\nstart = 1.0\nend = 2.0\nkind = "bias"\n', "faults.sensor.0.value"),
    ('sensor = "gps"\nstart = 1.0\nend = 2.0\nkind = "stuck"\nvalue = 1.0\n',
     "faults.sensor.0.value"),
    ('sensor = "gps"\nstart = 3.0\nend = 2.0\nkind = "dropout"\n', "faults.sensor.0.end"),
    ('sensor = "gps"\nstart = 1.0\nend = 2.0\nkind = "late"\n', "faults.sensor.0.kind"),
    ('sensor = "gps"\nstart = 1.0\nend = 2.0\nkind = "dropout"\nlength = 2\n',
     "faults.sensor.0.length"),
])
def test_bad_scenario_exits_2(tmp_path, capsys, text, key):
    from quadlab.cli import main

    p = tmp_path / "bad.toml"
    p.write_text(BASE + text)
    with pytest.raises(ScenarioError, match=key.replace(".", "\\.")):
        load_scenarios(str(p))
    assert main(["simulate", str(p), "--no-figures", "--out", str(tmp_path / "o")]) == 2
    assert key in capsys.readouterr().err


def test_truth_estimator_refuses_sensor_faults(tmp_path):
    p = tmp_path / "truth.toml"
    p.write_text(BASE.replace('type = "ekf"', 'type = "truth"')
                 + 'sensor = "gps"\nstart = 1.0\nend = 2.0\nkind = "dropout"\n')
    with pytest.raises(ScenarioError, match="faults.sensor"):
        load_scenarios(str(p))


def test_docs_python_example_and_command():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "faults.md").read_text("utf-8")
    (block,) = [b for b in text.split("```python\n")[1:] if "SensorFault" in b]
    ns: dict = {}
    exec(compile(block.split("```")[0], "docs/faults.md", "exec"), ns)
    assert [f.kind for f in ns["est"].sensors.faults] == ["dropout", "bias"]
    assert "quadlab simulate examples/gps_dropout.toml" in text


def test_python_controller_meets_the_same_faults(position):
    """A controller called from Python flies the same faulted estimate and outcome words."""
    from quadlab.controllers import LQRController

    sc = position
    inner = LQRController(sc.vehicle)  # wrapped: a controller the engine does not compile
    wrapped = type("Wrapped", (), {"reset": lambda self: inner.reset(),
                                   "step": lambda self, t, x, ref: inner.step(t, x, ref)})()
    est = _est(SensorFault("gps", 3.0, 6.0, "dropout"), SensorFault("mag", 2.0, 4.0, "noise", 5))
    kw = dict(frame=sc.frame, config=sc.config, x0=sc.x0, estimation=est)
    a = simulate_loop(sc.vehicle, LQRController(sc.vehicle), sc.references, **kw)
    b = simulate_loop(sc.vehicle, wrapped, sc.references, **kw)
    c = simulate_loop(sc.vehicle, LQRController(sc.vehicle), sc.references,
                      **{**kw, "estimation": _est()})
    assert a.message == b.message and "mag noise x5 at 2 s" in a.message
    assert np.allclose(a.estimate, b.estimate, atol=1e-9)
    assert not np.allclose(a.estimate, c.estimate, atol=1e-6)


def test_scenario_sensor_fault_and_its_note(tmp_path):
    p = tmp_path / "late.toml"
    p.write_text(BASE + 'sensor = "gps"\nstart = 1.0\nend = 2.0\nkind = "bias"\n'
                 'value = [1.0, 0.0, -1.0]\n[[faults.sensor]]\nsensor = "imu"\nstart = 20.0\n'
                 'end = 30.0\nkind = "stuck"\n')
    (sc,) = load_scenarios(str(p))
    f0, f1 = sc.estimation.sensors.faults
    assert f0.value == (1.0, 0.0, -1.0) and f1.parts() == ("gyro", "accel")
    assert any("faults.sensor.1 starts after the end" in n for n in sc.notes)
