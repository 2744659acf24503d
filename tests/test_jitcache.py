"""Stale compiled code is dropped when a source the compiled code can reach changes, and
kept when only other modules change."""

from quadlab import _jitcache

_A = "from numba import njit\n\nfrom .sub import b\n\n\n@njit\ndef f():\n    return b.y\n"


def _package(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "a.py").write_text(_A)
    (tmp_path / "sub" / "__init__.py").write_text("")
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    (tmp_path / "cli.py").write_text("from . import a\n")  # imports the engine, not imported
    for d in (tmp_path / "__pycache__", tmp_path / "sub" / "__pycache__"):
        d.mkdir()
        (d / "f-1.py311.nbi").write_bytes(b"index")
        (d / "f-1.py311.1.nbc").write_bytes(b"code")
        (d / "a.cpython-311.pyc").write_bytes(b"pyc")
    return tmp_path


def _cached(root):
    return sorted(p.name for p in root.rglob("*.nb?"))


def test_unchanged_sources_keep_the_cache(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    root = _package(tmp_path)
    assert _jitcache.refresh(root)  # no stamp yet: start clean
    for d in (root / "__pycache__", root / "sub" / "__pycache__"):
        (d / "g-1.py311.nbi").write_bytes(b"index")
    assert not _jitcache.refresh(root)
    assert len(_cached(root)) == 2
    assert (root / "__pycache__" / "a.cpython-311.pyc").exists()  # only numba's files go


def test_a_changed_dependency_drops_every_cached_function(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    root = _package(tmp_path)
    _jitcache.refresh(root)
    (root / "__pycache__" / "g-1.py311.nbi").write_bytes(b"index")
    (root / "sub" / "b.py").write_text("y = 3\n")  # another module than the cached one
    assert _jitcache.refresh(root)
    assert _cached(root) == []
    assert not _jitcache.refresh(root)


def test_digest_depends_on_content_and_names(tmp_path):
    root = _package(tmp_path)
    d0 = _jitcache.sources_digest(root)
    (root / "a.py").write_text(_A + " \n")
    assert _jitcache.sources_digest(root) != d0
    (root / "a.py").write_text(_A)
    assert _jitcache.sources_digest(root) == d0
    (root / "a.py").rename(root / "c.py")
    assert _jitcache.sources_digest(root) != d0


def test_digest_covers_what_compiled_code_reaches_and_nothing_else(tmp_path):
    root = _package(tmp_path)
    assert [p.relative_to(root).as_posix() for p in _jitcache.engine_sources(root)] == \
        ["a.py", "sub/b.py"]
    d0 = _jitcache.sources_digest(root)
    (root / "cli.py").write_text("from . import a\nprint('edited')\n")  # not reachable
    assert _jitcache.sources_digest(root) == d0
    (root / "sub" / "b.py").write_text("y = 3\n")  # reached through a's import
    assert _jitcache.sources_digest(root) != d0


def test_the_real_engine_closure_holds_the_physics_and_not_the_cli():
    names = {p.relative_to(_jitcache._PACKAGE).as_posix() for p in _jitcache.engine_sources()}
    assert {"_engine/loop.py", "_engine/lanes.py", "_engine/layout.py", "model.py",
            "_generated.py", "frames.py"} <= names
    assert not names & {"cli/__init__.py", "report/figures.py", "tuning/optimize.py"}
