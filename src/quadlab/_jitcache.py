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
import functools
import hashlib
import os
import re
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

_PACKAGE = Path(__file__).resolve().parent
_STAMP = "quadlab-sources.sha256"
#: a module that defines compiled functions
_COMPILED = re.compile(r"^\s*@(numba\.)?(njit|jit|vectorize|guvectorize|cfunc|generated_jit)\b",
                       re.MULTILINE)

#: printed (once per process) when quadlab's engine starts compiling
COMPILING_MESSAGE = ("quadlab: compiling the simulation engine for this machine (about 30 s, "
                     "once; later runs load it from the cache)")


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
        return super(cls, cls).from_function(py_func, py_file)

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


def announce_compilation(stream: IO[str] | None = None, root: Path = _PACKAGE) -> None:
    """Print :data:`COMPILING_MESSAGE` once, when a quadlab function starts compiling
    (that is, none of its cached machine code fits); silent when everything loads.
    """
    global _announcer
    if _announcer is not None or os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return
    try:
        from numba.core import event
    except ImportError:  # pragma: no cover
        return

    class _Announcer(event.Listener):
        done = False

        def on_start(self, ev: event.Event) -> None:
            if self.done:
                return
            dispatcher = (ev.data or {}).get("dispatcher")
            func = getattr(dispatcher, "py_func", None)
            module = getattr(func, "__module__", "") or ""
            if module == "quadlab" or module.startswith("quadlab."):
                self.done = True
                print(COMPILING_MESSAGE, file=stream or sys.stderr, flush=True)

        def on_end(self, ev: event.Event) -> None:
            pass

    try:
        _announcer = _Announcer()
        event.register("numba:compile", _announcer)
    except Exception:  # noqa: BLE001 - an announcement is never worth a failure
        _announcer = None


# on import of quadlab, before any compiled function loads from the cache
if not install_locators():
    refresh()
