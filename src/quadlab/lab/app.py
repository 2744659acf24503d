"""The lab's Dash app: the page's layout and its callbacks (thin: the work is in compute).

:func:`create_app` builds one app for one experiment. The page holds every value (the
fields, the toggles, the id of an optimisation job it started); each callback is a function
of what the page sends, so two tabs never see each other's changes.
"""

from __future__ import annotations

import inspect
import json
from typing import Any

import dash
from dash import Input, Output, State, ctx, dcc, html, no_update

from . import compute
from .compute import FIELDS, LabSpec, field_id, slider_id

__all__ = ["create_app", "layout", "register_callbacks", "check_update_body"]

_LABELS = {"kp": "Kp", "ki": "Ki", "kd": "Kd", "N": "N", "b": "b", "c": "c"}
_METRIC_LABELS = {"rise_time": "rise s", "overshoot_pct": "OS %", "settling_time_2pct":
                  "ts 2% s", "settling_time_5pct": "ts 5% s", "dead_time": "dead s",
                  "peak_time": "peak s", "steady_state_error": "ss err", "iae": "IAE",
                  "ise": "ISE", "itae": "ITAE"}
_CELL = {"padding": "2px 6px", "textAlign": "right", "fontSize": "12px",
         "borderBottom": "1px solid #ddd"}


#: Dash 4's slider has its own number box: off, the lab's boxes are the ones (Dash 2, 3: none)
_SLIDER_EXTRA: dict[str, Any] = (
    {"allow_direct_input": False}
    if "allow_direct_input" in inspect.signature(dcc.Slider.__init__).parameters else {})


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def _loop_panel(loop: str, values: dict[str, float]) -> html.Div:
    rows = []
    for f in FIELDS:
        v = values[field_id(loop, f)]
        lo, hi = compute.slider_range(f, v)
        rows.append(html.Tr([
            html.Td(_LABELS[f], style={"width": "28px", "fontSize": "13px"},
                    title=compute._FIELD_HELP[f]),
            html.Td(dcc.Input(id=field_id(loop, f), type="number", value=v, step="any",
                              debounce=False, style={"width": "80px", "fontSize": "12px",
                                     "height": "20px"})),
            html.Td(dcc.Slider(id=slider_id(loop, f), min=lo, max=hi, value=v,
                               step=(hi - lo) / 200.0, marks=None, updatemode="mouseup",
                               **_SLIDER_EXTRA),
                    style={"width": "200px"}),
        ]))
    return html.Div([html.B(f"{loop} loop"), html.Table(rows, style={"width": "100%"})],
                    style={"border": "1px solid #ccc", "borderRadius": "4px",
                           "padding": "4px 8px", "marginBottom": "6px"})


def metrics_table(spec: LabSpec, ev: compute.Evaluation) -> html.Table:
    """The step metrics of each loop (cells ``metric-{loop}-{name}``) beside the thesis's."""
    head = html.Tr([html.Th("loop", style=_CELL)]
                   + [html.Th(_METRIC_LABELS[n], style=_CELL) for n in compute.METRIC_NAMES]
                   + [html.Th("thesis OS %", style=_CELL), html.Th("thesis ts s", style=_CELL)])
    rows = [head]
    for lp in spec.loops:
        m = (ev.metrics or {}).get(lp, {})
        th = ev.thesis.get(lp)
        rows.append(html.Tr(
            [html.Td(lp, style={**_CELL, "textAlign": "left"})]
            + [html.Td(_fmt(m.get(n)), id=f"metric-{lp}-{n}", style=_CELL)
               for n in compute.METRIC_NAMES]
            + [html.Td(_fmt(th[0]) if th else "", id=f"thesis-{lp}-overshoot_pct",
                       style=_CELL),
               html.Td(_fmt(th[1]) if th else "", id=f"thesis-{lp}-settling_time",
                       style=_CELL)]))
    return html.Table(rows, style={"borderCollapse": "collapse"})


