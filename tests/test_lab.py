"""quadlab lab: the callbacks as pure functions, bad input, two sessions, the optimise job,
the gains download fed to `quadlab simulate`, the page in a real browser, and the command."""

import json
import math
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("dash")

from quadlab import load_scenarios, simulate  # noqa: E402
from quadlab.cli import main  # noqa: E402
from quadlab.lab import compute  # noqa: E402
from quadlab.lab.app import update_request  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _bench_lab():
    """benchmarks/bench_lab.py as a module (its measurement is tested here)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_lab", ROOT / "benchmarks" / "bench_lab.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


@pytest.fixture(scope="module")
def spec():
    return compute.load_spec("thesis", "z-step")


@pytest.fixture(scope="module")
def values(spec):
    return compute.initial_values(spec)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------ pure callbacks
def test_the_page_shows_what_quadlab_simulate_computes(spec, values):
    ev = compute.evaluate(spec, values)
    assert ev.ok and ev.status == "completed"
    ref = simulate(load_scenarios("thesis")[0]).metrics()["z"]
    assert ev.metrics["z"]["overshoot_pct"] == pytest.approx(ref.overshoot_pct, rel=1e-12)
    assert set(ev.metrics["z"]) == set(compute.METRIC_NAMES)
    assert ev.thesis == {"z": (19.0, 2.6)}  # the thesis's values, from report.tables
    z = ev.response["data"][0]
    assert z["name"] == "z" and z["y"][-1] == pytest.approx(1.0, abs=1e-3)
    assert len(ev.commands["data"]) == 4 and len(ev.commands["layout"]["shapes"]) == 4
    assert "GM" in ev.bode["layout"]["title"]["text"]
    json.dumps([ev.response, ev.commands, ev.bode])  # plain, serialisable figures


def test_the_figures_draw_every_sample_from_fewer_points(spec, values):
    """Runs of equal values keep their ends only: the same line (linear and "hv"), and a
    step reference or a command that stays 0 is a few points instead of 1000."""
    import numpy as np

    t = [0.01 * i for i in range(1001)]
    y = [0.0] * 300 + [1.0] * 400 + [float("nan")] * 3 + [0.5 * i for i in range(298)]
    x2, y2 = compute._runs(t, y)
    assert len(x2) == 2 + 2 + 3 + 298
    finite = [i for i, v in enumerate(y2) if v == v]
    assert np.allclose(np.interp(t, [x2[i] for i in finite], [y2[i] for i in finite])[:700],
                       y[:700])  # linear: the same line
    held = [y2[max(i for i, x in enumerate(x2) if x <= tt)] for tt in t[:700]]
    assert held == y[:700]  # "hv": the same steps
    ev = compute.evaluate(spec, values)
    ref = ev.response["data"][1]
    assert ref["name"] == "z reference" and len(ref["x"]) <= 4 and ref["y"][-1] == 1.0
    assert [len(d["x"]) for d in ev.commands["data"][1:]] == [2, 2, 2]  # U2..U4 stay 0


def test_a_new_gain_changes_the_metrics_and_the_response(spec, values):
    before = compute.evaluate(spec, values)
    after = compute.evaluate(spec, {**values, "gain-z-kp": 30.0, "gain-z-b": 0.5})
    assert after.ok
    assert after.metrics["z"]["overshoot_pct"] != before.metrics["z"]["overshoot_pct"]
    assert after.response["data"][0]["y"] != before.response["data"][0]["y"]
    # the other loops' gains and the Bode loop chosen
    bode = compute.evaluate(spec, {**values, "gain-roll-kd": 1.2}, bode_loop="roll")
    assert bode.bode["layout"]["title"]["text"].startswith("roll loop")


@pytest.mark.parametrize("field, raw, words", [
    ("gain-z-kp", "twenty", ["gain-z-kp", "not a number"]),
    ("gain-z-kp", None, ["gain-z-kp", "not a number"]),
    ("gain-roll-ki", float("nan"), ["gain-roll-ki", "finite"]),
    ("gain-yaw-kd", float("inf"), ["gain-yaw-kd", "finite"]),
    ("gain-z-N", -5.0, ["gain-z-N", "negative"]),
    ("gain-z-N", 250.0, ["gain-z-N", "N h = 2.5 >= 2", "forward-Euler", "N < 200 at h = 0.01 s"]),
    ("gain-z-N", 200.0, ["gain-z-N", "N h = 2 >= 2"]),
    ("gain-pitch-b", True, ["gain-pitch-b", "not a number"]),
])
def test_a_bad_field_gets_a_message_naming_it_and_keeps_the_figures(spec, values, field, raw,
                                                                     words):
    ev = compute.evaluate(spec, {**values, field: raw})
    text = "; ".join(ev.messages)
    assert all(w in text for w in words), text
    assert ev.response is None and ev.metrics is None  # the page keeps what it shows


def test_the_messages_are_short_and_say_what_the_lab_can_change(spec, values):
    huge = "; ".join(compute.evaluate(spec, {**values, "gain-z-kp": 1e308}).messages)
    assert "z (max |pole| 4.167e+303)" in huge and len(huge) < 500, huge
    assert "signs of the z gains" in huge  # the z loop: its signs are the frame's
    roll = "; ".join(compute.evaluate(spec, {**values, "gain-roll-kp": -5.0}).messages)
    assert "roll (max |pole| 1.064)" in roll and "NED" not in roll and "z gains" not in roll
    n = "; ".join(compute.evaluate(spec, {**values, "gain-z-N": 300.0}).messages)
    assert "backward-euler" not in n and "shorten h" not in n  # not the lab's to change
    assert compute.evaluate(spec, {**values, "gain-z-N": 199.0}).ok


def test_an_unstable_choice_and_a_diverging_flight_are_said_in_the_page(spec, values):
    ev = compute.evaluate(spec, {**values, "gain-z-kp": -20.0})
    text = "; ".join(ev.messages)
    assert "unstable choice" in text and "z (max |pole|" in text
    assert "did not complete" in text and ev.status != "completed"
    assert ev.response is not None  # the flight until it stopped is drawn


def test_the_frame_flips_the_z_gains_and_flies_the_same(spec, values):
    enu = compute.evaluate(spec, values, "ENU")
    ned_values = {**values, **{f"gain-z-{k}": -values[f"gain-z-{k}"] for k in ("kp", "ki", "kd")}}
    ned = compute.evaluate(spec, ned_values, "NED")
    assert ned.ok, ned.messages
    assert ned.metrics["z"]["overshoot_pct"] == pytest.approx(enu.metrics["z"]["overshoot_pct"],
                                                              rel=1e-6)
    assert not compute.evaluate(spec, values, "NED").ok  # ENU's signs in NED: unstable


def test_rotor_actuators_change_the_flight(spec, values):
    ideal = compute.evaluate(spec, values, actuators="ideal")
    rotors = compute.evaluate(spec, values, actuators="rotors")
    assert rotors.metrics["z"]["overshoot_pct"] != ideal.metrics["z"]["overshoot_pct"]
    assert "rotors actuators" in rotors.commands["layout"]["title"]["text"]


def test_two_sessions_at_once_do_not_disturb_each_other(spec, values):
    a = {**values, "gain-z-kp": 12.0}
    b = {**values, "gain-z-kp": 35.0, "gain-z-kd": 10.0}
    alone = {k: compute.evaluate(spec, v).metrics["z"] for k, v in (("a", a), ("b", b))}
    out: dict[str, list] = {"a": [], "b": []}

    def session(key, vals):
        for _ in range(5):
            out[key].append(compute.evaluate(spec, vals).metrics["z"])

    threads = [threading.Thread(target=session, args=(k, v)) for k, v in (("a", a), ("b", b))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(m == alone["a"] for m in out["a"]) and all(m == alone["b"] for m in out["b"])
    assert alone["a"] != alone["b"]


def test_optimise_runs_the_tuner_in_a_job_of_its_own(spec, values):
    job_z = compute.start_optimisation(spec, values, "ENU", "ideal", "z")
    job_roll = compute.start_optimisation(spec, values, "ENU", "ideal", "roll")  # tab two
    assert job_z != job_roll
    deadline = time.monotonic() + 60
    states = {}
    while time.monotonic() < deadline and len(states) < 2:
        for job in (job_z, job_roll):
            st = compute.poll_optimisation(job)
            assert st["state"] in ("running", "done"), st
            assert 0.0 <= st["fraction"] <= 1.0
            if st["state"] == "done":
                states[job] = st
        time.sleep(0.1)
    z, roll = states[job_z], states[job_roll]
    assert z["loop"] == "z" and roll["loop"] == "roll"
    assert set(z["values"]) == set(compute.FIELDS)
    tuned = {**values, **{f"gain-z-{k}": v for k, v in z["values"].items()}}
    assert tuned != values
    ev = compute.evaluate(spec, tuned)
    assert ev.ok and ev.metrics["z"]["overshoot_pct"] <= 10.0 + 1e-6  # the tuner's default
    assert compute.poll_optimisation("no-such-job")["state"] == "unknown"
    with pytest.raises(compute.LabError, match="cannot optimise loop 'x'"):
        compute.start_optimisation(spec, values, "ENU", "ideal", "x")


def _flip_z(values):
    return {**values, **{f"gain-z-{k}": -values[f"gain-z-{k}"] for k in ("kp", "ki", "kd")}}


def _run_download(spec, values, frame, actuators, folder, monkeypatch, capsys):
    """Save the download under its name, run the command its header prints, there."""
    import shlex

    name, text = compute.download_file(spec, values, frame, actuators)
    (folder / name).write_text(text, encoding="utf-8")
    line = re.search(r"^#\s+(quadlab simulate .*)$", text, flags=re.M).group(1)
    args = shlex.split(line)
    monkeypatch.chdir(folder)
    code = main(args[1:])
    err = capsys.readouterr().err
    out = folder / args[args.index("--out") + 1]
    return name, code, err, json.loads((out / "metrics.json").read_text())[spec.experiment]


def _same_metrics(got, ev):
    for lp, metrics in ev.metrics.items():
        for key, value in metrics.items():
            if value is None:
                assert got[lp][key] is None, (lp, key)
            else:
                assert got[lp][key] == pytest.approx(value, rel=1e-9, abs=1e-12), (lp, key)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("actuators", ["ideal", "rotors"])
def test_the_download_flies_what_the_page_showed(spec, values, frame, actuators, tmp_path,
                                                 capsys, monkeypatch):
    """The download's text, saved under its name, run by the command its header prints:
    the page's metrics, in every frame and with either actuators."""
    page = {**values, "gain-z-kp": 25.0, "gain-z-N": 0.0}
    page = _flip_z(page) if frame == "NED" else page
    ev = compute.evaluate(spec, page, frame, actuators)
    assert ev.metrics is not None, ev.messages
    name, code, err, got = _run_download(spec, page, frame, actuators, tmp_path, monkeypatch,
                                         capsys)
    assert code == (0 if ev.status == "completed" else 3), err
    _same_metrics(got, ev)
    own = (frame, actuators) == ("ENU", "ideal")  # the thesis's: a gains file does
    assert name == ("z-step-gains.toml" if own else f"z-step-{frame}-{actuators}.toml")


