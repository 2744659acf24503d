"""Self-contained HTML reports of quadlab output folders (Plotly; the ``lab`` extra).

A report is one file, ``report.html``, that opens offline from ``file://``: plotly.js is
embedded once, inline (not at all in a report without an interactive figure), and the few
static figures it shows are embedded as ``data:`` URIs; nothing is fetched from the network.
It renders the data model of :mod:`.model` (which reads and checks the folder's files:
against its ``manifest.json`` (sha256) when there is one, and for the shape of each JSON
field and CSV row it uses, a :class:`ReportError` naming the file and the field or line),
and knows nothing of the files itself. A report is built from the files of an output folder
only (``run.json``, ``metrics.json``, the CSV of each flight, ``members.csv``,
``summary.json``, ``envelope.csv``, ``comparison.csv``, ...), so ``quadlab simulate
--report`` and ``quadlab report DIR`` on the same folder give the same report. See
``docs/reports.md``.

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
import html
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .._extras import install_hint
from ..errors import InputError, RunError
from ..frames import rotation_matrix
from .model import (
    LOOP_LABEL,
    MAX_MEMBERS,
    Envelope,
    EstimationPanel,
    Flagged,
    Flight,
    Histogram,
    ReportError,
    StudyModel,
    Table,
    compare_model,
    report_kind,
    simulate_model,
    study_model,
    tune_data_path,
    tune_model,
    tune_report_path,
    write_envelope,
    write_tune_data,
)

__all__ = ["REPORT", "ReportError", "require_plotly", "flight_animation", "write_report",
           "report_kind", "tune_report_path", "tune_data_path", "write_tune_data",
           "write_envelope", "building_report", "MAX_MEMBERS"]

#: The file name of a report inside an output folder.
REPORT = "report.html"
#: Points a line of an interactive time plot keeps at most (per-bucket min and max).
MAX_POINTS = 1500
#: Frames of a flight animation at most.
MAX_FRAMES = 100

_INSTALL = f"install it with: {install_hint('lab')}"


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
def _decimate(t: np.ndarray, y: np.ndarray, n: int = MAX_POINTS) -> tuple[list, list]:
    """The points of a line worth drawing (:func:`quadlab.report.figures.shown`), without
    most inner points of runs of equal values (a step reference, a command held at zero):
    the line drawn through the rest is the same; one point in 30 stays, for the hover.
    """
    from .figures import shown

    ts, ys = shown(t, y, n=n)
    if ys.size > 2:
        same = np.zeros(ys.size, dtype=bool)
        same[1:-1] = (ys[1:-1] == ys[:-2]) & (ys[1:-1] == ys[2:])
        same[::30] = False
        ts, ys = ts[~same], ys[~same]
    return _list(ts), _list(ys)






























def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, (int, float)):
        return format(v, spec)
    return str(v)


def _cell(c: Any) -> str:
    if isinstance(c, Flagged):
        return f'<td class="bad">{html.escape(str(c))}</td>'
    return f"<td>{html.escape(_fmt(c))}</td>"


def _table(table: Table) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in table.header)
    body = "".join("<tr>" + "".join(_cell(c) for c in row) + "</tr>" for row in table.rows)
    return f'<table class=""><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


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




_CHANNEL_COLOR = {"x": "#1f77b4", "y": "#2ca02c", "z": "#9467bd", "roll": "#d62728",
                  "pitch": "#ff7f0e", "yaw": "#8c564b"}
#: where each loop's panel sits in the outputs figure: (row, column)
_PANEL_AT = {"x": (1, 1), "y": (2, 1), "z": (3, 1), "roll": (1, 2), "pitch": (2, 2),
             "yaw": (3, 2)}


def _time_figure(go: Any, flight: Flight) -> Any:
    """The six loops' responses and references of a flight (:attr:`Flight.loops`)."""
    from plotly.subplots import make_subplots

    fig = make_subplots(rows=3, cols=2, shared_xaxes=True, vertical_spacing=0.07,
                        subplot_titles=[LOOP_LABEL[lp] for lp in
                                        ("x", "roll", "y", "pitch", "z", "yaw")])
    for i, panel in enumerate(flight.loops):
        r, c = _PANEL_AT[panel.loop]
        tt, yy = _decimate(panel.response.t, panel.response.y)
        tr, rr = _decimate(panel.reference.t, panel.reference.y)
        label = panel.label
        fig.add_trace(go.Scatter(x=tt, y=yy, name=label,
                                 line={"color": _CHANNEL_COLOR[panel.loop]},
                                 legendgroup=panel.loop,
                                 hovertemplate=f"{label} %{{y:.4g}} at %{{x:.3f}} s"),
                      row=r, col=c)
        fig.add_trace(go.Scatter(x=tr, y=rr, name="reference",
                                   line={"color": "#000", "dash": "dash", "width": 1},
                                   legendgroup="r", showlegend=i == 0,
                                   hovertemplate="reference %{y:.4g} at %{x:.3f} s"),
                      row=r, col=c)
        fig.update_yaxes(title_text=panel.unit, row=r, col=c)
    fig.update_xaxes(title_text="t [s]", row=3)
    fig.update_layout(height=700, title={"text": f"{flight.name}: outputs and references"},
                      margin={"t": 70}, hovermode="closest")
    return fig


