"""The engine's numba cache is relocatable, stamped with every source, and built ahead of time."""

import os
import shutil
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import pytest

import quadlab
from quadlab import _jitcache

PACKAGE = Path(quadlab.__file__).resolve().parent
ROOT = Path(__file__).resolve().parents[1]

# a subprocess that uses quadlab's locators for a package ROOT, imports MODULE from it, calls
# its f and prints the compiled functions of that package
_PROBE = textwrap.dedent("""
    import sys
    from pathlib import Path
    from numba.core import event
    from quadlab import _jitcache
    root = Path(sys.argv[1]).resolve()
    assert _jitcache.install_locators(root)
    compiled = []
    class L(event.Listener):
        def on_start(self, ev):
            compiled.append(ev.data["dispatcher"].py_func.__module__)
        def on_end(self, ev):
            pass
    event.register("numba:compile", L())
    sys.path.insert(0, str(root.parent))
    import importlib
    mod = importlib.import_module(root.name + ".mod")
    assert mod.f(2.0) == 4.0 + mod.helper.K
    print("COMPILED", sorted(set(m for m in compiled if m.startswith(root.name))))
""")


def _env():
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "NUMBA_DISABLE_JIT")}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def _probe(root):
    out = subprocess.run([sys.executable, "-c", _PROBE, str(root)], env=_env(),
                         capture_output=True, text=True, check=True).stdout
    line = next(x for x in out.splitlines() if x.startswith("COMPILED"))
    return eval(line[len("COMPILED"):])  # a list literal


def _synthetic(tmp_path, name="relpkg"):
    root = tmp_path / name
    root.mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "helper.py").write_text("K = 1.0\n")
    (root / "mod.py").write_text(textwrap.dedent("""
        from numba import njit
        from . import helper

        @njit(cache=True)
        def f(x):
            return x * x + helper.K
    """))
    return root


def test_quadlab_functions_are_stamped_with_the_sources_digest():
    from quadlab._engine import loop

    assert _jitcache.install_locators()  # the numba this project pins has the classes
    locator = loop.run_group._cache._impl.locator
    assert type(locator).__name__.startswith("Quadlab")
    assert locator.get_source_stamp() == _jitcache.source_stamp()
    assert _jitcache.sources_digest() in locator.get_source_stamp()


def test_locators_only_apply_inside_their_package(tmp_path):
    root = _synthetic(tmp_path)
    classes = _jitcache.make_locators(root)
    assert classes
    intree = next(c for c in classes if "InTree" in c.__name__)

    def g():
        pass

    assert intree.from_function(g, __file__) is None  # a file outside root
    loc = intree.from_function(g, str(root / "mod.py"))
    assert loc is not None
    assert loc.get_source_stamp() == _jitcache.source_stamp(root)
    assert loc.get_cache_path() == str(root / "__pycache__")


def test_a_cache_survives_copying_the_tree_with_new_times(tmp_path):
    root = _synthetic(tmp_path / "a")
    assert _probe(root) == ["relpkg.mod"]  # compiles and caches
    assert list((root / "__pycache__").glob("mod.f-*.nbi"))
    assert _probe(root) == []  # loads
    copy = tmp_path / "b" / "relpkg"
    shutil.copytree(root, copy)
    for p in copy.rglob("*.py"):
        os.utime(p, (1_000_000_000, 1_000_000_000))
    assert _probe(copy) == []  # another place, other times: still valid


def test_editing_another_module_makes_the_cache_stale(tmp_path):
    root = _synthetic(tmp_path)
    assert _probe(root) == ["relpkg.mod"]
    (root / "helper.py").write_text("K = 2.0\n")  # f's own file is unchanged
    assert _probe(root) == ["relpkg.mod"]


