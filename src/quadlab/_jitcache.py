"""Keep numba's on-disk cache consistent with quadlab's sources, and relocatable.

numba stamps a cached function with a stamp of *its own* file only (its modification
time and size in older numba, its content hash in newer). The compiled core inlines and
links functions from other modules (``lanes``, ``model``, ``_generated``, the
controllers), so editing one of those would leave a stale machine code copy of the
callers in the cache: silently old physics. And a stamp made of file times would throw
away the caches that the wheel ships (compiled at build time, see ``_warm.py``),
because installed files get new times.

So on import, quadlab puts its own cache locators in front of numba's: the same places
(``NUMBA_CACHE_DIR`` if set, else ``__pycache__`` next to the modules, else the user's
cache folder), for quadlab's files only, stamped with :func:`sources_digest` (every
module that uses numba and every package module those import, transitively) and the numpy
version. An edit to any of those makes every cached function stale; an edit elsewhere (the
CLI, the schema, the reports) and copying or installing the tree keep them valid.

If numba's (private) locator classes are not where this module expects them (another
numba version), the old scheme applies instead: :func:`refresh` hashes the sources and,
when the hash differs from the one stored beside the cache, removes the cached functions.
"""

from __future__ import annotations

import ast
import atexit
import functools
import hashlib
import os
import re
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

_PACKAGE = Path(__file__).resolve().parent
_STAMP = "quadlab-sources.sha256"
#: a module that defines compiled functions
_COMPILED = re.compile(r"^\s*@(numba\.)?(njit|jit|vectorize|guvectorize|cfunc|generated_jit)\b",
                       re.MULTILINE)

#: printed (once per process) when quadlab's engine starts compiling
COMPILING_MESSAGE = ("quadlab: compiling the simulation engine for this machine, once (later "
                     "runs load it from the cache)...")
#: printed when the process ends, after a compilation: its real duration
COMPILED_MESSAGE = "quadlab: compiling took {seconds:.0f} s"
#: written beside the engine by the build's warm-up when a part failed (what failed and why)
WARM_FAILED = "quadlab-warm-failed.txt"
#: lock file beside a cache: numba's cache saves of quadlab's functions hold it
_LOCK = "quadlab-cache.lock"
#: cache folders of quadlab's functions (what the save lock applies to)
_CACHE_PATHS: set[str] = set()


def _imported_files(path: Path, root: Path) -> set[Path]:
    """The package files that ``path`` imports at module level (relative imports, or absolute
    ones naming the package), resolved to ``.py`` files under ``root``; imports inside
    functions are left out (compiled code cannot run them), unresolvable names skipped.
    """
    try:
        tree = ast.parse(path.read_bytes())
    except (SyntaxError, ValueError):
        return set()
    here = path.parent.relative_to(root).parts
    found: set[Path] = set()

    def add(parts: tuple[str, ...]) -> None:
        for n in range(len(parts), -1, -1):  # the longest prefix that names a file
            base = root.joinpath(*parts[:n])
            for cand in (base.with_suffix(".py") if n else None, base / "__init__.py"):
                if cand is not None and cand.is_file():
                    found.add(cand)
                    return

    # a compiled function sees module globals only
    def top_level(body: list[ast.stmt]) -> Iterator[ast.stmt]:
        for node in body:
            yield node
            if isinstance(node, (ast.If, ast.Try)):
                yield from top_level(node.body + node.orelse
                                     + getattr(node, "finalbody", [])
                                     + [s for h in getattr(node, "handlers", []) for s in h.body])

    for node in top_level(tree.body):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                pkg = here[: len(here) - (node.level - 1)] if node.level > 1 else here
                mod = tuple(node.module.split(".")) if node.module else ()
            elif node.module and node.module.split(".")[0] == root.name:
                pkg, mod = (), tuple(node.module.split(".")[1:])
            else:
                continue
            named = [pkg + mod + (a.name,) for a in node.names]
            modules = [n for n in named if root.joinpath(*n).with_suffix(".py").is_file()
                       or (root.joinpath(*n) / "__init__.py").is_file()]
            for n in modules:  # ``from . import _generated`` names a module
                add(n)
            if len(modules) < len(named):  # names defined in the module itself
                add(pkg + mod)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == root.name:
                    add(tuple(parts[1:]))
    return found


