"""Fuzzing the newer input formats (issue 27, family j): thrust-stand (motor) logs, flight
CSVs read by the report, pid-nn weights (params) files, the lab's Dash endpoint and the
MAVLink stream of the SITL bridge.

The property of each: the input is taken, or refused with quadlab's own error (an HTTP 4xx
for the endpoint), quickly; never a traceback from deep inside (IndexError, LinAlgError,
OverflowError, RecursionError, a numpy error) and never an HTTP 500. Each runs a bounded
number of examples (``QUADLAB_FUZZ_EXAMPLES``, default 25 here; every example is checked
against :data:`SECONDS`), a few seconds a property in the normal suite.
"""

import io
import json
import math
import os
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from quadlab.errors import QuadlabError
from quadlab.identify import identify_motor, read_motor_log, synthetic_motor_log

EXAMPLES = int(os.environ.get("QUADLAB_FUZZ_EXAMPLES", "25"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])
SECONDS = 10.0  # per example, at most

# ------------------------------------------------------------------ hostile cells
cell = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", "nan", "inf", "-inf", "1e300", "-1e300", "1e-320", "0", "-0",
                     "1e308", "2000", "1000", "0.5", '"', '""', "\x00", "1,2", "x" * 2000,
                     "9" * 400, " 1 ", "1e", "0x10"]),
    st.integers(min_value=-(10**20), max_value=10**20).map(str),
    st.text(max_size=8),
)
headers = st.lists(st.sampled_from(
    ["t", "w_cmd", "w", "thrust", "torque", "Time (s)", "ESC signal (µs)", "Thrust (kgf)",
     "Torque (N·m)", "Motor Optical Speed (RPM)", "Motor Electrical Speed (RPM)", "w (rpm)",
     "t (ms)", "x", ""]), min_size=0, max_size=7)


def _timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    try:
        out = fn(*args, **kwargs)
        event("taken")
    except QuadlabError as exc:
        out = None
        event(f"refused: {type(exc).__name__}")
    assert time.perf_counter() - t0 < SECONDS
    return out


def _identify(path, **kwargs):
    log = read_motor_log(path, **kwargs)
    return identify_motor(log)


# ------------------------------------------------------------------ motor logs
@SETTINGS
@given(header=headers, rows=st.lists(st.lists(cell, max_size=8), max_size=30),
       command=st.sampled_from([None, "speed", "pwm", "throttle"]),
       poles=st.sampled_from([None, 14, 0, 3]))
def test_hostile_motor_logs(tmp_path, header, rows, command, poles):
    path = tmp_path / "log.csv"
    path.write_text("\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n",
                    encoding="utf-8")
    _timed(_identify, path, command=command, motor_poles=poles)


_GOOD = synthetic_motor_log(b=8.6e-6, d=1.1e-7, motor_tau=0.05, noise=(2.0, 0.02, 0.0005),
                            seed=3)
_GOOD_ROWS = [[f"{v:.9g}" for v in row] for row in zip(_GOOD.t, _GOOD.command, _GOOD.w,
                                                        _GOOD.thrust, _GOOD.torque)]


@SETTINGS
@given(changes=st.lists(st.tuples(st.integers(0, len(_GOOD_ROWS) - 1), st.integers(0, 4),
                                  cell), min_size=1, max_size=40),
       cut=st.integers(0, len(_GOOD_ROWS)))
def test_a_good_motor_log_with_hostile_cells(tmp_path, changes, cut):
    rows = [list(r) for r in _GOOD_ROWS[: max(cut, 12)]]
    for i, j, value in changes:
        if i < len(rows):
            rows[i][j] = value
    path = tmp_path / "log.csv"
    path.write_text("t,w_cmd,w,thrust,torque\n" + "\n".join(",".join(r) for r in rows) + "\n",
                    encoding="utf-8")
    fit = _timed(_identify, path)
    if fit is not None:  # a fit that answers gives finite numbers
        assert math.isfinite(fit.b.value)


# ------------------------------------------------------------------ flight CSVs
@pytest.fixture(scope="module")
def flight_csv(tmp_path_factory):
    from quadlab import SimConfig, Vehicle, simulate_loop
    from quadlab.controllers.cascade import thesis_gains

    path = tmp_path_factory.mktemp("flight") / "z-step.csv"
    simulate_loop(Vehicle.preset("benigno2015"), thesis_gains(),
                  config=SimConfig(duration=0.3)).to_csv(path)
    return path.read_text(encoding="utf-8").splitlines()


