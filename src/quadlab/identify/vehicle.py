r"""Identification of the whole vehicle (b, d, inertia, motor lag) from a flight log.

The known quantities (mass ``m``, arm length ``l``, layout, ``g``, rotor inertia ``Jr``) come
from a base :class:`~quadlab.Vehicle`; the log gives the body rates ``omega = (p, q, r)``
(gyro, rad/s), the specific force ``f`` (accelerometer, m/s^2), both in the body frame of
``frame`` (FLU, or FRD as PX4 logs), and the rotor speeds ``w1..w4`` (rad/s, quadlab's motor
numbering, docs/conventions.md), optionally the commanded speeds ``w_cmd1..w_cmd4``.

The equations are those of quadlab's plant (the mixer and the quaternion plant's Euler
equations):

* **thrust**: ``sigma f_z = (b / m) sum w_k^2`` (sigma = +1 in FLU, -1 in FRD; no drag along
  z_b): ordinary least squares through the origin on every sample (the accelerometer's noise
  is white; an accelerometer bias enters b as ``bias / |f_z|``: 0.5 % for 0.05 m/s^2);
* **roll and pitch**: ``Ixx pdot = l U2(b, w^2) - (Izz - Iyy) q r - G q`` and
  ``Iyy qdot = l U3 + ... + G p``, with ``G = sigma Jr sum(s_k w_k)`` the rotors' gyroscopic
  term (``Jr`` from the base): the torque is known once ``b`` is, so each axis is a linear
  regression of the angular acceleration on the torque and the coupling product (whose
  coefficient, ``(Izz - Iyy)/Ixx``, is fitted freely): ``1/Ixx`` and ``1/Iyy``;
* **yaw**: ``Izz rdot = d sum(-s_k w_k^2) - (Iyy - Ixx) p q``: the torque is ``d`` times a
  known signal, so a yaw log fixes ``d / Izz`` and not the two (scaling both leaves the
  motion unchanged). quadlab fits the ratio and takes one of the two from the base vehicle
  (``hold = "Izz"``, the default: d is fitted; ``hold = "d"``: Izz is fitted), and says so;
* **motor_tau** (with the commanded speeds): the first-order lag's exact discrete form
  ``w[k+1] - c[k] = a (w[k] - c[k])``, ``a = exp(-dt / motor_tau)``, pooled over the four
  motors (the command held over each sample interval; the alignment ``c[k]`` or ``c[k+1]``
  with the smaller residual is taken, with a note), instrumented by ``w[k-1] - c[k]``.

Derivatives: the angular acceleration is a Savitzky-Golay derivative of the gyro (cubic,
``window_s`` wide, 0.06 s by default), and the regressors are smoothed by the same filter
(value, not derivative), so that both sides of each equation see the same filter. The noise
of a Savitzky-Golay derivative is correlated over its window: the regressions use one row
per window (disjoint windows), whose errors are independent, so that the standard errors
hold. The torques come from the logged rotor speeds, whose noise would bias least squares
(an error in the regressor); each fit is also an instrumental-variable regression, the
instruments being the regressors of the two neighbouring windows (for motor_tau, the speed
one sample earlier), whose noise is independent of the row's, taken when it differs from
least squares by more than :data:`HAUSMAN` standard errors of the difference. Every
estimate gets its standard error and a 95 % interval (Student's t); those of ``Ixx``,
``Iyy``, ``d`` include the uncertainty of ``b`` they depend on (relative errors added in
quadrature). The first ``1 - holdout`` of the log is fitted; the rest validates
(:func:`predict_rates`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..mixer import SPIN, mixing_matrix
from ..units import UnitError, unit_factor
from ..vehicle import Vehicle
from . import (
    _HEADER_UNIT,
    Estimate,
    IdentificationError,
    _estimate,
    _finite_or_none,
    _lag1,
    _names,
    _read_table,
)

__all__ = ["VehicleLog", "VehicleFit", "read_vehicle_log", "identify_vehicle", "predict_rates",
           "plot_vehicle_fit", "ROLES", "GROUPS", "BODY_FRAMES"]

BODY_FRAMES = ("FLU", "FRD")
#: The log's roles, by group: the group's option maps its columns (comma-separated).
GROUPS = {"t": ("t",), "rates": ("p", "q", "r"), "accel": ("ax", "ay", "az"),
          "w": ("w1", "w2", "w3", "w4"), "w_cmd": ("w_cmd1", "w_cmd2", "w_cmd3", "w_cmd4")}
ROLES = tuple(r for g in GROUPS.values() for r in g)
#: The identify vehicle option of each group.
GROUP_OPTIONS = {"t": "--time-column", "rates": "--rate-columns", "accel": "--accel-columns",
                 "w": "--speed-columns", "w_cmd": "--command-columns"}
_UNIT_OPTIONS = {"t": "--time-unit", "rates": "--rate-unit", "accel": "--accel-unit",
                 "w": "--speed-unit", "w_cmd": "--speed-unit"}
_DIMENSION = {"t": "time", "rates": "angular_speed", "accel": "acceleration",
              "w": "angular_speed", "w_cmd": "angular_speed"}
_DEFAULT_UNIT = {"t": "s", "rates": "rad/s", "accel": "m/s^2", "w": "rad/s", "w_cmd": "rad/s"}
_EXTRA_UNITS = {"rates": {"deg/s": math.pi / 180.0, "dps": math.pi / 180.0},
                "accel": {"g": 9.80665}}
#: |value| at most per group, SI: beyond, a wrong unit or a corrupt log.
PLAUSIBLE = {"t": 1e7, "rates": 200.0, "accel": 2000.0, "w": 1e5, "w_cmd": 1e5}
#: The shortest log fitted, s, and the fewest rows.
MIN_DURATION = 3.0
MIN_ROWS = 200
#: A motor at its highest logged speed (within 0.1 % of it) on more than this share of the
#: rows is saturated: its thrust is not what the controller asked and the flight is not
#: the excitation the fit needs.
SATURATED_SHARE = 0.2
#: A sample interval beyond this many times the median is a gap (an error); shorter
#: deviations (jitter, above 5 %) are resampled onto a uniform grid.
MAX_JITTER = 1.5


@dataclass(frozen=True)
class VehicleLog:
    """A flight log in SI units: ``t`` (n,), ``omega`` (n, 3) rad/s, ``f`` (n, 3) m/s^2 in
    the body frame ``frame``, ``w`` (n, 4) rad/s in quadlab's motor numbering, ``w_cmd``
    (n, 4) or None. ``speeds_from_commands``: ``w`` is not measured but derived from the
    motor commands (a PX4 ULog's ``actuator_motors`` or ``actuator_outputs``): the speed
    whose thrust ``b w^2`` is the command's share ``T / T_max`` of the rotor's full thrust
    ``T_max = b w_max^2``, with the base vehicle's ``w_max`` and ``motor_tau``; the fit then
    identifies ``T_max`` and gives ``b`` for that ``w_max``, and motor_tau is held.
    """

    t: NDArray[np.float64]
    omega: NDArray[np.float64]
    f: NDArray[np.float64]
    w: NDArray[np.float64]
    w_cmd: NDArray[np.float64] | None = None
    frame: str = "FLU"
    source: str = ""
    notes: tuple[str, ...] = ()
    speeds_from_commands: bool = False


@dataclass
class VehicleFit:
    """What :func:`identify_vehicle` found: ``estimates`` (name -> :class:`Estimate`, SI),
    ``held`` (fields taken from the base vehicle, with why), the complete ``vehicle``, the
    residual ``stats``, the ``validation`` (RMS of the predicted rates on the held-out part),
    ``notes`` and ``warnings``.
    """

    estimates: dict[str, Estimate]
    held: dict[str, str]
    vehicle: Vehicle
    stats: dict[str, dict[str, float]]
    validation: dict[str, Any]
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)
    series: dict[str, NDArray[np.float64]] = field(default_factory=dict, repr=False)

    def vehicle_fields(self) -> dict[str, float]:
        """The identified :class:`~quadlab.Vehicle` fields, SI."""
        return {k: e.value for k, e in self.estimates.items() if k in _VEHICLE_FIELDS}

    def to_dict(self) -> dict[str, Any]:
        """Everything but the series, JSON-ready."""
        return _finite_or_none({
            "estimates": {k: e.to_dict() for k, e in self.estimates.items()},
            "held": self.held, "vehicle_fields": self.vehicle_fields(),
            "residuals": self.stats, "validation": self.validation, "settings": self.settings,
            "notes": self.notes, "warnings": self.warnings})


_VEHICLE_FIELDS = ("b", "d", "Ixx", "Iyy", "Izz", "motor_tau")


# ------------------------------------------------------------------ reading
def _unit(group: str, unit: str | None, what: str) -> float:
    unit = unit or _DEFAULT_UNIT[group]
    extra = _EXTRA_UNITS.get(group, {})
    if unit.strip() in extra:
        return extra[unit.strip()]
    try:
        return unit_factor(unit, _DIMENSION[group], what)
    except UnitError as exc:
        more = f" (or {', '.join(extra)})" if extra else ""
        raise IdentificationError(f"{exc}{more}") from None


def read_vehicle_log(
    path: str | Path, *, columns: dict[str, str] | None = None,
    units: dict[str, str] | None = None, frame: str = "FLU",
) -> VehicleLog:
    """Read a flight-log CSV into SI units.

    Parameters
    ----------
    columns : dict, optional
        Role (``t, p, q, r, ax, ay, az, w1..w4, w_cmd1..w_cmd4``) -> column name (defaults:
        the role's name). The commanded speeds are optional.
    units : dict, optional
        Group (``t``: s, ms; ``rates``: rad/s, deg/s; ``accel``: m/s^2, g; ``w`` and
        ``w_cmd``: rad/s, rpm, Hz) -> unit.
    frame : {"FLU", "FRD"}
        The body frame of the rates and the specific force.

    Raises
    ------
    IdentificationError
        A log quadlab cannot fit: the message names the row and the column.
    """
    if not isinstance(path, (str, Path)):
        raise IdentificationError(f"path must be a file name, got {type(path).__name__}")
    path = Path(path)
    if frame not in BODY_FRAMES:
        raise IdentificationError(f"frame must be one of {', '.join(BODY_FRAMES)}, got "
                                  f"{frame!r}")
    for name, mapping, keys in (("columns", columns, ROLES), ("units", units, tuple(GROUPS))):
        if mapping is None:
            continue
        if not (isinstance(mapping, dict) and all(isinstance(k, str) and isinstance(v, str)
                                                  for k, v in mapping.items())):
            raise IdentificationError(f"{name} must map names to strings, got "
                                      f"{str(mapping)[:60]!r}")
        unknown = sorted(set(mapping) - set(keys))
        if unknown:
            raise IdentificationError(f"{name}: unknown key(s) {', '.join(map(repr, unknown))}"
                                      f"; keys: {', '.join(keys)}")
    header, data = _read_table(path)
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise IdentificationError(f"{path}: duplicate column name(s) {', '.join(dup)}")
    index: dict[str, int] = {}
    header_units: dict[int, str] = {}
    for j, h in enumerate(header):  # "p (deg/s)": the column p, in deg/s
        index[h] = j
        m = _HEADER_UNIT.match(h)
        if m:
            index.setdefault(m.group(1), j)
            header_units[j] = m.group(2)
    roles = {r: r for r in ROLES}
    roles.update(columns or {})
    units = dict(units or {})

    def group_of(role: str) -> str:
        return next(g for g, rs in GROUPS.items() if role in rs)

    have_cmd = all(roles[r] in index for r in GROUPS["w_cmd"])
    if any(roles[r] in index for r in GROUPS["w_cmd"]) and not have_cmd:
        missing = [roles[r] for r in GROUPS["w_cmd"] if roles[r] not in index]
        raise IdentificationError(f"{path}: commanded speeds need all four columns; missing "
                                  f"{', '.join(map(repr, missing))} (map them with "
                                  f"{GROUP_OPTIONS['w_cmd']} A,B,C,D)")
    used = [r for r in ROLES if have_cmd or not r.startswith("w_cmd")]
    for r in used:
        if roles[r] not in index:
            g = group_of(r)
            raise IdentificationError(
                f"{path}: no column {roles[r]!r} for {r!r}; columns found: {_names(header)} "
                f"(map it with {GROUP_OPTIONS[g]} {','.join(roles[x] for x in GROUPS[g])})")
    cols = {}
    for r in used:
        g = group_of(r)
        j = index[roles[r]]
        cols[r] = data[:, j] * _unit(g, units.get(g) or header_units.get(j),
                                     f"{path}: column {roles[r]!r}")
    block = np.column_stack([cols[r] for r in used])
    bad = ~np.isfinite(block)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise IdentificationError(
            f"{path}: row {i + 2}, column {roles[used[j]]!r}: not a number (empty or text; "
            f"{int(bad.any(axis=1).sum())} row(s) like it). A flight log is differentiated in "
            "time, so rows cannot be dropped: cut the log before or after them")
    n = block.shape[0]
    for r in used:
        g = group_of(r)
        big = np.abs(cols[r]) > PLAUSIBLE[g]
        if big.any():
            i = int(np.argmax(big))
            raise IdentificationError(
                f"{path}: row {i + 2}, column {roles[r]!r}: {cols[r][i]:g} (SI) is beyond any "
                f"measurement ({PLAUSIBLE[g]:g}): a wrong unit ({_UNIT_OPTIONS[g]})?")
    t = cols["t"]
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.nonzero(dt <= 0)[0][0])
        raise IdentificationError(f"{path}: row {k + 3}, column {roles['t']!r}: time must "
                                  f"increase strictly (t = {t[k + 1]:g} s follows "
                                  f"t = {t[k]:g} s at row {k + 2})")
    if n < MIN_ROWS or t[-1] - t[0] < MIN_DURATION:
        raise IdentificationError(f"{path}: {n} rows over {t[-1] - t[0]:.3g} s: too short; the "
                                  f"fit needs at least {MIN_ROWS} rows and {MIN_DURATION:g} s "
                                  "of flight (a minute with roll, pitch and yaw steps is good)")
    med = float(np.median(dt))
    gap = dt > MAX_JITTER * med
    notes: list[str] = []
    if gap.any():
        k = int(np.nonzero(gap)[0][0])
        raise IdentificationError(
            f"{path}: row {k + 3}, column {roles['t']!r}: the sample interval "
            f"{dt[k]:.4g} s is a gap in a log sampled every {med:.4g} s; the derivative needs "
            "the samples without gaps: cut the log at the gap")
    if np.any(np.abs(dt - med) > 0.05 * med):  # jitter: onto a uniform grid
        grid = t[0] + med * np.arange(int(np.floor((t[-1] - t[0]) / med)) + 1)
        for r in used:
            if r != "t":
                cols[r] = np.interp(grid, t, cols[r])
        notes.append(f"the sample interval varies by up to "
                     f"{100 * float(np.max(np.abs(dt - med))) / med:.0f} % of {med:.4g} s: the "
                     f"log is resampled (linear interpolation) onto {grid.size} uniform samples")
        cols["t"] = t = grid
        n = t.size
    w = check_speeds(np.column_stack([cols[r] for r in GROUPS["w"]]),
                     [roles[r] for r in GROUPS["w"]], str(path), notes)
    w_cmd = np.column_stack([cols[r] for r in GROUPS["w_cmd"]]) if have_cmd else None
    return VehicleLog(t, np.column_stack([cols["p"], cols["q"], cols["r"]]),
                      np.column_stack([cols["ax"], cols["ay"], cols["az"]]), w, w_cmd, frame,
                      str(path), tuple(notes))


def check_speeds(w: NDArray[np.float64], names: list[str], source: str,
                 notes: list[str]) -> NDArray[np.float64]:
    """The rotor speeds (n, 4), rad/s, checked: a column that is constant, saturated (at its
    top on more than :data:`SATURATED_SHARE` of the rows) or negative among positive values
    is an error naming it and the row; one negative throughout is its magnitude (a note).
    ``names``: the columns (or topics' fields) the speeds come from.
    """
    w = np.array(w, dtype=float)
    n = w.shape[0]
    for k in range(4):
        col = w[:, k]
        name = names[k]
        if np.ptp(col) <= 1e-9 * max(float(np.max(np.abs(col))), 1.0):
            raise IdentificationError(f"{source}: column {name!r} (motor {k + 1}) is constant "
                                      f"({col[0]:g} rad/s) from row 2 to row {n + 1}: a motor "
                                      "that does not change speed carries no information (a "
                                      "wrong column, or a dead ESC telemetry)")
        if np.all(col <= 0):  # a signed speed (its spin's sign): the magnitude
            w[:, k] = col = -col
            notes.append(f"column {name!r} holds negative speeds throughout (a signed spin): "
                         "its magnitude is used (the spin comes from the motor numbering)")
        elif np.any(col < 0):
            i = int(np.argmax(col < 0))
            raise IdentificationError(f"{source}: row {i + 2}, column {name!r}: a negative "
                                      f"rotor speed ({col[i]:g} rad/s) in a column of positive "
                                      "ones; quadlab's speeds are magnitudes (the spin comes "
                                      "from the motor numbering)")
        top = col >= col.max() * (1 - 1e-3)
        if top.mean() > SATURATED_SHARE:
            i = int(np.argmax(top))
            raise IdentificationError(
                f"{source}: column {name!r} (motor {k + 1}) sits at its highest speed "
                f"{col.max():g} rad/s on {100 * top.mean():.0f} % of the rows (from row "
                f"{i + 2}): saturated; fly with less aggressive inputs (or cut those parts)")
    return w


def write_vehicle_log(log: VehicleLog, path: str | Path) -> Path:
    """The log as a CSV of the default columns (SI units)."""
    cols = [log.t[:, None], log.omega, log.f, log.w]
    names = list(ROLES[:11])
    if log.w_cmd is not None:
        cols.append(log.w_cmd)
        names += list(GROUPS["w_cmd"])
    block = np.hstack(cols)
    lines = [",".join(names)] + [",".join(f"{v:.6g}" for v in row) for row in block]
    path = Path(path)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


# ------------------------------------------------------------------ fitting
def _ols(X: NDArray, y: NDArray, Z: NDArray | None = None
         ) -> tuple[NDArray, NDArray, dict[str, float]]:
    """Least squares with standard errors, residual statistics and the condition number
    of the column-scaled regressor; with instruments ``Z`` (same shape as ``X``), the
    instrumental-variable estimate ``(Z'X)^-1 Z'y`` and its covariance
    ``s^2 (Z'X)^-1 Z'Z (X'Z)^-1``.
    """
    scale = np.sqrt(np.sum(X * X, axis=0))
    scale[scale == 0] = 1.0
    Xs = X / scale
    if Z is None:
        coef_s, *_ = np.linalg.lstsq(Xs, y, rcond=None)
    else:
        zscale = np.sqrt(np.sum(Z * Z, axis=0))
        zscale[zscale == 0] = 1.0
        Zs = Z / zscale
        ZX_inv = np.linalg.inv(Zs.T @ Xs)
        coef_s = ZX_inv @ (Zs.T @ y)
    r = y - Xs @ coef_s
    dof = max(y.size - X.shape[1], 1)
    s2 = float(r @ r) / dof
    cov_s = (s2 * np.linalg.pinv(Xs.T @ Xs) if Z is None
             else s2 * ZX_inv @ (Zs.T @ Zs) @ ZX_inv.T)
    coef = coef_s / scale
    se = np.sqrt(np.diag(cov_s)) / scale
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    st = {"n": float(y.size), "rms": math.sqrt(float(np.mean(r * r))),
          "r2": 1.0 - float(r @ r) / ss_tot if ss_tot > 0 else math.nan,
          "lag1_autocorrelation": _lag1(r), "condition": float(np.linalg.cond(Xs))}
    return coef, se, st


#: The Durbin-Wu-Hausman statistic beyond which the instrumental-variable fit is taken:
#: least squares and IV differ by more than this many standard errors of their difference.
HAUSMAN = 3.0


def _fit(X: NDArray, y: NDArray, Z: NDArray, name: str, notes: list[str] | None
         ) -> tuple[NDArray, NDArray, dict[str, float]]:
    """Least squares, or the instrumental-variable fit when the two differ significantly
    in the first coefficient (a Durbin-Wu-Hausman test: noise on the regressor, the logged
    speeds, shows as that difference). Without such noise least squares is the more
    precise and is kept; the choice is noted.
    """
    ols = _ols(X, y)
    iv = _ols(X, y, Z)
    diff = float(iv[0][0] - ols[0][0])
    spread = math.sqrt(max(float(iv[1][0]) ** 2 - float(ols[1][0]) ** 2, 0.0))
    stat = abs(diff) / spread if spread > 0 else (math.inf if diff else 0.0)
    chosen = iv if stat > HAUSMAN else ols
    chosen[2]["hausman"] = stat
    chosen[2]["instrumental"] = float(chosen is iv)
    if notes is not None and chosen is iv:
        notes.append(f"{name}: least squares and the instrumental-variable fit differ by "
                     f"{stat:.1f} standard errors (noise on the logged rotor speeds): the "
                     "instrumental-variable fit is used")
    return chosen


def _signals(log: VehicleLog, base: Vehicle) -> dict[str, NDArray[np.float64]]:
    """The torque signals per unit b (x, y) and per unit d (z), the thrust per unit b and
    the gyroscopic factor G (per unit b: none), from the rotor speeds.
    """
    frame = "ENU" if log.frame == "FLU" else "NED"
    M = mixing_matrix(base.replace(b=1.0, d=1.0), frame)
    w2 = log.w**2
    sigma = 1.0 if log.frame == "FLU" else -1.0
    return {"thrust": w2 @ M[0], "tx": base.l * (w2 @ M[1]), "ty": base.l * (w2 @ M[2]),
            "tz": w2 @ M[3], "gyro": sigma * base.Jr * (log.w @ np.array(SPIN, float)),
            "sigma": np.full(1, sigma)}


def _window(dt: float, window_s: float) -> int:
    n = int(round(window_s / dt))
    n = max(n, 7)
    return n if n % 2 else n + 1


def identify_vehicle(
    log: VehicleLog, base: Vehicle, *, hold: str = "Izz", window_s: float = 0.06,
    holdout: float = 0.25, horizon_s: float = 1.0,
) -> VehicleFit:
    """Fit b, Ixx, Iyy, d or Izz (the other held: ``hold``) and motor_tau to a flight log
    (see the module docstring); validate on the last ``holdout`` of it.

    Raises
    ------
    IdentificationError
        Settings or a log that do not identify the model.
    """
    if not isinstance(log, VehicleLog):
        raise IdentificationError(f"log must be a VehicleLog (read_vehicle_log(...)), got "
                                  f"{type(log).__name__}")
    if not isinstance(base, Vehicle):
        raise IdentificationError(f"base must be a quadlab.Vehicle, got {type(base).__name__}")
    if hold not in ("Izz", "d"):
        raise IdentificationError(f"hold must be 'Izz' or 'd' (the yaw scale taken from the "
                                  f"base vehicle), got {hold!r}")
    if not (isinstance(holdout, (int, float)) and 0.0 <= holdout <= 0.5):
        raise IdentificationError(f"holdout must be a fraction in [0, 0.5], got {holdout!r}")
    if not (isinstance(window_s, (int, float)) and 0.0 < window_s <= 1.0):
        raise IdentificationError(f"window_s must be in (0, 1] s, got {window_s!r}")
    try:
        return _identify(log, base, hold, float(window_s), float(holdout), float(horizon_s))
    except (IdentificationError, InputError):
        raise
    except (np.linalg.LinAlgError, FloatingPointError, OverflowError, ValueError) as exc:
        raise IdentificationError(f"{log.source}: the fit failed on these numbers ({exc}); "
                                  "check the columns' units and values") from None


def _identify(log: VehicleLog, base: Vehicle, hold: str, window_s: float, holdout: float,
              horizon_s: float) -> VehicleFit:
    from scipy.signal import savgol_filter

    n = log.t.size
    dt = float(np.median(np.diff(log.t)))
    win = _window(dt, window_s)
    n_fit = int(round(n * (1.0 - holdout)))
    if n_fit < 20 * win:
        raise IdentificationError(
            f"{log.source}: {n_fit} rows to fit ({n_fit * dt:.3g} s) hold fewer than 20 "
            f"derivative windows of {win} samples ({win * dt:.3g} s): fly longer")
    notes = list(log.notes)
    warnings: list[str] = []
    stats_: dict[str, dict[str, float]] = {}
    est: dict[str, Estimate] = {}
    held: dict[str, str] = {}
    sig = _signals(log, base)
    sigma = float(sig["sigma"][0])
    changes = float(np.mean(np.any(np.diff(log.w, axis=0) != 0, axis=1)))
    if changes < 0.5:  # a slower telemetry held between the gyro's samples
        warnings.append(
            f"the rotor speeds change on only {100 * changes:.0f} % of the samples (about "
            f"{changes / dt:.3g} Hz of {1 / dt:.3g} Hz): they are logged slower than the gyro "
            "and held, so the torques lag the rates; log the ESC telemetry at the gyro's rate")
    fit = slice(0, n_fit)
    # --- thrust: sigma f_z = (b / m) sum w^2 on every sample
    x = sig["thrust"][fit] / base.m
    y = sigma * log.f[fit, 2]
    coef, se, st = _ols(x[:, None], y)
    b = _estimate(coef[0], se[0], x.size - 1)
    stats_["thrust"] = st
    if not b.value > 0:
        raise IdentificationError(f"{log.source}: the fitted b = {b.value:.4g} is not "
                                  f"positive: the specific force az does not follow the rotor "
                                  f"speeds (check --frame {log.frame}: FRD logs read az < 0 "
                                  "in flight, and the az column's units)")
    est["b"] = b
    spread = float(np.std(sig["thrust"][fit]) / np.mean(sig["thrust"][fit]))
    if spread < 0.03:
        warnings.append(f"the collective thrust varies by only {100 * spread:.1f} % (RMS): b "
                        "rests on the hover level alone, where an accelerometer bias enters "
                        "it in full; fly throttle steps (climbs and descents)")
    rel_b = b.stderr / b.value
    # --- rotational: Savitzky-Golay derivative, the same filter on the regressors
    def smooth(v: NDArray) -> NDArray:
        return savgol_filter(v, win, 3, deriv=0, axis=0, mode="interp")

    wdot = savgol_filter(log.omega, win, 3, deriv=1, delta=dt, axis=0, mode="interp")
    om = smooth(log.omega)
    P, Q, R = om[:, 0], om[:, 1], om[:, 2]
    G = smooth(sig["gyro"] * 1.0) if base.Jr else np.zeros(n)
    TX = b.value * smooth(sig["tx"]) - G * Q
    TY = b.value * smooth(sig["ty"]) + G * P
    TZ = smooth(sig["tz"])
    # one row per window (disjoint windows: independent errors); the instruments are the
    # regressors of the two neighbouring windows, whose noise (of the rotor speeds, of the
    # gyro) is independent of the row's: noise on the logged speeds does not bias the fit
    rows = np.arange(2 * win, n_fit - 2 * win, win)

    def design(cols: tuple[NDArray, ...]) -> tuple[NDArray, NDArray]:
        X = np.column_stack([c[rows] for c in cols])
        Z = np.column_stack([c[rows - win] + c[rows + win] for c in cols])
        return X, Z

    inertia_names = {0: "Ixx", 1: "Iyy"}
    what_to_fly = {0: "roll doublets or steps (left-right stick)",
                   1: "pitch doublets or steps (forward-back stick)"}
    for axis, cols in enumerate(((TX, Q * R), (TY, R * P))):
        name = inertia_names[axis]
        X, Z = design(cols)
        coef, se, st = _fit(X, wdot[rows, axis], Z, name, notes)
        stats_[name] = st
        if not coef[0] > 0:
            raise IdentificationError(
                f"{log.source}: the {'roll' if axis == 0 else 'pitch'} acceleration does not "
                f"follow the {'roll' if axis == 0 else 'pitch'} torque (1/{name} = "
                f"{coef[0]:.3g}): check the motor numbering (w1..w4 in quadlab's order, "
                f"layout {base.layout!r}), --frame and the rate columns' signs")
        value = 1.0 / coef[0]
        rel = math.hypot(se[0] / coef[0], rel_b)
        est[name] = _estimate(value, rel * value, rows.size - 2)
        if rel > 0.05 or st["condition"] > 1e3:
            warnings.append(f"{name} is poorly determined (relative SE {100 * rel:.1f} %, "
                            f"condition number {st['condition']:.3g}): fly "
                            f"{what_to_fly[axis]}")
    Xz, Zz = design((TZ, P * Q))
    coef, se, st = _fit(Xz, wdot[rows, 2], Zz, "d/Izz", notes)
    stats_["yaw"] = st
    ratio = _estimate(coef[0], se[0], rows.size - 2)
    est["d_over_Izz"] = ratio
    rel_ratio = abs(ratio.stderr / ratio.value) if ratio.value else math.inf
    if not ratio.value > 0:
        raise IdentificationError(
            f"{log.source}: the yaw acceleration does not follow the rotors' drag torque "
            f"(d/Izz = {ratio.value:.3g}): check the motor numbering and spin directions, "
            "--frame, or fly yaw steps")
    if rel_ratio > 0.05 or st["condition"] > 1e3:
        warnings.append(f"d/Izz is poorly determined (relative SE {100 * rel_ratio:.1f} %, "
                        f"condition number {st['condition']:.3g}): fly yaw steps or yaw "
                        "doublets (rudder stick), a few tens of degrees each way")
    if hold == "Izz":
        held["Izz"] = ("a yaw log fixes d/Izz only (scaling both leaves the motion unchanged):"
                       f" Izz = {base.Izz:.6g} kg m^2 kept from the base vehicle, d fitted")
        d_val = ratio.value * base.Izz
        est["d"] = _estimate(d_val, rel_ratio * d_val, rows.size - 2)
    else:
        held["d"] = ("a yaw log fixes d/Izz only (scaling both leaves the motion unchanged):"
                     f" d = {base.d:.6g} N m s^2 kept from the base vehicle, Izz fitted")
        izz = base.d / ratio.value
        est["Izz"] = _estimate(izz, rel_ratio * izz, rows.size - 2)
    notes.append(f"angular accelerations: Savitzky-Golay (cubic, {win} samples = "
                 f"{win * dt:.3g} s), one regression row per window ({rows.size} rows)")
    if log.speeds_from_commands:
        t_max = b.value * base.w_max**2
        est["T_max"] = _estimate(t_max, rel_b * t_max, x.size - 1)
        held["w_max"] = (
            "the log gives the motor commands, not the rotor speeds: the thrust is known up to "
            f"each rotor's full thrust T_max = b w_max^2 (fitted: {t_max:.4g} N); w_max = "
            f"{base.w_max:.6g} rad/s kept from the base vehicle, so b = T_max / w_max^2 (and d "
            "scales with it)")
    # --- motor lag
    if log.speeds_from_commands:
        held["motor_tau"] = (
            "the speeds come from the commands: the motor lag is not identifiable without "
            f"measured speeds; motor_tau = {base.motor_tau:.4g} s kept from the base vehicle "
            "(and applied to the commands)")
        if base.motor_tau == 0:
            warnings.append(
                "the base vehicle's motor_tau is 0: the commands are taken as the rotor speeds, "
                "but real motors lag their commands (tens of ms), which the torques then lead "
                "(on a test log with a 30 ms lag: d 6 % off, the held-out RMS four times "
                "larger); give the base vehicle its motor_tau (quadlab identify motor)")
    elif log.w_cmd is not None:
        tau = _motor_tau(log, n_fit, dt, notes, warnings, stats_)
        if tau is not None:
            est["motor_tau"] = tau
    else:
        notes.append("no commanded speeds (w_cmd1..w_cmd4): motor_tau is kept from the base "
                     "vehicle")
        held["motor_tau"] = "no commanded speeds in the log: kept from the base vehicle"
    for name, st in stats_.items():
        if st["lag1_autocorrelation"] > 0.5:
            warnings.append(f"the {name} residuals are correlated from row to row (lag-1 "
                            f"autocorrelation {st['lag1_autocorrelation']:.2f}): unmodelled "
                            "dynamics or filtered sensors; the intervals are optimistic")
    fields = {k: e.value for k, e in est.items() if k in _VEHICLE_FIELDS}
    try:
        vehicle = base.replace(**fields)
    except InputError as exc:
        raise IdentificationError(f"{log.source}: the identified fields do not make a valid "
                                  f"vehicle with the base: {exc}") from None
    # --- validation on the held-out part
    validation: dict[str, Any] = {"holdout": holdout}
    series: dict[str, NDArray[np.float64]] = {}
    if n - n_fit >= max(int(round(horizon_s / dt)), 2 * win):
        seg = slice(n_fit, n)
        pred = predict_rates(log, vehicle, seg, horizon_s)
        pred_base = predict_rates(log, base, seg, horizon_s)
        meas = log.omega[seg]
        rms = np.sqrt(np.mean((pred - meas) ** 2, axis=0))
        rms_base = np.sqrt(np.mean((pred_base - meas) ** 2, axis=0))
        spread_v = np.sqrt(np.mean((meas - meas.mean(axis=0)) ** 2, axis=0))
        validation.update({
            "start_s": float(log.t[n_fit]), "end_s": float(log.t[-1]), "horizon_s": horizon_s,
            "rms": dict(zip("pqr", map(float, rms))),
            "rms_base": dict(zip("pqr", map(float, rms_base))),
            "signal_rms": dict(zip("pqr", map(float, spread_v)))})
        series = {"t": log.t[seg], "measured": meas, "predicted": pred, "base": pred_base}
    else:
        validation["skipped"] = "no held-out part long enough (holdout)"
    settings = {"hold": hold, "window_samples": win, "window_s": win * dt, "dt": dt,
                "fit_rows": n_fit, "rows": n, "frame": log.frame}
    return VehicleFit(est, held, vehicle, stats_, validation, notes, warnings, settings,
                      series)


def _motor_tau(log: VehicleLog, n_fit: int, dt: float, notes: list[str],
               warnings: list[str], stats_: dict[str, dict[str, float]]) -> Estimate | None:
    assert log.w_cmd is not None
    w, c = log.w[:n_fit], log.w_cmd[:n_fit]
    best = None
    for shift, label in ((0, "c[k]"), (1, "c[k+1]")):
        ck = c[1 + shift: n_fit - 1 + shift]
        x = (w[1:-1] - ck).ravel()
        y = (w[2:] - ck).ravel()
        z = (w[:-2] - ck).ravel()  # instrument: noise on w[k-1] is not in x or y
        coef, se, st = _fit(x[:, None], y, z[:, None], "motor_tau", None)
        rss = st["rms"]
        if best is None or rss < best[0]:
            best = (rss, coef[0], se[0], st, label, x.size)
    assert best is not None
    _, a, se_a, st, label, size = best
    stats_["motor"] = st
    if not 0.0 < a < 1.0:
        warnings.append(f"the rotor speeds do not follow their commands through a first-order "
                        f"lag (a = {a:.4g}): motor_tau kept from the base vehicle")
        return None
    tau = -dt / math.log(a)
    # floored at 1e-9 of the value: an exact (noise-free) lag leaves only rounding
    se_tau = max(dt / (a * math.log(a) ** 2) * se_a, 1e-9 * tau)
    how = (f"instrumented by w[k-1] - {label} (least squares and it differ by "
           f"{st['hausman']:.1f} standard errors: noise on the speeds)"
           if st["instrumental"] and st["rms"] > 1e-9 * float(np.mean(log.w)) else
           "least squares")
    notes.append(f"motor_tau: w[k+1] - {label} = a (w[k] - {label}), pooled over the four "
                 f"motors, {how}")
    if tau < 0.5 * dt:
        warnings.append(f"motor_tau = {tau:.3g} s is below half the sample period "
                        f"({dt:.3g} s): log faster to identify it")
    return _estimate(tau, se_tau, size - 1)


# ------------------------------------------------------------------ validation
def predict_rates(log: VehicleLog, vehicle: Vehicle, seg: slice, horizon_s: float = 1.0
                  ) -> NDArray[np.float64]:
    """The body rates the rotational model of ``vehicle`` predicts over ``seg`` of the log,
    driven by the logged rotor speeds: the segment is cut into windows of ``horizon_s``, each
    started from the measured rate at its first sample and integrated (RK4, the log's sample
    interval, the speeds held over each interval). Shape (len, 3).
    """
    idx = np.arange(log.t.size)[seg]
    dt = float(np.median(np.diff(log.t)))
    h = max(int(round(horizon_s / dt)), 1)
    frame = "ENU" if log.frame == "FLU" else "NED"
    M = mixing_matrix(vehicle, frame)
    sigma = 1.0 if log.frame == "FLU" else -1.0
    w2 = log.w[idx] ** 2
    tau = np.column_stack([vehicle.l * (w2 @ M[1]), vehicle.l * (w2 @ M[2]), w2 @ M[3]])
    gyro = sigma * vehicle.Jr * (log.w[idx] @ np.array(SPIN, float))
    inertia = np.array([vehicle.Ixx, vehicle.Iyy, vehicle.Izz])
    starts = np.arange(0, idx.size, h)
    out = np.empty((idx.size, 3))
    state = log.omega[idx[starts]].copy()

    def f(om: NDArray, k: NDArray) -> NDArray:
        t_ = tau[k].copy()
        t_[:, 0] -= gyro[k] * om[:, 1]
        t_[:, 1] += gyro[k] * om[:, 0]
        Iw = om * inertia
        return (t_ - np.cross(om, Iw)) / inertia

    for j in range(h):
        k = starts + j
        ok = k < idx.size
        if not ok.any():
            break
        out[k[ok]] = state[ok]
        kk = np.minimum(k, idx.size - 1)
        k1 = f(state, kk)
        k2 = f(state + 0.5 * dt * k1, kk)
        k3 = f(state + 0.5 * dt * k2, kk)
        k4 = f(state + dt * k3, kk)
        state = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return out


def plot_vehicle_fit(fit: VehicleFit, path: str | Path) -> Path | None:
    """The held-out rates against the identified model's (and the base's) predictions."""
    if "t" not in fit.series:
        return None
    from ..report.figures import pyplot

    plt = pyplot()
    s = fit.series
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, ("p", "q", "r"))):
        ax.plot(s["t"], s["measured"][:, i], "k.", ms=1.5, alpha=0.5, label="measured")
        ax.plot(s["t"], s["predicted"][:, i], "r-", lw=1,
                label=f"identified (RMS {fit.validation['rms'][name]:.3g} rad/s)")
        ax.plot(s["t"], s["base"][:, i], "b--", lw=0.8, alpha=0.7,
                label=f"base vehicle (RMS {fit.validation['rms_base'][name]:.3g} rad/s)")
        ax.set_ylabel(f"{name} [rad/s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"held-out rates, predicted over {fit.validation['horizon_s']:g} s windows "
                 "from the measured rate", fontsize=10)
    out = Path(path)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out
