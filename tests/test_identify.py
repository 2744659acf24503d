"""Motor identification from thrust-stand logs (thesis section 6.1)."""

import json
import math
import re
import shlex
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from quadlab import Vehicle, load_scenarios
from quadlab.cli import main
from quadlab.identify import (
    IdentificationError,
    identify_motor,
    read_motor_log,
    synthetic_motor_log,
)
from quadlab.simulation.single import simulate

TRUE = {"b": 8.6e-6, "d": 1.1e-7, "motor_tau": 0.05}
NOISE = (2.0, 0.02, 0.0005)  # rad/s, N, N m


def write_csv(path, header, columns):
    rows = [",".join(header)] + [",".join(f"{v:.9g}" for v in row) for row in zip(*columns)]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return path


def _mean_abs_t(dof):
    """E|T| of Student's t with ``dof`` degrees of freedom (0.80 for a normal)."""
    return float(stats.t(dof).expect(abs))


@pytest.mark.parametrize("speed_noise", [2.0, 10.0, 20.0])  # rad/s, on 200-800 rad/s
def test_estimates_recovered_with_honest_intervals(speed_noise):
    """Over 40 seeds the 95 % intervals cover the true values about 95 % of the time, and
    the errors are about as large as the interval says (neither optimistic nor padded),
    also when the speed itself is noisy (an error in the thrust fit's regressor)."""
    covered = {k: 0 for k in TRUE}
    z = {k: [] for k in TRUE}
    dof = {}
    n = 40
    for seed in range(n):
        log = synthetic_motor_log(**TRUE, noise=(speed_noise, NOISE[1], NOISE[2]), seed=seed)
        fit = identify_motor(log)
        for k, true in TRUE.items():
            est = getattr(fit, k)
            covered[k] += est.ci95[0] <= true <= est.ci95[1]
            z[k].append(abs(est.value - true) / est.stderr)
            dof[k] = est.dof
            bound = stats.t.ppf(0.9995, est.dof) * est.stderr  # 1 in 1000 beyond
            assert abs(est.value - true) < bound and abs(est.value - true) < 0.05 * true
    for k in TRUE:
        assert covered[k] >= 0.85 * n, (k, covered[k])
        expected = _mean_abs_t(dof[k])
        assert 0.65 * expected < np.mean(z[k]) < 1.35 * expected, (k, np.mean(z[k]), expected)


def test_noise_free_log_is_recovered_exactly():
    fit = identify_motor(synthetic_motor_log(**TRUE, w_max=750.0, noise=(0, 0, 0)))
    assert fit.b.value == pytest.approx(TRUE["b"], rel=1e-9)
    assert fit.d.value == pytest.approx(TRUE["d"], rel=1e-9)
    # w_max is the settled speed under the 800 rad/s command (its mean holds a 2e-4 remnant
    # of the transient), and the lag is fitted against the target clipped at it
    assert fit.w_max == pytest.approx(750.0, rel=1e-3)
    assert fit.motor_tau.value == pytest.approx(TRUE["motor_tau"], rel=1e-4)
    assert fit.w_min is None and any("w_min" in n for n in fit.notes)


def test_dead_time():
    log = synthetic_motor_log(**TRUE, dead_time=0.013, noise=NOISE, seed=3)
    fit = identify_motor(log, dead_time=True)
    assert fit.dead_time.ci95[0] <= 0.013 <= fit.dead_time.ci95[1]
    assert fit.motor_tau.ci95[0] <= TRUE["motor_tau"] <= fit.motor_tau.ci95[1]


def test_units_and_columns_are_mapped(tmp_path):
    log = synthetic_motor_log(**TRUE, noise=NOISE, seed=5)
    rpm = 60 / (2 * math.pi)
    path = write_csv(tmp_path / "stand.csv", ["ms", "cmd", "speed", "push", "twist"],
                     [log.t * 1e3, log.command * rpm, log.w * rpm, log.thrust / 9.80665e-3,
                      log.torque * 1e3])
    read = read_motor_log(path, columns={"t": "ms", "command": "cmd", "w": "speed",
                                         "thrust": "push", "torque": "twist"},
                          units={"t": "ms", "command": "rpm", "w": "rpm", "thrust": "gf",
                                 "torque": "N mm"})
    np.testing.assert_allclose(read.w, log.w, rtol=1e-8)
    np.testing.assert_allclose(read.thrust, log.thrust, rtol=1e-8, atol=1e-9)
    a, b = identify_motor(log), identify_motor(read)
    for k in TRUE:
        assert getattr(b, k).value == pytest.approx(getattr(a, k).value, rel=1e-6)


