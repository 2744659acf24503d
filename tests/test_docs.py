"""Docstring examples run as tests."""

import doctest

import pytest

import quadlab.controllers.lqr
import quadlab.controllers.pid
import quadlab.linear
import quadlab.metrics
import quadlab.mixer
import quadlab.model
import quadlab.vehicle


@pytest.mark.parametrize(
    "module",
    [quadlab, quadlab.vehicle, quadlab.model, quadlab.linear, quadlab.metrics, quadlab.mixer,
     quadlab.controllers.pid, quadlab.controllers.lqr],
)
def test_docstring_examples(module):
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0
    assert result.failed == 0


def _python_blocks(path):
    import re
    from pathlib import Path

    text = Path(path).read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_python_examples_run(capsys):
    from pathlib import Path

    readme = Path(__file__).resolve().parents[1] / "README.md"
    blocks = _python_blocks(readme)
    assert blocks
    for code in blocks:
        exec(compile(code, str(readme), "exec"), {})
    assert "x/U3" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["batch.md", "outcomes.md", "identification.md", "analysis.md",
                                  "controllers.md"])
def test_docs_python_examples_run(name, capsys):
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "docs" / name
    blocks = _python_blocks(path)
    assert blocks
    for code in blocks:
        exec(compile(code, str(path), "exec"), {})
    assert capsys.readouterr().out


def test_simulation_benchmark_runs(capsys):
    """The benchmark script keeps working (its numbers are not asserted: no timed tests)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_sim.py"
    spec = importlib.util.spec_from_file_location("bench_sim", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main(["--repeat", "2"])
    out = capsys.readouterr().out
    assert "solve_ivp" in out and "speed-up" in out


def _bench(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    import sys

    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_engine_benchmark_runs_against_its_c_loop(capsys):
    """bench_engine.py as the README shows it, tiny (numbers not asserted; the C loop's
    final states must equal quadlab's, which it prints)."""
    _bench("bench_engine").main(["--no-cold", "--batch", "32", "--repeat", "2",
                                 "--batch-repeat", "1"])
    out = capsys.readouterr().out
    assert "quadlab/C" in out and "single flight" in out


def test_controller_study_benchmark_runs(capsys):
    _bench("bench_controllers").main(["--samples", "16", "--repeat", "1"])
    out = capsys.readouterr().out
    assert "x PID" in out and "lqr" in out and "16/16" in out


def test_the_readme_module_map_matches_the_tree():
    """Every module of src/quadlab appears in the README's module map, and nothing else."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    text = (root / "README.md").read_text(encoding="utf-8")
    block = text.split("## Module map", 1)[1].split("```text", 1)[1].split("```", 1)[0]
    listed, folder = set(), ""
    for line in block.splitlines()[1:]:
        m = re.match(r"^([│ ]*)[├└]── (\S+)", line)
        if not m:
            continue
        depth, name = len(m.group(1)) // 4, m.group(2)
        if name.endswith("/"):
            folder = name
        else:
            listed.add((folder if depth else "") + name)
    actual = {p.relative_to(root / "src" / "quadlab").as_posix()
              for p in (root / "src" / "quadlab").rglob("*.py")}
    assert actual - listed == set(), "modules missing from the README's module map"
    assert listed - actual == set(), "the module map lists modules that do not exist"


def test_the_namespace_loads_its_heavier_parts_on_use_and_names_a_missing_one():
    import quadlab
    from quadlab.studies.run import run_study
    from quadlab.tuning import tune

    assert quadlab.tune is tune and quadlab.run_study is run_study
    assert set(quadlab.__all__) <= set(dir(quadlab)) | set(quadlab._LAZY)
    with pytest.raises(AttributeError, match="no attribute 'simulat'"):
        quadlab.simulat  # noqa: B018
