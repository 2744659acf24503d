"""pid-nn: the compiled kernel against the Python class, zero weights against the PID, the
trainer, the shipped weights against docs/pid-nn.md, the registry, and `quadlab train`."""

import re
from pathlib import Path

import numpy as np
import pytest
from conftest import PythonPath

from quadlab import (
    BatchMember,
    Disturbances,
    ReferenceSchedule,
    SimConfig,
    Vehicle,
    load_scenarios,
    simulate,
    simulate_batch,
    simulate_loop,
    thesis_gains,
)
from quadlab._engine import layout as L
from quadlab._engine.control import control_step, pack_controller
from quadlab.cli import main
from quadlab.controllers import REGISTRY
from quadlab.controllers.cascade import LOOPS
from quadlab.controllers.pidnn import PIDNN, PIDNNParams, load_weights, save_weights
from quadlab.learn.pidnn import TrainSettings, train_pidnn

ROOT = Path(__file__).resolve().parents[1]
V = Vehicle.preset("benigno2015")
REFS = ReferenceSchedule(steps={"x": [(0.5, 1.0)], "y": [(1.0, -0.7)], "z": [(0.0, 1.0)],
                                "psi": [(1.5, 0.4)]})


def _random_params(frame, seed=0, hidden=6, scale=0.6):
    tmpl = PIDNNParams.zeros(thesis_gains(frame).replace(loops=LOOPS), hidden)
    rng = np.random.default_rng(seed)
    return tmpl.with_vector(rng.normal(0.0, scale, tmpl.vector().size))


class _Table:
    """A 'trajectory' giving row i of ``ref`` at t = i h."""

    def __init__(self, h, ref):
        self.h, self.ref = h, ref

    def __call__(self, t):
        r = self.ref[int(round(t / self.h))]
        return r[0:3].copy(), r[6:9].copy(), r[9:12].copy(), float(r[5])


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_the_residuals_add_their_scaled_networks_to_the_position_loops(frame):
    """Level at heading 0, first sample (integrals 0): pid-nn's commands are the cascade's
    plus ``accel_max MLP_xy`` on a_x and a_y (through the tilt set-points ``theta_d = sigma
    a_x / g``, ``phi_d = -sigma a_y / g``) and ``m thrust_accel_max MLP_z`` on U1 (z up); the
    error integrals then hold ``h e``."""
    sigma = 1.0 if frame == "ENU" else -1.0
    params = _random_params(frame, scale=0.3)
    x = np.zeros(12)
    x[[1, 3, 5]] = (0.05, -0.04, 0.03)
    ref = np.zeros(6)
    ref[:3] = (0.08, -0.06, 0.05 * sigma)
    nn, pid = PIDNN(V, frame, params=params), PIDNN(V, frame, params=PIDNNParams.zeros(
        params.base, params.xy.hidden))
    u_nn, u_pid = nn.step(0.0, x, ref), pid.step(0.0, x, ref)
    k = np.asarray(params.input_scale)

    def mlp(net, f):  # tanh(w2 . (tanh(W1 f + b1) - tanh(b1))), the networks' definition
        return np.tanh(net.w2 @ (np.tanh(net.w1 @ (k * f) + net.b1) - np.tanh(net.b1)))

    rx = mlp(params.xy, np.array([ref[0], -x[1], 0.0]))
    ry = mlp(params.xy, np.array([ref[1], -x[3], 0.0]))
    rz = mlp(params.z, np.array([sigma * ref[2], -sigma * x[5], 0.0]))
    assert min(abs(rx), abs(ry), abs(rz)) > 1e-3  # the networks act
    np.testing.assert_allclose(u_nn[0] - u_pid[0], V.m * params.thrust_accel_max * rz,
                               rtol=1e-12, atol=1e-12)
    d_att = nn.attitude_reference - pid.attitude_reference
    np.testing.assert_allclose(d_att, [-sigma * params.accel_max * ry / V.g,
                                       sigma * params.accel_max * rx / V.g], rtol=1e-9, atol=1e-12)
    h = params.base.h
    np.testing.assert_allclose(nn._Z[L.NNZ_INT:L.NNZ_INT + 3],
                               [h * ref[0], h * ref[1], h * sigma * ref[2]], rtol=1e-12)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_a_compiled_flight_matches_the_python_flight(frame):
    up = 1.0 if frame == "ENU" else -1.0
    refs = ReferenceSchedule(steps={"x": [(0.5, 1.0)], "y": [(1.0, -0.7)], "z": [(0.0, up)]})
    params = _random_params(frame, seed=1, scale=0.3)
    cfg = SimConfig(duration=4.0, actuators="rotors")
    dist = Disturbances(force_steps=((1.5, 1.0, -0.5, 0.2), (2.5, 0.0, 0.0, 0.0)))
    a = simulate_loop(V, PIDNN(V, frame, params=params), refs, frame=frame, config=cfg,
                      disturbances=dist)
    b = simulate_loop(V, PythonPath(PIDNN(V, frame, params=params)), refs, frame=frame,
                      config=cfg, disturbances=dist)
    assert a.ok
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(a.u_cmd, b.u_cmd, rtol=0, atol=1e-10)


