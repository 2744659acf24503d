"""Self-contained HTML reports of quadlab output folders (Plotly; the ``lab`` extra).

A report is one file, ``report.html``, that opens offline from ``file://``: plotly.js is
embedded once, inline (not at all in a report without an interactive figure), and the few
static figures it shows are embedded as ``data:`` URIs; nothing is fetched from the network.
What it reads is checked: against the folder's ``manifest.json`` (sha256) when there is one,
and for the shape of each JSON field and CSV row it uses (:class:`ReportError`, naming the
file and the field or line). It is built from the files of an output folder only
(``run.json``, ``metrics.json``, the CSV of each flight, ``members.csv``, ``summary.json``,
``envelope.csv``, ``comparison.csv``, ...), so ``quadlab simulate --report`` and ``quadlab
report DIR`` on the same folder give the same report. See ``docs/reports.md``.

Public pieces:

* :func:`flight_animation` -- the 3-D animation of a flight (arms, rotors with their spin
  directions, the path), from arrays; reusable by an interactive lab.
* :func:`write_report` -- ``report.html`` of an output folder (simulate, compare,
  montecarlo, sweep) or of a tuning run (its gains file).
* :func:`require_plotly` -- plotly, or a :class:`ReportError` saying how to install it.

Plotly is imported on first use: quadlab itself does not need it.
"""

from __future__ import annotations

import base64
import contextlib
import csv
import html
import json
import math
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .._extras import install_hint
from ..controllers.base import LOOP_TABLE
from ..errors import InputError, RunError
from ..frames import INPUT_NAMES, STATE_NAMES, rotation_matrix

__all__ = ["REPORT", "ReportError", "require_plotly", "flight_animation", "write_report",
           "report_kind", "tune_report_path", "tune_data_path", "write_tune_data",
           "write_envelope", "building_report"]

#: The file name of a report inside an output folder.
REPORT = "report.html"
#: Points a line of an interactive time plot keeps at most (per-bucket min and max).
MAX_POINTS = 1500
#: Frames of a flight animation at most.
MAX_FRAMES = 100
#: Members whose metrics a study report bins at most before it says it sampled them.
MAX_MEMBERS = 200_000

_INSTALL = f"install it with: {install_hint('lab')}"
#: "x [m]", "roll phi [rad]"...: a loop's name, its channel if another, its unit
_LOOP_LABEL = {name: f"{name}{'' if lp.channel == name else ' ' + lp.channel} [{lp.unit}]"
               for name, lp in LOOP_TABLE.items()}
_U_UNITS = ("N", "N", "N", "N m")
_REF_NAMES = ("ref_x", "ref_y", "ref_z", "ref_phi", "ref_theta", "ref_psi")


class ReportError(InputError):
    """A report that cannot be built: plotly missing, or a file the report needs is not in
    the folder (the message names it). Exit status 2.
    """


def require_plotly() -> Any:
    """Return ``plotly.graph_objects``, or raise :class:`ReportError` saying how to
    install it (the ``lab`` extra).
    """
    try:
        import plotly.graph_objects as go
    except ImportError as exc:
        raise ReportError(f"HTML reports need plotly ({exc}); {_INSTALL}") from None
    return go


# ---------------------------------------------------------------------------- 3-D flight
def _rotor_geometry(vehicle: Any, frame: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """Rotor centres in the body frame (FLU for ENU, FRD for NED), shape (4, 3), and the
    spin of each rotor seen from above (-1 clockwise, +1 counter-clockwise), from the
    mixer's convention.
    """
    from ..mixer import SPIN, rotor_positions

    pos = rotor_positions(vehicle)  # FLU (x forward, y left), m
    body = np.column_stack([pos, np.zeros(4)])
    if frame == "NED":  # FRD: y right, z down
        body[:, 1] *= -1.0
    return body, tuple(SPIN)


def _ring(centre: np.ndarray, radius: float, spin: int, up: np.ndarray, n: int = 12
          ) -> np.ndarray:
    """A 300-degree arc around ``centre`` in the rotor plane (body frame) ending in an
    arrowhead that points the way the rotor turns seen from above (``up``: the body axis
    pointing up). Rows separated by NaN rows where the line breaks.
    """
    a0 = math.atan2(centre[1], centre[0])
    sweep = spin * np.linspace(0.0, math.radians(300.0), n)
    # seen from above = looking down ``up``: counter-clockwise is a positive angle about up
    s = float(np.sign(up[2]))
    ang = a0 + s * sweep
    arc = np.column_stack([centre[0] + radius * np.cos(ang), centre[1] + radius * np.sin(ang),
                           np.full(n, centre[2])])
    end = arc[-1]
    tangent = arc[-1] - arc[-2]
    tangent /= np.linalg.norm(tangent)
    radial = (end - centre) / radius
    head = 0.35 * radius
    left = end - head * tangent + 0.5 * head * radial
    right = end - head * tangent - 0.5 * head * radial
    gap = np.full((1, 3), np.nan)
    return np.vstack([arc, gap, left, end, right, gap])


def _body_shapes(vehicle: Any, frame: str) -> dict[str, np.ndarray]:
    """The vehicle drawn in its body frame: arms, CW and CCW rotor arcs, the nose and the
    thrust axis (rows of points, NaN rows between separate lines).
    """
    body, spin = _rotor_geometry(vehicle, frame)
    up = np.array([0.0, 0.0, 1.0 if frame == "ENU" else -1.0])
    gap = np.full((1, 3), np.nan)
    arms = np.vstack([body[0], body[2], gap, body[1], body[3]])
    radius = 0.4 * vehicle.l
    cw = np.vstack([_ring(body[k], radius, spin[k], up) for k in range(4) if spin[k] < 0])
    ccw = np.vstack([_ring(body[k], radius, spin[k], up) for k in range(4) if spin[k] > 0])
    nose = np.array([[1.25 * vehicle.l, 0.0, 0.0]])
    thrust = np.vstack([np.zeros(3), 0.8 * vehicle.l * up])
    labels = 1.3 * body + 0.2 * vehicle.l * up  # beside the rotors, clear of the arms
    return {"arms": arms, "cw": cw, "ccw": ccw, "nose": nose, "thrust": thrust,
            "labels": labels}


#: World to display coordinates of a flight drawn in 3-D, per frame. The display is
#: right-handed with its z axis up on the screen: ENU as it is; NED as (East, North, Up) =
#: (y, x, -z), a proper rotation (det +1), so nothing is mirrored: a rotor that turns
#: clockwise seen from above turns clockwise on the screen, the left rotor is on the left.
DISPLAY = {"ENU": np.eye(3),
           "NED": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])}
_AXIS_TITLES = {"ENU": ("x = East [m]", "y = North [m]", "z = Up [m]"),
                "NED": ("East = y_NED [m]", "North = x_NED [m]", "Up = -z_NED [m]")}


def _placed(points: np.ndarray, R: np.ndarray, p: np.ndarray, D: np.ndarray, decimals: int
            ) -> dict[str, list]:
    w = (points @ R.T + p) @ D.T
    return _xyz(w, decimals)


def _xyz(w: np.ndarray, decimals: int) -> dict[str, list]:
    """Points of a 3-D trace rounded to ``decimals`` decimals (metres: a fixed resolution
    of the drawn box, so 1e-16 of rounding noise is written 0), None for NaN.
    """
    q = np.round(w, decimals) + 0.0  # + 0.0: no -0.0
    return {c: [None if not math.isfinite(v) else v for v in q[:, i].tolist()]
            for i, c in enumerate("xyz")}


def _list(v: np.ndarray, digits: int = 5) -> list:
    """Numbers for a figure's JSON: ``digits`` significant digits (the report's size is
    mostly these), None for NaN and inf (a gap in the line).
    """
    spec = f".{digits}g"
    return [None if not math.isfinite(float(x)) else float(format(x, spec)) for x in v]


