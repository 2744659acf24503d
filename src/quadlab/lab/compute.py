"""The lab's work without Dash: fields -> gains -> flight -> figures, metrics and messages.

Every function here is a pure function of its arguments (the figures are plain plotly
dicts), except the optimisation jobs, which run in threads and are kept in a table keyed by
a random job id that only the browser tab that started the job holds. Nothing here stores
per-user state: the page holds the values of its fields, and every callback gets them.
"""

from __future__ import annotations

import json
import math
import re
import threading
import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from quadlab.config.gains import gains_toml, toml_number  # the one writer of the gains file
from quadlab.config.scenarios import Scenario, builtin_scenarios, load_scenarios
from quadlab.config.toml import parse_toml, read_text
from quadlab.controllers.cascade import CascadeGains
from quadlab.controllers.pid import PIDGains, pid_polynomials
from quadlab.errors import InputError
from quadlab.metrics import METRIC_NAMES
from quadlab.mixer import input_range
from quadlab.report.figures import stepped_loops
from quadlab.report.model import command_panels, loop_panels
from quadlab.report.tables import THESIS_REPORTED
from quadlab.simulation.single import simulate as simulate_scenario
from quadlab.tuning.frequency import bode_phase_deg, frequency_response, loop_model, margins
from quadlab.tuning.loops import TUNABLE_LOOPS

__all__ = ["FIELDS", "LabError", "LabSpec", "Evaluation", "load_spec", "field_id",
           "slider_id", "field_ids", "initial_values", "slider_range", "parse_gains",
           "evaluate", "gains_file_text", "download_file", "check_toggles", "values_of",
           "start_optimisation",
           "poll_optimisation", "QUICK_TUNING", "METRIC_NAMES", "FRAMES_LAB", "ACTUATORS_LAB"]

#: The fields of each loop, as they appear in the element ids ``gain-{loop}-{field}``.
FIELDS = ("kp", "ki", "kd", "N", "b", "c")
#: The PIDGains attribute behind each field.
_ATTR = {"kp": "kp", "ki": "ki", "kd": "kd", "N": "n", "b": "b", "c": "c"}
_FIELD_HELP = {"kp": "proportional gain", "ki": "integral gain, 1/s",
               "kd": "derivative gain, s", "N": "derivative filter, rad/s (0: no filter)",
               "b": "set-point weight of P", "c": "set-point weight of D"}
FRAMES_LAB = ("ENU", "NED")
ACTUATORS_LAB = ("ideal", "rotors")
#: The quick settings of the "optimise" button (a few seconds per loop on 2 cores).
QUICK_TUNING = {"maxiter": 15, "population": 16, "seed": 0}
#: Plotted samples per control period (the records are at the physics rate).
_PLOT_PER_CONTROL = 1


class LabError(InputError):
    """Bad input to the lab (a scenario it cannot run, an unknown experiment); exit 2."""


@dataclass(frozen=True)
class LabSpec:
    """What one lab page shows: an experiment of a scenario and its active PID loops.

    Attributes
    ----------
    source : str
        The scenario file or built-in name.
    experiment : str
        The experiment's name.
    experiments : tuple of str
        Every experiment of the scenario.
    scenario : Scenario
        The experiment as loaded (its own frame and actuators).
    loops : tuple of str
        The active loops of its PID cascade (one panel of fields each).
    tunable : tuple of str
        The loops with a Bode plot and an "optimise" button (z, roll, pitch, yaw).
    """

    source: str
    experiment: str
    experiments: tuple[str, ...]
    scenario: Scenario
    loops: tuple[str, ...]
    tunable: tuple[str, ...]

    @property
    def description(self) -> str:
        """A one-line title of the experiment."""
        sc = self.scenario
        text = f"{self.source}: experiment '{self.experiment}'"
        return text + (f" ({sc.description})" if sc.description else "")


@lru_cache(maxsize=32)
def _scenario(source: str, experiment: str, frame: str) -> Scenario:
    """The experiment read as if its file said ``frame = FRAME`` (cached: it is immutable)."""
    for sc in load_scenarios(source, {"frame": frame}):
        if sc.name == experiment:
            return sc
    raise LabError(f"no experiment named {experiment!r} in {source}")  # pragma: no cover


