"""quadlab identify vehicle: b, inertia, d/Izz and motor_tau from flight logs with known truth.

Two sources of logs: quadlab's own plant (examples/make_vehicle_log.py: the compiled
quaternion plant through the rotors, a controller with random attitude and throttle steps),
and an independent rigid-body model written here (numpy RK4 of Euler's equations with its
own rotor geometry, not quadlab's model or mixer). Noise of a typical MEMS part: gyro
0.005 rad/s, accelerometer 0.05 m/s^2 (white, seeded).
"""

from __future__ import annotations

import json
import math
import re
import runpy
import shlex
import struct
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats

from quadlab import Vehicle
from quadlab.identify import IdentificationError
from quadlab.identify.vehicle import (
    VehicleLog,
    identify_vehicle,
    read_vehicle_log,
    write_vehicle_log,
)

ROOT = Path(__file__).resolve().parents[1]
GYRO, ACCEL = 0.005, 0.05


#: PX4 quad-x (1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW), by
#: hand from PX4's airframe reference: quadlab motor k ("x") is PX4 motor PX4_QUAD_X[k - 1]
PX4_QUAD_X = (3, 2, 4, 1)

def independent_logs(seeds, duration: float = 60.0, *, rate: float = 200.0,
                     truth: dict | None = None, yaw: bool = True, frd: bool = False,
                     layout: str = "+"):
    """Flights of a "+" quadrotor by an RK4 of Euler's equations written here, one per seed
    (all at once, vectorised): the body rates follow random-step rate set-points through a
    proportional rate loop at 100 Hz, the collective thrust steps at random around hover, the
    rotors follow their commands through a first-order lag (exact over each 1 ms step); the
    specific force is the thrust over the mass. Returns ([VehicleLog], truth)."""
    tr = dict(m=1.2, l=0.31, Ixx=9.8e-3, Iyy=1.1e-2, Izz=16.3e-3, b=8.638e-4, d=9.418e-5,
              tau=0.03)
    tr.update(truth or {})
    rngs = [np.random.default_rng(s) for s in seeds]
    S = len(rngs)
    inertia = np.array([tr["Ixx"], tr["Iyy"], tr["Izz"]])
    # rotor k at azimuth (k-1)*90 deg (+45 deg for "x"), spinning CW, CCW, CW, CCW seen from
    # above (z up)
    ang = np.arange(4) * np.pi / 2 + (np.pi / 4 if layout == "x" else 0.0)
    pos = tr["l"] * np.column_stack([np.cos(ang), np.sin(ang)])
    spin = np.array([-1.0, 1.0, -1.0, 1.0])
    # (thrust, tau_x, tau_y, tau_z) = A @ w^2, body FLU
    A = np.vstack([tr["b"] * np.ones(4), tr["b"] * pos[:, 1], -tr["b"] * pos[:, 0],
                   -tr["d"] * spin])
    Ainv = np.linalg.inv(A)
    hover = tr["m"] * 9.81
    dt = 1e-3
    n_phys = int(round(duration / dt))
    every = int(round(1.0 / (rate * dt)))
    decay = math.exp(-dt / tr["tau"])
    om = np.zeros((S, 3))
    w = np.full((S, 4), math.sqrt(hover / (4 * tr["b"])))
    w_cmd = w.copy()
    ref = np.zeros((S, 3))
    thrust = np.full(S, hover)
    next_step = np.zeros(S)
    rec = []
    yaw_on = np.array([1.0, 1.0, 1.0 if yaw else 0.0])

    def deriv(o, tq):
        Io = o * inertia
        cross = np.column_stack([o[:, 1] * Io[:, 2] - o[:, 2] * Io[:, 1],
                                 o[:, 2] * Io[:, 0] - o[:, 0] * Io[:, 2],
                                 o[:, 0] * Io[:, 1] - o[:, 1] * Io[:, 0]])
        return (tq - cross) / inertia

    for k in range(n_phys):
        t = k * dt
        for i, rng in enumerate(rngs):
            if t >= next_step[i]:
                ref[i] = rng.uniform(-1.5, 1.5, 3) * yaw_on
                thrust[i] = hover * rng.uniform(0.8, 1.25)
                next_step[i] = t + rng.uniform(0.3, 0.9)
        if k % 10 == 0:  # the rate loop at 100 Hz, commands held in between
            Io = om * inertia
            gyro = np.column_stack([om[:, 1] * Io[:, 2] - om[:, 2] * Io[:, 1],
                                    om[:, 2] * Io[:, 0] - om[:, 0] * Io[:, 2],
                                    om[:, 0] * Io[:, 1] - om[:, 1] * Io[:, 0]])
            tq = inertia * 12.0 * (ref - om) + gyro
            w2 = np.column_stack([thrust, tq]) @ Ainv.T
            w_cmd = np.sqrt(np.clip(w2, 20.0**2, 95.0**2))
        wrench = (w * w) @ A.T
        if k % every == 0:
            rec.append(np.concatenate([np.full((S, 1), t), om, np.zeros((S, 2)),
                                       wrench[:, :1] / tr["m"], w, w_cmd], axis=1))
        tq = wrench[:, 1:]
        k1 = deriv(om, tq)
        k2 = deriv(om + 0.5 * dt * k1, tq)
        k3 = deriv(om + 0.5 * dt * k2, tq)
        k4 = deriv(om + dt * k3, tq)
        om = om + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        w = w_cmd + (w - w_cmd) * decay
    rec = np.stack(rec, axis=1)  # (S, n, 15)
    logs = []
    for i, rng in enumerate(rngs):
        r = rec[i]
        n = r.shape[0]
        omega = r[:, 1:4] + GYRO * rng.standard_normal((n, 3))
        f = r[:, 4:7] + ACCEL * rng.standard_normal((n, 3))
        if frd:  # FRD body: y and z reversed; the motors are the same physical rotors
            omega = omega * np.array([1.0, -1.0, -1.0])
            f = f * np.array([1.0, -1.0, -1.0])
        logs.append(VehicleLog(r[:, 0], omega, f, r[:, 7:11], r[:, 11:15],
                               "FRD" if frd else "FLU", "independent"))
    return logs, tr


