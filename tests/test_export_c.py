"""The PID cascade exported to C: compiled with the system compiler, run in the loop."""

import json
import re
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from quadlab import load_scenarios, simulate
from quadlab.cli import main
from quadlab.controllers.cascade import CascadePID
from quadlab.deploy.export_c import C_FLAGS, CController, ExportError, export_c
from quadlab.mixer import Mixer
from quadlab.simulation.single import simulate_loop

CC = shutil.which("cc") or shutil.which("gcc")
pytestmark = pytest.mark.skipif(CC is None, reason="no system C compiler")


def structured(frame="ENU"):
    """The position flight with every structure option the exporter must reproduce."""
    path = Path(__file__).parent / "_export_structured.toml"
    text = f"""
vehicle = "benigno2015"
frame = "{frame}"
duration = 6.0
[actuators]
model = "rotors"
[controller]
loops = ["x", "y", "z", "roll", "pitch", "yaw"]
tilt_compensation = true
tilt_max = 0.3
[controller.gains.z]
kp = {20.0 if frame == "ENU" else -20.0}
ki = {3.0 if frame == "ENU" else -3.0}
kd = {8.0 if frame == "ENU" else -8.0}
b = 0.7
c = 0.2
n = 30.0
u_min = -5.0
u_max = 8.0
anti_windup = "back-calculation"
[controller.gains.roll]
kp = 8.0
ki = 4.0
kd = 0.9
c = 0.0
integrator = "tustin"
filter_method = "backward-euler"
u_min = -3.0
u_max = 3.0
[controller.gains.yaw]
kp = 3.0
ki = 1.0
kd = 0.4
n = "none"
[references]
x = [[0.0, 2.0]]
y = [[1.0, -1.0]]
z = [[0.0, 1.0]]
psi = [[2.0, 0.8]]
"""
    path.write_text(text, encoding="utf-8")
    try:
        return load_scenarios(path)[0]
    finally:
        path.unlink()


def cases():
    out = [(sc.name, sc) for sc in load_scenarios("thesis")]
    out += [("structured-ENU", structured("ENU")), ("structured-NED", structured("NED"))]
    return out


@pytest.mark.parametrize("name, sc", cases(), ids=[c[0] for c in cases()])
def test_exported_controller_flies_exactly_like_quadlab(name, sc, tmp_path):
    """Software in the loop: the C code's commands equal the Python controller's to 1e-12
    (bit for bit here) over the whole flight."""
    export_c(sc, tmp_path)
    c = CController(tmp_path)  # compiled with C_FLAGS: -std=c99 -pedantic -Wall -Wextra -Werror
    py = CascadePID(sc.controller, sc.vehicle, sc.frame)
    a = simulate_loop(sc.vehicle, c, sc.references, frame=sc.frame, config=sc.config, x0=sc.x0)
    b = simulate_loop(sc.vehicle, py, sc.references, frame=sc.frame, config=sc.config, x0=sc.x0)
    assert a.ok and b.ok
    np.testing.assert_allclose(a.u_cmd, b.u_cmd, rtol=0, atol=1e-12 * np.abs(b.u_cmd).max())
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-9)
    # and like the scenario's own compiled run
    own = simulate(sc)
    np.testing.assert_allclose(a.x, own.x, rtol=0, atol=1e-8)


def test_single_precision_export(tmp_path):
    sc = structured("ENU")
    export_c(sc, tmp_path, precision="float")
    assert "typedef float quadlab_real;" in (tmp_path / "quadlab_controller.h").read_text()
    c = CController(tmp_path)
    py = CascadePID(sc.controller, sc.vehicle, sc.frame)
    a = simulate_loop(sc.vehicle, c, sc.references, frame=sc.frame, config=sc.config, x0=sc.x0)
    b = simulate_loop(sc.vehicle, py, sc.references, frame=sc.frame, config=sc.config, x0=sc.x0)
    # float: commands within 1e-4 of each command's peak, states within 1e-4 (m, rad)
    peak = np.abs(b.u_cmd).max(axis=0)
    assert np.all(np.abs(a.u_cmd - b.u_cmd).max(axis=0) <= 1e-4 * np.maximum(peak, 1e-9))
    assert np.abs(a.x - b.x).max() < 1e-4


def test_exported_mixer_equals_quadlab_mixer(tmp_path):
    sc = load_scenarios("thesis")[0]
    export_c(sc, tmp_path)
    c = CController(tmp_path)
    mix = Mixer(sc.vehicle, sc.frame)
    rng = np.random.default_rng(0)
    for _ in range(200):
        u = np.array([rng.uniform(0, 40), *rng.uniform(-6, 6, 2), rng.uniform(-2, 2)])
        w, _ = mix.rotor_speeds(u)
        np.testing.assert_allclose(c.mixer(u), w, rtol=1e-13, atol=1e-12)