def flight_animation(times: Any, states: Any, vehicle: Any, frame: str = "ENU", *,
                     title: str = "", max_frames: int = MAX_FRAMES) -> Any:
    """A Plotly figure animating a flight in 3-D: the path, and the vehicle's arms, rotors
    (clockwise red, counter-clockwise blue, with an arrow the way each turns) and nose
    (body +x), with play and pause buttons and a time slider.

    Parameters
    ----------
    times : array_like, shape (n,)
        Time of each sample, s.
    states : array_like, shape (n, 12)
        The states in the thesis order (``quadlab.STATE_NAMES``): position of the centre
        of mass relative to the world origin, expressed in the world frame (m), and the
        Z-Y-X Euler angles phi, theta, psi (rad) of the body relative to the world.
    vehicle : quadlab.Vehicle
        Its arm length ``l`` and ``layout`` place the rotors (:mod:`quadlab.mixer`, which
        also gives their spin directions: rotors 1 and 3 clockwise seen from above). On a
        flight more than 20 arm lengths long the vehicle is drawn 2, 5, 10, ... times its
        size, and the title says so.
    frame : str
        "ENU" (z up, body FLU) or "NED" (z down, body FRD). The figure's axes are a
        right-handed frame with z up (:data:`DISPLAY`): ENU as it is; NED drawn as East =
        y, North = x, Up = -z (a rotation, not a mirror), the axis titles saying so.
    title : str
        The figure's title.
    max_frames : int
        Frames of the animation at most: samples evenly spaced in time (the path is
        drawn from every sample up to :data:`MAX_POINTS` per line).

    Returns
    -------
    plotly.graph_objects.Figure
        The figure; its frames are named ``f0``, ``f1``, ... and its slider steps follow
        them.
    """
    go = require_plotly()
    t = np.asarray(times, dtype=float)
    x = np.asarray(states, dtype=float)
    if x.ndim != 2 or x.shape[1] != 12 or x.shape[0] != t.size or t.size == 0:
        raise InputError(f"flight_animation: states must have shape (n, 12) with n = "
                         f"len(times) = {t.size}, got {x.shape}")
    frame = frame.upper()
    if frame not in DISPLAY:
        raise InputError(f"flight_animation: frame must be 'ENU' or 'NED', got {frame!r}")
    D = DISPLAY[frame]
    world = x[:, [0, 2, 4]]
    pos = world @ D.T  # display coordinates
    # a flight much longer than the vehicle would hide it: draw it larger, and say so
    finite = np.isfinite(pos).all(axis=1)  # a diverged run's NaN rows are gaps
    extent = float(np.max(np.ptp(pos[finite], axis=0))) if finite.any() else 0.0
    scale = 1.0
    for nice in (2, 5, 10, 20, 50, 100, 200, 500, 1000):
        if 0.05 * extent > scale * vehicle.l:
            scale = float(nice)
    shapes = {k: v * scale for k, v in _body_shapes(vehicle, frame).items()}
    n = t.size
    idx = np.unique(np.linspace(0, n - 1, max(2, min(max_frames, n))).round().astype(int))
    step = max(1, n // MAX_POINTS)
    path_idx = np.r_[np.arange(0, n, step), n - 1]

    # the resolution of the drawn points: 1e-4 of the box (a pixel is ~1e-3 of it)
    box = extent + 4.0 * scale * vehicle.l
    decimals = max(0, 4 - math.floor(math.log10(box)))

    def vehicle_traces(k: int) -> list[dict[str, Any]]:
        R = rotation_matrix(float(x[k, 6]), float(x[k, 8]), float(x[k, 10]))
        p = world[k]
        trail = idx[idx <= k]  # the path flown so far, at the animation's instants
        return [
            _xyz(pos[trail], decimals),
            *(_placed(shapes[part], R, p, D, decimals)
              for part in ("arms", "cw", "ccw", "nose", "thrust", "labels")),
        ]

    _, spin = _rotor_geometry(vehicle, frame)
    text = [f"{k + 1} {'CW' if spin[k] < 0 else 'CCW'}" for k in range(4)]
    styles: list[dict[str, Any]] = [
        {"name": "travelled", "mode": "lines", "line": {"color": "#1f77b4", "width": 4}},
        {"name": "arms", "mode": "lines", "line": {"color": "#333333", "width": 7}},
        {"name": "rotors 1, 3: clockwise (seen from above)", "mode": "lines",
         "line": {"color": "#d62728", "width": 5}},
        {"name": "rotors 2, 4: counter-clockwise", "mode": "lines",
         "line": {"color": "#1f4eb4", "width": 5}},
        {"name": "nose (body +x)", "mode": "markers",
         "marker": {"color": "#ff7f0e", "size": 6, "symbol": "diamond"}},
        {"name": "thrust axis", "mode": "lines", "line": {"color": "#2ca02c", "width": 4}},
        {"name": "rotor numbers", "mode": "text", "text": text,
         "textfont": {"size": 11, "color": "#000000"}, "showlegend": False},
    ]
    first = vehicle_traces(int(idx[0]))
    data = [go.Scatter3d(x=_list(pos[path_idx, 0]), y=_list(pos[path_idx, 1]),
                         z=_list(pos[path_idx, 2]), mode="lines", name="path",
                         line={"color": "#aaaaaa", "width": 2, "dash": "dot"},
                         hoverinfo="skip")]
    data += [go.Scatter3d(**xyz, **style, hoverinfo="skip") for xyz, style in zip(first, styles)]
    frames = []
    for j, k in enumerate(idx):
        frames.append(go.Frame(name=f"f{j}", traces=list(range(1, 8)),
                               data=[go.Scatter3d(**xyz) for xyz in vehicle_traces(int(k))]))
    # a fixed box: the path and the vehicle at any attitude, true proportions
    reach = 2.0 * scale * vehicle.l
    lo = np.nanmin(pos, axis=0) - reach
    hi = np.nanmax(pos, axis=0) + reach
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    half = np.maximum(half, 0.25 * half.max())  # no axis squeezed flat
    ranges = np.column_stack([centre - half, centre + half])
    dt_frame = float(t[idx[-1]] - t[idx[0]]) / max(1, len(idx) - 1)
    play_ms = int(min(200, max(30, 1000 * dt_frame)))
    # plotly draws the label of every step under the rail (100 unreadable labels) and
    # shows the same label as the current value: keep the labels (the current time) and
    # draw the tick labels transparent; the current value says the time
    slider = {
        "active": 0, "currentvalue": {"prefix": "t = ", "suffix": " s",
                                      "font": {"size": 13, "color": "#222"}},
        "pad": {"t": 40}, "len": 0.9, "x": 0.05, "font": {"color": "rgba(0,0,0,0)"},
        "minorticklen": 2, "ticklen": 4,
        "steps": [{"label": f"{t[k]:.2f}", "method": "animate",
                   "args": [[f"f{j}"], {"mode": "immediate", "frame": {"duration": 0,
                                                                     "redraw": True},
                                        "transition": {"duration": 0}}]}
                  for j, k in enumerate(idx)],
    }
    buttons = [
        {"label": "play", "method": "animate",
         "args": [None, {"frame": {"duration": play_ms, "redraw": True}, "fromcurrent": True,
                         "transition": {"duration": 0}, "mode": "immediate"}]},
        {"label": "pause", "method": "animate",
         "args": [[None], {"frame": {"duration": 0, "redraw": False}, "mode": "immediate",
                           "transition": {"duration": 0}}]},
    ]
    titles = _AXIS_TITLES[frame]
    fig = go.Figure(data=data, frames=frames)
    fig.update_layout(
        title={"text": (title or "flight") + (f" (vehicle drawn {scale:g} times its size)"
                                               if scale > 1 else ""), "font": {"size": 14}},
        height=620, margin={"l": 0, "r": 0, "t": 40, "b": 0},
        legend={"x": 0.0, "y": 1.0, "font": {"size": 10}},
        scene={"xaxis": {"title": {"text": titles[0]}, "range": list(ranges[0])},
               "yaxis": {"title": {"text": titles[1]}, "range": list(ranges[1])},
               "zaxis": {"title": {"text": titles[2]}, "range": list(ranges[2])},
               "aspectmode": "manual",
               "aspectratio": {"x": float(half[0] / half.max()),
                               "y": float(half[1] / half.max()),
                               "z": float(half[2] / half.max())}},
        updatemenus=[{"type": "buttons", "direction": "left", "x": 0.05, "y": 0.0,
                      "xanchor": "left", "yanchor": "top", "pad": {"t": 10},
                      "showactive": False, "buttons": buttons}],
        sliders=[slider],
    )
    return fig


# ---------------------------------------------------------------------------- helpers
def _decimate(t: np.ndarray, y: np.ndarray) -> tuple[list, list]:
    """The points of a line worth drawing (:func:`quadlab.report.figures.shown`), without
    most inner points of runs of equal values (a step reference, a command held at zero):
    the line drawn through the rest is the same; one point in 30 stays, for the hover.
    """
    from .figures import shown

    ts, ys = shown(t, y, n=MAX_POINTS)
    if ys.size > 2:
        same = np.zeros(ys.size, dtype=bool)
        same[1:-1] = (ys[1:-1] == ys[:-2]) & (ys[1:-1] == ys[2:])
        same[::30] = False
        ts, ys = ts[~same], ys[~same]
    return _list(ts), _list(ys)


def _need(folder: Path, name: str, what: str) -> Path:
    path = folder / name
    if not path.is_file():
        raise ReportError(f"{folder}: no {name} ({what}); the report needs it: give the "
                          "output folder of a complete quadlab run")
    _verify(path)
    return path


def _verify(path: Path) -> None:
    """Refuse a file that differs from what quadlab wrote: when its folder has a
    ``manifest.json`` listing it, its sha256 must be the manifest's. (A report drawn from a
    truncated or hand-edited file would show something no run produced; refusing, rather
    than warning, keeps a report what its folder's run computed.)
    """
    import hashlib

    from ..outputs import MANIFEST, read_manifest

    where = path.parent / MANIFEST
    if not where.exists():
        return  # no manifest at all: files quadlab did not stage (nothing to compare with)
    manifest = read_manifest(path.parent)
    files = manifest.get("files") if manifest else None
    if not isinstance(files, list):
        raise ReportError(f"{where}: not a manifest quadlab wrote (unreadable, or without its "
                          "list of files), so the folder's files cannot be checked; run the "
                          "command again to rebuild the folder")
    entry = next((f for f in files if isinstance(f, dict) and f.get("name") == path.name),
                 None)
    if entry is None or not isinstance(entry.get("sha256"), str):
        raise ReportError(f"{path}: not listed (with its sha256) in {where}: it was not written "
                          "by the run; run the command again to rebuild the folder")
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    if h.hexdigest() != entry["sha256"]:
        raise ReportError(f"{path}: changed since quadlab wrote it (sha256 differs from "
                          "manifest.json); run the command again to rebuild the folder")


def _json(folder: Path, name: str, what: str) -> Any:
    path = _need(folder, name, what)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise ReportError(f"{path}: not valid JSON ({exc})") from None


_TYPE_NAMES = {dict: "an object", list: "a list", str: "a string", float: "a number",
               int: "a number", bool: "true or false", type(None): "null"}


def _kind(value: Any) -> str:
    return _TYPE_NAMES.get(type(value), type(value).__name__)


def _check(value: Any, types: tuple[type, ...], path: Path, field: str) -> Any:
    """``value`` if it is one of ``types`` (a number: int or float, not bool), else a
    :class:`ReportError` naming the file and the field.
    """
    ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
    if not ok:
        want = " or ".join(dict.fromkeys(_TYPE_NAMES.get(t, t.__name__) for t in types))
        raise ReportError(f"{path}: field '{field}' must be {want}, got {_kind(value)} "
                          f"({json.dumps(value)[:60]}); the file is not as quadlab wrote it")
    return value


_NUM = (int, float)
_OPT_NUM = (int, float, type(None))
_OPT_STR = (str, type(None))


def _check_run(run: Any, path: Path) -> dict[str, dict[str, Any]]:
    """The shape and types of the ``run.json`` fields a simulate report uses."""
    _check(run, (dict,), path, "(top level: experiments by name)")
    if not run:
        raise ReportError(f"{path}: holds no experiment (an empty object); the file is not "
                          "as quadlab simulate wrote it")
    for name, r in run.items():
        _check(r, (dict,), path, name)
        for key, types in (("status", (str,)), ("message", _OPT_STR), ("frame", (str,)),
                           ("vehicle", _OPT_STR), ("actuators", _OPT_STR),
                           ("saturation_fraction", _NUM), ("notes", (list,)),
                           ("metric_notes", (dict,)), ("tracking", (dict, type(None))),
                           ("peak_commands", (dict,)), ("vehicle_fields", (dict,)),
                           ("gains_file", _OPT_STR)):
            if key in r:
                _check(r[key], types, path, f"{name}.{key}")
        if "status" not in r:
            raise ReportError(f"{path}: field '{name}.status' is missing")
        if r.get("frame", "ENU") not in DISPLAY:
            raise ReportError(f"{path}: field '{name}.frame' must be \"ENU\" or \"NED\", "
                              f"got {r['frame']!r}")
        for i, note in enumerate(r.get("notes", [])):
            _check(note, (str,), path, f"{name}.notes[{i}]")
        if r.get("tracking") is not None:
            _check(r["tracking"].get("rms_position_error"), _NUM, path,
                   f"{name}.tracking.rms_position_error")
        for u, peak in r.get("peak_commands", {}).items():
            _check(peak, (dict,), path, f"{name}.peak_commands.{u}")
            for key in ("peak_abs", "rotor_min", "rotor_max"):
                _check(peak.get(key), _OPT_NUM, path, f"{name}.peak_commands.{u}.{key}")
    return run


def _check_metrics(metrics: Any, path: Path) -> dict[str, Any]:
    """The shape and types of ``metrics.json``: experiment -> loop -> metric -> number."""
    _check(metrics, (dict,), path, "(top level: experiments by name)")
    for name, loops in metrics.items():
        _check(loops, (dict,), path, name)
        for loop, m in loops.items():
            _check(m, (dict,), path, f"{name}.{loop}")
            for key, v in m.items():
                if not isinstance(v, str):
                    _check(v, _OPT_NUM, path, f"{name}.{loop}.{key}")
    return metrics


def _read_table(path: Path) -> tuple[list[str], list[list[str]]]:
    """The header and rows of a CSV table; a row whose length is not the header's (a row
    cut mid-way) is a :class:`ReportError` naming the file and the line.
    """
    rows = []
    with path.open(encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise ReportError(f"{path}: empty (no header line)") from None
        except csv.Error as exc:
            raise ReportError(f"{path}, line 1: {exc}") from None
        try:
            for row in reader:
                if len(row) != len(header):
                    raise ReportError(f"{path}, line {reader.line_num}: {len(row)} cells "
                                      f"where the header has {len(header)} (a row cut "
                                      "mid-way, or a hand-edited line)")
                rows.append(row)
        except csv.Error as exc:
            raise ReportError(f"{path}, line {reader.line_num}: {exc}") from None
    return header, rows


def _bad_line(path: Path, width: int, skip: int) -> str:
    """Where a numeric CSV that numpy refused goes wrong: 'line N: what' (1-based, of the
    first line numpy could not read), from a scan of the text.
    """
    with path.open(encoding="utf-8", newline="") as fh:
        for no, line in enumerate(fh, start=1):
            if no <= skip or line.lstrip().startswith("#"):
                continue
            cells = line.rstrip("\r\n").split(",")
            if len(cells) != width:
                return (f"line {no}: {len(cells)} values where the header has {width} "
                        "(a row cut mid-way, or a hand-edited line)")
            for i, cell in enumerate(cells):
                if not cell.strip():
                    return f"line {no}: empty cell in column {i + 1}"
                try:
                    float(cell)
                except ValueError:
                    return f"line {no}: {cell.strip()[:30]!r} in column {i + 1} is not a number"
    return "no readable rows"


def _read_flight(path: Path) -> dict[str, np.ndarray]:
    try:
        with path.open(encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
    except (OSError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path}: cannot read the flight's CSV ({exc})") from None
    need = ["t", *STATE_NAMES, *INPUT_NAMES, *(f"{u}_cmd" for u in INPUT_NAMES), *_REF_NAMES]
    missing = [c for c in need if c not in header]
    if missing:
        raise ReportError(f"{path}: not a quadlab flight CSV (missing columns: "
                          f"{', '.join(missing)})")
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError, UnicodeDecodeError):
        raise ReportError(f"{path}, {_bad_line(path, len(header), 1)}") from None
    if data.shape[1] != len(header) or data.shape[0] == 0:
        raise ReportError(f"{path}: {data.shape[0]} rows of {data.shape[1]} values under a "
                          f"header of {len(header)} columns")
    return {name: data[:, i] for i, name in enumerate(header)}


def _nonfinite_note(path: Path, d: dict[str, np.ndarray], columns: list[str]) -> str:
    """What a figure drawn from ``columns`` of ``d`` leaves out: '' or a sentence naming
    the columns with NaN or inf values and how many (plotly draws them as gaps).
    """
    bad = [(c, int(np.count_nonzero(~np.isfinite(d[c])))) for c in columns if c in d]
    bad = [(c, k) for c, k in bad if k]
    if not bad:
        return ""
    return (f"{path.name}: NaN or inf values in " + ", ".join(f"{c} ({k} of {d[c].size})"
                                                             for c, k in bad)
            + ": drawn as gaps in the plots below (the run diverged, or the file holds them).")


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, (int, float)):
        return format(v, spec)
    return str(v)


class _Bad(str):
    """A table cell drawn in the ``.bad`` style (red): a status other than completed."""


def _cell(c: Any) -> str:
    if isinstance(c, _Bad):
        return f'<td class="bad">{html.escape(str(c))}</td>'
    return f"<td>{html.escape(_fmt(c))}</td>"


def _status(text: Any) -> Any:
    """A status cell: ``completed`` plain, anything else highlighted."""
    return text if text == "completed" else _Bad(text)


def _table(header: list[str], rows: list[list[Any]], cls: str = "") -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(_cell(c) for c in row) + "</tr>" for row in rows)
    return f'<table class="{cls}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