def independent_log(seed: int, duration: float = 60.0, **kw):
    """One flight of :func:`independent_logs`."""
    logs, tr = independent_logs([seed], duration, **kw)
    return logs[0], tr


def base_for(tr, **kw):
    return Vehicle.preset("benigno2015").replace(
        m=tr["m"], l=tr["l"], Izz=tr["Izz"], Jr=0.0, w_max=200.0, **kw)


def _load_example_script():
    """examples/make_vehicle_log.py's functions (run as a module, not as __main__)."""
    return SimpleNamespace(**runpy.run_path(str(ROOT / "examples" / "make_vehicle_log.py")))


def _close(fit, name, truth, tol):
    value = fit.estimates[name].value
    assert abs(value / truth - 1) < tol, f"{name} = {value:.6g}, truth {truth:.6g}"


def test_independent_model_60s_within_tolerances():
    """60 s with MEMS noise, an independent model: b within 2 %, Ixx, Iyy within 3 % (and d,
    motor_tau, d/Izz); the held-out rates predicted far better than the signal's spread."""
    log, tr = independent_log(1)
    fit = identify_vehicle(log, base_for(tr))
    _close(fit, "b", tr["b"], 0.02)
    _close(fit, "Ixx", tr["Ixx"], 0.03)
    _close(fit, "Iyy", tr["Iyy"], 0.03)
    _close(fit, "d", tr["d"], 0.03)
    _close(fit, "d_over_Izz", tr["d"] / tr["Izz"], 0.03)
    _close(fit, "motor_tau", tr["tau"], 0.03)
    assert set(fit.held) == {"Izz"} and "d/Izz" in fit.held["Izz"]
    assert fit.warnings == []
    v = fit.validation
    assert all(v["rms"][a] < 0.1 * v["signal_rms"][a] for a in "pqr"), v


def test_noisy_rotor_speeds_do_not_bias_the_fit():
    """Noise on the logged speeds (0.5 rad/s on about 60) is an error in the regressors:
    the instrumental-variable fits keep b, Ixx, Iyy, d within their tolerances and motor_tau
    within 5 % (plain least squares biases Ixx high and motor_tau low: docs/identification.md
    measured 20 % and 70 % at 1 rad/s)."""
    log, tr = independent_log(1)
    rng = np.random.default_rng(12)
    noisy = VehicleLog(log.t, log.omega, log.f, log.w + 0.5 * rng.standard_normal(log.w.shape),
                       log.w_cmd)
    fit = identify_vehicle(noisy, base_for(tr))
    for name, key, tol in (("b", "b", 0.02), ("Ixx", "Ixx", 0.03), ("Iyy", "Iyy", 0.03),
                           ("d", "d", 0.03), ("motor_tau", "tau", 0.05)):
        _close(fit, name, tr[key], tol)