def layout(spec: LabSpec) -> html.Div:
    """The page: fields and sliders per loop, toggles, the figures and the metrics."""
    values = compute.initial_values(spec)
    first = compute.evaluate(spec, values, spec.scenario.frame, spec.scenario.config.actuators)
    radio = {"display": "inline-block", "marginRight": "18px"}
    graph: Any = {"displaylogo": False}
    tunable = list(spec.tunable)
    controls = html.Div([
        html.Span("frame ", style={"fontSize": "13px"}),
        dcc.RadioItems(id="lab-frame", options=list(compute.FRAMES_LAB),
                       value=spec.scenario.frame, inline=True, style=radio),
        html.Span("actuators ", style={"fontSize": "13px"}),
        dcc.RadioItems(id="lab-actuators",
                       options=[{"label": "ideal", "value": "ideal"},
                                {"label": "rotors (limits, motor lag)", "value": "rotors"}],
                       value=spec.scenario.config.actuators, inline=True, style=radio),
        html.Span("loop ", style={"fontSize": "13px"}),
        dcc.Dropdown(id="lab-loop", options=tunable, value=tunable[0] if tunable else None,
                     clearable=False, style={"width": "110px", "display": "inline-block",
                                             "verticalAlign": "middle"}),
        html.Button("optimise", id="lab-optimise", n_clicks=0,
                    disabled=not tunable, style={"marginLeft": "10px"},
                    title="tune the loop (quadlab.tuning.tune, quick settings)"),
        html.Progress(id="lab-progress-bar", value="0", max="1",
                      style={"marginLeft": "8px", "width": "120px"}),
        html.Span(id="lab-progress", style={"fontSize": "12px", "marginLeft": "6px"}),
        html.Button("download gains (TOML)", id="lab-download-button", n_clicks=0,
                    style={"marginLeft": "14px"}),
        dcc.Download(id="lab-download"),
    ], style={"display": "flex", "alignItems": "center", "flexWrap": "wrap", "gap": "4px"})
    notes = [html.Div(f"note: {n}", style={"fontSize": "12px", "color": "#555"})
             for n in spec.scenario.notes]
    return html.Div([
        html.H3("quadlab lab", style={"margin": "4px 0"}),
        html.Div(spec.description, style={"fontSize": "13px"}),
        *notes,
        controls,
        html.Div("; ".join(first.messages), id="lab-message",
                 style={"color": "#b00020", "fontSize": "13px", "minHeight": "18px",
                        "margin": "4px 0", "whiteSpace": "pre-wrap"}),
        html.Div([
            html.Div([_loop_panel(lp, values) for lp in spec.loops],
                     style={"flex": "0 0 330px"}),
            html.Div([
                html.Div(metrics_table(spec, first), id="lab-metrics"),
                html.Div([
                    dcc.Graph(id="lab-response", figure=first.response, config=graph,
                              style={"flex": "1 1 50%", "minWidth": "0"}),
                    dcc.Graph(id="lab-bode", figure=first.bode, config=graph,
                              style={"flex": "1 1 50%", "minWidth": "0"}),
                ], style={"display": "flex"}),
                dcc.Graph(id="lab-commands", figure=first.commands, config=graph),
            ], style={"flex": "1 1 700px", "minWidth": "0"}),
        ], style={"display": "flex", "gap": "12px"}),
        dcc.Store(id="lab-job"),
        dcc.Store(id="lab-tuned"),
        dcc.Interval(id="lab-poll", interval=300, disabled=True),
    ], style={"fontFamily": "sans-serif", "margin": "8px"})


def _values(spec: LabSpec, raw: list[Any]) -> dict[str, Any]:
    return dict(zip(compute.field_ids(spec), raw))


#: What the page's main callback redraws, and the toggles it reads after the gain fields.
UPDATE_OUTPUTS = (("lab-response", "figure"), ("lab-commands", "figure"),
                  ("lab-bode", "figure"), ("lab-metrics", "children"),
                  ("lab-message", "children"))
UPDATE_TOGGLES = ("lab-frame", "lab-actuators", "lab-loop")


