r"""Identification of the motor-propeller set from a thrust-stand log (thesis section 6.1).

quadlab's rotor model (:mod:`quadlab.mixer`, the compiled core) is

    T = b w^2,    Q = d w^2,    tau dw/dt = w_c(t - L) - w,    w_min <= w_c <= w_max

with the rotor speed ``w`` following its command ``w_c`` through a first-order lag
``motor_tau`` (and, optionally here, a dead time ``L``). :func:`identify_motor` fits it to a
log of time, command, measured speed, thrust and torque:

* **b, d**: linear least squares ``T = b w^2 + T0`` and ``Q = d w^2 + Q0`` on the means of
  speed, thrust and torque over the settled end (the last 30 %) of each constant-command
  segment: averaging makes the speed's measurement noise negligible (on raw samples it is an
  error in the regressor and biases b low by about ``sigma_w^2 / mean(w^2)``); with fewer than
  three settled levels, on every sample, with that warning. The offsets ``T0``, ``Q0`` absorb
  a load cell's tare error and are reported, not used; a mostly negative thrust or torque
  column (a stand's sign convention) is flipped, with a note;
* **the command-to-speed map**, when the command is a PWM pulse (µs) or a throttle (0..1):
  a quadratic least-squares fit of the settled speed (the last 30 % of each constant-command
  segment) against the command; with a speed command (rad/s or rpm) the map is the identity;
* **w_min, w_max**: where the data reaches them: with a speed command, the settled speed of
  segments whose command lies beyond what the motor reaches (a plateau); with a PWM or
  throttle command, the map at the command's full-scale ends, if the log holds them;
* **motor_tau** (and ``L`` with ``dead_time=True``): nonlinear least squares (output error)
  of the measured speed against the first-order response to the (mapped, clipped) command,
  integrated exactly between the command changes; the initial speed is a third parameter.

Uncertainties: standard errors from the residual variance and ``(J^T J)^-1`` (linear: the
design matrix), 95 % intervals with Student's t. They are honest when the measurement noise
is independent from sample to sample; a lag-1 autocorrelation of the residuals above 0.5 is
reported as a warning (the intervals are then optimistic). Nothing is guessed: an estimate
the data cannot support (no torque column, no command step, one speed level) is left out
with a note, and a poor fit (R^2 < 0.95) is a warning.

:func:`read_motor_log` reads a CSV with named columns and units (defaults: ``t`` s,
``w_cmd`` rad/s, ``w`` rad/s, ``thrust`` N, ``torque`` N m), or the export of the
RCbenchmark / Tyto Robotics software for the Series 1580/1585 stands (headers such as
``Time (s)``, ``ESC signal (µs)``, ``Thrust (kgf)``, ``Torque (N·m)``,
``Motor Optical Speed (RPM)``; units are taken from the headers).
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats
from scipy.optimize import least_squares

from ..errors import InputError
from ..units import UnitError, unit_factor

__all__ = ["IdentificationError", "MotorLog", "Estimate", "MotorFit", "read_motor_log",
           "identify_motor", "synthetic_motor_log", "COMMAND_KINDS", "plot_motor_fit"]

#: How the command column is expressed.
COMMAND_KINDS = ("speed", "pwm", "throttle")
_SETTLED = 0.3  # fraction of a constant-command segment taken as settled (its end)


class IdentificationError(InputError):
    """A log that cannot be read or identified; the message names the file and the column."""


@dataclass(frozen=True)
class MotorLog:
    """A thrust-stand log in SI units.

    Attributes
    ----------
    t : array
        Time, s, strictly increasing.
    command : array
        The command: rad/s (``kind = "speed"``), µs (``"pwm"``) or 0..1 (``"throttle"``).
    w : array
        Measured rotor speed, rad/s.
    thrust, torque : array or None
        N and N m.
    kind : str
    source : str
    notes : tuple of str
        Cleaning steps applied (rows dropped, ...).
    """

    t: NDArray[np.float64]
    command: NDArray[np.float64]
    w: NDArray[np.float64]
    thrust: NDArray[np.float64] | None
    torque: NDArray[np.float64] | None
    kind: str = "speed"
    source: str = ""
    notes: tuple[str, ...] = ()
    pwm_range: tuple[float, float] = (1000.0, 2000.0)


@dataclass(frozen=True)
class Estimate:
    """A fitted value with its standard error and 95 % interval (SI units)."""

    value: float
    stderr: float
    ci95: tuple[float, float]
    dof: int = 0  # degrees of freedom of the residuals (the interval's Student t)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"value": self.value, "stderr": self.stderr, "ci95": list(self.ci95),
                "dof": self.dof}


@dataclass
class MotorFit:
    """What :func:`identify_motor` found.

    ``b``, ``d``, ``motor_tau``, ``dead_time`` are :class:`Estimate` or None (not identified:
    see ``notes``); ``w_min``, ``w_max`` floats or None; ``stats`` the residual statistics of
    each fit; ``warnings`` what makes an estimate doubtful.
    """

    b: Estimate
    d: Estimate | None
    motor_tau: Estimate | None
    dead_time: Estimate | None
    w_min: float | None
    w_max: float | None
    command_map: tuple[float, ...] | None
    offsets: dict[str, float]
    stats: dict[str, dict[str, float]]
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    model_w: NDArray[np.float64] | None = None

    def vehicle_fields(self) -> dict[str, float]:
        """The identified :class:`~quadlab.Vehicle` fields, SI."""
        out = {"b": self.b.value}
        if self.d is not None:
            out["d"] = self.d.value
        if self.motor_tau is not None:
            out["motor_tau"] = self.motor_tau.value
        if self.w_min is not None:
            out["w_min"] = self.w_min
        if self.w_max is not None:
            out["w_max"] = self.w_max
        return out

    def to_dict(self) -> dict[str, Any]:
        """Everything, JSON-ready."""
        est = {k: (v.to_dict() if isinstance(v, Estimate) else None)
               for k, v in (("b", self.b), ("d", self.d), ("motor_tau", self.motor_tau),
                            ("dead_time", self.dead_time))}
        return _finite_or_none({"estimates": est, "w_min": self.w_min, "w_max": self.w_max,
                "command_map": list(self.command_map) if self.command_map else None,
                "offsets": self.offsets, "residuals": self.stats, "notes": self.notes,
                "warnings": self.warnings, "vehicle_fields": self.vehicle_fields()})


def _finite_or_none(obj: Any) -> Any:
    """NaN and infinities become None (JSON has no such numbers)."""
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


# ------------------------------------------------------------------ reading
_DEFAULT_COLUMNS = {"t": "t", "command": "w_cmd", "w": "w", "thrust": "thrust",
                    "torque": "torque"}
_HEADER_UNIT = re.compile(r"^\s*(.*?)\s*\(([^)]*)\)\s*$")
# the RCbenchmark / Tyto Robotics export: column name -> role
_TYTO = {"time": "t", "esc signal": "command", "thrust": "thrust", "torque": "torque",
         "motor optical speed": "w", "motor electrical speed": "w_electrical"}


#: The largest log read, bytes: about 1.3 million rows of five columns (read and fitted
#: in 7 s, under 0.6 GB; a thrust-stand export of a few minutes at 100 Hz is under 1 MB).
MAX_LOG_BYTES = 64_000_000
#: The largest cell of a log, characters (a number is a few dozen).
MAX_CELL = 1000
#: |value| at most per role, SI units after the unit conversion: beyond, the column holds
#: no measurement (a wrong unit, a corrupt export) and the fit's arithmetic would overflow.
PLAUSIBLE = {"t": 1e7, "command": 1e6, "w": 1e5, "thrust": 1e5, "torque": 1e4}
#: The identify motor option that maps each role to a column.
COLUMN_OPTIONS = {"t": "--time-column", "command": "--command-column", "w": "--speed-column",
                  "w_electrical": "--speed-column", "thrust": "--thrust-column",
                  "torque": "--torque-column"}


def _names(header: list[str], most: int = 20) -> str:
    """The header's names for a message: the first ``most``, each clipped, and the count."""
    shown = ", ".join(h[:40] if h.isprintable() else repr(h[:40]) for h in header[:most])
    return shown + (f", ... ({len(header)} columns)" if len(header) > most else "")