def test_quadlab_plant_60s_within_tolerances():
    """The same on quadlab's own plant (the compiled quaternion plant, the rotors with lag
    and their gyroscopic torque), flown by examples/make_vehicle_log.py's controller."""
    mk = _load_example_script()
    truth = mk.truth_vehicle()
    log = mk.plant_log(seed=7, duration=60.0, rate=200.0)
    fit = identify_vehicle(log, Vehicle.preset("benigno2015"))
    for name, tol in (("b", 0.02), ("Ixx", 0.03), ("Iyy", 0.03), ("d", 0.03),
                      ("motor_tau", 0.03)):
        _close(fit, name, getattr(truth, name), tol)
    assert fit.vehicle.Izz == truth.Izz and fit.vehicle.m == truth.m
    v = fit.validation
    assert all(v["rms"][a] < v["rms_base"][a] for a in "pqr"), v


def test_intervals_cover_the_truth_at_their_rate_over_seeds():
    """40 short (12 s) logs with different seeds: the 95 % intervals of b, Ixx, Iyy and d
    hold the truth at a rate inside the binomial band of 95 %, and the errors are about one
    standard error (neither optimistic nor padded)."""
    logs, tr = independent_logs(range(100, 140), 12.0)
    truth = {"b": tr["b"], "Ixx": tr["Ixx"], "Iyy": tr["Iyy"], "d": tr["d"]}
    hits, z = 0, []
    for log in logs:
        fit = identify_vehicle(log, base_for(tr))
        for name, value in truth.items():
            e = fit.estimates[name]
            hits += e.ci95[0] <= value <= e.ci95[1]
            z.append((e.value - value) / e.stderr)
    n = len(z)
    lo = stats.binom.ppf(0.001, n, 0.95)
    assert lo <= hits <= n, f"{hits} of {n} intervals hold the truth"
    assert 0.6 < float(np.std(z)) < 1.4, np.std(z)


def test_frd_log_gives_the_same_vehicle():
    """The same flight written in FRD (y and z reversed) identifies the same vehicle."""
    log, tr = independent_log(3, 20.0)
    frd, _ = independent_log(3, 20.0, frd=True)
    a = identify_vehicle(log, base_for(tr)).estimates
    b = identify_vehicle(frd, base_for(tr)).estimates
    for name in ("b", "Ixx", "Iyy", "d"):
        assert b[name].value == pytest.approx(a[name].value, rel=1e-9)
    with pytest.raises(IdentificationError, match="frame"):
        identify_vehicle(VehicleLog(frd.t, frd.omega, frd.f, frd.w, None, "FLU", "x"),
                         base_for(tr))


def test_hold_d_fits_izz_and_says_which_was_held():
    log, tr = independent_log(4, 20.0)
    fit = identify_vehicle(log, base_for(tr, d=tr["d"]), hold="d")
    _close(fit, "Izz", tr["Izz"], 0.03)
    assert "d" not in fit.estimates and "d/Izz" in fit.held["d"]