def update_request(spec: LabSpec, values: dict[str, Any], frame: Any = "ENU",
                   actuators: Any = "ideal", loop: Any = "z",
                   changed: str = "lab-frame.value") -> dict[str, Any]:
    """The body the page posts to Dash's ``/_dash-update-component`` when ``changed``
    changes: every gain field's value, then the frame, actuators and Bode-loop toggles
    (what the benchmark and the tests post to time or probe the server).
    """
    ids = compute.field_ids(spec)
    return {"output": ".." + "...".join(f"{i}.{p}" for i, p in UPDATE_OUTPUTS) + "..",
            "outputs": [{"id": i, "property": p} for i, p in UPDATE_OUTPUTS],
            "inputs": [{"id": i, "property": "value", "value": values[i]} for i in ids]
            + [{"id": i, "property": "value", "value": v}
               for i, v in zip(UPDATE_TOGGLES, (frame, actuators, loop))],
            "state": [], "changedPropIds": [changed]}


def register_callbacks(app: dash.Dash, spec: LabSpec) -> None:
    """The page's callbacks (each a function of the values the page sends)."""
    ids = compute.field_ids(spec)
    gain_states = [State(i, "value") for i in ids]

    for loop in spec.loops:
        _register_sync(app, loop)

    @app.callback(
        *[Output(i, p) for i, p in UPDATE_OUTPUTS],
        [Input(i, "value") for i in ids],
        *[Input(i, "value") for i in UPDATE_TOGGLES],
        prevent_initial_call=True)
    def update(*args: Any) -> tuple[Any, ...]:
        raw, (frame, actuators, loop) = list(args[:-3]), args[-3:]
        trig = ctx.triggered_id
        # a field of another loop than the Bode plot's leaves that plot as it is
        other = isinstance(trig, str) and trig.startswith("gain-") \
            and trig.split("-")[1] != loop
        ev = compute.evaluate(spec, _values(spec, raw), frame, actuators, loop,
                              with_bode=not other)
        message = "; ".join(ev.messages)
        if ev.response is None:
            return no_update, no_update, no_update, no_update, message
        bode = no_update if ev.bode is None else ev.bode
        return ev.response, ev.commands, bode, metrics_table(spec, ev), message

    @app.callback(
        Output("lab-job", "data"), Output("lab-poll", "disabled"),
        Output("lab-progress", "children"), Output("lab-progress-bar", "value"),
        Output("lab-tuned", "data"), Output("lab-optimise", "disabled"),
        Input("lab-optimise", "n_clicks"), Input("lab-poll", "n_intervals"),
        State("lab-job", "data"), *gain_states, State("lab-frame", "value"),
        State("lab-actuators", "value"), State("lab-loop", "value"),
        prevent_initial_call=True)
    def optimise(_clicks: int, _n: int, job: str | None, *args: Any) -> tuple[Any, ...]:
        raw, (frame, actuators, loop) = list(args[:-3]), args[-3:]
        if ctx.triggered_id == "lab-optimise":
            try:
                job_id = compute.start_optimisation(spec, _values(spec, raw), frame,
                                                    actuators, loop)
            except compute.LabError as exc:
                return no_update, True, f"cannot optimise: {exc}", "0", no_update, False
            return job_id, False, f"optimising {loop}...", "0", no_update, True
        state = compute.poll_optimisation(job)
        if state["state"] == "running":
            return (no_update, False, state["text"], str(state["fraction"]), no_update,
                    True)
        tuned = ({"loop": state["loop"], "values": state["values"], "job": job}
                 if state["state"] == "done" else no_update)
        return None, True, state["text"], "1" if tuned is not no_update else "0", tuned, \
            False

    @app.callback(
        Output("lab-download", "data"), Input("lab-download-button", "n_clicks"),
        *gain_states, State("lab-frame", "value"), State("lab-actuators", "value"),
        prevent_initial_call=True)
    def download(_clicks: int, *args: Any) -> Any:
        raw, (frame, actuators) = list(args[:-2]), args[-2:]
        try:
            name, text = compute.download_file(spec, _values(spec, raw), frame, actuators)
        except compute.LabError:
            return no_update  # the page already shows the field's message
        return {"content": text, "filename": name, "type": "application/toml"}