def test_no_mutable_globals_no_dynamic_memory(tmp_path):
    export_c(structured("ENU"), tmp_path)
    src = (tmp_path / "quadlab_controller.c").read_text()
    assert not re.search(r"\b(malloc|calloc|realloc|free)\b", src)
    obj = tmp_path / "c.o"
    subprocess.run([CC, *C_FLAGS, "-O2", "-c", str(tmp_path / "quadlab_controller.c"), "-o",
                    str(obj)], check=True)
    syms = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout
    writable = [ln for ln in syms.splitlines() if re.search(r" [bBdDcC] ", ln)]
    assert not writable, writable  # only code and read-only data
    header = (tmp_path / "quadlab_controller.h").read_text()
    for proto in ("void quadlab_controller_init(quadlab_controller_t *c);",
                  "int quadlab_controller_step(quadlab_controller_t *c, const quadlab_real x[12],",
                  "int quadlab_mixer(const quadlab_real u[4], quadlab_real w[4]);"):
        assert proto in header


def test_cli_export_then_simulate_with_the_c_code(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["export", "c", "--experiment", "position", "--out", str(out)]) == 0
    assert (out / "quadlab_controller.c").exists()
    assert main(["simulate", "--controller-c", str(out), "--experiment", "position",
                 "--no-figures", "--out", str(tmp_path / "sil")]) == 0
    assert main(["simulate", "--experiment", "position", "--no-figures", "--out",
                 str(tmp_path / "own")]) == 0
    sil = json.loads((tmp_path / "sil" / "metrics.json").read_text())["position"]
    own = json.loads((tmp_path / "own" / "metrics.json").read_text())["position"]
    for loop in ("x", "y", "z"):
        assert sil[loop]["itae"] == pytest.approx(own[loop]["itae"], rel=1e-9)
    capsys.readouterr()
    # a controller exported for NED refused on an ENU scenario; bad inputs are clear errors
    ned = tmp_path / "ned"
    ned_scenario = Path(__file__).resolve().parents[1] / "examples" / "thesis_ned.toml"
    assert main(["export", "c", str(ned_scenario), "--out", str(ned)]) == 0
    capsys.readouterr()
    assert main(["simulate", "--controller-c", str(ned), "--experiment", "z-step",
                 "--no-figures", "--out", str(tmp_path / "x")]) == 2
    assert "exported for frame NED" in capsys.readouterr().err
    # an export flown on an experiment with other gains is flown, with a warning
    assert main(["simulate", "--controller-c", str(out), "--experiment", "z-step",
                 "--no-figures", "--out", str(tmp_path / "z")]) == 0
    assert "differs from experiment 'z-step'" in capsys.readouterr().err
    assert main(["simulate", "--controller-c", str(tmp_path / "nothing"), "--out",
                 str(tmp_path / "y")]) == 2
    assert "no quadlab_controller.h" in capsys.readouterr().err


def test_only_the_pid_cascade_is_exported(tmp_path):
    sc = load_scenarios("thesis")[0]
    with pytest.raises(ExportError, match="only the PID cascade"):
        export_c(replace(sc, controller_type="lqr"), tmp_path)
    with pytest.raises(ExportError, match="precision"):
        export_c(sc, tmp_path, precision="half")


