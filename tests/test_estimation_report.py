"""Issue 28's results in the report and in studies: the estimation panel of a simulate
report (truth, estimate, its two-sigma band, the metrics.json estimation block), and a
Monte Carlo study's estimation statistics (summary.json, members.csv, printed)."""

import json
from pathlib import Path

import numpy as np
import pytest

from quadlab.cli import main
from quadlab.frames import STATE_NAMES
from quadlab.report.model import ESTIMATE_GROUPS, ReportError, simulate_model

ROOT = Path(__file__).resolve().parents[1]
EKF = ROOT / "examples" / "position_ekf.toml"


@pytest.fixture(scope="module")
def ekf_folder(tmp_path_factory):
    """``quadlab simulate examples/position_ekf.toml --out D --report`` (flown on the EKF)."""
    pytest.importorskip("plotly")
    out = tmp_path_factory.mktemp("ekf") / "ekf"
    assert main(["simulate", str(EKF), "--out", str(out), "--no-figures", "--report"]) == 0
    return out


def _csv(path):
    with path.open() as fh:
        header = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {h: data[:, i] for i, h in enumerate(header)}


def test_the_panel_is_the_estimate_its_band_and_the_metrics_block(ekf_folder):
    model = simulate_model(ekf_folder)
    (flight,) = model.flights
    panel = flight.estimation
    assert panel is not None
    d = _csv(ekf_folder / f"{flight.name}.csv")
    n = d["t"].size
    assert [g for g, _ in panel.groups] == [g for g, _ in ESTIMATE_GROUPS]
    drawn = [p.state for _, ps in panel.groups for p in ps]
    assert drawn == ["x", "y", "z", "xd", "yd", "zd", "phi", "theta", "psi"]
    for _, ps in panel.groups:
        for p in ps:
            assert p.lower is not None and p.upper is not None  # the EKF has a covariance
            for s in (p.truth, p.estimate, p.lower, p.upper):
                assert s.t.size == s.y.size == n
                np.testing.assert_array_equal(s.t, d["t"])
            np.testing.assert_array_equal(p.truth.y, d[p.state])
            np.testing.assert_array_equal(p.estimate.y, d[f"est_{p.state}"])
            np.testing.assert_allclose(p.upper.y, d[f"est_{p.state}"] + 2 * d[f"std_{p.state}"])
            np.testing.assert_allclose(p.lower.y, d[f"est_{p.state}"] - 2 * d[f"std_{p.state}"])
            assert np.all(p.upper.y > p.lower.y)  # a band, not a line
    block = json.loads((ekf_folder / "metrics.json").read_text())[flight.name]["estimation"]
    rows = {r[0]: r for r in panel.table.rows}
    for _, states in ESTIMATE_GROUPS:
        for state, label, _unit in states:
            assert rows[label][2] == block["rms"][state]
            assert rows[label][3] == block["coverage_2sigma"][state]
    assert panel.converge_time == block["converge_time"]
    stats = dict(panel.summary.rows)
    assert stats["mean NEES (9 degrees of freedom)"] == block["nees_mean"]
    assert stats["horizontal RMS error [m]"] == block["rms_horizontal"]
    # the report holds the panel: its tables and its figure
    text = (ekf_folder / "report.html").read_text()
    assert f'data-name="{flight.name}-estimation"' in text and "mean NEES" in text


def test_no_panel_without_an_estimator(tmp_path):
    out = tmp_path / "z"
    assert main(["simulate", "--out", str(out), "--no-figures", "--experiment", "z-step"]) == 0
    (flight,) = simulate_model(out).flights
    assert flight.estimation is None


def test_a_hand_edited_estimation_block_is_named(ekf_folder, tmp_path):
    import shutil

    folder = tmp_path / "edited"
    shutil.copytree(ekf_folder, folder)
    (folder / "manifest.json").unlink(missing_ok=True)
    path = folder / "metrics.json"
    metrics = json.loads(path.read_text())
    (name,) = metrics
    metrics[name]["estimation"]["rms"]["x"] = "small"
    path.write_text(json.dumps(metrics))
    with pytest.raises(ReportError, match=rf"'{name}\.estimation\.rms\.x'"):
        simulate_model(folder)


