"""The MAVLink lockstep bridge, over loopback only."""

import importlib.util
import socket
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from quadlab import load_scenarios, simulate  # noqa: E402
from quadlab.cli import main  # noqa: E402
from quadlab.controllers.cascade import CascadePID  # noqa: E402
from quadlab.deploy.sitl import (  # noqa: E402
    HOME,
    BridgeTimeout,
    MavlinkBridge,
    bridge_sensors,
    geodetic_to_ned,
    ned_to_geodetic,
    outputs_to_rotor_speeds,
    rotor_speeds_to_outputs,
)
from quadlab.frames import enu_to_ned_state, euler_rates_matrix, euler_to_quaternion  # noqa: E402
from quadlab.mixer import Mixer  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("mavlink_autopilot",
                                              ROOT / "examples" / "mavlink_autopilot.py")
autopilot = importlib.util.module_from_spec(spec)
spec.loader.exec_module(autopilot)


def experiment(name, duration=4.0):
    sc = [s for s in load_scenarios("thesis", {"actuators": {"model": "rotors"}})
          if s.name == name][0]
    return replace(sc, config=replace(sc.config, duration=duration))


def strict_bridge(sc, **kw):
    """A bridge that waits for an answer from the first message on (the example autopilot
    answers at once), stepped at the scenario's control rate."""
    # 60 s: the example autopilot's first step may compile the cascade's kernels (a cold cache)
    kw = {"connect_timeout": 60, "reply_timeout": 60, **kw}
    return MavlinkBridge(sc.vehicle, sc.frame, port=0, imu_hz=sc.config.control_hz,
                         stream_until_answer=False, **kw)


def through_bridge(sc, controller=None):
    bridge = strict_bridge(sc)
    port = bridge.listen()
    steps = []
    th = threading.Thread(target=lambda: steps.append(
        autopilot.fly(sc, port, controller=controller)), daemon=True)
    th.start()
    try:
        res = simulate(sc, controller=bridge)
    finally:
        bridge.close()
    th.join(10)
    return res, steps[0], bridge


class QuantisedPID:
    """The cascade fed the state as HIL_STATE_QUATERNION's fields carry it (degE7, mm, cm/s,
    float32), and its outputs as HIL_ACTUATOR_CONTROLS carries them (float32)."""

    def __init__(self, sc):
        self.sc = sc
        self.pid = CascadePID(sc.controller, sc.vehicle, sc.frame)
        self.mixer = Mixer(sc.vehicle, sc.frame)
        self.mav = mavlink.MAVLink(None)

    def reset(self):
        self.pid.reset()

    def step(self, t, x, ref):
        xn = enu_to_ned_state(x)
        om = euler_rates_matrix(xn[6], xn[8]) @ xn[[7, 9, 11]]
        lat, lon, alt = ned_to_geodetic(xn[0], xn[2], xn[4])
        q = euler_to_quaternion(xn[6], xn[8], xn[10])
        msg = mavlink.MAVLink_hil_state_quaternion_message(
            0, [float(c) for c in q], *(float(o) for o in om), round(lat * 1e7),
            round(lon * 1e7), round(alt * 1e3), round(xn[1] * 100), round(xn[3] * 100),
            round(xn[5] * 100), 0, 0, 0, 0, 0)
        msg = self.mav.parse_char(msg.pack(self.mav))
        u = self.pid.step(t, autopilot.state_from(msg, "ENU"), ref)
        w, _ = self.mixer.rotor_speeds(u)
        c = np.float32(rotor_speeds_to_outputs(w, self.sc.vehicle))
        w = outputs_to_rotor_speeds(c, self.sc.vehicle)
        return self.mixer.matrix @ (w * w)


def test_position_flight_through_the_bridge_is_the_simulation():
    """Lockstep, frames, timing and the actuator map: the flight through MAVLink equals the
    in-process flight of the same controller fed the same (MAVLink-quantised) state."""
    sc = experiment("position")
    res, steps, bridge = through_bridge(sc)
    assert res.ok and steps == sc.config.n_ctrl
    same = simulate(sc, controller=QuantisedPID(sc))
    np.testing.assert_array_equal(res.x, same.x)
    exact = simulate(sc)
    # against exact measurements: the HIL fields' resolution (1e-7 deg = 1.1 cm, 1 cm/s) is
    # the noise, and the thesis position loop's derivative (N = 100 rad/s) amplifies each
    # 1.1 cm step into a tilt kick of about 0.2 rad: 0.2 m apart after 4 s (a frame or sign error
    # would be metres)
    assert np.abs(res.x[-1, [0, 2, 4]] - exact.x[-1, [0, 2, 4]]).max() < 0.3


def test_altitude_step_through_the_bridge_is_within_the_fields_resolution():
    sc = experiment("z-step", 3.0)
    res, _, _ = through_bridge(sc)
    exact = simulate(sc)
    assert res.ok
    assert np.abs(res.x[:, 4] - exact.x[:, 4]).max() < 2e-3  # altitude travels in mm