# the start of a subprocess that lists, in ``compiled``, every function numba compiles
_COMPILED_LISTENER = textwrap.dedent("""
    import sys
    from numba.core import event
    compiled = []
    class L(event.Listener):
        def on_start(self, ev):
            f = ev.data["dispatcher"].py_func
            compiled.append(f.__module__ + "." + f.__qualname__)
        def on_end(self, ev):
            pass
    event.register("numba:compile", L())
""")


@pytest.fixture(scope="module")
def wheel_site(tmp_path_factory):
    """quadlab built as a user's ``pip install .`` builds it (pip's isolated build
    environment: only ``[build-system] requires``, so the warm-up must work without the rest
    of quadlab's dependencies) and unpacked as an installation: its ``site`` folder.
    """
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src-tree"
    for name in ("pyproject.toml", "setup.py", "README.md", "MANIFEST.in"):
        src.mkdir(exist_ok=True)
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "docs", src / "docs")
    shutil.copytree(ROOT / "src", src / "src",
                    ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    env = _env()
    env.pop("QUADLAB_NO_WARMUP", None)
    env["PIP_CONSTRAINT"] = ""  # the build requirements' newest releases, as for a user
    t0 = time.perf_counter()
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-v", "-w",
                            str(tmp / "dist"), str(src)], env=env, capture_output=True,
                           text=True, timeout=1800)
    assert built.returncode == 0, built.stdout[-3000:] + built.stderr[-3000:]
    print(f"wheel built with the warm-up in {time.perf_counter() - t0:.0f} s")
    log = built.stdout + built.stderr
    assert "quadlab warm-up: warning" not in log, log[-3000:]
    for part in ("single", "python", "batch", "helpers", "envs"):
        assert f"compiled '{part}'" in log, (part, log[-3000:])
    (wheel,) = (tmp / "dist").glob("quadlab-*.whl")
    site = tmp / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    return site


def test_the_wheel_ships_the_engine_compiled_and_nothing_else(wheel_site):
    package = wheel_site / "quadlab"
    assert list((package / "_engine" / "__pycache__").glob("loop.run_group-*.nbi"))
    assert (package / "__pycache__" / "quadlab-sources.sha256").read_text().strip() == \
        _jitcache.sources_digest(package)
    assert not list(package.rglob("*.pyc"))
    assert not list(package.rglob("quadlab-cache.lock"))
    assert not (package / "_engine" / _jitcache.WARM_FAILED).exists()
    # the manual, for `quadlab docs`
    assert sorted(p.name for p in (package / "docs").glob("*.md")) == sorted(
        p.name for p in (ROOT / "docs").glob("*.md"))


def test_the_built_wheel_leaves_nothing_to_compile_for_simulate(wheel_site, tmp_path):
    """The real ``quadlab simulate --no-figures`` from the unpacked wheel compiles nothing,
    says nothing about compiling, and its first run is short."""
    for p in wheel_site.rglob("*.py"):  # as an installation from the wheel would
        os.utime(p, (1_000_000_000, 1_000_000_000))
    run = _COMPILED_LISTENER + textwrap.dedent("""
        import quadlab
        assert quadlab.__file__.startswith(sys.argv[1]), quadlab.__file__
        from quadlab.cli import main
        rc = main(["simulate", "--no-figures", "--out", sys.argv[2]])
        print("COMPILED", [c for c in compiled if c.startswith("quadlab")], rc)
    """)
    env = _env()
    env["PYTHONPATH"] = str(wheel_site)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", run, str(wheel_site), str(tmp_path / "out")],
                         env=env, capture_output=True, text=True, cwd=tmp_path)
    print(f"first run from the wheel: {time.perf_counter() - t0:.1f} s")
    assert "COMPILED [] 0" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]
    assert _jitcache.COMPILING_MESSAGE not in out.stderr