def load_spec(source: str | None = None, experiment: str | None = None) -> LabSpec:
    """Load the experiment a lab page shows (default: the first of the 'thesis' scenario).

    Raises
    ------
    LabError
        For an unknown experiment, or one whose controller is not the PID cascade.
    quadlab.errors.ScenarioError
        For a scenario file that does not load.
    """
    source = str(source) if source is not None else "thesis"
    scenarios = load_scenarios(source)
    names = tuple(sc.name for sc in scenarios)
    if experiment is None:
        experiment = names[0]
    if experiment not in names:
        raise LabError(f"--experiment: no experiment named {experiment!r} in {source}; "
                       f"experiments: {', '.join(names)}")
    sc = scenarios[names.index(experiment)]
    if sc.controller_type != "pid":
        raise LabError(f"experiment '{experiment}' of {source} flies controller "
                       f"'{sc.controller_type}'; the lab tunes the PID cascade (choose an "
                       "experiment with [controller] type = \"pid\")")
    loops = sc.controller.loops
    tunable = tuple(lp for lp in loops if lp in TUNABLE_LOOPS)
    return LabSpec(source, experiment, names, sc, loops, tunable)


# ------------------------------------------------------------------ fields and gains
def field_id(loop: str, name: str) -> str:
    """The element id of a numeric field: ``gain-{loop}-{name}``."""
    return f"gain-{loop}-{name}"


def slider_id(loop: str, name: str) -> str:
    """The element id of a field's slider: ``slider-{loop}-{name}``."""
    return f"slider-{loop}-{name}"


def field_ids(spec: LabSpec) -> list[str]:
    """Every field id of a page, loop by loop, in :data:`FIELDS` order."""
    return [field_id(lp, f) for lp in spec.loops for f in FIELDS]


def values_of(gains: PIDGains) -> dict[str, float]:
    """The field values of one loop's gains (N = 0 for no filter)."""
    out = {f: float(getattr(gains, _ATTR[f])) for f in FIELDS if f != "N"}
    out["N"] = 0.0 if gains.n is None else float(gains.n)
    return out


def initial_values(spec: LabSpec) -> dict[str, float]:
    """Field id -> value, from the experiment's own gains."""
    out = {}
    for lp in spec.loops:
        for f, v in values_of(spec.scenario.controller.loop(lp)).items():
            out[field_id(lp, f)] = v
    return out


def slider_range(name: str, value: float) -> tuple[float, float]:
    """The span of a field's slider around its value (gains: 0 to 3 times the value)."""
    if name in ("b", "c"):
        return 0.0, max(1.0, float(value))
    if name == "N":
        return 0.0, max(199.0, 2.0 * float(value))
    v = float(value)
    if v == 0.0 or not math.isfinite(v):
        return 0.0, 1.0
    lo, hi = sorted((0.0, 3.0 * v))
    return lo, hi


def _number(raw: Any, where: str, help_text: str) -> tuple[float | None, str | None]:
    """A field's value as a finite float, or a message naming the field and the fix."""
    if raw is None or (isinstance(raw, str) and not raw.strip()):
        return None, f"{where} ({help_text}): not a number; type a number"
    if isinstance(raw, bool):
        return None, f"{where} ({help_text}): {raw!r} is not a number; type a number"
    try:
        v = float(raw)
    except (TypeError, ValueError):
        return None, f"{where} ({help_text}): {str(raw)[:40]!r} is not a number; type a number"
    if not math.isfinite(v):
        return None, f"{where} ({help_text}): {v!r} is not a finite number; type a number"
    return v, None


def check_toggles(frame: Any, actuators: Any = "ideal") -> list[str]:
    """One message per bad toggle value (``lab-frame``, ``lab-actuators``); empty if both
    are valid. Checked before anything reads the scenario with them.
    """
    errors = []
    for where, value, allowed in (("lab-frame", frame, FRAMES_LAB),
                                  ("lab-actuators", actuators, ACTUATORS_LAB)):
        if not (isinstance(value, str) and value in allowed):
            shown = repr(value)[:40]
            errors.append(f"{where}: must be one of {', '.join(allowed)}, got {shown}; choose "
                          "one of the buttons")
    return errors