_SYNC_JS = """
function(...args) {
    const loop = %(loop)s, flips = %(flips)s, names = %(fields)s, n = names.length;
    const dc = window.dash_clientside, nu = dc.no_update;
    const fields = args.slice(0, n), sliders = args.slice(n, 2 * n), tuned = args[2 * n];
    const trig = (dc.callback_context.triggered[0] || {prop_id: ""}).prop_id.split(".")[0];
    const out = new Array(2 * n + (flips ? 9 : 0)).fill(nu);
    const isNum = v => typeof v === "number" && isFinite(v);
    const span = v => v === 0 ? [0, 1] : [Math.min(0, 3 * v), Math.max(0, 3 * v)];
    if (trig === "lab-tuned") {
        if (!tuned || tuned.loop !== loop) { return out; }
        names.forEach((f, i) => { out[i] = out[n + i] = tuned.values[f]; });
        return out;
    }
    if (trig === "lab-frame") {
        ["kp", "ki", "kd"].forEach((f, k) => {
            const i = names.indexOf(f), v = fields[i];
            if (isNum(v)) {
                const [lo, hi] = span(-v);
                out[i] = out[n + i] = -v;
                out.splice(2 * n + 3 * k, 3, lo, hi, (hi - lo) / 200);
            }
        });
        return out;
    }
    names.forEach((f, i) => {
        if (trig === "gain-" + loop + "-" + f) {
            if (isNum(fields[i])) { out[n + i] = fields[i]; }
        } else if (trig === "slider-" + loop + "-" + f && sliders[i] !== null) {
            out[i] = sliders[i];
        }
    });
    return out;
}
"""


def _register_sync(app: dash.Dash, loop: str) -> None:
    """Each field and its slider follow each other; the z gains change sign with the
    frame (z up in ENU, down in NED); an optimisation's result fills the loop's fields.

    In the browser (a clientside callback): no request to the server for it.
    """
    flips = loop == "z"
    outputs = ([Output(field_id(loop, f), "value") for f in FIELDS]
               + [Output(slider_id(loop, f), "value") for f in FIELDS])
    if flips:
        outputs += [Output(slider_id(loop, f), p) for f in ("kp", "ki", "kd")
                    for p in ("min", "max", "step")]
    inputs = ([Input(field_id(loop, f), "value") for f in FIELDS]
              + [Input(slider_id(loop, f), "value") for f in FIELDS]
              + [Input("lab-tuned", "data")])
    if flips:
        inputs.append(Input("lab-frame", "value"))
    code = _SYNC_JS % {"loop": json.dumps(loop), "flips": json.dumps(flips),
                       "fields": json.dumps(list(FIELDS))}
    app.clientside_callback(code, *outputs, *inputs, prevent_initial_call=True)


#: The largest request body the lab answers, bytes (the page's own are a few kB).
MAX_REQUEST_BYTES = 1_000_000
_UPDATE_PATH = "/_dash-update-component"


def _pairs(items: Any, where: str) -> list[tuple[str, str]]:
    """The (id, property) pairs of a request's ``inputs``/``state``/``outputs`` list."""
    if isinstance(items, dict):
        items = [items]
    if not isinstance(items, list):
        raise ValueError(f"{where} must be a list of {{id, property}} objects")
    pairs = []
    for k, item in enumerate(items):
        if not (isinstance(item, dict) and isinstance(item.get("id"), str)
                and isinstance(item.get("property"), str)):
            raise ValueError(f"{where}[{k}] must be an object with a string id and property")
        value = item.get("value")
        if value is not None and not isinstance(value, (bool, int, float, str)) \
                or isinstance(value, str) and len(value) > 1000:
            raise ValueError(f"{where}[{k}] ({item['id']}): the value must be a number, a "
                             "short string or null")
        pairs.append((item["id"], item["property"]))
    return pairs


