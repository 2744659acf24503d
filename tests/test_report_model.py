"""The reports' data model (quadlab.report.model): plain data read from an output folder's
files, without HTML or Plotly (html.py renders it; the lab draws the same panels)."""

import ast
import re
from pathlib import Path

import numpy as np
import pytest

from quadlab import load_scenarios, simulate
from quadlab.cli import main
from quadlab.mixer import input_range
from quadlab.report.model import (
    Flagged,
    command_panels,
    loop_panels,
    report_kind,
    simulate_model,
    study_model,
)
from quadlab.report.tables import THESIS_REPORTED

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def thesis_folder(tmp_path_factory):
    """``quadlab simulate --out D --no-figures``: the thesis's five experiments."""
    out = tmp_path_factory.mktemp("model") / "thesis"
    assert main(["simulate", "--out", str(out), "--no-figures"]) == 0
    return out


def test_the_model_imports_no_html_plotly_or_dash():
    tree = ast.parse((ROOT / "src" / "quadlab" / "report" / "model.py").read_text())
    names = {a.name for node in ast.walk(tree) if isinstance(node, ast.Import)
             for a in node.names}
    names |= {node.module or "" for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert not {n for n in names if n.split(".")[0] in ("plotly", "dash", "html")
                or n.endswith("html")}


def test_html_reads_no_file_format_itself():
    """html.py renders the model: it parses no CSV or JSON and checks no manifest."""
    text = (ROOT / "src" / "quadlab" / "report" / "html.py").read_text()
    tree = ast.parse(text)
    names = {a.name for node in ast.walk(tree) if isinstance(node, ast.Import)
             for a in node.names}
    assert not names & {"csv", "json", "hashlib"}
    assert not re.search(r"loadtxt|read_text|_verify|_check\(", text)


def test_the_model_of_a_thesis_run_has_the_four_loops_and_whole_series(thesis_folder):
    assert report_kind(thesis_folder) == "simulate"
    model = simulate_model(thesis_folder)
    flights = {f.name: f for f in model.flights}
    steps = {"z-step": "z", "roll-step": "roll", "pitch-step": "pitch", "yaw-step": "yaw"}
    assert set(steps) <= set(flights)
    assert {name: flights[name].stepped for name in steps} == {n: (lp,) for n, lp in
                                                               steps.items()}
    for f in model.flights:
        n = f.t.size
        assert [p.loop for p in f.loops] == ["x", "y", "z", "roll", "pitch", "yaw"]
        assert all(s.t.size == s.y.size == n for p in f.loops for s in (p.response, p.reference))
        assert [p.input for p in f.commands] == ["U1", "U2", "U3", "U4"]
        assert all(p.commanded.y.size == n for p in f.commands)
        assert f.states.shape == (n, 12) and f.gaps == ""
    assert model.samples == max(f.t.size for f in model.flights)
    # the metrics table: one row per stepped loop, the thesis's values beside ours
    rows = {(r[0], r[1]): r for r in model.metrics.rows}
    for name, lp in steps.items():
        os_pct, ts = THESIS_REPORTED[(name, lp)]
        assert rows[(name, lp)][-1] == f"{os_pct:g} %, {ts:g} s"
    assert all(not isinstance(r[1], Flagged) for r in model.settings.rows)  # all completed


def test_the_panels_are_the_flight_the_simulator_recorded(thesis_folder):
    """The folder's model holds the flight (to the CSV's digits); the panels of a SimResult
    (the lab's) hold it exactly, with the band the rotors can deliver."""
    sc = next(s for s in load_scenarios("thesis") if s.name == "z-step")
    res = simulate(sc)
    f = next(f for f in simulate_model(thesis_folder).flights if f.name == "z-step")
    z = next(p for p in f.loops if p.loop == "z")
    np.testing.assert_allclose(z.response.y, res.x[:, 4], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(z.reference.y, res.reference[:, 2], rtol=1e-6, atol=1e-9)
    (panel,) = loop_panels(res.t, res.x, res.reference, ("yaw",))
    assert (panel.label, panel.unit) == ("yaw psi", "rad")
    np.testing.assert_array_equal(panel.response.y, res.x[:, 10])
    np.testing.assert_array_equal(panel.reference.y, res.reference[:, 5])
    lower, upper = input_range(res.vehicle, res.frame)
    panels = command_panels(res.t, res.u_cmd, res.u, list(zip(lower, upper)))
    for i, p in enumerate(panels):
        np.testing.assert_array_equal(p.commanded.y, res.u_cmd[:, i])
        assert p.band == (lower[i], upper[i])
        assert (p.applied is None) == np.allclose(res.u[:, i], res.u_cmd[:, i])


def test_the_model_of_a_study_bins_every_completed_member(tmp_path):
    out = tmp_path / "mc"
    assert main(["montecarlo", str(ROOT / "examples" / "studies" / "mass_inertia_mc.toml"),
                 "--samples", "6", "--out", str(out), "--no-figures"]) in (0, 3)
    model = study_model(out, "montecarlo")
    assert model.maps is None and model.binned == model.completed
    assert model.settings.rows[0][:3] == ("montecarlo", 6, model.completed)
    assert len(model.histograms) == 3 * len(model.loops)
    assert all(h.values.size == model.completed for h in model.histograms)
    assert {h.key.split(".")[1] for h in model.histograms} == {"overshoot_pct",
                                                               "settling_time_2pct", "itae"}
