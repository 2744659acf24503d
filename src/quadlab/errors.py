"""quadlab's exceptions: one base class, and the exit status each kind gets on the CLI.

::

    QuadlabError                      base of everything quadlab raises on purpose
    ├── InputError (ValueError)       bad input: exit status 2
    │   ├── ScenarioError             a scenario file or value
    │   ├── VehicleError              vehicle parameters (``.field`` names the field)
    │   ├── StudyError                a Monte Carlo or sweep study file
    │   ├── GainsError                a gains file (also a ScenarioError)
    │   ├── LimitError                a run larger than the limits (memory, size)
    │   └── ArgumentError             an argument of a Python API function (``.argument``)
    │       ├── ArgumentTypeError     ... of the wrong type (also a TypeError)
    │       └── ArgumentKeyError      ... an unknown name (also a KeyError)
    ├── RunError                      a run or study that did not succeed: exit status 3
    └── InfrastructureError           the machine, not the input: exit status 4
        ├── OutputError               an --out that cannot be written, or is locked
        └── SchedulerError            a Dask scheduler unreachable, or every worker lost

The input errors stay ``ValueError`` subclasses, so code that caught ``ValueError``
keeps working. Messages name the file and the field; the CLI prints them without a
traceback (``quadlab --debug ...`` shows one). See ``docs/reliability.md``.
"""

from __future__ import annotations

import errno

__all__ = ["QuadlabError", "InputError", "ScenarioError", "VehicleError", "StudyError",
           "GainsError", "LimitError", "ArgumentError", "ArgumentTypeError", "ArgumentKeyError",
           "RunError",
           "InfrastructureError", "OutputError", "SchedulerError", "EXIT_OK", "EXIT_INPUT",
           "EXIT_RUN", "EXIT_INFRASTRUCTURE",
           "EXIT_INTERNAL", "exit_code_of"]

#: Exit statuses of the ``quadlab`` command.
EXIT_OK = 0
EXIT_INTERNAL = 1  # a bug in quadlab (an exception that is not a QuadlabError)
EXIT_INPUT = 2
EXIT_RUN = 3
EXIT_INFRASTRUCTURE = 4


class QuadlabError(Exception):
    """Base class of the errors quadlab raises on purpose."""

    exit_code = EXIT_INTERNAL


class InputError(QuadlabError, ValueError):
    """Invalid input (a file, a field, an option); exit status 2."""

    exit_code = EXIT_INPUT


class ScenarioError(InputError):
    """An invalid scenario file or value; the message names file, experiment and field."""


class VehicleError(InputError):
    """Invalid vehicle parameters. ``field`` names the offending field (or ``None``)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class StudyError(InputError):
    """An invalid study file; the message names the file and the field."""


class GainsError(ScenarioError):
    """An invalid gains file (``quadlab simulate --gains``)."""


class LimitError(InputError):
    """A run that would exceed a limit (memory, number of samples); the message says
    which, the estimate, and how to raise the limit.
    """


class ArgumentError(InputError):
    """An invalid argument of a Python API function (``simulate_loop``, ``trim``, an
    environment's ``step``, ...): the message names it, and so does ``.argument``.
    """

    def __init__(self, message: str, argument: str | None = None) -> None:
        super().__init__(message)
        self.argument = argument


class ArgumentTypeError(ArgumentError, TypeError):
    """An argument of the wrong type; also a ``TypeError``, so that code which caught the
    ``TypeError`` (or the ``AttributeError`` of a duck-typed call) of earlier versions by
    ``TypeError`` keeps working.
    """


class ArgumentKeyError(ArgumentError, KeyError):
    """An unknown name (a loop, an output/input pair); also a ``KeyError``, as before."""

    def __str__(self) -> str:  # the message, not KeyError's quoted repr of it
        return str(self.args[0]) if self.args else ""


class RunError(QuadlabError):
    """A run or study that did not succeed (its results may still have been written)."""

    exit_code = EXIT_RUN


class InfrastructureError(QuadlabError):
    """A failure of the machine rather than the input; exit status 4."""

    exit_code = EXIT_INFRASTRUCTURE


class OutputError(InfrastructureError):
    """An output folder or file that cannot be written, or that another run holds."""


class SchedulerError(InfrastructureError):
    """A Dask scheduler that cannot be reached, or a cluster that lost every worker."""


#: errno values of a write that failed for the machine's reason, not the input's: a full
#: disk or quota, a read-only or lost device, a file too large for the file system.
MACHINE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO, errno.EFBIG,
                            errno.EACCES, errno.EPERM})


def machine_error(exc: OSError) -> bool:
    """True if ``exc`` failed for the machine's reason (:data:`MACHINE_ERRNOS`)."""
    return exc.errno in MACHINE_ERRNOS


def exit_code_of(exc: BaseException) -> int:
    """The CLI exit status for an exception (1 for anything that is not a QuadlabError;
    4 for an out-of-memory and for a write that failed for the machine's reason: a full
    disk or quota, a read-only or lost device, as :func:`machine_error`).
    """
    if isinstance(exc, QuadlabError):
        return exc.exit_code
    if isinstance(exc, MemoryError):
        return EXIT_INFRASTRUCTURE
    if isinstance(exc, OSError):
        return EXIT_INFRASTRUCTURE if machine_error(exc) else EXIT_INTERNAL
    return EXIT_INTERNAL
