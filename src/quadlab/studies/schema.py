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
loop gains ``gains.LOOP.kp|ki|kd`` and disturbances ``disturbances.force_x|force_y|
force_z|turbulence_std|turbulence_tau|payload_mass|payload_time|control_delay``.
Distributions: ``normal`` (``mean``/``std`` or ``rel_std`` of the nominal),
``uniform`` (``low``/``high`` or ``rel``), ``lognormal`` (median the nominal or
``median``, log-standard deviation ``rel_std``); ``bounds = [lo, hi]`` clips. The
controller keeps the nominal vehicle as its model, so a varied mass is a real
mismatch. A member whose parameters are not physical (a negative mass, an inertia
that violates the triangle inequality) is recorded as ``invalid`` with the reason;
a member that diverges is recorded as such; neither stops the study.
"""

from __future__ import annotations

import math
import os
import zlib
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from ..config.scenarios import Scenario, load_scenarios
from ..config.schema import DisturbancesModel, StrictModel
from ..config.toml import format_validation_error, read_toml
from ..controllers.cascade import LOOPS as LOOP_NAMES
from ..errors import LimitError, ScenarioError, StudyError
from ..limits import check_memory, study_bytes
from ..metrics import METRIC_NAMES

PARAMETER_HELP = (
    "vehicle fields (m, l, Ixx, Iyy, Izz, b, d, w_min, w_max, motor_tau, g), gains.LOOP.kp|ki|kd "
    "(LOOP in z, roll, pitch, yaw, x, y), disturbances.force_x|force_y|force_z (a constant "
    "force, N)|turbulence_std|"
    "turbulence_tau|payload_mass|payload_time|control_delay|drag_linear|drag_quadratic|"
    "gust_time|gust_duration, faults.rotor.N.effectiveness|time (N: the scenario's "
    "[[faults.rotor]] table, from 0)"
)
#: the fields of a rotor fault a study may vary (``faults.rotor.N.FIELD``)
FAULT_FIELDS = ("effectiveness", "time")
VEHICLE_FIELDS = ("m", "l", "Ixx", "Iyy", "Izz", "b", "d", "Jr", "w_min", "w_max", "motor_tau",
                   "g")
_DIST_FIELDS = ("force_x", "force_y", "force_z", "turbulence_std", "turbulence_tau",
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
SCHEDULER_SCHEMES = ("tcp://", "tls://", "ws://", "wss://", "inproc://", "ucx://")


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
            if self.std is not None:
                std = self.std
            else:
                assert self.rel_std is not None  # _complete: a normal has std or rel_std
                std = self.rel_std * abs(nominal)
            out = mean + std * out
        elif self.dist == "uniform":
            if self.rel is not None:
                lo, hi = nominal * (1 - self.rel), nominal * (1 + self.rel)
                lo, hi = min(lo, hi), max(lo, hi)
            else:
                assert self.low is not None and self.high is not None  # checked by _complete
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


def stream_of(name: str) -> int:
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
    if name in VEHICLE_FIELDS:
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
    if len(parts) == 4 and parts[:2] == ["faults", "rotor"] and parts[3] in FAULT_FIELDS:
        n = len(base.disturbances.rotor_faults)
        if not parts[2].isdigit() or int(parts[2]) >= n:
            raise StudyError(f"{where}: parameter '{name}': the base experiment has {n} "
                             f"[[faults.rotor]] table(s); N is 0 to {n - 1}" if n else
                             f"{where}: parameter '{name}': the base experiment has no "
                             "[[faults.rotor]] table to vary")
        return
    if len(parts) == 2 and parts[0] == "disturbances" and parts[1] in ("wind_x", "wind_y",
                                                                        "wind_z"):
        raise StudyError(f"{where}: parameter '{name}' is now called "
                         f"'disturbances.force_{parts[1][-1]}' (a constant force, N, world "
                         "frame; a wind velocity in m/s is the scenario's "
                         "[disturbances] wind_velocity); rename it")
    raise StudyError(f"{where}: unknown parameter '{name}'; parameters are {PARAMETER_HELP}")


_DESIGNS: dict[int, tuple[Scenario, Any]] = {}


def controller_of(base: Scenario) -> Any:
    """The built-in controller of a scenario, designed once on its nominal vehicle and shared
    by every member (the engine packs it once).
    """
    entry = _DESIGNS.get(id(base))
    if entry is None or entry[0] is not base:
        entry = (base, base.make_controller())
        _DESIGNS[id(base)] = entry
    return entry[1]


def load_study(path: str | Path) -> Study:
    """Read and validate a study file.

    Raises
    ------
    StudyError
        For a missing file, invalid TOML, an unknown key or parameter, or a bad value.
    """
    path = Path(path)
    data = read_toml(path, "study file", StudyError)
    try:
        model = StudyModel.model_validate(data)
    except ValidationError as exc:
        raise StudyError(format_validation_error(exc, str(path), StudyModel)) from None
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
        from .._engine.control import pack_controller
        from ..controllers import REGISTRY

        if pack_controller(controller_of(base)) is None:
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