def _read_table(path: Path) -> tuple[list[str], NDArray[np.float64]]:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise IdentificationError(f"log file not found: {path}") from None
    except OSError as exc:
        raise IdentificationError(f"cannot read {path}: {exc.strerror or exc}") from None
    if size > MAX_LOG_BYTES:
        raise IdentificationError(
            f"{path}: {size / 1e6:.0f} MB is beyond the {MAX_LOG_BYTES / 1e6:.0f} MB a log may "
            "have; cut it to the steps of the identification (or decimate it)")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise IdentificationError(f"log file not found: {path}") from None
    except UnicodeDecodeError:
        raise IdentificationError(f"{path}: not a text (UTF-8) CSV file") from None
    except OSError as exc:
        raise IdentificationError(f"cannot read {path}: {exc}") from None
    lines = [line for line in text.splitlines() if line.strip()]
    del text
    reader = csv.reader(lines)
    header: list[str] = []
    data = np.empty((0, 0))
    i = -1
    try:  # row by row into the array: no list of every cell's string
        for row in reader:
            if not header and i < 0:
                header = [h.strip() for h in row]
                data = np.full((len(lines) - 1, len(header)), np.nan)
                i = 0
                continue
            for j, cell in enumerate(row[: len(header)]):
                if len(cell) > MAX_CELL:
                    raise IdentificationError(
                        f"{path}: row {i + 2}, column {j + 1} holds {len(cell)} characters; a "
                        f"cell of a log has at most {MAX_CELL}")
                try:
                    data[i, j] = float(cell)
                except ValueError:
                    pass  # empty or text: NaN, dropped below with a note
            i += 1
    except csv.Error as exc:  # a NUL byte, a huge cell, an unclosed quote, ...
        why = (f"a cell of a log has at most {MAX_CELL} characters" if "field limit" in str(exc)
               else str(exc))
        raise IdentificationError(f"{path}: row {reader.line_num}: not a CSV row ({why})"
                                  ) from None
    if i < 1:
        raise IdentificationError(f"{path}: needs a header line and data rows")
    data = data[:i]  # a quoted cell over several lines leaves fewer rows than lines
    return header, data