def test_the_estimation_panel_renders_in_a_browser(ekf_folder, browser):
    browser.get_log("browser")
    browser.get((ekf_folder / "report.html").as_uri())
    assert not [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    traces = browser.execute_script(
        "var g = document.querySelector('.figure[data-name$=\"-estimation\"] .js-plotly-plot');"
        "if (!g) { return null; }"
        "return g._fullData.map(function (t) { return [t.name, t.fill, t.y.length,"
        " g.querySelectorAll('.scatterlayer .trace').length]; });")
    assert traces is not None, "no estimation figure drawn"
    names = [t[0] for t in traces]
    # per state drawn: the band's two edges (filled between), the truth, the estimate
    assert names.count("truth") == names.count("estimate") == 9
    assert sum(t[1] == "tonexty" for t in traces) == 9
    assert all(t[2] > 10 for t in traces)
    assert traces[0][3] == len(traces)  # every trace has its SVG group


STUDY = """
[study]
scenario = "{scenario}"
samples = 4
seed = 3
[parameters]
m = {{ dist = "uniform", rel = 0.1 }}
"""


def test_a_study_of_an_ekf_scenario_has_its_estimation_statistics(tmp_path, capsys):
    f = tmp_path / "ekf_mc.toml"
    f.write_text(STUDY.format(scenario=EKF.as_posix()))
    out = tmp_path / "mc"
    assert main(["montecarlo", str(f), "--out", str(out), "--no-figures"]) == 0
    text = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    est = summary["estimation"]
    assert est["members"] == summary["completed"] == 4
    with (out / "members.csv").open() as fh:
        header = fh.readline().strip().split(",")
    data = np.genfromtxt(out / "members.csv", delimiter=",", skip_header=1)
    cols = {h: data[:, i] for i, h in enumerate(header)}
    for s in STATE_NAMES:
        v = cols[f"estimation.rms.{s}"]
        assert np.all(np.isfinite(v)) and np.all(v > 0)
        assert est["rms"][s]["median"] == pytest.approx(float(np.median(v)))
        assert est["rms"][s]["p95"] == pytest.approx(float(np.percentile(v, 95)))
    nees = cols["estimation.nees_mean"]
    assert est["nees_mean"]["median"] == pytest.approx(float(np.median(nees)))
    # the bounds a user would accept: horizontal RMS well under the GPS's 0.5 m
    assert est["rms_horizontal"]["p95"] < 0.25
    assert "mean NEES (9 dof)" in text and "RMS horizontal [m]" in text
    line = next(ln for ln in text.splitlines() if "mean NEES" in ln)
    assert f"median {est['nees_mean']['median']:.4g}" in line
    # the study report's table is summary.json's
    from quadlab.report.model import study_model

    table = study_model(out, "montecarlo").estimation
    assert table is not None
    rows = {r[0]: r for r in table.rows}
    assert rows["mean NEES"][2:] == tuple(est["nees_mean"][k] for k in
                                          ("p5", "median", "p95", "max"))
    assert rows["RMS error roll phi"][3] == est["rms"]["phi"]["median"]


def test_a_resumed_study_keeps_the_estimation_of_its_saved_chunks(tmp_path):
    from quadlab.studies.run import run_study
    from quadlab.studies.schema import load_study

    f = tmp_path / "ekf_mc.toml"
    f.write_text(STUDY.format(scenario=EKF.as_posix()).replace("seed = 3", "seed = 3\nchunk = 2"))
    study = load_study(f)
    first = run_study(study, checkpoint=tmp_path / "ck")
    for chunk in sorted((tmp_path / "ck").glob("chunk-*.npz"))[1:]:
        chunk.unlink()  # an interrupted run: only its first chunk saved
    again = run_study(study, checkpoint=tmp_path / "ck", resume=True)
    assert first.estimation is not None and again.estimation is not None
    for key in ("nees_mean", "rms", "coverage_2sigma"):
        np.testing.assert_array_equal(again.estimation[key], first.estimation[key])
    assert np.all(np.isfinite(first.estimation["rms"]))
