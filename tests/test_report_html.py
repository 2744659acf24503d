"""report.html: built from an output folder's files by ``--report`` or ``quadlab report DIR``
(the same file), self-contained, and working in a real browser (plots, 3-D flight, play)."""

import json
import os
import re
import shlex
import shutil
import sys
import time
from html.parser import HTMLParser
from pathlib import Path

import pytest

from quadlab.cli import main

ROOT = Path(__file__).resolve().parents[1]
pytest.importorskip("plotly")


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """``quadlab simulate --out D --report`` of the thesis z step (the derivative kick)."""
    out = tmp_path_factory.mktemp("report") / "z"
    code = main(["simulate", "--out", str(out), "--no-figures", "--experiment", "z-step",
                 "--report"])
    assert code == 0
    return out


class _Tags(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs = []  # (tag, attribute, value) of every src/href

    def handle_starttag(self, tag, attrs):
        for name, value in attrs:
            if name in ("src", "href") and value is not None:
                self.refs.append((tag, name, value))


def test_report_flag_and_report_command_write_the_same_file(flown, capsys):
    first = (flown / "report.html").read_bytes()
    manifest = json.loads((flown / "manifest.json").read_text())
    assert "report.html" in [f["name"] for f in manifest["files"]]  # in the same commit
    assert main(["report", str(flown)]) == 0
    assert f"wrote {flown / 'report.html'}" in capsys.readouterr().out
    assert (flown / "report.html").read_bytes() == first


def test_report_is_self_contained_and_holds_the_thesis_values(flown):
    text = (flown / "report.html").read_text(encoding="utf-8")
    tags = _Tags()
    tags.feed(text)
    remote = [r for r in tags.refs if r[0] in ("script", "link", "img", "iframe")
              and re.match(r"\s*(https?:)?//", r[2])]
    assert not remote
    assert text.count("* plotly.js v") == 1  # inlined once, not per figure
    assert "19 %, 2.6 s" in text  # the thesis's z step next to ours
    assert "rotors 1, 3: clockwise" in text and "rotors 2, 4: counter-clockwise" in text
    assert "(axis clipped" in text  # U1's 832 N kick is annotated, the axis readable
    for name in ("z-step-outputs", "z-step-inputs", "z-step-flight3d"):
        assert f'data-name="{name}"' in text
    from plotly.offline import get_plotlyjs

    # the figures' data (docs/reports.md, "Size"): 881 kB before rounding and fewer frames
    assert len(text.encode()) - len(get_plotlyjs().encode()) < 600_000


def test_report_in_a_browser_renders_and_plays(flown, browser, tmp_path):
    from selenium.webdriver import ActionChains
    from selenium.webdriver.common.by import By

    browser.get_log("browser")  # drop what an earlier page logged
    browser.get((flown / "report.html").as_uri())
    severe = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert not severe, severe
    n = browser.execute_script("return document.querySelectorAll('.js-plotly-plot').length")
    assert n == 3
    gid = "fig-2-z-step-flight3d"
    assert browser.execute_script(
        f"var g = document.getElementById('{gid}'); return !!(g._fullLayout.scene && "
        "g._fullLayout.scene._scene) && g.querySelectorAll('canvas').length > 0")
    state = (f"var g = document.getElementById('{gid}'); "
             "return [g._fullLayout._currentFrame || null, g._fullLayout.sliders[0].active]")
    assert browser.execute_script(state) == [None, 0]
    el = browser.find_element(By.ID, gid)
    browser.execute_script("arguments[0].scrollIntoView()", el)
    play, pause = el.find_elements(By.CSS_SELECTOR, ".updatemenu-button")[:2]
    assert (play.text, pause.text) == ("play", "pause")
    def wait(condition, seconds=20):
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not condition(browser.execute_script(state)):
            time.sleep(0.2)
        return browser.execute_script(state)

    ActionChains(browser).move_to_element(play).click().perform()
    assert wait(lambda s: s[1] >= 3)[1] >= 3  # playing moves the slider along the frames
    ActionChains(browser).move_to_element(pause).click().perform()
    last = [None]

    def still(s):
        same, last[0] = s == last[0], s
        time.sleep(0.3)
        return same

    paused = wait(still)
    assert paused[1] >= 3 and paused[0] == f"f{paused[1]}"  # paused on the frame shown
    time.sleep(0.6)
    assert browser.execute_script(state) == paused  # pause holds it
    rail = el.find_element(By.CSS_SELECTOR, ".slider-rail-rect")
    ActionChains(browser).move_to_element_with_offset(
        rail, int(rail.size["width"] * 0.4), 0).click().perform()  # near the rail's end
    frame, active = wait(lambda s: s[1] > paused[1] + 20 and s[0] == f"f{s[1]}")
    assert active > paused[1] + 20 and frame == f"f{active}"  # the slider sets the frame
    assert not [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    browser.execute_script("arguments[0].scrollIntoView({block: 'start'})", el)
    shot = tmp_path / "report.png"
    browser.save_screenshot(str(shot))
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) < 300_000
    if os.environ.get("QUADLAB_UPDATE_SCREENSHOTS"):  # docs/img/report.png (README)
        shutil.copyfile(shot, ROOT / "docs" / "img" / "report.png")


def test_without_plotly_the_command_says_how_to_install_it(flown, tmp_path, monkeypatch,
                                                          capsys):
    monkeypatch.setitem(sys.modules, "plotly", None)
    monkeypatch.setitem(sys.modules, "plotly.graph_objects", None)
    assert main(["report", str(flown)]) == 2
    assert ("install it with: pip install 'plotly>=5.18' 'dash>=2.14' (or pip install "
            "'.[lab]'") in capsys.readouterr().err
    out = tmp_path / "none"
    code = main(["simulate", "--out", str(out), "--no-figures", "--experiment", "z-step",
                 "--report"])
    assert code == 2 and not out.exists()  # failed before the flights, nothing written
    assert "pip install 'plotly>=5.18' 'dash>=2.14'" in capsys.readouterr().err


def test_a_missing_file_is_named(flown, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(flown, copy)
    (copy / "z-step.csv").unlink()
    assert main(["report", str(copy)]) == 2
    err = capsys.readouterr().err
    assert "z-step.csv" in err and "time series of experiment 'z-step'" in err
    assert main(["report", str(tmp_path / "nowhere")]) == 2


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """``quadlab sweep`` of a 3 x 2 roll grid with ``--report`` (its envelope.csv too)."""
    tmp = tmp_path_factory.mktemp("sweep")
    study = tmp / "sweep.toml"
    study.write_text('[study]\nscenario = "thesis"\nexperiment = "roll-step"\n\n[sweep]\n'
                     '"gains.roll.kp" = { start = 2.0, stop = 8.0, num = 3 }\n'
                     '"gains.roll.kd" = { start = 0.4, stop = 1.2, num = 2 }\n')
    sw = tmp / "sw"
    assert main(["sweep", str(study), "--out", str(sw), "--no-figures", "--report"]) == 0
    return sw


def test_sweep_report_has_heat_maps(swept, capsys):
    sw = swept
    text = (sw / "report.html").read_text(encoding="utf-8")
    assert 'data-name="map-roll-itae"' in text and '"type":"heatmap"' in text
    assert 'data-name="hist-roll.settling_time_2pct"' in text
    assert (sw / "envelope.csv").read_text().startswith("# quadlab envelope: loop roll, unit "
                                                        "rad, members 6")
    capsys.readouterr()


def test_histogram_of_the_report_counts_the_unsettled_members():
    import numpy as np

    from quadlab.report.html import _histogram, require_plotly
    from quadlab.report.model import Histogram

    fig = _histogram(require_plotly(), Histogram(
        "z.settling_time_2pct", "z: settling time 2 % [s]", "settling time 2 % [s]",
        "not settled", np.array([0.5, 0.7, np.nan, 0.6, np.nan])))
    bars = {tr.name: tr for tr in fig.data}
    assert list(bars["not settled"].y) == [2] and sum(bars["members"].y) == 3
    assert "5 completed members, 2 not settled" in fig.layout.title.text


def test_flight_animation_draws_the_attitude(monkeypatch):
    import numpy as np

    from quadlab import Vehicle
    from quadlab.report.html import flight_animation

    v = Vehicle.preset("benigno2015")
    t = np.linspace(0.0, 2.0, 201)
    x = np.zeros((t.size, 12))
    x[:, 4] = 1.0  # hovering at 1 m ...
    x[:, 6] = 0.5 * t / 2.0  # ... rolling to 0.5 rad
    fig = flight_animation(t, x, v, "ENU", max_frames=11)
    assert [f.name for f in fig.frames] == [f"f{k}" for k in range(11)]
    assert len(fig.layout.sliders[0].steps) == 11
    arms = fig.frames[-1].data[1]  # rotor 1 at +x, 3 at -x; then 2 at +y, 4 at -y (rolled)
    p2 = np.array([arms.x[3], arms.y[3], arms.z[3]])
    # drawn at 1e-4 of the box (~1.2 m here)
    assert np.allclose(p2, [0.0, v.l * np.cos(0.5), 1.0 + v.l * np.sin(0.5)], atol=1e-4)
    p1 = np.array([arms.x[0], arms.y[0], arms.z[0]])
    assert np.allclose(p1, [v.l, 0.0, 1.0], atol=1e-4)  # a roll leaves the x arm in place
    assert "drawn" not in fig.layout.title.text  # to scale
    x[:, 2] = 20.0 * t  # a 40 m flight: the vehicle is drawn larger, and the title says so
    assert "(vehicle drawn 10 times its size)" in flight_animation(t, x, v).layout.title.text
    with pytest.raises(ValueError, match="shape"):
        flight_animation(t, x[:, :6], v)


def _doc_commands():
    text = (ROOT / "docs" / "reports.md").read_text(encoding="utf-8")
    code = re.search(r"```bash\n(.*?)```", text, flags=re.S).group(1)
    return [shlex.split(line, comments=True) for line in code.splitlines()
            if line.startswith("quadlab ")]


def test_docs_commands_run_as_a_user_chains_them(tmp_path, monkeypatch, capsys):
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    monkeypatch.chdir(tmp_path)
    commands = _doc_commands()
    assert len(commands) >= 5
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"```bash\n(.*?)```", readme[readme.index("### Reports"):], re.S).group(1)
    shown = [shlex.split(line, comments=True) for line in block.splitlines() if line.strip()]
    assert shown and shown == commands[:len(shown)]  # the README's lines are run here too
    for args in commands:
        code = main(args[1:])
        cap = capsys.readouterr()
        assert code == 0, (args, cap.err[-1500:])
    for path in ("results/report.html", "mc/report.html", "gains-report.html"):
        assert (tmp_path / path).read_text(encoding="utf-8").count("* plotly.js v") == 1, path
    mc = (tmp_path / "mc" / "report.html").read_text(encoding="utf-8")
    assert 'data-name="hist-z.settling_time_2pct"' in mc and 'data-name="envelope"' in mc
    assert "8 members (the first completed ones)" in mc
    cmp = (tmp_path / "cmp" / "report.html").read_text(encoding="utf-8")
    assert cmp.count('src="data:image/png;base64,') == 6  # the six cases' figures
    assert "plotly.js v" not in cmp  # no interactive figure: no library either
    assert "<td>z-step</td><td>pid</td><td>completed</td>" in cmp
    assert "<th>z ts2% [s]</th>" in cmp and "<th>z OS [%]</th>" in cmp  # settling times
    assert "plotly.js is embedded" not in cmp and "holds no plotly.js" in cmp
    tune = (tmp_path / "gains-report.html").read_text(encoding="utf-8")
    assert 'data-name="tune-roll"' in tune and "[controller.gains.roll]" in tune
    assert main(["report", "gains.toml"]) == 0  # rebuilt from gains-tune.json
    assert (tmp_path / "gains-report.html").read_text(encoding="utf-8") == tune


def _hover(frame, psi, n=21):
    import numpy as np

    t = np.linspace(0.0, 1.0, n)
    x = np.zeros((n, 12))
    x[:, 4] = 1.0 if frame == "ENU" else -1.0  # 1 m up
    x[:, 10] = psi
    return t, x


def _drawn(fig, k=-1):
    """The traces of frame ``k`` by name (the animated ones: travelled ... rotor numbers)."""
    import numpy as np

    names = [tr.name for tr in fig.data[1:]]
    return {name: np.array([tr.x, tr.y, tr.z], dtype=float).T
            for name, tr in zip(names, fig.frames[k].data)}


def test_ned_flight_is_drawn_as_the_same_vehicle_not_its_mirror_image():
    import numpy as np

    from quadlab import Vehicle
    from quadlab.report.html import flight_animation

    v = Vehicle.preset("benigno2015")
    # the same physical attitude: heading 30 deg east of north; ENU measures psi from east
    # towards north, NED from north towards east
    ned = flight_animation(*_hover("NED", np.radians(30.0)), v, "NED")
    enu = flight_animation(*_hover("ENU", np.radians(60.0)), v, "ENU")
    a, b = _drawn(ned), _drawn(enu)
    assert set(a) == set(b) and len(a) == 7
    for name in a:  # arms, both spin arrows, nose, thrust axis, rotor numbers
        np.testing.assert_allclose(a[name], b[name], atol=2e-4, err_msg=name)
    assert list(ned.frames[-1].data[6].text or ned.data[7].text) == \
        list(enu.data[7].text)  # "1 CW", "2 CCW", ... at the same places
    nose = a["nose (body +x)"][0]
    assert np.isclose(np.degrees(np.arctan2(nose[0], nose[1])), 30.0, atol=0.1)  # from N
    scene = ned.layout.scene
    assert (scene.xaxis.title.text, scene.yaxis.title.text, scene.zaxis.title.text) == (
        "East = y_NED [m]", "North = x_NED [m]", "Up = -z_NED [m]")
    assert scene.zaxis.range[0] < scene.zaxis.range[1] and a["arms"][0, 2] > 0.5  # up is up
    # the spin arrows of rotor 2 (left of the nose): counter-clockwise seen from above in
    # the drawn frame: its points' angle about the rotor centre grows along the arc
    arms = a["arms"]
    centre = arms[3]  # rotor 2
    ccw = a["rotors 2, 4: counter-clockwise"]
    arc = ccw[: np.flatnonzero(np.isnan(ccw[:, 0]))[0]]
    ang = np.unwrap(np.arctan2(arc[:, 1] - centre[1], arc[:, 0] - centre[0]))
    assert np.all(np.diff(ang) > 0)
    # rotor 2 is on the left of the nose seen from above (z up, right-handed)
    middle = arms[[0, 1, 3, 4]].mean(axis=0)
    fwd, side = nose - middle, centre - middle
    assert fwd[0] * side[1] - fwd[1] * side[0] > 0


def test_positive_yaw_turns_the_nose_counter_clockwise_seen_from_above_in_enu():
    import numpy as np

    from quadlab import Vehicle
    from quadlab.report.html import flight_animation

    v = Vehicle.preset("benigno2015")
    t, x = _hover("ENU", 0.0)
    x[:, 10] = np.linspace(0.0, 1.0, t.size)  # psi 0 -> 1 rad
    fig = flight_animation(t, x, v, "ENU", max_frames=5)
    heading = [np.arctan2(*(_drawn(fig, k)["nose (body +x)"][0, 1::-1])) for k in range(5)]
    assert np.all(np.diff(heading) > 0) and np.isclose(heading[-1], 1.0, atol=1e-3)
    t, x = _hover("NED", 0.0)
    x[:, 10] = np.linspace(0.0, 1.0, t.size)  # NED psi: clockwise seen from above
    fig = flight_animation(t, x, v, "NED", max_frames=5)
    heading = [np.arctan2(*(_drawn(fig, k)["nose (body +x)"][0, 1::-1])) for k in range(5)]
    assert np.all(np.diff(heading) < 0)  # north towards east: clockwise on the screen


def test_figure_legends_and_slider_are_readable():
    import numpy as np

    from quadlab import INPUT_NAMES, STATE_NAMES, Vehicle
    from quadlab.report.html import _input_figure, _time_figure, flight_animation, require_plotly
    from quadlab.report.model import Flight, command_panels, loop_panels

    go = require_plotly()
    n = 400
    t = np.linspace(0.0, 4.0, n)
    v = Vehicle.preset("benigno2015")
    states = np.tile(np.sin(t)[:, None], (1, len(STATE_NAMES)))
    cmd = np.tile(2 * np.sin(t)[:, None], (1, len(INPUT_NAMES)))
    flight = Flight("e", "completed", None, "ENU", v, t, states,
                    loop_panels(t, states, np.ones((n, 6))),
                    command_panels(t, cmd, np.clip(cmd, -1, 1),  # applied differs in all four
                                   [(-1.0, 1.0)] * 4), (), "", ())
    fig = _time_figure(go, flight)
    lines = [tr.name for tr in fig.data if tr.name != "reference"]
    assert lines == ["x", "y", "z", "roll phi", "pitch theta", "yaw psi"]
    assert all(tr.showlegend is not False for tr in fig.data if tr.name != "reference")
    fig = _input_figure(go, flight)
    applied = [tr for tr in fig.data if tr.name == "applied"]
    assert len(applied) == 4 and [tr.showlegend for tr in applied].count(True) == 1
    states = np.zeros((n, 12))
    anim = flight_animation(t, states, v)
    slider = anim.layout.sliders[0]
    assert len(slider.steps) == 100 and slider.font.color == "rgba(0,0,0,0)"  # no tick text
    assert slider.currentvalue.prefix == "t = " and slider.steps[50].label == f"{t[202]:.2f}"


def _copy(flown, tmp_path, keep_manifest=False):
    copy = tmp_path / "copy"
    shutil.copytree(flown, copy)
    if not keep_manifest:
        (copy / "manifest.json").unlink()  # a folder put together by hand
    return copy


@pytest.mark.parametrize("text, field", [("{}", "holds no experiment"),
                                          ("[]", "field '(top level: experiments by name)' "
                                                 "must be an object, got a list"),
                                          ('{"z-step": {"status": 3}}',
                                           "field 'z-step.status' must be a string"),
                                          ('{"z-step": {"status": "completed", '
                                           '"peak_commands": {"U1": {"peak_abs": "big"}}}}',
                                           "'z-step.peak_commands.U1.peak_abs' must be")])
def test_a_hand_edited_run_json_is_an_input_error_naming_the_field(flown, tmp_path, capsys,
                                                                   text, field):
    copy = _copy(flown, tmp_path)
    (copy / "run.json").write_text(text)
    assert main(["report", str(copy)]) == 2
    err = capsys.readouterr().err
    assert "run.json" in err and field in err and "internal error" not in err


def test_a_changed_file_is_refused_when_the_manifest_says_otherwise(flown, tmp_path, capsys):
    copy = _copy(flown, tmp_path, keep_manifest=True)
    lines = (copy / "z-step.csv").read_text().splitlines(keepends=True)
    (copy / "z-step.csv").write_text("".join(lines[:-100]))  # truncated at a line's end
    assert main(["report", str(copy)]) == 2
    err = capsys.readouterr().err
    assert "z-step.csv: changed since quadlab wrote it (sha256 differs from manifest.json)" \
        in err


def test_a_cut_row_an_empty_cell_and_nan_cells_are_named(flown, tmp_path, capsys):
    copy = _copy(flown, tmp_path)
    path = copy / "z-step.csv"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:-1]) + lines[-1][:25])  # cut mid-way
    assert main(["report", str(copy)]) == 2
    err = capsys.readouterr().err
    assert f"z-step.csv, line {len(lines)}: " in err and "cut mid-way" in err
    cells = lines[7].split(",")
    cells[3] = ""
    path.write_text("".join(lines[:7]) + ",".join(cells) + "".join(lines[8:]))
    assert main(["report", str(copy)]) == 2
    assert "z-step.csv, line 8: empty cell in column 4" in capsys.readouterr().err
    header = lines[0].strip().split(",")
    k = header.index("z")
    for i in (40, 41, 42):
        cells = lines[i].split(",")
        cells[k] = "nan"
        lines[i] = ",".join(cells)
    path.write_text("".join(lines))
    assert main(["report", str(copy)]) == 0
    text = (copy / "report.html").read_text(encoding="utf-8")
    assert f"z-step.csv: NaN or inf values in z (3 of {len(lines) - 1})" in text