def tyto_log(tmp_path, noise=NOISE, seed=0, pwm=(1100, 1400, 1200, 1700, 1500, 2000)):
    """A fixture in the RCbenchmark/Tyto export layout (units in the headers), PWM command."""
    def speed(u):  # a quadratic ESC map, rad/s
        x = (np.asarray(u, dtype=float) - 1000.0) / 1000.0
        return 100.0 + 700.0 * x - 50.0 * x * x
    log = synthetic_motor_log(**TRUE, levels=tuple(speed(pwm)), noise=noise, seed=seed)
    cmd = np.array(pwm, dtype=float)[np.minimum((log.t / 0.6).astype(int), len(pwm) - 1)]
    header = ["Time (s)", "ESC signal (µs)", "AccX (g)", "Torque (N·m)", "Thrust (kgf)",
              "Voltage (V)", "Current (A)", "Motor Electrical Speed (RPM)",
              "Motor Optical Speed (RPM)"]
    rpm = 60 / (2 * math.pi)
    cols = [log.t, cmd, np.zeros_like(log.t), -log.torque, log.thrust / 9.80665,
            np.full_like(log.t, 16.0), np.ones_like(log.t), log.w * rpm * 7, log.w * rpm]
    return write_csv(tmp_path / "tyto.csv", header, cols), speed


def test_commercial_stand_export(tmp_path):
    path, speed = tyto_log(tmp_path)
    log = read_motor_log(path)
    assert log.kind == "pwm"
    fit = identify_motor(log)
    for k in TRUE:
        est = getattr(fit, k)
        assert abs(est.value - TRUE[k]) / TRUE[k] < 0.01, k
    # the settled speed map and the speed limits at the ends of the pulse range
    assert np.polyval(fit.command_map, 1500.0) == pytest.approx(speed(1500.0), rel=2e-3)
    assert fit.w_max == pytest.approx(speed(2000.0), rel=3e-3)
    assert fit.w_min is None  # the log never holds 1000 µs


def test_electrical_speed_needs_the_pole_count(tmp_path):
    path, _ = tyto_log(tmp_path)
    text = path.read_text().splitlines()
    rows = [line.rsplit(",", 1)[0] for line in text]  # drop the optical speed column
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(IdentificationError, match="--motor-poles"):
        read_motor_log(path)
    fit = identify_motor(read_motor_log(path, motor_poles=14))
    assert abs(fit.b.value - TRUE["b"]) / TRUE["b"] < 0.01


def test_bad_and_thin_data(tmp_path):
    log = synthetic_motor_log(**TRUE, noise=NOISE, seed=1)
    cols = [log.t, log.command, log.w, log.thrust, log.torque]
    good = ["t", "w_cmd", "w", "thrust", "torque"]
    with pytest.raises(IdentificationError, match="columns found: t, w_cmd, speed"):
        read_motor_log(write_csv(tmp_path / "a.csv", ["t", "w_cmd", "speed", "thrust"],
                                 cols[:4]))
    fit = identify_motor(read_motor_log(write_csv(tmp_path / "b.csv", good[:4], cols[:4])))
    assert fit.d is None and any("no torque column" in n for n in fit.notes)
    t = log.t.copy()
    t[100] = t[99]
    with pytest.raises(IdentificationError, match="time must increase strictly; row 101"):
        read_motor_log(write_csv(tmp_path / "c.csv", good, [t] + cols[1:]))
    w = log.w.copy()
    w[[5, 50]] = np.nan
    read = read_motor_log(write_csv(tmp_path / "d.csv", good, [log.t, log.command, w,
                                                               log.thrust, log.torque]))
    assert read.t.size == log.t.size - 2 and any("dropped 2 row" in n for n in read.notes)
    flat = synthetic_motor_log(**TRUE, levels=(500.0, 500.0), noise=NOISE, seed=2)
    fit = identify_motor(flat)
    assert fit.motor_tau is None and any("no step" in n for n in fit.notes)
    assert any("one speed level" in w for w in fit.warnings)
    (tmp_path / "e.csv").write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(IdentificationError, match="not a text"):
        read_motor_log(tmp_path / "e.csv")
    with pytest.raises(IdentificationError, match="not found"):
        read_motor_log(tmp_path / "nosuch.csv")