@SETTINGS
@given(data=st.data())
def test_hostile_flight_csvs(tmp_path, flight_csv, data):
    from quadlab.report.model import _read_flight

    lines = list(flight_csv)
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(0, len(lines) - 1))
        how = data.draw(st.sampled_from(["cell", "cut", "drop", "dup", "header"]))
        cells = lines[i].split(",")
        if how == "cell":
            cells[data.draw(st.integers(0, len(cells) - 1))] = data.draw(cell)
            lines[i] = ",".join(cells)
        elif how == "cut":
            lines[i] = lines[i][: data.draw(st.integers(0, len(lines[i])))]
        elif how == "drop" and len(lines) > 1:
            del lines[i]
        elif how == "dup":
            lines.insert(i, lines[i])
        else:
            lines[0] = ",".join(data.draw(st.permutations(lines[0].split(",")))[:-1])
    path = tmp_path / "z-step.csv"
    path.write_bytes("\n".join(lines).encode("utf-8", "surrogatepass") + b"\n")
    _timed(_read_flight, path)


# ------------------------------------------------------------------ weights (params) files
def _npz(arrays):
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


arrays = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(np.array),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=6).map(np.array),
    st.sampled_from([np.zeros((0,)), np.zeros((2, 3)), np.zeros((8, 9)), np.zeros((1, 1, 1)),
                     np.array("text"), np.array(["a", "b"]), np.zeros((64, 64)),
                     np.array(json.dumps({"seed": 1})), np.array("{not json")]),
)
weight_keys = st.sampled_from(["xy_w1", "xy_b1", "xy_w2", "z_w1", "z_b1", "z_w2",
                               "input_scale", "accel_max", "thrust_accel_max", "integral_max",
                               "provenance", "other"])


@SETTINGS
@given(entries=st.dictionaries(weight_keys, arrays, max_size=12),
       raw=st.one_of(st.none(), st.binary(max_size=200)))
def test_hostile_weights_files(tmp_path, entries, raw):
    from quadlab.controllers.pidnn import load_weights, shipped_weights_path

    path = tmp_path / "w.npz"
    if raw is not None:
        path.write_bytes(raw)
    else:
        with np.load(shipped_weights_path()) as z:
            base = {k: z[k] for k in z.files}
        path.write_bytes(_npz({**base, **entries}))
    _timed(load_weights, path)


# ------------------------------------------------------------------ the Dash endpoint
json_leaf = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70),
                      st.floats(allow_nan=False), st.text(max_size=10),
                      st.sampled_from(["lab-frame.value", "gain-z-kp.value", "ENU", "NED",
                                       "rotors", "z", "nosuch"]))
json_values = st.recursive(json_leaf, lambda c: st.one_of(
    st.lists(c, max_size=4), st.dictionaries(st.sampled_from(
        ["id", "property", "value", "output", "outputs", "inputs", "state",
         "changedPropIds", "x"]), c, max_size=4)), max_leaves=10)


@pytest.fixture(scope="module")
def lab():
    """A client of the lab and a well-formed body of each of its server callbacks."""
    pytest.importorskip("dash")
    from quadlab.lab import compute, create_app

    spec = compute.load_spec("thesis", "z-step")
    values = {**compute.initial_values(spec), "lab-frame": "ENU", "lab-actuators": "ideal",
              "lab-loop": "z", "lab-optimise": 1, "lab-poll": 1, "lab-download-button": 1,
              "lab-job": None}
    app = create_app("thesis", "z-step")
    bodies = []
    for output, cb in app.callback_map.items():
        if "callback" not in cb:
            continue  # computed in the browser
        spec_ = output[2:-2].split("...") if output.startswith("..") else [output]
        outs = [dict(zip(("id", "property"), o.rsplit(".", 1))) for o in spec_]
        bodies.append({
            "output": output, "outputs": outs if len(outs) > 1 else outs[0],
            "inputs": [{**d, "value": values.get(d["id"])} for d in cb["inputs"]],
            "state": [{**d, "value": values.get(d["id"])} for d in cb["state"]],
            # the optimise callback is fuzzed through its poll (a click starts a tuning job)
            "changedPropIds": [next(f"{d['id']}.{d['property']}" for d in cb["inputs"][::-1]
                                    if d["id"] != "lab-optimise")]})
    return app.server.test_client(), bodies


