"""Monte Carlo robustness studies and parameter sweeps over batches of simulations.

A study file (TOML, validated) names a base scenario and what varies::

    [study]
    scenario = "thesis"          # a scenario file (relative to this file) or a built-in
    experiment = "z-step"        # which experiment of it (default: the first)
    samples = 1000               # Monte Carlo members
    seed = 1                     # same seed, same numbers

    [parameters]                 # Monte Carlo: one distribution per parameter
    m = { dist = "uniform", rel = 0.2 }                 # nominal * (1 +- 0.2)
    Ixx = { dist = "normal", rel_std = 0.1 }            # nominal * (1 + 0.1 N(0, 1))
    "gains.z.kp" = { dist = "lognormal", rel_std = 0.2 }
    motor_tau = { dist = "uniform", low = 0.0, high = 0.05, bounds = [0.0, 0.1] }

    [sweep]                      # sweeps: a grid (Cartesian product)
    m = { start = 1.0, stop = 1.6, num = 7 }
    "gains.roll.kp" = [4.0, 6.0, 8.0]

    [disturbances]               # applied to every member (the scenario's table format)
    turbulence_std = 0.3

Parameters are vehicle fields (``m``, ``Ixx``, ``b``, ``w_max``, ``motor_tau``...),
loop gains ``gains.LOOP.kp|ki|kd`` and disturbances ``disturbances.wind_x|wind_y|
wind_z|turbulence_std|turbulence_tau|payload_mass|payload_time|control_delay``.
Distributions: ``normal`` (``mean``/``std`` or ``rel_std`` of the nominal),
``uniform`` (``low``/``high`` or ``rel``), ``lognormal`` (median the nominal or
``median``, log-standard deviation ``rel_std``); ``bounds = [lo, hi]`` clips. The
controller keeps the nominal vehicle as its model, so a varied mass is a real
mismatch. A member whose parameters are not physical (a negative mass, an inertia
that violates the triangle inequality) is recorded as ``invalid`` with the reason;
a member that diverges is recorded as such; neither stops the study.
"""

from __future__ import annotations

import itertools
import math
import os
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from .batch import LOOP_NAMES, BatchMember, simulate_batch
from .errors import LimitError, SchedulerError, StudyError
from .limits import check_memory, study_bytes
from .metrics import METRIC_NAMES
from .scenario import (
    DisturbancesModel,
    Scenario,
    ScenarioError,
    StrictModel,
    _format_errors,
    _parse_toml,
    _read_text,
    load_scenarios,
)
from .sim import outcome_message, status_of
from .vehicle import VehicleError

__all__ = ["Study", "StudyError", "StudyResult", "load_study", "run_study", "PARAMETER_HELP"]

PARAMETER_HELP = (
    "vehicle fields (m, l, Ixx, Iyy, Izz, b, d, w_min, w_max, motor_tau, g), gains.LOOP.kp|ki|kd "
    "(LOOP in z, roll, pitch, yaw, x, y), disturbances.wind_x|wind_y|wind_z|turbulence_std|"
    "turbulence_tau|payload_mass|payload_time|control_delay|drag_linear|drag_quadratic|"
    "gust_time|gust_duration"
)
_VEHICLE_FIELDS = ("m", "l", "Ixx", "Iyy", "Izz", "b", "d", "Jr", "w_min", "w_max", "motor_tau",
                   "g")
_DIST_FIELDS = ("wind_x", "wind_y", "wind_z", "turbulence_std", "turbulence_tau",
                "payload_mass", "payload_time", "control_delay", "drag_linear",
                "drag_quadratic", "gust_time", "gust_duration")


#: At most this many members in a study (a Monte Carlo's samples, a sweep's grid).
MAX_MEMBERS = 10_000_000
#: Members are drawn in blocks of this many: member k's values come from the generator of
#: block k // BLOCK, seeded with (seed, parameter, block) only, so a study of N members is
#: the first N members of the same study with more (a larger study extends a smaller one).
BLOCK = 1024
#: Seconds to wait for a Dask scheduler to answer (``QUADLAB_DASK_TIMEOUT`` overrides).
DASK_CONNECT_TIMEOUT = 10.0
#: Seconds a Dask cluster may have no worker before the study gives up (same variable).
DASK_NO_WORKER_TIMEOUT = 30.0
_SCHEDULER_SCHEMES = ("tcp://", "tls://", "ws://", "wss://", "inproc://", "ucx://")


_Num = Annotated[float, Field(ge=-1e12, le=1e12)]