def _input_figure(go: Any, flight: Flight) -> Any:
    """U1..U4 commanded and applied with the band the rotors can deliver, and the rotor
    speeds with their limits (:attr:`Flight.commands`, :attr:`Flight.rotors`).
    """
    from plotly.subplots import make_subplots

    from .figures import robust_limits

    vehicle = flight.vehicle
    fig = make_subplots(rows=5, cols=1, shared_xaxes=True, vertical_spacing=0.035)
    applied_shown = False  # one legend entry for the applied commands of the four panels
    for i, panel in enumerate(flight.commands):
        row, u, unit = i + 1, panel.input, panel.unit
        t, cmd = panel.commanded.t, panel.commanded.y
        lo, hi = panel.band
        if lo is not None and hi is not None:
            fig.add_hrect(y0=lo, y1=hi, fillcolor="green", opacity=0.10, line_width=0,
                          row=row, col=1)
        tt, yy = _decimate(t, cmd)
        fig.add_trace(go.Scatter(x=tt, y=yy, name="commanded", legendgroup="c",
                                   showlegend=i == 0, line={"color": "#1f77b4"},
                                   hovertemplate=f"{u} commanded %{{y:.4g}} {unit}"
                                                 " at %{x:.3f} s"), row=row, col=1)
        if panel.applied is not None:
            ta, ya = _decimate(t, panel.applied.y)
            fig.add_trace(go.Scatter(x=ta, y=ya, name="applied", legendgroup="a",
                                     showlegend=not applied_shown, line={"color": "#ff7f0e"},
                                     hovertemplate=f"{u} applied %{{y:.4g}} at %{{x:.3f}} s"),
                          row=row, col=1)
            applied_shown = True
        y_lo, y_hi, clipped = robust_limits(cmd, (lo, hi))
        fig.update_yaxes(title_text=f"{u} [{unit}]", range=[y_lo, y_hi], row=row, col=1)
        if clipped:
            k = int(np.argmax(np.abs(cmd)))
            fig.add_annotation(x=float(t[k]), y=y_hi if cmd[k] > 0 else y_lo,
                               text=f"peak {cmd[k]:.4g} {unit} at "
                                    f"{t[k]:.3g} s (axis clipped; zoom out to see it)",
                               showarrow=True, arrowhead=2, ax=90, ay=18, font={"size": 10},
                               row=row, col=1)
    for s in flight.rotors:
        tw, yw = _decimate(s.t, s.y)
        fig.add_trace(go.Scatter(x=tw, y=yw, name=s.name,
                                 hovertemplate=f"{s.name} %{{y:.4g}} rad/s"), row=5, col=1)
    if math.isfinite(vehicle.w_max):
        fig.add_hline(y=vehicle.w_max, line={"color": "red", "dash": "dash"}, row=5, col=1,
                      annotation_text="w_max", annotation_position="top left")
    if vehicle.w_min > 0:
        fig.add_hline(y=vehicle.w_min, line={"color": "red", "dash": "dot"}, row=5, col=1,
                      annotation_text="w_min", annotation_position="bottom left")
    if flight.rotors:
        w = np.concatenate([s.y for s in flight.rotors])
        w_lo, w_hi, clipped = robust_limits(w, (vehicle.w_min, vehicle.w_max))
        fig.update_yaxes(range=[w_lo, w_hi], row=5, col=1)
        if clipped:
            first = flight.rotors[0]
            fig.add_annotation(x=float(first.t[int(np.argmax(first.y))]), y=w_hi,
                               showarrow=True, text=f"peak {w.max():.4g} rad/s (axis clipped)",
                               ax=90, ay=18, arrowhead=2, font={"size": 10}, row=5, col=1)
    fig.update_yaxes(title_text="rotor speed [rad/s]", row=5, col=1)
    fig.update_xaxes(title_text="t [s]", row=5, col=1)
    fig.update_layout(height=900, hovermode="closest", margin={"t": 60},
                      title={"text": f"{flight.name}: commands U1..U4 (green: what the rotors "
                                     "can deliver, w_min..w_max) and rotor speeds"})
    return fig