def test_zero_weights_are_the_pid_exactly():
    pid = thesis_gains().replace(loops=LOOPS)
    zero = PIDNN(V, params=PIDNNParams.zeros(pid, hidden=5))
    cfg = SimConfig(duration=3.0)
    dist = Disturbances(force_steps=((1.0, 1.0, 0.5, 0.0), (1.5, 0.0, 0.0, 0.0)))
    a = simulate_loop(V, zero, REFS, config=cfg, disturbances=dist)
    b = simulate_loop(V, pid, REFS, config=cfg, disturbances=dist)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.u_cmd, b.u_cmd)
    # and one control sample of each kernel, bit for bit
    x = np.random.default_rng(0).normal(0.0, 0.5, 12)
    ref = np.random.default_rng(1).normal(0.0, 0.5, L.N_REF)
    u1, u2, att = np.zeros(4), np.zeros(4), np.zeros(2)
    control_step(0.0, 0.01, x, np.zeros(3), ref, pack_controller(zero), np.zeros(L.N_Z), u1,
                 att)
    control_step(0.0, 0.01, x, np.zeros(3), ref, L.pack_cascade(pid, V.m, V.g), np.zeros(L.N_Z),
                 u2, att)
    np.testing.assert_array_equal(u1, u2)


def test_the_network_adds_nothing_at_the_reference_at_rest():
    x = np.zeros(12)
    ref = np.zeros(6)
    nn = PIDNN(V, params=_random_params("ENU"))
    pid = PIDNN(V, params=PIDNNParams.zeros(nn.params.base, nn.params.xy.hidden))
    np.testing.assert_array_equal(nn.step(0.0, x, ref), pid.step(0.0, x, ref))


def test_training_from_scratch_improves_the_objective():
    s = TrainSettings(seed=4, generations=3, population=6, flights=3, hidden=4, duration=3.0,
                      budget_s=60.0)
    seen = []
    r = train_pidnn(s, progress=seen.append)
    assert len(seen) == len(r.history) == 3
    assert r.baseline_objective == pytest.approx(1.0 + s.effort_weight)
    assert r.objective < r.baseline_objective
    assert r.provenance()["seed"] == 4
    again = train_pidnn(s)  # seeded: the same weights
    np.testing.assert_array_equal(again.params.vector(), r.params.vector())
    history = r.provenance()["history"]
    assert [e["generation"] for e in history] == [0, 1, 2] and "elapsed_s" not in history[0]
    # a shorter run, by its generations or by its budget, is the start of the longer one
    from dataclasses import replace

    assert train_pidnn(replace(s, generations=2)).provenance()["history"] == history[:2]
    cut = train_pidnn(replace(s, budget_s=1e-9))  # the first generation always runs
    assert cut.stopped == "budget" and cut.provenance()["history"] == history[:1]


def test_a_short_training_is_the_start_of_the_shipped_one():
    """The shipped file's settings for 2 generations give, to the last bit, the first 2
    entries of the objective history stored in it: the shipped weights are what their
    settings (the documented command) train with this code."""
    from dataclasses import replace

    _, prov = load_weights()
    assert len(prov["history"]) == prov["generations_run"] > 2
    short = train_pidnn(replace(TrainSettings(**prov["settings"]), generations=2))
    assert short.provenance()["history"] == prov["history"][:2], (
        "the shipped pid-nn weights are stale (or this CPU/numpy/numba rounds otherwise): "
        "retrain them with the command of docs/pid-nn.md")


