"""Reliability (issue 11): bad input gets a clear error and exit status, runs are bounded,
outputs are written whole or not at all, exit statuses tell the truth, studies extend.
"""

import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from quadlab import errors
from quadlab.cli import main
from quadlab.outputs import MANIFEST, OutputDir, read_manifest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(args, capsys):
    code = main(args)
    cap = capsys.readouterr()
    return code, cap.out, cap.err


# ------------------------------------------------------------------ the hierarchy
def test_every_error_class_is_a_quadlab_error():
    from quadlab.deploy.export_c import ExportError
    from quadlab.errors import GainsError, ScenarioError, StudyError
    from quadlab.identify import IdentificationError
    from quadlab.model import GimbalLockError
    from quadlab.simulation.trajectory import InfeasibleTrajectoryError
    from quadlab.trim import TrimError
    from quadlab.tuning.zn import NoUltimatePoint
    from quadlab.units import UnitError
    from quadlab.vehicle import VehicleError

    for cls in (ScenarioError, VehicleError, StudyError, GainsError, UnitError, TrimError,
                ExportError, IdentificationError, GimbalLockError, NoUltimatePoint,
                InfeasibleTrajectoryError, errors.LimitError):
        assert issubclass(cls, errors.InputError) and issubclass(cls, ValueError), cls
        assert cls.exit_code == 2
    assert errors.RunError.exit_code == 3
    assert errors.OutputError.exit_code == errors.SchedulerError.exit_code == 4
    from quadlab.deploy.sitl import BridgeTimeout

    assert issubclass(BridgeTimeout, errors.InfrastructureError)
    assert issubclass(BridgeTimeout, RuntimeError)


# ------------------------------------------------------------------ bad input, exit 2
BAD_SCENARIOS = [
    (b"\xff\xfe\x00\x01 binary", "not valid UTF-8"),
    (b"duration = ", "not valid TOML"),
    (b"x = " + b"[" * 3000 + b"]" * 3000, "nested too deeply"),
    (b"vehicle = { file = 42 }", "vehicle.file"),
    (b"vehicle = { preset = 42 }", "vehicle.preset"),
    (b"vehicle = { file = 'missing.toml' }", "not found"),
    (b"vehicle = 3.5", "vehicle"),
    (b"[references]\nwaypoints = [[0.0, nan, 0.0, 1.0, 0.0]]", "references.waypoints.0.1"),
    (b"[references]\nz = [[0.0, inf]]", "references.z.0.1"),
    (b"duration = nan", "duration"),
    (b"duration = -1.0", "duration"),
    (b"duration = 1e7", "beyond the limit"),
    (b"duration = 1e6\n[controller]\nloops = ['x', 'y', 'z', 'roll', 'pitch', 'yaw']\n"
     b"[references.trajectory]\ntype = 'circle'", "beyond the limit"),
    (b"[disturbances]\ncontrol_delay = 100000000000000000000", "control_delay"),
    (b"[disturbances]\ncontrol_delay = 5000", "longer than the run"),
    (b"[disturbances]\npayload_mass = -5\npayload_time = 1.0", "payload_mass"),
    (b"[disturbances]\nseed = 99999999999999999999", "seed"),
    (b"[controller.gains.z]\nkp = 1e300", "controller.gains.z.kp"),
    (b"[controller]\ntype = 'lqr'\noptions = { Q = [nan, 1] }", "options"),
    (b"[simulation]\nphysics_hz = 1e12", "physics_hz"),
    (b"[initial]\nposition = [0, 0, 1e300]", "initial.position"),
    (b"name = '../../evil'", "file name"),
    (b"name = ''", "file name"),
    (b"experiment = [1, 2]", "array of tables"),
    (b"[[experiment]]\nname = 'a'\n[[experiment]]\nname = 'a'", "duplicate"),
    (b"[actuators]\nmotor_tau = 1e9", "motor_tau"),
]


@pytest.mark.parametrize("content, message", BAD_SCENARIOS,
                         ids=[f"s{i}" for i in range(len(BAD_SCENARIOS))])
def test_bad_scenario_files_exit_2_naming_file_and_field(tmp_path, capsys, content, message):
    f = tmp_path / "bad.toml"
    f.write_bytes(content)
    t0 = time.perf_counter()
    code, out, err = run(["simulate", str(f), "--out", str(tmp_path / "o"), "--no-figures"],
                         capsys)
    assert time.perf_counter() - t0 < 30
    assert code == 2, err
    assert message in err and "bad.toml" in err
    assert "Traceback" not in err
    assert not (tmp_path / "o").exists()  # refused before any output


