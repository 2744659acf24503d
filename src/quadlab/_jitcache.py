"""Keep numba's on-disk cache consistent with quadlab's sources.

numba stamps a cached function with the modification time of *its own* file only. The
compiled core inlines and links functions from other modules (``lanes``, ``model``,
``_generated``, the controllers), so editing one of those would leave a stale machine
code copy of the callers in the cache: silently old physics. On import, quadlab hashes
all of its sources and, when the hash differs from the one stored beside the cache,
removes its cached functions so that numba compiles them afresh.

Only the default cache location (``__pycache__`` next to the modules) is handled; it is
skipped without a word when the package directory is read-only (numba then caches
elsewhere, keyed by the installed files' times, which an upgrade renews all at once).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
_STAMP = "quadlab-sources.sha256"


def sources_digest(root: Path = _PACKAGE) -> str:
    """SHA-256 over the relative paths and contents of every ``.py`` file of the package."""
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def refresh(root: Path = _PACKAGE) -> bool:
    """Drop numba cache files under ``root`` if the sources changed; True if it dropped."""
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


refresh()  # on import of quadlab, before any compiled function loads from the cache