def _documented(table_name):
    """``{(case, controller): rms}`` from the table of docs/pid-nn.md headed by ``table_name``."""
    text = (ROOT / "docs" / "pid-nn.md").read_text(encoding="utf-8")
    block = text.split(table_name, 1)[1]
    out = {}
    for m in re.finditer(r"^\| (\S+) +\| ([\d.]+) +\| ([\d.]+) +\|", block, flags=re.M):
        out[(m.group(1), "pid")] = float(m.group(2))
        out[(m.group(1), "pid-nn")] = float(m.group(3))
        if m.group(1) == "mismatch":
            break
    return out


def test_the_shipped_weights_reproduce_the_documented_comparison():
    from quadlab.studies.compare import default_cases, run_comparison

    doc = _documented("RMS position error (m), `quadlab compare`")
    cases = [c for c in default_cases(V) if c.name in ("gust", "mismatch")]
    rows, _ = run_comparison(cases, ("pid", "pid-nn"))
    for r in rows:
        assert r["rms_position_error"] == pytest.approx(doc[(r["case"], r["controller"])],
                                                        rel=2e-3, abs=2e-4), r["case"]


def test_shipped_weights_carry_their_provenance():
    params, prov = load_weights()
    assert params.hidden == prov["settings"]["hidden"]
    assert prov["seed"] == prov["settings"]["seed"]
    assert prov["objective"] < prov["baseline_objective"]


def test_a_scenario_and_a_batch_fly_pid_nn(tmp_path):
    assert REGISTRY["pid-nn"].compiled and REGISTRY["pid-nn"].cls is PIDNN
    f = tmp_path / "nn.toml"
    f.write_text('duration = 3.0\n[controller]\ntype = "pid-nn"\n[[experiment]]\nname = "a"\n'
                 'references = { x = [[0.0, 1.0]], z = [[0.0, 1.0]] }\n')
    (sc,) = load_scenarios(f)
    ctrl = sc.make_controller()
    assert isinstance(ctrl, PIDNN)
    res = simulate(sc)
    assert res.ok and abs(res.x[-1, 0] - 1.0) < 0.3
    members = [BatchMember(V.replace(m=V.m * k), ctrl, sc.references, controller_vehicle=V)
               for k in (0.9, 1.1)]
    batch = simulate_batch(members, config=sc.config, record="full")
    for k, mb in enumerate(members):
        one = simulate_loop(mb.vehicle, ctrl, sc.references, config=sc.config,
                            controller_vehicle=V)
        np.testing.assert_array_equal(batch.member(k).x, one.x)


def test_weights_files_round_trip_and_bad_ones_are_named(tmp_path):
    p = _random_params("ENU", seed=7)
    f = tmp_path / "w.npz"
    save_weights(f, p, {"seed": 7})
    q, prov = load_weights(f)
    np.testing.assert_array_equal(q.vector(), p.vector())
    assert prov == {"seed": 7}
    # the provenance is stored as UTF-8 bytes (a numpy str array is UTF-32: 4 bytes a
    # character); a file written the older way (a 0-d str array) still reads
    prov_text = '{"note": "\u00e9t\u00e9", "seed": 7}'
    with np.load(f, allow_pickle=False) as z:
        stored = {k: z[k] for k in z.files}
    assert stored["provenance"].dtype == np.uint8
    assert stored["provenance"].nbytes == len(b'{"seed": 7}')
    older = tmp_path / "older.npz"
    np.savez(older, **{**stored, "provenance": np.array(prov_text)})
    assert load_weights(older)[1] == {"note": "\u00e9t\u00e9", "seed": 7}
    assert load_weights(older)[1]["note"] == "été"
    bad = tmp_path / "bad.npz"
    np.savez(bad, xy_w1=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="not a pid-nn weights file"):
        load_weights(bad)


@pytest.mark.parametrize("args, message", [
    (["--budget-s", "-1"], "--budget-s"),
    (["--population", "3"], "population must be even"),
    (["--out", "w.txt"], ".npz"),
    (["--bogus"], "No such option"),
])
def test_bad_train_input_exits_2_with_a_message(args, message, capsys):
    assert main(["train", "pid-nn", *args]) == 2
    assert message in capsys.readouterr().err


