"""The QGroundControl ``.params`` file of PX4's parameters (read, checked, written); the
parameters themselves (names, PX4's defaults and ranges) are
:data:`quadlab.controllers.px4.PX4_PARAMS`.

A ``.params`` file is tab-separated, one parameter a line: vehicle id, component id, name,
value, type (9: float, 6: int32); lines starting with ``#`` are comments. Parameters quadlab
does not model are ignored (a vehicle's full dump holds hundreds); one it models outside
PX4's range is an error naming the parameter, the range and the file.
"""

from __future__ import annotations

from pathlib import Path

from ..controllers.px4 import PX4_PARAMS, ParamsError, PX4Params

__all__ = ["read_params", "write_params", "check_params"]


def check_params(values: dict[str, float], where: str = "") -> PX4Params:
    """The :class:`PX4Params` of ``values`` over PX4's defaults (checked)."""
    return PX4Params.of(values, where)


def read_params(path: str | Path) -> PX4Params:
    """Read a QGroundControl ``.params`` file: the parameters quadlab models over PX4's
    defaults (others in the file are ignored).

    Raises
    ------
    ParamsError
        A line that is not ``vehicle, component, name, value, type`` (tab-separated), or a
        value outside PX4's range (naming the parameter, the range and the file).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamsError(f"{path}: cannot read the parameter file: {exc}") from None
    found: dict[str, float] = {}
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
    return PX4Params.of(found, str(path))


def write_params(params: PX4Params, path: str | Path, *, vehicle_id: int = 1,
                 component_id: int = 1, comment: str = "") -> None:
    """Write ``params`` as a QGroundControl ``.params`` file (floats, type 9)."""
    lines = ["# Onboard parameters for Vehicle " + str(vehicle_id),
             "# written by quadlab" + (f": {comment}" if comment else ""),
             "#", "# Vehicle-Id Component-Id Name Value Type"]
    for name, value in params.values:
        lines.append(f"{vehicle_id}\t{component_id}\t{name}\t{value:.9g}\t9")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")