def test_speeds_held_from_a_slower_telemetry_are_a_warning():
    log, tr = independent_log(5, 15.0)
    held = log.w[(np.arange(log.t.size) // 4) * 4]  # 50 Hz telemetry in a 200 Hz log
    fit = identify_vehicle(VehicleLog(log.t, log.omega, log.f, held, None), base_for(tr))
    assert any("logged slower than the gyro" in w for w in fit.warnings), fit.warnings
    fit = identify_vehicle(log, base_for(tr))
    assert not any("slower" in w for w in fit.warnings)


def test_no_yaw_excitation_warns_naming_what_to_fly():
    log, tr = independent_log(5, 15.0, yaw=False)
    fit = identify_vehicle(log, base_for(tr))
    assert any("d/Izz" in w and "yaw" in w for w in fit.warnings), fit.warnings


# ------------------------------------------------------------------ the command line
def _run(args, tmp_path):
    from click.testing import CliRunner

    from quadlab.cli import cli

    return CliRunner().invoke(cli, args, catch_exceptions=False)


def test_cli_log_to_vehicle_to_simulate(tmp_path):
    """identify vehicle on the shipped example, then simulate flies the vehicle written."""
    out = tmp_path / "v.toml"
    res = _run(["identify", "vehicle", str(ROOT / "examples" / "vehicle_log.csv"),
                "--vehicle", "benigno2015", "--out", str(out)], tmp_path)
    assert res.exit_code == 0, res.output
    assert "validation on" in res.output and "held:" in res.output
    side = json.loads(out.with_suffix(".json").read_text())
    for name in ("b", "Ixx", "Iyy", "d", "motor_tau"):
        e = side["estimates"][name]
        assert e["ci95"][0] < e["value"] < e["ci95"][1]
    assert out.with_suffix(".png").stat().st_size > 1000
    v = Vehicle.from_toml(out)
    mk = _load_example_script()
    truth = mk.truth_vehicle()
    assert abs(v.b / truth.b - 1) < 0.02 and abs(v.Ixx / truth.Ixx - 1) < 0.03
    res = _run(["simulate", "--vehicle", str(out), "--no-figures", "--experiment", "z-step",
                "--out", str(tmp_path / "sim")], tmp_path)
    assert res.exit_code == 0, res.output


def test_shipped_example_log_is_what_its_script_writes(tmp_path):
    """examples/make_vehicle_log.py writes examples/vehicle_log.csv, byte for byte."""
    mk = _load_example_script()
    path = mk.main(tmp_path / "log.csv")
    assert path.read_text() == (ROOT / "examples" / "vehicle_log.csv").read_text()


DOC = ROOT / "docs" / "identification.md"


def test_documented_vehicle_commands_run_chained(tmp_path, monkeypatch, capsys):
    """docs/identification.md's flight-log block, run as a user chains it (the tune search
    cut to a few generations for the test); the estimates the page quotes are printed."""
    from quadlab.cli import main

    (tmp_path / "examples").symlink_to(ROOT / "examples")
    monkeypatch.chdir(tmp_path)
    text = DOC.read_text(encoding="utf-8")
    section = text[text.index("## The whole vehicle from a flight log"):]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    commands = [shlex.split(line) for line in block.splitlines() if line.startswith("quadlab ")]
    assert [c[1] for c in commands] == ["identify", "simulate", "tune", "simulate"]
    for args in commands:
        if args[1] == "tune":
            args += ["--maxiter", "3", "--population", "8", "--uncertainty", "none"]
        assert main(args[1:]) in ((0, 3) if args[1] == "tune" else (0,)), args
    out = capsys.readouterr().out
    for name in ("b ", "Ixx ", "Iyy ", "d_over_Izz ", "d ", "motor_tau ", "p: RMS", "q: RMS",
                 "r: RMS"):
        line = next(ln for ln in out.splitlines() if ln.strip().startswith(name))
        assert line.strip() in section, line
    assert (tmp_path / "identified-gains.toml").exists()
    assert json.loads((tmp_path / "identified-tuned" / "run.json").read_text())


def _write(tmp_path, log, name="log.csv"):
    return write_vehicle_log(log, tmp_path / name)


def _shift_time(line, by):
    t, rest = line.split(",", 1)
    return f"{float(t) + by:.6g},{rest}"


def _bad(tmp_path, edit):
    log, _ = independent_log(6, 8.0, rate=100.0)
    path = _write(tmp_path, log)
    lines = path.read_text().splitlines()
    lines = edit(lines)
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda ls: [ls[0].replace(",w3,", ",w3x,")] + ls[1:], r"no column 'w3'.*--speed-columns"),
    (lambda ls: ls[:50] + [ls[52]] + ls[51:], r"row 52, column 't': time must increase"),
    (lambda ls: ls[:30] + [ls[30].replace(ls[30].split(",")[2], "nan", 1)] + ls[31:],
     r"row 31, column 'q': not a number"),
    (lambda ls: ls[:300], r"too short"),
    (lambda ls: ls[:80] + [_shift_time(line, 0.01) for line in ls[80:]],
     r"row 81, column 't': the sample interval .* a gap"),
])
def test_bad_logs_exit_2_naming_row_and_column(tmp_path, edit, message):
    path = _bad(tmp_path, edit)
    res = _run(["identify", "vehicle", str(path), "--vehicle", "benigno2015", "--out",
                str(tmp_path / "v.toml")], tmp_path)
    assert res.exit_code == 2, res.output
    assert re.search(message, res.output), res.output
    assert not (tmp_path / "v.toml").exists()


def test_constant_and_saturated_motors_exit_2(tmp_path):
    log, _ = independent_log(6, 8.0, rate=100.0)
    w = log.w.copy()
    w[:, 1] = 60.0
    path = _write(tmp_path, VehicleLog(log.t, log.omega, log.f, w, None))
    with pytest.raises(IdentificationError, match=r"column 'w2' \(motor 2\) is constant"):
        read_vehicle_log(path)
    w = log.w.copy()
    w[:, 3] = np.minimum(w[:, 3], np.quantile(w[:, 3], 0.6))  # 40 % of the rows at the top
    path = _write(tmp_path, VehicleLog(log.t, log.omega, log.f, w, None))
    res = _run(["identify", "vehicle", str(path), "--vehicle", "benigno2015", "--out",
                str(tmp_path / "v.toml")], tmp_path)
    assert res.exit_code == 2
    assert re.search(r"column 'w4' \(motor 4\) sits at its highest speed .* \(from row \d+\): "
                     "saturated", res.output), res.output