def parse_gains(spec: LabSpec, values: Mapping[str, Any], frame: str
                ) -> tuple[CascadeGains | None, list[str]]:
    """The cascade gains of the page's fields, or None and one message per bad field.

    The experiment's other PID options (limits, anti-windup, discretisation, sample
    time) are kept; N = 0 means no derivative filter. A bad ``frame`` is a message too
    (checked before the scenario is read in it).
    """
    errors: list[str] = check_toggles(frame)
    if not isinstance(values, Mapping):
        errors.append(f"values must map each field id to its value, got "
                      f"{type(values).__name__}")
    if errors:
        return None, errors
    base = _scenario(spec.source, spec.experiment, frame).controller
    changes: dict[str, PIDGains] = {}
    for lp in spec.loops:
        parsed: dict[str, float] = {}
        for f in FIELDS:
            fid = field_id(lp, f)
            v, err = _number(values.get(fid), fid, f"{lp} {_FIELD_HELP[f]}")
            if err:
                errors.append(err)
            elif f == "N" and v is not None and v < 0:
                errors.append(f"{fid} ({lp} {_FIELD_HELP[f]}): {v:.4g} is negative; the "
                              "filter is a number > 0 rad/s, or 0 for none")
            elif f == "N" and v is not None and (err := _filter_error(base.loop(lp), v)):
                errors.append(f"{fid}: {err}")
            elif v is not None:
                parsed[f] = v
        if len(parsed) < len(FIELDS):
            continue
        kwargs: dict[str, Any] = {_ATTR[f]: parsed[f] for f in FIELDS}
        kwargs["n"] = None if parsed["N"] == 0 else parsed["N"]
        try:
            changes[lp] = replace(base.loop(lp), **kwargs)
        except ValueError as exc:
            errors.append(f"{lp} loop: {exc}")
    if errors:
        return None, errors
    try:
        return base.replace(**changes), []
    except ValueError as exc:
        return None, [f"gains: {exc}"]


def _filter_error(gains: PIDGains, n: float) -> str | None:
    """Why the derivative filter ``N = n`` cannot run in this loop, or None.

    A forward-Euler filter is unstable for ``N h >= 2`` (the lab can change neither the
    sample time ``h`` nor the discretisation: they are the scenario's).
    """
    if n == 0 or gains.filter_method != "forward-euler" or n * gains.h < 2.0:
        return None
    return (f"N h = {n * gains.h:.4g} >= 2 makes the forward-Euler filter unstable; N < "
            f"{2.0 / gains.h:.4g} at h = {gains.h:.4g} s (or 0 for no filter)")


def _configured(spec: LabSpec, gains: CascadeGains, frame: str, actuators: str) -> Scenario:
    """The experiment in ``frame`` with ``actuators`` and the page's gains."""
    if frame not in FRAMES_LAB:
        raise LabError(f"frame must be one of {', '.join(FRAMES_LAB)}, got {frame!r}")
    if actuators not in ACTUATORS_LAB:
        raise LabError(f"actuators must be one of {', '.join(ACTUATORS_LAB)}, got "
                       f"{actuators!r}")
    sc = _scenario(spec.source, spec.experiment, frame)
    config = sc.config
    if actuators != config.actuators:
        own = spec.scenario.config
        tau = own.motor_tau if actuators == "rotors" and own.actuators == "rotors" else None
        config = replace(config, actuators=actuators, motor_tau=tau)
    return replace(sc, controller=gains, config=config)


# ------------------------------------------------------------------ figures (plain dicts)
def _stacked(rows: int, titles: list[str], height: int, log_x: bool = False) -> dict:
    """A plotly layout of ``rows`` panels stacked over one shared time (or frequency) axis."""
    gap = 0.06 if rows > 1 else 0.0
    span = (1.0 - gap * (rows - 1)) / rows
    layout: dict[str, Any] = {
        "height": height, "margin": {"l": 60, "r": 20, "t": 50, "b": 40},
        "showlegend": True, "legend": {"orientation": "h", "y": 1.0, "yanchor": "bottom",
                                       "x": 1.0, "xanchor": "right", "font": {"size": 10}},
        "uirevision": "keep",  # keep the user's zoom across updates
        "annotations": [],
    }
    for i in range(rows):
        top = 1.0 - i * (span + gap)
        suffix = "" if i == 0 else str(i + 1)
        layout[f"yaxis{suffix}"] = {"domain": [top - span, top], "title": {"text": titles[i]},
                                    "anchor": f"x{suffix}"}
        layout[f"xaxis{suffix}"] = {"anchor": f"y{suffix}", "matches": "x" if i else None,
                                    "showticklabels": i == rows - 1}
        if log_x:
            layout[f"xaxis{suffix}"]["type"] = "log"
        if layout[f"xaxis{suffix}"]["matches"] is None:
            del layout[f"xaxis{suffix}"]["matches"]
    return layout


def _ls(a: Any, digits: int = 6) -> list[float]:
    """An array as a JSON-friendly list, rounded (the plots need no more; the page less)."""
    a = np.asarray(a, dtype=float)
    with np.errstate(all="ignore"):  # a diverged flight's 1e300s stay as they are
        return np.where(np.abs(a) < 1e12, np.round(a, digits), a).tolist()


