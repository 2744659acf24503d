"""The test toolchain is pinned: the README's test command and CI install the same pins, every
test tool is pinned exactly, the runtime dependencies are not, and the suite runs with them."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEST_COMMAND = re.compile(r"^python3 -m venv \.venv && \.venv/bin/pip install .*pytest$", re.M)


def _refresh_pins():
    spec = importlib.util.spec_from_file_location("refresh_pins",
                                                  ROOT / "scripts" / "refresh_pins.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _pins() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "test-constraints.txt").read_text(encoding="utf-8").splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        m = re.fullmatch(r"([a-z0-9-]+)==([A-Za-z0-9.+!-]+)", line)
        assert m, f"test-constraints.txt: {line!r} is not NAME==VERSION"
        pins[m.group(1)] = m.group(2)
    return pins


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def test_the_readme_and_ci_run_the_same_pinned_test_command():
    (readme,) = TEST_COMMAND.findall((ROOT / "README.md").read_text(encoding="utf-8"))
    (ci,) = TEST_COMMAND.findall((ROOT / ".ci" / "run").read_text(encoding="utf-8"))
    assert readme == ci
    assert "-c test-constraints.txt" in readme and '".[test]"' in readme
    assert "export CI=true" in (ROOT / ".ci" / "run").read_text(encoding="utf-8")


def test_every_test_tool_is_pinned_and_no_runtime_dependency_is():
    pins = _pins()
    tools = _refresh_pins().TOOLS
    assert set(tools) <= set(pins), set(tools) - set(pins)
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    runtime = {_normal(re.split(r"[<>=;\[ ]", d, maxsplit=1)[0]) for d in project["dependencies"]}
    assert not runtime & set(pins), "runtime dependencies keep their ranges, unpinned"
    # every tool of the test extra is in the extra (the pins constrain, they install nothing)
    extra = {_normal(re.split(r"[<>=;\[ ]", d, maxsplit=1)[0])
             for d in project["optional-dependencies"]["test"]}
    assert set(tools) <= extra


def test_the_pins_file_is_what_the_refresh_script_renders():
    module = _refresh_pins()
    pins = _pins()
    assert (ROOT / "test-constraints.txt").read_text(encoding="utf-8") == module.render(pins)
    assert not set(pins) & module.SHARED


@pytest.mark.parametrize("tool", _refresh_pins().TOOLS)
def test_the_installed_test_tools_are_the_pinned_ones(tool):
    installed = importlib.metadata.version(tool)
    assert installed == _pins()[tool], (
        f"{tool} {installed} is installed, test-constraints.txt pins {_pins()[tool]}: install "
        "the test tools with the README's command (pip install -c test-constraints.txt "
        "'.[test]')")


def test_install_hints_name_packages_pip_can_install():
    """No package index serves quadlab[lab]: the hints give the extras' own packages."""
    from quadlab._extras import extra_requirements, install_hint

    for extra in ("lab", "mpc", "sitl", "gym", "distributed"):
        assert extra_requirements(extra), extra
        assert install_hint(extra).startswith("pip install '") and f"'.[{extra}]'" in \
            install_hint(extra)
    source = "\n".join(p.read_text(encoding="utf-8")
                       for p in (ROOT / "src" / "quadlab").rglob("*.py"))
    assert "quadlab[" not in source
    used = set(re.findall(r"install_hint\([\"'](\w+)[\"']\)", source))
    assert used and all(extra_requirements(e) for e in used), used


def test_help_texts_name_the_manual_an_installed_quadlab_has(capsys):
    """--help points at `quadlab docs TOPIC`, not at files of the source tree, and every
    page it names is there (the wheel carries them: tests/test_cold_start.py)."""
    from quadlab import _manual
    from quadlab.cli import main

    source = "\n".join(p.read_text(encoding="utf-8")  # the package's docstring first
                       for p in sorted((ROOT / "src" / "quadlab" / "cli").glob("*.py")))
    named = set(re.findall(r"quadlab docs ([a-z-]+)", source))
    assert named and named <= set(_manual.pages()), named - set(_manual.pages())
    helps = re.findall(r'help="([^"]*)"', source) + re.findall(r'"""(.*?)"""', source, re.S)[1:]
    assert not [h for h in helps if "docs/" in h], "a --help names a file of the source tree"
    assert main(["docs"]) == 0
    listing = capsys.readouterr().out
    assert all(f"  {name} " in listing for name in _manual.pages())
    assert main(["docs", "reliability"]) == 0
    assert capsys.readouterr().out == (ROOT / "docs" / "reliability.md").read_text(
        encoding="utf-8")
    assert main(["docs", "nosuch"]) == 2
    assert "no page 'nosuch'" in capsys.readouterr().err


def test_a_missing_browser_skips_in_one_line_and_fails_under_ci(tmp_path):
    """Without chromium the browser tests skip with one line saying what to install; with
    CI=true (as .ci/run sets) they fail instead, so CI keeps running them."""
    import os
    import subprocess

    from conftest import browser_missing

    assert browser_missing(True, "/usr/bin/chromium", "/usr/bin/chromedriver") == ""
    line = browser_missing(False, None, "/usr/bin/chromedriver")
    assert "\n" not in line and "selenium" in line and "chromium" in line
    assert "apt-get install chromium chromium-driver" in line
    test = "tests/test_lab.py::test_the_page_in_a_browser_follows_a_new_gain"
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env["PATH"] = str(Path(sys.executable).parent)  # no chromium on it
    skipped = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider",
                              test], cwd=ROOT, env=env, capture_output=True, text=True)
    assert skipped.returncode == 0 and "1 skipped" in skipped.stdout, skipped.stdout[-1500:]
    assert "the browser tests need chromium, chromium-driver" in skipped.stdout
    failed = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                             test], cwd=ROOT, env={**env, "CI": "true"}, capture_output=True,
                            text=True)
    assert failed.returncode != 0 and "the browser tests need" in failed.stdout


def test_python_dash_m_quadlab_is_the_command():
    import subprocess

    done = subprocess.run([sys.executable, "-m", "quadlab", "docs", "nosuch"],
                          capture_output=True, text=True)
    assert done.returncode == 2 and "no page 'nosuch'" in done.stderr