def test_log_to_vehicle_to_flight(tmp_path, capsys, monkeypatch):
    """The documented chain: a log, identify, a complete vehicle file, a simulation with
    rotors that uses the identified motor lag."""
    monkeypatch.chdir(tmp_path)
    # the thesis vehicle's rotors (b = 863.8e-6 N s^2: hover at 58 rad/s, w_max 100 rad/s)
    log = synthetic_motor_log(b=850e-6, d=95e-6, motor_tau=0.04, noise=(0.3, 0.02, 0.002),
                              seed=4, levels=(30.0, 70.0, 40.0, 90.0, 50.0, 80.0))
    write_csv(tmp_path / "log.csv", ["t", "w_cmd", "w", "thrust", "torque"],
              [log.t, log.command, log.w, log.thrust, log.torque])
    assert main(["identify", "motor", "log.csv", "--vehicle", "benigno2015", "--out",
                 "identified.toml"]) == 0
    out = capsys.readouterr().out
    assert "motor_tau" in out and "95 %" in out
    v = Vehicle.from_toml(tmp_path / "identified.toml")
    stats = json.loads((tmp_path / "identified.json").read_text())
    assert v.motor_tau == pytest.approx(stats["estimates"]["motor_tau"]["value"])
    assert v.motor_tau == pytest.approx(0.04, rel=0.02) and v.m == 1.2
    assert (tmp_path / "identified.png").stat().st_size > 10_000
    (tmp_path / "flight.toml").write_text(
        'vehicle = { file = "identified.toml" }\nduration = 3.0\n[actuators]\n'
        'model = "rotors"\n[controller.pid]\nc = 0.0\n[references]\nz = [[0.0, 1.0]]\n')
    sc = load_scenarios(tmp_path / "flight.toml")[0]
    assert sc.vehicle.motor_tau == v.motor_tau
    lagged = simulate(sc)
    ideal = simulate(replace(sc, vehicle=v.replace(motor_tau=0.0)))
    assert lagged.ok and ideal.ok
    # the identified lag is in the loop: the rotors no longer jump to their commands, and
    # the altitude response changes
    assert np.abs(np.diff(lagged.w, axis=0)).max() < 0.5 * np.abs(np.diff(ideal.w, axis=0)).max()
    assert np.abs(lagged.x[:, 4] - ideal.x[:, 4]).max() > 1e-3


def test_cli_bad_input(tmp_path, capsys):
    bad = write_csv(tmp_path / "x.csv", ["a", "b"], [np.arange(20.0), np.arange(20.0)])
    assert main(["identify", "motor", str(bad), "--out", str(tmp_path / "m.toml")]) == 2
    err = capsys.readouterr().err
    assert "columns found: a, b" in err and "Traceback" not in err
    assert main(["identify", "motor", str(bad), "--pwm-range", "2000,1000"]) == 2


ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "identification.md"


def test_documented_commands_run_chained(tmp_path, monkeypatch, capsys):
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    monkeypatch.chdir(tmp_path)
    block = re.search(r"```bash\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S).group(1)
    commands = [shlex.split(line, comments=True) for line in block.splitlines()
                if line.startswith("quadlab ")]
    assert len(commands) == 2
    for args in commands:
        assert main(args[1:]) == 0, args
    out = capsys.readouterr().out
    # the estimates the page quotes are what the command prints
    text = DOC.read_text(encoding="utf-8")
    for name in ("b ", "d ", "motor_tau "):
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(name))
        assert line.strip() in text, line
    assert json.loads((tmp_path / "with-lag" / "run.json").read_text())