def _runs(t: list[float], y: list[float]) -> tuple[list[float], list[float]]:
    """``(t, y)`` without the inner points of runs of equal ``y``: the same line drawn
    (each run keeps its first and last point) from fewer points, a faster redraw (a step
    reference, a command that stays 0, is 2 to 4 points instead of 1000).
    """
    a = np.asarray(y, dtype=float)
    if a.size < 3:
        return t, y
    with np.errstate(invalid="ignore"):
        inner = np.r_[False, (a[1:-1] == a[:-2]) & (a[1:-1] == a[2:]), False]
    keep = np.flatnonzero(~inner)
    return [t[i] for i in keep], [y[i] for i in keep]


def _title(text: str) -> dict:
    return {"text": text, "font": {"size": 13}, "x": 0.01, "xanchor": "left"}


def _axis(i: int) -> tuple[str, str]:
    suffix = "" if i == 0 else str(i + 1)
    return f"x{suffix}", f"y{suffix}"


def response_figure(result: Any, loops: list[str]) -> dict:
    """The response of each stepped loop and its reference (the nonlinear closed loop): the
    report's loop panels (:func:`quadlab.report.model.loop_panels`) at the control rate.
    """
    step = max(1, result.config.n_sub // _PLOT_PER_CONTROL)
    panels = loop_panels(result.t[::step], result.x[::step], result.reference[::step], loops)
    t = _ls(result.t[::step])
    layout = _stacked(len(panels), [f"{p.loop} [{p.unit}]" for p in panels],
                      max(300, 150 * len(panels) + 90))
    layout[f"xaxis{len(panels) if len(panels) > 1 else ''}"]["title"] = {"text": "t [s]"}
    data = []
    for i, p in enumerate(panels):
        xa, ya = _axis(i)
        x, y = _runs(t, _ls(p.response.y))
        data.append({"type": "scatter", "mode": "lines", "x": x, "y": y, "name": p.loop,
                     "xaxis": xa, "yaxis": ya, "line": {"width": 2}})
        x, y = _runs(t, _ls(p.reference.y))
        data.append({"type": "scatter", "mode": "lines", "x": x, "y": y,
                     "name": f"{p.loop} reference", "xaxis": xa, "yaxis": ya,
                     "line": {"dash": "dash", "color": "black", "width": 1}})
    layout["title"] = _title(f"{result.name}: {result.status.value}")
    return {"data": data, "layout": layout}


def commands_figure(result: Any) -> dict:
    """U1..U4 as commanded, with the band the rotors can deliver shaded: the report's command
    panels (:func:`quadlab.report.model.command_panels`) at the control rate.
    """
    step = max(1, result.config.n_sub // _PLOT_PER_CONTROL)
    lower, upper = input_range(result.vehicle, result.frame)
    panels = command_panels(result.t[::step], result.u_cmd[::step],
                            bands=list(zip(lower, upper)))
    t = _ls(result.t[::step])
    layout = _stacked(4, [f"{p.input} [{p.unit}]" for p in panels], 420)
    layout["xaxis4"]["title"] = {"text": "t [s]"}
    t_end = float(result.t[-1]) if len(result.t) else 1.0
    shapes, data = [], []
    for i, p in enumerate(panels):
        xa, ya = _axis(i)
        x, y = _runs(t, _ls(p.commanded.y))
        data.append({"type": "scatter", "mode": "lines", "x": x, "y": y, "name": p.input,
                     "xaxis": xa, "yaxis": ya, "line": {"shape": "hv", "width": 1.5}})
        # one shape per panel (the band, its edges dotted): fewer shapes, a faster redraw
        shapes.append({"type": "rect", "xref": xa, "yref": ya, "x0": 0.0, "x1": t_end,
                       "y0": float(p.band[0]), "y1": float(p.band[1]), "layer": "below",
                       "fillcolor": "rgba(40, 160, 70, 0.12)",
                       "line": {"color": "rgba(40, 120, 60, 0.7)", "dash": "dot",
                                "width": 1}})
    layout["shapes"] = shapes
    layout["showlegend"] = False
    layout["title"] = _title(f"commands ({result.config.actuators} actuators; shaded: what "
                             "the rotors can deliver)")
    return {"data": data, "layout": layout}


def _db(v: float | None) -> str:
    return "inf" if v is None else f"{v:.3g}"


def bode_figure(gains: PIDGains, model: Any, loop: str) -> tuple[dict, Any]:
    """The sampled loop's Bode plot with its gain and phase margins; and the margins."""
    w_plot = np.logspace(-1.0, math.log10(math.pi / model.h * (1 - 1e-6)), 400)
    w, L = frequency_response(gains, model, w_plot)
    m = margins(gains, model)
    layout = _stacked(2, ["|L| [dB]", "arg L [deg]"], 300, log_x=True)
    layout["xaxis2"]["title"] = {"text": "w [rad/s]"}
    mag = _ls(20.0 * np.log10(np.maximum(np.abs(L), 1e-300)))
    phase = _ls(bode_phase_deg(L, gains, model))
    data = [{"type": "scatter", "mode": "lines", "x": _ls(w), "y": mag, "name": "|L|",
             "xaxis": "x", "yaxis": "y"},
            {"type": "scatter", "mode": "lines", "x": _ls(w), "y": phase, "name": "arg L",
             "xaxis": "x2", "yaxis": "y2"}]
    shapes = [{"type": "line", "xref": "x domain", "yref": "y", "x0": 0, "x1": 1, "y0": 0,
               "y1": 0, "line": {"color": "black", "width": 0.7}},
              {"type": "line", "xref": "x2 domain", "yref": "y2", "x0": 0, "x1": 1,
               "y0": -180, "y1": -180, "line": {"color": "black", "width": 0.7}}]
    if m.gain_crossover_rad_s:
        for ya in ("y", "y2"):
            shapes.append({"type": "line", "xref": "x", "yref": f"{ya} domain",
                           "x0": m.gain_crossover_rad_s, "x1": m.gain_crossover_rad_s,
                           "y0": 0, "y1": 1, "line": {"color": "red", "dash": "dot"}})
    if m.phase_crossover_rad_s:
        for ya in ("y", "y2"):
            shapes.append({"type": "line", "xref": "x", "yref": f"{ya} domain",
                           "x0": m.phase_crossover_rad_s, "x1": m.phase_crossover_rad_s,
                           "y0": 0, "y1": 1, "line": {"color": "blue", "dash": "dot"}})
    layout["shapes"] = shapes
    layout["showlegend"] = False
    pm = "none" if m.phase_margin_deg is None else f"{m.phase_margin_deg:.1f} deg"
    layout["title"] = _title(f"{loop} loop L(exp(jwh)): GM {_db(m.gain_margin_db)} dB, PM {pm}, "
                             f"Ms {m.peak_sensitivity:.3g}" + ("" if m.stable else " - UNSTABLE"))
    return {"data": data, "layout": layout}, m


def _max_pole(gains: PIDGains, model: Any) -> float:
    """The largest |pole| of the sampled closed loop (``den_C den_P + num_C num_P``)."""
    num_c, den_c = pid_polynomials(gains)
    num_p, den_p = model.polynomials()
    char = np.polyadd(np.polymul(den_c, den_p), np.polymul(num_c, num_p))
    roots = np.roots(np.trim_zeros(char, "f"))
    return float(np.abs(roots).max()) if roots.size else 0.0


def _empty(title: str) -> dict:
    return {"data": [], "layout": {"title": _title(title),
                                   "height": 200, "xaxis": {"visible": False},
                                   "yaxis": {"visible": False}}}


# ------------------------------------------------------------------ one evaluation
@dataclass
class Evaluation:
    """What one change of the page's inputs produces.

    ``response``, ``commands`` and ``bode`` are plotly figure dicts (None: keep the figure
    shown, the input was bad); ``metrics`` maps loop -> metric name -> value (None where
    undefined); ``thesis`` maps loop -> ``(overshoot %, settling time s)`` where the thesis
    reports them; ``messages`` are shown in the page (empty: all well).
    """

    response: dict | None = None
    commands: dict | None = None
    bode: dict | None = None
    metrics: dict[str, dict[str, float | None]] | None = None
    thesis: dict[str, tuple[float, float]] = field(default_factory=dict)
    messages: list[str] = field(default_factory=list)
    status: str = ""
    seconds_simulation: float = 0.0

    @property
    def ok(self) -> bool:
        """True if the flight ran and completed and nothing needs saying."""
        return not self.messages


def evaluate(spec: LabSpec, values: Mapping[str, Any], frame: str = "ENU",
             actuators: str = "ideal", bode_loop: str | None = None, *,
             with_bode: bool = True) -> Evaluation:
    """Simulate the page's experiment with its fields' gains; figures, metrics, messages.

    A pure function of its arguments: bad fields give messages and no figures, an
    unstable loop or a flight that does not complete gives figures and a message; it
    never raises for anything a user can type. ``with_bode=False`` leaves ``bode`` None
    (the page keeps its Bode plot when another loop's field changed).
    """
    errors = check_toggles(frame, actuators)
    if bode_loop is not None and not (isinstance(bode_loop, str) and bode_loop in spec.tunable):
        errors.append(f"lab-loop: must be one of {', '.join(spec.tunable) or '(none)'}, got "
                      f"{repr(bode_loop)[:40]}; choose one of the list")
    if errors:
        return Evaluation(messages=errors)
    gains, errors = parse_gains(spec, values, frame)
    if gains is None:
        return Evaluation(messages=errors)
    try:
        sc = _configured(spec, gains, frame, actuators)
        t0 = time.perf_counter()
        result = simulate_scenario(sc)
        seconds = time.perf_counter() - t0
    except (ValueError, OverflowError, FloatingPointError) as exc:
        return Evaluation(messages=[f"the flight could not run: {exc}"])
    out = Evaluation(status=result.status.value, seconds_simulation=seconds)
    if not result.ok:
        out.messages.append(f"the flight did not complete: {result.status.value}: "
                            f"{result.message}")
    loops = stepped_loops(result) or [lp for lp in spec.loops if lp in TUNABLE_LOOPS][:1] \
        or ["z"]
    out.response = response_figure(result, loops)
    out.commands = commands_figure(result)
    with np.errstate(all="ignore"):
        metrics = result.metrics()
    out.metrics = {lp: metrics[lp].to_dict() for lp in spec.loops}
    out.thesis = {lp: THESIS_REPORTED[(spec.experiment, lp)] for lp in spec.loops
                  if (spec.experiment, lp) in THESIS_REPORTED}
    loop = bode_loop if bode_loop in spec.tunable else (spec.tunable[0] if spec.tunable
                                                         else None)
    unstable, unstable_loops = [], []
    for lp in spec.tunable:
        g = gains.loop(lp)
        model = loop_model(sc.vehicle, lp, frame, g.h, sc.config, sc.disturbances)
        with np.errstate(all="ignore"):  # huge gains: the numbers overflow, the verdict holds
            if lp == loop and with_bode:
                out.bode, m = bode_figure(g, model, lp)
                pole = m.max_pole
            else:
                pole = _max_pole(g, model)  # the poles alone: no frequency grid
        if not pole < 1.0:
            unstable.append(f"{lp} (max |pole| {pole:.4g})")
            unstable_loops.append(lp)
    if unstable:
        hint = "change the gains"
        if "z" in unstable_loops:
            hint += (" or the signs of the z gains (positive in ENU, z up; negative in NED, "
                     "z down)")
        out.messages.append("unstable choice: the sampled loop of " + ", ".join(unstable)
                            + (" has a pole" if len(unstable) == 1 else " have poles")
                            + " outside the unit circle (hover linearisation); " + hint)
    if loop is None and with_bode:
        out.bode = _empty("no z, roll, pitch or yaw loop active: no Bode plot")
    return out


def _source_data(source: str) -> tuple[dict[str, Any], Path | None]:
    """The parsed TOML of a scenario file or built-in scenario, and the file's folder."""
    path = Path(source)
    if path.exists() or source.endswith(".toml"):
        text = read_text(path, "scenario file", LabError)
        return parse_toml(text, str(path), LabError), path.resolve().parent
    if source not in builtin_scenarios():  # pragma: no cover - load_spec checked it
        raise LabError(f"no scenario named {source!r}")
    text = (resources.files("quadlab") / "scenarios" / f"{source}.toml").read_text(
        encoding="utf-8")
    return parse_toml(text, f"built-in scenario '{source}'", LabError), None


def _merged(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with the tables of ``over`` merged in, key by key (neither is changed)."""
    out = dict(base)
    for key, value in over.items():
        old = out.get(key)
        out[key] = (_merged(old, value) if isinstance(old, dict) and isinstance(value, dict)
                    else value)
    return out


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else json.dumps(key)


def _toml_value(value: Any) -> str:
    """A TOML value (inline: tables as ``{k = v}``) of what a TOML file can hold."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return toml_number(value)
    if isinstance(value, str):
        return json.dumps(value)  # its escapes are TOML's basic-string escapes
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml_key(str(k))} = {_toml_value(v)}"
                               for k, v in value.items()) + "}"
    raise LabError(f"cannot write {type(value).__name__} {value!r} in a scenario file")


def _toml_document(data: Mapping[str, Any], prefix: str = "") -> list[str]:
    """TOML lines of ``data``: its values, then one ``[table]`` per nested table."""
    lines = [f"{_toml_key(str(k))} = {_toml_value(v)}" for k, v in data.items()
             if not isinstance(v, Mapping)]
    for k, v in data.items():
        if isinstance(v, Mapping):
            name = f"{prefix}{_toml_key(str(k))}"
            inner = _toml_document(v, name + ".")
            own = not v or any(not isinstance(x, Mapping) for x in v.values())
            lines += ["", f"[{name}]", *inner] if own else inner  # no empty [a] before [a.b]
    return lines


def _gains_tables(gains: CascadeGains, loops: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """The ``[controller.gains.LOOP]`` tables of ``gains`` (what :func:`gains_toml` writes)."""
    out = {}
    for lp in loops:
        g = gains.loop(lp)
        out[lp] = {"kp": float(g.kp), "ki": float(g.ki), "kd": float(g.kd),
                   "n": "none" if g.n is None else float(g.n), "b": float(g.b),
                   "c": float(g.c)}
    return out


def _scenario_text(spec: LabSpec, gains: CascadeGains, frame: str, actuators: str,
                   header: str) -> str:
    """The experiment as one complete scenario file, in ``frame`` with ``actuators`` and
    the page's gains (what :func:`_configured` flies).
    """
    data, folder = _source_data(spec.source)
    experiments = data.pop("experiment", None) or [{}]
    own = next((e for e in experiments if isinstance(e, dict)
                and _merged(data, e).get("name") == spec.experiment), None)
    if own is None:  # pragma: no cover - load_spec found it
        raise LabError(f"no experiment named {spec.experiment!r} in {spec.source}")
    one = _merged(data, own)
    one["name"] = spec.experiment
    one["frame"] = frame
    if actuators != spec.scenario.config.actuators:  # as _configured: the vehicle's lag
        one["actuators"] = {"model": actuators}
    vehicle = one.get("vehicle")
    if isinstance(vehicle, dict) and isinstance(vehicle.get("file"), str) \
            and folder is not None and not Path(vehicle["file"]).is_absolute():
        one["vehicle"] = {"file": str(folder / vehicle["file"])}  # read from anywhere
    one = _merged(one, {"controller": {"gains": _gains_tables(gains, spec.loops)}})
    lines = [f"# {line}" for line in header.splitlines()] + [""]
    return "\n".join(lines + _toml_document(one)) + "\n"


def _source_arg(source: str) -> str:
    """The scenario as a command names it: a file's absolute path, or the built-in name."""
    path = Path(source)
    return str(path.resolve()) if path.exists() else source


def download_file(spec: LabSpec, values: Mapping[str, Any], frame: str = "ENU",
                  actuators: str = "ideal") -> tuple[str, str]:
    """The page's download: ``(file name, TOML text)`` that flies what the page showed.

    With the scenario's own frame and actuators it is a gains file
    (``[controller.gains.LOOP]`` tables, :func:`quadlab.config.gains.gains_toml`) for
    ``quadlab simulate SCENARIO --experiment EXPERIMENT --gains FILE``. With another frame
    or actuators (which a gains file cannot carry) it is a complete scenario file of the
    experiment in that frame, with those actuators and the gains, for ``quadlab simulate
    FILE``. Its header says which, and the command, with the file's name.

    Raises
    ------
    LabError
        When a field or a toggle is bad (the message names it).
    """
    errors = check_toggles(frame, actuators)
    gains, more = parse_gains(spec, values, frame) if not errors else (None, [])
    if gains is None:
        raise LabError("; ".join(errors + more))
    sc = spec.scenario
    own_frame, own_act = sc.frame, sc.config.actuators
    what = (f"experiment '{spec.experiment}' of {spec.source}, frame {frame}, {actuators} "
            "actuators, the page's gains")
    if frame == own_frame and actuators == own_act:
        name = f"{spec.experiment}-gains.toml"
        header = (f"quadlab lab: gains of {what} (the scenario's own frame and actuators)\n"
                  "fly what the page showed (in the folder of this file):\n"
                  f"  quadlab simulate {_source_arg(spec.source)} --experiment "
                  f"{spec.experiment} --gains {name} --no-figures --out lab-run")
        return name, gains_toml(gains, spec.loops, header)
    name = f"{spec.experiment}-{frame}-{actuators}.toml"
    differ = [f"frame {own_frame}" if frame != own_frame else "",
              f"{own_act} actuators" if actuators != own_act else ""]
    header = (f"quadlab lab: {what}\n"
              f"a complete scenario file: the scenario says {' and '.join(d for d in differ if d)}"
              ", which a gains file cannot change\n"
              "fly what the page showed (in the folder of this file):\n"
              f"  quadlab simulate {name} --no-figures --out lab-run")
    return name, _scenario_text(spec, gains, frame, actuators, header)


def gains_file_text(spec: LabSpec, values: Mapping[str, Any], frame: str = "ENU",
                    actuators: str = "ideal") -> str:
    """The text of the page's download (:func:`download_file`).

    Raises
    ------
    LabError
        When a field is bad (the message names it).
    """
    return download_file(spec, values, frame, actuators)[1]


# ------------------------------------------------------------------ optimisation jobs
@dataclass
class _Job:
    loop: str
    generation: int = 0
    total: int = 1
    state: str = "running"  # running, done, error
    text: str = ""
    values: dict[str, float] = field(default_factory=dict)
    started: float = field(default_factory=time.monotonic)
    seconds: float = 0.0


_JOBS: dict[str, _Job] = {}
_JOBS_LOCK = threading.Lock()
_TUNER_LOCK = threading.Lock()  # one tuner at a time: it uses every core
_MAX_JOBS = 8
_JOB_TTL = 600.0


def _forget_old_jobs() -> None:
    now = time.monotonic()
    with _JOBS_LOCK:
        for key in [k for k, j in _JOBS.items() if j.state != "running"
                    and now - j.started > _JOB_TTL]:
            del _JOBS[key]


def start_optimisation(spec: LabSpec, values: Mapping[str, Any], frame: str, actuators: str,
                       loop: str, *, settings: Mapping[str, int] | None = None) -> str:
    """Start tuning one loop from the page's gains in a thread; returns the job's id.

    The tuner is :func:`quadlab.tuning.tune` (``method="optimize"``, its default
    criterion and constraints) with :data:`QUICK_TUNING` settings.

    Raises
    ------
    LabError
        For a bad field, a loop that cannot be tuned, or too many jobs at once.
    """
    if loop not in spec.tunable:
        raise LabError(f"cannot optimise loop {loop!r}: the tunable active loops are "
                       f"{', '.join(spec.tunable) or 'none'}")
    errors = check_toggles(frame, actuators)
    gains, more = parse_gains(spec, values, frame) if not errors else (None, [])
    if gains is None:
        raise LabError("; ".join(errors + more))
    sc = _configured(spec, gains, frame, actuators)
    _forget_old_jobs()
    with _JOBS_LOCK:
        if sum(j.state == "running" for j in _JOBS.values()) >= _MAX_JOBS:
            raise LabError(f"{_MAX_JOBS} optimisations are running; wait for one to finish")
        opts = dict(QUICK_TUNING, **(settings or {}))
        job_id = uuid.uuid4().hex
        job = _Job(loop, total=int(opts["maxiter"]))
        _JOBS[job_id] = job
    threading.Thread(target=_run_job, args=(job, sc, loop, opts), daemon=True,
                     name=f"quadlab-lab-tune-{job_id[:8]}").start()
    return job_id


def _run_job(job: _Job, sc: Scenario, loop: str, opts: dict[str, int]) -> None:
    from quadlab.tuning import tune

    def progress(label: str, gen: int, total: int, best: dict[str, float],
                 feasible: bool) -> None:
        job.generation, job.total = gen, max(total, 1)
        crit = best.get(loop)
        job.text = (f"generation {gen}/{total}, best ITAE {crit:.4g}"
                    + ("" if feasible else " (constraints not met yet)")
                    if crit is not None else f"generation {gen}/{total}")

    try:
        job.text = "waiting for another optimisation to finish"
        with _TUNER_LOCK:
            job.text = "starting"
            res = tune([sc], method="optimize", loops=(loop,), progress=progress,
                       maxiter=int(opts["maxiter"]), population=int(opts["population"]),
                       seed=int(opts["seed"]))
        job.values = values_of(res.gains.loop(loop))
        job.seconds = time.monotonic() - job.started
        verdict = "" if res.feasible else " (no gains met every constraint: the closest found)"
        job.text = f"optimised {loop} in {job.seconds:.1f} s, {res.n_simulations} flights" \
            + verdict
        job.state = "done"
    except Exception as exc:  # noqa: BLE001 - reported in the page, never a dead server
        job.text = f"the optimisation of {loop} failed: {type(exc).__name__}: {exc}"
        job.state = "error"


def poll_optimisation(job_id: str | None) -> dict[str, Any]:
    """The state of a job: ``state`` (running, done, error, unknown), ``fraction`` done,
    ``text``, ``loop`` and (when done) the tuned field ``values``.
    """
    with _JOBS_LOCK:
        job = _JOBS.get(job_id) if isinstance(job_id, str) else None
    if job is None:
        return {"state": "unknown", "fraction": 0.0, "text": "no such optimisation",
                "loop": None, "values": {}}
    return {"state": job.state, "fraction": min(1.0, job.generation / job.total),
            "text": job.text, "loop": job.loop, "values": dict(job.values)}