def test_the_download_keeps_the_pages_ideal_actuators_for_a_rotor_scenario(
        tmp_path, capsys, monkeypatch):
    spec = compute.load_spec(str(ROOT / "examples" / "waypoints.toml"))
    assert spec.scenario.config.actuators == "rotors"
    page = {**compute.initial_values(spec), "gain-x-kp": 1.5}
    for actuators in ("ideal", "rotors"):
        ev = compute.evaluate(spec, page, "ENU", actuators)
        folder = tmp_path / actuators
        folder.mkdir()
        _, code, err, got = _run_download(spec, page, "ENU", actuators, folder, monkeypatch,
                                          capsys)
        assert code == 0, err
        _same_metrics(got, ev)
    assert got["x"]["itae"] != pytest.approx(
        compute.evaluate(spec, page, "ENU", "ideal").metrics["x"]["itae"], rel=1e-6)


def test_the_documented_download_commands_run(spec, values, tmp_path, capsys, monkeypatch):
    """docs/lab.md's commands for the two forms of the download, as a user types them."""
    import shlex

    page = {**values, "gain-z-kp": 25.0, "gain-z-N": 0.0}
    pages = {}
    for frame in ("ENU", "NED"):
        vals = _flip_z(page) if frame == "NED" else page
        name, text = compute.download_file(spec, vals, frame, "ideal")
        (tmp_path / name).write_text(text, encoding="utf-8")
        pages[name] = compute.evaluate(spec, vals, frame, "ideal")
    doc = (ROOT / "docs" / "lab.md").read_text(encoding="utf-8")
    lines = re.findall(r"^\s*(quadlab simulate \S+.*--out .*)$", doc, flags=re.M)
    assert len(lines) == 2 and any("--gains" in ln for ln in lines)
    monkeypatch.chdir(tmp_path)
    for line in lines:
        args = shlex.split(line, comments=True)
        (name,) = [a for a in args if a in pages]
        assert main(args[1:]) == 0, capsys.readouterr().err
        out = tmp_path / args[args.index("--out") + 1]
        _same_metrics(json.loads((out / "metrics.json").read_text())["z-step"], pages[name])
    with pytest.raises(compute.LabError, match="gain-z-kd"):
        compute.gains_file_text(spec, {**values, "gain-z-kd": "x"})
    with pytest.raises(compute.LabError, match="lab-frame"):
        compute.download_file(spec, values, "XYZ")


