"""Size limits checked before a run allocates anything (see ``docs/reliability.md``).

A run's memory is estimated from what it will record: a single simulation keeps every
physics step (``duration x physics_hz`` rows of :data:`RECORD_COLUMNS` numbers), a
smooth trajectory adds its reference table at the control rate, and a batch study keeps
per member its references, summaries and results. An estimate beyond the limit is a
:class:`~quadlab.errors.LimitError` (exit status 2) that gives the estimate and how to
raise the limit, instead of an allocation of many gigabytes that fails (or swaps) later.

The limit is :data:`DEFAULT_MAX_MEMORY` (4 GB), or the environment variable
``QUADLAB_MAX_MEMORY`` (bytes, or a number with k, M, G or T: ``QUADLAB_MAX_MEMORY=16G``),
which ``quadlab --max-memory 16G ...`` sets.
"""

from __future__ import annotations

import math
import os
import re

from .errors import LimitError

__all__ = ["DEFAULT_MAX_MEMORY", "ENV_MAX_MEMORY", "RECORD_COLUMNS", "max_memory",
           "parse_size", "format_size", "check_memory", "single_run_bytes", "study_bytes",
           "batch_bytes"]

#: Default memory limit of one run, bytes.
DEFAULT_MAX_MEMORY = 4e9
#: Environment variable that overrides it.
ENV_MAX_MEMORY = "QUADLAB_MAX_MEMORY"
#: Numbers recorded per physics step of a single simulation (time, 12 states, the
#: commands, rotor speeds, references, ...; ``quadlab._engine.layout.N_COLS``).
RECORD_COLUMNS = 35
#: Bytes per control step of a smooth trajectory's reference table (the sampled
#: positions and heading, the step lists and the arrays made from them), measured.
TRAJECTORY_BYTES_PER_STEP = 1200
#: Bytes per member of a batch study beyond its references: the member's vehicle, gains
#: and disturbances objects and its row of results (metrics of every loop), measured.
STUDY_BYTES_PER_MEMBER = 6000

_SUFFIX = {"": 1, "k": 1e3, "m": 1e6, "g": 1e9, "t": 1e12}


def parse_size(text: str | float) -> float:
    """``"16G"``, ``"500M"``, ``"2.5e9"`` or a number as bytes (> 0).

    Raises
    ------
    LimitError
        For anything else.
    """
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        value = float(text)
    else:
        m = re.fullmatch(r"\s*([0-9.]+(?:[eE][+-]?[0-9]+)?)\s*([kKmMgGtT]?)[bB]?\s*", str(text))
        if not m:
            raise LimitError(f"a memory size is a number of bytes, optionally with k, M, G or "
                             f"T (for example 16G), got {text!r}")
        try:
            value = float(m.group(1)) * _SUFFIX[m.group(2).lower()]
        except ValueError:
            raise LimitError(f"a memory size is a number of bytes, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise LimitError(f"a memory size must be a finite number of bytes > 0, got {text!r}")
    return value


def max_memory() -> float:
    """The memory limit of one run, bytes (``QUADLAB_MAX_MEMORY`` or 4 GB)."""
    env = os.environ.get(ENV_MAX_MEMORY)
    if env is None or not env.strip():
        return DEFAULT_MAX_MEMORY
    try:
        return parse_size(env)
    except LimitError as exc:
        raise LimitError(f"{ENV_MAX_MEMORY}: {exc}") from None


def format_size(n: float) -> str:
    """Bytes as text with a decimal prefix (``11.6 GB``)."""
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.3g} {unit}"
    return f"{n:.0f} B"


def check_memory(estimate: float, where: str, what: str) -> None:
    """Raise a LimitError naming ``where`` when ``estimate`` bytes exceed the limit."""
    limit = max_memory()
    if not estimate <= limit:  # also catches NaN
        raise LimitError(
            f"{where}: the run would need about {format_size(estimate)} of memory ({what}), "
            f"beyond the limit of {format_size(limit)}; shorten it, lower the rates or the "
            f"members, or raise the limit (quadlab --max-memory SIZE, or {ENV_MAX_MEMORY})")


def single_run_bytes(duration: float, physics_hz: float, control_hz: float,
                     trajectory: bool = False, control_delay: int = 0) -> tuple[float, str]:
    """Estimated bytes of one simulation, and how the estimate is made (text)."""
    n_phys = duration * physics_hz + 1
    n_ctrl = duration * control_hz
    total = 2.0 * n_phys * RECORD_COLUMNS * 8  # the record and the result's arrays
    text = (f"{duration:g} s x {physics_hz:g} Hz physics x {RECORD_COLUMNS} recorded "
            "columns x 8 bytes, twice")
    if trajectory:
        total += n_ctrl * TRAJECTORY_BYTES_PER_STEP
        text += f", plus a trajectory table at {control_hz:g} Hz"
    if control_delay:
        total += 512.0 * control_delay  # the delay line: 16 lanes x 4 commands x 8 bytes
        text += f", plus a delay line of {control_delay} samples"
    return total, text


def study_bytes(members: float, chunk: float, duration: float, control_hz: float,
                reference_steps: float, outputs: float) -> tuple[float, str]:
    """Estimated bytes of a batch study of ``members`` members run ``chunk`` at a time."""
    n_ctrl = duration * control_hz
    per_chunk = min(chunk, members) * (6 * max(reference_steps, 1) * 16 + 4096) + n_ctrl * 48
    total = members * (STUDY_BYTES_PER_MEMBER + 8 * outputs) + per_chunk
    text = (f"{members:g} members x ({STUDY_BYTES_PER_MEMBER} + {8 * outputs:g}) bytes, plus "
            f"chunks of {min(chunk, members):g} members x {reference_steps:g} reference steps")
    return total, text


#: Bytes per member of :func:`quadlab.simulate_batch` beyond its references: the packed
#: plant, controller row (512 numbers), environment, summary and metrics arrays.
BATCH_BYTES_PER_MEMBER = 6400


def batch_bytes(members: float, reference_steps: float, force_steps: float,
                samples: float = 0.0, control_steps: float = 0.0) -> tuple[float, str]:
    """Estimated bytes of :func:`quadlab.simulate_batch` of ``members`` members with at
    most ``reference_steps`` steps per reference and ``force_steps`` force steps, keeping
    ``samples`` recorded rows per member (``record="full"``; 0 for summaries), over
    ``control_steps`` control periods (a shared buffer of 6 references per period).
    """
    per = BATCH_BYTES_PER_MEMBER + 96 * reference_steps + 32 * force_steps
    total = members * (per + samples * RECORD_COLUMNS * 8) + 48 * control_steps
    text = f"{members:g} members x {per:g} bytes"
    if control_steps:
        text += f", plus {control_steps:g} control steps x 48 bytes"
    if samples:
        text += f", plus {samples:g} recorded rows x {RECORD_COLUMNS} columns x 8 bytes each"
    return total, text