def _estimation_figure(go: Any, panel: EstimationPanel, name: str) -> Any:
    """Truth, estimate and its two-sigma band of each estimated state
    (:attr:`Flight.estimation`): a row per group (position, velocity, attitude).
    """
    from plotly.subplots import make_subplots

    cells = [(r, c, p) for r, (_, ps) in enumerate(panel.groups, start=1)
             for c, p in enumerate(ps, start=1)]
    fig = make_subplots(rows=len(panel.groups), cols=max(len(ps) for _, ps in panel.groups),
                        shared_xaxes=True, vertical_spacing=0.08,
                        subplot_titles=[f"{p.label} [{p.unit}]" for _, _, p in cells])
    for k, (r, c, p) in enumerate(cells):
        if p.lower is not None and p.upper is not None:
            # the band's edges at a third of the lines' resolution (a third of its size)
            tl, yl = _decimate(p.lower.t, p.lower.y, MAX_POINTS // 3)
            th, yh = _decimate(p.upper.t, p.upper.y, MAX_POINTS // 3)
            fig.add_trace(go.Scatter(x=tl, y=yl, line={"width": 0}, showlegend=False,
                                     legendgroup="band", hoverinfo="skip"), row=r, col=c)
            fig.add_trace(go.Scatter(x=th, y=yh, line={"width": 0}, fill="tonexty",
                                     fillcolor="rgba(255,127,14,0.25)", legendgroup="band",
                                     name="estimate +- 2 sigma", showlegend=k == 0,
                                     hoverinfo="skip"), row=r, col=c)
        if panel.converge_time is not None:  # the start's wide band would flatten the rest
            keep = p.truth.t >= panel.converge_time
            shown_y = [p.truth.y, p.estimate.y] + [b.y[keep] for b in (p.lower, p.upper)
                                                    if b is not None]
            y = np.concatenate(shown_y)
            y = y[np.isfinite(y)]
            if y.size:
                lo, hi = float(y.min()), float(y.max())
                pad = 0.05 * (hi - lo) or 0.05 * max(abs(hi), 1e-3)
                fig.update_yaxes(range=[lo - pad, hi + pad], row=r, col=c)
        for s, line in ((p.truth, {"color": "#000", "width": 1.5}),
                        (p.estimate, {"color": "#ff7f0e", "width": 1.5})):
            ts, ys = _decimate(s.t, s.y)
            fig.add_trace(go.Scatter(x=ts, y=ys, name=s.name, line=line, legendgroup=s.name,
                                     showlegend=k == 0,
                                     hovertemplate=f"{p.label} {s.name} %{{y:.4g}} at "
                                                   "%{x:.3f} s<extra></extra>"), row=r, col=c)
    fig.update_xaxes(title_text="t [s]", row=len(panel.groups))
    fig.update_layout(height=260 * len(panel.groups) + 80, hovermode="closest",
                      margin={"t": 80},
                      title={"text": f"{name}: the filter's estimate (the controllers read it "
                                     "through its output filter), the truth, and the filter's "
                                     "two-sigma band" + (
                                         f" (axes fit the band from {panel.converge_time:g} s"
                                         " on; zoom out for the start)"
                                         if panel.converge_time is not None else "")})
    return fig


def _estimation_section(go: Any, page: _Page, flight: Flight) -> None:
    panel = flight.estimation
    if panel is None:
        return
    page.h(3, f"{flight.name}: state estimation")
    page.p("Errors of the estimate against the true state from the convergence time on "
           "(metrics.json, estimation block); a consistent estimator has its mean NEES near "
           "its degrees of freedom and about 95 % of each state's errors inside two sigma.")
    page.raw(_table(panel.summary))
    page.raw(_table(panel.table))
    page.figure(_estimation_figure(go, panel, flight.name), f"{flight.name}-estimation")


def _simulate_report(folder: Path, page: _Page) -> None:
    go = require_plotly()
    model = simulate_model(folder)
    page.h(2, "Settings")
    page.raw(_table(model.settings))
    for note in model.notes:
        page.p(note)
    page.h(2, "Step metrics next to the thesis")
    page.p("Thesis values: chapter 6 (overshoot %, 2 % settling time), where it reports them. "
           "'-': no value (no step, or the response did not settle).")
    if model.other_gains:
        page.p(model.other_gains, "bad")
    page.raw(_table(model.metrics))
    page.h(3, "Peak commands against what the rotors can deliver")
    page.raw(_table(model.peaks))
    if model.samples > MAX_POINTS:
        page.notes.append(f"Time plots draw at most {MAX_POINTS} points per line out of up to "
                          f"{model.samples} samples: the minimum and maximum of each bucket of "
                          "samples are kept, so peaks and steps are those of the full record "
                          "(the CSV files hold every sample).")
    page.notes.append(f"The 3-D animations show at most {MAX_FRAMES} instants, evenly spaced "
                      "in time; the attitude is the recorded phi, theta, psi (Z-Y-X), the arms "
                      "are the vehicle's arm length l to scale, the spin directions those of "
                      "the mixer (quadlab.mixer.SPIN). The 3-D axes are right-handed with up "
                      "up: a NED flight is drawn as East, North, Up (y, x, -z), so nothing is "
                      "mirrored.")
    for f in model.flights:
        page.h(2, f"Experiment {f.name}")
        if f.status != "completed":
            page.p(f"Status: {f.status} ({f.message}).", "bad")
        if f.gaps:
            page.p(f.gaps, "bad")
        page.figure(_time_figure(go, f), f"{f.name}-outputs")
        _estimation_section(go, page, f)
        page.figure(_input_figure(go, f), f"{f.name}-inputs")
        page.figure(flight_animation(f.t, f.states, f.vehicle, f.frame,
                                     title=f"{f.name}: flight in 3-D ({f.frame}, "
                                           f"arm length {f.vehicle.l:g} m)"),
                    f"{f.name}-flight3d")


# ---------------------------------------------------------------------------- studies
def _histogram(go: Any, hist: Histogram) -> Any:
    """Bars of the binned finite values and one bar of the members without a value."""
    v, not_settled_label = hist.values, hist.missing_label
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
    fig.update_layout(title={"text": f"{hist.title}: {v.size} completed members"
                             + (f", {missing} {not_settled_label}" if missing else ""),
                             "font": {"size": 12}},
                      xaxis_title=hist.label, yaxis_title="members", height=330, bargap=0.02,
                      showlegend=False, margin={"t": 50, "b": 40})
    return fig


def _study_report(folder: Path, page: _Page, kind: str) -> None:
    go = require_plotly()
    model = study_model(folder, kind)
    page.h(2, "Settings")
    page.raw(_table(model.settings))
    page.p("Status of the members: " + ", ".join(f"{k} {v}"
                                                 for k, v in model.status_counts.items()))
    page.h(2, "Percentiles over the completed members")
    page.raw(_table(model.percentiles))
    page.p("A percentile that falls among the members that never settled is shown as '-' "
           "(beyond the horizon).")
    if model.estimation is not None:
        page.h(3, "State estimation over the completed members")
        page.p("Per member: the mean NEES (9 degrees of freedom) and the RMS errors of the "
               "estimate from the convergence time on; their percentiles over the members.")
        page.raw(_table(model.estimation))
    if model.worst is not None:
        page.h(3, f"Worst members by {model.worst_by}")
        page.raw(_table(model.worst))
    if model.failures is not None:
        page.h(3, "Failed members (the first)")
        page.raw(_table(model.failures))
    if model.binned < model.completed:
        page.notes.append(f"The histograms bin the first {model.binned} of {model.completed} "
                          "completed members (the percentiles above are over all of them).")
    page.notes.append("Histograms: the members without a value (a response that never settles "
                      "within its 2 % band, or has no final value) are counted in their own red "
                      "bar, not left out; members that did not complete are not in them (see "
                      "the status counts).")
    page.h(2, "Histograms of the metrics")
    for hist in model.histograms:
        page.figure(_histogram(go, hist), f"hist-{hist.key}")
    page.h(2, "Envelope of the responses")
    if model.envelope is not None:
        if model.envelope.gaps:
            page.p(model.envelope.gaps, "bad")
        page.figure(_envelope_figure(go, model.envelope), "envelope")
    else:
        page.p("No envelope.csv in the folder: the run that wrote it drew no envelope "
               "(--no-figures without --report, or no completed member).", "bad")
    if model.maps is not None:
        _sweep_maps(go, page, model)


def _envelope_figure(go: Any, env: Envelope) -> Any:
    t, q = env.t, env.columns
    fig = go.Figure()
    for lo, hi, label, alpha in (("min", "max", "min-max", 0.15), ("p5", "p95", "5-95 %", 0.35)):
        tl, yl = _decimate(t, q[lo])
        th, yh = _decimate(t, q[hi])
        fig.add_trace(go.Scatter(x=tl, y=yl, line={"width": 0}, showlegend=False,
                                 hoverinfo="skip"))
        fig.add_trace(go.Scatter(x=th, y=yh, line={"width": 0}, fill="tonexty", name=label,
                                 fillcolor=f"rgba(31,119,180,{alpha})",
                                 hovertemplate=f"{label} upper %{{y:.4g}}<extra></extra>"))
    tm, ym = _decimate(t, q["median"])
    tr, yr = _decimate(t, q["reference"])
    fig.add_trace(go.Scatter(x=tm, y=ym, name="median", line={"color": "#1f77b4"}))
    fig.add_trace(go.Scatter(x=tr, y=yr, name="reference",
                             line={"color": "#000", "dash": "dash", "width": 1}))
    fig.update_layout(title={"text": f"{env.loop} response of {env.members} members (the "
                             "first completed ones), re-run at the control rate"},
                      xaxis_title="t [s]", yaxis_title=f"{env.loop} [{env.unit}]", height=420,
                      hovermode="x")
    return fig


def _sweep_maps(go: Any, page: _Page, model: StudyModel) -> None:
    page.h(2, "Sweep maps")
    params = model.params
    if len(params) not in (1, 2):
        page.p(f"A sweep of {len(params)} parameters: maps are drawn for one or two; see "
               "members.csv.")
        return
    for mp in model.maps or ():
        loop, m = mp.loop, mp.metric
        if mp.y is None:
            fig = go.Figure(go.Scatter(x=_list(mp.x), y=_list(mp.values),
                                       mode="lines+markers"))
            fig.update_layout(xaxis_title=params[0], yaxis_title=f"{loop} {m}", height=380,
                              title={"text": f"{loop} {m} over {params[0]} (gaps: failed "
                                             "or not settled)"})
        else:
            fig = go.Figure(go.Heatmap(
                x=_list(mp.x), y=_list(mp.y), z=[_list(row) for row in mp.values],
                colorscale="Viridis", colorbar={"title": {"text": f"{loop} {m}"}},
                hovertemplate=f"{params[0]} %{{x:.4g}}<br>{params[1]} %{{y:.4g}}<br>"
                              f"{m} %{{z:.4g}}<extra></extra>"))
            fig.update_layout(xaxis_title=params[0], yaxis_title=params[1], height=480,
                              plot_bgcolor="#bbbbbb",
                              title={"text": f"{loop} {m} (grey: failed or not settled)"})
        page.figure(fig, f"map-{loop}-{m}")


# ---------------------------------------------------------------------------- compare
def _compare_report(folder: Path, page: _Page) -> None:
    model = compare_model(folder)
    page.h(2, "Controllers x cases")
    page.raw(_table(model.table))
    if model.failed:
        page.p("Red: a run that did not complete (its metrics are those of the part flown).",
               "bad")
    if model.other:
        page.p("More columns in comparison.csv: " + ", ".join(model.other))
    page.h(2, "Responses per case")
    if model.figures:
        page.notes.append("compare writes no time series, only its figures: the responses are "
                          "its PNG figures, embedded (not interactive).")
        for f in model.figures:
            page.image(f, f.stem.removeprefix("compare-"))
    else:
        page.p("No compare-*.png figures in the folder (run without --no-figures to have "
               "them).", "bad")


# ---------------------------------------------------------------------------- tune
def _tune_report(gains_file: Path, page: _Page) -> None:
    go = require_plotly()
    model = tune_model(gains_file)
    page.p(model.title)
    page.h(2, "Gains and metrics, start and tuned")
    page.raw(_table(model.table))
    if model.gains_text is not None:
        page.h(3, f"The gains file {model.gains_name}")
        page.raw(f"<pre>{html.escape(model.gains_text)}</pre>")
    page.h(2, "Step responses before and after")
    for rsp in model.responses:
        fig = go.Figure()
        # the colours of gains.png (matplotlib's first two): start blue, tuned orange
        for s, color in ((rsp.start, "#1f77b4"), (rsp.tuned, "#ff7f0e")):
            tt, yy = _decimate(s.t, s.y)
            fig.add_trace(go.Scatter(x=tt, y=yy, name=s.name, line={"color": color}))
        tr, rr = _decimate(rsp.reference.t, rsp.reference.y)
        fig.add_trace(go.Scatter(x=tr, y=rr, name="reference",
                                 line={"color": "#000", "dash": "dash", "width": 1}))
        fig.update_layout(title={"text": f"{rsp.loop}: start vs tuned"}, xaxis_title="t [s]",
                          yaxis_title=LOOP_LABEL.get(rsp.loop, rsp.loop), height=380,
                          hovermode="x", margin={"r": 30, "t": 80},
                          legend={"orientation": "h", "x": 1.0, "xanchor": "right",
                                  "y": 1.02, "yanchor": "bottom"})
        page.figure(fig, f"tune-{rsp.loop}")
    if model.figures:
        page.h(2, "The PNG figures tune wrote")
        for f in model.figures:
            page.image(f, f.name)


# ---------------------------------------------------------------------------- entry points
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