class _Page:
    """The HTML being assembled: sections, figures (plotly.js inlined with the first)."""

    def __init__(self, title: str) -> None:
        self.title = title
        self.parts: list[str] = []
        self.figures = 0
        self.notes: list[str] = []

    def h(self, level: int, text: str) -> None:
        self.parts.append(f"<h{level}>{html.escape(text)}</h{level}>")

    def p(self, text: str, cls: str = "") -> None:
        self.parts.append(f'<p class="{cls}">{html.escape(text)}</p>')

    def raw(self, text: str) -> None:
        self.parts.append(text)

    def figure(self, fig: Any, name: str) -> None:
        for tr in fig.data:  # plotly adds markers to a line of < 20 points (a step, cut
            if tr.type == "scatter" and tr.mode is None:  # to its ends): lines only
                tr.mode = "lines"
        div = fig.to_html(full_html=False, include_plotlyjs=self.figures == 0,
                          div_id=f"fig-{self.figures}-{name}", auto_play=False,
                          config={"displaylogo": False, "responsive": True})
        self.parts.append(f'<div class="figure" data-name="{html.escape(name)}">{div}</div>')
        self.figures += 1

    def image(self, path: Path, caption: str) -> None:
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        self.parts.append(f'<figure><img alt="{html.escape(caption)}" '
                          f'src="data:image/png;base64,{data}"><figcaption>'
                          f"{html.escape(caption)}</figcaption></figure>")

    def render(self, subtitle: str) -> str:
        notes = "".join(f"<li>{html.escape(n)}</li>" for n in self.notes)
        notes = f'<div class="notes"><b>About this report</b><ul>{notes}</ul></div>'
        return (
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(self.title)}</title><style>{_CSS}</style>"
            f"<script>{_QUIET_INTERRUPT}</script></head><body>"
            f"<h1>{html.escape(self.title)}</h1><p class=\"sub\">{html.escape(subtitle)}</p>"
            + notes + "\n".join(self.parts) + "</body></html>\n")