def test_exported_c_controller_behind_the_endpoint(tmp_path):
    import shutil

    if shutil.which("cc") is None:
        pytest.skip("no C compiler")
    from quadlab.deploy.export_c import CController, export_c

    sc = experiment("position", 2.0)
    export_c(sc, tmp_path)
    c_run, _, _ = through_bridge(sc, controller=CController(tmp_path))
    py_run, _, _ = through_bridge(sc)
    np.testing.assert_array_equal(c_run.x, py_run.x)


def test_sensor_messages_at_rest():
    sc = experiment("z-step", 0.05)
    bridge = strict_bridge(sc, connect_timeout=5, reply_timeout=5)
    port = bridge.listen()
    got = []

    def listen_and_hover():
        sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        mav = mavlink.MAVLink(None)
        w0 = sc.vehicle.hover_rotor_speed
        c = list(rotor_speeds_to_outputs(np.full(4, w0), sc.vehicle)) + [0.0] * 12
        try:
            while True:
                data = sock.recv(65536)
                if not data:
                    return
                for msg in mav.parse_buffer(data) or []:
                    got.append(msg)
                    if msg.get_type() == "HIL_STATE_QUATERNION":
                        sock.sendall(mavlink.MAVLink_hil_actuator_controls_message(
                            msg.time_usec, c, 0, 0).pack(mav))
        finally:
            sock.close()

    th = threading.Thread(target=listen_and_hover, daemon=True)
    th.start()
    try:
        res = simulate(sc, controller=bridge)
    finally:
        bridge.close()
    th.join(5)
    assert res.ok
    sensors = [m for m in got if m.get_type() == "HIL_SENSOR"]
    gps = [m for m in got if m.get_type() == "HIL_GPS"]
    assert len(sensors) == sc.config.n_ctrl and gps
    times = [m.time_usec for m in sensors]
    assert all(b > a for a, b in zip(times, times[1:]))  # every message newer
    acc = np.array([[m.xacc, m.yacc, m.zacc] for m in sensors])
    assert np.abs(acc.mean(axis=0) - [0.0, 0.0, -sc.vehicle.g]).max() < 0.05  # FRD: -g on z
    expected_p = 1013.25 * (1 - 2.25577e-5 * HOME[2]) ** 5.25588
    assert np.mean([m.abs_pressure for m in sensors]) == pytest.approx(expected_p, abs=0.1)
    assert gps[0].fix_type == 3 and abs(gps[0].lat * 1e-7 - HOME[0]) < 1e-5


def test_geodetic_and_actuator_maps_invert():
    import math

    for n, e, d in ((0.0, 0.0, 0.0), (120.5, -33.2, -15.0), (-2000.0, 1500.0, 3.0),
                    (3000.0, 0.0, 0.0)):
        lat, lon, alt = ned_to_geodetic(n, e, d)
        back = geodetic_to_ned(lat, lon, alt)
        np.testing.assert_allclose(back, (n, e, d), atol=1e-6)
        # azimuthal equidistant: the great-circle distance from home is the planar distance
        la0, lo0, la, lo = map(math.radians, (HOME[0], HOME[1], lat, lon))
        hav = math.sin((la - la0) / 2) ** 2 + math.cos(la0) * math.cos(la) * math.sin(
            (lo - lo0) / 2) ** 2
        assert 2 * 6371000.0 * math.asin(math.sqrt(hav)) == pytest.approx(math.hypot(n, e),
                                                                         abs=1e-6)
    v = load_scenarios("thesis")[0].vehicle
    np.testing.assert_allclose(outputs_to_rotor_speeds([0, 1, 0.5, 0], v),
                               [v.w_min, v.w_max, np.sqrt(0.5 * (v.w_max**2 + v.w_min**2)),
                                v.w_min])
    w = np.array([10.0, 50.0, 70.0, 99.0])
    np.testing.assert_allclose(outputs_to_rotor_speeds(rotor_speeds_to_outputs(w, v), v), w)


def test_a_peer_that_never_connects_or_stops_answering_times_out(capsys, tmp_path):
    sc = experiment("z-step", 1.0)
    bridge = strict_bridge(sc, connect_timeout=0.5)
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="no autopilot connected") as info:
        simulate(sc, controller=bridge)
    assert isinstance(info.value, BridgeTimeout) or isinstance(info.value.__cause__,
                                                              BridgeTimeout)
    assert time.monotonic() - t0 < 5
    bridge.close()
    bridge = MavlinkBridge(sc.vehicle, sc.frame, port=0, imu_hz=sc.config.control_hz,
                           boot_timeout=0.5)  # PX4's protocol: streams, then gives up
    port = bridge.listen()
    silent = socket.create_connection(("127.0.0.1", port))
    try:
        with pytest.raises(RuntimeError, match="no HIL_ACTUATOR_CONTROLS within 0.5 s of "
                                               "streaming") as info:
            simulate(sc, controller=bridge)
        assert isinstance(info.value, BridgeTimeout) or isinstance(info.value.__cause__,
                                                              BridgeTimeout)
    finally:
        silent.close()
        bridge.close()
    out = tmp_path / "sitl"  # not the working directory: the output lock lives beside it
    code = main(["sitl", "--experiment", "z-step", "--port", "0", "--connect-timeout", "0.3",
                 "--out", str(out)])
    assert code == 4
    err = capsys.readouterr().err
    assert "no autopilot connected" in err and "Traceback" not in err