def test_other_gains_and_a_lost_flight_are_marked(tmp_path, capsys):
    gains = tmp_path / "g.toml"
    gains.write_text("[controller.gains.z]\nkp = 10.0\nki = 0.5\nkd = 5.0\n")
    out = tmp_path / "g"
    assert main(["simulate", "--out", str(out), "--no-figures", "--experiment", "z-step",
                 "--gains", str(gains), "--report"]) == 0
    text = (out / "report.html").read_text(encoding="utf-8")
    assert "19 %, 2.6 s (thesis gains; this run used other gains)" in text
    assert "flown with the gains of" in text
    run = json.loads((out / "run.json").read_text())
    run["z-step"]["status"] = "lost control"
    (out / "manifest.json").unlink()
    (out / "run.json").write_text(json.dumps(run))
    assert main(["report", str(out)]) == 0
    text = (out / "report.html").read_text(encoding="utf-8")
    assert '<td class="bad">lost control</td>' in text
    assert '<td class="bad">z-step (lost control)</td>' in text
    capsys.readouterr()


def test_a_hand_edited_envelope_is_an_input_error(swept, tmp_path, capsys):
    copy = tmp_path / "sw"
    shutil.copytree(swept, copy)
    (copy / "manifest.json").unlink()
    env = copy / "envelope.csv"
    lines = env.read_text().splitlines(keepends=True)
    env.write_text("# my envelope\n" + "".join(lines[1:]))
    assert main(["report", str(copy)]) == 2
    err = capsys.readouterr().err
    assert "envelope.csv, line 1: expected '# quadlab envelope: loop LOOP" in err
    assert "internal error" not in err
    (copy / "summary.json").write_text('{"loops": []}')
    env.write_text("".join(lines))
    assert main(["report", str(copy)]) == 2
    assert "summary.json: field 'loops' must be an object, got a list" in \
        capsys.readouterr().err