#: Plotly rejects the promise of an animation that another interrupts (pause, the slider
#: during play) with no reason; nothing awaits it, so the browser would log an uncaught
#: error. Only those reason-less rejections are marked handled; any other still shows.
_QUIET_INTERRUPT = ("window.addEventListener('unhandledrejection', function (e) {"
                    " if (e.reason === undefined) { e.preventDefault(); } });")

_CSS = ("body{font-family:sans-serif;margin:1.5em auto;max-width:1250px;color:#222}"
        "table{border-collapse:collapse;margin:.6em 0;font-size:13px}"
        "th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}"
        "th{background:#f0f0f0}td:first-child,th:first-child{text-align:left}"
        ".sub{color:#555}.notes{background:#f7f7f2;border:1px solid #ddd;padding:.4em 1em;"
        "font-size:13px}.figure{margin:.5em 0 1.5em}img{max-width:100%}"
        "h2{border-bottom:2px solid #ddd;padding-bottom:3px;margin-top:1.6em}"
        ".bad{color:#b00}")


# ---------------------------------------------------------------------------- simulate
def _stepped(run: dict[str, Any]) -> list[str]:
    notes = run.get("metric_notes", {})
    loops = [lp for lp in LOOP_TABLE if not str(notes.get(lp, "")).startswith("no step")]
    if "x" in loops or "y" in loops:  # the position loop commands roll and pitch
        loops = [lp for lp in loops if lp not in ("roll", "pitch")]
    return loops


def _vehicle_of(run: dict[str, Any], folder: Path, name: str) -> Any:
    from ..vehicle import Vehicle

    fields = run.get("vehicle_fields")
    if isinstance(fields, dict):
        return Vehicle.from_mapping(fields, origin=f"{folder / 'run.json'} ({name})")
    try:
        return Vehicle.preset(str(run.get("vehicle")))
    except Exception:  # noqa: BLE001 - an older run.json of a vehicle file
        raise ReportError(f"{folder / 'run.json'}: experiment '{name}' has no vehicle_fields "
                          f"and its vehicle {run.get('vehicle')!r} is not a preset; run "
                          "'quadlab simulate' again to write them") from None


_CHANNEL_COLOR = {"x": "#1f77b4", "y": "#2ca02c", "z": "#9467bd", "roll": "#d62728",
                  "pitch": "#ff7f0e", "yaw": "#8c564b"}


def _time_figure(go: Any, d: dict[str, np.ndarray], name: str) -> Any:
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=3, cols=2, shared_xaxes=True, vertical_spacing=0.07,
                        subplot_titles=[_LOOP_LABEL[lp] for lp in
                                        ("x", "roll", "y", "pitch", "z", "yaw")])
    t = d["t"]
    order = [("x", 1, 1), ("y", 2, 1), ("z", 3, 1), ("roll", 1, 2), ("pitch", 2, 2),
             ("yaw", 3, 2)]
    for i, (loop, r, c) in enumerate(order):
        rc, sc = LOOP_TABLE[loop].reference, LOOP_TABLE[loop].state
        tt, yy = _decimate(t, d[STATE_NAMES[sc]])
        tr, rr = _decimate(t, d[_REF_NAMES[rc]])
        label = _LOOP_LABEL[loop].split(" [")[0]
        fig.add_trace(go.Scatter(x=tt, y=yy, name=label, line={"color": _CHANNEL_COLOR[loop]},
                                 legendgroup=loop,
                                 hovertemplate=f"{label} %{{y:.4g}} at %{{x:.3f}} s"),
                      row=r, col=c)
        fig.add_trace(go.Scatter(x=tr, y=rr, name="reference",
                                   line={"color": "#000", "dash": "dash", "width": 1},
                                   legendgroup="r", showlegend=i == 0,
                                   hovertemplate="reference %{y:.4g} at %{x:.3f} s"),
                      row=r, col=c)
        fig.update_yaxes(title_text=_LOOP_LABEL[loop].split("[")[1].rstrip("]"), row=r, col=c)
    fig.update_xaxes(title_text="t [s]", row=3)
    fig.update_layout(height=700, title={"text": f"{name}: outputs and references"},
                      margin={"t": 70}, hovermode="closest")
    return fig