def test_column_mapping_and_units(tmp_path):
    """Other names and units (deg/s, g, rpm) read as the defaults do."""
    log, tr = independent_log(8, 10.0, rate=100.0)
    rpm = 60 / (2 * math.pi)
    names = ["time", "gx", "gy", "gz", "fx", "fy", "fz", "m1", "m2", "m3", "m4"]
    block = np.column_stack([log.t, np.degrees(log.omega), log.f / 9.80665, log.w * rpm])
    path = tmp_path / "mapped.csv"
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in row)
                                                       for row in block) + "\n")
    out = tmp_path / "v.toml"
    res = _run(["identify", "vehicle", str(path), "--vehicle", "benigno2015", "--out",
                str(out), "--time-column", "time", "--rate-columns", "gx,gy,gz",
                "--accel-columns", "fx,fy,fz", "--speed-columns", "m1,m2,m3,m4",
                "--rate-unit", "deg/s", "--accel-unit", "g", "--speed-unit", "rpm"], tmp_path)
    assert res.exit_code == 0, res.output
    ref = identify_vehicle(read_vehicle_log(_write(tmp_path, log)),
                           Vehicle.preset("benigno2015"))
    assert Vehicle.from_toml(out).Ixx == pytest.approx(ref.vehicle.Ixx, rel=1e-5)
    res = _run(["identify", "vehicle", str(path), "--vehicle", "benigno2015",
                "--rate-columns", "gx,gy"], tmp_path)
    assert res.exit_code == 2 and "3 comma-separated" in res.output


def test_header_units_signed_speeds_and_jitter(tmp_path):
    """Headers "p (deg/s)" give their unit; a speed column negative throughout (a signed
    spin) is its magnitude; a jittered clock is resampled (each with a note), and a gap in
    time is an error naming the row."""
    fine, _ = independent_log(9, 10.0, rate=1000.0)
    base = Vehicle.preset("benigno2015")

    def rows(k):
        return VehicleLog(fine.t[k], fine.omega[k], fine.f[k], fine.w[k], None)

    regular = np.arange(10, fine.t.size - 10, 10)
    ref = identify_vehicle(read_vehicle_log(_write(tmp_path, rows(regular))), base)
    rng = np.random.default_rng(0)
    log = rows(regular + rng.integers(-2, 3, regular.size))  # 100 Hz, 20 % jitter
    t = log.t.copy()
    names = ["t", "p (deg/s)", "q (deg/s)", "r (deg/s)", "ax", "ay", "az", "w1", "w2 (rpm)",
             "w3", "w4"]
    w = log.w.copy()
    w[:, 1] *= -60 / (2 * math.pi)
    block = np.column_stack([t, np.degrees(log.omega), log.f, w])
    path = tmp_path / "headers.csv"
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in row)
                                                       for row in block) + "\n")
    read = read_vehicle_log(path)
    assert any("resampled" in n for n in read.notes)
    assert any("'w2'" in n and "magnitude" in n for n in read.notes)
    fit = identify_vehicle(read, base)
    for name in ("b", "Ixx", "Iyy", "d"):
        assert fit.estimates[name].value == pytest.approx(ref.estimates[name].value, rel=0.02)
    t[100:] += 0.05  # a gap of 5 samples after row 101
    block[:, 0] = t
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in row)
                                                       for row in block) + "\n")
    with pytest.raises(IdentificationError, match=r"row 102, column 't'.*gap"):
        read_vehicle_log(path)


# ------------------------------------------------------------------ PX4 ULog
PX4_LOG = Path("/work/shared/data/px4/sample_px4_events.ulg")


@pytest.mark.skipif(not PX4_LOG.exists(), reason="the real PX4 log (pyulog's test data) is "
                    "not on this machine")
def test_real_px4_log_is_read_and_refused_naming_what_it_lacks():
    pytest.importorskip("pyulog")
    from quadlab.identify.ulog import read_ulog

    # esc_status at 4 Hz (and zero rpm: SITL), actuator_motors and actuator_outputs at 10 Hz
    with pytest.raises(IdentificationError, match=r"esc_status .* at 4.\d* Hz; actuator_motors "
                       r".* at 10 Hz; actuator_outputs .* at 10 Hz.*50 Hz"):
        read_ulog(PX4_LOG, Vehicle.preset("crazyflie2"))
    with pytest.raises(IdentificationError, match=r"do not match the base vehicle's '\+'"):
        read_ulog(PX4_LOG, Vehicle.preset("benigno2015"))