def test_the_dash_callbacks_answer_over_http(spec, values):
    """The wired callbacks, through Dash's own endpoint (what the browser posts)."""
    from quadlab.lab import create_app

    app = create_app("thesis", "z-step")
    client = app.server.test_client()
    ids = compute.field_ids(spec)
    body = {"output": "lab-download.data", "outputs": {"id": "lab-download",
                                                        "property": "data"},
        "inputs": [{"id": "lab-download-button", "property": "n_clicks", "value": 1}],
        "state": [{"id": i, "property": "value", "value": values[i]} for i in ids]
        + [{"id": "lab-frame", "property": "value", "value": "ENU"},
           {"id": "lab-actuators", "property": "value", "value": "ideal"}],
        "changedPropIds": ["lab-download-button.n_clicks"]}
    resp = client.post("/_dash-update-component", json=body)
    assert resp.status_code == 200, resp.data[:500]
    data = resp.get_json()["response"]["lab-download"]["data"]
    assert "[controller.gains.z]" in data["content"] and data["filename"] == "z-step-gains.toml"
    body["state"][-2]["value"] = "NED"  # another frame than the scenario's: a scenario file
    data = client.post("/_dash-update-component", json=body).get_json()["response"][
        "lab-download"]["data"]
    assert data["filename"] == "z-step-NED-ideal.toml" and 'frame = "NED"' in data["content"]
    # a bad field: the main callback answers with a message, never a server error
    outs = [("lab-response", "figure"), ("lab-commands", "figure"), ("lab-bode", "figure"),
            ("lab-metrics", "children"), ("lab-message", "children")]
    bad = {**values, "gain-z-N": -1.0}
    body = {"output": ".." + "...".join(f"{i}.{p}" for i, p in outs) + "..",
            "outputs": [{"id": i, "property": p} for i, p in outs],
            "inputs": [{"id": i, "property": "value", "value": bad[i]} for i in ids]
            + [{"id": "lab-frame", "property": "value", "value": "ENU"},
               {"id": "lab-actuators", "property": "value", "value": "ideal"},
               {"id": "lab-loop", "property": "value", "value": "z"}],
            "state": [], "changedPropIds": ["gain-z-N.value"]}
    resp = client.post("/_dash-update-component", json=body)
    assert resp.status_code == 200, resp.data[:500]
    assert "gain-z-N" in resp.get_json()["response"]["lab-message"]["children"]


