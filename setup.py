"""Build hook: compile the simulation engine ahead of time into the wheel.

Everything else about the package is in ``pyproject.toml``. After setuptools copies the
sources into the build tree, ``build_py`` copies the manual (``docs/*.md``, read by
``quadlab docs``) into ``quadlab/docs`` and runs ``quadlab/_warm.py`` on that tree in
a subprocess, so that the wheel (and the installation) carries numba's cache of the
engine for this machine and the first run loads it instead of compiling for half a
minute. Best effort: if the warm-up fails, the build goes on with a warning and the
engine compiles on first use, as without this hook. Skipped for editable installs (the
engine compiles on first use there) and when ``QUADLAB_NO_WARMUP=1``.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py


class build_py_warm(build_py):  # noqa: N801 - setuptools' command naming
    """``build_py``, then the engine's warm-up in the build tree."""

    def run(self) -> None:
        """Copy the sources and the manual, then warm the engine's cache in the build tree."""
        super().run()
        if getattr(self, "editable_mode", False) or self.dry_run:
            return
        manual = Path(__file__).resolve().parent / "docs"
        if manual.is_dir():  # the manual, for `quadlab docs` in an installation
            target = Path(self.build_lib) / "quadlab" / "docs"
            target.mkdir(parents=True, exist_ok=True)
            for page in manual.glob("*.md"):
                shutil.copyfile(page, target / page.name)
        if os.environ.get("QUADLAB_NO_WARMUP") == "1":
            print("quadlab: QUADLAB_NO_WARMUP=1: the engine will compile on first use")
            return
        package = Path(self.build_lib).resolve() / "quadlab"
        script = package / "_warm.py"
        if not script.exists():
            return
        env = {k: v for k, v in os.environ.items()
               if k not in ("NUMBA_CACHE_DIR", "NUMBA_DISABLE_JIT")}
        env["PYTHONDONTWRITEBYTECODE"] = "1"  # ship numba's cache, not stray .pyc files
        print("quadlab: compiling the simulation engine ahead of time (about a minute)",
              flush=True)
        try:
            done = subprocess.run([sys.executable, str(script), str(package)], env=env,
                                  cwd=str(package.parent), timeout=1800, check=False)
            failed = done.returncode
        except (OSError, subprocess.SubprocessError) as exc:
            failed = f"{type(exc).__name__}: {exc}"
        if failed:
            print(f"quadlab: warning: the engine's warm-up did not finish ({failed}); the "
                  "engine compiles on first use instead", file=sys.stderr)


setup(cmdclass={"build_py": build_py_warm})