def test_the_wheels_cache_is_not_used_on_another_cpu(wheel_site):
    """numba keys a cached function by the CPU's name and features: on another CPU (here
    numba told to compile for the generic x86-64 model) the shipped machine code does not
    apply and the engine compiles there instead, giving the same numbers."""
    run = _COMPILED_LISTENER + textwrap.dedent("""
        from quadlab.simulation import ReferenceSchedule
        print("VALUE", list(ReferenceSchedule().at(0.0)))
        print("COMPILED", [c for c in compiled if c.startswith("quadlab")])
    """)
    env = _env()
    env["PYTHONPATH"] = str(wheel_site)
    here = subprocess.run([sys.executable, "-c", run], env=env, capture_output=True, text=True)
    assert "COMPILED []" in here.stdout, here.stdout + here.stderr[-2000:]
    env["NUMBA_CPU_NAME"] = "generic"
    other = subprocess.run([sys.executable, "-c", run], env=env, capture_output=True,
                           text=True)
    assert "COMPILED []" not in other.stdout and "COMPILED ['quadlab" in other.stdout, (
        other.stdout + other.stderr[-2000:])
    value = [ln for ln in here.stdout.splitlines() if ln.startswith("VALUE")]
    assert value == [ln for ln in other.stdout.splitlines() if ln.startswith("VALUE")]


def test_the_wheel_covers_the_environments(wheel_site):
    """The build compiled the environments' stepping through ``quadlab.envs.core``, without
    gymnasium (absent from the build environment): a vector environment's step from the
    wheel compiles nothing."""
    pytest.importorskip("gymnasium")
    assert list((wheel_site / "quadlab" / "_engine" / "__pycache__").glob(
        "step.step_members-*.nbi"))
    run = _COMPILED_LISTENER + textwrap.dedent("""
        import gymnasium
        import numpy as np
        import quadlab.envs
        assert quadlab.envs.__file__.startswith(sys.argv[1]), quadlab.envs.__file__
        envs = gymnasium.make_vec("quadlab/Hover-v0", num_envs=17,
                                  vectorization_mode="vector_entry_point")
        envs.reset(seed=0)
        envs.step(np.zeros((17, 4), dtype=np.float32))
        print("COMPILED", [c for c in compiled if c.startswith("quadlab._engine.step")])
    """)
    env = _env()
    env["PYTHONPATH"] = str(wheel_site)
    out = subprocess.run([sys.executable, "-c", run, str(wheel_site)], env=env,
                         capture_output=True, text=True, cwd=wheel_site)
    assert "COMPILED []" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]


def test_a_failed_warm_up_part_is_recorded_for_the_first_run(tmp_path):
    """pip hides a build's output: a part that fails is written beside the engine, and the
    first run that compiles says why."""
    copy = tmp_path / "site" / "quadlab"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    block = tmp_path / "block"
    block.mkdir()
    (block / "pydantic.py").write_text("raise ImportError('no pydantic in this build')\n")
    env = _env()
    env["PYTHONPATH"] = str(block)
    warm = subprocess.run([sys.executable, str(copy / "_warm.py"), str(copy),
                           "helpers"], env=env, capture_output=True, text=True)
    assert warm.returncode == 1, warm.stderr
    recorded = _jitcache.warm_failure(copy)
    assert "'helpers' failed (ImportError: no pydantic in this build)" in recorded


def test_the_parallel_warm_up_runs_every_part_once():
    from quadlab import _warm as warm

    parts = [p for group in warm.GROUPS for p in group]
    assert sorted(parts) == sorted(warm.PARTS)


DTYPES = "float64 float32 int64 int32 int16 int8 uint64 uint32 uint16 uint8".split()