def test_a_bad_toggle_posted_to_dash_gets_a_message_not_a_server_error(spec, values, caplog):
    from quadlab.lab import create_app

    client = create_app("thesis", "z-step").server.test_client()
    for frame, actuators, where in (("XYZ", "ideal", "lab-frame"), (None, "ideal", "lab-frame"),
                                    (5, "ideal", "lab-frame"), ("ENU", "fast", "lab-actuators"),
                                    ("NED", None, "lab-actuators")):
        resp = client.post("/_dash-update-component",
                           json=update_request(spec, values, frame, actuators))
        assert resp.status_code == 200, resp.data[:500]
        message = resp.get_json()["response"]["lab-message"]["children"]
        assert message.startswith(f"{where}: must be one of") and repr(
            frame if where == "lab-frame" else actuators) in message, message
    assert not [r for r in caplog.records if r.levelname in ("ERROR", "CRITICAL")]
    # the download and the optimise button refuse it too (no file, a message)
    with pytest.raises(compute.LabError, match="lab-actuators"):
        compute.start_optimisation(spec, values, "ENU", "fast", "z")


def test_show_runs_the_app_inline_for_jupyter(monkeypatch):
    import dash

    from quadlab.lab import show

    calls = []
    monkeypatch.setattr(dash.Dash, "run", lambda self, **kw: calls.append(kw))
    app = show("thesis", "roll-step", port=8123)  # no notebook needed to build it
    assert isinstance(app, dash.Dash)
    assert calls and calls[0]["jupyter_mode"] == "inline" and calls[0]["port"] == 8123
    assert app.quadlab_spec.experiment == "roll-step"