def read_motor_log(
    path: str | Path,
    *,
    columns: dict[str, str] | None = None,
    units: dict[str, str] | None = None,
    command: str | None = None,
    motor_poles: int | None = None,
    pwm_range: tuple[float, float] = (1000.0, 2000.0),
) -> MotorLog:
    """Read a thrust-stand CSV into SI units.

    Parameters
    ----------
    columns : dict, optional
        Role (``t``, ``command``, ``w``, ``thrust``, ``torque``) -> column name.
    units : dict, optional
        Role -> unit (``w``: "rad/s" or "rpm"; ``thrust``: "N", "kgf", "gf"; ``torque``:
        "N m", "N mm", "kgf cm"; ``t``: "s", "ms"; ``command``: a speed unit). Headers of the
        form ``Name (unit)`` give their own unit.
    command : {"speed", "pwm", "throttle"}, optional
        What the command column holds (default: ``pwm`` for a Tyto/RCbenchmark export, whose
        ``ESC signal (µs)`` is a pulse, else ``speed``).
    motor_poles : int, optional
        Magnet poles of the motor, to turn an electrical speed (eRPM) into the mechanical one
        when the log has no optical speed.
    pwm_range : (float, float)
        The ESC's pulse range, µs (its ends are ``w_min``/``w_max`` when the log holds them).
    """
    if not isinstance(path, (str, Path)):
        raise IdentificationError(f"path must be a file name, got {type(path).__name__}")
    path = Path(path)
    for name, mapping in (("columns", columns), ("units", units)):
        if mapping is not None and not (
                isinstance(mapping, dict) and all(isinstance(k, str) and isinstance(v, str)
                                                  for k, v in mapping.items())):
            raise IdentificationError(f"{name} must map a role ({', '.join(COLUMN_OPTIONS)}) "
                                      f"to a {'column name' if name == 'columns' else 'unit'}"
                                      f", got {str(mapping)[:60]!r}")
        unknown = sorted(set(mapping or {}) - set(COLUMN_OPTIONS))
        if unknown:
            raise IdentificationError(f"{name}: unknown role(s) {', '.join(map(repr, unknown))}"
                                      f"; roles: {', '.join(COLUMN_OPTIONS)}")
    try:
        lo, hi = (float(v) for v in pwm_range)
    except (TypeError, ValueError):
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        raise IdentificationError(f"pwm_range must be (low, high) µs with 0 <= low < high, got "
                                  f"{str(pwm_range)[:40]!r}")
    pwm_range = (lo, hi)
    if command is not None and command not in COMMAND_KINDS:
        raise IdentificationError(f"command kind must be one of {', '.join(COMMAND_KINDS)}, "
                                  f"got {command!r}")
    if motor_poles is not None and (isinstance(motor_poles, bool) or not isinstance(
            motor_poles, (int, np.integer)) or motor_poles < 2 or motor_poles % 2):
        raise IdentificationError(f"--motor-poles must be an even number >= 2 (the magnet "
                                  f"poles), got {motor_poles!r}")
    header, data = _read_table(path)
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise IdentificationError(f"{path}: duplicate column name(s) {', '.join(dup)}: rename "
                                  "them so that each role maps to one column")
    names = {}
    header_units = {}
    for j, h in enumerate(header):
        m = _HEADER_UNIT.match(h)
        base, unit = (m.group(1), m.group(2)) if m else (h, None)
        names[h] = j
        names.setdefault(base, j)
        names.setdefault(base.lower(), j)
        if unit is not None:
            header_units[j] = unit
    roles = dict(_DEFAULT_COLUMNS)
    tyto = any(h.split("(")[0].strip().lower() in ("esc signal", "motor optical speed",
                                                    "motor electrical speed") for h in header)
    if tyto and not columns:
        roles = {}
        for h in header:
            base = h.split("(")[0].strip().lower()
            if base in _TYTO:
                roles.setdefault(_TYTO[base], h)
    if command is None:
        command = "pwm" if tyto else "speed"
    roles.update(columns or {})
    units = dict(units or {})

    def column(role: str, required: bool) -> NDArray[np.float64] | None:
        name = roles.get(role)
        if name is None or (name not in names and name.lower() not in names):
            if required:
                raise IdentificationError(
                    f"{path}: no column {name!r} for {role!r}; columns found: "
                    f"{_names(header)} (map it with {COLUMN_OPTIONS[role]} NAME)")
            return None
        col = data[:, names.get(name, names.get(name.lower()))].copy()
        if not np.any(np.isfinite(col)):
            if required:
                raise IdentificationError(f"{path}: column {name!r} ({role}) holds no number")
            notes.append(f"column {name!r} ({role}) holds no number: left out")
            return None
        return col

    def needed(role: str) -> NDArray[np.float64]:  # column(role, True): raises if absent
        col = column(role, True)
        assert col is not None
        return col

    def factor(role: str, dimension: str, default: str) -> float:
        name = roles.get(role)
        j = names.get(name) if name is not None else None
        unit = units.get(role) or (header_units.get(j) if j is not None else None) or default
        try:
            return unit_factor(unit, dimension, f"{path}: column {name!r}")
        except UnitError as exc:
            raise IdentificationError(str(exc)) from None

    notes: list[str] = []
    t = needed("t") * factor("t", "time", "s")
    w = column("w", False)
    if w is not None and np.nanmax(np.abs(w)) > 0:
        w = w * factor("w", "angular_speed", "rad/s")
    else:
        we = column("w_electrical", False)
        if we is None:
            if w is not None:
                raise IdentificationError(f"{path}: the speed column {roles.get('w')!r} is "
                                          "zero throughout: the motor never turned")
            needed("w")  # raises with the columns found
        if motor_poles is None:
            raise IdentificationError(
                f"{path}: the log has only the electrical speed "
                f"({roles.get('w_electrical')!r}); give --motor-poles N (an even number of "
                "magnet poles) to turn it into the rotor speed")
        assert we is not None  # needed("w") raised otherwise
        w = we * factor("w_electrical", "angular_speed", "rpm") / (motor_poles / 2)
    cmd = needed("command")
    if command == "speed":
        cmd = cmd * factor("command", "angular_speed", "rad/s")
    thrust = column("thrust", False)
    if thrust is not None:
        thrust = thrust * factor("thrust", "force", "N")
    torque = column("torque", False)
    if torque is not None:
        torque = torque * factor("torque", "torque", "N m")
    # stands differ in their sign conventions: a column that is mostly negative is flipped
    for role, arr in (("thrust", thrust), ("torque", torque)):
        if arr is not None and np.nanmedian(arr) < 0:
            arr *= -1.0
            notes.append(f"the {role} column is negative (the stand's sign convention): its "
                         "sign is flipped")
    arrays = [a for a in (t, cmd, w, thrust, torque) if a is not None]
    bad = ~np.all(np.isfinite(np.column_stack(arrays)), axis=1)
    if bad.all():
        raise IdentificationError(f"{path}: no row has a number in every column used")
    if bad.any():
        if bad.mean() > 0.5:
            raise IdentificationError(f"{path}: {int(bad.sum())} of {bad.size} rows have a "
                                      "missing or non-numeric value; too many to drop")
        notes.append(f"dropped {int(bad.sum())} row(s) with a missing or non-numeric value")
        keep = ~bad
        t, cmd, w = t[keep], cmd[keep], w[keep]
        thrust = thrust[keep] if thrust is not None else None
        torque = torque[keep] if torque is not None else None
    if t.size < 10:
        raise IdentificationError(f"{path}: only {t.size} usable rows; a fit needs at least 10")
    for role, arr in (("t", t), ("command", cmd), ("w", w), ("thrust", thrust),
                      ("torque", torque)):
        if arr is not None and np.max(np.abs(arr)) > PLAUSIBLE[role]:
            k = int(np.argmax(np.abs(arr)))
            raise IdentificationError(
                f"{path}: column {roles.get(role)!r} ({role}) holds {arr[k]:g} (SI units), "
                f"beyond any measurement ({PLAUSIBLE[role]:g}): a wrong unit or a corrupt log")
    if np.any(np.diff(t) <= 0):
        k = int(np.nonzero(np.diff(t) <= 0)[0][0])
        raise IdentificationError(f"{path}: time must increase strictly; row {k + 2} "
                                  f"(t = {t[k + 1]:g} s) does not follow row {k + 1} "
                                  f"(t = {t[k]:g} s)")
    if command == "throttle" and (cmd.min() < 0 or cmd.max() > 1):
        raise IdentificationError(f"{path}: a throttle command must lie within 0..1 (got "
                                  f"{cmd.min():g}..{cmd.max():g}); use --command pwm for µs")
    lo, hi = pwm_range
    span = hi - lo
    if command == "pwm" and (cmd.min() < lo - 0.5 * span or cmd.max() > hi + 0.5 * span):
        raise IdentificationError(
            f"{path}: commands {cmd.min():g}..{cmd.max():g} are not ESC pulses in the range "
            f"{lo:g}..{hi:g} µs (--pwm-range); a throttle in 0..1 is --command throttle, a "
            "speed --command speed")
    return MotorLog(t, cmd, np.abs(w), thrust, torque, command, str(path), tuple(notes),
                    (float(pwm_range[0]), float(pwm_range[1])))