def engine_sources(root: Path = _PACKAGE) -> list[Path]:
    """The files whose code the compiled functions can reach: every module that defines one
    (a numba decorator), and (transitively) every package module those import. Editing any
    other module (the CLI, the scenario schema, the reports) leaves the cache valid.
    """
    pending = [p for p in root.rglob("*.py")
               if "__pycache__" not in p.parts and _COMPILED.search(p.read_text(errors="replace"))]
    seen: set[Path] = set()
    while pending:
        path = pending.pop()
        if path in seen:
            continue
        seen.add(path)
        pending.extend(_imported_files(path, root) - seen)
    return sorted(seen)


def sources_digest(root: Path = _PACKAGE) -> str:
    """SHA-256 over the relative paths and contents of :func:`engine_sources`."""
    h = hashlib.sha256()
    for path in engine_sources(root):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


@functools.cache
def source_stamp(root: Path = _PACKAGE) -> str:
    """The stamp of every cached quadlab function: the sources' digest and numpy's version
    (computed once per process).
    """
    try:
        import numpy

        np_version = numpy.__version__
    except ImportError:  # pragma: no cover - numba needs numpy
        np_version = "?"
    return f"quadlab-{sources_digest(root)}-numpy-{np_version}"


def _inside(path: str, root: Path) -> bool:
    try:
        Path(path).resolve().relative_to(root)
    except (OSError, ValueError):
        return False
    return True


def make_locators(root: Path = _PACKAGE) -> list[type]:
    """Cache locator classes of numba for the functions defined under ``root``, stamped with
    :func:`source_stamp`; an empty list if this numba lacks the expected classes.
    """
    try:
        from numba.core import caching
    except ImportError:  # pragma: no cover
        return []
    bases = []
    for names in (("UserProvidedCacheLocator", "_UserProvidedCacheLocator"),
                  ("InTreeCacheLocator", "_InTreeCacheLocator"),
                  ("UserWideCacheLocator", "_UserWideCacheLocator")):
        base = next((getattr(caching, n) for n in names if hasattr(caching, n)), None)
        if base is None or not callable(getattr(base, "from_function", None)):
            return []
        bases.append(base)

    def from_function(cls: Any, py_func: Callable[..., Any], py_file: str) -> Any:
        if not _inside(py_file, root):
            return None
        locator = super(cls, cls).from_function(py_func, py_file)
        if locator is not None:
            _CACHE_PATHS.add(os.path.normpath(locator.get_cache_path()))
        return locator

    def get_source_stamp(self: Any) -> str:
        return source_stamp(root)

    return [type(f"Quadlab{base.__name__.lstrip('_')}", (base,),
                 {"from_function": classmethod(from_function),
                  "get_source_stamp": get_source_stamp, "__module__": __name__})
            for base in bases]


def install_locators(root: Path = _PACKAGE) -> bool:
    """Put quadlab's locators in front of numba's (once); False if this numba cannot."""
    try:
        from numba.core import caching

        impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl  # type: ignore[attr-defined]
        classes = impl._locator_classes
        if not isinstance(classes, list):
            return False
        if any(getattr(c, "_quadlab_root", None) == root for c in classes):
            return True
        ours = make_locators(root)
        if not ours:
            return False
        for c in ours:
            c._quadlab_root = root  # type: ignore[attr-defined]  # our mark on the class
        classes[:0] = ours
        return True
    except Exception:  # noqa: BLE001 - another numba: fall back to refresh()
        return False


def install_save_lock() -> bool:
    """Make numba's saves into quadlab's caches atomic across processes (once).

    numba saves a new entry by reading the index, choosing the first free data file name,
    writing the index, then the data. Two processes that compile different specialisations of
    one function at once (the build's parallel warm-up, Dask workers compiling on first use)
    can both choose the same name, and the index can then point at the other's machine code.
    Holding an exclusive lock on a file beside the cache for the whole save closes that
    window. POSIX only (``fcntl``); elsewhere saves stay as numba does them.
    """
    try:
        import fcntl

        from numba.core import caching

        cls = caching.IndexDataCacheFile
        original = cls.save
    except (ImportError, AttributeError):  # pragma: no cover - another platform or numba
        return False
    if getattr(original, "_quadlab_locked", False):
        return True

    def save(self: Any, key: Any, data: Any) -> Any:
        path = getattr(self, "_cache_path", None)
        if path is None or os.path.normpath(path) not in _CACHE_PATHS:
            return original(self, key, data)
        try:
            fd = os.open(os.path.join(path, _LOCK), os.O_CREAT | os.O_RDWR, 0o644)
        except OSError:  # a read-only cache: numba's own save fails quietly as well
            return original(self, key, data)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            return original(self, key, data)
        finally:
            os.close(fd)  # and with it the lock

    save._quadlab_locked = True  # type: ignore[attr-defined]
    cls.save = save  # type: ignore[method-assign]  # numba's method, wrapped
    return True