def test_documented_sitl_commands_run_together(tmp_path):
    """The docs' pair: the bridge in the background, the example autopilot in front."""
    import os
    import re
    import shlex
    import subprocess
    import sys

    doc = (ROOT / "docs" / "export.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```bash\n(.*?)```", doc, re.S)
    pair = [ln for ln in blocks[1].splitlines() if ln.strip()]
    assert pair[0].endswith("&") and pair[0].startswith("quadlab sitl")
    bindir = Path(sys.executable).parent
    env = {**os.environ, "MPLBACKEND": "Agg"}
    server = subprocess.Popen([str(bindir / "quadlab"), *shlex.split(pair[0][:-1])[1:]],
                              cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        client = subprocess.run([sys.executable, *shlex.split(pair[1])[1:]], cwd=ROOT,
                                env=env, capture_output=True, text=True, timeout=300)
        out, err = server.communicate(timeout=300)
    finally:
        server.kill()
    assert client.returncode == 0, client.stderr
    assert server.returncode == 0, err
    assert re.search(r"flew \d+ steps", client.stdout)
    assert "autopilot connected" in err and "flight ended" in out
    assert (tmp_path / "sitl-run" / "z-step.csv").exists()


def test_sensor_models_on_a_tilted_turning_state():
    """Specific force (the plant model's, under the last step's thrust), gyro and magnetometer
    in FRD, the quaternion body -> NED, on an ENU state that is tilted and turning."""
    from quadlab.frames import enu_to_ned_input, quaternion_matrix, rotation_matrix
    from quadlab.model import dynamics
    from quadlab.sensors import BaroModel, GpsModel, ImuModel, MagModel, Sensors

    v = load_scenarios("thesis")[0].vehicle
    quiet = Sensors(imu=ImuModel(250.0, 0, 0, 0, 0), gps=GpsModel(10.0, 0, 0),
                    baro=BaroModel(50.0, 0, 0), mag=MagModel(50.0, 0))
    bridge = MavlinkBridge(v, "ENU", sensors=quiet)
    a, b = socket.socketpair()
    bridge._conn, bridge._mav = a, mavlink.MAVLink(None)
    x = np.array([1.0, 2.0, -3.0, 0.5, 4.0, -1.0, 0.3, 0.2, -0.4, -0.1, 1.1, 0.7])
    bridge._u = np.array([14.0, 0.3, -0.2, 0.01])  # the thrust of the last step (ENU)
    xn = enu_to_ned_state(x)
    bridge._send_sensors(1.0, 1_000_001, x, xn)
    a.close()
    data = b.recv(65536)
    msgs = {m.get_type(): m for m in mavlink.MAVLink(None).parse_buffer(data)}
    R = rotation_matrix(xn[6], xn[8], xn[10])
    acc = dynamics(xn, enu_to_ned_input(bridge._u), v, "NED")[[1, 3, 5]]
    f = R.T @ (acc - np.array([0, 0, v.g]))
    assert abs(f[2] + 14.0 / v.m) < 1e-9 and abs(f[0]) < 1e-9  # thrust alone, along -z
    sens = msgs["HIL_SENSOR"]
    np.testing.assert_allclose([sens.xacc, sens.yacc, sens.zacc], f, rtol=1e-5, atol=1e-4)
    om = euler_rates_matrix(xn[6], xn[8]) @ xn[[7, 9, 11]]
    np.testing.assert_allclose([sens.xgyro, sens.ygyro, sens.zgyro], om, rtol=1e-6)
    mag = R.T @ np.array(quiet.mag.world_field("NED")) / 100.0  # gauss
    np.testing.assert_allclose([sens.xmag, sens.ymag, sens.zmag], mag, rtol=1e-6, atol=1e-7)
    assert sens.fields_updated == 0x1FFF & ~0x400  # the first sample: all but diff. pressure
    q = msgs["HIL_STATE_QUATERNION"].attitude_quaternion
    np.testing.assert_allclose(quaternion_matrix(q), R, atol=1e-6)  # body FRD -> NED


def _autopilot_server(port, mode):
    """A misbehaving autopilot: answers twice, resets the link or sends a corrupt frame."""
    sc = experiment("z-step", 1.0)
    pid = CascadePID(sc.controller, sc.vehicle, sc.frame)
    mixer = Mixer(sc.vehicle, sc.frame)
    sock = socket.create_connection(("127.0.0.1", port), timeout=60)
    mav = mavlink.MAVLink(None)
    try:
        while True:
            data = sock.recv(65536)
            if not data:
                return
            for msg in mav.parse_buffer(data) or []:
                if msg.get_type() != "HIL_STATE_QUATERNION":
                    continue
                t = msg.time_usec * 1e-6
                u = pid.step(t, autopilot.state_from(msg, "ENU"), sc.references.at(t))
                w, _ = mixer.rotor_speeds(u)
                c = list(rotor_speeds_to_outputs(w, sc.vehicle)) + [0.0] * 12
                stamp = 2**63 if mode == "future" else msg.time_usec
                frame = mavlink.MAVLink_hil_actuator_controls_message(stamp, c, 0, 0)
                packed = frame.pack(mav)
                if mode == "reset":
                    import struct

                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER,
                                    struct.pack("ii", 1, 0))
                    sock.close()
                    return
                if mode == "corrupt":
                    packed = packed[:-2] + bytes([packed[-2] ^ 0xFF, packed[-1]])
                sock.sendall(packed)
                if mode == "double":
                    sock.sendall(packed)
    except OSError:
        return
    finally:
        sock.close()


