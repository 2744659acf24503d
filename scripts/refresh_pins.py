"""Refresh ``test-constraints.txt``: the pinned versions of the test and lint tools.

The README's test command and ``.ci/run`` install ``.[test]`` with ``-c test-constraints.txt``,
so a new release of a test tool (a mypy that reports new errors, a pytest that changes
collection) cannot turn the suite red on a fresh machine. The runtime dependencies keep the
ranges of ``pyproject.toml``: users install quadlab into their own environments.

Run it from the repository root, then run the suite and commit the file when it passes::

    python3 scripts/refresh_pins.py

It installs the newest releases of the tools (``TOOLS``) into a temporary virtual environment
and pins them and the packages they pull in, except ``SHARED``: packages the runtime
dependencies need as well, which stay free so that the pins never fight the runtime ranges.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

#: the test and lint tools of the ``test`` extra (the rest of the extra are quadlab's own
#: optional dependencies, exercised by the suite at the newest versions their ranges allow)
TOOLS = ("pytest", "hypothesis", "ruff", "mypy", "selenium")
#: dependencies of the tools that quadlab's runtime dependencies share: left unpinned
SHARED = {"packaging", "typing-extensions", "urllib3", "certifi", "idna", "attrs", "h11",
          "sniffio", "pip", "setuptools", "wheel"}
OUT = Path(__file__).resolve().parent.parent / "test-constraints.txt"
HEADER = """\
# Pinned test and lint tools (pip constraints): the README's test command and .ci/run install
# the test extra with `-c test-constraints.txt`. Refresh with `python3 scripts/refresh_pins.py`
# (the newest releases, then run the suite); runtime dependencies keep pyproject's ranges.
"""


def _normal(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def pins(python: str) -> dict[str, str]:
    """``{name: version}`` of every distribution installed for ``python`` but ``SHARED``."""
    listed = subprocess.run([python, "-m", "pip", "list", "--format=json"], check=True,
                            capture_output=True, text=True).stdout
    return {_normal(d["name"]): d["version"] for d in json.loads(listed)
            if _normal(d["name"]) not in SHARED}


def render(found: dict[str, str]) -> str:
    """The constraints file's text for ``found``."""
    return HEADER + "".join(f"{name}=={found[name]}\n" for name in sorted(found))


def main() -> int:
    """Write the file from a fresh environment with the newest tools."""
    with tempfile.TemporaryDirectory(prefix="quadlab-pins-") as tmp:
        venv = Path(tmp) / "venv"
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        python = str(venv / "bin" / "python")
        subprocess.run([python, "-m", "pip", "install", "-q", "--upgrade", *TOOLS], check=True)
        OUT.write_text(render(pins(python)))
    print(f"wrote {OUT.name}; now run the suite with it and commit it when it passes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