def test_px4_motor_order_from_the_allocation_parameters():
    """PX4 quad-x (1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW) onto
    quadlab's "x" numbering (1 front-left CW, 2 rear-left CCW, 3 rear-right CW, 4 front-right
    CCW), from CA_ROTORi_PX/PY/KM (FRD positions; KM > 0 counter-clockwise)."""
    from quadlab.identify.ulog import motor_order

    params = {"CA_ROTOR_COUNT": 4}
    for i, (px, py, km) in enumerate(((0.15, 0.245, 0.05), (-0.15, -0.1875, 0.05),
                                      (0.15, -0.245, -0.05), (-0.15, 0.1875, -0.05))):
        params.update({f"CA_ROTOR{i}_PX": px, f"CA_ROTOR{i}_PY": py, f"CA_ROTOR{i}_KM": km})
    order, _ = motor_order(params, Vehicle.preset("crazyflie2"), "log")
    assert [i + 1 for i in order] == [3, 2, 4, 1]
    order, how = motor_order({}, Vehicle.preset("crazyflie2"), "log")
    assert [i + 1 for i in order] == [3, 2, 4, 1] and "quad-x" in how
    params["CA_ROTOR0_KM"] = -0.05
    with pytest.raises(IdentificationError, match="spin"):
        motor_order(params, Vehicle.preset("crazyflie2"), "log")