def test_documented_export_commands_run_chained(tmp_path, monkeypatch, capsys):
    import shlex

    doc = (Path(__file__).resolve().parents[1] / "docs" / "export.md").read_text()
    block = re.search(r"```bash\n(.*?)```", doc, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    for line in block.splitlines():
        if line.startswith("quadlab "):
            assert main(shlex.split(line)[1:]) == 0, line
    capsys.readouterr()
    assert (tmp_path / "controller" / "quadlab_controller.c").exists()
    assert "typedef float" in (tmp_path / "controller-float" / "quadlab_controller.h").read_text()
    assert json.loads((tmp_path / "sil" / "run.json").read_text())["position"]["status"] == \
        "completed"


# ------------------------------------------------ hostile inputs (issue 27, family d)
def _state_of(c):
    """The exported controller's state: its PID states and its started flag."""
    return np.append(np.ctypeslib.as_array(c._state.s), float(c._state.started))


@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_input_gives_the_safe_command_and_keeps_the_state(tmp_path, precision,
                                                                        bad):
    """One NaN altitude (or reference) must not latch: the step returns QUADLAB_BAD_INPUT,
    the hover command, leaves the integrators as they were, and the next finite step is the
    one the controller would have taken without the bad sample."""
    sc = structured("ENU")
    export_c(sc, tmp_path, precision=precision)
    c, clean = CController(tmp_path), CController(tmp_path)
    rng = np.random.default_rng(7)
    ref = np.array([0.5, -0.3, 1.0, 0.0, 0.0, 0.2])
    hover = [sc.vehicle.m * sc.vehicle.g, 0.0, 0.0, 0.0]
    for k in range(30):
        x = 0.1 * rng.standard_normal(12)
        if k in (10, 11, 20):
            xb, rb = x.copy(), ref.copy()
            if k == 20:
                rb[2] = bad
            else:
                xb[4 if k == 10 else 6] = bad
            before = _state_of(c)
            u = c.step(0.0, xb, rb)
            assert c.status == 1  # QUADLAB_BAD_INPUT
            np.testing.assert_allclose(u, hover, rtol=1e-6)
            assert np.array_equal(_state_of(c), before)
            w = c.mixer([bad, 0.0, 0.0, 0.0])
            assert c.mixer_status == 1 and np.all(np.isfinite(w))
            np.testing.assert_allclose(w, c.mixer(hover), rtol=1e-6)
            continue
        u = c.step(0.0, x, ref)
        assert c.status == 0 and np.all(np.isfinite(u))
        assert np.array_equal(u, clean.step(0.0, x, ref))
    assert np.all(np.isfinite(_state_of(c)))


def test_an_ignored_entry_may_be_anything(tmp_path):
    """The references of inactive loops are ignored (the docs): a NaN there is no error."""
    export_c(structured("ENU"), tmp_path)  # position loop on: ref[3], ref[4] are not read
    c = CController(tmp_path)
    u = c.step(0.0, np.zeros(12), [0.0, 0.0, 1.0, np.nan, np.nan, 0.0])
    assert c.status == 0 and np.all(np.isfinite(u))


def test_a_non_finite_command_is_refused_with_its_own_status(tmp_path):
    """A finite input whose command overflows (a state of 1e308) gives QUADLAB_BAD_OUTPUT."""
    export_c(structured("ENU"), tmp_path)
    c = CController(tmp_path)
    before = _state_of(c)
    x = np.zeros(12)
    x[4] = -1.7e308
    u = c.step(0.0, x, [0.0, 0.0, 1.7e308, 0.0, 0.0, 0.0])
    assert c.status == 2 and np.all(np.isfinite(u))
    assert np.array_equal(_state_of(c), before)


def _scenario_with(tmp_path, body):
    path = tmp_path / "s.toml"
    path.write_text('vehicle = "benigno2015"\nduration = 1.0\n' + body)
    return load_scenarios(path)[0]


def _tiny_b_vehicle(tmp_path):
    preset = (Path(__file__).resolve().parents[1] / "src" / "quadlab" / "presets"
              / "benigno2015.toml").read_text()
    lines = [ln for ln in preset.splitlines() if not ln.startswith(("b ", "w_max"))]
    (tmp_path / "v.toml").write_text("\n".join(lines + ["b = 1e-160", "w_max = inf"]) + "\n")
    return 'vehicle = { file = "v.toml" }\n'


@pytest.mark.parametrize("body, what", [
    ("[controller.gains.z]\nkp = 1e-320\n", "the z loop's kp"),
    ("[controller.gains.roll]\nki = 1e-40\n", "the roll loop's ki"),
    ("[controller.gains.z]\nkd = -1e-39\n", "the z loop's kd"),
    ("vehicle", "the inverse mixing matrix.s entry"),
])
def test_float_export_refuses_constants_beyond_a_float(tmp_path, capsys, body, what):
    if body == "vehicle":
        path = tmp_path / "s.toml"
        path.write_text(_tiny_b_vehicle(tmp_path) + "duration = 1.0\n")
        sc = load_scenarios(path)[0]
    else:
        sc = _scenario_with(tmp_path, body)
    with pytest.raises(ExportError, match=f"{what}.* outside the range of a float"):
        export_c(sc, tmp_path / "c", precision="float")
    export_c(sc, tmp_path / "d")  # double precision takes it
    subprocess.run([CC, *C_FLAGS, "-c", str(tmp_path / "d" / "quadlab_controller.c"), "-o",
                    str(tmp_path / "d.o")], check=True)
    assert main(["export", "c", str(tmp_path / "s.toml"), "--float", "--out",
                 str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err
    assert "outside the range of a float" in err and not (tmp_path / "e").exists()


def test_float_export_within_range_compiles_with_werror(tmp_path):
    sc = _scenario_with(tmp_path, "[controller.gains.z]\nkp = 1.2e-37\nki = 3e11\n")
    export_c(sc, tmp_path / "c", precision="float")
    subprocess.run([CC, *C_FLAGS, "-c", str(tmp_path / "c" / "quadlab_controller.c"), "-o",
                    str(tmp_path / "c.o")], check=True)


def test_an_out_name_too_long_is_an_input_error(tmp_path, capsys):
    out = tmp_path / ("x" * 300)
    assert main(["export", "c", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "internal error" not in err and "--out" in err and "too long" in err


def test_export_c_names_a_bad_argument(tmp_path):
    with pytest.raises(ExportError, match="scenario must be a quadlab.Scenario"):
        export_c("thesis", tmp_path)
    with pytest.raises(ExportError, match="out_dir must be a folder name"):
        export_c(load_scenarios("thesis")[0], 5)
