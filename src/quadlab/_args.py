"""Checks of the Python API's arguments: a :class:`~quadlab.errors.ArgumentError` (or
:class:`~quadlab.errors.ArgumentTypeError`) that names the argument and what it accepts,
before anything is computed or allocated (issue 27; ``docs/reliability.md``).

The ranges are the scenario files' (``quadlab.config``): an angle within 1e4 rad, a
velocity within 1e4 m/s, a position within 1e6 m; beyond them the arithmetic (a cosine of
1e300 rad, a thrust of 1e300 N) answers, but with numbers that mean nothing.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import ArgumentError, ArgumentTypeError

__all__ = ["MAX_ANGLE", "MAX_SPEED", "MAX_POSITION", "number", "vector", "instance",
           "describe"]

#: |angle| at most, rad (as the scenario files' angles).
MAX_ANGLE = 1e4
#: |velocity| at most, m/s.
MAX_SPEED = 1e4
#: |position| at most, m.
MAX_POSITION = 1e6


def _error(cls: type[Exception], message: str, name: str) -> Exception:
    if issubclass(cls, ArgumentError):
        return cls(message, name)
    return cls(message)


def describe(value: Any) -> str:
    """A short description of a value for a message: its type and a clipped repr."""
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{type(value).__name__} {text}"


def number(value: Any, name: str, *, lo: float = -math.inf, hi: float = math.inf,
           unit: str = "", lo_open: bool = False, error: type[Exception] = ArgumentError,
           type_error: type[Exception] = ArgumentTypeError) -> float:
    """``value`` as a finite float within ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``).

    Raises
    ------
    ArgumentTypeError
        Not a real number (a string, None, a bool, an array of more than one value).
    ArgumentError
        NaN, infinite or outside the range; the message names ``name``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.ndarray)):
        raise _error(type_error, f"{name} must be a number{' (' + unit + ')' if unit else ''}, "
                                f"got {describe(value)}", name)
    if isinstance(value, np.ndarray):
        if value.size != 1 or not np.issubdtype(value.dtype, np.number) \
                or np.issubdtype(value.dtype, np.complexfloating):
            raise _error(type_error, f"{name} must be a number, got {describe(value)}", name)
        value = value.reshape(())[()]
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        raise _error(type_error, f"{name} must be a number, got {describe(value)}",
                     name) from None
    if not math.isfinite(v):
        raise _error(error, f"{name} must be a finite number, got {v!r}", name)
    if v < lo or v > hi or (lo_open and v == lo):
        left = "(" if lo_open else "["
        span = (f"> {lo:g}" if hi == math.inf and lo_open else
                f">= {lo:g}" if hi == math.inf else
                f"<= {hi:g}" if lo == -math.inf else
                f"within {hi:g} of 0" if lo == -hi and not lo_open else
                f"in {left}{lo:g}, {hi:g}]")
        raise _error(error, f"{name} must be {span}{' ' + unit if unit else ''}, got {v!r}",
                     name)
    return v


def vector(value: Any, name: str, n: int, *, bound: float = math.inf,
           unit: str = "", error: type[Exception] = ArgumentError,
           type_error: type[Exception] = ArgumentTypeError) -> NDArray[np.float64]:
    """``value`` as ``n`` finite floats, each within ``bound`` of zero.

    Raises
    ------
    ArgumentTypeError
        Not a sequence of ``n`` numbers (a string, None, another shape).
    ArgumentError
        NaN, infinite or beyond ``bound``.
    """
    if isinstance(value, (str, bytes)) or value is None:
        raise _error(type_error, f"{name} must be {n} numbers{' (' + unit + ')' if unit else ''}"
                                f", got {describe(value)}", name)
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise _error(type_error, f"{name} must be {n} numbers, got {describe(value)}",
                                name) from None
    if a.shape != (n,):
        raise _error(type_error, f"{name} must be {n} numbers (shape ({n},)), got shape "
                     f"{a.shape}", name)
    if not np.all(np.isfinite(a)):
        raise _error(error, f"{name} must be {n} finite numbers, got {a.tolist()}", name)
    if bound < math.inf and np.any(np.abs(a) > bound):
        raise _error(error, f"{name}: every value must be within {bound:g}"
                            f"{' ' + unit if unit else ''} of 0, got {a.tolist()}", name)
    return a


def instance(value: Any, cls: type | tuple[type, ...], name: str, what: str, *,
             type_error: type[Exception] = ArgumentTypeError) -> Any:
    """``value`` if it is a ``cls``, else an :class:`ArgumentTypeError` naming ``name``
    and ``what`` it must be.
    """
    if not isinstance(value, cls):
        raise _error(type_error, f"{name} must be {what}, got {describe(value)}", name)
    return value