def test_train_command_writes_weights_a_scenario_flies(tmp_path, capsys):
    out = tmp_path / "w.npz"
    code = main(["train", "pid-nn", "--out", str(out), "--generations", "1", "--population",
                 "2", "--flights", "1", "--duration", "2", "--hidden", "3", "--seed", "5"])
    assert code == 0, capsys.readouterr().err
    text = capsys.readouterr().out
    assert "generation   0" in text and f"wrote {out}" in text
    params, prov = load_weights(out)
    assert params.hidden == 3 and prov["settings"]["seed"] == 5
    res = simulate_loop(V, PIDNN(V, weights=out), REFS, config=SimConfig(duration=1.0))
    assert res.ok


def test_the_cli_defaults_are_the_trainer_defaults():
    from quadlab.cli import cli

    cmd = cli.commands["train"].commands["pid-nn"]
    s = TrainSettings()
    for p in cmd.params:
        key = p.name
        if hasattr(s, key):
            assert p.default == getattr(s, key), key


def _bash_commands(path, heading=None):
    import shlex

    text = (ROOT / path).read_text(encoding="utf-8")
    if heading:
        text = text[text.index(heading):].split("\n### ", 1)[0]
    lines = []
    for code in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        lines += [shlex.split(line, comments=True) for line in code.splitlines()
                  if line.startswith("quadlab ")]
    return lines


#: what the tests add to a documented command to keep it small (the last option wins)
_SMALL = {"train": ["--generations", "1", "--population", "2", "--flights", "1",
                    "--duration", "2"], "montecarlo": ["--samples", "40"]}


@pytest.mark.parametrize("source", [("docs/pid-nn.md", None),
                                    ("README.md", "### The PID complemented")])
def test_the_documented_commands_run_as_chained(source, tmp_path, monkeypatch, capsys):
    (tmp_path / "examples").symlink_to(ROOT / "examples")
    monkeypatch.chdir(tmp_path)
    commands = _bash_commands(*source)
    assert any(c[1] == "train" for c in commands) and any(c[1] == "compare" for c in commands)
    for args in commands:
        code = main(args[1:] + _SMALL.get(args[1], []))
        cap = capsys.readouterr()
        assert code == 0, (args, cap.err[-1500:])
        if args[1] == "compare":
            assert "pid-nn" in cap.out
    assert (tmp_path / "pid_nn.npz").exists()
    # the scenario of docs/pid-nn.md that flies one's own weights, on the trained file, run
    # from another folder: the weights are found beside the scenario
    doc = (ROOT / "docs" / "pid-nn.md").read_text(encoding="utf-8")
    (block,) = [b for b in re.findall(r"```toml\n(.*?)```", doc, flags=re.S) if "mine" in b]
    (tmp_path / "mine.toml").write_text("duration = 1.0\n" + block, encoding="utf-8")
    (tmp_path / "run").mkdir()
    monkeypatch.chdir(tmp_path / "run")
    assert main(["simulate", "../mine.toml", "--no-figures", "--out", "o"]) == 0
    out = capsys.readouterr().out
    assert "== pid: completed" in out and "== mine: completed" in out


def test_the_same_weights_fly_ned_as_the_mirror_of_enu():
    from quadlab.studies.compare import default_cases, run_comparison

    rms = {}
    for frame in ("ENU", "NED"):
        cases = [c for c in default_cases(V, frame) if c.name in ("gust", "position")]
        rows, _ = run_comparison(cases, ("pid-nn",))
        rms[frame] = [r["rms_position_error"] for r in rows]
    np.testing.assert_allclose(rms["NED"], rms["ENU"], rtol=1e-9)


# ------------------------------------------------ the review of pid-nn (scenario, train, docs)
def _write(path, text):
    path.write_text(text, encoding="utf-8")
    return path


_NN = '[controller]\ntype = "pid-nn"\n'
_Z_STEP = '[[experiment]]\nname = "a"\nreferences = { z = [[0.0, 1.0]] }\n'


def test_pid_nn_flies_the_scenario_gains_as_its_base_cascade(tmp_path):
    plain = _write(tmp_path / "plain.toml", "duration = 2.0\n" + _NN + _Z_STEP)
    stiff = _write(tmp_path / "stiff.toml",
                   "duration = 2.0\n" + _NN + "[controller.gains.z]\nkp = 40\n" + _Z_STEP)
    (a,), (b,) = load_scenarios(plain), load_scenarios(stiff)
    base = b.make_controller().params.base
    assert base.z.kp == 40.0 and set(base.loops) == set(LOOPS)
    assert a.make_controller().params.base.z.kp == thesis_gains().z.kp
    za, zb = simulate(a).x[:, 4], simulate(b).x[:, 4]
    assert np.max(np.abs(za - zb)) > 0.05  # kp = 40 is flown, not the default