@pytest.mark.parametrize("mode, message", [("reset", "link broke|closed"),
                                           ("corrupt", "corrupt MAVLink frame"),
                                           ("future", "time_usec 9223372036854775808, .* "
                                                      "ahead: not an answer")])
def test_a_broken_or_corrupt_link_is_a_clear_error(mode, message):
    sc = experiment("z-step", 1.0)
    bridge = strict_bridge(sc)
    port = bridge.listen()
    threading.Thread(target=_autopilot_server, args=(port, mode), daemon=True).start()
    try:
        with pytest.raises(RuntimeError, match=message) as info:
            simulate(sc, controller=bridge)
    finally:
        bridge.close()
    assert isinstance(info.value.__cause__, BridgeTimeout)


def test_an_autopilot_that_answers_twice_does_not_fall_behind():
    sc = experiment("z-step", 1.0)
    bridge = strict_bridge(sc)
    port = bridge.listen()
    threading.Thread(target=_autopilot_server, args=(port, "double"), daemon=True).start()
    try:
        twice = simulate(sc, controller=bridge)
    finally:
        bridge.close()
    once, _, _ = through_bridge(sc)
    assert bridge.stale > 90  # every second answer dropped
    np.testing.assert_array_equal(twice.x, once.x)


# ------------------------------------------------ hostile settings (issue 27, family g)
@pytest.mark.parametrize("option", ["--connect-timeout", "--reply-timeout"])
@pytest.mark.parametrize("value", ["1e300", "1e6", "inf", "nan", "0", "-1"])
def test_timeouts_out_of_bounds_exit_2(tmp_path, capsys, option, value):
    code = main(["sitl", "--experiment", "z-step", "--port", "0", option, value,
                 "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert option in err and "internal error" not in err and "(0, 86400]" in err


@pytest.mark.parametrize("name", ["connect_timeout", "reply_timeout"])
@pytest.mark.parametrize("value", [1e300, float("inf"), 0.0, "10", None, True])
def test_bridge_timeouts_are_checked_in_the_api(name, value):
    from quadlab.errors import ArgumentError

    sc = experiment("z-step", 1.0)
    with pytest.raises(ArgumentError, match=name) as info:
        MavlinkBridge(sc.vehicle, sc.frame, port=0, **{name: value})
    assert info.value.argument == name


def test_an_unbounded_rotor_speed_is_refused_not_nan(tmp_path, capsys):
    from quadlab.errors import ArgumentError

    sc = experiment("z-step", 1.0)
    v = sc.vehicle.replace(w_max=float("inf"))
    with pytest.raises(ArgumentError, match="w_max must be finite") as info:
        MavlinkBridge(v, sc.frame, port=0)
    assert info.value.argument == "w_max"
    w = outputs_to_rotor_speeds(np.zeros(4), v)  # the map itself: no 0 * inf
    np.testing.assert_array_equal(w, np.full(4, v.w_min))
    preset = (ROOT / "src" / "quadlab" / "presets" / "benigno2015.toml").read_text()
    lines = [ln for ln in preset.splitlines() if not ln.startswith("w_max")]
    (tmp_path / "v.toml").write_text("\n".join(lines + ["w_max = inf"]) + "\n")
    path = tmp_path / "inf.toml"
    path.write_text('vehicle = { file = "v.toml" }\nduration = 1.0\n'
                    '[references]\nz = [[0.0, 1.0]]\n')
    code = main(["sitl", str(path), "--port", "0", "--connect-timeout", "0.3",
                 "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2 and "w_max" in err and "nan" not in err, err


@pytest.mark.parametrize("kwargs, name", [
    ({"vehicle": "abc"}, "vehicle"), ({"host": 5}, "host"), ({"port": "abc"}, "port"),
    ({"port": 70000}, "port"), ({"imu_hz": 0}, "imu_hz"), ({"imu_hz": float("nan")}, "imu_hz"),
    ({"sensors": "x"}, "sensors"),
    ({"imu_hz": 100.0, "sensors": bridge_sensors(250.0)}, "sensors.imu"),
    ({"airframe": "hexa"}, "airframe"), ({"boot_timeout": 0}, "boot_timeout"),
    ({"home": (1e300, 0.0, 0.0)}, "home"), ({"home": (95.0, 0.0, 0.0)}, "home"),
])
def test_bridge_settings_are_checked_naming_them(kwargs, name):
    from quadlab.errors import QuadlabError

    sc = experiment("z-step", 1.0)
    args = {"vehicle": sc.vehicle, **kwargs}
    with pytest.raises(QuadlabError, match=name):
        MavlinkBridge(frame=sc.frame, **args)


# ------------------------------------------------ PX4's protocol (issue 30)
def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class StandInPX4:
    """A stand-in for PX4 over loopback, following its simulator protocol: it connects, does
    not answer the first ``boot`` HIL_SENSOR messages (booting; its clock is the sensors'
    time_usec), then answers every HIL_SENSOR with HIL_ACTUATOR_CONTROLS of the same
    time_usec: zeros for ``disarmed`` messages (PX4 sends zeros while disarmed), then flies
    ``flying`` messages in PX4's quad-x (or quad-plus) output order: a thrust above hover and
    an attitude hold to ``roll_ref`` (rad) from HIL_STATE_QUATERNION, mixed with PX4's rotor
    geometry (not quadlab's); then it disconnects."""

    MIX = {  # per output: roll (+ right side down), pitch (+ nose up), yaw (+ clockwise)
        "px4-quad-x": ((-1, 1, 1), (1, -1, 1), (1, 1, -1), (-1, -1, -1)),
        "px4-quad-plus": ((-1, 0, 1), (1, 0, 1), (0, 1, -1), (0, -1, -1)),
    }

    def __init__(self, port, airframe, thrust, boot=50, disarmed=250, flying=500,
                 roll_ref=0.05, hang=0.0):
        self.port, self.airframe, self.thrust, self.hang = port, airframe, thrust, hang
        self.boot, self.disarmed, self.flying, self.roll_ref = boot, disarmed, flying, roll_ref
        self.sensors, self.states, self.answered, self.gps = [], [], [], []
        self.arrived = []  # wall-clock time of each HIL_SENSOR
        self.error = None

    def outputs(self, n, state):
        """The outputs of the n-th answer (0-based), from the last HIL_STATE_QUATERNION."""
        from quadlab.frames import quaternion_to_euler

        c = np.zeros(16)
        if n >= self.disarmed and state is not None:
            mix = np.array(self.MIX[self.airframe], dtype=float)
            phi, theta, psi = quaternion_to_euler(state.attitude_quaternion)
            tau = np.array([2.0 * (self.roll_ref - phi) - 0.3 * state.rollspeed,
                            2.0 * (0.0 - theta) - 0.3 * state.pitchspeed,
                            -0.2 * state.yawspeed])
            c[:4] = np.clip(self.thrust + mix @ tau * 0.1, 0.0, 1.0)
        return c

    def run(self):
        try:
            sock = autopilot.connect("127.0.0.1", self.port, timeout=120, wait=120)
            mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            state = None
            while len(self.answered) < self.disarmed + self.flying:
                data = sock.recv(65536)
                if not data:
                    return
                for msg in mav.parse_buffer(data) or []:
                    kind = msg.get_type()
                    if kind == "HIL_GPS":
                        self.gps.append(msg)
                    if kind == "HIL_STATE_QUATERNION":
                        state = msg
                        self.states.append(msg)
                    if kind != "HIL_SENSOR":
                        continue
                    self.sensors.append(msg)
                    self.arrived.append(time.monotonic())
                    if len(self.sensors) <= self.boot:
                        continue
                    c = self.outputs(len(self.answered), state)
                    sock.sendall(mavlink.MAVLink_hil_actuator_controls_message(
                        msg.time_usec, c.tolist(), 129, 1).pack(mav))
                    self.answered.append((msg.time_usec, c[:4].copy()))
                    if len(self.answered) >= self.disarmed + self.flying:
                        break
            time.sleep(self.hang)  # silent, the link still open
            sock.close()
        except Exception as exc:  # reported by the test
            self.error = exc


def _x_vehicle_scenario(tmp_path):
    preset = (ROOT / "src" / "quadlab" / "presets" / "benigno2015.toml").read_text()
    lines = [ln for ln in preset.splitlines() if not ln.startswith("layout")]
    (tmp_path / "vx.toml").write_text("\n".join(lines + ['layout = "x"']) + "\n")
    path = tmp_path / "x.toml"
    path.write_text('vehicle = { file = "vx.toml" }\nduration = 1.0\n'
                    '[initial]\nposition = [0.0, 0.0, 1.0]\n'
                    '[references]\nz = [[0.0, 1.0]]\n')
    return path


@pytest.mark.parametrize("airframe", ["px4-quad-x", "px4-quad-plus"])
def test_a_px4_standin_boots_rests_disarmed_then_flies(tmp_path, capsys, airframe):
    from quadlab import Vehicle

    if airframe == "px4-quad-x":
        scenario, v = str(_x_vehicle_scenario(tmp_path)), None
    else:
        scenario, v = "thesis", load_scenarios("thesis")[0].vehicle
    if v is None:
        v = Vehicle.from_toml(tmp_path / "vx.toml")
    hover = float(rotor_speeds_to_outputs(np.full(4, v.hover_rotor_speed), v)[0])
    port = _free_port()
    px4 = StandInPX4(port, airframe, thrust=hover * 1.15)
    th = threading.Thread(target=px4.run, daemon=True)
    th.start()
    out = tmp_path / "run"
    code = main(["sitl", scenario, "--airframe", airframe, "--port", str(port),
                 "--reply-timeout", "2", "--out", str(out)])
    th.join(30)
    cap = capsys.readouterr()
    assert px4.error is None, px4.error
    assert code == 0, cap.err
    if scenario == str(tmp_path / "x.toml"):
        assert "no ground: added one at the start height (1 m)" in cap.err
    assert "flight ended" in cap.out
    assert "closed the connection" in cap.out or "link broke" in cap.out
    # booting: the bridge streamed without answers, every message newer than the last
    times = [m.time_usec for m in px4.sensors]
    assert len(px4.sensors) > px4.boot and all(b > a for a, b in zip(times, times[1:]))
    assert np.diff(times[:px4.boot]).max() == np.diff(times[:px4.boot]).min() == 4000  # 250 Hz
    boot_wall = px4.arrived[px4.boot - 1] - px4.arrived[0]  # streamed at real time
    assert 0.8 * (px4.boot - 1) / 250 < boot_wall < 1.0
    # HIL_SENSOR: IMU every message, mag and baro at 50 Hz, never the differential pressure
    bits = np.array([m.fields_updated for m in px4.sensors])
    assert np.all(bits & 0x3F == 0x3F) and not np.any(bits & 0x400)
    assert np.mean(bits & 0x1A00 == 0x1A00) == pytest.approx(0.2, abs=0.02)
    assert np.mean(bits & 0x1C0 == 0x1C0) == pytest.approx(0.2, abs=0.02)
    assert len(px4.gps) == pytest.approx(len(px4.sensors) / 25, abs=2)  # 10 Hz
    assert px4.gps[0].eph == 50  # the GPS model's 0.5 m, in cm
    # disarmed (zeros): resting on the ground, the accelerometer reads +g up (FRD z: -g)
    rest = np.array([[m.xacc, m.yacc, m.zacc] for m in px4.sensors[:px4.boot + px4.disarmed]])
    np.testing.assert_allclose(rest.mean(axis=0), [0, 0, -v.g], atol=0.02)
    alt0 = px4.states[0].alt
    assert all(abs(s.alt - alt0) <= 1 for s in px4.states[:px4.boot + px4.disarmed])
    # flying in PX4's order: it climbs, level, rolled to the reference (a motor order or spin
    # error would flip it or roll it the other way)
    from quadlab.frames import quaternion_to_euler

    flying = px4.states[px4.boot + px4.disarmed:]
    assert flying[-1].alt - alt0 > 300  # mm: climbed more than 0.3 m
    tilt = [max(abs(a) for a in quaternion_to_euler(s.attitude_quaternion)[:2]) for s in flying]
    assert max(tilt) < 0.2
    assert quaternion_to_euler(flying[-1].attitude_quaternion)[0] == pytest.approx(0.05,
                                                                                  abs=0.02)
    rows = np.loadtxt(out / f"{load_scenarios(scenario)[0].name}.csv", delimiter=",",
                      skiprows=1)
    assert len(rows) == len(px4.sensors)


def test_an_airframe_that_does_not_match_the_layout_is_refused(tmp_path, capsys):
    code = main(["sitl", "thesis", "--airframe", "px4-quad-x", "--port", "0",
                 "--connect-timeout", "0.3", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert code == 2 and "front-right" in err and "layout '+'" in err, err


@pytest.mark.parametrize("layout, airframe", [("x", "px4-quad-x"), ("+", "px4-quad-plus")])
def test_px4_params_come_from_the_vehicle(layout, airframe, capsys):
    """The printed CA_ROTOR* reproduce the vehicle's mixer: PX4's effectiveness of the rotors
    (thrust, roll, pitch, yaw per output) equals quadlab's columns in PX4's order."""
    from quadlab.deploy.sitl import airframe_motors, px4_params
    from quadlab.mixer import mixing_matrix

    v = load_scenarios("thesis")[0].vehicle.replace(layout=layout)
    p = {n: val for n, val, _ in px4_params(v, airframe)}
    M = mixing_matrix(v, "NED")  # FRD: U = M w^2, U2 l = roll, U3 l = pitch
    for n, j in enumerate(airframe_motors(v, airframe)):
        px, py, km = p[f"CA_ROTOR{n}_PX"], p[f"CA_ROTOR{n}_PY"], p[f"CA_ROTOR{n}_KM"]
        # per unit thrust, as PX4's effectiveness: ct (r x axis) - ct km axis, axis (0, 0, -1)
        roll, pitch, yaw = -py, px, km
        np.testing.assert_allclose([roll, pitch, yaw],
                                   [M[1, j] * v.l / v.b, M[2, j] * v.l / v.b, M[3, j] / v.b],
                                   atol=1e-6)
    assert p["CA_ROTOR0_CT"] == pytest.approx(v.b * (v.w_max**2 - v.w_min**2), rel=1e-6)


def test_the_documented_px4_parameters_are_the_commands_output(capsys):
    """docs/export.md's parameter block is what --print-params prints (from the vehicle)."""
    import re

    doc = (ROOT / "docs" / "export.md").read_text(encoding="utf-8")
    m = re.search(r"<!-- sitl-params: (\S+) (\S+) -->\n```text\n(.*?)```", doc, re.S)
    scenario, airframe, block = m.groups()
    assert main(["sitl", scenario, "--airframe", airframe, "--print-params"]) == 0
    assert capsys.readouterr().out == block


class InProcessStandIn:
    """The stand-in PX4's flight in process: zeros while it boots (the bridge streams) and
    while it is disarmed, then its law on the previous step's HIL_STATE_QUATERNION as the
    bridge encodes it (its own encoder, over a socket pair), its outputs as float32, mapped
    onto the motors as the bridge maps them."""

    def __init__(self, sc, px4, ground):
        from quadlab.deploy.sitl import airframe_motors

        self.sc, self.px4 = sc, px4
        self.enc = MavlinkBridge(sc.vehicle, sc.frame, airframe=px4.airframe, ground=ground)
        self.motors = list(airframe_motors(sc.vehicle, px4.airframe))
        self.M = Mixer(sc.vehicle, sc.frame).matrix

    def reset(self):
        self.a, self.b = socket.socketpair()
        self.enc._conn, self.enc._mav = self.a, mavlink.MAVLink(None, srcSystem=1,
                                                                 srcComponent=1)
        self.parse = mavlink.MAVLink(None)
        self.i, self.state = 0, None

    def step(self, t, x, ref):
        i, self.i = self.i, self.i + 1
        n = i - self.px4.boot  # the stand-in's answer number at this sensor message
        c = np.float32(self.px4.outputs(n, self.state)[:4]) if n >= 0 else np.zeros(4)
        xn = enu_to_ned_state(x)
        self.enc._k = i
        self.enc._send_sensors(t, int(round(t * 1e6)) + 1, x, xn)
        msgs = self.parse.parse_buffer(self.b.recv(65536))
        self.state = [m for m in msgs if m.get_type() == "HIL_STATE_QUATERNION"][0]
        w = np.empty(4)
        w[self.motors] = outputs_to_rotor_speeds(c, self.sc.vehicle)
        return self.M @ (w * w)


def test_the_px4_protocol_flight_is_the_in_process_flight_bit_for_bit():
    """Boot without answers, disarmed zeros, flight in PX4's order, disconnect: the flight
    through the bridge equals, bit for bit, the in-process flight of the same law fed the
    state as the bridge's HIL_STATE_QUATERNION carries it; whichever step the bridge saw the
    first answer at (it streams without waiting until then)."""
    from quadlab.deploy.sitl import AutopilotDone, sitl_scenario

    sc, ground, note = sitl_scenario(load_scenarios("thesis")[0], 250.0, 10.0)
    assert "no ground" in note
    v = sc.vehicle
    hover = float(rotor_speeds_to_outputs(np.full(4, v.hover_rotor_speed), v)[0])
    bridge = MavlinkBridge(v, sc.frame, port=0, airframe="px4-quad-plus", ground=ground,
                           reply_timeout=2.0)
    port = bridge.listen()
    px4 = StandInPX4(port, "px4-quad-plus", thrust=hover * 1.15, boot=40, disarmed=200,
                     flying=300)
    th = threading.Thread(target=px4.run, daemon=True)
    th.start()
    try:
        with pytest.raises(RuntimeError) as info:
            simulate(sc, controller=bridge)
    finally:
        bridge.close()
    th.join(10)
    assert px4.error is None and isinstance(info.value.__cause__, AutopilotDone)
    assert px4.boot <= bridge.answering_from < px4.boot + px4.disarmed
    rows = np.array(bridge.log_rows)
    n = len(rows)
    assert n == px4.boot + px4.disarmed + px4.flying
    replay = replace(sc, config=replace(sc.config, duration=n / 250.0))
    same = simulate(replay, controller=InProcessStandIn(sc, px4, ground))
    n_sub = round(sc.config.physics_hz / 250.0)
    np.testing.assert_array_equal(same.x[::n_sub][:n], rows[:, 1:13])
    assert rows[-1, 5] - rows[0, 5] > 0.2  # it flew: climbed (ENU z)


def test_an_autopilot_that_falls_silent_after_answering_ends_the_flight():
    from quadlab.deploy.sitl import AutopilotDone, sitl_scenario

    sc, ground, _ = sitl_scenario(load_scenarios("thesis")[0], 250.0, 10.0)
    bridge = MavlinkBridge(sc.vehicle, sc.frame, port=0, airframe="px4-quad-plus",
                           ground=ground, reply_timeout=0.3)
    port = bridge.listen()
    px4 = StandInPX4(port, "px4-quad-plus", thrust=0.0, boot=10, disarmed=30, flying=0,
                     hang=3.0)
    threading.Thread(target=px4.run, daemon=True).start()
    t0 = time.monotonic()
    try:
        with pytest.raises(RuntimeError, match="stopped answering") as info:
            simulate(sc, controller=bridge)
    finally:
        bridge.close()
    assert isinstance(info.value.__cause__, AutopilotDone)
    assert time.monotonic() - t0 < 2.5  # the silence, not the stand-in's closing, ended it
    assert len(bridge.log_rows) == 40 == bridge.answering_from + bridge.answers  # all answered


def test_a_booting_autopilot_is_streamed_to_until_the_boot_timeout(tmp_path, capsys):
    """Connected but not answering (PX4 booting): the bridge streams without waiting; only
    after --boot-timeout does it give up, exit 4."""
    port = _free_port()
    got = []

    def silent():
        sock = autopilot.connect("127.0.0.1", port, timeout=30, wait=60)
        mav = mavlink.MAVLink(None)
        try:
            while True:
                data = sock.recv(65536)
                if not data:
                    return
                got.extend(m for m in mav.parse_buffer(data) or []
                           if m.get_type() == "HIL_SENSOR")
        except OSError:
            return
        finally:
            sock.close()

    th = threading.Thread(target=silent, daemon=True)
    th.start()
    code = main(["sitl", "--port", str(port), "--boot-timeout", "1", "--out",
                 str(tmp_path / "s")])
    th.join(10)
    err = capsys.readouterr().err
    assert code == 4 and "no HIL_ACTUATOR_CONTROLS within 1 s of streaming" in err, err
    assert 150 < len(got) < 400  # about 1 s of sensors at 250 Hz, none of them answered


def test_airspeed_is_air_relative_and_gps_accuracy_is_the_model_noise():
    from quadlab.sensors import BaroModel, GpsModel, ImuModel, MagModel, Sensors

    v = load_scenarios("thesis")[0].vehicle
    sens = Sensors(imu=ImuModel(250.0), gps=GpsModel(10.0, 1.7, 0.1), baro=BaroModel(),
                   mag=MagModel())
    bridge = MavlinkBridge(v, "ENU", sensors=sens, wind=(3.0, -1.0, 0.5))
    a, b = socket.socketpair()
    bridge._conn, bridge._mav = a, mavlink.MAVLink(None)
    x = np.zeros(12)
    x[[1, 3, 5]] = (1.0, 2.0, -0.5)  # ENU velocity
    bridge._send_sensors(0.0, 1, x, enu_to_ned_state(x))
    a.close()
    msgs = {m.get_type(): m for m in mavlink.MAVLink(None).parse_buffer(b.recv(65536))}
    air = np.linalg.norm(np.array([1.0, 2.0, -0.5]) - [3.0, -1.0, 0.5])
    st = msgs["HIL_STATE_QUATERNION"]
    assert st.true_airspeed == st.ind_airspeed == round(air * 100)
    assert abs(np.hypot(st.vx, st.vy) - 100 * np.hypot(1.0, 2.0)) < 1.5  # ground speed apart
    assert msgs["HIL_GPS"].eph == msgs["HIL_GPS"].epv == 170


def test_the_flight_ends_at_duration_when_the_autopilot_stays(tmp_path, capsys):
    port = _free_port()
    px4 = StandInPX4(port, "px4-quad-plus", thrust=0.0, boot=10, disarmed=10**6, flying=0)
    th = threading.Thread(target=px4.run, daemon=True)
    th.start()
    code = main(["sitl", "--airframe", "px4-quad-plus", "--port", str(port), "--duration",
                 "1", "--out", str(tmp_path / "s")])
    th.join(10)
    out = capsys.readouterr().out
    assert code == 0 and "completed" in out, out
    assert len(px4.sensors) == 250  # 1 s at 250 Hz, then the bridge closed the link
    assert (tmp_path / "s" / f"{load_scenarios('thesis')[0].name}.csv").exists()