def _input_figure(go: Any, d: dict[str, np.ndarray], name: str, peaks: dict[str, Any],
                  vehicle: Any) -> Any:
    from plotly.subplots import make_subplots

    from .figures import robust_limits

    fig = make_subplots(rows=5, cols=1, shared_xaxes=True, vertical_spacing=0.035)
    t = d["t"]
    applied_shown = False  # one legend entry for the applied commands of the four panels
    for i, u in enumerate(INPUT_NAMES):
        row = i + 1
        lo = peaks.get(u, {}).get("rotor_min")
        hi = peaks.get(u, {}).get("rotor_max")
        if lo is not None and hi is not None:
            fig.add_hrect(y0=lo, y1=hi, fillcolor="green", opacity=0.10, line_width=0,
                          row=row, col=1)
        tt, yy = _decimate(t, d[f"{u}_cmd"])
        fig.add_trace(go.Scatter(x=tt, y=yy, name="commanded", legendgroup="c",
                                   showlegend=i == 0, line={"color": "#1f77b4"},
                                   hovertemplate=f"{u} commanded %{{y:.4g}} {_U_UNITS[i]}"
                                                 " at %{x:.3f} s"), row=row, col=1)
        if not np.allclose(d[u], d[f"{u}_cmd"], equal_nan=True):
            ta, ya = _decimate(t, d[u])
            fig.add_trace(go.Scatter(x=ta, y=ya, name="applied", legendgroup="a",
                                     showlegend=not applied_shown, line={"color": "#ff7f0e"},
                                     hovertemplate=f"{u} applied %{{y:.4g}} at %{{x:.3f}} s"),
                          row=row, col=1)
            applied_shown = True
        y_lo, y_hi, clipped = robust_limits(d[f"{u}_cmd"], (lo, hi))
        fig.update_yaxes(title_text=f"{u} [{_U_UNITS[i]}]", range=[y_lo, y_hi], row=row, col=1)
        if clipped:
            k = int(np.argmax(np.abs(d[f"{u}_cmd"])))
            fig.add_annotation(x=float(t[k]), y=y_hi if d[f"{u}_cmd"][k] > 0 else y_lo,
                               text=f"peak {d[f'{u}_cmd'][k]:.4g} {_U_UNITS[i]} at "
                                    f"{t[k]:.3g} s (axis clipped; zoom out to see it)",
                               showarrow=True, arrowhead=2, ax=90, ay=18, font={"size": 10},
                               row=row, col=1)
    ws = [c for c in ("w1", "w2", "w3", "w4") if c in d]
    for c in ws:
        tw, yw = _decimate(t, d[c])
        fig.add_trace(go.Scatter(x=tw, y=yw, name=c, hovertemplate=f"{c} %{{y:.4g}} rad/s"),
                      row=5, col=1)
    if math.isfinite(vehicle.w_max):
        fig.add_hline(y=vehicle.w_max, line={"color": "red", "dash": "dash"}, row=5, col=1,
                      annotation_text="w_max", annotation_position="top left")
    if vehicle.w_min > 0:
        fig.add_hline(y=vehicle.w_min, line={"color": "red", "dash": "dot"}, row=5, col=1,
                      annotation_text="w_min", annotation_position="bottom left")
    if ws:
        w = np.concatenate([d[c] for c in ws])
        w_lo, w_hi, clipped = robust_limits(w, (vehicle.w_min, vehicle.w_max))
        fig.update_yaxes(range=[w_lo, w_hi], row=5, col=1)
        if clipped:
            fig.add_annotation(x=float(t[int(np.argmax(d[ws[0]]))]), y=w_hi, showarrow=True,
                               text=f"peak {w.max():.4g} rad/s (axis clipped)", ax=90, ay=18,
                               arrowhead=2, font={"size": 10}, row=5, col=1)
    fig.update_yaxes(title_text="rotor speed [rad/s]", row=5, col=1)
    fig.update_xaxes(title_text="t [s]", row=5, col=1)
    fig.update_layout(height=900, hovermode="closest", margin={"t": 60},
                      title={"text": f"{name}: commands U1..U4 (green: what the rotors can "
                                     "deliver, w_min..w_max) and rotor speeds"})
    return fig


def _simulate_report(folder: Path, page: _Page) -> None:
    from .tables import THESIS_REPORTED

    go = require_plotly()
    run = _check_run(_json(folder, "run.json", "the settings and status of each experiment"),
                     folder / "run.json")
    metrics = _check_metrics(_json(folder, "metrics.json", "the step metrics of each "
                                   "experiment"), folder / "metrics.json")
    flights = {}
    for name in run:
        flights[name] = _read_flight(_need(folder, f"{name}.csv",
                                           f"the time series of experiment '{name}'"))
    page.h(2, "Settings")
    rows = []
    for name, r in run.items():
        rows.append([name, _status(r.get("status")), r.get("message"), r.get("frame"),
                     r.get("vehicle"),
                     r.get("actuators"), f"{100 * float(r.get('saturation_fraction', 0)):.1f} %",
                     f"{flights[name]['t'][-1]:g} s, {flights[name]['t'].size} samples"])
    page.raw(_table(["experiment", "status", "message", "frame", "vehicle", "actuators",
                     "beyond rotor limits", "recorded"], rows))
    for name, r in run.items():
        for note in r.get("notes", []):
            page.p(f"{name}: {note}")
    page.h(2, "Step metrics next to the thesis")
    page.p("Thesis values: chapter 6 (overshoot %, 2 % settling time), where it reports them. "
           "'-': no value (no step, or the response did not settle).")
    other = [name for name, r in run.items() if r.get("gains_file")]
    if other:
        page.p(f"{', '.join(other)}: flown with the gains of {run[other[0]]['gains_file']} "
               "(--gains), not the thesis's: the thesis column gives the thesis's values for "
               "its own gains, not a target for this run.", "bad")
    rows = []
    for name, r in run.items():
        tr = r.get("tracking")
        if tr:
            rows.append([name, "tracking", "-", "-", "-", "-", "-", "-",
                         f"RMS position error {tr['rms_position_error']:.4g} m"])
            continue
        for loop in _stepped(r):
            m = metrics.get(name, {}).get(loop, {})
            th = THESIS_REPORTED.get((name, loop))
            thesis = f"{th[0]:g} %, {th[1]:g} s" if th else ""
            if th and r.get("gains_file"):
                thesis += " (thesis gains; this run used other gains)"
            label = name if r.get("status") == "completed" else _Bad(f"{name} ({r['status']})")
            rows.append([label, loop, m.get("rise_time"), m.get("overshoot_pct"),
                         m.get("settling_time_2pct"), m.get("settling_time_5pct"),
                         m.get("steady_state_error"), m.get("itae"), thesis])
    page.raw(_table(["experiment", "loop", "rise [s]", "overshoot [%]", "settling 2 % [s]",
                     "settling 5 % [s]", "steady-state error", "ITAE", "thesis (OS, ts 2 %)"],
                    rows))
    rows = [[name, u, p["peak_abs"], p["rotor_min"], p["rotor_max"]]
            for name, r in run.items() for u, p in r.get("peak_commands", {}).items()]
    page.h(3, "Peak commands against what the rotors can deliver")
    page.raw(_table(["experiment", "input", "peak |command|", "rotor min", "rotor max"], rows))
    n_max = max(d["t"].size for d in flights.values())  # run.json holds one at least
    if n_max > MAX_POINTS:
        page.notes.append(f"Time plots draw at most {MAX_POINTS} points per line out of up to "
                          f"{n_max} samples: the minimum and maximum of each bucket of samples "
                          "are kept, so peaks and steps are those of the full record (the CSV "
                          "files hold every sample).")
    page.notes.append(f"The 3-D animations show at most {MAX_FRAMES} instants, evenly spaced "
                      "in time; the attitude is the recorded phi, theta, psi (Z-Y-X), the arms "
                      "are the vehicle's arm length l to scale, the spin directions those of "
                      "the mixer (quadlab.mixer.SPIN). The 3-D axes are right-handed with up "
                      "up: a NED flight is drawn as East, North, Up (y, x, -z), so nothing is "
                      "mirrored.")
    for name, d in flights.items():
        r = run[name]
        vehicle = _vehicle_of(r, folder, name)
        page.h(2, f"Experiment {name}")
        if r.get("status") != "completed":
            page.p(f"Status: {r.get('status')} ({r.get('message')}).", "bad")
        gaps = _nonfinite_note(folder / f"{name}.csv", d, ["t", *STATE_NAMES, *INPUT_NAMES,
                                                           *(f"{u}_cmd" for u in INPUT_NAMES),
                                                           *_REF_NAMES, "w1", "w2", "w3",
                                                           "w4"])
        if gaps:
            page.p(gaps, "bad")
        page.figure(_time_figure(go, d, name), f"{name}-outputs")
        page.figure(_input_figure(go, d, name, r.get("peak_commands", {}), vehicle),
                    f"{name}-inputs")
        states = np.column_stack([d[s] for s in STATE_NAMES])
        page.figure(flight_animation(d["t"], states, vehicle, r.get("frame", "ENU"),
                                     title=f"{name}: flight in 3-D ({r.get('frame', 'ENU')}, "
                                           f"arm length {vehicle.l:g} m)"),
                    f"{name}-flight3d")


# ---------------------------------------------------------------------------- studies
def _members(folder: Path) -> tuple[list[str], dict[str, list[str]]]:
    header, rows = _read_table(_need(folder, "members.csv", "one row per member"))
    cols = {h: [row[i] if i < len(row) else "" for row in rows] for i, h in enumerate(header)}
    if "status" not in cols or "member" not in cols:
        raise ReportError(f"{folder / 'members.csv'}: not a quadlab study table (no member or "
                          "status column)")
    params = header[header.index("member") + 1:header.index("status")]
    return params, cols