def test_the_fuzzers_bodies_are_answered(lab):
    client, bodies = lab
    assert len(bodies) == 3
    for body in bodies:
        resp = client.post("/_dash-update-component", json=body)
        assert resp.status_code in (200, 204), (body["output"][:60], resp.data[:300])


@SETTINGS
@given(data=st.data())
def test_hostile_dash_bodies(lab, data):
    client, bodies = lab
    good = data.draw(st.sampled_from(bodies))
    body = json.loads(json.dumps(good))
    for _ in range(data.draw(st.integers(1, 4))):
        how = data.draw(st.sampled_from(["key", "drop", "value", "input", "whole"]))
        if not isinstance(body, dict):
            how = "whole"
        if how == "key":
            body[data.draw(st.sampled_from(list(good) + ["x"]))] = data.draw(json_values)
        elif how == "drop" and body:
            body.pop(data.draw(st.sampled_from(sorted(body))), None)
        elif how in ("value", "input") and isinstance(body.get("inputs"), list) \
                and body["inputs"]:
            k = data.draw(st.integers(0, len(body["inputs"]) - 1))
            if how == "value" and isinstance(body["inputs"][k], dict):
                body["inputs"][k]["value"] = data.draw(json_values)
            else:
                body["inputs"][k] = data.draw(json_values)
        else:
            body = data.draw(json_values)
    t0 = time.perf_counter()
    resp = client.post("/_dash-update-component", data=json.dumps(body),
                       content_type="application/json")
    assert time.perf_counter() - t0 < SECONDS
    assert resp.status_code in (200, 204, 400, 413), (resp.status_code, resp.data[:300])
    event(f"HTTP {resp.status_code}")
    if resp.status_code == 400:
        assert "error" in resp.get_json()


# ------------------------------------------------------------------ the MAVLink stream
class _Wire:
    """A connection that delivers ``chunks`` and then closes (no socket, no waiting)."""

    def __init__(self, chunks):
        self.chunks = list(chunks)

    def sendall(self, data):
        pass

    def settimeout(self, seconds):
        pass

    def recv(self, n):
        return self.chunks.pop(0) if self.chunks else b""

    def close(self):
        pass


def _controls(mav_mod, mav, stamp, controls):
    return mav_mod.MAVLink_hil_actuator_controls_message(stamp, controls, 0, 0).pack(mav)


@SETTINGS
@given(data=st.data())
def test_hostile_mavlink_streams(data):
    pytest.importorskip("pymavlink")
    from pymavlink.dialects.v20 import common as mav_mod

    from quadlab import Vehicle
    from quadlab.deploy.sitl import MavlinkBridge

    bridge = MavlinkBridge(Vehicle.preset("benigno2015"), "ENU", port=0, reply_timeout=1.0,
                           imu_hz=100.0, stream_until_answer=False)
    mav = mav_mod.MAVLink(None)
    chunks = []
    for _ in range(data.draw(st.integers(1, 6))):
        kind = data.draw(st.sampled_from(["bytes", "controls", "heartbeat", "cut"]))
        if kind == "bytes":
            chunks.append(data.draw(st.binary(min_size=1, max_size=120)))
        elif kind in ("controls", "cut"):
            stamp = data.draw(st.one_of(st.integers(0, 2**64 - 1),
                                        st.sampled_from([0, 1, 10_001, 2**63])))
            controls = data.draw(st.lists(st.floats(allow_nan=True, allow_infinity=True,
                                                    width=32), min_size=16, max_size=16))
            frame = _controls(mav_mod, mav, stamp, controls)
            chunks.append(frame[: data.draw(st.integers(1, len(frame)))] if kind == "cut"
                          else frame)
        else:
            chunks.append(mav_mod.MAVLink_heartbeat_message(1, 0, 0, 0, 0, 3).pack(mav))
    bridge._conn = _Wire(chunks)
    bridge._mav = mav_mod.MAVLink(None, srcSystem=1, srcComponent=1)
    x = np.zeros(12)
    t0 = time.perf_counter()
    try:
        for k in range(3):
            u = bridge.step(0.01 * k, x, np.zeros(6))
            assert np.all(np.isfinite(u))
        event("flown")
    except QuadlabError as exc:
        event(f"refused: {type(exc).__name__}")
    assert time.perf_counter() - t0 < SECONDS