def check_update_body(app: dash.Dash, raw: bytes) -> str | None:
    """Why a body posted to Dash's update endpoint is malformed, or None if it is a request
    of one of the page's callbacks: a JSON object naming a registered output, with exactly
    that callback's inputs and state (scalar values), and changed properties among them.
    """
    try:
        body = json.loads(raw)
    except (ValueError, RecursionError):
        return "the body is not JSON (or nested too deep)"
    if not isinstance(body, dict):
        return f"the body must be a JSON object, got {type(body).__name__}"
    output = body.get("output")
    if not isinstance(output, str) or output not in app.callback_map:
        return f"unknown output {str(output)[:80]!r}: not a callback of this page"
    cb = app.callback_map[output]
    if "callback" not in cb:
        return f"output {output[:80]!r} is computed in the browser, not by the server"
    try:
        for key in ("inputs", "state"):
            want = [(d["id"], d["property"]) for d in cb.get(key, [])]
            got = _pairs(body.get(key, []), key)
            if got != want:
                return (f"{key} must be the callback's {len(want)} "
                        f"{'input' if key == 'inputs' else 'state'} value(s) in order, got "
                        f"{len(got)}")
        spec = output[2:-2].split("...") if output.startswith("..") else [output]
        want = [tuple(o.rsplit(".", 1)) for o in spec]
        if _pairs(body.get("outputs", []), "outputs") != want:
            return f"outputs must be the callback's {len(want)} output(s) named by output"
    except ValueError as exc:
        return str(exc)
    changed = body.get("changedPropIds", [])
    names = {f"{i}.{p}" for i, p in _pairs(body.get("inputs", []), "inputs")}
    if not (isinstance(changed, list) and all(isinstance(c, str) and c in names
                                              for c in changed)):
        return "changedPropIds must list properties of the callback's inputs"
    return None


def _guard(app: dash.Dash) -> None:
    """Malformed requests get HTTP 400 with a message (never a 500 and a traceback)."""
    import flask
    from werkzeug.exceptions import HTTPException

    server = app.server
    server.config["MAX_CONTENT_LENGTH"] = MAX_REQUEST_BYTES  # beyond: 413

    @server.before_request
    def _check() -> Any:
        if flask.request.method == "POST" and flask.request.path.endswith(_UPDATE_PATH):
            why = check_update_body(app, flask.request.get_data(cache=True))
            if why is not None:
                return flask.jsonify({"error": f"malformed request: {why}"}), 400
        return None

    @server.errorhandler(Exception)
    def _failed(exc: Exception) -> Any:
        if isinstance(exc, HTTPException):
            return exc
        server.logger.warning("quadlab lab: a request failed: %s: %s", type(exc).__name__,
                              str(exc)[:200])
        return flask.jsonify({"error": f"the request could not be answered "
                                       f"({type(exc).__name__})"}), 400


def create_app(scenario: str | None = None, experiment: str | None = None) -> dash.Dash:
    """The lab for one experiment (default: the first of the 'thesis' scenario, z-step).

    Parameters
    ----------
    scenario : str, optional
        A scenario file or a built-in scenario's name (default ``"thesis"``).
    experiment : str, optional
        The experiment of the scenario to fly (default: its first).

    Returns
    -------
    dash.Dash
        Run it with ``app.run(port=8050)`` or in a notebook with
        ``app.run(jupyter_mode="inline")`` (:func:`quadlab.lab.show`).

    Raises
    ------
    quadlab.lab.LabError, quadlab.errors.ScenarioError
        For a scenario or experiment the lab cannot show.
    """
    spec = compute.load_spec(scenario, experiment)
    app = dash.Dash(__name__, title="quadlab lab", update_title=None,
                    serve_locally=True)
    app.layout = layout(spec)
    register_callbacks(app, spec)
    _guard(app)
    app.quadlab_spec = spec  # type: ignore[attr-defined]
    return app
