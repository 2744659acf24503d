"""Unit conversions at the edges of quadlab.

Everything inside quadlab is SI (kg, m, s, rad, N, N m). Values that arrive from
files or the command line in other units are converted here, by named
functions, and nowhere else.

A quantity in a file may be a bare number (taken as SI) or a string
``"<number> <unit>"`` such as ``"310 mm"`` or ``"9.8e-3 kg m^2"``. Each field
accepts only the units of its own dimension, so ``m = "31 cm"`` is an error.
"""

from __future__ import annotations

import math
import re

from .errors import InputError

__all__ = [
    "UnitError",
    "deg_to_rad",
    "rad_to_deg",
    "rpm_to_rad_s",
    "rad_s_to_rpm",
    "parse_quantity",
    "unit_factor",
    "DIMENSIONS",
]


class UnitError(InputError):
    """A quantity was given in a unit that its field does not accept."""


def deg_to_rad(angle_deg: float) -> float:
    """Convert degrees to radians."""
    return angle_deg * math.pi / 180.0


def rad_to_deg(angle_rad: float) -> float:
    """Convert radians to degrees."""
    return angle_rad * 180.0 / math.pi


def rpm_to_rad_s(speed_rpm: float) -> float:
    """Convert revolutions per minute to rad/s."""
    return speed_rpm * 2.0 * math.pi / 60.0


def rad_s_to_rpm(speed_rad_s: float) -> float:
    """Convert rad/s to revolutions per minute."""
    return speed_rad_s * 60.0 / (2.0 * math.pi)


def _norm(unit: str) -> str:
    """Normalise a unit string: drop spaces, '*' and '.', '^2' -> '2'."""
    u = unit.strip().replace("·", "").replace("*", "").replace(" ", "").replace(".", "")
    u = u.replace("^", "").replace("²", "2")
    return u


# (rad/s per rpm)^-2: a coefficient per rpm^2 times this is a coefficient per (rad/s)^2
_RPM2 = (60.0 / (2.0 * math.pi)) ** 2

# dimension name -> {normalised unit: factor to SI}
DIMENSIONS: dict[str, dict[str, float]] = {
    "mass": {"kg": 1.0, "g": 1e-3},
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3},
    "inertia": {
        "kgm2": 1.0,
        "Nms2": 1.0,  # the thesis's Table 4.1 writes kg m^2 as N m s^2
        "gcm2": 1e-7,
        "gmm2": 1e-9,
    },
    "acceleration": {"m/s2": 1.0, "ms-2": 1.0},
    "thrust_factor": {"Ns2": 1.0, "Ns2/rad2": 1.0, "kgm": 1.0, "N/rpm2": _RPM2},
    "drag_factor": {"Nms2": 1.0, "Nms2/rad2": 1.0, "kgm2": 1.0, "Nm/rpm2": _RPM2},
    "angular_speed": {"rad/s": 1.0, "rpm": 2.0 * math.pi / 60.0, "rps": 2.0 * math.pi,
                      "Hz": 2.0 * math.pi},
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6},
    "force": {"N": 1.0, "kgf": 9.80665, "gf": 9.80665e-3, "lbf": 4.4482216152605},
    "torque": {"Nm": 1.0, "Nmm": 1e-3, "kgfm": 9.80665, "kgfcm": 9.80665e-2,
               "gfcm": 9.80665e-5, "ozfin": 7.0615518e-3},
    "angle": {"rad": 1.0, "deg": math.pi / 180.0},
    "dimensionless": {"": 1.0},
}

_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*)$")


def parse_quantity(value: object, dimension: str, field: str) -> float:
    """Convert a number or a ``"<number> <unit>"`` string to SI.

    Parameters
    ----------
    value
        A number (already SI) or a string with a unit.
    dimension
        A key of :data:`DIMENSIONS` that the field belongs to.
    field
        The field's name, used in error messages.

    Returns
    -------
    float
        The value in SI units.

    Raises
    ------
    UnitError
        If the string cannot be parsed or its unit belongs to another dimension.
    """
    if isinstance(value, bool):
        raise UnitError(f"field '{field}': expected a number, got a boolean ({value!r})")
    if isinstance(value, (int, float)):
        return float(value)
    if not isinstance(value, str):
        raise UnitError(
            f"field '{field}': expected a number or a string such as '1.2 kg', "
            f"got {type(value).__name__} {value!r}"
        )
    match = _QUANTITY.match(value)
    if match is None:
        raise UnitError(f"field '{field}': cannot read {value!r} as '<number> <unit>'")
    number, unit = float(match.group(1)), _norm(match.group(2))
    table = DIMENSIONS[dimension]
    if unit not in table:
        allowed = ", ".join(repr(u) for u in table if u) or "no unit"
        raise UnitError(
            f"field '{field}': unit {match.group(2).strip()!r} is not a unit of {dimension}; "
            f"allowed: {allowed} (or a bare number in SI)"
        )
    return number * table[unit]


def unit_factor(unit: str, dimension: str, what: str) -> float:
    """The factor that converts a value in ``unit`` (a unit of ``dimension``) to SI.

    Raises
    ------
    UnitError
        If ``unit`` is not a unit of ``dimension`` (the message lists the allowed ones).
    """
    table = DIMENSIONS[dimension]
    key = _norm(unit)
    if key in table:
        return table[key]
    folded = {k.lower(): v for k, v in table.items()}  # "RPM", "KGF" as stands write them
    if key.lower() in folded:
        return folded[key.lower()]
    allowed = ", ".join(repr(u) for u in table if u)
    raise UnitError(f"{what}: {unit!r} is not a unit of {dimension}; allowed: {allowed}")