BAD_VEHICLES = [
    (b"m = 'heavy'", "'m'"),
    (b"m = 1e400", "m"),
    (b"m = -1.0\nl = 0.2\nIxx = 0.01\nIyy = 0.01\nIzz = 0.02", "'m'"),
    (b"m = 1e6\nl = 0.2\nIxx = 0.01\nIyy = 0.01\nIzz = 0.02", "<= 10000"),
    (b"m = 1.0\nl = 0.2\nIxx = 0.01\nIyy = 0.01\nIzz = 0.02\nname = 5", "name"),
    (b"m = 1.0\nl = [1]\nIxx = 0.01\nIyy = 0.01\nIzz = 0.02", "'l'"),
    (b"\x80\x81", "not valid UTF-8"),
    (b"m = 1.0\nl = 0.2\nIxx = 0.01\nIyy = 0.01\nIzz = 0.02\nmotor_tau = 1e5", "motor_tau"),
]


@pytest.mark.parametrize("content, message", BAD_VEHICLES,
                         ids=[f"v{i}" for i in range(len(BAD_VEHICLES))])
def test_bad_vehicle_files_exit_2(tmp_path, capsys, content, message):
    f = tmp_path / "veh.toml"
    f.write_bytes(content)
    code, _, err = run(["analyze", "--vehicle", str(f)], capsys)
    assert code == 2 and message in err and "veh.toml" in err and "Traceback" not in err


BAD_GAINS = [
    (b"[controller.gains.z]\nkp = nan", "kp"),
    (b"[controller.gains.z]\nkpp = 1.0", "kpp"),
    (b"[controller]\ngains = 5", "gains"),
    (b"[controller.gains.z]\nkp = 'big'", "kp"),
    (b"[z]\nkp = 1.0", "write [controller.gains.z]"),  # the one form: what tune writes
    (b"[controller]\ntype = 'lqr'\noptions = 3", "options"),
    (b"\xc3\x28", "not valid UTF-8"),
]


@pytest.mark.parametrize("content, message", BAD_GAINS,
                         ids=[f"g{i}" for i in range(len(BAD_GAINS))])
