"""Compile the engine ahead of time into a quadlab tree's numba cache (run at build time).

``python warm.py PACKAGE_DIR [PART ...]`` imports quadlab from ``PACKAGE_DIR`` (the
``quadlab`` folder of a build tree) without running its ``__init__`` (so only numpy and
numba are needed, not the rest of quadlab's dependencies), then runs tiny simulations
through the same Python entry points as a real run, so that numba compiles the engine's
compiled functions with exactly the argument types the runtime passes and stores them in
``__pycache__`` beside the modules (through quadlab's cache locators, stamped with the
sources' digest so that they stay valid when the tree is copied or installed).

PARTS: ``single`` (``simulate_loop`` with a built-in controller: what ``quadlab
simulate`` runs), ``python`` (a Python controller's run), ``batch`` (``simulate_batch``),
``helpers`` (reference evaluation and one integration step); default: all.

Without PARTS, the parts run in two processes at once (``GROUPS``: ``single`` beside the
rest, about the same compile time each), unless ``QUADLAB_WARM_JOBS=1`` or the machine has
one core; numba's cache saves hold a lock meanwhile (``_jitcache.install_save_lock``).

Best effort: a part that fails prints a warning and the others still run; the exit status
is the number of failed parts, and what failed is written to ``_jitcache.WARM_FAILED``
beside this file, so that the first run that compiles says why (pip hides a build's output).
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

PARTS = ("single", "python", "batch", "helpers", "envs")
#: the parts of each process of a parallel warm-up (about 55 s and 60 s of CPU on 2026's
#: 2-core machines)
GROUPS = (("single",), ("python", "batch", "helpers", "envs"))


def _import_engine(package_dir: Path) -> None:
    """Make ``quadlab`` importable from ``package_dir`` without executing its ``__init__``."""
    package_dir = package_dir.resolve()
    spec = importlib.util.spec_from_file_location(
        "quadlab", package_dir / "__init__.py", submodule_search_locations=[str(package_dir)])
    assert spec is not None
    sys.modules["quadlab"] = importlib.util.module_from_spec(spec)  # not executed
    from quadlab import _jitcache

    _jitcache.install_locators(package_dir)
    _jitcache.install_save_lock()
    _jitcache.refresh(package_dir)  # a build tree reused after an edit: start clean


def _single() -> None:
    from quadlab.controllers.cascade import thesis_gains
    from quadlab.simulation import ReferenceSchedule, SimConfig, simulate_loop
    from quadlab.vehicle import Vehicle

    v = Vehicle.preset("benigno2015")
    config = SimConfig(duration=0.05)
    refs = ReferenceSchedule(initial=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), steps={"z": [(0.01, 1.0)]})
    simulate_loop(v, thesis_gains("ENU", h=1.0 / config.control_hz), refs, config=config)


def _python() -> None:
    import numpy as np

    from quadlab.simulation import SimConfig, simulate_loop
    from quadlab.vehicle import Vehicle

    v = Vehicle.preset("benigno2015")
    hover = v.m * v.g

    class _Hover:
        def reset(self) -> None:
            pass

        def step(self, t: float, x: object, reference: object) -> np.ndarray:
            return np.array([hover, 0.0, 0.0, 0.0])

    simulate_loop(v, _Hover(), config=SimConfig(duration=0.05))


def _batch() -> None:
    from quadlab.controllers.cascade import thesis_gains
    from quadlab.simulation import BatchMember, SimConfig, simulate_batch
    from quadlab.vehicle import Vehicle

    v = Vehicle.preset("benigno2015")
    config = SimConfig(duration=0.05)
    gains = thesis_gains("ENU", h=1.0 / config.control_hz)
    simulate_batch([BatchMember(v, gains), BatchMember(v, gains)], config=config)


def _helpers() -> None:
    from quadlab.simulation import ReferenceSchedule

    ReferenceSchedule().at(0.0)


def _envs() -> None:
    """The Gymnasium environments' stepping (``_engine/step.py``), through ``envs.core``, which
    needs no gymnasium (absent from the build environment): its package is registered
    without running its ``__init__``, as :func:`_import_engine` does for quadlab's.
    """
    import numpy as np

    package = sys.modules["quadlab"]
    folder = Path(package.__path__[0]) / "envs"
    spec = importlib.util.spec_from_file_location(
        "quadlab.envs", folder / "__init__.py", submodule_search_locations=[str(folder)])
    assert spec is not None
    sys.modules.setdefault("quadlab.envs", importlib.util.module_from_spec(spec))
    from quadlab.envs.config import env_config
    from quadlab.envs.core import EnvCore

    for task in ("hover", "track"):
        for action in ("U", "rates", "rotors"):
            for n in (1, 17):  # one group of 16 lanes steps serially, several in parallel
                core = EnvCore(env_config(task, action=action), n)
                core.seed_members(0)
                core.reset(np.ones(n, dtype=bool))
                core.step(np.zeros((n, 4)))


def _run_parts(parts: list[str]) -> list[str]:
    """Warm ``parts`` in this process; the failures, one line each."""
    failures = []
    for part in parts:
        t0 = time.perf_counter()
        try:
            globals()[f"_{part}"]()
        except Exception as exc:  # noqa: BLE001 - best effort: the runtime compiles it
            failures.append(f"'{part}' failed ({type(exc).__name__}: {exc})")
            print(f"quadlab warm-up: warning: {failures[-1]}; it will compile on first use",
                  file=sys.stderr)
        else:
            print(f"quadlab warm-up: compiled '{part}' in {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr)
    return failures


def _run_groups(package_dir: Path) -> list[str]:
    """Warm every part, each of ``GROUPS`` in its own process at once; the failures."""
    env = {**os.environ, "QUADLAB_WARM_CHILD": "1"}
    procs = [subprocess.Popen([sys.executable, __file__, str(package_dir), *group], env=env,
                              stderr=subprocess.PIPE, text=True) for group in GROUPS]
    failures = []
    for group, proc in zip(GROUPS, procs):
        _, err = proc.communicate()
        sys.stderr.write(err)
        lines = [ln.split("warning: ", 1)[1].split("; it will", 1)[0]
                 for ln in err.splitlines() if ln.startswith("quadlab warm-up: warning: '")]
        if proc.returncode and not lines:  # died without saying which part
            lines = [f"{', '.join(group)}: exit status {proc.returncode}: {err.strip()[-300:]}"]
        failures += lines
    return failures


def main(argv: list[str]) -> int:
    """Warm the parts named in ``argv[1:]`` for the package in ``argv[0]``."""
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    os.environ.pop("NUMBA_DISABLE_JIT", None)
    os.environ.pop("NUMBA_CACHE_DIR", None)  # into the tree, beside the modules
    package_dir = Path(argv[0]).resolve()
    _import_engine(package_dir)
    from quadlab import _jitcache

    record = package_dir / "_engine" / _jitcache.WARM_FAILED
    parallel = (not argv[1:] and os.environ.get("QUADLAB_WARM_JOBS") != "1"
                and (os.cpu_count() or 1) > 1)
    if parallel:
        record.unlink(missing_ok=True)
        failures = _run_groups(package_dir)
    else:
        failures = _run_parts(argv[1:] or list(PARTS))
    if os.environ.get("QUADLAB_WARM_CHILD") == "1":
        return len(failures)  # a process of a parallel warm-up: its parent records and stamps
    try:
        if failures:
            record.write_text("; ".join(failures) + "\n", encoding="utf-8")
        else:
            record.unlink(missing_ok=True)
        _jitcache.remove_locks(package_dir)
        _jitcache.write_stamp(package_dir)
    except OSError as exc:
        print(f"quadlab warm-up: warning: cannot write the sources stamp ({exc})",
              file=sys.stderr)
    return len(failures)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
