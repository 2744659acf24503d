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
    assert "install it with: pip install 'quadlab[lab]'" in capsys.readouterr().err
    out = tmp_path / "none"
    code = main(["simulate", "--out", str(out), "--no-figures", "--experiment", "z-step",
                 "--report"])
    assert code == 2 and not out.exists()  # failed before the flights, nothing written
    assert "pip install 'quadlab[lab]'" in capsys.readouterr().err


def test_a_missing_file_is_named(flown, tmp_path, capsys):
    copy = tmp_path / "copy"
    shutil.copytree(flown, copy)
    (copy / "z-step.csv").unlink()
    assert main(["report", str(copy)]) == 2
    err = capsys.readouterr().err
    assert "z-step.csv" in err and "time series of experiment 'z-step'" in err
    assert main(["report", str(tmp_path / "nowhere")]) == 2


def test_sweep_report_has_heat_maps(tmp_path, capsys):
    study = tmp_path / "sweep.toml"
    study.write_text('[study]\nscenario = "thesis"\nexperiment = "roll-step"\n\n[sweep]\n'
                     '"gains.roll.kp" = { start = 2.0, stop = 8.0, num = 3 }\n'
                     '"gains.roll.kd" = { start = 0.4, stop = 1.2, num = 2 }\n')
    sw = tmp_path / "sw"
    assert main(["sweep", str(study), "--out", str(sw), "--no-figures", "--report"]) == 0
    text = (sw / "report.html").read_text(encoding="utf-8")
    assert 'data-name="map-roll-itae"' in text and '"type":"heatmap"' in text
    assert 'data-name="hist-roll.settling_time_2pct"' in text
    assert (sw / "envelope.csv").read_text().startswith("# quadlab envelope: loop roll, unit "
                                                        "rad, members 6")
    capsys.readouterr()


def test_histogram_of_the_report_counts_the_unsettled_members():
    import numpy as np

    from quadlab.report.html import _histogram, require_plotly

    fig = _histogram(require_plotly(), np.array([0.5, 0.7, np.nan, 0.6, np.nan]),
                     "z: settling time 2 % [s]", "settling time 2 % [s]", "not settled")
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
    assert np.allclose(p2, [0.0, v.l * np.cos(0.5), 1.0 + v.l * np.sin(0.5)], atol=1e-5)
    p1 = np.array([arms.x[0], arms.y[0], arms.z[0]])
    assert np.allclose(p1, [v.l, 0.0, 1.0], atol=1e-5)  # a roll leaves the x arm in place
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
    tune = (tmp_path / "gains-report.html").read_text(encoding="utf-8")
    assert 'data-name="tune-roll"' in tune and "[controller.gains.roll]" in tune
    assert main(["report", "gains.toml"]) == 0  # rebuilt from gains-tune.json
    assert (tmp_path / "gains-report.html").read_text(encoding="utf-8") == tune