def test_simulate_gains_reach_pid_nn(tmp_path, capsys):
    sc = _write(tmp_path / "s.toml", "duration = 2.0\n" + _NN + _Z_STEP)
    gains = _write(tmp_path / "g.toml", "[controller.gains.z]\nkp = 40.0\n")
    itae = []
    for extra in ([], ["--gains", str(gains)]):
        out = tmp_path / f"out{len(extra)}"
        assert main(["simulate", str(sc), "--no-figures", "--out", str(out), *extra]) == 0
        itae.append(__import__("json").loads((out / "metrics.json").read_text())["a"]["z"]["itae"])
    capsys.readouterr()
    assert itae[1] != pytest.approx(itae[0], rel=1e-3)


@pytest.mark.parametrize("loops, ok", [('["z"]', False), ('["z", "roll", "pitch", "yaw"]', False),
                                       ('["x", "y", "z", "roll", "pitch", "yaw"]', True)])
def test_pid_nn_loops_are_all_six_or_an_error(tmp_path, loops, ok):
    from quadlab.errors import ScenarioError

    f = _write(tmp_path / "l.toml", f"duration = 1.0\n{_NN}loops = {loops}\n")
    if ok:
        assert set(load_scenarios(f)[0].controller.loops) == set(LOOPS)
    else:
        with pytest.raises(ScenarioError, match=r"controller\.loops.*all six"):
            load_scenarios(f)


def test_a_weights_file_is_relative_to_the_scenario_not_the_cwd(tmp_path, monkeypatch):
    folder = tmp_path / "study"
    folder.mkdir()
    save_weights(folder / "mine.npz", _random_params("ENU", seed=3), {"seed": 3})
    f = _write(folder / "s.toml",
               'duration = 1.0\n[controller]\ntype = "pid-nn"\n'
               'options = { weights = "mine.npz" }\n' + _Z_STEP)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    (sc,) = load_scenarios(Path("..") / "study" / "s.toml")
    np.testing.assert_array_equal(sc.make_controller().params.vector(),
                                  _random_params("ENU", seed=3).vector())
    assert simulate(sc).ok
    assert f.exists()


@pytest.mark.parametrize("options, message, never", [
    ('{ weights = "own.toml" }', "not a pid-nn weights file (.npz written by quadlab train "
     "pid-nn)", "pickle"),
    ("{ weights = 5 }", "options.weights: a file name", "PathLike"),
    ('{ weights = "missing.npz" }', "no such weights file", "Errno"),
    ("{ params = 1 }", "unknown option(s) 'params'", "trajectory"),
])
def test_bad_weights_options_are_named(tmp_path, options, message, never):
    from quadlab.errors import ScenarioError

    f = _write(tmp_path / "own.toml", f"duration = 1.0\n{_NN}options = {options}\n")
    with pytest.raises(ScenarioError) as err:
        load_scenarios(f)
    text = str(err.value)
    assert message in text and never not in text and "controller.options" in text
    if "unknown" in message:  # the options offered are the ones a file can set
        assert "weights" in text and "feedforward" in text and "params (" not in text


