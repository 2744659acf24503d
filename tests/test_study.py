import json
from pathlib import Path

import numpy as np
import pytest

from quadlab.cli import main
from quadlab.errors import StudyError
from quadlab.studies.run import run_study
from quadlab.studies.schema import load_study

STUDIES = Path(__file__).resolve().parents[1] / "examples" / "studies"


def write(tmp_path, text, name="s.toml"):
    f = tmp_path / name
    f.write_text(text)
    return f


MC = """
[study]
scenario = "thesis"
experiment = "z-step"
samples = 40
seed = 5
[parameters]
m = { dist = "uniform", rel = 0.2 }
Izz = { dist = "normal", rel_std = 0.5 }
"gains.z.kp" = { dist = "lognormal", rel_std = 0.3 }
"""


def test_montecarlo_is_seeded_and_records_invalid_members(tmp_path):
    study = load_study(write(tmp_path, MC))
    a = run_study(study)
    b = run_study(study)
    np.testing.assert_array_equal(a.values, b.values)
    np.testing.assert_array_equal(a.metrics["z"]["itae"], b.metrics["z"]["itae"])
    assert a.n == 40 and a.names == ["Izz", "gains.z.kp", "m"]
    # Izz with 50 % spread breaks the triangle inequality (or goes negative) for some members:
    # recorded, not fatal
    invalid = [i for i, s in enumerate(a.status) if s == "invalid"]
    assert invalid and all("triangle" in a.messages[i] or "must be > 0" in a.messages[i]
                           for i in invalid)
    assert 0 < a.success_rate() < 1
    s = a.summary()
    assert s["members"] == 40 and s["failures"] and s["worst"]
    assert s["loops"]["z"]["overshoot_pct"]["median"] > 0
    m = a.values[:, 2]
    assert np.all((m >= 1.2 * 0.8) & (m <= 1.2 * 1.2))


def test_sweep_grid(tmp_path):
    f = write(tmp_path, """
[study]
scenario = "thesis"
experiment = "roll-step"
[sweep]
"gains.roll.kp" = { start = 4.0, stop = 8.0, num = 3 }
"gains.roll.kd" = [0.4, 0.6]
""")
    res = run_study(load_study(f), "sweep")
    assert res.n == 6 and res.stepped_loops == ["roll"]
    assert sorted(set(res.values[:, 0])) == [4.0, 6.0, 8.0]
    # the member with Table 5.1's gains (8, 0.6) reproduces the thesis roll step
    from quadlab import load_scenarios, simulate

    k = int(np.nonzero((res.values[:, 0] == 8.0) & (res.values[:, 1] == 0.6))[0][0])
    thesis = simulate(load_scenarios("thesis")[1]).metrics()["roll"]
    assert res.metrics["roll"]["overshoot_pct"][k] == pytest.approx(thesis.overshoot_pct,
                                                                     rel=1e-9)


def test_members_equal_the_scenario_simulation(tmp_path):
    """A sweep member with the nominal values is the thesis experiment itself."""
    from quadlab import load_scenarios, simulate

    f = write(tmp_path, '[study]\nexperiment = "z-step"\n[sweep]\nm = [1.2]\n')
    res = run_study(load_study(f), "sweep")
    single = simulate(load_scenarios("thesis")[0]).metrics()["z"]
    assert res.metrics["z"]["itae"][0] == pytest.approx(single.itae, rel=1e-9)


@pytest.mark.parametrize(
    "text, match",
    [
        ("[study]\nsampels = 3\n", "sampels"),
        ("[parameters]\nmass = { dist = 'normal', std = 0.1 }\n", "unknown parameter 'mass'"),
        ("[parameters]\nm = { dist = 'gamma' }\n", "parameters.m.dist"),
        ("[parameters]\nm = { dist = 'normal' }\n", "std"),
        ("[parameters]\nm = { dist = 'uniform', low = 2, high = 1 }\n", "low < high"),
        ("[parameters]\n'gains.x.kp' = { dist = 'normal', std = 1 }\n", "not active"),
        ("[study]\nexperiment = 'nope'\n", "no experiment 'nope'"),
        ("[study]\nscenario = 'missing.toml'\n", "not found"),
        ("[sweep]\nm = { start = 1, stop = 2, num = 0 }\n", "greater than or equal to 1"),
        ("[disturbances]\nsensor_noise = { height = 1 }\n", "unknown state 'height'"),
        ("[study\n", "not valid TOML"),
    ],
)
def test_bad_study_files(tmp_path, text, match):
    with pytest.raises(StudyError, match=match):
        load_study(write(tmp_path, text))


