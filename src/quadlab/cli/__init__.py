"""The ``quadlab`` command line: a thin layer over the Python API.

Exit statuses (``quadlab docs reliability``): 0 success, 2 invalid input, 3 a run or study
that did not succeed (its summaries are still written), 4 an infrastructure failure (an
output that cannot be written or is locked by another run, an unreachable Dask
scheduler, a lost link), 1 an internal error (a bug: the message says so; ``quadlab
--debug`` shows the traceback of any error).
"""

from __future__ import annotations

import sys

# each module registers its commands on the group ``cli`` when it is imported
from . import analysis, deploy, docs, identify, lab, learn, simulate, studies, tune  # noqa: F401
from ._common import cli, load_vehicle

__all__ = ["main", "cli", "load_vehicle"]


class _PipeSafe:
    """A text stream whose reader may go away (``quadlab simulate | head``): once the pipe
    is closed, further output is dropped, so that the run finishes and writes its results
    instead of failing on a message line.
    """

    def __init__(self, stream: object) -> None:
        self._stream = stream
        self._closed = False

    def write(self, text: str) -> int:
        if not self._closed:
            try:
                return self._stream.write(text)  # type: ignore[attr-defined]
            except BrokenPipeError:
                self._closed = True
        return len(text)

    def flush(self) -> None:
        if not self._closed:
            try:
                self._stream.flush()  # type: ignore[attr-defined]
            except BrokenPipeError:
                self._closed = True

    def __getattr__(self, name: str) -> object:
        return getattr(self._stream, name)


def _terminated(signum: int, frame: object) -> None:
    """SIGINT and SIGTERM (``kill``, ``timeout``) end a run alike: nothing half-written."""
    from ..outputs import request_stop, signals_held

    if signals_held():  # an output folder is committing or committed: let the run end
        return
    request_stop()  # holds even where the KeyboardInterrupt below gets swallowed
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; return its exit status (130 after Ctrl-C, 143 after SIGTERM: the run
    stops as if interrupted, leaving no half-written output).
    """
    import signal

    got: dict[str, int] = {}

    def on_term(signum: int, frame: object) -> None:
        got["signal"] = signum
        _terminated(signum, frame)

    previous = {}
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            previous[sig] = signal.signal(sig, on_term)
        except ValueError:  # not the main thread (an embedding application): leave it
            pass
    from ..outputs import request_stop

    request_stop(False)
    stdout = sys.stdout
    sys.stdout = _PipeSafe(stdout)
    try:
        cli.main(args=argv, prog_name="quadlab", standalone_mode=True)
    except SystemExit as exc:
        code = exc.code
        if code == 1 and "signal" in got:  # interrupted: 128 + the signal's number
            return 128 + int(got["signal"])
        code = int(code) if isinstance(code, int) else (0 if code is None else 1)
        if "signal" in got:
            sys.stderr.write(f"note: signal {got['signal']} arrived while the results were "
                             "being committed: they are complete, and the exit status is "
                             "the run's\n")
        return code
    finally:
        sys.stdout = stdout
        from ..outputs import signals_held

        # the program's own run (the console script: no argv) that committed its output
        # ignores a late signal until the process ends, so that the interpreter's shutdown
        # cannot turn a complete run into a death by SIGINT; an embedding caller gets its
        # handlers back
        keep = argv is None and signals_held()
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_IGN if keep else handler)
    return 0