def _histogram(go: Any, v: np.ndarray, title: str, xlabel: str, not_settled_label: str
               ) -> Any:
    """Bars of the binned finite values and one bar of the members without a value."""
    fin = v[np.isfinite(v)]
    missing = int(v.size - fin.size)
    fig = go.Figure()
    if fin.size:
        bins = min(50, max(5, int(np.sqrt(fin.size))))
        counts, edges = np.histogram(fin, bins=bins)
        fig.add_trace(go.Bar(x=_list(0.5 * (edges[:-1] + edges[1:])), y=counts.tolist(),
                             width=_list(np.diff(edges)), name="members",
                             marker={"color": "#1f77b4"},
                             hovertemplate="%{y} members near %{x:.4g}<extra></extra>"))
    if missing:
        fig.add_trace(go.Bar(x=[not_settled_label], y=[missing], xaxis="x2",
                             name=not_settled_label, marker={"color": "#d62728"},
                             hovertemplate="%{y} members " + not_settled_label
                             + "<extra></extra>"))
        fig.update_layout(xaxis={"domain": [0.0, 0.8]},
                          xaxis2={"domain": [0.85, 1.0], "type": "category"})
    fig.update_layout(title={"text": f"{title}: {v.size} completed members"
                             + (f", {missing} {not_settled_label}" if missing else ""),
                             "font": {"size": 12}},
                      xaxis_title=xlabel, yaxis_title="members", height=330, bargap=0.02,
                      showlegend=False, margin={"t": 50, "b": 40})
    return fig


def _check_summary(summary: Any, path: Path) -> dict[str, Any]:
    """The shape and types of the ``summary.json`` fields a study report uses."""
    _check(summary, (dict,), path, "(top level)")
    for key, types in (("status_counts", (dict,)), ("loops", (dict,)), ("worst", (list,)),
                       ("failures", (list,)), ("worst_by", _OPT_STR)):
        if key in summary:
            _check(summary[key], types, path, key)
    for loop, d in summary.get("loops", {}).items():
        _check(d, (dict,), path, f"loops.{loop}")
        for m, q in d.items():
            _check(q, (dict,), path, f"loops.{loop}.{m}")
    for key in ("worst", "failures"):
        for i, c in enumerate(summary.get(key, [])):
            _check(c, (dict,), path, f"{key}[{i}]")
            if "member" not in c:
                raise ReportError(f"{path}: field '{key}[{i}].member' is missing")
            _check(c.get("parameters"), (dict,), path, f"{key}[{i}].parameters")
    return summary


