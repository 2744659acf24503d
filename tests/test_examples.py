"""Every file in ``examples/`` runs in a test, the way its docs say (studies with few samples).

``RUN`` maps each example to the command its docs show (the README or docs/*.md; an example no
page shows is run as ``quadlab simulate FILE``, which its header says); ``ELSEWHERE`` names
the test that already exercises a script or data file the way its docs say, and the test
checks that that test names the file. A new file in ``examples/`` that is in neither fails
``test_every_example_is_exercised``: add it to one of them.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from quadlab.cli import main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

#: example -> the quadlab command its docs give (``{out}``: a fresh output folder), with the
#: sample counts cut for a test (``--samples 4``) and ``--no-figures`` added
RUN: dict[str, list[str]] = {
    "circle_se3.toml": ["simulate", "examples/circle_se3.toml", "--no-figures", "--out", "{out}"],
    "derivative_on_measurement.toml": ["simulate", "examples/derivative_on_measurement.toml",
                                       "--no-figures", "--out", "{out}"],
    "pidnn_mismatch.toml": ["simulate", "examples/pidnn_mismatch.toml", "--no-figures",
                            "--out", "{out}"],
    "takeoff_landing.toml": ["simulate", "examples/takeoff_landing.toml", "--no-figures",
                             "--out", "{out}"],
    "thesis_ned.toml": ["simulate", "examples/thesis_ned.toml", "--no-figures", "--out", "{out}"],
    "upset_recovery_se3.toml": ["simulate", "examples/upset_recovery_se3.toml", "--no-figures",
                                "--out", "{out}"],
    "waypoints.toml": ["simulate", "examples/waypoints.toml", "--no-figures", "--out", "{out}"],
    "position_ekf.toml": ["simulate", "examples/position_ekf.toml", "--no-figures", "--out",
                          "{out}"],
    "gps_dropout.toml": ["simulate", "examples/gps_dropout.toml", "--no-figures", "--out",
                         "{out}"],
    "motor_log.csv": ["identify", "motor", "examples/motor_log.csv", "--vehicle", "benigno2015",
                      "--out", "{out}/identified.toml"],
    "vehicle_log.csv": ["identify", "vehicle", "examples/vehicle_log.csv", "--vehicle",
                        "benigno2015", "--out", "{out}/identified-vehicle.toml"],
    "studies/mass_inertia_mc.toml": ["montecarlo", "examples/studies/mass_inertia_mc.toml",
                                     "--samples", "4", "--no-figures", "--out", "{out}"],
    "studies/gusty_position.toml": ["montecarlo", "examples/studies/gusty_position.toml",
                                    "--samples", "4", "--no-figures", "--out", "{out}"],
    "studies/pidnn_mc_nn.toml": ["montecarlo", "examples/studies/pidnn_mc_nn.toml",
                                 "--samples", "4", "--no-figures", "--out", "{out}"],
    "studies/pidnn_mc_pid.toml": ["montecarlo", "examples/studies/pidnn_mc_pid.toml",
                                  "--samples", "4", "--no-figures", "--out", "{out}"],
    "studies/roll_gain_sweep.toml": ["sweep", "examples/studies/roll_gain_sweep.toml",
                                     "--no-figures", "--out", "{out}"],
    "iris_px4.toml": ["simulate", "examples/iris_px4.toml", "--no-figures", "--out", "{out}"],
    "rotor_failure.toml": ["simulate", "examples/rotor_failure.toml", "--no-figures", "--out",
                           "{out}"],
    "studies/rotor_failure_study.toml": ["sweep", "examples/studies/rotor_failure_study.toml",
                                         "--no-figures", "--out", "{out}"],
}

#: scripts run as their docstring says (``python examples/NAME``), from the repository root
SCRIPTS: dict[str, list[str]] = {
    "custom_controller.py": [],
}

#: example -> (test file, test function) that runs it the way its docs say
ELSEWHERE: dict[str, tuple[str, str]] = {
    # writes examples/motor_log.csv itself: the test runs its main() into a temporary file
    # and compares it with the shipped log byte for byte
    "make_motor_log.py": ("test_identify.py", "test_shipped_example_log_is_what_its_script_writes"),
    # writes examples/vehicle_log.csv itself (quadlab's plant): compared byte for byte
    "make_vehicle_log.py": ("test_identify_vehicle.py",
                            "test_shipped_example_log_is_what_its_script_writes"),
    # needs the bridge on the other end: docs/export.md's pair of commands, run as
    # processes over loopback
    "mavlink_autopilot.py": ("test_sitl.py", "test_documented_sitl_commands_run_together"),
}


def _examples() -> list[str]:
    return sorted(p.relative_to(EXAMPLES).as_posix() for p in EXAMPLES.rglob("*")
                  if p.is_file() and "__pycache__" not in p.parts)


def test_every_example_is_exercised():
    listed = set(RUN) | set(SCRIPTS) | set(ELSEWHERE)
    missing = sorted(set(_examples()) - listed)
    assert not missing, (f"examples not run by any test: {missing}; add each to RUN, SCRIPTS "
                         "or ELSEWHERE in tests/test_examples.py")
    assert not sorted(listed - set(_examples())), "listed examples that no longer exist"


@pytest.mark.parametrize("name", sorted(ELSEWHERE))
def test_the_test_that_runs_an_example_exists_and_names_it(name):
    file, function = ELSEWHERE[name]
    source = (ROOT / "tests" / file).read_text(encoding="utf-8")
    tree = ast.parse(source)
    (node,) = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == function]
    body = ast.get_source_segment(source, node)
    # the function names the file itself, or runs the commands of a page that names it
    pages = [ROOT / "docs" / page for page in re.findall(r'"(\w+\.md)"', body)]
    assert name in body or any(name in page.read_text(encoding="utf-8") for page in pages), (
        function, name)


@pytest.mark.parametrize("name", sorted(RUN))
def test_example_runs_as_documented(name, tmp_path, monkeypatch, capsys):
    (tmp_path / "examples").symlink_to(EXAMPLES)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    args = [a.replace("{out}", str(out)) for a in RUN[name]]
    code = main(args)
    cap = capsys.readouterr()
    assert code == 0, (args, cap.err[-2000:])
    assert out.exists() and any(out.iterdir()) if out.is_dir() else out.exists()
    if args[0] in ("montecarlo", "sweep"):
        summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        assert summary  # the study's members flew and were summarised


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_script_runs_as_its_docstring_says(name, tmp_path):
    script = EXAMPLES / name
    assert f"python examples/{name}" in script.read_text(encoding="utf-8")
    done = subprocess.run([sys.executable, f"examples/{name}", *SCRIPTS[name]], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
