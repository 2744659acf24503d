"""The data model of the reports: what a report shows, as plain data read and checked from
the files of an output folder, with no HTML and no Plotly (:mod:`.html` renders it; the lab
draws its figures from the same loop and command panels).

A report's model is frozen dataclasses of tables (:class:`Table`, cells plain values, a cell
to highlight a :class:`Flagged` string), series (:class:`Series`: a name and full-resolution
``t``, ``y`` arrays), the panels of a flight (:class:`LoopPanel`: a loop's response and its
reference; :class:`CommandPanel`: one input commanded, applied, and the band the rotors can
deliver), and the pieces of a study (:class:`Histogram`, :class:`Envelope`,
:class:`SweepMap`). One builder per kind of folder: :func:`simulate_model`,
:func:`study_model`, :func:`compare_model`, :func:`tune_model` (:func:`report_kind` says
which). What the builders read is checked: against the folder's ``manifest.json`` (sha256)
when there is one, and for the shape of each JSON field and CSV row used
(:class:`ReportError`, naming the file and the field or line).

Also here, the files the report reads that quadlab writes for it: ``envelope.csv``
(:func:`write_envelope`) and a tuning run's ``STEM-tune.json`` (:func:`write_tune_data`).
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..controllers.base import LOOP_TABLE
from ..errors import InputError
from ..frames import FRAMES, INPUT_NAMES, STATE_NAMES

__all__ = ["ReportError", "Table", "Flagged", "Series", "LoopPanel", "CommandPanel", "Flight",
           "SimulateModel", "Histogram", "Envelope", "SweepMap", "StudyModel", "CompareModel",
           "TuneResponse", "TuneModel", "LOOP_LABEL", "EstimatePanel", "EstimationPanel",
           "ESTIMATE_GROUPS", "loop_panels", "command_panels", "estimation_panel",
           "simulate_model", "study_model", "compare_model", "tune_model", "read_envelope",
           "write_envelope", "tune_data_path", "tune_report_path", "write_tune_data",
           "report_kind", "status_cell", "MAX_MEMBERS"]

#: Members whose metrics a study report bins at most before it says it sampled them.
MAX_MEMBERS = 200_000
#: "x [m]", "roll phi [rad]"...: a loop's name, its channel if another, its unit
LOOP_LABEL = {name: f"{name}{'' if lp.channel == name else ' ' + lp.channel} [{lp.unit}]"
              for name, lp in LOOP_TABLE.items()}
#: the units of U1..U4
U_UNITS = ("N", "N", "N", "N m")
_REF_NAMES = ("ref_x", "ref_y", "ref_z", "ref_phi", "ref_theta", "ref_psi")
_Array = NDArray[np.float64]


class ReportError(InputError):
    """A report that cannot be built: plotly missing, or a file the report needs is not in
    the folder (the message names it). Exit status 2.
    """


# ---------------------------------------------------------------------------- the pieces
class Flagged(str):
    """A table cell to highlight (red in the HTML): a status other than completed."""


def status_cell(text: Any) -> Any:
    """A status cell: ``completed`` plain, anything else :class:`Flagged`."""
    return text if text == "completed" else Flagged(text)


@dataclass(frozen=True)
class Table:
    """A table: its column headings and its rows of plain cells (numbers, strings, None)."""

    header: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]

    @classmethod
    def of(cls, header: list[str], rows: list[list[Any]]) -> Table:
        """From lists."""
        return cls(tuple(header), tuple(tuple(r) for r in rows))


@dataclass(frozen=True)
class Series:
    """One line: its name and its samples at full resolution (a renderer thins them)."""

    name: str
    t: _Array
    y: _Array


@dataclass(frozen=True)
class LoopPanel:
    """A loop's response and its reference: ``label`` its name with its channel ("roll
    phi"), ``unit`` its unit ("rad"); the response's name is the label.
    """

    loop: str
    label: str
    unit: str
    response: Series
    reference: Series


@dataclass(frozen=True)
class CommandPanel:
    """One input (U1..U4): as commanded, as applied (None where it is the command), and the
    band ``(lo, hi)`` the rotors can deliver (either None where it is not known).
    """

    input: str
    unit: str
    commanded: Series
    applied: Series | None
    band: tuple[Any, Any] = (None, None)


def loop_panels(t: Any, x: Any, reference: Any, loops: Any = tuple(LOOP_TABLE)
                ) -> tuple[LoopPanel, ...]:
    """The panel of each of ``loops`` (names of :data:`~quadlab.controllers.base.LOOP_TABLE`)
    of a flight: ``t`` (n,), the states ``x`` (n, 12, thesis order) and the references
    ``reference`` (n, 6: x, y, z, phi, theta, psi), as a :class:`~quadlab.SimResult` holds them.
    """
    t = np.asarray(t, dtype=float)
    x, reference = np.asarray(x, dtype=float), np.asarray(reference, dtype=float)
    out = []
    for lp in loops:
        row = LOOP_TABLE[lp]
        label = LOOP_LABEL[lp].split(" [")[0]
        out.append(LoopPanel(lp, label, row.unit, Series(label, t, x[:, row.state]),
                             Series("reference", t, reference[:, row.reference])))
    return tuple(out)


def command_panels(t: Any, u_cmd: Any, u: Any = None,
                   bands: Any = None) -> tuple[CommandPanel, ...]:
    """The panels of U1..U4: ``u_cmd`` (n, 4) as commanded, ``u`` (n, 4) as applied (kept
    where it differs from the command), ``bands`` the ``(lo, hi)`` of each input the rotors
    can deliver (None: not known).
    """
    t, u_cmd = np.asarray(t, dtype=float), np.asarray(u_cmd, dtype=float)
    out = []
    for i, name in enumerate(INPUT_NAMES):
        cmd = u_cmd[:, i]
        applied = None
        if u is not None:
            a = np.asarray(u, dtype=float)[:, i]
            if not np.allclose(a, cmd, equal_nan=True):
                applied = Series("applied", t, a)
        lo, hi = (None, None) if bands is None else bands[i]
        out.append(CommandPanel(name, U_UNITS[i], Series("commanded", t, cmd), applied,
                                (lo, hi)))
    return tuple(out)


#: The estimated states a report draws, by group: (group, ((state, label, unit), ...)).
ESTIMATE_GROUPS = (
    ("position", (("x", "x", "m"), ("y", "y", "m"), ("z", "z", "m"))),
    ("velocity", (("xd", "x'", "m/s"), ("yd", "y'", "m/s"), ("zd", "z'", "m/s"))),
    ("attitude", (("phi", "roll phi", "rad"), ("theta", "pitch theta", "rad"),
                  ("psi", "yaw psi", "rad"))),
)


@dataclass(frozen=True)
class EstimatePanel:
    """One estimated state (a name of :data:`~quadlab.frames.STATE_NAMES`): the truth, the
    estimate, and its two-sigma band ``lower``, ``upper`` (estimate -+ 2 std; None where
    the estimator gives no covariance, a std of NaN).
    """

    state: str
    label: str
    unit: str
    truth: Series
    estimate: Series
    lower: Series | None
    upper: Series | None


@dataclass(frozen=True)
class EstimationPanel:
    """The estimate of a flight flown on an estimator: ``groups`` (name, panels) in
    :data:`ESTIMATE_GROUPS` order, ``table`` the metrics.json ``estimation`` block (RMS
    error per state after convergence, two-sigma coverage), ``summary`` its scalars (mean
    NEES, its band, the convergence time) as (name, value) pairs, ``converge_time`` the
    time from which the errors count (None: not known).
    """

    groups: tuple[tuple[str, tuple[EstimatePanel, ...]], ...]
    table: Table
    summary: Table
    converge_time: float | None = None


def estimation_panel(t: Any, x: Any, estimate: Any, std: Any,
                     metrics: dict[str, Any] | None = None) -> EstimationPanel:
    """The estimation panel of a flight: ``t`` (n,), the true states ``x``, the estimate
    and its one-sigma ``std`` (each (n, 12), thesis order), ``metrics`` the estimation block
    of metrics.json (:func:`quadlab.estimation.estimation_metrics`; None: no table rows).
    """
    t = np.asarray(t, dtype=float)
    x, est, std = (np.asarray(a, dtype=float) for a in (x, estimate, std))
    groups = []
    for group, states in ESTIMATE_GROUPS:
        panels = []
        for state, label, unit in states:
            i = STATE_NAMES.index(state)
            s = std[:, i]
            band = np.isfinite(s).any()
            panels.append(EstimatePanel(
                state, label, unit, Series("truth", t, x[:, i]), Series("estimate", t, est[:, i]),
                Series("-2 sigma", t, est[:, i] - 2.0 * s) if band else None,
                Series("+2 sigma", t, est[:, i] + 2.0 * s) if band else None))
        groups.append((group, tuple(panels)))
    m = metrics or {}
    rms, cover = m.get("rms", {}), m.get("coverage_2sigma", {})
    table = Table.of(["state", "unit", "RMS error after convergence", "2-sigma coverage"],
                     [[label, unit, rms.get(state), cover.get(state)]
                      for _, states in ESTIMATE_GROUPS for state, label, unit in states])
    band = m.get("nees_band") or [None, None]
    summary = Table.of(["statistic", "value"], [
        ["converged from [s]", m.get("converge_time")],
        ["samples after convergence", m.get("samples")],
        ["horizontal RMS error [m]", m.get("rms_horizontal")],
        [f"mean NEES ({m.get('nees_dof', 9)} degrees of freedom)", m.get("nees_mean")],
        ["95 % chi-square band of the NEES", f"{_num(band[0])} .. {_num(band[1])}"],
        ["NEES samples inside the band", m.get("nees_in_band")],
    ])
    ct = m.get("converge_time")
    return EstimationPanel(tuple(groups), table, summary,
                           float(ct) if isinstance(ct, (int, float)) else None)


def _num(v: Any) -> str:
    return "-" if not isinstance(v, (int, float)) or not math.isfinite(v) else f"{v:.4g}"


# ---------------------------------------------------------------------------- simulate
@dataclass(frozen=True)
class Flight:
    """One experiment of a simulate folder, as its CSV holds it: the six loops' panels (in
    :data:`~quadlab.controllers.base.LOOP_TABLE` order), U1..U4's, the rotor speeds (where
    recorded), ``gaps`` ('' or which columns hold NaN or inf values), ``stepped`` the loops
    whose step metrics the report gives, ``estimation`` the estimate's panel of a flight
    flown on an estimator (its CSV has est_* and std_* columns; None on the true state).
    """

    name: str
    status: str
    message: str | None
    frame: str
    vehicle: Any
    t: _Array
    states: _Array
    loops: tuple[LoopPanel, ...]
    commands: tuple[CommandPanel, ...]
    rotors: tuple[Series, ...]
    gaps: str
    stepped: tuple[str, ...]
    estimation: EstimationPanel | None = None


@dataclass(frozen=True)
class SimulateModel:
    """The report of a simulate folder: the settings, each experiment's notes, the step
    metrics next to the thesis's (``other_gains``: '' or why the thesis column is not a
    target), the peak commands, the flights, and the most samples of one.
    """

    settings: Table
    notes: tuple[str, ...]
    other_gains: str
    metrics: Table
    peaks: Table
    flights: tuple[Flight, ...]
    samples: int


def simulate_model(folder: Path) -> SimulateModel:
    """The model of a simulate folder (``run.json``, ``metrics.json``, each experiment's CSV).

    Raises
    ------
    ReportError
        For a file that is missing, changed since quadlab wrote it, or not as it wrote it.
    """
    from .tables import THESIS_REPORTED

    folder = Path(folder)
    run = _check_run(_json(folder, "run.json", "the settings and status of each experiment"),
                     folder / "run.json")
    metrics = _check_metrics(_json(folder, "metrics.json", "the step metrics of each "
                                   "experiment"), folder / "metrics.json")
    data = {name: _read_flight(_need(folder, f"{name}.csv",
                                     f"the time series of experiment '{name}'"))
            for name in run}
    rows = []
    for name, r in run.items():
        rows.append([name, status_cell(r.get("status")), r.get("message"), r.get("frame"),
                     r.get("vehicle"),
                     r.get("actuators"), f"{100 * float(r.get('saturation_fraction', 0)):.1f} %",
                     f"{data[name]['t'][-1]:g} s, {data[name]['t'].size} samples"])
    settings = Table.of(["experiment", "status", "message", "frame", "vehicle", "actuators",
                         "rotor commands outside limits", "recorded"], rows)
    notes = tuple(f"{name}: {note}" for name, r in run.items() for note in r.get("notes", []))
    other = [name for name, r in run.items() if r.get("gains_file")]
    other_gains = (f"{', '.join(other)}: flown with the gains of {run[other[0]]['gains_file']} "
                   "(--gains), not the thesis's: the thesis column gives the thesis's values "
                   "for its own gains, not a target for this run." if other else "")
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
            label = name if r.get("status") == "completed" else Flagged(f"{name} ({r['status']})")
            rows.append([label, loop, m.get("rise_time"), m.get("overshoot_pct"),
                         m.get("settling_time_2pct"), m.get("settling_time_5pct"),
                         m.get("steady_state_error"), m.get("itae"), thesis])
    step_metrics = Table.of(["experiment", "loop", "rise [s]", "overshoot [%]",
                             "settling 2 % [s]", "settling 5 % [s]", "steady-state error",
                             "ITAE", "thesis (OS, ts 2 %)"], rows)
    peaks = Table.of(["experiment", "input", "peak |command|", "rotor min", "rotor max"],
                     [[name, u, p["peak_abs"], p["rotor_min"], p["rotor_max"]]
                      for name, r in run.items() for u, p in r.get("peak_commands", {}).items()])
    flights = []
    for name, d in data.items():
        r = run[name]
        vehicle = _vehicle_of(r, folder, name)
        gaps = _nonfinite_note(folder / f"{name}.csv", d, ["t", *STATE_NAMES, *INPUT_NAMES,
                                                           *(f"{u}_cmd" for u in INPUT_NAMES),
                                                           *_REF_NAMES, "w1", "w2", "w3",
                                                           "w4"])
        t = d["t"]
        states = np.column_stack([d[s] for s in STATE_NAMES])
        refs = np.column_stack([d[c] for c in _REF_NAMES])
        peak = r.get("peak_commands", {})
        commands = command_panels(
            t, np.column_stack([d[f"{u}_cmd"] for u in INPUT_NAMES]),
            np.column_stack([d[u] for u in INPUT_NAMES]),
            [(peak.get(u, {}).get("rotor_min"), peak.get(u, {}).get("rotor_max"))
             for u in INPUT_NAMES])
        rotors = tuple(Series(c, t, d[c]) for c in ("w1", "w2", "w3", "w4") if c in d)
        flights.append(Flight(name, str(r.get("status")), r.get("message"),
                              r.get("frame", "ENU"), vehicle, t, states,
                              loop_panels(t, states, refs), commands, rotors, gaps,
                              tuple(_stepped(r)),
                              _flight_estimation(folder, name, d, states,
                                                 metrics.get(name, {}).get("estimation"))))
    return SimulateModel(settings, notes, other_gains, step_metrics, peaks, tuple(flights),
                         max(d["t"].size for d in data.values()))  # run.json holds one


def _flight_estimation(folder: Path, name: str, d: dict[str, np.ndarray], states: _Array,
                       block: Any) -> EstimationPanel | None:
    """The estimation panel of a flight whose CSV has est_* and std_* columns (all of them,
    or a :class:`ReportError`), else None.
    """
    est = [f"est_{s}" for s in STATE_NAMES]
    std = [f"std_{s}" for s in STATE_NAMES]
    have = [c for c in est + std if c in d]
    if not have:
        return None
    missing = [c for c in est + std if c not in d]
    if missing:
        raise ReportError(f"{folder / (name + '.csv')}: estimate columns without "
                          f"{', '.join(missing)} (a hand-edited file?)")
    return estimation_panel(d["t"], states, np.column_stack([d[c] for c in est]),
                            np.column_stack([d[c] for c in std]), block)


# ---------------------------------------------------------------------------- studies
@dataclass(frozen=True)
class Histogram:
    """One metric of one loop over the completed members (NaN: no value)."""

    key: str
    title: str
    label: str
    missing_label: str
    values: _Array


@dataclass(frozen=True)
class Envelope:
    """``envelope.csv``: a loop's response over the members at each time: ``columns`` the
    reference, min, p5, median, p95 and max; ``gaps`` '' or which hold NaN or inf values.
    """

    loop: str
    unit: str
    members: str
    t: _Array
    columns: dict[str, _Array]
    gaps: str


@dataclass(frozen=True)
class SweepMap:
    """A metric of a loop over one swept parameter (``y`` None, ``values`` per member) or
    two (``values`` the grid over the unique ``y`` by ``x``); NaN: failed or not settled.
    """

    loop: str
    metric: str
    params: tuple[str, ...]
    x: _Array
    y: _Array | None
    values: _Array


@dataclass(frozen=True)
class StudyModel:
    """The report of a Monte Carlo or sweep folder. ``binned``: how many completed members
    the histograms bin (fewer than ``completed`` beyond :data:`MAX_MEMBERS`); ``maps`` None
    for a Monte Carlo study, empty for a sweep of other than one or two parameters;
    ``estimation`` the estimate's statistics over the members (None without an estimator).
    """

    kind: str
    params: tuple[str, ...]
    settings: Table
    status_counts: dict[str, Any]
    percentiles: Table
    worst_by: Any
    worst: Table | None
    failures: Table | None
    completed: int
    binned: int
    loops: tuple[str, ...]
    histograms: tuple[Histogram, ...]
    envelope: Envelope | None
    maps: tuple[SweepMap, ...] | None
    estimation: Table | None = None


#: the metrics a study report bins: (column, label, what a member without a value is)
_HISTOGRAMS = (("overshoot_pct", "overshoot [%]", "no value"),
               ("settling_time_2pct", "settling time 2 % [s]", "not settled"),
               ("itae", "ITAE [s^2 x unit of the loop]", "no value"))


def study_model(folder: Path, kind: str) -> StudyModel:
    """The model of a montecarlo or sweep folder (``summary.json``, ``members.csv``,
    ``envelope.csv``).

    Raises
    ------
    ReportError
        For a file that is missing, changed since quadlab wrote it, or not as it wrote it.
    """
    folder = Path(folder)
    summary = _check_summary(_json(folder, "summary.json", "the study's summary"),
                             folder / "summary.json")
    params, cols = _members(folder)
    status = cols["status"]
    ok = np.array([s == "completed" for s in status])
    settings = Table.of(["kind", "members", "completed", "parameters", "horizon", "executor",
                         "seconds"],
                        [[kind, len(status), int(ok.sum()), ", ".join(params),
                          f"{summary.get('horizon')} s", summary.get("executor"),
                          summary.get("seconds")]])
    rows = []
    for loop, d in summary.get("loops", {}).items():
        for m, q in d.items():
            extra = (f"{q.get('not_settled')} not settled" if q.get("not_settled")
                     else (f"{q.get('undefined')} undefined" if q.get("undefined") else ""))
            rows.append([loop, m, q.get("p5"), q.get("median"), q.get("p95"), q.get("max"),
                         extra])
    percentiles = Table.of(["loop", "metric", "p5", "median", "p95", "max",
                            "members without a value"], rows)
    worst = failures = None
    if summary.get("worst"):
        worst = Table.of(["member", "ITAE", *params],
                         [[c["member"], c.get("itae"), *(c["parameters"].get(p) for p in params)]
                          for c in summary["worst"]])
    if summary.get("failures"):
        failures = Table.of(["member", "status", "message", *params],
                            [[c["member"], c["status"], c["message"],
                              *(c["parameters"].get(p) for p in params)]
                             for c in summary["failures"]])
    loops = list(summary.get("loops", {})) or ["z"]
    idx = np.flatnonzero(ok)
    completed = int(idx.size)
    idx = idx[:MAX_MEMBERS]
    histograms = []
    for loop in loops:
        for m, label, missing in _HISTOGRAMS:
            key = f"{loop}.{m}"
            if key not in cols:
                raise ReportError(f"{folder / 'members.csv'}: no column {key}")
            histograms.append(Histogram(key, f"{loop}: {label}", label, missing,
                                        np.array([_float(cols[key][i]) for i in idx])))
    env = folder / "envelope.csv"
    envelope = None
    if env.is_file():
        _verify(env)
        envelope = read_envelope(env)
    maps = None
    if kind == "sweep":
        maps = tuple(_sweep_maps(params, cols, ok, loops)) if len(params) in (1, 2) else ()
    return StudyModel(kind, tuple(params), settings, summary.get("status_counts", {}),
                      percentiles, summary.get("worst_by"), worst, failures, completed,
                      int(idx.size), tuple(loops), tuple(histograms), envelope, maps,
                      _study_estimation(summary.get("estimation"), folder / "summary.json"))


def _study_estimation(block: Any, path: Path) -> Table | None:
    """The estimation statistics of a study (summary.json ``estimation``) as a table: the
    mean NEES, the horizontal RMS and each drawn state's RMS over the members; None
    without an estimator.
    """
    if block is None:
        return None
    _check(block, (dict,), path, "estimation")
    _check(block.get("rms"), (dict,), path, "estimation.rms")
    quantiles = ("p5", "median", "p95", "max")
    rows = [("mean NEES", "-", block.get("nees_mean"), "nees_mean"),
            ("horizontal RMS error", "m", block.get("rms_horizontal"), "rms_horizontal")]
    rows += [(f"RMS error {label}", unit, block["rms"].get(state), f"rms.{state}")
             for _, states in ESTIMATE_GROUPS for state, label, unit in states]
    out = []
    for label, unit, q, where in rows:
        _check(q, (dict,), path, f"estimation.{where}")
        out.append([label, unit, *(_check(q.get(k), _OPT_NUM, path, f"estimation.{where}.{k}")
                                   for k in quantiles)])
    return Table.of(["statistic", "unit", *quantiles], out)


def _sweep_maps(params: list[str], cols: dict[str, list[str]], ok: np.ndarray,
                loops: list[str]) -> list[SweepMap]:
    vals = [np.array([_float(v) for v in cols[p]]) for p in params]
    out = []
    for loop in loops:
        for m in ("itae", "overshoot_pct"):
            v = np.array([_float(x) for x in cols[f"{loop}.{m}"]])
            v = np.where(ok, v, np.nan)
            if len(params) == 1:
                out.append(SweepMap(loop, m, tuple(params), vals[0], None, v))
                continue
            a, b = (np.unique(x) for x in vals)
            grid = np.full((b.size, a.size), np.nan)
            for i in range(v.size):
                grid[np.searchsorted(b, vals[1][i]), np.searchsorted(a, vals[0][i])] = v[i]
            out.append(SweepMap(loop, m, tuple(params), a, b, grid))
    return out


def read_envelope(path: Path) -> Envelope:
    """An ``envelope.csv`` (:func:`write_envelope`), checked line by line."""
    with path.open(encoding="utf-8") as fh:
        first, second = fh.readline().rstrip("\r\n"), fh.readline().rstrip("\r\n")
    meta = _ENVELOPE_META.match(first)
    if meta is None:
        raise ReportError(f"{path}, line 1: expected '# quadlab envelope: loop LOOP, unit "
                          f"UNIT, members N' (as quadlab writes it), got {first[:60]!r}")
    if second.lstrip("# ").strip() != _ENVELOPE_COLUMNS:
        raise ReportError(f"{path}, line 2: expected the columns '# {_ENVELOPE_COLUMNS}', "
                          f"got {second[:60]!r}")
    loop, unit, members = meta.groups()
    try:
        q = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    except ValueError:
        raise ReportError(f"{path}, {_bad_line(path, 7, 2)}") from None
    if q.shape[1] != 7 or q.shape[0] == 0:
        raise ReportError(f"{path}: {q.shape[0]} rows of {q.shape[1]} values; expected rows "
                          f"of the 7 columns {_ENVELOPE_COLUMNS}")
    cols = dict(zip(_ENVELOPE_COLUMNS.split(","), q.T))
    gaps = _nonfinite_note(path, cols, list(cols))
    return Envelope(loop, unit, members, q[:, 0], {k: v for k, v in cols.items() if k != "t"},
                    gaps)


# ---------------------------------------------------------------------------- compare
@dataclass(frozen=True)
class CompareModel:
    """The report of a compare folder: its table (``failed``: a run did not complete), the
    columns of ``comparison.csv`` it leaves out, and the PNG figures compare wrote.
    """

    table: Table
    failed: bool
    other: tuple[str, ...]
    figures: tuple[Path, ...]


def compare_model(folder: Path) -> CompareModel:
    """The model of a compare folder (``comparison.csv``, ``compare-*.png``)."""
    folder = Path(folder)
    path = _need(folder, "comparison.csv", "the table of the runs")
    header, rows = _read_table(path)
    missing = [h for h in ("case", "controller", "status") if h not in header]
    if missing:
        raise ReportError(f"{path}, line 1: no column {', '.join(missing)} (the header is "
                          "not as quadlab compare wrote it)")
    want = ["case", "controller", "status"]
    metrics = [h for h in header if h.endswith(_COMPARE_METRICS)]
    keep = want + metrics + [h for h in ("message",) if h in header]
    ix = [header.index(h) for h in keep]
    shown_as = [_COMPARE_HEADS.get(h.rsplit(".", 1)[-1], "") for h in keep]
    heads = [f"{h.rsplit('.', 1)[0]} {s}" if s and "." in h else h
             for h, s in zip(keep, shown_as)]
    st = keep.index("status")
    table = Table.of(heads, [[status_cell(row[i]) if j == st else _maybe_num(row[i])
                              for j, i in enumerate(ix)] for row in rows])
    failed = any(row[header.index("status")] != "completed" for row in rows)
    figures = sorted(folder.glob("compare-*.png"))
    for f in figures:
        _verify(f)
    return CompareModel(table, failed, tuple(h for h in header if h not in keep),
                        tuple(figures))


# ---------------------------------------------------------------------------- tune
@dataclass(frozen=True)
class TuneResponse:
    """A tuned loop's step response with the start and the tuned gains, and its reference."""

    loop: str
    start: Series
    tuned: Series
    reference: Series


@dataclass(frozen=True)
class TuneModel:
    """The report of a tuning run: its title, the gains and metrics before and after, the
    gains file (its text, None when it is gone), the step responses and the PNG figures.
    """

    title: str
    table: Table
    gains_name: str
    gains_text: str | None
    responses: tuple[TuneResponse, ...]
    figures: tuple[Path, ...]


def tune_model(gains_file: Path) -> TuneModel:
    """The model of a tuning run, from the ``STEM-tune.json`` beside its gains file."""
    gains_file = Path(gains_file)
    data_path = tune_data_path(gains_file)
    if not data_path.is_file():
        raise ReportError(f"no {data_path} (the data of the tuning run, written by 'quadlab "
                          f"tune --report'): run 'quadlab tune --out {gains_file} --report'")
    try:
        data = json.loads(data_path.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise ReportError(f"{data_path}: not valid JSON ({exc})") from None
    _check_tune(data, data_path)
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
    table = Table.of(["loop", "", "kp", "ki", "kd", "N", "b", "c", "overshoot [%]",
                      "settling 2 % [s]", "ITAE", "GM [dB]", "PM [deg]", "DM [s]", "Ms",
                      "rotors"], rows)
    text = gains_file.read_text(encoding="utf-8") if gains_file.is_file() else None

    def series(name: str, rsp: dict[str, Any], key: str) -> Series:
        return Series(name, np.asarray(rsp["t"], dtype=float), np.asarray(rsp[key], dtype=float))

    responses = tuple(
        TuneResponse(loop, series("start", d["start"]["response"], "y"),
                     series("tuned", d["tuned"]["response"], "y"),
                     series("reference", d["start"]["response"], "reference"))
        for loop, d in data["loops"].items())
    pngs = [Path(f) for f in data.get("figures", [])]
    pngs = [f if f.is_file() else gains_file.parent / f.name for f in pngs]
    return TuneModel(data.get("title", ""), table, gains_file.name, text, responses,
                     tuple(f for f in pngs if f.is_file()))


# ---------------------------------------------------------------------------- the files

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
        if r.get("frame", "ENU") not in FRAMES:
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
    """The shape and types of ``metrics.json``: experiment -> loop -> metric -> number, and
    an experiment's ``estimation`` block (numbers or strings, per-state numbers, the NEES
    band).
    """
    _check(metrics, (dict,), path, "(top level: experiments by name)")
    for name, loops in metrics.items():
        _check(loops, (dict,), path, name)
        for loop, m in loops.items():
            _check(m, (dict,), path, f"{name}.{loop}")
            if loop == "estimation":
                _check_estimation(m, path, f"{name}.estimation")
                continue
            for key, v in m.items():
                if not isinstance(v, str):
                    _check(v, _OPT_NUM, path, f"{name}.{loop}.{key}")
    return metrics


def _check_estimation(block: dict[str, Any], path: Path, where: str) -> None:
    """The estimation block of an experiment in metrics.json (docs/estimation.md)."""
    for key, v in block.items():
        if key in ("rms", "coverage_2sigma"):
            _check(v, (dict,), path, f"{where}.{key}")
            for state, x in v.items():
                _check(x, _OPT_NUM, path, f"{where}.{key}.{state}")
        elif key == "nees_band":
            _check(v, (list,), path, f"{where}.{key}")
            if len(v) != 2:
                raise ReportError(f"{path}: field '{where}.{key}' must be [low, high]")
            for i, x in enumerate(v):
                _check(x, _OPT_NUM, path, f"{where}.{key}[{i}]")
        elif not isinstance(v, str):  # the estimator's type: a string
            _check(v, _OPT_NUM, path, f"{where}.{key}")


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


def _maybe_num(text: str) -> Any:
    try:
        return float(text)
    except ValueError:
        return text


def _members(folder: Path) -> tuple[list[str], dict[str, list[str]]]:
    header, rows = _read_table(_need(folder, "members.csv", "one row per member"))
    cols = {h: [row[i] if i < len(row) else "" for row in rows] for i, h in enumerate(header)}
    if "status" not in cols or "member" not in cols:
        raise ReportError(f"{folder / 'members.csv'}: not a quadlab study table (no member or "
                          "status column)")
    params = header[header.index("member") + 1:header.index("status")]
    return params, cols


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


def write_envelope(path: Path, t: np.ndarray, ys: np.ndarray, ref: np.ndarray, loop: str
                   ) -> Path:
    """``envelope.csv``: the min, 5 %, median, 95 % and max over ``ys`` (members x samples)
    of a loop's response at each time, with the reference; a comment line says how many
    members and which loop.
    """
    unit = LOOP_LABEL.get(loop, "[-]").split("[")[-1].rstrip("]")
    q = np.column_stack([t, ref, np.nanmin(ys, axis=0), np.nanpercentile(ys, 5, axis=0),
                         np.nanmedian(ys, axis=0), np.nanpercentile(ys, 95, axis=0),
                         np.nanmax(ys, axis=0)])
    header = (f"quadlab envelope: loop {loop}, unit {unit}, members {ys.shape[0]}\n"
              "t,reference,min,p5,median,p95,max")
    np.savetxt(path, q, delimiter=",", header=header, comments="# ", fmt="%.8g")
    return path


_ENVELOPE_META = re.compile(r"# quadlab envelope: loop (\S+), unit (\S+), members (\d+)$")
_ENVELOPE_COLUMNS = "t,reference,min,p5,median,p95,max"


#: The metric columns of comparison.csv the compare table shows, and their headings.
_COMPARE_HEADS = {"overshoot_pct": "OS [%]", "settling_2pct": "ts2% [s]",
                  "settling_time_2pct": "ts2% [s]", "itae": "ITAE",
                  "rms_position_error": "RMS error [m]"}
_COMPARE_METRICS = tuple(_COMPARE_HEADS)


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
