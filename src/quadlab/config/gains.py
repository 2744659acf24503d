"""The gains file: ``[controller.gains.LOOP]`` tables, the one TOML form of PID gains (what
``quadlab tune`` writes is what ``quadlab simulate --gains`` and a scenario's
``[controller.gains]`` read).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import (
    ValidationError,
)

from ..controllers.cascade import LOOPS, CascadeGains
from ..controllers.pid import PIDGains
from ..errors import GainsError
from .schema import ControllerModel, LoopGainsModel
from .toml import format_validation_error, read_toml

if sys.version_info >= (3, 11):
    pass
else:  # pragma: no cover
    pass



def load_gains_file(path: str | Path) -> dict[str, Any]:
    """Read a gains file: ``[controller.gains.LOOP]`` tables, exactly what ``quadlab tune``
    writes (:func:`gains_toml`) and what a scenario's ``[controller.gains]`` holds; the
    result is an overrides dict for :func:`~quadlab.load_scenarios`.

    A file of another controller's settings (``[controller] type = "lqr"`` with
    ``[controller.options]``, as ``quadlab tune --controller`` writes it) selects that
    controller with those options. Anything else (bare ``[z]`` or ``[gains.z]`` tables, keys
    outside ``[controller]``) is a :class:`~quadlab.errors.GainsError` that shows the form.
    """
    path = Path(path)
    data = read_toml(path, "gains file", GainsError)
    outside = sorted(set(data) - {"controller"})
    if outside:
        key = outside[0]
        hint = (f"write [controller.gains.{key}]" if key in LOOPS else
                "write [controller.gains.LOOP] tables" if key == "gains" else
                "a gains file holds only the [controller] table")
        raise GainsError(f"{path}: '{key}' outside [controller]; gains are "
                         f"[controller.gains.LOOP] tables, the form quadlab tune writes: {hint}")
    data = data.get("controller", {})
    if not isinstance(data, dict):
        raise GainsError(f"{path}: 'controller' must be a table")
    if "options" in data or "type" in data:
        extra = sorted(set(data) - {"type", "options"})
        if extra:
            raise GainsError(f"{path}: a controller settings file holds 'type' and "
                             f"'options' only, not {', '.join(extra)}")
        try:  # checked here, so that an error names the gains file
            ControllerModel.model_validate(data)
        except ValidationError as exc:
            raise GainsError(format_validation_error(
                exc, f"{path}: controller", ControllerModel)) from None
        return {"controller": dict(data)}
    extra = sorted(set(data) - {"gains", "bumpless"})
    if extra:
        raise GainsError(f"{path}: a gains file's [controller] holds [controller.gains.LOOP] "
                         f"tables and 'bumpless' only, not {', '.join(extra)} (the scenario "
                         "holds those)")
    if "bumpless" in data and not isinstance(data["bumpless"], bool):
        raise GainsError(f"{path}: 'controller.bumpless' must be true or false, got "
                         f"{data['bumpless']!r}")
    gains = data.get("gains", {})
    if not isinstance(gains, dict):
        raise GainsError(f"{path}: 'controller.gains' must be a table of "
                         "[controller.gains.LOOP] tables")
    unknown = sorted(map(str, set(gains) - set(LOOPS)))
    if unknown:
        raise GainsError(f"{path}: unknown loop(s) {', '.join(unknown)}; loops: "
                         f"{', '.join(LOOPS)}")
    for loop, table in gains.items():
        try:
            LoopGainsModel.model_validate(table)
        except ValidationError as exc:
            raise GainsError(format_validation_error(
                exc, f"{path}: [controller.gains.{loop}]", LoopGainsModel)) from None
    out: dict[str, Any] = {"gains": gains}
    if "bumpless" in data:
        out["bumpless"] = data["bumpless"]
    return {"controller": out}


__all__ = ["load_gains_file", "gains_toml", "toml_number"]


def toml_number(value: float | np.floating[Any]) -> str:
    """A float as a TOML number, whatever numeric type holds it (numpy scalars included).

    ``repr`` of a Python float is a valid TOML float (``1e-05``, ``2.5``, ``inf``), and
    it reads back to the same float.
    """
    v = float(value)
    if math.isnan(v):
        raise ValueError("a gain must be a number, got NaN")
    text = repr(v)
    return text if ("." in text or "e" in text or "inf" in text) else text + ".0"


def gains_toml(gains: CascadeGains, loops: tuple[str, ...], header: str) -> str:
    """A gains file: ``[controller.gains.LOOP]`` tables that ``quadlab simulate --gains``
    (and a scenario's ``[controller.gains]``) accept, with the gains and the structure
    (filter ``n``, set-point weights ``b``, ``c``) of each loop as plain TOML numbers.
    """
    lines = [f"# {line}" for line in header.splitlines()] + [""]
    for loop in loops:
        g: PIDGains = gains.loop(loop)
        n = '"none"' if g.n is None else toml_number(g.n)
        lines += [f"[controller.gains.{loop}]",
                  f"kp = {toml_number(g.kp)}", f"ki = {toml_number(g.ki)}",
                  f"kd = {toml_number(g.kd)}", f"n = {n}", f"b = {toml_number(g.b)}",
                  f"c = {toml_number(g.c)}", ""]
    return "\n".join(lines)
