"""The engine's numba cache is relocatable, stamped with every source, and built ahead of time."""

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import quadlab
from quadlab import _jitcache

PACKAGE = Path(quadlab.__file__).resolve().parent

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


def test_the_build_warm_up_leaves_nothing_to_compile_for_simulate(tmp_path):
    """warm.py on a copy of the package (what setup.py runs on the build tree), then the
    real ``quadlab simulate --no-figures`` from that copy compiles nothing.
    """
    copy = tmp_path / "site" / "quadlab"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    warm = subprocess.run([sys.executable, str(copy / "_warm.py"), str(copy),
                           "single"], env=_env(), capture_output=True, text=True)
    assert warm.returncode == 0, warm.stderr
    assert list((copy / "_engine" / "__pycache__").glob("loop.run_group-*.nbi"))
    assert (copy / "__pycache__" / "quadlab-sources.sha256").read_text().strip() == \
        _jitcache.sources_digest(copy)
    assert not list(copy.rglob("*.pyc"))
    for p in copy.rglob("*.py"):  # as an installation from the wheel would
        os.utime(p, (1_000_000_000, 1_000_000_000))
    run = _COMPILED_LISTENER + textwrap.dedent("""
        import quadlab
        assert quadlab.__file__.startswith(sys.argv[1]), quadlab.__file__
        from quadlab.cli import main
        rc = main(["simulate", "--no-figures", "--out", sys.argv[2]])
        print("COMPILED", [c for c in compiled if c.startswith("quadlab")], rc)
    """)
    env = _env()
    env["PYTHONPATH"] = str(copy.parent)
    out = subprocess.run([sys.executable, "-c", run, str(copy), str(tmp_path / "out")],
                         env=env, capture_output=True, text=True, cwd=tmp_path)
    assert "COMPILED [] 0" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]
    assert _jitcache.COMPILING_MESSAGE not in out.stderr


def test_the_build_warm_up_covers_the_environments_without_gymnasium(tmp_path):
    """The ``envs`` part of warm.py compiles the environments' stepping through
    ``quadlab.envs.core`` with gymnasium blocked (the build environment has none), and a
    vector environment's step from that copy then compiles nothing."""
    pytest.importorskip("gymnasium")
    copy = tmp_path / "site" / "quadlab"
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    block = tmp_path / "block"
    block.mkdir()
    (block / "gymnasium.py").write_text("raise ImportError('no gymnasium in a build')\n")
    env = _env()
    env["PYTHONPATH"] = str(block)
    warm = subprocess.run([sys.executable, str(copy / "_warm.py"), str(copy),
                           "envs"], env=env, capture_output=True, text=True)
    assert warm.returncode == 0 and "compiled 'envs'" in warm.stderr, warm.stderr
    assert list((copy / "_engine" / "__pycache__").glob("step.step_members-*.nbi"))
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
    env["PYTHONPATH"] = str(copy.parent)
    out = subprocess.run([sys.executable, "-c", run, str(copy)], env=env,
                         capture_output=True, text=True, cwd=tmp_path)
    assert "COMPILED []" in out.stdout, out.stdout[-2000:] + out.stderr[-2000:]


def test_a_compilation_of_quadlab_is_announced_once():
    import io

    from numba.core import event

    buf = io.StringIO()
    saved = _jitcache._announcer
    _jitcache._announcer = None
    try:
        _jitcache.announce_compilation(buf)
        listener = _jitcache._announcer
        assert listener is not None

        class _D:
            def __init__(self, module):
                self.py_func = type("F", (), {"__module__": module})()

        listener.on_start(event.Event("numba:compile", event.EventStatus.START,
                                      data={"dispatcher": _D("numpy.foo")}))
        assert buf.getvalue() == ""
        for _ in range(2):
            listener.on_start(event.Event("numba:compile", event.EventStatus.START,
                                          data={"dispatcher": _D("quadlab._engine.loop")}))
        assert buf.getvalue() == _jitcache.COMPILING_MESSAGE + "\n"
    finally:
        if _jitcache._announcer is not None and _jitcache._announcer is not saved:
            event.unregister("numba:compile", _jitcache._announcer)
        _jitcache._announcer = saved


@pytest.mark.parametrize("missing", ["CacheImpl", "InTreeCacheLocator"])
def test_another_numba_falls_back_silently(monkeypatch, tmp_path, missing):
    from numba.core import caching

    for name in (missing, "_" + missing):
        monkeypatch.delattr(caching, name, raising=False)
    assert not _jitcache.install_locators(_synthetic(tmp_path))