# ------------------------------------------------------------------ fitting
def _linear(X: NDArray, y: NDArray) -> tuple[NDArray, NDArray, dict[str, float]]:
    """Least squares with standard errors and residual statistics."""
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ coef
    dof = max(y.size - X.shape[1], 1)
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.pinv(X.T @ X)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    st = {"n": float(y.size), "rms": math.sqrt(float(np.mean(r * r))),
          "r2": 1.0 - float(r @ r) / ss_tot if ss_tot > 0 else math.nan,
          "lag1_autocorrelation": _lag1(r)}
    return coef, np.sqrt(np.diag(cov)), st


def _lag1(r: NDArray) -> float:
    r = r - r.mean()
    den = float(r @ r)
    return float(r[:-1] @ r[1:]) / den if den > 0 else 0.0


def _estimate(value: float, se: float, dof: int) -> Estimate:
    q = float(stats.t.ppf(0.975, max(dof, 1)))
    return Estimate(float(value), float(se), (float(value - q * se), float(value + q * se)),
                    int(max(dof, 1)))


def _segments(cmd: NDArray) -> list[tuple[int, int]]:
    """[start, end) of each run of a constant command."""
    change = np.nonzero(np.diff(cmd) != 0)[0] + 1
    bounds = np.concatenate([[0], change, [cmd.size]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def _settled(log: MotorLog, min_samples: int
             ) -> list[tuple[float, float, float, float]]:
    """``(command, speed, thrust, torque)``: the means over the settled end (the last
    :data:`_SETTLED` part) of each constant-command segment of at least ``min_samples``
    (NaN for a column the log does not have).
    """
    out = []
    for a, b in _segments(log.command):
        if b - a < min_samples:
            continue
        k = a + int(math.floor((1 - _SETTLED) * (b - a)))
        out.append((float(log.command[a]), float(np.mean(log.w[k:b])),
                    float(np.mean(log.thrust[k:b])) if log.thrust is not None else math.nan,
                    float(np.mean(log.torque[k:b])) if log.torque is not None else math.nan))
    return out


def _response(params: NDArray, t: NDArray, change_t: NDArray, levels: NDArray,
              dead: bool) -> NDArray:
    """First-order response at the times ``t`` to a piecewise-constant target: ``levels[i]``
    from ``change_t[i]`` (plus the dead time) on, ``levels[0]`` before; from ``w0`` at
    ``t[0]``. Exact between the changes (``params = [tau, w0]`` or ``[tau, w0, L]``).
    """
    tau, w = float(params[0]), float(params[1])
    delay = float(params[2]) if dead else 0.0
    bps = np.concatenate([[t[0]], change_t[1:] + delay])
    starts = np.searchsorted(t, bps, side="left")
    out = np.empty_like(t)
    for i, lev in enumerate(levels):
        lo = bps[i]
        end = starts[i + 1] if i + 1 < bps.size else t.size
        seg = slice(starts[i], end)
        out[seg] = lev + (w - lev) * np.exp(-(t[seg] - lo) / tau)
        if i + 1 < bps.size:
            w = lev + (w - lev) * math.exp(-(bps[i + 1] - lo) / tau)
    return out


def identify_motor(log: MotorLog, *, dead_time: bool = False) -> MotorFit:
    """Fit the rotor model to a log (see the module docstring).

    Raises
    ------
    IdentificationError
        A log that does not identify the model, also where the fit's arithmetic fails
        (a singular or non-finite least-squares problem).
    """
    if not isinstance(log, MotorLog):
        raise IdentificationError(f"log must be a MotorLog (read_motor_log(...)), got "
                                  f"{type(log).__name__}")
    try:
        return _identify_motor(log, dead_time)
    except IdentificationError:
        raise
    except (np.linalg.LinAlgError, FloatingPointError, OverflowError, ValueError) as exc:
        raise IdentificationError(f"{log.source}: the fit failed on these numbers ({exc}); "
                                  "check the columns' units and values") from None


def _identify_motor(log: MotorLog, dead_time: bool) -> MotorFit:
    notes = list(log.notes)
    warnings: list[str] = []
    # thrust and drag factors
    if log.thrust is None:
        raise IdentificationError(f"{log.source}: a thrust column is needed to identify b")
    stats_: dict[str, dict[str, float]] = {}
    offsets = {}
    steady = _settled(log, 8)
    if len(steady) >= 3:
        # the means over the settled end of each constant-command segment: averaging makes
        # the speed's noise (a regressor error, which would bias b low) negligible
        wv = np.array([r[1] for r in steady]) ** 2
        tv = np.array([r[2] for r in steady])
        qv = np.array([r[3] for r in steady]) if log.torque is not None else None
        method = f"the means of {len(steady)} settled segments"
    else:
        wv, tv, qv = log.w**2, log.thrust, log.torque
        method = "every sample"
        warnings.append("fewer than 3 settled command levels: b and d are fitted on every "
                        "sample, where noise on the measured speed biases them low by about "
                        "sigma_w^2 / mean(w^2)")
    notes.append(f"b and d: least squares on {method}")
    spread = (math.sqrt(wv.max()) - math.sqrt(wv.min())) / max(math.sqrt(wv.max()), 1e-12)
    if spread < 0.2:
        warnings.append(f"the speed spans only {100 * spread:.0f} % of its maximum (one speed "
                        "level): b and d are fitted through the origin (no tare offset), and "
                        "they depend on that assumption")
        X = wv[:, None]
    else:
        X = np.column_stack([wv, np.ones_like(wv)])
    coef, se, st = _linear(X, tv)
    b = _estimate(coef[0], se[0], wv.size - X.shape[1])
    stats_["thrust"] = st
    offsets["thrust_N"] = float(coef[1]) if X.shape[1] == 2 else 0.0
    d = None
    if qv is None:
        notes.append("no torque column: d is not identified (keep the vehicle's)")
    else:
        coef, se_d, st = _linear(X, qv)
        d = _estimate(coef[0], se_d[0], wv.size - X.shape[1])
        stats_["torque"] = st
        offsets["torque_Nm"] = float(coef[1]) if X.shape[1] == 2 else 0.0
    for name, est in (("thrust", b), ("torque", d)):
        if est is not None and not (math.isfinite(est.value) and est.value > 0):
            raise IdentificationError(
                f"{log.source}: the fitted {'b' if name == 'thrust' else 'd'} = "
                f"{est.value:.4g} is not positive: the {name} does not grow with the speed "
                "(check the column, its units and the stand's calibration)")
    for name, st in stats_.items():
        if not st["r2"] >= 0.95:
            warnings.append(f"the {name} fit is poor (R^2 = {st['r2']:.3f}): check the "
                            "columns and units, or the stand")
    # command -> speed map, speed limits
    settled = [(c, ws) for c, ws, _, _ in _settled(log, 4)]
    levels = sorted({c for c, _ in settled})
    command_map: tuple[float, ...] | None = None
    w_min = w_max = None
    if log.kind == "speed":
        target = log.command.copy()
        tracking = [(c, ws) for c, ws in settled if abs(ws - c) <= 0.02 * max(abs(c), 1.0)]
        beyond_hi = [(c, ws) for c, ws in settled if c > ws * 1.03 and c - ws > 1.0
                     and tracking and ws >= max(t for _, t in tracking) * 0.98]
        beyond_lo = [(c, ws) for c, ws in settled if c < ws * 0.97 and ws - c > 1.0
                     and tracking and ws <= min(t for _, t in tracking) * 1.02]
        if len(tracking) < max(1, len(settled) // 2):
            ratio = np.median([ws / c for c, ws in settled if c != 0] or [math.nan])
            warnings.append(
                f"the settled speed does not follow the speed command (median ratio "
                f"{ratio:.3g}): the command may be a PWM pulse or a throttle (--command pwm "
                "or throttle), or in other units (--command-unit); w_min and w_max are not "
                "identified and motor_tau assumes the motor reaches its command")
            beyond_hi, beyond_lo = [], []
        if beyond_hi:
            w_max = float(np.mean([ws for _, ws in beyond_hi]))
            notes.append(f"w_max = {w_max:.4g} rad/s: the speed levels off below "
                         f"{len(beyond_hi)} command level(s)")
        else:
            notes.append("w_max: the data does not reach the motor's top speed")
        if beyond_lo:
            w_min = float(np.mean([ws for _, ws in beyond_lo]))
            notes.append(f"w_min = {w_min:.4g} rad/s: the speed stays above "
                         f"{len(beyond_lo)} lower command level(s) (idle)")
        else:
            notes.append("w_min: the data does not show a minimum (idle) speed")
        target = np.clip(target, w_min if w_min is not None else -np.inf,
                         w_max if w_max is not None else np.inf)
    else:
        if len(levels) < 2:
            raise IdentificationError(f"{log.source}: the command holds one level only; a "
                                      "map from command to speed needs two or more")
        u = np.array([c for c, _ in settled])
        ws = np.array([w for _, w in settled])
        deg = 2 if len(levels) >= 4 else 1
        coeffs = np.polyfit(u, ws, deg)
        command_map = tuple(float(c) for c in coeffs)
        target = np.maximum(np.polyval(coeffs, log.command), 0.0)
        full = (0.0, 1.0) if log.kind == "throttle" else log.pwm_range
        span = full[1] - full[0]
        if abs(log.command.max() - full[1]) <= 0.01 * span:
            w_max = float(np.polyval(coeffs, full[1]))
            notes.append(f"w_max = {w_max:.4g} rad/s: the speed at full command")
        else:
            notes.append("w_max: the log does not reach full command")
        if abs(log.command.min() - full[0]) <= 0.01 * span and np.polyval(coeffs, full[0]) > 0:
            w_min = float(np.polyval(coeffs, full[0]))
            notes.append(f"w_min = {w_min:.4g} rad/s: the speed at the lowest command")
        else:
            notes.append("w_min: the log does not hold the lowest command")
    # motor time constant
    tau = dead = None
    model_w = None
    segs = _segments(target)
    rng = max(float(log.w.max() - log.w.min()), 1e-12)
    steps = [a for a, _ in segs[1:] if abs(target[a] - target[a - 1]) > 0.02 * rng]
    if not steps:
        notes.append("motor_tau is not identified: the command has no step")
    else:
        change_idx = np.array([a for a, _ in segs])
        change_t = log.t[change_idx]
        levels_t = target[change_idx]
        dt = float(np.median(np.diff(log.t)))
        tau0 = _tau_guess(log, target, steps, dt)
        p0 = [tau0, float(log.w[0])] + ([dt] if dead_time else [])
        lo = [dt / 20, -np.inf] + ([0.0] if dead_time else [])
        hi = [1e3, np.inf] + ([10.0] if dead_time else [])

        def resid(p: NDArray) -> NDArray:
            return _response(p, log.t, change_t, levels_t, dead_time) - log.w

        sol = least_squares(resid, p0, bounds=(lo, hi), x_scale=[tau0, rng] +
                            ([dt] if dead_time else []))
        r = sol.fun
        dof = max(r.size - len(p0), 1)
        s2 = float(r @ r) / dof
        try:
            cov = s2 * np.linalg.inv(sol.jac.T @ sol.jac)
            se_p = np.sqrt(np.diag(cov))
        except np.linalg.LinAlgError:
            se_p = np.full(len(p0), np.nan)
            warnings.append("motor_tau: the fit's Jacobian is singular; no interval")
        tau = _estimate(sol.x[0], se_p[0], dof)
        if dead_time:
            dead = _estimate(sol.x[2], se_p[2], dof)
        model_w = r + log.w
        ss_tot = float(np.sum((log.w - log.w.mean()) ** 2))
        stats_["speed"] = {"n": float(r.size), "rms": math.sqrt(float(np.mean(r * r))),
                           "r2": 1 - float(r @ r) / ss_tot if ss_tot > 0 else math.nan,
                           "lag1_autocorrelation": _lag1(r), "steps": float(len(steps))}
        if tau.value < 2 * dt:
            warnings.append(f"motor_tau = {tau.value:.3g} s is below two sample periods "
                            f"({dt:.3g} s): sample faster to identify it")
        if stats_["speed"]["r2"] < 0.95:
            warnings.append(f"the speed response fits a first-order lag poorly (R^2 = "
                            f"{stats_['speed']['r2']:.3f})")
    for name, st in stats_.items():
        if st["lag1_autocorrelation"] > 0.5:
            warnings.append(f"the {name} residuals are correlated from sample to sample "
                            f"(lag-1 autocorrelation {st['lag1_autocorrelation']:.2f}): the "
                            "intervals assume independent noise and are optimistic")
    return MotorFit(b, d, tau, dead, w_min, w_max, command_map, offsets, stats_, notes,
                    warnings, model_w)


def _tau_guess(log: MotorLog, target: NDArray, steps: list[int], dt: float) -> float:
    """63 % rise time of the largest step: a starting point for the fit."""
    k = max(steps, key=lambda a: abs(target[a] - target[a - 1]))
    w_start, w_end = log.w[k - 1], target[k]
    level = w_start + 0.632 * (w_end - w_start)
    after = log.w[k:]
    hit = np.nonzero((after - level) * np.sign(w_end - w_start) >= 0)[0]
    guess = (log.t[k + hit[0]] - log.t[k - 1]) if hit.size else 10 * dt
    return float(max(guess, dt / 2))


# ------------------------------------------------------------------ synthetic logs
def synthetic_motor_log(
    *, b: float, d: float, motor_tau: float, w_max: float | None = None,
    levels: tuple[float, ...] = (200.0, 600.0, 300.0, 800.0, 450.0, 700.0),
    hold: float = 0.6, rate: float = 500.0, noise: tuple[float, float, float] = (0.0, 0.0, 0.0),
    dead_time: float = 0.0, seed: int = 0,
) -> MotorLog:
    """A log from quadlab's own motor model: speed commands (rad/s) held ``hold`` s each,
    the rotor speed by the exact first-order response (clipped at ``w_max``), thrust and
    torque ``b w^2``, ``d w^2``; independent Gaussian noise of ``noise = (speed rad/s,
    thrust N, torque N m)`` standard deviations, seeded.
    """
    rng = np.random.default_rng(seed)
    n = int(round(hold * len(levels) * rate))
    t = np.arange(n) / rate
    cmd = np.array(levels, dtype=float)[np.minimum((t / hold).astype(int), len(levels) - 1)]
    target = np.minimum(cmd, w_max) if w_max is not None else cmd
    change_idx = np.array([a for a, _ in _segments(target)])
    w = _response(np.array([motor_tau, target[0], dead_time]), t, t[change_idx],
                  target[change_idx], dead_time > 0)
    thrust = b * w**2 + noise[1] * rng.standard_normal(n)
    torque = d * w**2 + noise[2] * rng.standard_normal(n)
    w_meas = w + noise[0] * rng.standard_normal(n)
    return MotorLog(t, cmd, w_meas, thrust, torque, "speed", "synthetic")


# ------------------------------------------------------------------ figures
def plot_motor_fit(log: MotorLog, fit: MotorFit, path: str | Path) -> Path:
    """Thrust and torque against w^2 with the fitted lines, and the speed against the
    first-order model.
    """
    from ..report.figures import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    w2 = log.w**2
    x = np.linspace(0, w2.max(), 50)
    axes[0].plot(w2, log.thrust, ".", ms=2, alpha=0.4, label="measured")
    axes[0].plot(x, fit.b.value * x + fit.offsets.get("thrust_N", 0.0), "r-",
                 label=f"b = {fit.b.value:.4g} N s^2")
    axes[0].set_xlabel("w^2 [rad^2/s^2]")
    axes[0].set_ylabel("thrust [N]")
    if log.torque is not None and fit.d is not None:
        axes[1].plot(w2, np.abs(log.torque), ".", ms=2, alpha=0.4, label="measured")
        axes[1].plot(x, fit.d.value * x + fit.offsets.get("torque_Nm", 0.0), "r-",
                     label=f"d = {fit.d.value:.4g} N m s^2")
    axes[1].set_xlabel("w^2 [rad^2/s^2]")
    axes[1].set_ylabel("torque [N m]")
    axes[2].plot(log.t, log.w, ".", ms=2, alpha=0.4, label="measured")
    if fit.model_w is not None and fit.motor_tau is not None:
        axes[2].plot(log.t, fit.model_w, "r-", lw=1,
                     label=f"first order, tau = {fit.motor_tau.value:.4g} s")
    axes[2].set_xlabel("t [s]")
    axes[2].set_ylabel("w [rad/s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"motor identification: {Path(log.source).name}", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