def test_missing_study_file():
    with pytest.raises(StudyError, match="not found"):
        load_study("/no/such/study.toml")


@pytest.mark.parametrize("path", sorted(STUDIES.glob("*.toml")), ids=lambda p: p.name)
def test_example_studies_load(path):
    study = load_study(path)
    assert study.parameters or study.sweep


def test_dask_local_cluster_equals_in_process(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    study = load_study(write(tmp_path, MC))
    study = type(study)(**{**study.__dict__, "chunk": 7})
    local = run_study(study)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        remote = run_study(study, scheduler=cluster)
    assert remote.executor.startswith("dask")
    assert remote.status == local.status
    for loop in ("z",):
        np.testing.assert_array_equal(remote.metrics[loop]["itae"], local.metrics[loop]["itae"])
    np.testing.assert_array_equal(remote.final_state, local.final_state)


def test_cli_montecarlo(tmp_path, capsys):
    f = write(tmp_path, MC)
    out = tmp_path / "out"
    assert main(["montecarlo", str(f), "--out", str(out), "--samples", "30"]) == 0
    text = capsys.readouterr().out
    assert "completed" in text and "worst members" in text and "failed members" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["members"] == 30
    assert "estimation" not in summary  # flown on the truth
    header = (out / "members.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["member", "Izz", "gains.z.kp", "m"] and "z.itae" in header
    for png in ("histograms.png", "envelope.png"):
        assert (out / png).stat().st_size > 10_000


def test_cli_sweep_heatmaps(tmp_path, capsys):
    f = write(tmp_path, '[study]\nexperiment = "roll-step"\n[sweep]\n"gains.roll.kp" = [4, 8]\n'
                        '"gains.roll.kd" = [0.4, 0.6, 0.8]\n')
    out = tmp_path / "sw"
    assert main(["sweep", str(f), "--out", str(out)]) == 0
    assert (out / "heatmap-itae.png").stat().st_size > 10_000
    assert (out / "heatmap-overshoot.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    "args, message",
    [(["montecarlo", "/no/such.toml"], "not found"),
     (["sweep", "STUDY"], "needs a [sweep] table"),
     (["montecarlo", "STUDY", "--samples", "0"], "--samples")],
)
def test_cli_study_errors(tmp_path, capsys, args, message):
    f = write(tmp_path, MC)
    args = [str(f) if a == "STUDY" else a for a in args]
    assert main([*args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_percentiles_count_unsettled_members_beyond_the_horizon():
    from quadlab.studies.results import _stats

    q = _stats(np.array([1.0, 2.0, 3.0, np.nan]), settling=True)
    assert (q["members"], q["not_settled"]) == (4, 1)
    assert q["p5"] == pytest.approx(np.percentile([1.0, 2.0, 3.0, 4.0], 5))  # ranks 0..1
    assert q["median"] == pytest.approx(2.5)
    assert q["p95"] is None and q["max"] is None and q["beyond_horizon"] == ["p95", "max"]
    q = _stats(np.array([10.0, 20.0, np.nan]), settling=False)
    assert (q["defined"], q["undefined"], q["median"]) == (2, 1, 15.0)


def test_shipped_mass_inertia_study_shows_its_unsettled_members(tmp_path, capsys):
    """Issue 19: the summary reported a settling median of 1.33 s while three quarters of
    the members never settled."""
    out = tmp_path / "mc"
    assert main(["montecarlo", str(STUDIES / "mass_inertia_mc.toml"), "--out", str(out),
                 "--samples", "400"]) == 0
    text = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    z = summary["loops"]["z"]["settling_time_2pct"]
    lines = (out / "members.csv").read_text().splitlines()
    col = lines[0].split(",").index("z.settling_time_2pct")
    nan_rows = sum(row.split(",")[col] == "nan" for row in lines[1:])
    assert z["not_settled"] == nan_rows and z["members"] == 400
    assert z["not_settled"] > 200  # most of them: the median is beyond the 10 s horizon
    assert z["median"] is None and "median" in z["beyond_horizon"]
    assert f"{nan_rows} of 400 not settled (counted as > 10 s)" in text
    assert "median > 10 s" in text
    assert (out / "histograms.png").stat().st_size > 10_000