def test_the_lab_rejects_what_it_cannot_show(capsys, monkeypatch):
    assert main(["lab", "--experiment", "nope", "--no-browser"]) == 2
    assert "no experiment named 'nope'" in capsys.readouterr().err
    assert main(["lab", str(ROOT / "examples" / "circle_se3.toml"), "--no-browser"]) == 2
    assert "the lab tunes the PID cascade" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "dash", None)  # the extra not installed
    assert main(["lab", "--no-browser"]) == 2
    assert ("install it with: pip install 'plotly>=5.18' 'dash>=2.14' (or pip install "
            "'.[lab]'") in capsys.readouterr().err


@pytest.mark.parametrize("port", ["abc", "70000", "-1", "8050.5"])
def test_a_bad_port_is_named(capsys, port):
    assert main(["lab", "--no-browser", "--port", port]) == 2
    err = capsys.readouterr().err
    assert f"--port: a port number 1-65535, got '{port}'" in err, err


def test_a_port_in_use_is_named(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        assert main(["lab", "--no-browser", "--port", str(port)]) == 4
    assert f"--port {port}: the port is in use" in capsys.readouterr().err


# ------------------------------------------------------------------ the command, served
def _doc_commands() -> list[list[str]]:
    """The `quadlab lab` lines of docs/lab.md and of the README's lab section."""
    import shlex

    lines = []
    for text in ((ROOT / "docs" / "lab.md").read_text(encoding="utf-8"),
                 (ROOT / "README.md").read_text(encoding="utf-8").split("## Interactive lab",
                                                                       1)[1]):
        for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
            lines += [shlex.split(ln, comments=True) for ln in block.splitlines()
                      if ln.startswith("quadlab lab")]
    return lines


def _start(args: list[str]) -> tuple[subprocess.Popen, int]:
    """`quadlab lab ...` as a user types it, on a free port and without a browser."""
    port = _free_port()
    args = [a for a in args if a != "--no-browser"]
    if "--port" in args:
        i = args.index("--port")
        del args[i:i + 2]
    cmd = [sys.executable, "-m", "quadlab.cli", *args[1:], "--no-browser", "--port", str(port)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "BROWSER": "true"})
    return proc, port


def _get_page(proc: subprocess.Popen, port: int) -> str:
    line = ""
    deadline = time.monotonic() + 120
    while "serving on" not in line and time.monotonic() < deadline:
        line = proc.stdout.readline()
        assert line or proc.poll() is None, proc.stderr.read()
    url = re.search(r"(http://\S+)", line).group(1)
    assert url == f"http://127.0.0.1:{port}/"
    for _ in range(200):
        try:
            with urllib.request.urlopen(url, timeout=10) as resp:
                assert resp.status == 200
                return resp.read().decode()
        except (ConnectionError, urllib.error.URLError):
            time.sleep(0.1)
    raise AssertionError(f"{url} did not answer")


