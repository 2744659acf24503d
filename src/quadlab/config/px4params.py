"""The QGroundControl ``.params`` file of PX4's parameters (read, checked, written); the
parameters themselves (names, PX4's defaults and ranges) are
:data:`quadlab.controllers.px4.PX4_PARAMS`.

A ``.params`` file is tab-separated, one parameter a line: vehicle id, component id, name,
value, type (9: float, 6: int32); lines starting with ``#`` are comments. Parameters quadlab
does not model are ignored (a vehicle's full dump holds hundreds); one it models outside
PX4's range is an error naming the parameter, the range and the file. The control
allocator's geometry (``CA_AIRFRAME``, ``CA_ROTOR_COUNT``, ``CA_ROTORn_PX/PY/PZ/KM/CT``,
:data:`quadlab.controllers.px4.PX4_GEOMETRY`) is checked against PX4's ranges too, and read
by :func:`read_geometry`; the cascade's own allocation is the scenario's vehicle's.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..controllers.px4 import PX4_GEOMETRY, PX4_PARAMS, ParamsError, PX4Params

__all__ = ["read_params", "read_geometry", "write_params", "check_params"]


def check_params(values: dict[str, float], where: str = "") -> PX4Params:
    """The :class:`PX4Params` of ``values`` over PX4's defaults (checked)."""
    return PX4Params.of(values, where)


def read_params(path: str | Path) -> PX4Params:
    """Read a QGroundControl ``.params`` file: the parameters quadlab models over PX4's
    defaults (others in the file are ignored; the geometry's are checked).

    Raises
    ------
    ParamsError
        A line that is not ``vehicle, component, name, value, type`` (tab-separated), or a
        value outside PX4's range (naming the parameter, the range and the file).
    """
    found, _ = _read(Path(path))
    return PX4Params.of(found, str(path))


def read_geometry(path: str | Path) -> dict[str, float]:
    """The control allocator's geometry parameters of a ``.params`` file (name -> value,
    each checked against PX4's range; those the file does not hold are absent).
    """
    return _read(Path(path))[1]


def _read(path: Path) -> tuple[dict[str, float], dict[str, float]]:
    """The cascade's parameters and the geometry's of a ``.params`` file (checked)."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamsError(f"{path}: cannot read the parameter file: {exc}") from None
    found: dict[str, float] = {}
    geometry: dict[str, float] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        cols = line.split("\t")
        if len(cols) != 5:
            raise ParamsError(f"{path}:{n}: a parameter line has 5 tab-separated columns "
                              "(vehicle id, component id, name, value, type), got "
                              f"{len(cols)}")
        name, value = cols[2].strip(), cols[3].strip()
        try:
            v = float(value)
        except ValueError:
            raise ParamsError(f"{path}:{n}: parameter {name}: value {value!r} is not a "
                              "number") from None
        if name in PX4_PARAMS:
            found[name] = v
        elif name in PX4_GEOMETRY:
            geometry[name] = PX4_GEOMETRY[name].check(v, f"{path}:{n}")
    return found, geometry


def write_params(params: PX4Params, path: str | Path, *, vehicle_id: int = 1,
                 component_id: int = 1, comment: str = "",
                 geometry: Sequence[tuple[str, float | int, str]] = ()) -> None:
    """Write ``params`` as a QGroundControl ``.params`` file (floats, type 9), then the
    ``geometry`` rows (name, value, what; :func:`~quadlab.controllers.px4.
    allocator_geometry`: enums as int32, type 6), each checked against PX4's range.
    """
    lines = ["# Onboard parameters for Vehicle " + str(vehicle_id),
             "# written by quadlab" + (f": {comment}" if comment else ""),
             "#", "# Vehicle-Id Component-Id Name Value Type"]
    for name, value in params.values:
        lines.append(f"{vehicle_id}\t{component_id}\t{name}\t{value:.9g}\t9")
    for name, value, _ in geometry:
        p = PX4_GEOMETRY[name]
        p.check(float(value), "write_params")
        text, kind = (f"{int(value)}", 6) if p.integer else (f"{float(value):.9g}", 9)
        lines.append(f"{vehicle_id}\t{component_id}\t{name}\t{text}\t{kind}")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