def test_bad_gains_files_exit_2_naming_the_gains_file(tmp_path, capsys, content, message):
    g = tmp_path / "gains.toml"
    g.write_bytes(content)
    code, _, err = run(["simulate", "--gains", str(g), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and message in err and "gains.toml" in err and "Traceback" not in err


BAD_STUDIES = [
    (b"[study]\nsamples = 1.5", "samples"),
    (b"[study]\nseed = -1", "seed"),
    (b"[study]\nscenario = 42", "study.scenario"),
    (b"[parameters]\nm = { dist = 'normal', std = nan }", "parameters.m.std"),
    (b"[sweep]\nm = { start = 1, stop = 2, num = 100000 }\nIxx = { start = 0.01, "
     b"stop = 0.02, num = 100000 }", "grid has"),
    (b"[sweep]\nm = [1.0, inf]", "sweep.m"),
    (b"[study]\nsamples = 9000000\n[parameters]\nm = { dist = 'uniform', rel = 0.1 }",
     "beyond the limit"),
    (b"\xfe", "not valid UTF-8"),
    (b"[disturbances]\npayload_time = inf", "payload_time"),
]


@pytest.mark.parametrize("content, message", BAD_STUDIES,
                         ids=[f"st{i}" for i in range(len(BAD_STUDIES))])
def test_bad_study_files_exit_2(tmp_path, capsys, content, message):
    f = tmp_path / "study.toml"
    f.write_bytes(content)
    kind = "sweep" if b"[sweep]" in content else "montecarlo"
    code, _, err = run([kind, str(f), "--out", str(tmp_path / "o"), "--no-figures"], capsys)
    assert code == 2, err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_bad_scheduler_is_input_error(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text("[study]\nsamples = 2\n[parameters]\nm = { dist = 'uniform', rel = 0.1 }\n")
    code, _, err = run(["montecarlo", str(f), "--scheduler", "bogus", "--out",
                        str(tmp_path / "o")], capsys)
    assert code == 2 and "--scheduler" in err and "Traceback" not in err


def test_memory_limit_is_settable(tmp_path, capsys, monkeypatch):
    f = tmp_path / "s.toml"
    f.write_text("duration = 2.0\n[references]\nz = [[0.0, 1.0]]\n")
    monkeypatch.setenv("QUADLAB_MAX_MEMORY", "4G")  # undone after the test (--max-memory sets it)
    code, _, err = run(["--max-memory", "1M", "simulate", str(f), "--out", str(tmp_path / "o"),
                        "--no-figures"], capsys)
    assert code == 2 and "beyond the limit of 1 MB" in err
    code, _, err = run(["--max-memory", "lots", "simulate", str(f)], capsys)
    assert code == 2 and "memory size" in err
    monkeypatch.setenv("QUADLAB_MAX_MEMORY", "500k")
    from quadlab import load_scenarios
    from quadlab.errors import LimitError

    with pytest.raises(LimitError, match="500 kB"):
        load_scenarios(f)


def test_debug_shows_the_traceback(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text("durration = 3\n")
    code, _, err = run(["--debug", "simulate", str(f), "--out", str(tmp_path / "o")], capsys)
    assert code == 2 and "Traceback" in err and "durration" in err


def test_internal_errors_are_one_line(tmp_path, capsys, monkeypatch):
    import quadlab.config.scenarios

    def broken(*a, **k):
        raise KeyError("bug")

    monkeypatch.setattr(quadlab.config.scenarios, "load_scenarios", broken)
    code, _, err = run(["simulate", "--out", str(tmp_path / "o")], capsys)
    assert code == 1 and "internal error: KeyError" in err and "Traceback" not in err


# ------------------------------------------------------------------ exit codes that tell the truth
def test_study_without_a_valid_member_exits_3_with_its_summary(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('[study]\nexperiment = "z-step"\nsamples = 5\n'
                 '[parameters]\nm = { dist = "uniform", low = -2.0, high = -1.0 }\n')
    out = tmp_path / "o"
    code, _, err = run(["montecarlo", str(f), "--out", str(out)], capsys)
    assert code == 3 and "every member is invalid" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] == 0 and summary["status_counts"] == {"invalid": 5}
    assert (out / "members.csv").exists() and not (out / "histograms.png").exists()
    assert read_manifest(out)["complete"]


def test_compare_keeps_the_scenario_loops_and_exits_3_when_a_run_fails(tmp_path, capsys):
    from quadlab import load_scenarios
    from quadlab.studies.compare import cases_from_scenarios

    sc = tmp_path / "roll.toml"
    sc.write_text('duration = 3.0\n[controller]\nloops = ["z", "roll", "pitch", "yaw"]\n'
                  '[controller.gains.roll]\nkp = -8.0\nki = 0.0\nkd = -0.6\n'
                  '[references]\nphi = [[0.0, 0.1]]\n')
    case = cases_from_scenarios(load_scenarios(sc))[0]
    assert case.pid.loops == ("z", "roll", "pitch", "yaw")
    out = tmp_path / "cmp"
    code, text, err = run(["compare", str(sc), "--only-scenarios", "--controllers", "pid",
                           "--out", str(out), "--no-figures"], capsys)
    assert code == 3 and "did not complete" in err
    rows = json.loads((out / "comparison.json").read_text())
    assert rows[0]["status"] != "completed"


def test_simulate_failure_exit_3_keeps_its_results(tmp_path, capsys):
    f = tmp_path / "div.toml"
    f.write_text("[controller.gains.z]\nkp = -20.0\nki = 0.75\nkd = -8.0\n"
                 "[references]\nz = [[0.0, 1.0]]\n")
    out = tmp_path / "o"
    code, _, err = run(["simulate", str(f), "--out", str(out), "--no-figures"], capsys)
    assert code == 3
    assert json.loads((out / "run.json").read_text())["experiment"]["status"] != "completed"
    assert read_manifest(out) is not None


# ------------------------------------------------------------------ outputs
def test_output_is_locked_against_a_second_run(tmp_path, capsys):
    target = tmp_path / "o"
    with OutputDir(target, "test"):
        code, _, err = run(["simulate", "--experiment", "z-step", "--no-figures", "--out",
                            str(target)], capsys)
        assert code == 4 and "another quadlab run" in err
    assert target.is_dir() and read_manifest(target)["command"] == "test"


def test_a_failed_run_leaves_the_earlier_result_whole(tmp_path):
    target = tmp_path / "o"
    with OutputDir(target, "first") as out:
        (out.path / "a.csv").write_text("1\n")
    with pytest.raises(KeyboardInterrupt):
        with OutputDir(target, "second") as out:
            (out.path / "b.csv").write_text("half")
            raise KeyboardInterrupt
    assert sorted(p.name for p in target.iterdir()) == ["a.csv", MANIFEST]
    assert read_manifest(target)["command"] == "first"
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]
    with OutputDir(target, "third") as out:  # replaced whole: a.csv goes
        (out.path / "c.csv").write_text("3\n")
    assert sorted(p.name for p in target.iterdir()) == ["c.csv", MANIFEST]
    m = read_manifest(target)
    assert m["files"][0]["name"] == "c.csv" and m["files"][0]["bytes"] == 2


def test_an_interrupted_run_leaves_nothing(tmp_path):
    target = tmp_path / "new"
    with pytest.raises(RuntimeError):
        with OutputDir(target, "x") as out:
            (out.path / "members.csv").write_text("truncated")
            raise RuntimeError("killed")
    assert not target.exists()
    assert [p.name for p in tmp_path.iterdir()] == [".new.lock"]


def test_run_error_still_commits(tmp_path):
    target = tmp_path / "o"
    with pytest.raises(errors.RunError):
        with OutputDir(target, "x") as out:
            (out.path / "summary.json").write_text("{}")
            raise errors.RunError("no member completed")
    assert (target / "summary.json").exists() and read_manifest(target)


def test_a_folder_of_other_files_is_refused_not_replaced(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    code, _, err = run(["simulate", "--experiment", "z-step", "--no-figures", "--out",
                        str(tmp_path)], capsys)
    assert code == 2 and "did not write" in err
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_a_folder_of_the_users_csv_and_json_files_is_refused_not_replaced(tmp_path, capsys):
    """Files of the kinds quadlab writes are not quadlab's unless a manifest says so."""
    mine = tmp_path / "userdata"
    mine.mkdir()
    (mine / "flight_log_2024.csv").write_text("t,x\n0,1\n")
    (mine / "settings.json").write_text("{}")
    code, _, err = run(["simulate", "--experiment", "z-step", "--no-figures", "--out",
                        str(mine)], capsys)
    assert code == 2 and "did not write" in err
    assert sorted(p.name for p in mine.iterdir()) == ["flight_log_2024.csv", "settings.json"]


def test_unwritable_output_fails_before_the_work(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    t0 = time.perf_counter()
    code, out, err = run(["simulate", "--no-figures", "--out", str(blocker / "sub")], capsys)
    assert code == 4 and "cannot create" in err and "Traceback" not in err
    assert "z-step" not in out  # nothing was flown
    assert time.perf_counter() - t0 < 20
    code, _, err = run(["simulate", "--no-figures", "--out", str(blocker)], capsys)
    assert code == 2 and "is a file" in err


def test_concurrent_runs_into_one_folder_never_mix(tmp_path):
    target = tmp_path / "o"
    results = []

    def writer(tag):
        try:
            with OutputDir(target, tag) as out:
                for i in range(20):
                    (out.path / f"{i}.csv").write_text(tag)
                time.sleep(0.2)
            results.append(tag)
        except errors.OutputError:
            results.append("locked")

    threads = [threading.Thread(target=writer, args=(f"run{k}",)) for k in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert results.count("locked") >= 1
    tags = {p.read_text() for p in target.glob("*.csv")}
    assert len(tags) == 1  # every file from one run


# ------------------------------------------------------------------ studies
def test_a_larger_study_extends_a_smaller_one(tmp_path):
    from quadlab.studies.run import run_study
    from quadlab.studies.schema import load_study, member_seeds

    f = tmp_path / "s.toml"
    f.write_text('[study]\nexperiment = "z-step"\nsamples = 1500\nseed = 3\n[parameters]\n'
                 'm = { dist = "uniform", rel = 0.2 }\n'
                 'Izz = { dist = "normal", rel_std = 0.1 }\n'
                 '"gains.z.kp" = { dist = "lognormal", rel_std = 0.2 }\n')
    import dataclasses

    from quadlab.studies.members import member_values

    big = load_study(f)
    small = dataclasses.replace(big, samples=40)
    _, vb = member_values(big, "montecarlo")
    _, vs = member_values(small, "montecarlo")
    np.testing.assert_array_equal(vb[:40], vs)
    np.testing.assert_array_equal(member_seeds(3, 1500)[:40], member_seeds(3, 40))
    # a parameter added to the study leaves the others' values as they were
    fewer = dataclasses.replace(big, parameters={"m": big.parameters["m"]})
    _, vf = member_values(fewer, "montecarlo")
    np.testing.assert_array_equal(vf[:, 0], vb[:, 2])
    a = run_study(dataclasses.replace(big, samples=24))
    b = run_study(dataclasses.replace(big, samples=8))
    np.testing.assert_array_equal(a.metrics["z"]["itae"][:8], b.metrics["z"]["itae"])


def test_unreachable_scheduler_is_exit_4_within_its_timeout(tmp_path, capsys, monkeypatch):
    pytest.importorskip("dask.distributed")
    monkeypatch.setenv("QUADLAB_DASK_TIMEOUT", "2")
    f = tmp_path / "s.toml"
    f.write_text("[study]\nsamples = 2\n[parameters]\nm = { dist = 'uniform', rel = 0.1 }\n")
    t0 = time.perf_counter()
    code, _, err = run(["montecarlo", str(f), "--scheduler", "tcp://127.0.0.1:9",
                        "--out", str(tmp_path / "o"), "--no-figures"], capsys)
    assert code == 4 and "no Dask scheduler answered within 2 s" in err
    assert time.perf_counter() - t0 < 25
    assert not (tmp_path / "o").exists()


def test_a_listener_that_is_not_a_dask_scheduler_is_exit_4_not_a_hang(tmp_path, capsys,
                                                                      monkeypatch):
    """Something accepts the connection and never answers (a silent TCP listener on
    loopback): exit 4 within the timeout plus the connection thread's grace."""
    import socket

    pytest.importorskip("dask.distributed")
    monkeypatch.setenv("QUADLAB_DASK_TIMEOUT", "2")
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    port = srv.getsockname()[1]
    f = tmp_path / "s.toml"
    f.write_text("[study]\nsamples = 2\n[parameters]\nm = { dist = 'uniform', rel = 0.1 }\n")
    try:
        t0 = time.perf_counter()
        code, _, err = run(["montecarlo", str(f), "--scheduler", f"tcp://127.0.0.1:{port}",
                            "--out", str(tmp_path / "o"), "--no-figures"], capsys)
        assert code == 4 and "Dask scheduler" in err and "Traceback" not in err
        assert time.perf_counter() - t0 < 30
        assert not (tmp_path / "o").exists()
    finally:
        srv.close()


def test_a_cluster_without_workers_ends_with_a_message(tmp_path, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    from quadlab.studies.run import run_study
    from quadlab.studies.schema import load_study

    monkeypatch.setenv("QUADLAB_DASK_TIMEOUT", "3")
    f = tmp_path / "s.toml"
    f.write_text('[study]\nexperiment = "z-step"\nsamples = 4\n'
                 '[parameters]\nm = { dist = "uniform", rel = 0.1 }\n')
    study = load_study(f)
    with distributed.LocalCluster(n_workers=0, processes=False,
                                  dashboard_address=None) as cluster:
        t0 = time.perf_counter()
        with pytest.raises(errors.SchedulerError, match="no worker for 3 s"):
            run_study(study, scheduler=cluster.scheduler_address)
        assert time.perf_counter() - t0 < 30


@pytest.mark.skipif(sys.platform != "linux", reason="kills a worker process")
def test_a_lost_worker_is_survived_with_identical_numbers(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    from quadlab.studies.run import run_study
    from quadlab.studies.schema import load_study

    f = tmp_path / "s.toml"
    f.write_text('[study]\nexperiment = "z-step"\nsamples = 48\nchunk = 4\nseed = 2\n'
                 '[parameters]\nm = { dist = "uniform", rel = 0.2 }\n')
    study = load_study(f)
    local = run_study(study)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        pids = [nanny.process.pid for nanny in cluster.workers.values()]  # worker processes
        killed = []

        def progress(done, total):
            if not killed:
                killed.append(pids[0])
                os.kill(pids[0], 9)  # one worker process dies mid-study

        remote = run_study(study, scheduler=cluster.scheduler_address, progress=progress)
    assert killed
    assert remote.status == local.status
    np.testing.assert_array_equal(remote.metrics["z"]["itae"], local.metrics["z"]["itae"])


RESUMABLE = ('[study]\nexperiment = "z-step"\nsamples = 40\nchunk = 8\nseed = 4\n'
             '[parameters]\nm = { dist = "uniform", rel = 0.2 }\n')


def test_an_interrupted_study_resumes_to_the_same_numbers(tmp_path, capsys, monkeypatch):
    import quadlab.studies.run as qs

    f = tmp_path / "s.toml"
    f.write_text(RESUMABLE)
    fresh = tmp_path / "fresh"
    assert main(["montecarlo", str(f), "--out", str(fresh), "--no-figures"]) == 0
    real, calls = qs._run_chunk, []

    def dies_on_the_third(*args):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # Ctrl-C in the middle of the study
        return real(*args)

    monkeypatch.setattr(qs, "_run_chunk", dies_on_the_third)
    out = tmp_path / "o"
    assert main(["montecarlo", str(f), "--out", str(out), "--no-figures"]) != 0
    err = capsys.readouterr().err
    assert not out.exists() and "--resume" in err  # nothing that looks like a result
    calls.clear()
    monkeypatch.setattr(qs, "_run_chunk", lambda *a: (calls.append(1), real(*a))[1])
    assert main(["montecarlo", str(f), "--out", str(out), "--no-figures", "--resume"]) == 0
    assert len(calls) == 3  # 5 chunks, 2 of them finished before the interruption
    a = json.loads((fresh / "summary.json").read_text())
    b = json.loads((out / "summary.json").read_text())
    for s in (a, b):
        s.pop("seconds")
    assert a == b
    assert (fresh / "members.csv").read_text() == (out / "members.csv").read_text()
    assert not (tmp_path / ".o.partial").exists()


def test_resume_refuses_the_partial_results_of_another_study(tmp_path, monkeypatch):
    from quadlab.studies.run import run_study
    from quadlab.studies.schema import load_study

    f = tmp_path / "s.toml"
    f.write_text(RESUMABLE)
    ck = tmp_path / "ck"
    run_study(load_study(f), checkpoint=ck)
    assert len(list(ck.glob("chunk-*.npz"))) == 5
    f.write_text(RESUMABLE.replace("seed = 4", "seed = 5"))
    with pytest.raises(errors.StudyError, match="another study"):
        run_study(load_study(f), checkpoint=ck, resume=True)


def test_resume_refuses_partial_results_flown_with_another_vehicle_file(tmp_path):
    """The study and scenario files are unchanged; the vehicle file they point to is not."""
    from quadlab.studies.run import run_study
    from quadlab.studies.schema import load_study

    vf = tmp_path / "v.toml"
    vehicle = Path(__file__).resolve().parents[1] / "src/quadlab/presets/benigno2015.toml"
    vf.write_text(vehicle.read_text())
    sc = tmp_path / "sc.toml"
    sc.write_text(f'duration = 1.0\nvehicle = {{ file = "{vf.name}" }}\n'
                  '[references]\nz = [[0.0, 1.0]]\n')
    f = tmp_path / "s.toml"
    f.write_text(f'[study]\nscenario = "{sc.name}"\nsamples = 16\nchunk = 8\nseed = 4\n'
                 '[parameters]\nIxx = { dist = "uniform", rel = 0.1 }\n')
    ck = tmp_path / "ck"
    run_study(load_study(f), checkpoint=ck)
    text = vf.read_text()
    assert "\nm = " in text
    vf.write_text(text.replace("\nm = ", "\nm = 1.5 #", 1))
    with pytest.raises(errors.StudyError, match="another study"):
        run_study(load_study(f), checkpoint=ck, resume=True)


def test_a_run_that_stops_at_its_first_step_reports_it_and_writes_its_results(tmp_path,
                                                                                capsys):
    f = tmp_path / "huge.toml"
    f.write_text("duration = 2.0\n[controller.gains.z]\nkp = 1e11\nki = 0.75\nkd = 8.0\n"
                 "[references]\nz = [[0.0, 1.0]]\n")
    out = tmp_path / "o"
    code, _, err = run(["simulate", str(f), "--no-figures", "--out", str(out)], capsys)
    assert code == 3 and "did not complete" in err and "internal error" not in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["experiment"]["z"]["overshoot_pct"] is None


def test_a_scheduler_that_goes_away_ends_the_study_with_a_message(tmp_path, monkeypatch):
    distributed = pytest.importorskip("dask.distributed")
    from quadlab.studies.run import run_study
    from quadlab.studies.schema import load_study

    monkeypatch.setenv("QUADLAB_DASK_TIMEOUT", "3")
    f = tmp_path / "s.toml"
    f.write_text('[study]\nexperiment = "z-step"\nsamples = 40\nchunk = 2\n'
                 '[parameters]\nm = { dist = "uniform", rel = 0.1 }\n')
    study = load_study(f)
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                       dashboard_address=None)

    closed = []

    def progress(done, total):
        if cluster.status.name == "running":
            cluster.close()  # the scheduler and its worker go away mid-study
            closed.append(time.perf_counter())

    with pytest.raises(errors.SchedulerError, match="scheduler"):
        run_study(study, scheduler=cluster.scheduler_address, progress=progress)
    assert closed and time.perf_counter() - closed[0] < 30


def _cli_process(args, **kw):
    import subprocess

    code = "import sys; from quadlab.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.Popen([sys.executable, "-c", code, *args], **kw)


def test_sigterm_ends_a_run_like_ctrl_c_leaving_nothing(tmp_path):
    import signal
    import subprocess

    f = tmp_path / "long.toml"
    f.write_text("duration = 300.0\n[references]\nz = [[0.0, 1.0]]\n")
    out = tmp_path / "o"
    proc = _cli_process(["simulate", str(f), "--out", str(out), "--no-figures"],
                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while not list(tmp_path.glob(".o.tmp-*")) and time.time() < deadline:
        time.sleep(0.05)  # until the run has staged its folder (it is working)
    assert list(tmp_path.glob(".o.tmp-*")), "the run never started"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert not out.exists() and not list(tmp_path.glob(".o.tmp-*"))


def test_a_reader_that_goes_away_does_not_lose_the_results(tmp_path):
    import subprocess

    out = tmp_path / "o"
    proc = _cli_process(["simulate", "--out", str(out), "--no-figures"],
                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.readline()  # `quadlab simulate | head -1`
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert proc.returncode == 0, err
    assert "internal error" not in err
    assert read_manifest(out) and (out / "metrics.json").exists()


def test_a_stop_request_discards_an_output_whose_interrupt_was_swallowed(tmp_path, monkeypatch):
    """A signal's KeyboardInterrupt can be lost (raised inside a ctypes callback of numba's
    compiler); the stop request it leaves still keeps the output from committing."""
    from quadlab import outputs

    monkeypatch.setattr(outputs, "_STOP_REQUESTED", False)
    target = tmp_path / "o"
    outputs.request_stop()
    with pytest.raises(KeyboardInterrupt):
        with OutputDir(target, "x") as out:
            (out.path / "a.csv").write_text("1\n")
    assert not target.exists() and not list(tmp_path.glob(".o.tmp-*"))
    outputs.request_stop(False)
    with OutputDir(target, "x") as out:
        (out.path / "a.csv").write_text("1\n")
    assert read_manifest(target)


def test_figures_are_drawn_here_when_other_threads_run(tmp_path, monkeypatch):
    """A fork while another Python thread holds a lock can leave the child waiting for ever
    (seen in CI: a worker stuck on a futex after a test had started a server thread), so with
    other threads alive the figures are drawn in this process, without a pool."""
    import multiprocessing as mp

    from quadlab import Vehicle, thesis_gains
    from quadlab.report import figures
    from quadlab.simulation import ReferenceSchedule, SimConfig, simulate_loop

    v = Vehicle.preset("benigno2015")
    results = [simulate_loop(v, thesis_gains(), ReferenceSchedule(steps={"z": [(0.0, 1.0)]}),
                             config=SimConfig(duration=0.5), name=f"r{i}") for i in range(2)]

    def no_pool(*args, **kwargs):
        raise AssertionError("a process pool was started while another thread ran")

    monkeypatch.setattr(mp, "get_context", no_pool)
    stop = threading.Event()
    other = threading.Thread(target=stop.wait, daemon=True)
    other.start()
    try:
        paths = figures.save_all_figures(results, tmp_path, workers=2)
    finally:
        stop.set()
        other.join()
    assert paths and all(p.exists() for p in paths)


# ------------------------------------------- the machine's failures (issue 27, family i)
def _full_disk(monkeypatch, module, attr):
    """Make ``module.attr`` (a writer) fail as on a full disk."""
    import errno

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(module, attr, full)


def test_a_full_disk_during_simulate_is_exit_4_and_leaves_nothing(tmp_path, capsys,
                                                                  monkeypatch):
    from quadlab.simulation.results import SimResult

    _full_disk(monkeypatch, SimResult, "to_csv")
    out = tmp_path / "o"
    code, _, err = run(["simulate", "--no-figures", "--experiment", "z-step", "--out", str(out)],
                       capsys)
    assert code == 4, err
    assert "No space left on device" in err and "internal error" not in err
    assert not out.exists() and not list(tmp_path.glob(".o.tmp-*"))


def test_a_full_disk_during_export_c_is_exit_4(tmp_path, capsys, monkeypatch):
    import pathlib

    real = pathlib.Path.write_text

    def write_text(self, *a, **k):
        if self.suffix in (".c", ".h"):
            import errno

            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, *a, **k)

    monkeypatch.setattr(pathlib.Path, "write_text", write_text)
    code, _, err = run(["export", "c", "--out", str(tmp_path / "c")], capsys)
    assert code == 4 and "No space left on device" in err and "internal error" not in err
    assert not (tmp_path / "c").exists()


def test_a_real_full_file_system_is_exit_4(tmp_path, capsys):
    """On a 64 kB tmpfs (where this machine lets the tests mount one)."""
    import subprocess

    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        code, _, err = run(["simulate", "--no-figures", "--experiment", "z-step", "--out",
                            str(mnt / "run")], capsys)
        assert code == 4 and "No space left on device" in err, err
        assert not (mnt / "run").exists()
        (mnt / "fill").write_bytes(b"\0" * 60_000)
        code, _, err = run(["export", "c", "--out", str(mnt / "c")], capsys)
        assert code == 4 and "internal error" not in err, err
    finally:
        import gc

        gc.collect()  # a file object of the failed write, held by its traceback
        if subprocess.run(["umount", str(mnt)], capture_output=True).returncode:
            subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_an_existing_folder_that_cannot_be_replaced_fails_before_the_run(tmp_path, capsys):
    """An earlier result made immutable (chattr +i; a read-only folder for a user other than
    root) is refused before anything is flown, not after the whole run."""
    import subprocess

    out = tmp_path / "o"
    assert run(["simulate", "--no-figures", "--experiment", "z-step", "--out", str(out)],
               capsys)[0] == 0
    if subprocess.run(["chattr", "+i", str(out)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available here")
    try:
        t0 = time.perf_counter()
        code, stdout, err = run(["simulate", "--no-figures", "--experiment", "z-step", "--out",
                                 str(out)], capsys)
        assert code == 4 and "cannot be replaced" in err, err
        assert "== z-step" not in stdout and "--resume" not in err  # nothing was flown
        assert time.perf_counter() - t0 < 20
    finally:
        subprocess.run(["chattr", "-i", str(out)], check=False)
    assert read_manifest(out)  # the earlier result is whole


def test_an_out_name_longer_than_a_file_name_is_exit_2(tmp_path, capsys):
    for cmd in (["simulate", "--no-figures"], ["export", "c"]):
        code, _, err = run([*cmd, "--out", str(tmp_path / ("n" * 300))], capsys)
        assert code == 2 and "too long" in err and "internal error" not in err, err


@pytest.mark.parametrize("where", ["staging", "final", "after"])
def test_a_signal_during_the_commit_agrees_with_the_folder(tmp_path, capsys, monkeypatch, where):
    """SIGINT while the results are being committed: the commit finishes and the exit status
    is the run's (0), or the signal came before it and nothing is left (130); never 130
    beside a committed folder."""
    import signal

    from quadlab import outputs

    real_rename, real_fsync = os.rename, outputs._fsync_dir
    sent = []

    def rename(src, dst):
        if not sent and (where == "final" or ".tmp-" in str(src)) and where != "after":
            sent.append(1)
            os.kill(os.getpid(), signal.SIGINT)
        return real_rename(src, dst)

    def fsync_dir(path):
        if not sent and where == "after" and Path(path) == tmp_path:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGINT)
        return real_fsync(path)

    out = tmp_path / "o"
    if where == "final":  # an earlier result: the first rename moves it aside
        assert run(["simulate", "--no-figures", "--experiment", "z-step", "--out", str(out)],
                   capsys)[0] == 0
    monkeypatch.setattr(outputs.os, "rename", rename)
    monkeypatch.setattr(outputs, "_fsync_dir", fsync_dir)
    code, _, err = run(["simulate", "--no-figures", "--experiment", "z-step", "--out", str(out)],
                       capsys)
    assert sent
    committed = read_manifest(out) is not None
    assert (code == 0 and committed) or (code == 130 and not out.exists()), (code, committed)
    assert code == 0 and "complete" in err  # the signal came once the commit had begun


def test_a_signal_before_the_commit_still_leaves_nothing(tmp_path, capsys, monkeypatch):
    import signal

    from quadlab.simulation.results import SimResult

    real = SimResult.to_csv

    def to_csv(self, *a, **k):
        os.kill(os.getpid(), signal.SIGINT)
        return real(self, *a, **k)

    monkeypatch.setattr(SimResult, "to_csv", to_csv)
    out = tmp_path / "o"
    code, _, _ = run(["simulate", "--no-figures", "--experiment", "z-step", "--out", str(out)],
                     capsys)
    assert code == 130 and not out.exists()


def test_a_killed_scheduler_is_exit_4_without_dask_s_traceback(tmp_path):
    """A real scheduler process killed (SIGKILL) mid-study: exit 4 with quadlab's message,
    no 20-line distributed.client traceback before it, no internal CommClosedError."""
    pytest.importorskip("dask.distributed")
    import signal
    import socket
    import subprocess

    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    sched = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host",
                              "127.0.0.1", "--port", str(port), "--no-dashboard"], **quiet)
    procs = [sched]
    try:
        deadline = time.time() + 60
        while time.time() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.2)
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker",
                                       f"tcp://127.0.0.1:{port}", "--nthreads", "1",
                                       "--no-dashboard"], **quiet))
        f = tmp_path / "s.toml"
        f.write_text('[study]\nexperiment = "z-step"\nsamples = 400\nchunk = 2\n'
                     '[parameters]\nm = { dist = "uniform", rel = 0.1 }\n')
        env = {**os.environ, "QUADLAB_DASK_TIMEOUT": "5"}
        cli = _cli_process(["montecarlo", str(f), "--scheduler", f"tcp://127.0.0.1:{port}",
                            "--no-figures", "--out", str(tmp_path / "mc")],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
        procs.append(cli)
        partial = tmp_path / ".mc.partial"
        while not list(partial.glob("chunk-*")) and time.time() < deadline + 60:
            time.sleep(0.1)  # until the study runs on the cluster
        sched.send_signal(signal.SIGKILL)
        _, err = cli.communicate(timeout=120)
        err = err.decode()
        assert cli.returncode == 4, err[-2000:]
        assert "scheduler" in err and "Traceback" not in err and "internal error" not in err
        assert "distributed.client" not in err, err[:2000]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=30)


def test_a_signal_after_the_commit_does_not_kill_a_complete_run(tmp_path):
    """The program's own run (argv from the command line): a SIGINT during the commit and
    another while the interpreter winds down leave exit status 0 beside the committed
    folder, not a death by SIGINT (the issue's 4 of 14 tries)."""
    import subprocess

    code = (
        "import os, signal, sys, time\n"
        "from quadlab import outputs\n"
        "from quadlab.cli import main\n"
        "real = outputs.OutputDir.commit\n"
        "def commit(self):\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    real(self)\n"
        "outputs.OutputDir.commit = commit\n"
        "status = main()\n"
        "os.kill(os.getpid(), signal.SIGINT)\n"
        "time.sleep(0.2)\n"
        "sys.exit(status)\n")
    out = tmp_path / "o"
    proc = subprocess.run([sys.executable, "-c", code, "simulate", "--no-figures",
                           "--experiment", "z-step", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-1000:])
    assert read_manifest(out) and "complete" in proc.stderr


def test_exit_code_of_agrees_with_the_cli():
    import errno

    assert errors.exit_code_of(OSError(errno.ENOSPC, "full")) == 4
    assert errors.exit_code_of(OSError(errno.EROFS, "read-only")) == 4
    assert errors.exit_code_of(FileNotFoundError(errno.ENOENT, "gone")) == 1
    assert errors.exit_code_of(MemoryError()) == 4
    assert errors.exit_code_of(errors.ArgumentError("x", "x")) == 2
    assert errors.exit_code_of(ValueError("x")) == 1