def test_quadlab_lab_serves_its_url():
    """The command as a process: it prints its URL and serves the page there."""
    proc, port = _start(["quadlab", "lab", "--no-browser"])
    try:
        assert "quadlab lab" in _get_page(proc, port)
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_the_documented_commands_run(monkeypatch, capsys):
    """Each `quadlab lab` line of the docs, in process: the app it builds serves its page."""
    import webbrowser

    import dash

    served = []

    def run(self, **kw):  # instead of serving until interrupted
        assert self.server.test_client().get("/").status_code == 200
        served.append((self.quadlab_spec.experiment, kw["host"], kw["port"]))

    monkeypatch.setattr(dash.Dash, "run", run)
    opened = []
    monkeypatch.setattr(webbrowser, "open", lambda url: opened.append(url))
    commands = sorted({tuple(c) for c in _doc_commands()})
    assert ("quadlab", "lab") in commands and len(commands) >= 3
    monkeypatch.chdir(ROOT)
    for args in commands:
        args = list(args)
        if "--port" not in args:
            args += ["--port", str(_free_port())]
        assert main(args[1:]) == 0, capsys.readouterr().err
        port = args[args.index("--port") + 1]
        assert f"serving on http://127.0.0.1:{port}/" in capsys.readouterr().out
    assert [s[0] for s in served] == ["z-step", "z-step-dom", "roll-step"]
    assert all(h == "127.0.0.1" for _, h, _ in served)
    time.sleep(1.0)  # the browser opens after the server starts
    assert len(opened) == 2  # not with --no-browser


# ------------------------------------------------------------------ a real browser
@pytest.fixture(scope="module")
def served_app():
    from werkzeug.serving import make_server

    from quadlab.lab import create_app

    app = create_app("thesis", "z-step")
    server = make_server("127.0.0.1", _free_port(), app.server, threaded=True)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_port}/"
    server.shutdown()
    thread.join(timeout=10)