@pytest.mark.parametrize("args, message", [
    (["--seed", "-1"], "--seed"),
    (["--duration", "1e9", "--generations", "1"], "--duration"),
    (["--duration", "0.5"], "at least 1 s"),
    (["--budget-s", "inf"], "--budget-s: budget_s must be a finite positive number of seconds"),
])
def test_bad_train_settings_exit_2_naming_the_option(args, message, capsys, monkeypatch):
    import quadlab.learn.pidnn as trainer

    monkeypatch.setattr(trainer, "train_pidnn", _no_training)
    assert main(["train", "pid-nn", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "internal error" not in err


def _no_training(*args, **kwargs):
    raise AssertionError("the training started before its input was checked")


def test_an_unwritable_out_is_refused_before_training(tmp_path, capsys, monkeypatch):
    import quadlab.learn.pidnn as trainer

    monkeypatch.setattr(trainer, "train_pidnn", _no_training)
    (tmp_path / "a_file").write_text("")
    assert main(["train", "pid-nn", "--out", str(tmp_path / "a_file" / "w.npz")]) == 4
    assert "--out" in capsys.readouterr().err


def test_the_trainer_refuses_a_flight_beyond_the_memory_limit():
    from quadlab.errors import LimitError

    with pytest.raises(LimitError, match="memory"):
        train_pidnn(TrainSettings(duration=1e9, generations=1))
    with pytest.raises(ValueError, match="seed"):
        TrainSettings(seed=-1)


def test_train_help_says_what_an_interrupted_training_writes(capsys):
    assert main(["train", "pid-nn", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "writes nothing" in text and "--generations 92 --budget-s 3000" in text


def test_compare_help_lists_every_default_controller(capsys):
    assert main(["compare", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for name, info in REGISTRY.items():
        if info.compared:  # px4 is not in compare's default set (its rate loop wants the IMU rate)
            assert f" {name}" in text, name


def test_no_deep_learning_framework_is_loaded_to_fly_pid_nn():
    import subprocess
    import sys

    code = ("import sys, quadlab.controllers.pidnn as p; from quadlab import Vehicle; "
            "p.PIDNN(Vehicle.preset('benigno2015')); "
            "print(sorted(m for m in ('torch', 'tensorflow', 'jax', 'keras', 'onnxruntime') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
    doc = (ROOT / "docs" / "pid-nn.md").read_text(encoding="utf-8")
    assert "numpy only" not in doc


def test_the_docs_say_which_command_reproduces_the_shipped_weights(monkeypatch, capsys,
                                                                  tmp_path):
    """The command docs/pid-nn.md gives for the shipped weights is the one recorded in them,
    it gives the CLI exactly their settings, and their training stopped by its generations
    (a budget's stop depends on the machine: that command would not reproduce it)."""
    import shlex

    import quadlab.learn.pidnn as trainer

    _, prov = load_weights()
    assert prov["stopped"] == "generations"
    assert prov["generations_run"] == prov["settings"]["generations"]
    assert prov["command"] == trainer.train_command(TrainSettings(**prov["settings"]))
    doc = (ROOT / "docs" / "pid-nn.md").read_text(encoding="utf-8")
    (line,) = [ln for ln in doc.splitlines() if ln.endswith("# the shipped weights")]
    args = shlex.split(line, comments=True)
    out = args.index("--out")
    assert " ".join(args[:out] + args[out + 2:]) == prov["command"]
    assert _cli_settings(args[1:out] + args[out + 2:], monkeypatch, capsys,
                         tmp_path).to_dict() == prov["settings"]


def _cli_settings(args, monkeypatch, capsys, tmp_path):
    """The settings ``quadlab ARGS`` hands the trainer (interrupted before it trains)."""
    import quadlab.learn.pidnn as trainer

    seen = []

    def capture(settings, **kwargs):
        seen.append(settings)
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer, "train_pidnn", capture)
    never = tmp_path / "never-written.npz"  # the training is interrupted: nothing written
    assert main([*args, "--out", str(never)]) != 0
    capsys.readouterr()
    assert not never.exists() and len(seen) == 1
    return seen[0]


@pytest.mark.parametrize("settings", [TrainSettings(), TrainSettings(generations=92,
                                                                     budget_s=3000.0),
                                      TrainSettings(seed=3, duration=8.123456789, population=6)])
def test_the_recorded_command_gives_the_cli_the_same_settings(settings, monkeypatch, capsys,
                                                              tmp_path):
    import shlex

    from quadlab.learn.pidnn import train_command

    command = train_command(settings)
    assert command.startswith("quadlab train pid-nn")
    assert _cli_settings(shlex.split(command)[1:], monkeypatch, capsys, tmp_path) == settings
    assert train_command(TrainSettings(sigma=0.2)) is None  # no option for it: no command


def test_the_documented_position_and_gust_details_reproduce():
    """The position and gust details of docs/pid-nn.md against a run: the x overshoot (or,
    without a final value, where x ends and its peak) and the gust's effort."""
    import math

    from quadlab.studies.compare import default_cases, run_comparison

    doc = " ".join((ROOT / "docs" / "pid-nn.md").read_text(encoding="utf-8").split())
    x = re.search(r"x overshoot ([\d.]+) % -> (?:([\d.]+) %|undefined \(x ends ([\d.]+) % of "
                  r"the step off its reference at [\d.]+ s, after a peak ([\d.]+) % beyond)", doc)
    e_pid, e_nn = map(float, re.search(r"(?:more|less) effort \(([\d.]+) -> ([\d.]+)\)",
                                       doc).groups())
    cases = [c for c in default_cases(V) if c.name in ("position", "gust")]
    rows, results = run_comparison(cases, ("pid", "pid-nn"))
    got = {(r["case"], r["controller"]): r for r in rows}
    assert got[("position", "pid")]["x.overshoot_pct"] == pytest.approx(float(x[1]), abs=0.006)
    nn_os = got[("position", "pid-nn")]["x.overshoot_pct"]
    if x[2] is not None:
        assert nn_os == pytest.approx(float(x[2]), abs=0.06)
    else:  # no final value: x ends off its reference
        xs = results[("position", "pid-nn")].x[:, 0]
        assert math.isnan(nn_os)
        assert 100 * abs(xs[-1] - 1.0) == pytest.approx(float(x[3]), rel=6e-3)
        assert 100 * (xs.max() - 1.0) == pytest.approx(float(x[4]), rel=6e-3)
    assert got[("gust", "pid")]["effort"] == pytest.approx(e_pid, abs=6e-4)
    assert got[("gust", "pid-nn")]["effort"] == pytest.approx(e_nn, abs=6e-3)


def test_the_monte_carlo_studies_draw_valid_unclipped_plants_as_documented():
    from quadlab import load_study

    nominal = V
    for name in ("pid", "nn"):
        study = load_study(ROOT / "examples" / "studies" / f"pidnn_mc_{name}.toml")
        p = study.parameters
        for field in ("m", "Ixx", "Iyy"):
            assert p[field].dist == "uniform" and p[field].rel == 0.2 and p[field].bounds is None
        izz = p["Izz"]
        assert izz.bounds is None and izz.low == pytest.approx(0.8 * nominal.Izz)
        assert izz.high <= 0.8 * (nominal.Ixx + nominal.Iyy)  # valid for every Ixx, Iyy
    doc = " ".join((ROOT / "docs" / "pid-nn.md").read_text(encoding="utf-8").split())
    assert "mass and each inertia uniform within +-20 %" not in doc
    assert f"{izz.high:g} kg m^2" in doc and f"({izz.low:g})" in doc


def test_the_documented_monte_carlo_populations_reproduce():
    """The table's populations (which members have a z overshoot) on a quarter of the members:
    the counts scale, the medians stay near the documented ones."""
    from dataclasses import replace as dc_replace

    from quadlab import load_study, run_study

    doc = " ".join((ROOT / "docs" / "pid-nn.md").read_text(encoding="utf-8").split())
    rows = re.search(r"z overshoot %, where defined \| ([\d.]+) \[[\d.]+\] over (\d+) \| "
                     r"([\d.]+) \[[\d.]+\] over (\d+) \| \| z overshoot %, the PID's \2 \| "
                     r"[\d.]+ \[[\d.]+\] over \2 \| ([\d.]+) \[", doc)
    pid_med, pid_n, nn_all, nn_n, nn_same = map(float, rows.groups())
    res = {}
    for name in ("pid", "nn"):
        study = load_study(ROOT / "examples" / "studies" / f"pidnn_mc_{name}.toml")
        r = run_study(dc_replace(study, samples=500))  # member k depends only on (seed, k)
        assert r.success_rate() == 1.0
        res[name] = r.columns()
    pid_z = np.asarray(res["pid"]["z.overshoot_pct"], float)
    nn_z = np.asarray(res["nn"]["z.overshoot_pct"], float)
    defined = np.isfinite(pid_z)
    assert defined.mean() == pytest.approx(pid_n / 2000, abs=0.05)
    assert np.isfinite(nn_z).mean() == pytest.approx(nn_n / 2000, abs=0.05)
    assert np.median(pid_z[defined]) == pytest.approx(pid_med, abs=0.6)  # 500 of 2000
    assert np.nanmedian(nn_z) == pytest.approx(nn_all, abs=0.6)
    assert np.nanmedian(nn_z[defined]) == pytest.approx(nn_same, abs=0.6)


def test_simulate_reports_no_step_metrics_for_unstepped_roll_and_pitch(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["simulate", str(ROOT / "examples" / "pidnn_mismatch.toml"), "--no-figures",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    # (pid-nn's x and y may be no step response either: they end off the reference)
    assert not re.search(r"^\s*(roll|pitch)\b", text, flags=re.M), text
    assert re.search(r"^\s*z\s", text, flags=re.M)  # the loops are listed