def test_concurrent_saves_into_one_cache_keep_every_entry(tmp_path):
    """Two processes compile different specialisations of one function at once (1-d and
    2-d arrays of ten dtypes each) into one cache: with quadlab's save lock the index keeps
    all twenty, and a third process loads each with its own machine code, compiling none."""
    root = _synthetic(tmp_path)
    compile_ = textwrap.dedent("""
        import importlib, sys
        from pathlib import Path
        import numpy as np
        from quadlab import _jitcache
        root = Path(sys.argv[1]).resolve()
        assert _jitcache.install_locators(root) and _jitcache.install_save_lock()
        sys.path.insert(0, str(root.parent))
        mod = importlib.import_module(root.name + ".mod")
        for dtype in sys.argv[3].split():
            mod.f(np.full((1,) * int(sys.argv[2]), 3, dtype=dtype))
    """)
    procs = [subprocess.Popen([sys.executable, "-c", compile_, str(root), ndim,
                               " ".join(DTYPES)], env=_env()) for ndim in ("1", "2")]
    assert [p.wait(timeout=600) for p in procs] == [0, 0]
    load = _COMPILED_LISTENER + textwrap.dedent("""
        import importlib
        from pathlib import Path
        import numpy as np
        from quadlab import _jitcache
        root = Path(sys.argv[1]).resolve()
        assert _jitcache.install_locators(root)
        sys.path.insert(0, str(root.parent))
        mod = importlib.import_module(root.name + ".mod")
        for ndim in (1, 2):
            for dtype in sys.argv[2].split():
                r = mod.f(np.full((2,) * ndim, 3, dtype=dtype))
                assert r.shape == (2,) * ndim and (r == 10).all(), (ndim, dtype, r)
        print("COMPILED", compiled)
    """)
    out = subprocess.run([sys.executable, "-c", load, str(root), " ".join(DTYPES)],
                         env=_env(), capture_output=True, text=True)
    assert "COMPILED []" in out.stdout, out.stdout + out.stderr[-2000:]


@pytest.fixture
def announcer():
    """A fresh compile announcer writing into a buffer: ``(listener, buffer)``."""
    import io

    from numba.core import event

    buf = io.StringIO()
    saved = _jitcache._announcer
    _jitcache._announcer = None
    try:
        _jitcache.announce_compilation(buf)
        assert _jitcache._announcer is not None
        yield _jitcache._announcer, buf
    finally:
        if _jitcache._announcer is not None and _jitcache._announcer is not saved:
            event.unregister("numba:compile", _jitcache._announcer)
        _jitcache._announcer = saved


def _compile_event(module, status):
    from numba.core import event

    dispatcher = type("D", (), {"py_func": type("F", (), {"__module__": module})()})()
    return event.Event("numba:compile", status, data={"dispatcher": dispatcher})


def test_a_compilation_of_quadlab_is_announced_once(announcer):
    from numba.core.event import EventStatus

    listener, buf = announcer
    listener.on_start(_compile_event("numpy.foo", EventStatus.START))
    assert buf.getvalue() == ""
    for _ in range(2):
        listener.on_start(_compile_event("quadlab._engine.loop", EventStatus.START))
        time.sleep(0.05)
        listener.on_end(_compile_event("quadlab._engine.loop", EventStatus.END))
    assert buf.getvalue() == _jitcache.COMPILING_MESSAGE + "\n"
    assert 0.1 <= listener.seconds < 5  # the real time spent compiling
    listener.report()  # at exit
    assert buf.getvalue().splitlines()[1] == _jitcache.COMPILED_MESSAGE.format(
        seconds=listener.seconds)


def test_a_forked_worker_that_compiles_says_nothing(announcer, monkeypatch):
    from numba.core.event import EventStatus

    listener, buf = announcer
    parent = os.getpid()
    monkeypatch.setattr(os, "getpid", lambda: parent + 1)  # in a forked child
    listener.on_start(_compile_event("quadlab.frames", EventStatus.START))
    listener.report()
    assert buf.getvalue() == ""


@pytest.mark.parametrize("missing", ["CacheImpl", "InTreeCacheLocator"])
def test_another_numba_falls_back_silently(monkeypatch, tmp_path, missing):
    from numba.core import caching

    for name in (missing, "_" + missing):
        monkeypatch.delattr(caching, name, raising=False)
    assert not _jitcache.install_locators(_synthetic(tmp_path))