def _wait(predicate, timeout=20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError("timed out")


def _type(box, text):
    from selenium.webdriver.common.keys import Keys

    box.send_keys(Keys.CONTROL, "a")  # then one key: one input event, one callback
    box.send_keys(text)


def test_the_page_in_a_browser_follows_a_new_gain(browser, served_app, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    browser.get(served_app)
    metric_text = lambda: browser.find_element(By.ID, "metric-z-overshoot_pct").text  # noqa: E731
    _wait(lambda: browser.find_elements(By.ID, "metric-z-overshoot_pct"))
    before = metric_text()
    assert float(before) == pytest.approx(18.55, abs=0.05)
    y_js = ("const g = document.getElementById('lab-response').querySelector('.js-plotly-plot');"
            "return g && g.data ? g.data[0].y.slice(0, 400) : null;")
    y_before = _wait(lambda: browser.execute_script(y_js))
    browser.execute_script(_bench_lab()._WATCH)
    box = browser.find_element(By.ID, "gain-z-kp")
    assert box.tag_name == "input" and float(box.get_attribute("value")) == 20.0
    _type(box, "3")
    _wait(lambda: metric_text() != before)
    assert math.isfinite(float(metric_text()))
    y_after = _wait(lambda: (lambda y: y if y != y_before else None)(
        browser.execute_script(y_js)))
    assert y_after != y_before
    # the slider follows the box, and the box the slider (a key on its thumb)
    shown = metric_text()
    browser.find_element(By.CSS_SELECTOR, "#slider-z-kp [role=slider]").send_keys(
        Keys.ARROW_RIGHT)
    _wait(lambda: float(box.get_attribute("value")) > 3.0)
    _wait(lambda: metric_text() != shown)
    # the round trip, a key to the redrawn metrics and response (printed, not asserted:
    # performance is the benchmark's business; docs/lab.md quotes it)
    rounds = []
    for text in ("4", "6", "30"):
        shown = metric_text()
        _type(box, text)
        _wait(lambda shown=shown: metric_text() != shown)
        time.sleep(0.4)
        lab = browser.execute_script("return window.__lab;")
        t_in = lab["input"][-1]
        drawn = [min(t for t in times if t > t_in) for times in lab["plots"].values()]
        requests = browser.execute_script(
            "return performance.getEntriesByType('resource').filter(e => e.name.includes("
            "'_dash-update-component')).map(e => [e.startTime, e.responseEnd]);")
        sent, answered = min((r for r in requests if r[0] > t_in), key=lambda r: r[0])
        rounds.append((sent - t_in, answered - t_in,
                       min(t for t in lab["metrics"] if t > t_in) - t_in, max(drawn) - t_in))
    print("\nbrowser round trips, ms from a key to: the request sent / answered / the new "
          "metrics shown / all three figures redrawn: "
          + ", ".join(" / ".join(f"{v:.0f}" for v in r) for r in rounds))
    # bad input: a message in the page, the server still answers
    n_box = browser.find_element(By.ID, "gain-z-N")
    _type(n_box, "-3")
    message = _wait(lambda: browser.find_element(By.ID, "lab-message").text)
    assert "gain-z-N" in message and "negative" in message
    _type(n_box, "100")
    _wait(lambda: not browser.find_element(By.ID, "lab-message").text)
    browser.find_element(By.TAG_NAME, "h3").click()  # no focus ring in the picture
    shot = tmp_path / "lab.png"
    browser.save_screenshot(str(shot))
    assert shot.stat().st_size < 300_000
    if os.environ.get("QUADLAB_UPDATE_SCREENSHOTS"):  # docs/img/lab.png (README)
        shutil.copyfile(shot, ROOT / "docs" / "img" / "lab.png")
    # the frame: the z gains change sign and the thesis's step flies the same
    shown = metric_text()
    browser.find_element(By.CSS_SELECTOR, "#lab-frame input[value='NED']").click()
    _wait(lambda: float(box.get_attribute("value")) == -30.0)
    assert float(browser.find_element(By.ID, "gain-z-kd").get_attribute("value")) == -8.0
    time.sleep(0.5)
    _wait(lambda: metric_text() == shown and not browser.find_element(By.ID, "lab-message").text)
    # optimise: the tuner in a thread, its progress polled, the tuned gains in the fields
    browser.find_element(By.ID, "lab-optimise").click()
    _wait(lambda: "optimised z" in browser.find_element(By.ID, "lab-progress").text, 120)
    _wait(lambda: float(box.get_attribute("value")) != -30.0)
    _wait(lambda: metric_text() != shown)
    assert float(metric_text()) <= 10.0 + 1e-6  # the tuner's overshoot limit


def test_the_stability_check_agrees_with_the_margins(spec):
    from quadlab.tuning.frequency import loop_model, margins

    sc = spec.scenario
    for kp in (20.0, -20.0, 3.0, 200.0):
        for lp in spec.tunable:
            g = sc.controller.loop(lp).with_gains(kp, 0.75, 8.0 if lp == "z" else 0.6)
            model = loop_model(sc.vehicle, lp, "ENU", g.h, sc.config, sc.disturbances)
            assert compute._max_pole(g, model) == pytest.approx(margins(g, model).max_pole,
                                                                abs=1e-9)


def test_the_position_experiment_has_a_panel_per_loop():
    spec = compute.load_spec("thesis", "position")
    assert spec.loops == ("x", "y", "z", "roll", "pitch", "yaw")
    values = compute.initial_values(spec)
    ev = compute.evaluate(spec, {**values, "gain-x-kp": 2.0}, bode_loop="roll")
    assert ev.ok, ev.messages
    assert [d["name"] for d in ev.response["data"][::2]] == ["x", "y", "z"]
    assert ev.metrics["x"]["overshoot_pct"] is not None and ev.thesis == {}


def test_the_lab_benchmark_runs(capsys):
    bench = _bench_lab()
    bench.main(["--repeat", "2"])
    out = capsys.readouterr().out
    assert "x the bare flight" in out and "over HTTP" in out


def test_the_benchmarks_browser_round_trip_runs(browser, served_app):
    """`bench_lab.py --browser N`'s measurement (its Chromium is the fixture's here)."""
    bench = _bench_lab()
    (row,) = bench.browser_round_trips(browser, served_app, 1)
    sent, answered, metrics, drawn = row
    assert 0 < sent < answered <= drawn and answered <= metrics


# ------------------------------------------------ malformed requests (issue 27, family h)
def _malformed_bodies(spec, values):
    good = update_request(spec, values)
    deep = "[" * 100_000 + "]" * 100_000
    job = {"output": "..lab-job.data...lab-poll.disabled...lab-progress.children..."
                     "lab-progress-bar.value...lab-tuned.data...lab-optimise.disabled..",
           "inputs": [{"id": "lab-optimise", "property": "n_clicks", "value": None},
                      {"id": "lab-poll", "property": "n_intervals", "value": 3}]}
    return {
        "an array": json.dumps([good]),
        "missing inputs": json.dumps({k: v for k, v in good.items() if k != "inputs"}),
        "1000 extra inputs": json.dumps({**good, "inputs": good["inputs"] + [
            {"id": f"x{k}", "property": "value", "value": k} for k in range(1000)]}),
        "a 100k-deep list": deep,
        "a 100k-deep value": json.dumps(good)[:-1] + ', "extra": ' + deep + "}",
        "a deep value": json.dumps({**good, "inputs": [{**good["inputs"][0], "value":
                                                        [[[[1]]]]}] + good["inputs"][1:]}),
        "an unknown output": json.dumps({**good, "output": "lab-nosuch.figure"}),
        "garbage changedPropIds": json.dumps({**good, "changedPropIds": [{"a": 1}, 5]}),
        "unknown changedPropIds": json.dumps({**good, "changedPropIds": ["nosuch.value"]}),
        "a dict as job id": json.dumps({**job, "state": [
            {"id": "lab-job", "property": "data", "value": {"a": 1}}]}),
        "not JSON": "{output: 1",
        "a number": "42",
        "inputs of the wrong ids": json.dumps({**good, "inputs": [
            {**d, "id": d["id"] + "x"} for d in good["inputs"]]}),
        "an input without an id": json.dumps({**good, "inputs": [{"property": "value"}]
                                              + good["inputs"][1:]}),
    }


def test_malformed_dash_bodies_get_a_400_with_a_message_never_a_500(spec, values, caplog):
    from quadlab.lab import create_app

    client = create_app("thesis", "z-step").server.test_client()
    for name, raw in _malformed_bodies(spec, values).items():
        resp = client.post("/_dash-update-component", data=raw,
                           content_type="application/json")
        assert 400 <= resp.status_code < 500, (name, resp.status_code, resp.data[:300])
        assert "malformed request" in resp.get_json()["error"], name
    big = client.post("/_dash-update-component", data=b"[" + b" " * 2_000_000 + b"]",
                      content_type="application/json")
    assert big.status_code == 413
    assert not [r for r in caplog.records if r.levelname in ("ERROR", "CRITICAL")]
    # the page's own requests still go through
    resp = client.post("/_dash-update-component", json=update_request(spec, values))
    assert resp.status_code == 200


def test_an_unknown_loop_is_refused_in_the_page(spec, values):
    from quadlab.lab import create_app

    client = create_app("thesis", "z-step").server.test_client()
    for loop in ("nosuch", 5, ""):
        resp = client.post("/_dash-update-component",
                           json=update_request(spec, values, loop=loop))
        assert resp.status_code == 200
        message = resp.get_json()["response"]["lab-message"]["children"]
        assert message.startswith("lab-loop: must be one of"), message
    ev = compute.evaluate(spec, values, "ENU", "ideal", "nosuch")
    assert ev.response is None and "lab-loop" in ev.messages[0]
    assert compute.poll_optimisation({"a": 1})["state"] == "unknown"
    assert compute.poll_optimisation(["x"])["state"] == "unknown"


def test_the_compute_api_names_values_that_are_not_a_mapping(spec):
    assert compute.evaluate(spec, "abc").messages == [
        "values must map each field id to its value, got str"]
    with pytest.raises(compute.LabError, match="values must map"):
        compute.download_file(spec, ["x"], "ENU", "ideal")
