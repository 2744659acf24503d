"""The package type-checks: mypy with the [tool.mypy] configuration of pyproject.toml (strict
on the public modules, the default elsewhere) reports no error."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# the public API, checked with the strict flags (pyproject.toml, [[tool.mypy.overrides]])
PUBLIC = ("quadlab.vehicle", "quadlab.frames", "quadlab.units", "quadlab.errors",
          "quadlab.limits", "quadlab.metrics", "quadlab.linear", "quadlab.mixer", "quadlab.trim",
          "quadlab.config.*", "quadlab.simulation.*", "quadlab.controllers.base",
          "quadlab.controllers.pid", "quadlab.controllers.cascade", "quadlab.outputs")
STRICT_FLAGS = ("disallow_untyped_defs", "disallow_incomplete_defs", "disallow_untyped_calls",
                "disallow_any_generics", "check_untyped_defs", "warn_return_any")


def _mypy_config() -> dict:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["mypy"]


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None,
                    reason="mypy is not installed (it is part of the test extra)")
def test_mypy_reports_no_error():
    # the default cache (.mypy_cache, which mypy keeps out of git) makes a re-run take seconds
    proc = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, f"mypy failed:\n{proc.stdout}\n{proc.stderr}"
    assert "Success: no issues found" in proc.stdout


def test_public_modules_are_checked_strictly():
    config = _mypy_config()
    # `strict = true` inside an override would switch strict mode on for every module
    assert "strict" not in config
    assert config["files"] == ["src/quadlab"]
    strict = [o for o in config["overrides"] if o.get("disallow_untyped_defs")]
    assert len(strict) == 1 and all("strict" not in o for o in config["overrides"])
    assert set(PUBLIC) <= set(strict[0]["module"])
    assert all(strict[0].get(flag) is True for flag in STRICT_FLAGS)
    # the modules whose errors are ignored for now are not public ones
    ignored = {m for o in config["overrides"] if o.get("ignore_errors") for m in o["module"]}
    assert not ignored & set(PUBLIC)
