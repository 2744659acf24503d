"""pid-nn: the compiled kernel against the Python class, zero weights against the PID, the
trainer, the shipped weights against docs/pid-nn.md, the registry, and `quadlab train`."""

import re
from pathlib import Path

import numpy as np
import pytest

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
from quadlab._engine.ctrl_nn import pidnn_kernel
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


class _PythonPath:
    """pid-nn seen as a user's controller: its Python step runs."""

    def __init__(self, inner):
        self.inner = inner

    def reset(self):
        self.inner.reset()

    def step(self, t, x, reference):
        return self.inner.step(t, x, reference)


@pytest.mark.parametrize("frame", ["ENU", "NED"])
@pytest.mark.parametrize("feedforward", [True, False])
def test_kernel_matches_the_python_class_on_random_states(frame, feedforward):
    rng = np.random.default_rng(3)
    n = 300
    xs = rng.normal(0.0, 0.6, (n, 12))
    refs = rng.normal(0.0, 0.6, (n, 12))
    params = _random_params(frame)
    ctrl = PIDNN(V, frame, params=params, trajectory=_Table(0.01, refs),
                 feedforward=feedforward)
    P = pack_controller(ctrl)
    assert P[L.CP_KIND] == L.K_PIDNN and P.shape == (L.N_CP,)
    Z, u, att = np.zeros(L.N_Z), np.zeros(4), np.zeros(2)
    for i in range(n):
        u_py = ctrl.step(i * 0.01, xs[i], refs[i, :6])
        pidnn_kernel(i * 0.01, 0.01, xs[i], np.zeros(3), refs[i], P, Z, u, att)
        np.testing.assert_allclose(u, u_py, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(att, ctrl.attitude_reference, rtol=1e-12, atol=1e-14)
    assert np.any(Z[L.NNZ_INT:L.NNZ_INT + 3])  # the integrals moved
    assert not np.any(Z[L.N_NN_Z:])  # and nothing beyond the state's entries


@pytest.mark.parametrize("frame", ["ENU", "NED"])
def test_a_compiled_flight_matches_the_python_flight(frame):
    up = 1.0 if frame == "ENU" else -1.0
    refs = ReferenceSchedule(steps={"x": [(0.5, 1.0)], "y": [(1.0, -0.7)], "z": [(0.0, up)]})
    params = _random_params(frame, seed=1, scale=0.3)
    cfg = SimConfig(duration=4.0, actuators="rotors")
    dist = Disturbances(force_steps=((1.5, 1.0, -0.5, 0.2), (2.5, 0.0, 0.0, 0.0)))
    a = simulate_loop(V, PIDNN(V, frame, params=params), refs, frame=frame, config=cfg,
                      disturbances=dist)
    b = simulate_loop(V, _PythonPath(PIDNN(V, frame, params=params)), refs, frame=frame,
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
    ctrl = PIDNN(V, params=_random_params("ENU"))
    assert ctrl.params.xy(np.zeros(3)) == 0.0 and ctrl.params.z(np.zeros(3)) == 0.0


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
    f = tmp_path / "own.toml"  # the scenario option of docs/pid-nn.md, on the trained file
    f.write_text('duration = 1.0\n[controller]\ntype = "pid-nn"\n'
                 'options = { weights = "pid_nn.npz" }\n')
    assert simulate(load_scenarios(f)[0]).ok


def test_the_same_weights_fly_ned_as_the_mirror_of_enu():
    from quadlab.studies.compare import default_cases, run_comparison

    rms = {}
    for frame in ("ENU", "NED"):
        cases = [c for c in default_cases(V, frame) if c.name in ("gust", "position")]
        rows, _ = run_comparison(cases, ("pid-nn",))
        rms[frame] = [r["rms_position_error"] for r in rows]
    np.testing.assert_allclose(rms["NED"], rms["ENU"], rtol=1e-9)