def test_a_tune_data_file_without_loops_and_a_scenario_toml(tmp_path, capsys):
    gains = tmp_path / "gains.toml"
    gains.write_text("[controller.gains.roll]\nkp = 6.0\nki = 0.5\nkd = 0.8\n")
    (tmp_path / "gains-tune.json").write_text('{"title": "hand-made"}')
    assert main(["report", str(gains)]) == 2
    err = capsys.readouterr().err
    assert "gains-tune.json: field 'loops' is missing" in err
    assert main(["report", str(ROOT / "examples" / "waypoints.toml")]) == 2
    err = capsys.readouterr().err
    assert "not an output folder of quadlab nor a gains file written by quadlab tune " \
           "--report" in err and "quadlab tune --out" not in err


@pytest.mark.parametrize("manifest", ["", "garbage{", "{}", "[]", '{"quadlab": "1"}',
                                      '{"quadlab": "1", "files": 3}',
                                      '{"quadlab": "1", "files": []}',
                                      '{"quadlab": "1", "files": [{"name": "z-step.csv"}]}'])
def test_a_garbage_or_empty_manifest_does_not_skip_the_tamper_check(flown, tmp_path, capsys,
                                                                     manifest):
    """An edited CSV beside a manifest that cannot vouch for it is refused (issue 27 f):
    replacing manifest.json by garbage or {} must not turn the check off."""
    copy = _copy(flown, tmp_path, keep_manifest=True)
    lines = (copy / "z-step.csv").read_text().splitlines(keepends=True)
    (copy / "z-step.csv").write_text("".join(lines[:-100]))
    (copy / "manifest.json").write_text(manifest)
    assert main(["report", str(copy)]) == 2
    err = capsys.readouterr().err
    assert "manifest.json" in err and "internal error" not in err
    assert not (copy / "report.html").exists() or (flown / "report.html").exists()