def remove_locks(root: Path = _PACKAGE) -> None:
    """Remove the save locks' files under ``root`` (the build's warm-up, before packing)."""
    for lock in root.rglob(_LOCK):
        lock.unlink(missing_ok=True)


def refresh(root: Path = _PACKAGE) -> bool:
    """Drop numba cache files under ``root`` if the sources changed; True if it dropped.

    The fallback for a numba without the locator classes :func:`install_locators` needs.
    """
    if os.environ.get("NUMBA_CACHE_DIR") or os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return False
    stamp = root / "__pycache__" / _STAMP
    try:
        digest = sources_digest(root)
        if stamp.exists() and stamp.read_text().strip() == digest:
            return False
        dropped = False
        for cache in root.rglob("__pycache__"):
            for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
                f.unlink()
                dropped = True
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(digest + "\n")
        return dropped
    except OSError:  # a read-only installation: nothing to do here
        return False


def write_stamp(root: Path = _PACKAGE) -> None:
    """Record the sources' digest beside the cache (what :func:`refresh` compares)."""
    stamp = root / "__pycache__" / _STAMP
    stamp.parent.mkdir(exist_ok=True)
    stamp.write_text(sources_digest(root) + "\n")


_announcer = None


def warm_failure(root: Path = _PACKAGE) -> str:
    """What the build's warm-up recorded as failed (empty if it did not fail)."""
    try:
        return (root / "_engine" / WARM_FAILED).read_text(encoding="utf-8").strip()
    except OSError:
        return ""


def _is_quadlab(ev: Any) -> bool:
    dispatcher = (ev.data or {}).get("dispatcher")
    module = getattr(getattr(dispatcher, "py_func", None), "__module__", "") or ""
    return module == "quadlab" or module.startswith("quadlab.")


def announce_compilation(stream: IO[str] | None = None, root: Path = _PACKAGE) -> None:
    """Say once, when a quadlab function starts compiling (none of its cached machine code
    fits), that the engine compiles, and when the process ends how long compiling took;
    silent when everything loads. Only in the process that asked: a forked worker that
    compiles says nothing (its parent speaks for the run). If the build's warm-up failed,
    the first line says why, once.
    """
    global _announcer
    if _announcer is not None or os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return
    try:
        from numba.core import event
    except ImportError:  # pragma: no cover
        return
    pid = os.getpid()

    class _Announcer(event.Listener):
        done = False
        depth = 0
        started = 0.0
        seconds = 0.0

        def on_start(self, ev: event.Event) -> None:
            if os.getpid() != pid or not _is_quadlab(ev):
                return
            if self.depth == 0:
                self.started = time.perf_counter()
            self.depth += 1
            if not self.done:
                self.done = True
                failed = warm_failure(root)
                note = f" (the install's ahead-of-time compile failed: {failed})" if failed else ""
                print(COMPILING_MESSAGE + note, file=stream or sys.stderr, flush=True)

        def on_end(self, ev: event.Event) -> None:
            if os.getpid() != pid or not _is_quadlab(ev) or self.depth == 0:
                return
            self.depth -= 1
            if self.depth == 0:
                self.seconds += time.perf_counter() - self.started

        def report(self) -> None:
            if os.getpid() == pid and self.done:
                print(COMPILED_MESSAGE.format(seconds=self.seconds), file=stream or sys.stderr,
                      flush=True)

    try:
        _announcer = _Announcer()
        event.register("numba:compile", _announcer)
        atexit.register(_announcer.report)
    except Exception:  # noqa: BLE001 - an announcement is never worth a failure
        _announcer = None


# on import of quadlab, before any compiled function loads from the cache
if install_locators():
    install_save_lock()
else:
    refresh()
