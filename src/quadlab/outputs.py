"""Outputs written whole or not at all, one run at a time (see ``docs/reliability.md``).

Every command that writes an ``--out`` folder goes through :class:`OutputDir`::

    with OutputDir(Path("results"), "simulate") as out:   # checked and locked here
        ...                                                # the work
        result.to_csv(out.path / "z-step.csv")             # into a hidden sibling folder
    # here the folder holds every file and manifest.json, or the run left nothing

* **Before the work**: the parent folder is created, a lock is taken (``.NAME.lock``
  beside the folder; a second run into the same folder fails at once, naming the
  process that holds it), and a hidden staging folder ``.NAME.tmp-*`` beside it is
  created, so an unwritable place fails before anything is computed.
* **While working**, files go into the staging folder only.
* **At the end**, ``manifest.json`` (the command, quadlab's version, and every file
  with its size and SHA-256) is written last, and the staging folder replaces the
  folder by renames on the same file system: an earlier result is replaced whole.
* **On an error or Ctrl-C** the staging folder is removed and the earlier result (if
  any) stays as it was. A :class:`~quadlab.errors.RunError` (a run that did not
  succeed but whose summaries are meaningful) still commits, then propagates.

An existing folder is replaced only when it is empty or holds a quadlab
``manifest.json``; any other folder (a project folder, ``--out .``, a folder of the user's
CSV logs) is refused, so that quadlab never deletes files it did not write. Single files
(``tune --out gains.toml``) are written with :func:`atomic_path`: to a temporary sibling,
then renamed.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .errors import InputError, OutputError, RunError, machine_error

__all__ = ["OutputDir", "atomic_path", "MANIFEST", "read_manifest", "request_stop",
           "signals_held", "write_error", "MAX_NAME_BYTES"]

#: The file a complete output folder holds last.
MANIFEST = "manifest.json"

#: Set when the process was asked to stop (SIGINT, SIGTERM): no output commits after it, even
#: if the KeyboardInterrupt the signal raised was swallowed on its way (numba's compiler
#: calls back into Python through ctypes, which ignores an exception raised there).
_STOP_REQUESTED = False


#: Set once an :class:`OutputDir` has begun to commit: a signal from then on is held (see
#: :func:`signals_held`) so that the exit status agrees with the folder.
_COMMITTING = False

#: The longest --out name, bytes: the staging folder beside it adds ``.NAME.tmp-PID-HEX``
#: within the file system's 255.
MAX_NAME_BYTES = 200

def request_stop(stop: bool = True) -> None:
    """Make every :class:`OutputDir` still open discard its work instead of committing
    (``stop=False``: clear it, and the held signals, as the CLI does when a command starts).
    """
    global _STOP_REQUESTED, _COMMITTING
    _STOP_REQUESTED = stop
    if not stop:
        _COMMITTING = False


def signals_held() -> bool:
    """Whether a SIGINT or SIGTERM now is to be held rather than raised: an output folder
    has begun to commit (its rename is on its way or done), so the run ends with its own
    status and the folder whole, instead of exit 130 beside a committed folder.
    """
    return _COMMITTING


def write_error(exc: OSError, where: str) -> OutputError | None:
    """An :class:`OutputError` for an ``OSError`` of writing ``where`` that is the
    machine's fault (a full disk, a read-only file system), or None for another error.
    """
    if machine_error(exc):
        name = f" {exc.filename}" if exc.filename else ""
        return OutputError(f"{where}: cannot write{name}: {_why(exc)}")
    return None


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def read_manifest(folder: Path) -> dict[str, Any] | None:
    """The manifest of a complete quadlab output folder, or None."""
    try:
        data = json.loads((Path(folder) / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("quadlab") else None


def _replaceable(folder: Path) -> bool:
    """Whether an existing folder may be replaced: empty, or a quadlab result (its
    ``manifest.json``). Anything else may hold the user's own files (a CSV log, a JSON
    setting), which replacing the folder whole would delete.
    """
    entries = list(folder.iterdir())
    return not entries or read_manifest(folder) is not None


class OutputDir:
    """A locked, staged output folder (a context manager; see the module docstring).

    Parameters
    ----------
    target : Path
        The ``--out`` folder.
    command : str
        What writes it (recorded in the manifest).
    """

    def __init__(self, target: Path, command: str) -> None:
        self.target = Path(target)
        self.command = command
        self.path: Path = self.target  # the staging folder once entered
        self._lock_fd: int | None = None
        self.committed = False

    # ------------------------------------------------------------------ enter
    def __enter__(self) -> OutputDir:
        self.open()
        return self

    def open(self) -> None:
        """Check, lock and stage (raises OutputError/InputError before any work)."""
        target = self.target
        too_long = [p for p in target.parts if len(os.fsencode(p)) > MAX_NAME_BYTES]
        if too_long:
            raise InputError(f"--out {str(target)[:80]}...: a name in the path is "
                             f"{len(os.fsencode(too_long[0]))} bytes, too long (at most "
                             f"{MAX_NAME_BYTES})")
        try:
            resolved = target.resolve()
            exists, is_dir = target.exists(), target.is_dir()
        except OSError as exc:
            raise InputError(f"--out {target}: {_why(exc)}") from None
        if resolved.parent == resolved:
            raise InputError(f"--out {target}: the root folder cannot be an output folder")
        self._parent, self._name = resolved.parent, resolved.name
        if exists and not is_dir:
            raise InputError(f"--out {target}: exists and is not a folder")
        try:
            self._parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"--out {target}: cannot create its parent folder "
                              f"{self._parent}: {_why(exc)}") from None
        self._lock()
        try:
            if target.is_dir() and not _replaceable(target):
                raise InputError(
                    f"--out {target}: the folder holds files quadlab did not write (it has no "
                    f"quadlab {MANIFEST}); quadlab replaces an output folder whole, so give a "
                    "new or empty folder, or one with an earlier quadlab result")
            for stale in (list(self._parent.glob(f".{self._name}.tmp-*"))
                          + list(self._parent.glob(f".{self._name}.old-*"))):
                shutil.rmtree(stale, ignore_errors=True)  # left by a killed run (we hold the lock)
            token = f"{os.getpid()}-{secrets.token_hex(4)}"
            self.path = self._parent / f".{self._name}.tmp-{token}"
            try:
                self.path.mkdir()
                probe = self.path / ".probe"
                probe.write_bytes(b"")
                probe.unlink()
            except OSError as exc:
                raise OutputError(f"--out {target}: cannot write in {self._parent}: "
                                  f"{_why(exc)}") from None
            if target.is_dir():
                self._check_replaceable(target)
        except BaseException:
            self._discard()
            raise

    def _check_replaceable(self, target: Path) -> None:
        """An OutputError now, not after the run, unless the existing folder ``target`` can
        be replaced: on the file system of its parent (not a mount point: the commit is a
        rename) and writable itself (not read-only or immutable).
        """
        try:
            if target.stat().st_dev != self._parent.stat().st_dev:
                raise OutputError(f"--out {target}: is a mount point (another file system "
                                  "than its parent); quadlab replaces an output folder by a "
                                  "rename: give a folder inside it")
            probe = target / f".quadlab-probe-{os.getpid()}-{secrets.token_hex(4)}"
            probe.mkdir()
            probe.rmdir()
        except OSError as exc:
            raise OutputError(f"--out {target}: the existing folder cannot be replaced "
                              f"({_why(exc)}); make it writable or give another --out"
                              ) from None

    def _lock(self) -> None:
        import fcntl

        lock = self._parent / f".{self._name}.lock"
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputError(f"--out {self.target}: cannot create the lock {lock}: "
                              f"{_why(exc)}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            try:
                holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
            except OSError:
                holder = ""
            os.close(fd)
            raise OutputError(f"--out {self.target}: another quadlab run is writing this folder"
                              + (f" ({holder})" if holder else "")
                              + "; wait for it or choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}, quadlab {self.command}".encode(), 0)
        self._lock_fd = fd

    # ------------------------------------------------------------------ exit
    def __exit__(self, exc_type: Any, exc: BaseException | None, tb: Any) -> None:
        global _COMMITTING
        if exc is None or isinstance(exc, RunError):
            _COMMITTING = True  # a signal from here on is held: it cannot split the commit
            if _STOP_REQUESTED:
                _COMMITTING = False
                self._discard()  # interrupted, though the interrupt itself got lost on its way
                raise KeyboardInterrupt
            try:
                self.commit()
            except BaseException:
                _COMMITTING = False
                self._discard()
                raise
        else:
            self._discard()
            if isinstance(exc, OSError):  # the work's own write failed: a full disk, ...
                err = write_error(exc, f"--out {self.target}")
                if err is not None:
                    raise err from None

    def commit(self) -> None:
        """Write the manifest and move the staged folder into place."""
        try:
            files = []
            for p in sorted(self.path.rglob("*")):
                if p.is_file():
                    files.append({"name": p.relative_to(self.path).as_posix(),
                                  "bytes": p.stat().st_size, "sha256": _sha256(p)})
            from ._version import __version__

            manifest = {"quadlab": __version__, "command": self.command, "complete": True,
                        "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "files": files}
            (self.path / MANIFEST).write_text(json.dumps(manifest, indent=2), encoding="utf-8")
            _fsync_dir(self.path)
            old = None
            final = self._parent / self._name  # resolved: an --out symlink keeps pointing here
            if final.exists():
                old = self._parent / f".{self._name}.old-{secrets.token_hex(4)}"
                os.rename(final, old)
            os.rename(self.path, final)
            _fsync_dir(self._parent)
        except OSError as exc:
            raise OutputError(f"--out {self.target}: cannot write the results: {_why(exc)}"
                              ) from None
        self.committed = True
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self._release()

    def _discard(self) -> None:
        if self.path != self.target:
            shutil.rmtree(self.path, ignore_errors=True)
        self._release()

    def _release(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing releases the flock
            self._lock_fd = None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
        os.fsync(fh.fileno())
    return h.hexdigest()


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary sibling of ``path`` (same suffix) to write; renamed onto ``path`` when
    the block ends without an error, removed otherwise.

    Raises
    ------
    OutputError
        When the sibling cannot be created or renamed.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the folder {path.parent}: {_why(exc)}") from None
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a file")
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}-{secrets.token_hex(4)}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {_why(exc)}") from None
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