def _ulog_message(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _ulog_param(name: str, value) -> bytes:
    """A ULog parameter message (in the definitions: the log's initial parameters)."""
    key = (f"float {name}" if isinstance(value, float) else f"int32_t {name}").encode()
    raw = struct.pack("<f" if isinstance(value, float) else "<i", value)
    return _ulog_message("P", bytes([len(key)]) + key + raw)


#: The top speed of the rotors for the logs of motor commands (rad/s): above the
#: independent model's highest command (95 rad/s).
W_MAX = 100.0


def write_ulog(path: Path, log: VehicleLog, px4_index: list[int], rotors: str = "esc",
               params: dict | None = None, thrust_model: float | None = None) -> Path:
    """A minimal ULog (the file format of PX4's logger: header, flag bits, formats,
    parameters, subscriptions, data) with sensor_combined and the rotors as ``rotors``:
    ``"esc"`` (esc_status: quadlab motor k's speed goes to ESC px4_index[k] (0-based), in
    rpm), ``"motors"`` (actuator_motors: each rotor's thrust share (w_cmd / W_MAX)^2),
    ``"outputs"`` (actuator_outputs: that share through PX4's thrust model with
    THR_MDL_FAC (or ``thrust_model``), onto PWM_MAIN_MIN1..MAX1, rounded to the
    microsecond) or ``"none"``."""
    params = dict(params or {})
    us = np.round(log.t * 1e6).astype(np.uint64) + np.uint64(1_000_000)
    px4 = np.zeros((log.t.size, 4))
    for k, i in enumerate(px4_index):
        px4[:, i] = (log.w[:, k] * 60 / (2 * math.pi) if rotors == "esc"
                     else (log.w_cmd[:, k] / W_MAX) ** 2)
    if rotors == "outputs":  # invert rel = (1 - f) x + f x^2 as PX4's output stage does
        f = params.get("THR_MDL_FAC", 0.0) if thrust_model is None else thrust_model
        x = (px4 if f == 0 else
             (-(1 - f) + np.sqrt((1 - f) ** 2 + 4 * f * px4)) / (2 * f))
        px4 = np.round(params.get("PWM_MAIN_MIN1", 1000)
                       + (params.get("PWM_MAIN_MAX1", 2000) - params.get("PWM_MAIN_MIN1", 1000))
                       * x)
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    out += _ulog_message("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    out += _ulog_message("F", b"sensor_combined:uint64_t timestamp;float[3] gyro_rad;"
                         b"uint32_t gyro_integral_dt;int32_t accelerometer_timestamp_relative;"
                         b"float[3] accelerometer_m_s2;")
    topic, fmt = {
        "esc": (b"esc_status", b"esc_status:uint64_t timestamp;uint8_t esc_count;"
                b"esc_report[4] esc;"),
        "motors": (b"actuator_motors", b"actuator_motors:uint64_t timestamp;"
                   b"float[12] control;"),
        "outputs": (b"actuator_outputs", b"actuator_outputs:uint64_t timestamp;"
                    b"uint32_t noutputs;float[16] output;"),
        "none": (b"", b"")}[rotors]
    if rotors == "esc":
        out += _ulog_message("F", b"esc_report:uint64_t timestamp;int32_t esc_rpm;")
    if fmt:
        out += _ulog_message("F", fmt)
    for name, value in params.items():
        out += _ulog_param(name, value)
    out += _ulog_message("A", struct.pack("<BH", 0, 1) + b"sensor_combined")
    if topic:
        out += _ulog_message("A", struct.pack("<BH", 0, 2) + topic)
    nan4 = [math.nan] * 8
    for j in range(log.t.size):
        sc = struct.pack("<Q3fIi3f", int(us[j]), *log.omega[j], 5000, 0, *log.f[j])
        out += _ulog_message("D", struct.pack("<H", 1) + sc)
        if rotors == "esc":
            rec = struct.pack("<QB", int(us[j]), 4) + b"".join(
                struct.pack("<Qi", int(us[j]), int(round(px4[j, i]))) for i in range(4))
        elif rotors == "motors":
            rec = struct.pack("<Q12f", int(us[j]), *px4[j], *nan4)
        elif rotors == "outputs":
            rec = struct.pack("<QI16f", int(us[j]), 16, *px4[j], *([900.0] * 12))
        else:
            continue
        out += _ulog_message("D", struct.pack("<H", 2) + rec)
    path.write_bytes(bytes(out))
    return path


def test_synthetic_px4_ulog_identifies_the_vehicle(tmp_path):
    """A ULog written here (FRD, PX4's quad-x motor order, no allocation parameters: the
    default order) from the independent model's "x" quadrotor: read through pyulog and
    identified as the CSV is, within the same tolerances."""
    pytest.importorskip("pyulog")
    from quadlab.identify.ulog import read_ulog

    (log,), tr = independent_logs([11], 60.0, frd=True, layout="x")
    path = write_ulog(tmp_path / "flight.ulg", log, [i - 1 for i in PX4_QUAD_X])
    base = base_for(tr, layout="x")
    read = read_ulog(path, base)
    assert read.frame == "FRD" and read.w_cmd is None
    assert any("quad-x" in n for n in read.notes)
    fit = identify_vehicle(read, base)
    for name, tol in (("b", 0.02), ("Ixx", 0.03), ("Iyy", 0.03), ("d", 0.03)):
        _close(fit, name, tr[name], tol)
    base_file = tmp_path / "base.toml"
    base_file.write_text("\n".join(f"{k} = {json.dumps(v)}" for k, v in base.to_dict().items()))
    out = tmp_path / "v.toml"
    res = _run(["identify", "vehicle", str(path), "--vehicle", str(base_file), "--out",
                str(out)], tmp_path)
    assert res.exit_code == 0, res.output
    assert Vehicle.from_toml(out).Ixx == pytest.approx(fit.vehicle.Ixx, rel=1e-9)
    path.write_bytes(b"not a ulog")
    with pytest.raises(IdentificationError, match="not a readable ULog"):
        read_ulog(path, base)


def test_ulog_airborne_span_is_the_longest_unlanded_one():
    from quadlab.identify.ulog import _airborne

    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    assert _airborne(t, np.array([1, 0, 0, 1, 0]), 0.0, 4.5, "log") == (1.0, 3.0)
    assert _airborne(t, np.array([1, 0, 1, 1, 0]), 0.5, 9.0, "log") == (4.0, 9.0)
    with pytest.raises(IdentificationError, match="never left the ground"):
        _airborne(t, np.ones(5), 0.0, 4.0, "log")


PX4_OUTPUT_PARAMS = {"THR_MDL_FAC": 0.3, **{f"PWM_MAIN_{e}{n}": v for n in range(1, 5)
                                            for e, v in (("MIN", 1000), ("MAX", 2000))},
                     **{f"PWM_MAIN_FUNC{n}": 100 + n for n in range(1, 5)}}


@pytest.mark.parametrize("rotors, params", [("outputs", PX4_OUTPUT_PARAMS), ("motors", {})])
def test_px4_ulog_of_motor_commands_identifies_the_vehicle(tmp_path, rotors, params):
    """No esc_status: the motor commands (actuator_outputs: PWM 1000-2000 through
    THR_MDL_FAC = 0.3; or actuator_motors, the normalised thrusts) of the independent model's
    "x" quadrotor give the full thrust T_max = b w_max^2, and b with the base's w_max, Ixx
    and Iyy within the tolerances of measured speeds; motor_tau is held (from the base)."""
    pytest.importorskip("pyulog")
    from quadlab.identify.ulog import read_ulog

    (log,), tr = independent_logs([11], 60.0, frd=True, layout="x")
    path = write_ulog(tmp_path / "flight.ulg", log, [i - 1 for i in PX4_QUAD_X], rotors,
                      params)
    base = base_for(tr, layout="x").replace(w_max=W_MAX, motor_tau=tr["tau"])
    read = read_ulog(path, base)
    assert read.speeds_from_commands and read.w_cmd is None
    topic = {"outputs": "actuator_outputs", "motors": "actuator_motors"}[rotors]
    assert any(topic in n for n in read.notes)
    if rotors == "outputs":
        assert any("THR_MDL_FAC f = 0.3" in n for n in read.notes)
    fit = identify_vehicle(read, base)
    _close(fit, "T_max", tr["b"] * W_MAX**2, 0.02)
    for name, tol in (("b", 0.02), ("Ixx", 0.03), ("Iyy", 0.03), ("d", 0.03)):
        _close(fit, name, tr[name], tol)
    assert "motor_tau" not in fit.estimates and "not identifiable" in fit.held["motor_tau"]
    assert "w_max" in fit.held
    lo, hi = fit.estimates["T_max"].ci95
    assert lo < fit.estimates["T_max"].value < hi
    if rotors == "outputs":  # the thrust model matters: the same PWM read as linear
        linear = write_ulog(tmp_path / "linear.ulg", log, [i - 1 for i in PX4_QUAD_X],
                            rotors, {**params, "THR_MDL_FAC": 0.0}, thrust_model=0.3)
        off = identify_vehicle(read_ulog(linear, base), base).estimates["b"].value
        assert abs(off / tr["b"] - 1) > 0.05
        res = _run(["identify", "vehicle", str(path), "--vehicle",
                    str(_base_file(tmp_path, base)), "--out", str(tmp_path / "v.toml")],
                   tmp_path)
        assert res.exit_code == 0, res.output
        assert "T_max" in res.output and "held: " in res.output


def _base_file(tmp_path, base):
    f = tmp_path / "base.toml"
    f.write_text("\n".join(f"{k} = {json.dumps(v)}" for k, v in base.to_dict().items()))
    return f


def test_px4_ulog_outputs_need_their_range_and_a_w_max(tmp_path):
    pytest.importorskip("pyulog")
    from quadlab.identify.ulog import read_ulog

    (log,), tr = independent_logs([12], 6.0, frd=True, layout="x")
    order = [i - 1 for i in PX4_QUAD_X]
    base = base_for(tr, layout="x").replace(w_max=W_MAX)
    no_range = {k: v for k, v in PX4_OUTPUT_PARAMS.items() if "FUNC" in k}
    path = write_ulog(tmp_path / "a.ulg", log, order, "outputs", no_range)
    with pytest.raises(IdentificationError, match=r"PWM range of output 3 .*PWM_MAIN_MIN3"):
        read_ulog(path, base)
    path = write_ulog(tmp_path / "b.ulg", log, order, "motors")
    with pytest.raises(IdentificationError, match=r"actuator_motors.*no w_max"):
        read_ulog(path, base.replace(w_max=math.inf))
    zero_lag = base.replace(motor_tau=0.0)
    fit = identify_vehicle(read_ulog(path, zero_lag), zero_lag)
    assert any("motor_tau is 0" in w for w in fit.warnings)
    path = write_ulog(tmp_path / "c.ulg", log, order, "none")
    with pytest.raises(IdentificationError, match=r"no esc_status .*no actuator_motors or "
                       r"actuator_outputs"):
        read_ulog(path, base)


def test_pwm_range_from_per_output_global_or_old_parameters():
    from quadlab.identify.ulog import pwm_range

    assert pwm_range({"PWM_MAIN_MIN2": 1100, "PWM_MAIN_MAX2": 1900}, 2) == (1100, 1900)
    assert pwm_range({"PWM_MAIN_MIN2": -1, "PWM_MAIN_MAX2": -1, "PWM_MAIN_MIN": 1075,
                      "PWM_MAIN_MAX": 1950}, 2) == (1075, 1950)
    assert pwm_range({"PWM_MIN": 1000, "PWM_MAX": 2000}, 1) == (1000, 2000)
    assert pwm_range({"PWM_MAIN_MIN1": 1000}, 1) is None