class Distribution(StrictModel):
    """One parameter's distribution."""

    dist: Literal["normal", "uniform", "lognormal"]
    mean: _Num | None = None
    std: float | None = Field(None, ge=0, le=1e12)
    rel_std: float | None = Field(None, ge=0, le=100)
    low: _Num | None = None
    high: _Num | None = None
    rel: float | None = Field(None, ge=0, le=100)
    median: float | None = Field(None, gt=0, le=1e12)
    bounds: tuple[_Num, _Num] | None = None

    @model_validator(mode="after")
    def _complete(self) -> Distribution:
        if self.dist == "normal" and self.std is None and self.rel_std is None:
            raise ValueError("a normal distribution needs 'std' or 'rel_std'")
        if self.dist == "uniform":
            if self.rel is None and (self.low is None or self.high is None):
                raise ValueError("a uniform distribution needs 'low' and 'high', or 'rel'")
            if self.low is not None and self.high is not None and not self.low < self.high:
                raise ValueError(f"uniform needs low < high, got {self.low} and {self.high}")
        if self.dist == "lognormal" and self.rel_std is None:
            raise ValueError("a lognormal distribution needs 'rel_std' (its log-standard "
                             "deviation)")
        if self.bounds is not None and not self.bounds[0] < self.bounds[1]:
            raise ValueError(f"bounds must be [low, high] with low < high, got {self.bounds}")
        return self

    def sample(self, nominal: float, n: int, rng: np.random.Generator | None = None, *,
               seed: int = 0, stream: int = 0) -> np.ndarray:
        """``n`` values (clipped to ``bounds``).

        With ``rng``, drawn from it in order. Without, member ``k``'s value depends only
        on ``(seed, stream, k)`` (drawn in blocks of :data:`BLOCK` from generators seeded
        with ``(seed, stream, block)``): the first ``n`` values of a longer draw.
        """
        if rng is None:
            out = _blocked(seed, stream, n, lambda g, size: self._unit(g, size))
        else:
            out = self._unit(rng, n)
        if self.dist == "normal":
            mean = nominal if self.mean is None else self.mean
            std = self.std if self.std is not None else self.rel_std * abs(nominal)
            out = mean + std * out
        elif self.dist == "uniform":
            if self.rel is not None:
                lo, hi = nominal * (1 - self.rel), nominal * (1 + self.rel)
                lo, hi = min(lo, hi), max(lo, hi)
            else:
                lo, hi = self.low, self.high
            out = lo + (hi - lo) * out
        else:
            med = nominal if self.median is None else self.median
            with np.errstate(over="ignore"):
                out = med * np.exp(self.rel_std * out)
        if self.bounds is not None:
            out = np.clip(out, *self.bounds)
        return out

    def _unit(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Standard draws: N(0, 1) for normal and lognormal, U(0, 1) for uniform."""
        return rng.uniform(0.0, 1.0, n) if self.dist == "uniform" else rng.normal(0.0, 1.0, n)


def _blocked(seed: int, stream: int, n: int,
             draw: Callable[[np.random.Generator, int], np.ndarray]) -> np.ndarray:
    """``n`` values whose k-th depends only on (seed, stream, k): block ``k // BLOCK``
    comes from a generator seeded with ``(seed, stream, block)``.
    """
    blocks = [draw(np.random.default_rng([seed, stream, b]), BLOCK)
              for b in range((n + BLOCK - 1) // BLOCK)]
    return np.concatenate(blocks)[:n] if blocks else np.zeros(0)


def _stream_of(name: str) -> int:
    """A parameter's own random stream (stable across runs and machines): adding a
    parameter to a study leaves the others' values as they were.
    """
    return zlib.crc32(name.encode("utf-8"))


def member_seeds(seed: int, n: int) -> np.ndarray:
    """The disturbance seeds of members 0..n-1 (member k's depends on (seed, k) only)."""
    return _blocked(seed, 2**32, n,
                    lambda g, size: g.integers(0, 2**62, size, dtype=np.int64))


class Grid(StrictModel):
    """A sweep axis given as ``start``, ``stop``, ``num`` (linear) or ``log = true``."""

    start: _Num
    stop: _Num
    num: int = Field(ge=1, le=MAX_MEMBERS)
    log: bool = False

    def values(self) -> np.ndarray:
        """The grid values."""
        if self.log:
            if self.start <= 0 or self.stop <= 0:
                raise ValueError("a log grid needs start and stop > 0")
            return np.geomspace(self.start, self.stop, self.num)
        return np.linspace(self.start, self.stop, self.num)


class StudySection(StrictModel):
    """``[study]``."""

    scenario: str = Field("thesis", min_length=1, max_length=4096)
    experiment: str | None = None
    samples: int = Field(1000, ge=1, le=MAX_MEMBERS)
    seed: int = Field(0, ge=0, le=2**63 - 1)
    chunk: int = Field(2000, ge=1, le=1_000_000)


class StudyModel(StrictModel):
    """The whole study file."""

    study: StudySection = StudySection()
    parameters: dict[str, Distribution] = {}
    sweep: dict[str, Grid | list[_Num]] = {}
    disturbances: DisturbancesModel | None = None


@dataclass(frozen=True)
class Study:
    """A validated study: the base scenario and what varies."""

    name: str
    base: Scenario
    samples: int
    seed: int
    parameters: dict[str, Distribution]
    sweep: dict[str, np.ndarray]
    chunk: int = 2000
    source: str = ""


def _check_parameter(name: str, where: str, base: Scenario) -> None:
    if name in _VEHICLE_FIELDS:
        return
    parts = name.split(".")
    if len(parts) == 3 and parts[0] == "gains" and parts[2] in ("kp", "ki", "kd"):
        if base.controller_type != "pid":
            raise StudyError(f"{where}: parameter '{name}': the experiment's controller is "
                             f"'{base.controller_type}', which has no PID gains")
        if parts[1] not in base.controller.loops:
            raise StudyError(f"{where}: parameter '{name}': loop '{parts[1]}' is not active in "
                             f"the base experiment (active: {', '.join(base.controller.loops)})")
        return
    if len(parts) == 2 and parts[0] == "disturbances" and parts[1] in _DIST_FIELDS:
        return
    raise StudyError(f"{where}: unknown parameter '{name}'; parameters are {PARAMETER_HELP}")


def load_study(path: str | Path) -> Study:
    """Read and validate a study file.

    Raises
    ------
    StudyError
        For a missing file, invalid TOML, an unknown key or parameter, or a bad value.
    """
    path = Path(path)
    data = _parse_toml(_read_text(path, "study file", StudyError), str(path), StudyError)
    try:
        model = StudyModel.model_validate(data)
    except ValidationError as exc:
        raise StudyError(_format_errors(exc, str(path), StudyModel)) from None
    src = model.study.scenario
    candidate = path.parent / src
    try:
        if "\x00" in src:
            raise ScenarioError(f"not a file or built-in name: {src!r}")
        scenarios = load_scenarios(candidate if candidate.exists() else src)
    except ScenarioError as exc:
        raise StudyError(f"{path}: field 'study.scenario': {exc}") from None
    if model.study.experiment is None:
        base = scenarios[0]
    else:
        named = [s for s in scenarios if s.name == model.study.experiment]
        if not named:
            raise StudyError(f"{path}: field 'study.experiment': no experiment "
                             f"'{model.study.experiment}'; experiments: "
                             f"{', '.join(s.name for s in scenarios)}")
        base = named[0]
    if base.controller_type != "pid":
        from ._engine.control import pack_controller
        from .controllers import REGISTRY

        if pack_controller(_controller_of(base)) is None:
            compiled = ", ".join(n for n, info in REGISTRY.items() if info.compiled)
            raise StudyError(f"{path}: field 'study.experiment': batch studies run the compiled "
                             f"controllers ({compiled}; se3 with output 'inputs'); experiment "
                             f"'{base.name}' uses controller '{base.controller_type}' "
                             f"{base.controller_options or ''}".rstrip())
    if model.disturbances is not None:
        try:
            base = replace(base, disturbances=model.disturbances.build())
        except ValueError as exc:
            raise StudyError(f"{path}: field 'disturbances': {exc}") from None
    for name in list(model.parameters) + list(model.sweep):
        _check_parameter(name, str(path), base)
    grid = math.prod(axis.num if isinstance(axis, Grid) else len(axis)
                     for axis in model.sweep.values())
    if grid > MAX_MEMBERS:
        raise StudyError(f"{path}: field 'sweep': the grid has {grid} points; at most "
                         f"{MAX_MEMBERS}")
    sweep = {}
    for name, axis in model.sweep.items():
        try:
            values = axis.values() if isinstance(axis, Grid) else np.asarray(axis, dtype=float)
        except ValueError as exc:
            raise StudyError(f"{path}: field 'sweep.{name}': {exc}") from None
        if values.size == 0 or not np.all(np.isfinite(values)):
            raise StudyError(f"{path}: field 'sweep.{name}': needs finite values")
        sweep[name] = values
    return Study(path.stem, base, model.study.samples, model.study.seed, dict(model.parameters),
                 sweep, model.study.chunk, str(path))


def study_size(study: Study, kind: str) -> int:
    """Number of members of a study run as ``kind`` (without drawing them)."""
    if kind == "montecarlo":
        return study.samples
    return math.prod(len(v) for v in study.sweep.values()) if study.sweep else 0


def check_study_size(study: Study, kind: str) -> None:
    """Refuse a study beyond :data:`MAX_MEMBERS` or the memory limit, before it starts.

    Raises
    ------
    LimitError
    """
    n = study_size(study, kind)
    if n > MAX_MEMBERS:
        raise LimitError(f"{study.source}: {n} members; at most {MAX_MEMBERS}")
    steps = max([len(s) for s in study.base.references.steps.values()] + [1])
    outputs = len(LOOP_NAMES) * len(METRIC_NAMES) + 20 + len(study.parameters) + len(
        study.sweep)
    est, how = study_bytes(n, study.chunk, study.base.config.duration,
                           study.base.config.control_hz, steps, outputs)
    varied = "disturbances.control_delay" in study.parameters or \
        "disturbances.control_delay" in study.sweep
    delay = study.base.config.n_ctrl if varied else study.base.disturbances.control_delay
    if delay:  # each parallel group of 16 lanes keeps a delay line of its longest delay
        est += 16 * 32 * (delay + 1) * (os.cpu_count() or 1)
        how += f", plus delay lines of up to {delay} samples"
    check_memory(est, study.source or study.name, how)


# ------------------------------------------------------------------ members
_DESIGNS: dict[int, tuple[Scenario, Any]] = {}


def _controller_of(base: Scenario) -> Any:
    """The built-in controller of a scenario, designed once on its nominal vehicle and shared
    by every member (the engine packs it once).
    """
    entry = _DESIGNS.get(id(base))
    if entry is None or entry[0] is not base:
        entry = (base, base.make_controller())
        _DESIGNS[id(base)] = entry
    return entry[1]


def _apply(base: Scenario, values: dict[str, float], seed: int) -> BatchMember:
    """The member for one set of parameter values (raises VehicleError/ValueError)."""
    vehicle_changes = {k: float(v) for k, v in values.items() if k in _VEHICLE_FIELDS}
    vehicle = base.vehicle.replace(**vehicle_changes) if vehicle_changes else base.vehicle
    gains = base.controller if base.controller_type == "pid" else _controller_of(base)
    for key, v in values.items():
        if key.startswith("gains."):
            _, loop, which = key.split(".")
            g = gains.loop(loop)
            kp, ki, kd = g.kp, g.ki, g.kd
            kp, ki, kd = (float(v) if which == "kp" else kp, float(v) if which == "ki" else ki,
                          float(v) if which == "kd" else kd)
            gains = gains.replace(**{loop: g.with_gains(kp, ki, kd)})
    dist = base.disturbances
    dchanges: dict[str, Any] = {}
    wind = [0.0, 0.0, 0.0]
    for key, v in values.items():
        if key.startswith("disturbances."):
            f = key.split(".")[1]
            if f.startswith("wind_"):
                wind["xyz".index(f[-1])] = float(v)
            elif f == "control_delay":
                if not np.isfinite(v) or abs(v - round(v)) > 1e-9 or v < 0:
                    raise ValueError(f"control_delay must be a whole number >= 0, got {v}")
                if v > base.config.n_ctrl:
                    raise ValueError(f"control_delay {v:g} is longer than the run "
                                     f"({base.config.n_ctrl} control steps)")
                dchanges[f] = int(round(v))
            else:
                dchanges[f] = float(v)
    if any(wind):
        steps = [(t, fx + wind[0], fy + wind[1], fz + wind[2]) for t, fx, fy, fz in
                 dist.force_steps]
        if not steps or steps[0][0] > 0:
            steps.insert(0, (0.0, *wind))
        dchanges["force_steps"] = tuple(steps)
    dchanges["seed"] = seed
    dist = replace(dist, **dchanges)
    if dist.payload_mass and not vehicle.m + dist.payload_mass > 0:
        raise ValueError(f"payload_mass {dist.payload_mass:g} kg leaves the plant a mass of "
                         f"{vehicle.m + dist.payload_mass:g} kg (it must stay > 0)")
    return BatchMember(vehicle, gains, base.references, base.x0, dist,
                       controller_vehicle=base.vehicle, trajectory=base.trajectory)


def _member_values(study: Study, kind: str) -> tuple[list[str], np.ndarray]:
    """Parameter names and their values per member (rows)."""
    if kind == "montecarlo":
        names = sorted(study.parameters)
        cols = []
        for name in names:
            nominal = _nominal(study.base, name)
            cols.append(study.parameters[name].sample(nominal, study.samples, seed=study.seed,
                                                      stream=_stream_of(name)))
        values = np.column_stack(cols) if cols else np.zeros((study.samples, 0))
        return names, values
    names = list(study.sweep)
    if not names:
        raise StudyError(f"{study.source}: a sweep needs a [sweep] table")
    grid = list(itertools.product(*(study.sweep[n] for n in names)))
    return names, np.array(grid, dtype=float)


def study_members(study: Study, kind: str = "montecarlo") -> list[BatchMember]:
    """The valid members of a study, in member order, with the seeds :func:`run_study`
    gives them (members whose parameters make no valid vehicle are left out).
    """
    names, values = _member_values(study, kind)
    seeds = member_seeds(study.seed, values.shape[0])
    out = []
    for i in range(values.shape[0]):
        try:
            out.append(_apply(study.base, dict(zip(names, values[i])), int(seeds[i])))
        except (VehicleError, ValueError):
            continue
    return out


def _nominal(base: Scenario, name: str) -> float:
    if name in _VEHICLE_FIELDS:
        return float(getattr(base.vehicle, name))
    parts = name.split(".")
    if parts[0] == "gains":
        return float(getattr(base.controller.loop(parts[1]), parts[2]))
    d = base.disturbances
    f = parts[1]
    if f.startswith("wind_"):
        return 0.0
    return float(getattr(d, f))


# ------------------------------------------------------------------ running
def _run_chunk(members: list[BatchMember], frame: str, config: Any) -> dict[str, Any]:
    """Simulate one chunk (also what a Dask worker runs); returns plain arrays."""
    res = simulate_batch(members, frame=frame, config=config)
    return {"status": res.status, "t_end": res.t_end, "sat": res.saturation_fraction,
            "peak": res.peak_commands, "xf": res.final_state, "metrics": res.metrics}


@dataclass
class StudyResult:
    """Per-member results of a study, with the parameters that produced them."""

    study: Study
    kind: str
    names: list[str]
    values: np.ndarray
    status: list[str]
    messages: list[str]
    t_end: np.ndarray
    saturation_fraction: np.ndarray
    peak_commands: np.ndarray
    final_state: np.ndarray
    metrics: dict[str, dict[str, np.ndarray]]
    seconds: float
    executor: str = "in-process"
    stepped_loops: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        """Number of members."""
        return len(self.status)

    def success_rate(self) -> float:
        """Fraction of members that completed."""
        return float(np.mean([s == "completed" for s in self.status])) if self.n else 0.0

    def columns(self) -> dict[str, Any]:
        """Flat columns: member, parameters, status, message, metrics of every loop."""
        cols: dict[str, Any] = {"member": np.arange(self.n)}
        for j, name in enumerate(self.names):
            cols[name] = self.values[:, j]
        cols["status"] = np.array(self.status)
        cols["message"] = np.array(self.messages)
        cols["t_end"] = self.t_end
        cols["saturation_fraction"] = self.saturation_fraction
        for j, u in enumerate(("U1", "U2", "U3", "U4")):
            cols[f"peak_{u}"] = self.peak_commands[:, j]
        for loop in LOOP_NAMES:
            for m in METRIC_NAMES:
                cols[f"{loop}.{m}"] = self.metrics[loop][m]
        return cols

    def write_table(self, folder: Path) -> list[Path]:
        """Write ``members.csv`` (and ``members.parquet`` if pandas and pyarrow are there)."""
        cols = self.columns()
        names = list(cols)
        path = folder / "members.csv"
        with path.open("w", encoding="utf-8") as fh:
            fh.write(",".join(names) + "\n")
            for i in range(self.n):
                row = []
                for nm in names:
                    v = cols[nm][i]
                    if isinstance(v, (str, np.str_)):
                        row.append('"' + str(v).replace('"', "'") + '"')
                    else:
                        row.append(f"{float(v):.10g}")
                fh.write(",".join(row) + "\n")
        out = [path]
        try:
            import pandas as pd

            pd.DataFrame(cols).to_parquet(folder / "members.parquet")
            out.append(folder / "members.parquet")
        except Exception:  # noqa: BLE001 - parquet is optional (needs pyarrow)
            pass
        return out

    def summary(self, worst: int = 5) -> dict[str, Any]:
        """Success rate, percentiles of the main metrics per stepped loop, worst cases."""
        ok = np.array([s == "completed" for s in self.status])
        out: dict[str, Any] = {"members": self.n, "completed": int(ok.sum()),
                               "success_rate": self.success_rate(), "seconds": self.seconds,
                               "executor": self.executor, "loops": {}, "worst": []}
        counts: dict[str, int] = {}
        for s in self.status:
            counts[s] = counts.get(s, 0) + 1
        out["status_counts"] = counts
        horizon = float(self.study.base.config.duration)
        out["horizon"] = horizon
        for loop in self.stepped_loops:
            d = {}
            for m in ("overshoot_pct", "settling_time_2pct", "itae"):
                d[m] = _stats(self.metrics[loop][m][ok], m.startswith("settl"))
            out["loops"][loop] = d
        key = self.stepped_loops[0] if self.stepped_loops else None
        out["worst_by"] = f"{key}.itae" if key else None
        if key:
            score = np.where(ok, self.metrics[key]["itae"], -np.inf)
            score = np.where(np.isnan(score), -np.inf, score)
            for i in np.argsort(-score, kind="stable")[:worst]:
                if not np.isfinite(score[i]):
                    break
                out["worst"].append(self._case(int(i), float(score[i])))
        out["failures"] = [self._case(i) for i in range(self.n) if not ok[i]][:worst]
        return out

    def _case(self, i: int, itae: float | None = None) -> dict[str, Any]:
        case = {"member": i, "status": self.status[i], "message": self.messages[i],
                "parameters": {n: float(self.values[i, j]) for j, n in enumerate(self.names)}}
        if itae is not None:
            case["itae"] = itae
        return case

    def envelope(self, k: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
        """Time series of the first ``k`` completed members' main stepped loop, re-run at
        the control rate: ``(t, responses (k x n), reference, loop)``.
        """
        loop = self.stepped_loops[0] if self.stepped_loops else "z"
        col = {"x": 0, "y": 2, "z": 4, "roll": 6, "pitch": 8, "yaw": 10}[loop]
        rcol = {"x": 0, "y": 1, "z": 2, "roll": 3, "pitch": 4, "yaw": 5}[loop]
        names, values = self.names, self.values
        seeds = member_seeds(self.study.seed, self.n)
        members = []
        for i in range(self.n):
            if self.status[i] != "completed":
                continue
            members.append(_apply(self.study.base, dict(zip(names, values[i])), int(seeds[i])))
            if len(members) >= k:
                break
        if not members:
            raise ValueError("no completed member to draw")
        cfg = self.study.base.config
        from .limits import max_memory

        res = simulate_batch(members, frame=self.study.base.frame, config=cfg, record="full",
                             record_every=cfg.n_sub, max_record_bytes=max_memory())
        rec = res.records
        return rec[0, :, 0], rec[:, :, 1 + col], rec[0, :, 29 + rcol], loop


def _pct(v: np.ndarray, q: float) -> float | None:
    return float(np.percentile(v, q)) if v.size else None


def _stats(v: np.ndarray, settling: bool) -> dict[str, Any]:
    """Percentiles of one metric over the completed members, none dropped silently.

    ``members`` completed members, ``undefined`` of them with no value (not settled: a
    response that does not end within its band). Settling times count an unsettled member
    as beyond the horizon: the percentiles are over every member, and one that falls among
    the unsettled is None with its name in ``beyond_horizon``. The other metrics are
    percentiles of the ``defined`` members, ``undefined`` stating how many are not.
    """
    undefined = int(np.sum(~np.isfinite(v)))
    out: dict[str, Any] = {"members": int(v.size), "defined": int(v.size - undefined),
                           "undefined": undefined}
    if settling:
        w = np.sort(np.where(np.isfinite(v), v, np.inf))
        beyond = []
        for name, q in (("p5", 5), ("median", 50), ("p95", 95)):
            val = None
            if w.size:
                rank = q / 100 * (w.size - 1)  # numpy's linear percentile, by hand
                lo, hi = int(np.floor(rank)), int(np.ceil(rank))
                if np.isfinite(w[hi]):
                    val = float(w[lo] + (rank - lo) * (w[hi] - w[lo]))
                else:
                    beyond.append(name)
            out[name] = val
        out["max"] = None if undefined or not w.size else float(w.max())
        if undefined:
            beyond.append("max")
        out["beyond_horizon"] = beyond
        out["not_settled"] = undefined
        return out
    fin = v[np.isfinite(v)]
    out.update({"p5": _pct(fin, 5), "median": _pct(fin, 50), "p95": _pct(fin, 95),
                "max": float(fin.max()) if fin.size else None})
    return out


def run_study(
    study: Study,
    kind: str = "montecarlo",
    *,
    scheduler: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    checkpoint: str | Path | None = None,
    resume: bool = False,
) -> StudyResult:
    """Run a Monte Carlo study or a sweep.

    Parameters
    ----------
    study : Study
    kind : {"montecarlo", "sweep"}
    scheduler : str, optional
        None for in-process (all cores via numba), ``"local"`` for a Dask LocalCluster
        started here, or a Dask scheduler address ``tcp://HOST:PORT`` (needs
        ``pip install quadlab[distributed]``).
    progress : callable, optional
        ``progress(done, total)`` after each chunk.
    checkpoint : path, optional
        A folder where each finished chunk is saved as it ends (``chunk-K.npz``, written
        atomically, beside ``study.json``, the study's fingerprint).
    resume : bool
        Load the chunks already in ``checkpoint`` (of the same study: same file, base
        scenario, samples, seed, chunk size and kind) instead of running them again;
        without it, an existing checkpoint is cleared first.

    Raises
    ------
    StudyError
        ``resume`` with a checkpoint of another study.
    """
    if kind not in ("montecarlo", "sweep"):
        raise ValueError(f"kind must be 'montecarlo' or 'sweep', got {kind!r}")
    t0 = time.perf_counter()
    check_study_size(study, kind)
    names, values = _member_values(study, kind)
    n = values.shape[0]
    seeds = member_seeds(study.seed, n)
    status = ["invalid"] * n
    messages = [""] * n
    members: list[BatchMember] = []
    index: list[int] = []
    for i in range(n):
        try:
            mb = _apply(study.base, dict(zip(names, values[i])), int(seeds[i]))
        except (VehicleError, ValueError) as exc:
            messages[i] = str(exc)
            continue
        members.append(mb)
        index.append(i)
    t_end = np.full(n, np.nan)
    sat = np.full(n, np.nan)
    peak = np.full((n, 4), np.nan)
    xf = np.full((n, 12), np.nan)
    metrics = {loop: {m: np.full(n, np.nan) for m in METRIC_NAMES} for loop in LOOP_NAMES}
    chunks = [list(range(s, min(s + study.chunk, len(members))))
              for s in range(0, len(members), study.chunk)]
    frame, config = study.base.frame, study.base.config
    executor = "in-process"

    def store(chunk: list[int], out: dict[str, Any]) -> None:
        for j, m in enumerate(chunk):
            i = index[m]
            code = int(out["status"][j])
            status[i] = status_of(code).value
            messages[i] = outcome_message(code, out["t_end"][j] + config.dt, out["xf"][j],
                                          config)
            t_end[i] = out["t_end"][j]
            sat[i] = out["sat"][j]
            peak[i] = out["peak"][j]
            xf[i] = out["xf"][j]
            for loop in LOOP_NAMES:
                for mname in METRIC_NAMES:
                    metrics[loop][mname][i] = out["metrics"][loop][mname][j]

    done = 0
    saved: dict[int, dict[str, Any]] = {}
    store_one = store
    if checkpoint is not None:
        ck = _Checkpoint(Path(checkpoint), _fingerprint(study, kind))
        saved = ck.open(resume)
        starts = {chunk[0]: k for k, chunk in enumerate(chunks) if chunk}

        def store_one(chunk: list[int], out: dict[str, Any]) -> None:
            k = starts[chunk[0]]
            if k not in saved:
                ck.save(k, out)
            store(chunk, out)

        for k, out in saved.items():
            if k < len(chunks):
                store(chunks[k], out)
                done += len(chunks[k])
        if saved and progress:
            progress(done, len(members))
    todo = [chunk for k, chunk in enumerate(chunks) if k not in saved]
    if scheduler is None:
        for chunk in todo:
            store_one(chunk, _run_chunk([members[m] for m in chunk], frame, config))
            done += len(chunk)
            if progress:
                progress(done, len(members))
    else:
        executor = _run_dask(scheduler, todo, members, frame, config, store_one, progress,
                             done)
    res = StudyResult(study, kind, names, values, status, messages, t_end, sat, peak, xf,
                      metrics, time.perf_counter() - t0, executor)
    res.stepped_loops = _stepped(study.base)
    return res


def _fingerprint(study: Study, kind: str) -> dict[str, Any]:
    """What makes two runs of a study the same (for ``--resume``)."""
    import hashlib

    def digest(source: str) -> str | None:
        try:
            return hashlib.sha256(Path(source).read_bytes()).hexdigest()
        except (OSError, ValueError):
            return None

    from . import __version__

    # everything the members are built from, as loaded (a vehicle or gains file the scenario
    # points to included): the files' bytes alone would miss an edited vehicle file
    b = study.base
    resolved = repr((b.vehicle, b.controller, b.config, b.references, np.asarray(b.x0).tolist(),
                     b.disturbances, b.controller_type, sorted(b.controller_options.items()),
                     b.trajectory, sorted(study.parameters.items()),
                     {k: np.asarray(v).tolist() for k, v in study.sweep.items()}))
    return {"study": study.source, "study_sha256": digest(study.source),
            "base_sha256": hashlib.sha256(resolved.encode()).hexdigest(),
            "scenario": study.base.source, "scenario_sha256": digest(study.base.source),
            "experiment": study.base.name, "kind": kind, "samples": study.samples,
            "seed": study.seed, "chunk": study.chunk, "quadlab": __version__,
            "sampling": f"blocks of {BLOCK}"}


class _Checkpoint:
    """Finished chunks of a study saved as they end, for ``--resume``."""

    def __init__(self, folder: Path, fingerprint: dict[str, Any]) -> None:
        self.folder, self.fingerprint = folder, fingerprint

    def open(self, resume: bool) -> dict[int, dict[str, Any]]:
        import json
        import shutil

        meta = self.folder / "study.json"
        if self.folder.exists() and resume:
            try:
                old = json.loads(meta.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                old = None
            if old != self.fingerprint:
                raise StudyError(f"--resume: the partial results in {self.folder} are of "
                                 "another study (its file, scenario, samples, seed, chunk "
                                 "size or quadlab changed); run without --resume to start "
                                 "again")
            return self._load()
        if self.folder.exists():
            shutil.rmtree(self.folder, ignore_errors=True)
        try:
            self.folder.mkdir(parents=True)
            meta.write_text(json.dumps(self.fingerprint, indent=2), encoding="utf-8")
        except OSError as exc:
            from .errors import OutputError

            raise OutputError(f"cannot write the study's checkpoint {self.folder}: "
                              f"{exc.strerror or exc}") from None
        return {}

    def _load(self) -> dict[int, dict[str, Any]]:
        out = {}
        for f in sorted(self.folder.glob("chunk-*.npz")):
            try:
                k = int(f.stem.split("-")[1])
                with np.load(f, allow_pickle=False) as z:
                    d: dict[str, Any] = {key: z[key] for key in
                                         ("status", "t_end", "sat", "peak", "xf")}
                    d["metrics"] = {loop: {m: z[f"m.{loop}.{m}"] for m in METRIC_NAMES}
                                    for loop in LOOP_NAMES}
            except (OSError, ValueError, KeyError, IndexError):
                continue  # a chunk cut short by the interruption: run it again
            out[k] = d
        return out

    def save(self, k: int, out: dict[str, Any]) -> None:
        arrays = {key: np.asarray(out[key]) for key in ("status", "t_end", "sat", "peak", "xf")}
        for loop in LOOP_NAMES:
            for m in METRIC_NAMES:
                arrays[f"m.{loop}.{m}"] = np.asarray(out["metrics"][loop][m])
        tmp = self.folder / f".chunk-{k}.tmp.npz"
        try:
            np.savez(tmp, **arrays)
            os.replace(tmp, self.folder / f"chunk-{k}.npz")
        except OSError as exc:
            from .errors import OutputError

            raise OutputError(f"cannot write the study's checkpoint {self.folder}: "
                              f"{exc.strerror or exc}") from None


def _stepped(base: Scenario) -> list[str]:
    chans = {"x": "x", "y": "y", "z": "z", "roll": "phi", "pitch": "theta", "yaw": "psi"}
    cols = {"x": 0, "y": 2, "z": 4, "roll": 6, "pitch": 8, "yaw": 10}
    out = []
    for loop, ch in chans.items():
        steps = base.references.steps.get(ch)
        if steps and any(v != base.x0[cols[loop]] for _, v in steps):
            if loop in ("roll", "pitch") and "x" in base.controller.loops:
                continue
            out.append(loop)
    return out


def check_scheduler(scheduler: Any) -> None:
    """Refuse a ``--scheduler`` that is neither None, ``"local"`` nor an address.

    Raises
    ------
    StudyError
    """
    if scheduler is None or not isinstance(scheduler, str):
        return  # in-process, or a cluster object
    if scheduler == "local" or (scheduler.startswith(_SCHEDULER_SCHEMES)
                                and len(scheduler) > scheduler.index("://") + 3):
        return
    raise StudyError(f"--scheduler: 'local' or the address of a Dask scheduler "
                     f"({', '.join(s + 'HOST:PORT' for s in _SCHEDULER_SCHEMES[:2])}), got "
                     f"{scheduler!r}")


def _dask_timeout(default: float) -> float:
    text = os.environ.get("QUADLAB_DASK_TIMEOUT")
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise StudyError(f"QUADLAB_DASK_TIMEOUT must be a number of seconds > 0, got {text!r}")
    return value


def _run_dask(scheduler, chunks, members, frame, config, store, progress, done=0) -> str:
    """Run the chunks on Dask; a lost worker's chunks are recomputed by Dask, a cluster
    with no worker for :data:`DASK_NO_WORKER_TIMEOUT` s, or a scheduler that does not answer
    within :data:`DASK_CONNECT_TIMEOUT` s, is a :class:`~quadlab.errors.SchedulerError`.
    """
    check_scheduler(scheduler)
    try:
        from dask.distributed import Client, LocalCluster, wait
    except ImportError:
        raise StudyError("a Dask scheduler needs the distributed extra: "
                         "pip install 'quadlab[distributed]'") from None
    connect = _dask_timeout(DASK_CONNECT_TIMEOUT)
    no_worker = _dask_timeout(DASK_NO_WORKER_TIMEOUT)
    cluster = None
    try:
        if scheduler == "local":
            cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster, timeout=connect)
            label = "dask LocalCluster (2 workers)"
        elif isinstance(scheduler, str):
            client = _connect(Client, scheduler, connect)
            label = f"dask {scheduler}"
        else:
            client = Client(scheduler, timeout=connect)  # an existing cluster object (tests)
            label = "dask cluster"
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise SchedulerError(f"--scheduler {scheduler}: no Dask scheduler answered within "
                             f"{connect:g} s ({type(exc).__name__}: {exc})") from None
    try:
        futures = {client.submit(_run_chunk, [members[m] for m in chunk], frame, config,
                                 pure=False): chunk for chunk in chunks}
        pending = set(futures)
        idle_since: float | None = None
        while pending:
            finished, pending = _wait_some(wait, pending, 1.0)
            for fut in finished:
                if fut.status == "error":
                    exc = fut.exception()
                    if type(exc).__name__ == "KilledWorker":
                        raise SchedulerError(f"{label}: a chunk of the study killed its "
                                             f"workers repeatedly ({exc})")
                    raise exc
                if fut.status == "cancelled":
                    raise SchedulerError(f"{label}: the scheduler cancelled the study's work "
                                         "(it lost its connection or restarted)")
                chunk = futures[fut]
                try:
                    out = fut.result()
                except Exception as exc:  # noqa: BLE001 - distributed's cancellations
                    if "Cancelled" in type(exc).__name__:
                        raise SchedulerError(f"{label}: the scheduler cancelled the study's "
                                             "work (it lost its connection or restarted)"
                                             ) from None
                    raise
                store(chunk, out)
                done += len(chunk)
                if progress:
                    progress(done, len(members))
            if finished:
                idle_since = None
                continue
            if client.status not in ("running", "connecting"):
                raise SchedulerError(f"{label}: lost the connection to the scheduler "
                                     f"(client {client.status})")
            try:
                workers = client.scheduler_info().get("workers", {})
            except (OSError, TimeoutError) as exc:
                raise SchedulerError(f"{label}: the scheduler stopped answering ({done} of "
                                     f"{len(members)} members done): {exc}") from None
            if workers:
                idle_since = None
            else:
                idle_since = idle_since or time.monotonic()
                if time.monotonic() - idle_since > no_worker:
                    raise SchedulerError(
                        f"{label}: the cluster has had no worker for {no_worker:g} s "
                        f"({done} of {len(members)} members done); start workers or run "
                        "without --scheduler")
    finally:
        try:
            client.close(timeout=connect)
        except Exception:  # noqa: BLE001 - closing a broken client must not hide the error
            pass
        if cluster is not None:
            try:
                cluster.close(timeout=connect)
            except Exception:  # noqa: BLE001
                pass
    return label


def _connect(Client: Any, address: str, timeout: float) -> Any:  # noqa: N803 (a class)
    """A Dask client of ``address``, or SchedulerError within about ``timeout`` s.

    The connection runs in a daemon thread with a deadline: something that accepts TCP but
    does not speak Dask's protocol (an HTTP server, a silent listener) makes ``Client``
    wait past its own timeout, or fail with a strange error (a 3 EiB allocation from a
    garbled handshake), which must not look like the user's run.
    """
    import threading

    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["client"] = Client(address, timeout=timeout)
        except BaseException as exc:  # reported below, in the caller's thread
            box["error"] = exc

    worker = threading.Thread(target=run, name="quadlab-dask-connect", daemon=True)
    worker.start()
    worker.join(timeout + 5.0)
    if worker.is_alive():
        raise SchedulerError(f"--scheduler {address}: no Dask scheduler answered within "
                             f"{timeout + 5.0:g} s (something accepts connections there but "
                             "does not answer as a Dask scheduler)")
    exc = box.get("error")
    if exc is None:
        return box["client"]
    if isinstance(exc, (OSError, TimeoutError)):
        raise exc
    raise SchedulerError(f"--scheduler {address}: not a Dask scheduler (the handshake failed: "
                         f"{type(exc).__name__}: {str(exc)[:200]})") from None


def _wait_some(wait: Any, pending: set, timeout: float) -> tuple[set, set]:
    """Futures finished within ``timeout`` s (maybe none), and those still pending."""
    import asyncio

    try:
        res = wait(pending, timeout=timeout, return_when="FIRST_COMPLETED")
    except (TimeoutError, asyncio.TimeoutError):
        return set(), pending
    except Exception as exc:  # noqa: BLE001 - distributed's cancellations, by name
        if "Cancelled" in type(exc).__name__:
            raise SchedulerError("lost the connection to the Dask scheduler: it cancelled the "
                                 f"study's work ({type(exc).__name__})") from None
        raise
    return set(res.done), set(res.not_done)


__all__ += ["Distribution", "Grid"]