def test_documented_flight_table_is_what_the_code_prints(monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    code = re.search(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S).group(1)
    exec(compile(code, str(DOC), "exec"), {})
    out = capsys.readouterr().out
    table = DOC.read_text(encoding="utf-8")
    for line in out.splitlines():
        name = line.split()[0]
        values = re.findall(r"([0-9.]+) %", line)
        row = next(r for r in table.splitlines() if r.startswith("| ") and name in r)
        for v in values:
            assert f"{v} %" in row, (line, row)


def test_shipped_example_log_is_what_its_script_writes(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_motor_log",
                                                  ROOT / "examples" / "make_motor_log.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(tmp_path / "log.csv")
    assert out.read_text(encoding="utf-8") == (ROOT / "examples" / "motor_log.csv").read_text(
        encoding="utf-8")


def test_misread_commands_and_bad_columns_are_not_silent(tmp_path):
    path, _ = tyto_log(tmp_path)
    with pytest.raises(IdentificationError, match="throttle command must lie within 0..1"):
        read_motor_log(path, command="throttle")
    # pulses read as speeds: the speed does not follow them, so no speed limits are made up
    fit = identify_motor(read_motor_log(path, command="speed", units={"command": "rad/s"}))
    assert fit.w_max is None and fit.w_min is None
    assert any("does not follow the speed command" in w for w in fit.warnings)
    # an ESC that settles 5 % below its speed command: warned, no w_max
    log = synthetic_motor_log(**TRUE, noise=NOISE, seed=7)
    offset = replace(log, command=log.command / 0.95)
    fit = identify_motor(offset)
    assert fit.w_max is None and any("does not follow" in w for w in fit.warnings)
    good = ["t", "w_cmd", "w", "thrust", "torque"]
    cols = [log.t, log.command, log.w, log.thrust, log.torque]
    with pytest.raises(IdentificationError, match="not positive"):
        identify_motor(read_motor_log(write_csv(tmp_path / "z.csv", good,
                                                [log.t, log.command, log.w,
                                                 0 * log.thrust, log.torque])))
    flipped = read_motor_log(write_csv(tmp_path / "f.csv", good,
                                       [log.t, log.command, log.w, -log.thrust, log.torque]))
    assert any("thrust column is negative" in n for n in flipped.notes)
    assert identify_motor(flipped).b.value == pytest.approx(identify_motor(log).b.value)
    with pytest.raises(IdentificationError, match="duplicate column"):
        read_motor_log(write_csv(tmp_path / "d.csv", good + ["thrust"], cols + [log.thrust]))
    empty = tmp_path / "e.csv"
    rows = ["t,w_cmd,w,thrust,torque"] + [f"{a},{b},{c},{d}," for a, b, c, d in
                                          zip(log.t, log.command, log.w, log.thrust)]
    empty.write_text("\n".join(rows) + "\n")
    fit = identify_motor(read_motor_log(empty))
    assert fit.d is None and any("holds no number" in n for n in fit.notes)
    assert json.dumps(fit.to_dict(), allow_nan=False)  # strict JSON: no NaN tokens


# ------------------------------------------------------- hostile logs (issue 27, family c)
GOOD = ["t", "w_cmd", "w", "thrust", "torque"]


def _good_columns(seed=1):
    log = synthetic_motor_log(**TRUE, noise=NOISE, seed=seed)
    return [log.t, log.command, log.w, log.thrust, log.torque]


@pytest.mark.parametrize("value", [1e300, -1e300, 1e30, 1e200])
@pytest.mark.parametrize("column", range(5))
def test_absurd_values_are_an_error_naming_the_column(tmp_path, capsys, value, column):
    cols = _good_columns()
    cols[column] = cols[column].copy()
    cols[column][7] = value
    path = write_csv(tmp_path / "huge.csv", GOOD, cols)
    with pytest.raises(IdentificationError, match=f"column '{GOOD[column]}'.*beyond any "
                                                  "measurement"):
        read_motor_log(path)
    assert main(["identify", "motor", str(path), "--out", str(tmp_path / "m.toml")]) == 2
    err = capsys.readouterr().err
    assert "internal error" not in err and GOOD[column] in err


def test_a_log_of_only_huge_values_is_refused(tmp_path, capsys):
    n = 50
    path = write_csv(tmp_path / "all.csv", GOOD, [np.arange(n) * 1e298 + 1e298] * 5)
    assert main(["identify", "motor", str(path), "--out", str(tmp_path / "m.toml")]) == 2
    assert "internal error" not in capsys.readouterr().err


def test_a_fit_whose_arithmetic_fails_is_an_identification_error(monkeypatch):
    import quadlab.identify as ident

    def broken(*a, **k):
        raise np.linalg.LinAlgError("SVD did not converge")

    monkeypatch.setattr(ident.np.linalg, "lstsq", broken)
    with pytest.raises(IdentificationError, match="the fit failed"):
        identify_motor(synthetic_motor_log(**TRUE, noise=NOISE, seed=1))


def test_a_huge_cell_is_refused_naming_row_and_column(tmp_path, capsys):
    cols = _good_columns()
    text = write_csv(tmp_path / "a.csv", GOOD, cols).read_text().splitlines()
    text[3] = "1" * 5_000_000 + "," + text[3].split(",", 1)[1]
    path = tmp_path / "cell.csv"
    path.write_text("\n".join(text) + "\n")
    assert main(["identify", "motor", str(path), "--out", str(tmp_path / "m.toml")]) == 2
    err = capsys.readouterr().err
    assert "row 4" in err and "at most 1000 characters" in err and "field limit" not in err
    text[3] = "1" * 5000 + "," + text[3].split(",", 1)[1]  # below csv's own limit
    path.write_text("\n".join(text) + "\n")
    assert main(["identify", "motor", str(path), "--out", str(tmp_path / "m.toml")]) == 2
    assert "row 4, column 1 holds 5000 characters" in capsys.readouterr().err
    quoted = tmp_path / "quoted.csv"  # an unclosed quote that swallows the rest
    quoted.write_text("t,w_cmd,w,thrust,torque\n\"" + "x" * 200_000 + "\n1,2,3,4,5\n")
    assert main(["identify", "motor", str(quoted), "--out", str(tmp_path / "m.toml")]) == 2
    assert "internal error" not in capsys.readouterr().err


def test_a_log_beyond_the_size_limit_is_refused_before_it_is_read(tmp_path, capsys,
                                                                  monkeypatch):
    import time

    import quadlab.identify as ident

    path = write_csv(tmp_path / "big.csv", GOOD, _good_columns())
    monkeypatch.setattr(ident, "MAX_LOG_BYTES", path.stat().st_size - 1)
    t0 = time.perf_counter()
    with pytest.raises(IdentificationError, match="MB a log may have"):
        read_motor_log(path)
    assert time.perf_counter() - t0 < 1.0
    big = tmp_path / "sparse.csv"  # a real 100 MB file, without writing 100 MB
    with big.open("wb") as f:
        f.truncate(100_000_000)
    monkeypatch.undo()
    assert main(["identify", "motor", str(big), "--out", str(tmp_path / "m.toml")]) == 2
    assert "100 MB is beyond the 64 MB" in capsys.readouterr().err


@pytest.mark.parametrize("drop, option", [("t", "--time-column"), ("w_cmd", "--command-column"),
                                          ("w", "--speed-column"),
                                          ("thrust", "--thrust-column")])
def test_a_missing_column_suggests_the_real_option(tmp_path, capsys, drop, option):
    from quadlab.cli import cli

    cols = _good_columns()
    keep = [i for i, h in enumerate(GOOD) if h != drop]
    path = write_csv(tmp_path / "m.csv", [GOOD[i] + "x" for i in keep], [cols[i] for i in keep])
    assert main(["identify", "motor", str(path), "--out", str(tmp_path / "m.toml")]) == 2
    err = capsys.readouterr().err
    named = set(re.findall(r"--[a-z-]+-column", err))
    assert named, err
    options = {o for p in cli.commands["identify"].commands["motor"].params for o in p.opts}
    assert named <= options, (named, options)


@pytest.mark.parametrize("poles", ["0", "-2", "1"])
def test_a_bad_pole_count_is_named_not_asked_for(tmp_path, capsys, poles):
    path, _ = tyto_log(tmp_path)
    text = path.read_text().splitlines()  # the electrical speed only: the poles are needed
    path.write_text("\n".join(line.rsplit(",", 1)[0] for line in text) + "\n")
    assert main(["identify", "motor", str(path), "--motor-poles", poles,
                 "--out", str(tmp_path / "m.toml")]) == 2
    err = capsys.readouterr().err
    assert "--motor-poles" in err and "give --motor-poles N" not in err


@pytest.mark.parametrize("poles", [0, 3, -4, True, 2.5])
def test_a_bad_pole_count_in_the_api(tmp_path, poles):
    path, _ = tyto_log(tmp_path)
    text = path.read_text().splitlines()
    path.write_text("\n".join(line.rsplit(",", 1)[0] for line in text) + "\n")
    with pytest.raises(IdentificationError, match=r"--motor-poles must be an even number"):
        read_motor_log(path, motor_poles=poles)


@pytest.mark.parametrize("kwargs, message", [
    ({"columns": "abc"}, "columns must map a role"), ({"columns": {"t": 5}}, "columns must map"),
    ({"columns": {"nosuch": "t"}}, "unknown role"), ({"units": "abc"}, "units must map"),
    ({"units": {"t": 5}}, "units must map"), ({"pwm_range": "abc"}, "pwm_range must be"),
    ({"pwm_range": (2000, 1000)}, "pwm_range must be"),
    ({"pwm_range": (math.nan, 1000)}, "pwm_range must be"),
])
def test_bad_api_arguments_name_themselves(tmp_path, kwargs, message):
    path = write_csv(tmp_path / "m.csv", GOOD, _good_columns())
    with pytest.raises(IdentificationError, match=message):
        read_motor_log(path, **kwargs)
    with pytest.raises(IdentificationError, match="path must be a file name"):
        read_motor_log(5)
    with pytest.raises(IdentificationError, match="log must be a MotorLog"):
        identify_motor("abc")