def _study_report(folder: Path, page: _Page, kind: str) -> None:
    go = require_plotly()
    summary = _check_summary(_json(folder, "summary.json", "the study's summary"),
                             folder / "summary.json")
    params, cols = _members(folder)
    status = cols["status"]
    ok = np.array([s == "completed" for s in status])
    n = len(status)
    page.h(2, "Settings")
    page.raw(_table(["kind", "members", "completed", "parameters", "horizon", "executor",
                     "seconds"],
                    [[kind, n, int(ok.sum()), ", ".join(params), f"{summary.get('horizon')} s",
                      summary.get("executor"), summary.get("seconds")]]))
    counts = summary.get("status_counts", {})
    page.p("Status of the members: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    page.h(2, "Percentiles over the completed members")
    rows = []
    for loop, d in summary.get("loops", {}).items():
        for m, q in d.items():
            extra = (f"{q.get('not_settled')} not settled" if q.get("not_settled")
                     else (f"{q.get('undefined')} undefined" if q.get("undefined") else ""))
            rows.append([loop, m, q.get("p5"), q.get("median"), q.get("p95"), q.get("max"),
                         extra])
    page.raw(_table(["loop", "metric", "p5", "median", "p95", "max", "members without a value"],
                    rows))
    page.p("A percentile that falls among the members that never settled is shown as '-' "
           "(beyond the horizon).")
    if summary.get("worst"):
        page.h(3, f"Worst members by {summary.get('worst_by')}")
        page.raw(_table(["member", "ITAE", *params],
                        [[c["member"], c.get("itae"), *(c["parameters"].get(p) for p in params)]
                         for c in summary["worst"]]))
    if summary.get("failures"):
        page.h(3, "Failed members (the first)")
        page.raw(_table(["member", "status", "message", *params],
                        [[c["member"], c["status"], c["message"],
                          *(c["parameters"].get(p) for p in params)]
                         for c in summary["failures"]]))
    loops = list(summary.get("loops", {})) or ["z"]
    idx = np.flatnonzero(ok)
    if idx.size > MAX_MEMBERS:
        page.notes.append(f"The histograms bin the first {MAX_MEMBERS} of {idx.size} completed "
                          "members (the percentiles above are over all of them).")
        idx = idx[:MAX_MEMBERS]
    page.notes.append("Histograms: the members without a value (a response that never settles "
                      "within its 2 % band, or has no final value) are counted in their own red "
                      "bar, not left out; members that did not complete are not in them (see "
                      "the status counts).")
    page.h(2, "Histograms of the metrics")
    for loop in loops:
        for m, label, missing in (("overshoot_pct", "overshoot [%]", "no value"),
                                  ("settling_time_2pct", "settling time 2 % [s]", "not settled"),
                                  ("itae", "ITAE [s^2 x unit of the loop]", "no value")):
            key = f"{loop}.{m}"
            if key not in cols:
                raise ReportError(f"{folder / 'members.csv'}: no column {key}")
            v = np.array([_float(cols[key][i]) for i in idx])
            page.figure(_histogram(go, v, f"{loop}: {label}", label, missing), f"hist-{key}")
    env = folder / "envelope.csv"
    page.h(2, "Envelope of the responses")
    if env.is_file():
        _verify(env)
        page.figure(_envelope_figure(go, env, page), "envelope")
    else:
        page.p("No envelope.csv in the folder: the run that wrote it drew no envelope "
               "(--no-figures without --report, or no completed member).", "bad")
    if kind == "sweep":
        _sweep_maps(go, page, params, cols, ok, loops)


def write_envelope(path: Path, t: np.ndarray, ys: np.ndarray, ref: np.ndarray, loop: str
                   ) -> Path:
    """``envelope.csv``: the min, 5 %, median, 95 % and max over ``ys`` (members x samples)
    of a loop's response at each time, with the reference; a comment line says how many
    members and which loop.
    """
    unit = _LOOP_LABEL.get(loop, "[-]").split("[")[-1].rstrip("]")
    q = np.column_stack([t, ref, np.nanmin(ys, axis=0), np.nanpercentile(ys, 5, axis=0),
                         np.nanmedian(ys, axis=0), np.nanpercentile(ys, 95, axis=0),
                         np.nanmax(ys, axis=0)])
    header = (f"quadlab envelope: loop {loop}, unit {unit}, members {ys.shape[0]}\n"
              "t,reference,min,p5,median,p95,max")
    np.savetxt(path, q, delimiter=",", header=header, comments="# ", fmt="%.8g")
    return path


_ENVELOPE_META = re.compile(r"# quadlab envelope: loop (\S+), unit (\S+), members (\d+)$")
_ENVELOPE_COLUMNS = "t,reference,min,p5,median,p95,max"


def _envelope_figure(go: Any, path: Path, page: _Page | None = None) -> Any:
    with path.open(encoding="utf-8") as fh:
        first, second = fh.readline().rstrip("\r\n"), fh.readline().rstrip("\r\n")
    meta = _ENVELOPE_META.match(first)
    if meta is None:
        raise ReportError(f"{path}, line 1: expected '# quadlab envelope: loop LOOP, unit "
                          f"UNIT, members N' (as quadlab writes it), got {first[:60]!r}")
    if second.lstrip("# ").strip() != _ENVELOPE_COLUMNS:
        raise ReportError(f"{path}, line 2: expected the columns '# {_ENVELOPE_COLUMNS}', "
                          f"got {second[:60]!r}")
    info = dict(zip(("loop", "unit", "members"), meta.groups()))
    try:
        q = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    except ValueError:
        raise ReportError(f"{path}, {_bad_line(path, 7, 2)}") from None
    if q.shape[1] != 7 or q.shape[0] == 0:
        raise ReportError(f"{path}: {q.shape[0]} rows of {q.shape[1]} values; expected rows "
                          f"of the 7 columns {_ENVELOPE_COLUMNS}")
    if page is not None:
        cols = dict(zip(_ENVELOPE_COLUMNS.split(","), q.T))
        gaps = _nonfinite_note(path, cols, list(cols))
        if gaps:
            page.p(gaps, "bad")
    t = q[:, 0]
    fig = go.Figure()
    for lo, hi, label, alpha in ((2, 6, "min-max", 0.15), (3, 5, "5-95 %", 0.35)):
        tl, yl = _decimate(t, q[:, lo])
        th, yh = _decimate(t, q[:, hi])
        fig.add_trace(go.Scatter(x=tl, y=yl, line={"width": 0}, showlegend=False,
                                 hoverinfo="skip"))
        fig.add_trace(go.Scatter(x=th, y=yh, line={"width": 0}, fill="tonexty", name=label,
                                 fillcolor=f"rgba(31,119,180,{alpha})",
                                 hovertemplate=f"{label} upper %{{y:.4g}}<extra></extra>"))
    tm, ym = _decimate(t, q[:, 4])
    tr, yr = _decimate(t, q[:, 1])
    fig.add_trace(go.Scatter(x=tm, y=ym, name="median", line={"color": "#1f77b4"}))
    fig.add_trace(go.Scatter(x=tr, y=yr, name="reference",
                             line={"color": "#000", "dash": "dash", "width": 1}))
    fig.update_layout(title={"text": f"{info.get('loop', '?')} response of "
                             f"{info.get('members', '?')} members (the first completed ones), "
                             "re-run at the control rate"},
                      xaxis_title="t [s]", yaxis_title=f"{info.get('loop', '')} "
                      f"[{info.get('unit', '-')}]", height=420, hovermode="x")
    return fig


def _sweep_maps(go: Any, page: _Page, params: list[str], cols: dict[str, list[str]],
                ok: np.ndarray, loops: list[str]) -> None:
    page.h(2, "Sweep maps")
    if len(params) not in (1, 2):
        page.p(f"A sweep of {len(params)} parameters: maps are drawn for one or two; see "
               "members.csv.")
        return
    vals = [np.array([_float(v) for v in cols[p]]) for p in params]
    for loop in loops:
        for m in ("itae", "overshoot_pct"):
            v = np.array([_float(x) for x in cols[f"{loop}.{m}"]])
            v = np.where(ok, v, np.nan)
            if len(params) == 1:
                fig = go.Figure(go.Scatter(x=_list(vals[0]), y=_list(v), mode="lines+markers"))
                fig.update_layout(xaxis_title=params[0], yaxis_title=f"{loop} {m}", height=380,
                                  title={"text": f"{loop} {m} over {params[0]} (gaps: failed "
                                                 "or not settled)"})
            else:
                a, b = (np.unique(x) for x in vals)
                grid = np.full((b.size, a.size), np.nan)
                for i in range(v.size):
                    grid[np.searchsorted(b, vals[1][i]), np.searchsorted(a, vals[0][i])] = v[i]
                fig = go.Figure(go.Heatmap(
                    x=_list(a), y=_list(b), z=[_list(row) for row in grid],
                    colorscale="Viridis", colorbar={"title": {"text": f"{loop} {m}"}},
                    hovertemplate=f"{params[0]} %{{x:.4g}}<br>{params[1]} %{{y:.4g}}<br>"
                                  f"{m} %{{z:.4g}}<extra></extra>"))
                fig.update_layout(xaxis_title=params[0], yaxis_title=params[1], height=480,
                                  plot_bgcolor="#bbbbbb",
                                  title={"text": f"{loop} {m} (grey: failed or not settled)"})
            page.figure(fig, f"map-{loop}-{m}")


# ---------------------------------------------------------------------------- compare
#: The metric columns of comparison.csv the compare table shows, and their headings.
_COMPARE_HEADS = {"overshoot_pct": "OS [%]", "settling_2pct": "ts2% [s]",
                  "settling_time_2pct": "ts2% [s]", "itae": "ITAE",
                  "rms_position_error": "RMS error [m]"}
_COMPARE_METRICS = tuple(_COMPARE_HEADS)


def _compare_report(folder: Path, page: _Page) -> None:
    path = _need(folder, "comparison.csv", "the table of the runs")
    header, rows = _read_table(path)
    missing = [h for h in ("case", "controller", "status") if h not in header]
    if missing:
        raise ReportError(f"{path}, line 1: no column {', '.join(missing)} (the header is "
                          "not as quadlab compare wrote it)")
    page.h(2, "Controllers x cases")
    want = ["case", "controller", "status"]
    metrics = [h for h in header if h.endswith(_COMPARE_METRICS)]
    keep = want + metrics + [h for h in ("message",) if h in header]
    ix = [header.index(h) for h in keep]
    shown_as = [_COMPARE_HEADS.get(h.rsplit(".", 1)[-1], "") for h in keep]
    heads = [f"{h.rsplit('.', 1)[0]} {s}" if s and "." in h else h
             for h, s in zip(keep, shown_as)]
    st = keep.index("status")
    page.raw(_table(heads, [[_status(row[i]) if j == st else _maybe_num(row[i])
                             for j, i in enumerate(ix)] for row in rows]))
    if any(row[header.index("status")] != "completed" for row in rows):
        page.p("Red: a run that did not complete (its metrics are those of the part flown).",
               "bad")
    other = [h for h in header if h not in keep]
    if other:
        page.p("More columns in comparison.csv: " + ", ".join(other))
    figs = sorted(folder.glob("compare-*.png"))
    page.h(2, "Responses per case")
    if figs:
        page.notes.append("compare writes no time series, only its figures: the responses are "
                          "its PNG figures, embedded (not interactive).")
        for f in figs:
            _verify(f)
            page.image(f, f.stem.removeprefix("compare-"))
    else:
        page.p("No compare-*.png figures in the folder (run without --no-figures to have "
               "them).", "bad")


def _maybe_num(text: str) -> Any:
    try:
        return float(text)
    except ValueError:
        return text


# ---------------------------------------------------------------------------- tune
def tune_data_path(gains_file: Path) -> Path:
    """Where ``quadlab tune --report`` keeps the data of its report: ``STEM-tune.json``."""
    gains_file = Path(gains_file)
    return gains_file.with_name(gains_file.stem + "-tune.json")


def tune_report_path(gains_file: Path) -> Path:
    """The report of a tuning run: ``STEM-report.html`` beside its gains file."""
    gains_file = Path(gains_file)
    return gains_file.with_name(gains_file.stem + "-report.html")


def write_tune_data(path: Path, before: dict, after: dict, title: str,
                    figures: list[Path] | tuple[Path, ...] = ()) -> Path:
    """The gains, metrics, margins and step responses of the start and tuned gains
    (``quadlab.tuning.robustness.robustness_report`` of each) as JSON: what a tune report reads;
    ``figures``: the PNG files tune wrote (the report embeds those it finds).
    """
    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        if isinstance(v, np.ndarray):
            return clean(v.tolist())
        if isinstance(v, (np.floating, float)):
            return float(v) if math.isfinite(v) else None
        if isinstance(v, (np.integer, np.bool_)):
            return v.item()
        return v

    def one(rep: dict) -> dict:
        out = {k: clean(v) for k, v in rep.items() if not k.startswith("_")}
        t, y, r = rep["_response"]
        out["response"] = {"t": clean(np.asarray(t)), "y": clean(np.asarray(y)),
                           "reference": clean(np.asarray(r))}
        return out

    data = {"title": title, "figures": [str(Path(f).resolve()) for f in figures],
            "loops": {lp: {"start": one(before[lp]), "tuned": one(after[lp])}
                      for lp in before}}
    Path(path).write_text(json.dumps(data), encoding="utf-8")
    return Path(path)


def _check_tune(data: Any, path: Path) -> None:
    """The shape and types of the ``STEM-tune.json`` fields a tune report uses."""
    _check(data, (dict,), path, "(top level)")
    if "loops" not in data:
        raise ReportError(f"{path}: field 'loops' is missing (the tuned loops); the file is "
                          "not as quadlab tune --report wrote it")
    _check(data["loops"], (dict,), path, "loops")
    if not data["loops"]:
        raise ReportError(f"{path}: field 'loops' holds no loop")
    _check(data.get("title", ""), (str,), path, "title")
    _check(data.get("figures", []), (list,), path, "figures")
    for i, f in enumerate(data.get("figures", [])):
        _check(f, (str,), path, f"figures[{i}]")
    for loop, d in data["loops"].items():
        _check(d, (dict,), path, f"loops.{loop}")
        for label in ("start", "tuned"):
            where = f"loops.{loop}.{label}"
            rep = _check(d.get(label), (dict,), path, where)
            for key in ("kp", "ki", "kd", "n", "b", "c", "gain_margin_db", "phase_margin_deg",
                        "delay_margin_s", "peak_sensitivity"):
                _check(rep.get(key), _OPT_NUM, path, f"{where}.{key}")
            _check(rep.get("metrics", {}), (dict,), path, f"{where}.metrics")
            rsp = _check(rep.get("response"), (dict,), path, f"{where}.response")
            sizes = set()
            for key in ("t", "y", "reference"):
                v = _check(rsp.get(key), (list,), path, f"{where}.response.{key}")
                if not all(isinstance(e, _OPT_NUM) and not isinstance(e, bool) for e in v):
                    raise ReportError(f"{path}: field '{where}.response.{key}' must be a "
                                      "list of numbers")
                sizes.add(len(v))
            if len(sizes) != 1:
                raise ReportError(f"{path}: fields '{where}.response.t, y, reference' must "
                                  "have the same length")


def _tune_report(gains_file: Path, page: _Page) -> None:
    go = require_plotly()
    data_path = tune_data_path(gains_file)
    if not data_path.is_file():
        raise ReportError(f"no {data_path} (the data of the tuning run, written by 'quadlab "
                          f"tune --report'): run 'quadlab tune --out {gains_file} --report'")
    try:
        data = json.loads(data_path.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise ReportError(f"{data_path}: not valid JSON ({exc})") from None
    _check_tune(data, data_path)
    page.p(data.get("title", ""))
    page.h(2, "Gains and metrics, start and tuned")
    rows = []
    for loop, d in data["loops"].items():
        for label in ("start", "tuned"):
            rep = d[label]
            m = rep.get("metrics", {})
            rows.append([loop if label == "start" else "", label, rep.get("kp"), rep.get("ki"),
                         rep.get("kd"), rep.get("n"), rep.get("b"), rep.get("c"),
                         m.get("overshoot_pct"), m.get("settling_time_2pct"), m.get("itae"),
                         rep.get("gain_margin_db"), rep.get("phase_margin_deg"),
                         rep.get("delay_margin_s"), rep.get("peak_sensitivity"),
                         "ok" if rep.get("within_rotor_limits") else "beyond"])
    page.raw(_table(["loop", "", "kp", "ki", "kd", "N", "b", "c", "overshoot [%]",
                     "settling 2 % [s]", "ITAE", "GM [dB]", "PM [deg]", "DM [s]", "Ms",
                     "rotors"], rows))
    if gains_file.is_file():
        page.h(3, f"The gains file {gains_file.name}")
        page.raw(f"<pre>{html.escape(gains_file.read_text(encoding='utf-8'))}</pre>")
    page.h(2, "Step responses before and after")
    for loop, d in data["loops"].items():
        fig = go.Figure()
        s, u = d["start"]["response"], d["tuned"]["response"]
        t0 = np.asarray(s["t"], dtype=float)
        # the colours of gains.png (matplotlib's first two): start blue, tuned orange
        for label, rsp, color in (("start", s, "#1f77b4"), ("tuned", u, "#ff7f0e")):
            tt, yy = _decimate(np.asarray(rsp["t"], float), np.asarray(rsp["y"], float))
            fig.add_trace(go.Scatter(x=tt, y=yy, name=label, line={"color": color}))
        tr, rr = _decimate(t0, np.asarray(s["reference"], dtype=float))
        fig.add_trace(go.Scatter(x=tr, y=rr, name="reference",
                                 line={"color": "#000", "dash": "dash", "width": 1}))
        fig.update_layout(title={"text": f"{loop}: start vs tuned"}, xaxis_title="t [s]",
                          yaxis_title=_LOOP_LABEL.get(loop, loop), height=380,
                          hovermode="x", margin={"r": 30, "t": 80},
                          legend={"orientation": "h", "x": 1.0, "xanchor": "right",
                                  "y": 1.02, "yanchor": "bottom"})
        page.figure(fig, f"tune-{loop}")
    pngs = [Path(f) for f in data.get("figures", [])]
    pngs = [f if f.is_file() else gains_file.parent / f.name for f in pngs]
    found = [f for f in pngs if f.is_file()]
    if found:
        page.h(2, "The PNG figures tune wrote")
        for f in found:
            page.image(f, f.name)


# ---------------------------------------------------------------------------- entry points
def _is_gains_file(path: Path) -> bool:
    """Whether ``path`` is a gains file (what ``quadlab tune`` writes: a TOML file of
    ``[controller.gains.LOOP]`` tables, or of ``[controller]`` type and options), not a
    scenario or another TOML file.
    """
    from ..config.gains import load_gains_file
    from ..errors import QuadlabError

    if path.suffix != ".toml":
        return False
    try:
        load_gains_file(path)
    except QuadlabError:
        return False
    return True


def report_kind(path: Path) -> str:
    """What wrote ``path``: "simulate", "compare", "montecarlo", "sweep" (an output
    folder: its manifest.json, else the files it holds) or "tune" (a gains file).
    """
    from ..outputs import read_manifest

    path = Path(path)
    if path.is_file():
        if tune_data_path(path).is_file() or _is_gains_file(path):
            return "tune"
        raise ReportError(f"{path}: not an output folder of quadlab nor a gains file written "
                          "by quadlab tune --report (give the --out folder of simulate, "
                          "compare, montecarlo or sweep, or the gains file of tune)")
    if not path.is_dir():
        raise ReportError(f"{path}: no such folder")
    manifest = read_manifest(path) or {}
    command = str(manifest.get("command", "")).split()[0] if manifest.get("command") else ""
    if command in ("simulate", "compare", "montecarlo", "sweep"):
        return command
    if (path / "comparison.csv").is_file():
        return "compare"
    if (path / "members.csv").is_file():
        return "sweep" if (path / "heatmap-itae.png").is_file() else "montecarlo"
    if (path / "run.json").is_file() or (path / "metrics.json").is_file():
        return "simulate"
    raise ReportError(f"{path}: no run.json, members.csv or comparison.csv: not the output "
                      "folder of quadlab simulate, compare, montecarlo or sweep")


def build_report(path: Path, kind: str | None = None, name: str | None = None) -> str:
    """The HTML text of the report of ``path`` (an output folder, or a gains file for
    ``kind="tune"``); ``name`` names it in the title (default: the folder's name).
    """
    from .._version import __version__

    require_plotly()
    path = Path(path)
    kind = kind or report_kind(path)
    title = {"simulate": "quadlab simulate", "compare": "quadlab compare",
             "montecarlo": "quadlab montecarlo", "sweep": "quadlab sweep",
             "tune": "quadlab tune"}[kind]
    name = name or path.name
    page = _Page(f"{title}: {name}")
    if kind == "simulate":
        _simulate_report(path, page)
    elif kind == "compare":
        _compare_report(path, page)
    elif kind in ("montecarlo", "sweep"):
        _study_report(path, page, kind)
    else:
        _tune_report(path, page)
    if page.figures:
        page.notes.append("Self-contained: plotly.js is embedded once and every figure is in "
                          "this file; nothing is fetched from the network.")
    else:
        page.notes.append("Self-contained: this report has no interactive figure, so it holds "
                          "no plotly.js; its figures are PNG images embedded in this file; "
                          "nothing is fetched from the network.")
    return page.render(f"Report of {name} by quadlab {__version__}. Plots: drag "
                       "to zoom, double-click to reset, hover for values.")


def write_report(path: Path, kind: str | None = None, target: Path | None = None,
                 name: str | None = None) -> Path:
    """Build the report of ``path`` and write it (``path/report.html`` for a folder,
    :func:`tune_report_path` for a gains file, or ``target``); return where. ``name``:
    the title's name of the folder (default: its own).

    Raises
    ------
    ReportError
        Without plotly, or when a file the report needs is missing (the message names it).
    """
    from ..outputs import atomic_path

    path = Path(path)
    kind = kind or report_kind(path)
    text = build_report(path, kind, name)
    if target is None:
        target = tune_report_path(path) if kind == "tune" else path / REPORT
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return target


@contextlib.contextmanager
def building_report(out: Any, kind: str, enabled: bool = True) -> Iterator[None]:
    """Around the work of a command writing the :class:`~quadlab.outputs.OutputDir`
    ``out`` (entered: its staging folder): on success, and after a
    :class:`~quadlab.errors.RunError` (a run whose results are still written), write
    ``report.html`` into it before it commits. Checks plotly first.
    """
    if not enabled:
        yield
        return
    require_plotly()
    folder, name = Path(out.path), Path(out.target).name
    try:
        yield
    except RunError:
        write_report(folder, kind, name=name)
        raise
    write_report(folder, kind, name=name)
