"""Scenario files: TOML, validated with pydantic, one or several experiments.

A scenario file holds the settings of one experiment at the top level, or
shared settings at the top level plus ``[[experiment]]`` tables that override
them (deep merge: a table in an experiment replaces only the keys it names)::

    vehicle = "benigno2015"        # a preset, {file = "my.toml"}, or an inline table
    frame = "ENU"                  # or "NED"
    duration = 10.0                # s

    [simulation]                   # physics_hz, control_hz, integrator, model, limits
                                   # (max_tilt, tilt_dwell, max_body_rate, max_distance,
                                   # crash_speed, ...)
    [ground]                       # height = 0.0: a ground (m along the world up axis)
    [actuators]                    # model = "ideal" | "rotors", motor_tau
    [controller]                   # type = "pid", loops, tilt_compensation, tilt_max,
                                   # feedforward (of [references.trajectory])
    [controller.pid]               # options for every loop: n, b, c, integrator, ...
    [controller.gains.z]           # per-loop kp, ki, kd (and any option)
    [initial]                      # position, velocity, attitude (or quaternion), rates
    [references]                   # z = [[0.0, 1.0]]: steps [time, value] per channel
                                   # waypoints = [[t, x, y, z, psi], ...]

    [[experiment]]
    name = "z-step"
    references = { z = [[0.0, 1.0]] }

Every key is checked: an unknown key, a wrong type or a value out of range is
a :class:`ScenarioError` naming the file, the experiment, the field and what
is allowed.
"""

from __future__ import annotations

import copy
import math
import sys
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from .controllers import REGISTRY
from .controllers.cascade import LOOPS, THESIS_TABLE_5_1, Z_SIGN_NOTE, CascadeGains, thesis_gains
from .controllers.pid import ANTI_WINDUP, METHODS
from .errors import GainsError, ScenarioError
from .frames import quaternion_to_euler
from .limits import check_memory, single_run_bytes
from .linear import loop_gain
from .sim import Disturbances, ReferenceSchedule, SimConfig, SimResult, simulate_loop
from .units import UnitError, parse_quantity
from .vehicle import Vehicle, VehicleError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["Scenario", "ScenarioError", "load_scenarios", "simulate", "builtin_scenarios",
           "loop_stability_notes"]


# ------------------------------------------------------------------ schema (pydantic)
def _number_kind(annotation: Any) -> type | None:
    """``float`` or ``int`` when a field holds one number (``Annotated`` and ``| None``
    unwrapped), else None.
    """
    import types
    import typing

    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _number_kind(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        kinds = {_number_kind(a) for a in typing.get_args(annotation) if a is not type(None)}
        return kinds.pop() if len(kinds) == 1 else None
    return annotation if annotation in (float, int) else None


def reject_conversions(cls: type[BaseModel], data: Any) -> Any:
    """Refuse what pydantic would silently convert into a number: ``true``/``false`` and
    strings (``duration = true`` would run 1 s, ``kp = "20"`` would be 20), except in the
    fields that parse a unit from a string (``max_tilt = "20 deg"``).
    """
    if not isinstance(data, dict):
        return data
    with_units = {name for dec in cls.__pydantic_decorators__.field_validators.values()
                  if dec.info.mode == "before" for name in dec.info.fields}
    for name, info in cls.model_fields.items():
        key = info.alias or name
        if key not in data or _number_kind(info.annotation) is None:
            continue
        value = data[key]
        if isinstance(value, bool) or (isinstance(value, str) and name not in with_units):
            from pydantic_core import PydanticCustomError

            kind = "a whole number" if _number_kind(info.annotation) is int else "a number"
            shown = ("true" if value else "false") if isinstance(value, bool) else repr(value)
            raise PydanticCustomError(
                "not_a_number", "field '{key}' must be {kind}, got {shown} (a {what})",
                {"key": key, "kind": kind, "shown": shown,
                 "what": "boolean" if isinstance(value, bool) else "string"})
    return data


class StrictModel(BaseModel):
    """The base of quadlab's file schemas (scenarios, studies): unknown keys refused, values
    frozen, every float finite (NaN and inf anywhere are errors naming the field), and no
    silent conversion of ``true`` or a string into a number (:func:`reject_conversions`).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_conversions(cls, data: Any) -> Any:
        return reject_conversions(cls, data)


#: Physical ranges of the scenario fields (documented in docs/reliability.md).
MAX_RATE_HZ = 1e6           # physics and control rates, Hz
MAX_GAIN = 1e12             # |kp|, |ki|, |kd| and the PID options
MAX_LENGTH = 1e6            # positions, distances, radii, m
MAX_SPEED = 1e4             # velocities, m/s
MAX_ANGULAR = 1e4           # angles and rates, rad and rad/s
MAX_TIME = 1e9              # times, s (the memory limit bounds a run's duration)
MAX_FORCE = 1e6             # forces, N
MAX_DELAY = 10**7           # control delay, samples (also at most the run's control steps)
MAX_SEED = 2**63 - 1
#: An experiment name is also a file name (NAME.csv): letters, digits, '.', '_', '-'.
NAME_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9._-]{0,99}$"

Length = Annotated[float, Field(ge=-MAX_LENGTH, le=MAX_LENGTH)]
Speed = Annotated[float, Field(ge=-MAX_SPEED, le=MAX_SPEED)]
Angular = Annotated[float, Field(ge=-MAX_ANGULAR, le=MAX_ANGULAR)]
Time = Annotated[float, Field(ge=0, le=MAX_TIME)]
Force = Annotated[float, Field(ge=-MAX_FORCE, le=MAX_FORCE)]
Gain = Annotated[float, Field(ge=-MAX_GAIN, le=MAX_GAIN)]


def _check_plain(value: Any, where: str, depth: int = 0) -> None:
    """A table of options: finite numbers, strings, booleans, lists and tables, nested at
    most 8 deep (a controller gets them as keyword arguments).
    """
    if depth > 8:
        raise ValueError(f"{where}: nested more than 8 deep")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where}: must be finite, got {value}")
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > MAX_SEED:
        raise ValueError(f"{where}: {value} is beyond the range of a 64-bit integer")
    if isinstance(value, dict):
        for k, v in value.items():
            _check_plain(v, f"{where}.{k}", depth + 1)
    elif isinstance(value, list):
        if len(value) > 10_000:
            raise ValueError(f"{where}: more than 10000 entries")
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]", depth + 1)


def _finite(v: float, name: str = "value") -> float:
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


class SimulationModel(StrictModel):
    """``[simulation]``."""

    physics_hz: float = Field(1000.0, gt=0, le=MAX_RATE_HZ)
    control_hz: float = Field(100.0, gt=0, le=MAX_RATE_HZ)
    integrator: Literal["rk4", "rk2", "euler"] = "rk4"
    model: Literal["euler-lagrange", "newton-euler", "quaternion"] = "quaternion"
    max_position: float = Field(1e3, gt=0, le=1e9)
    max_speed: float = Field(1e3, gt=0, le=1e9)
    max_rate: float = Field(1e3, gt=0, le=1e9)
    rotor_gyroscopic: bool = False
    max_tilt: float = Field(math.pi / 2, gt=0, le=math.pi)
    tilt_dwell: float = Field(1.0, ge=0, le=MAX_TIME)
    max_body_rate: float = Field(50.0, gt=0, le=1e9)
    max_distance: float = Field(50.0, gt=0, le=1e9)
    crash_speed: float = Field(2.0, gt=0, le=1e9)

    @field_validator("max_tilt", mode="before")
    @classmethod
    def _angle(cls, v: Any) -> Any:
        # "90 deg" or a bare number in rad
        return parse_quantity(v, "angle", "simulation.max_tilt") if isinstance(v, str) else v


class GroundModel(StrictModel):
    """``[ground]``: a flat ground; its presence enables contact."""

    height: Length = 0.0

    @field_validator("height")
    @classmethod
    def _fin(cls, v: float) -> float:
        return _finite(v, "height")


class ActuatorsModel(StrictModel):
    """``[actuators]``."""

    model: Literal["ideal", "rotors"] = "ideal"
    motor_tau: float | None = Field(None, ge=0, le=60.0)


class PIDOptionsModel(StrictModel):
    """``[controller.pid]`` and the options inside ``[controller.gains.LOOP]``."""

    n: Annotated[float, Field(gt=0, le=MAX_GAIN)] | Literal["none"] | None = None
    b: Gain | None = None
    c: Gain | None = None
    u_min: Gain | None = None
    u_max: Gain | None = None
    anti_windup: Literal[ANTI_WINDUP] | None = None  # type: ignore[valid-type]
    kb: float | None = Field(None, ge=0, le=MAX_GAIN)
    integrator: Literal[METHODS] | None = None  # type: ignore[valid-type]
    filter_method: Literal[METHODS] | None = None  # type: ignore[valid-type]

    def options(self) -> dict[str, Any]:
        out = {k: v for k, v in self.model_dump().items() if v is not None}
        if out.get("n") == "none":
            out["n"] = None
        return out


class LoopGainsModel(PIDOptionsModel):
    """``[controller.gains.LOOP]``: gains (parallel form) plus any PID option."""

    kp: Gain | None = None
    ki: Gain | None = None
    kd: Gain | None = None

    def options(self) -> dict[str, Any]:
        return super().options()


class ControllerModel(StrictModel):
    """``[controller]``."""

    type: Literal[tuple(REGISTRY)] = "pid"  # type: ignore[valid-type]
    options: dict[str, Any] = {}
    loops: list[Literal[LOOPS]] = ["z", "roll", "pitch", "yaw"]  # type: ignore[valid-type]
    tilt_compensation: bool = False
    tilt_max: float = Field(0.35, gt=0, lt=math.pi / 2)
    feedforward: bool = True  # track [references.trajectory] with its velocity, acceleration
    pid: PIDOptionsModel = PIDOptionsModel()
    gains: dict[Literal[LOOPS], LoopGainsModel] = {}  # type: ignore[valid-type]

    @field_validator("options")
    @classmethod
    def _plain(cls, v: dict[str, Any]) -> dict[str, Any]:
        _check_plain(v, "options")
        return v


class InitialModel(StrictModel):
    """``[initial]``: the state at t = 0 (world frame of the scenario, SI, rad)."""

    position: tuple[Length, Length, Length] = (0.0, 0.0, 0.0)
    velocity: tuple[Speed, Speed, Speed] = (0.0, 0.0, 0.0)
    attitude: tuple[Angular, Angular, Angular] = (0.0, 0.0, 0.0)
    rates: tuple[Angular, Angular, Angular] = (0.0, 0.0, 0.0)
    #: the attitude as a unit quaternion [w, x, y, z] of R (instead of ``attitude``)
    quaternion: tuple[float, float, float, float] | None = None

    @field_validator("position", "velocity", "attitude", "rates")
    @classmethod
    def _fin(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        for x in v:
            _finite(x)
        return v

    @field_validator("quaternion")
    @classmethod
    def _unit(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is not None:
            for x in v:
                _finite(x)
            n = math.sqrt(sum(x * x for x in v))
            if abs(n - 1.0) > 1e-6:
                raise ValueError(f"a unit quaternion [w, x, y, z] is needed, its norm is {n:g}")
        return v


Step = tuple[Time, Length]
Waypoint = tuple[Time, Length, Length, Length, Angular]


class TrajectoryModel(StrictModel):
    """``[references.trajectory]``: a smooth reference (see :mod:`quadlab.trajectory`)."""

    type: Literal["circle", "helix", "figure-eight", "min-jerk", "min-snap"]
    radius: float = Field(1.0, gt=0, le=MAX_LENGTH)
    size: float = Field(1.0, gt=0, le=MAX_LENGTH)
    period: float = Field(10.0, gt=0, le=MAX_TIME)
    z: Length = 1.0
    center: tuple[Length, Length] = (0.0, 0.0)
    psi: Angular = 0.0
    ramp: Time = 0.0
    climb_rate: Speed = 0.1
    waypoints: list[Waypoint] = []
    # min-jerk / min-snap only: "smooth" (one polynomial, at rest only at the ends) or
    # "rest" (stop at every waypoint); "fixed" waypoint times or "optimal" interior times
    continuity: Literal["smooth", "rest"] = "smooth"
    allocation: Literal["fixed", "optimal"] = "fixed"
    # min-jerk / min-snap only: scale the times to the fastest these limits allow
    max_speed: float | None = Field(None, gt=0, le=MAX_SPEED)
    max_acceleration: float | None = Field(None, gt=0, le=1e3)

    def build(self) -> Any:
        """The :class:`~quadlab.trajectory.Trajectory` this table describes."""
        from . import trajectory as tr

        if self.type == "circle":
            return tr.Circle(self.radius, self.period, self.z, self.center, self.psi, self.ramp)
        if self.type == "helix":
            return tr.Helix(self.radius, self.period, self.z, self.center, self.psi, self.ramp,
                            self.climb_rate)
        if self.type == "figure-eight":
            return tr.FigureEight(self.size, self.period, self.z, self.psi)
        return tr.Waypoints(tuple(self.waypoints), self.type, self.continuity,
                            self.allocation, self.max_speed, self.max_acceleration)


class ReferencesModel(StrictModel):
    """``[references]``: per-channel steps ``[[time, value], ...]``, waypoints, or a
    smooth ``trajectory`` table.
    """

    x: list[Step] = []
    y: list[Step] = []
    z: list[Step] = []
    phi: list[Step] = []
    theta: list[Step] = []
    psi: list[Step] = []
    waypoints: list[Waypoint] = []
    trajectory: TrajectoryModel | None = None

    @field_validator("x", "y", "z", "phi", "theta", "psi")
    @classmethod
    def _steps(cls, v: list[Step]) -> list[Step]:
        times = [t for t, _ in v]
        for t, val in v:
            _finite(t, "time")
            _finite(val)
            if t < 0:
                raise ValueError(f"step times must be >= 0 s, got {t}")
        if times != sorted(times):
            raise ValueError(f"step times must increase, got {times}")
        return v


_GROUPS = {"position": (0, 2, 4), "velocity": (1, 3, 5), "angles": (6, 8, 10),
           "rates": (7, 9, 11)}


def _per_state(table: dict[str, float], field: str) -> tuple[float, ...]:
    """A per-state table (state names or groups) as 12 numbers in the thesis order."""
    from .frames import STATE_NAMES

    out = [0.0] * 12
    for key, value in table.items():
        if key in _GROUPS:
            for i in _GROUPS[key]:
                out[i] = float(value)
        elif key in STATE_NAMES:
            out[STATE_NAMES.index(key)] = float(value)
        else:
            raise ValueError(
                f"{field}: unknown state {key!r}; use state names ({', '.join(STATE_NAMES)}) "
                f"or groups ({', '.join(_GROUPS)})"
            )
    return tuple(out)


class DisturbancesModel(StrictModel):
    """``[disturbances]``: gusts, turbulence, sensor noise and bias, delay, payload."""

    force_steps: list[tuple[Time, Force, Force, Force]] = []
    wind: tuple[Force, Force, Force] = (0.0, 0.0, 0.0)
    turbulence_std: float = Field(0.0, ge=0, le=MAX_FORCE)
    turbulence_tau: float = Field(1.0, gt=0, le=MAX_TIME)
    sensor_noise: dict[str, Annotated[float, Field(ge=0, le=MAX_LENGTH)]] = {}
    sensor_bias: dict[str, Length] = {}
    control_delay: int = Field(0, ge=0, le=MAX_DELAY)
    payload_time: Time = math.inf  # type: ignore[assignment]  (default: never)
    #: added to the plant's mass at payload_time, kg: > 0 picks up a payload, < 0 drops
    #: one (the mass must stay > 0: checked against the vehicle)
    payload_mass: float = Field(0.0, ge=-1e5, le=1e5)
    seed: int = Field(0, ge=0, le=MAX_SEED)
    wind_velocity: tuple[Speed, Speed, Speed] = (0.0, 0.0, 0.0)
    drag_linear: float = Field(0.0, ge=0, le=MAX_FORCE)
    drag_quadratic: float = Field(0.0, ge=0, le=MAX_FORCE)
    gust_time: Time = 0.0
    gust_duration: Time = 0.0
    gust_velocity: tuple[Speed, Speed, Speed] = (0.0, 0.0, 0.0)

    @field_validator("sensor_noise", "sensor_bias")
    @classmethod
    def _states(cls, v: dict[str, float], info: Any) -> dict[str, float]:
        _per_state(v, info.field_name)
        if info.field_name == "sensor_noise" and any(x < 0 for x in v.values()):
            raise ValueError("noise standard deviations must be >= 0")
        return v

    def build(self) -> Disturbances:
        """The :class:`~quadlab.sim.Disturbances` this table describes.

        ``wind`` is a constant force (N, world frame) from t = 0, added to every force
        step.
        """
        wx, wy, wz = self.wind
        steps = [(t, fx + wx, fy + wy, fz + wz) for t, fx, fy, fz in self.force_steps]
        if any(self.wind) and (not steps or steps[0][0] > 0):
            steps.insert(0, (0.0, wx, wy, wz))
        return Disturbances(
            force_steps=tuple(steps), turbulence_std=self.turbulence_std,
            turbulence_tau=self.turbulence_tau,
            sensor_noise_std=_per_state(self.sensor_noise, "sensor_noise"),
            sensor_bias=_per_state(self.sensor_bias, "sensor_bias"),
            control_delay=self.control_delay, payload_time=self.payload_time,
            payload_mass=self.payload_mass, seed=self.seed, wind_velocity=self.wind_velocity,
            drag_linear=self.drag_linear, drag_quadratic=self.drag_quadratic,
            gust_time=self.gust_time, gust_duration=self.gust_duration,
            gust_velocity=self.gust_velocity,
        )  # fmt: skip


class ExperimentModel(StrictModel):
    """One experiment (the top level of a file, merged with an ``[[experiment]]``)."""

    name: str = Field("experiment", pattern=NAME_PATTERN)
    description: str = Field("", max_length=10_000)
    vehicle: str | dict[str, Any] = "benigno2015"
    frame: Literal["ENU", "NED"] = "ENU"
    duration: float = Field(10.0, gt=0, le=MAX_TIME)
    simulation: SimulationModel = SimulationModel()
    actuators: ActuatorsModel = ActuatorsModel()
    controller: ControllerModel = ControllerModel()
    initial: InitialModel = InitialModel()
    references: ReferencesModel = ReferencesModel()
    disturbances: DisturbancesModel = DisturbancesModel()
    ground: GroundModel | None = None

    @field_validator("frame", mode="before")
    @classmethod
    def _upper(cls, v: Any) -> Any:
        return v.upper() if isinstance(v, str) else v


# ------------------------------------------------------------------ the Scenario object
@dataclass(frozen=True)
class Scenario:
    """One experiment, ready to simulate.

    Attributes
    ----------
    name : str
    vehicle : Vehicle
    frame : str
    config : SimConfig
    controller : CascadeGains
    references : ReferenceSchedule
    x0 : numpy.ndarray, shape (12,)
    notes : tuple of str
        Remarks worth printing (for example the corrected z signs).
    source : str
        File (or built-in name) it came from.
    """

    name: str
    vehicle: Vehicle
    frame: str
    config: SimConfig
    controller: CascadeGains
    references: ReferenceSchedule
    x0: np.ndarray
    notes: tuple[str, ...] = ()
    source: str = ""
    description: str = ""
    disturbances: Disturbances = field(default_factory=Disturbances)
    controller_type: str = "pid"
    controller_options: dict[str, Any] = field(default_factory=dict)
    trajectory: Any = None
    extra: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def make_controller(self) -> Any:
        """The controller this scenario runs: the PID cascade's gains (compiled) or a new
        instance of the built-in controller named by ``controller_type``.
        """
        options = dict(self.controller_options)
        if REGISTRY[self.controller_type].feedforward and self.controller_type != "pid":
            options.setdefault("feedforward", self.controller.feedforward)  # [controller]
            if self.trajectory is not None:
                options.setdefault("trajectory", self.trajectory)
        return _make_controller(self.controller_type, options, self.vehicle, self.frame,
                                self.controller)


# the model-based laws fly the vehicle with their outer position loop unless told otherwise
_POSITION_DEFAULT = {name for name, info in REGISTRY.items() if info.position_default}


def _make_controller(kind: str, options: dict[str, Any], vehicle: Vehicle, frame: str,
                     pid: CascadeGains) -> Any:
    if kind == "pid":
        if options:
            raise ValueError("the pid controller takes its settings from [controller.gains] and "
                             "[controller.pid], not [controller.options]")
        return pid
    import inspect

    cls = REGISTRY[kind].cls
    params = inspect.signature(cls.__init__).parameters
    allowed = [n for n, prm in params.items() if n not in ("self", "vehicle", "frame")
               and prm.kind is not inspect.Parameter.VAR_KEYWORD]
    if kind == "lqg":
        allowed += ["Q", "R", "integral", "h"]
    if kind in _POSITION_DEFAULT:
        allowed += ["position", "position_bandwidth", "tilt_max", "trajectory", "feedforward"]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(map(repr, unknown))} for controller "
                         f"'{kind}'; options: {', '.join(sorted(set(allowed)))}")
    kwargs = dict(options)
    if kind in _POSITION_DEFAULT:
        kwargs.setdefault("position", True)
    for key, value in list(kwargs.items()):
        if isinstance(value, list):
            kwargs[key] = tuple(value) if key not in ("Q", "R") else np.asarray(value, float)
    return cls(vehicle, frame, **kwargs)


def simulate(scenario: Scenario, controller: Any = None) -> SimResult:
    """Run one scenario; returns its :class:`~quadlab.sim.SimResult`.

    ``controller`` replaces the scenario's own (any object with ``reset()`` and
    ``step(t, x, reference)``, for example an exported C controller,
    :class:`quadlab.export_c.CController`).
    """
    result = simulate_loop(
        scenario.vehicle, controller if controller is not None else scenario.make_controller(),
        scenario.references, frame=scenario.frame,
        config=scenario.config, x0=scenario.x0, name=scenario.name,
        disturbances=scenario.disturbances,
        trajectory=scenario.trajectory if controller is None else None,  # the PID's
    )  # fmt: skip
    result.notes.extend(scenario.notes)
    result.trajectory = scenario.trajectory
    return result


def loop_stability_notes(gains: CascadeGains, vehicle: Vehicle, frame: str) -> list[str]:
    """Warn about SISO loops that the hover linearisation says are unstable.

    Each attitude/altitude loop is ``k / s^2`` (``k = sigma/m``, ``l/Ixx``,
    ``l/Iyy``, ``1/Izz``); with a PID the closed loop is
    ``s^3 + k Kd s^2 + k Kp s + k Ki`` (continuous time, no filter), stable iff
    ``k Kd > 0``, ``k Kp > 0``, ``k Ki >= 0`` and ``(k Kd)(k Kp) > k Ki`` (Routh).
    """
    notes = []
    for loop in ("z", "roll", "pitch", "yaw"):
        k = loop_gain(vehicle, loop, frame)
        if loop not in gains.loops:
            continue
        g = gains.loop(loop)
        a2, a1, a0 = k * g.kd, k * g.kp, k * g.ki
        if not (a2 > 0 and a1 > 0 and a0 >= 0 and a2 * a1 > a0):
            notes.append(
                f"WARNING: the {loop} gains (kp, ki, kd) = ({g.kp:g}, {g.ki:g}, {g.kd:g}) make "
                f"the hover-linearised {loop} loop unstable in {frame} (Routh test on "
                f"s^3 + {a2:.4g} s^2 + {a1:.4g} s + {a0:.4g})"
            )
    return notes


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _allowed_keys(loc: tuple[Any, ...], root: type[BaseModel] | None = None) -> list[str] | None:
    """Field names allowed at a location of the schema, for 'unknown key' errors."""
    model: type[BaseModel] = root or ExperimentModel
    parts = list(loc[:-1])
    i = 0
    while i < len(parts):
        part = parts[i]
        if part not in model.model_fields:
            return None
        if part == "gains" and model is ControllerModel:  # loops -> LoopGainsModel
            if i + 1 >= len(parts):
                return list(LOOPS)
            model, i = LoopGainsModel, i + 2
            continue
        ann = model.model_fields[part].annotation
        if not isinstance(ann, type):  # an optional table (GroundModel | None)
            ann = next((a for a in getattr(ann, "__args__", ())
                        if isinstance(a, type) and issubclass(a, BaseModel)), ann)
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return None
        model, i = ann, i + 1
    return list(model.model_fields)


def _format_errors(exc: ValidationError, where: str,
                   root: type[BaseModel] | None = None) -> str:
    lines = []
    for err in exc.errors():
        loc = tuple(err["loc"])
        path = ".".join(str(p) for p in loc) or "(top level)"
        if err["type"] == "extra_forbidden":
            allowed = _allowed_keys(loc, root)
            msg = f"unknown key '{loc[-1]}'"
            if allowed:
                msg += f"; allowed keys here: {', '.join(allowed)}"
        elif err["type"] == "not_a_number":  # raised for the model: name the field itself
            key = err.get("ctx", {}).get("key", "")
            path = ".".join(str(p) for p in (*loc, key))
            msg = err["msg"].replace(f"field '{key}' ", "", 1)
        elif err["type"] == "string_pattern_mismatch" and loc[-1] == "name":
            msg = ("an experiment name is also a file name (NAME.csv): 1 to 100 letters, "
                   f"digits, '.', '_' or '-', not starting with '.' or '-'; got "
                   f"{err.get('input')!r:.60}")
        else:
            msg = err["msg"]
        lines.append(f"{where}: field '{path}': {msg}")
    return "\n".join(lines)


def _vehicle_from(spec: str | dict[str, Any], base_dir: Path | None, where: str) -> Vehicle:
    try:
        if isinstance(spec, str):
            return Vehicle.preset(spec)
        spec = dict(spec)
        if "file" in spec:
            if len(spec) != 1:
                raise ScenarioError(f"{where}: field 'vehicle': a {{file = ...}} table takes no "
                                    "other keys")
            if not isinstance(spec["file"], str) or not spec["file"].strip():
                raise ScenarioError(f"{where}: field 'vehicle.file': a file name (a string) is "
                                    f"needed, got {spec['file']!r}")
            path = Path(spec["file"])
            if not path.is_absolute() and base_dir is not None:
                path = base_dir / path
            return Vehicle.from_toml(path)
        if "preset" in spec:
            name = spec.pop("preset")
            if not isinstance(name, str):
                raise ScenarioError(f"{where}: field 'vehicle.preset': a preset name (a string) "
                                    f"is needed, got {name!r}")
            base = Vehicle.preset(name).to_dict()
            base.update(spec)
            return Vehicle.from_mapping(base, origin=f"{where}: vehicle", name=name)
        return Vehicle.from_mapping(spec, origin=f"{where}: vehicle", name="inline")
    except (VehicleError, UnitError) as exc:
        raise ScenarioError(f"{where}: field 'vehicle': {exc}") from None


def _build(model: ExperimentModel, where: str, base_dir: Path | None, source: str,
           vehicle: Vehicle | None = None) -> Scenario:
    vehicle = vehicle or _vehicle_from(model.vehicle, base_dir, where)
    frame = model.frame
    sim = model.simulation
    try:
        config = SimConfig(
            duration=model.duration, physics_hz=sim.physics_hz, control_hz=sim.control_hz,
            integrator=sim.integrator, model=sim.model, actuators=model.actuators.model,
            motor_tau=model.actuators.motor_tau, max_position=sim.max_position,
            max_speed=sim.max_speed, max_rate=sim.max_rate,
            rotor_gyroscopic=sim.rotor_gyroscopic, max_tilt=sim.max_tilt,
            tilt_dwell=sim.tilt_dwell, max_body_rate=sim.max_body_rate,
            max_distance=sim.max_distance, crash_speed=sim.crash_speed,
            ground_height=None if model.ground is None else model.ground.height,
        )  # fmt: skip
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    dmodel = model.disturbances
    if dmodel.control_delay > config.n_ctrl:
        raise ScenarioError(
            f"{where}: field 'disturbances.control_delay': {dmodel.control_delay} samples is "
            f"longer than the run ({config.n_ctrl} control steps); at most {config.n_ctrl}")
    if dmodel.payload_mass and not vehicle.m + dmodel.payload_mass > 0:
        raise ScenarioError(
            f"{where}: field 'disturbances.payload_mass': the plant's mass after the change "
            f"would be {vehicle.m:g} + ({dmodel.payload_mass:g}) = "
            f"{vehicle.m + dmodel.payload_mass:g} kg; it must stay > 0 (a drop is at most the "
            "vehicle's own mass)")
    estimate, how = single_run_bytes(model.duration, sim.physics_hz, sim.control_hz,
                                     model.references.trajectory is not None,
                                     dmodel.control_delay)
    check_memory(estimate, where, how)  # before the trajectory table or the record exist
    h = 1.0 / sim.control_hz
    ctrl = model.controller
    notes = []
    common = ctrl.pid.options()
    try:
        base = thesis_gains(frame, h=h, **common)
        loops = {}
        for name in LOOPS:
            g = base.loop(name)
            if name in ("x", "y"):
                g = replace(g, h=h)
            over = ctrl.gains.get(name)
            if over is not None:
                changes = over.options()
                for k in ("kp", "ki", "kd"):
                    if getattr(over, k) is not None:
                        changes[k] = getattr(over, k)
                g = replace(g, **changes)
            loops[name] = g
        gains = CascadeGains(**loops, loops=tuple(ctrl.loops),
                             tilt_compensation=ctrl.tilt_compensation, tilt_max=ctrl.tilt_max,
                             feedforward=ctrl.feedforward)
    except ValueError as exc:
        raise ScenarioError(f"{where}: field 'controller': {exc}") from None
    if "z" in gains.loops and "z" not in ctrl.gains:
        notes.append(Z_SIGN_NOTE)
    notes.extend(loop_stability_notes(gains, vehicle, frame))
    ini = model.initial
    x0 = np.zeros(12)
    x0[[0, 2, 4]] = ini.position
    x0[[1, 3, 5]] = ini.velocity
    x0[[6, 8, 10]] = ini.attitude
    x0[[7, 9, 11]] = ini.rates
    if ini.quaternion is not None:
        if "attitude" in ini.model_fields_set:
            raise ScenarioError(f"{where}: field 'initial': give 'attitude' or 'quaternion', "
                                "not both")
        x0[[6, 8, 10]] = quaternion_to_euler(ini.quaternion)
    if abs(math.cos(x0[8])) < 1e-3 and sim.model != "quaternion":
        raise ScenarioError(f"{where}: field 'initial.attitude': pitch at +-90 deg (gimbal lock "
                            "of the Euler-angle plant; [simulation] model = \"quaternion\" "
                            "has none)")
    if model.ground is not None:
        up = x0[4] if frame == "ENU" else -x0[4]
        if up < model.ground.height - 1e-9:
            raise ScenarioError(
                f"{where}: field 'initial.position': the start is below the ground (height "
                f"{up:g} m along the up axis < ground.height {model.ground.height:g} m)")
    refs = model.references
    steps: dict[str, list[tuple[float, float]]] = {
        ch: list(getattr(refs, ch)) for ch in ("x", "y", "z", "phi", "theta", "psi")
        if getattr(refs, ch)
    }
    if refs.waypoints:
        for ch in ("x", "y", "z", "psi"):
            if ch in steps:
                raise ScenarioError(
                    f"{where}: field 'references': give '{ch}' either as steps or through "
                    "waypoints, not both"
                )
        times = [w[0] for w in refs.waypoints]
        if times != sorted(times) or times[0] < 0:
            raise ScenarioError(f"{where}: field 'references.waypoints': times must be >= 0 "
                                "and increasing")
        for ch, col in (("x", 1), ("y", 2), ("z", 3), ("psi", 4)):
            steps[ch] = [(w[0], w[col]) for w in refs.waypoints]
        if "x" not in gains.loops:
            notes.append("waypoints set x and y references, but the position loops are off")
    for ch, seq in steps.items():
        if seq and seq[-1][0] > model.duration:
            notes.append(f"reference '{ch}' has a step after the end of the run "
                         f"({seq[-1][0]:g} s > {model.duration:g} s)")
    initial_ref = (x0[0], x0[2], x0[4], x0[6], x0[8], x0[10])
    references = ReferenceSchedule(initial=initial_ref, steps=steps)
    traj = None
    if refs.trajectory is not None:
        if steps:
            raise ScenarioError(f"{where}: field 'references.trajectory': give a trajectory or "
                                "steps/waypoints, not both")
        try:
            traj = refs.trajectory.build()
        except ValueError as exc:
            raise ScenarioError(f"{where}: field 'references.trajectory': {exc}") from None
        references = traj.schedule(model.duration, h)
        if "x" not in gains.loops and ctrl.type == "pid":
            notes.append("a trajectory sets x and y references, but the position loops are off")
    try:
        dist = model.disturbances.build()
    except ValueError as exc:
        raise ScenarioError(f"{where}: field 'disturbances': {exc}") from None
    kind, options = ctrl.type, dict(ctrl.options)
    if kind != "pid":
        try:  # build it once so that a bad option fails at load time, naming the field
            _make_controller(kind, options, vehicle, frame, gains)
        except (ValueError, TypeError, ImportError) as exc:
            raise ScenarioError(f"{where}: field 'controller.options': {exc}") from None
        notes = [n for n in notes if n != Z_SIGN_NOTE]
    elif options:
        raise ScenarioError(f"{where}: field 'controller.options': the pid controller takes "
                            "its settings from [controller.gains] and [controller.pid]")
    return Scenario(model.name, vehicle, frame, config, gains, references, x0, tuple(notes),
                    source, model.description, dist, kind, options, traj)


def builtin_scenarios() -> list[str]:
    """Names of the scenarios shipped with quadlab (``"thesis"``, ...)."""
    folder = resources.files("quadlab") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenarios(
    source: str | Path = "thesis", overrides: dict[str, Any] | None = None,
    *, vehicle: Vehicle | None = None,
) -> list[Scenario]:
    """Load the experiments of a scenario file or of a built-in scenario.

    Parameters
    ----------
    source : str or Path
        A path to a TOML file, or the name of a built-in scenario (see
        :func:`builtin_scenarios`; ``"thesis"`` is the thesis's experiments).
    overrides : dict, optional
        Settings merged over every experiment (for example ``{"controller":
        {"gains": {...}}}`` from a gains file).
    vehicle : Vehicle, optional
        Fly this vehicle in every experiment instead of the file's (``quadlab simulate
        --vehicle``).

    Returns
    -------
    list of Scenario

    Raises
    ------
    ScenarioError
        For a missing file, invalid TOML or any invalid field.
    """
    path = Path(source)
    base_dir: Path | None
    if path.exists() or str(source).endswith(".toml"):
        text = _read_text(path, "scenario file", ScenarioError)
        origin, base_dir = str(path), path.parent
    else:
        names = builtin_scenarios()
        if str(source) not in names:
            raise ScenarioError(
                f"no scenario file or built-in scenario named {str(source)!r}; built-in: "
                f"{', '.join(names)}"
            )
        text = (resources.files("quadlab") / "scenarios" / f"{source}.toml").read_text(
            encoding="utf-8"
        )
        origin, base_dir = f"built-in scenario '{source}'", None
    data = _parse_toml(text, origin, ScenarioError)
    experiments = data.pop("experiment", None)
    if experiments is None:
        experiments = [{}]
    if not isinstance(experiments, list) or not experiments or not all(
            isinstance(e, dict) for e in experiments):
        raise ScenarioError(f"{origin}: 'experiment' must be an array of tables [[experiment]]")
    if len(experiments) > 1000:
        raise ScenarioError(f"{origin}: {len(experiments)} experiments; at most 1000 in a file")
    out = []
    seen = set()
    for i, exp in enumerate(experiments):
        merged = _deep_merge(data, exp)
        if overrides:
            merged = _deep_merge(merged, overrides)
        label = merged.get("name", f"#{i + 1}")
        label = label if isinstance(label, str) and len(label) <= 100 else f"#{i + 1}"
        where = f"{origin}: experiment '{label}'" if len(experiments) > 1 else origin
        try:
            model = ExperimentModel.model_validate(merged)
        except ValidationError as exc:
            raise ScenarioError(_format_errors(exc, where)) from None
        if model.name in seen:
            raise ScenarioError(f"{where}: duplicate experiment name '{model.name}'")
        seen.add(model.name)
        out.append(_build(model, where, base_dir, origin, vehicle))
    return out


def _read_text(path: Path, what: str, error: type[Exception]) -> str:
    """A file's text as UTF-8, or ``error`` naming the file (missing, unreadable, binary)."""
    try:
        if path.stat().st_size > 10_000_000:
            raise error(f"{path}: {path.stat().st_size} bytes; a {what} is at most 10 MB")
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{what} not found: {path}") from None
    except IsADirectoryError:
        raise error(f"{path}: a folder, not a {what}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a text file (not valid UTF-8 at byte {exc.start}); a {what} "
                    "is TOML text") from None
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror or exc}") from None


def _parse_toml(text: str, origin: str, error: type[Exception]) -> dict[str, Any]:
    """Parse TOML text, or ``error`` naming ``origin`` (invalid, or nested too deeply)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{origin}: not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{origin}: not valid TOML here: nested too deeply") from None


def load_gains_file(path: str | Path) -> dict[str, Any]:
    """Read a gains file: the ``[controller.gains.LOOP]`` tables of a scenario.

    The file may hold ``[controller.gains.z]`` tables, or ``[gains.z]``, or bare
    ``[z]`` tables; the result is an overrides dict for :func:`load_scenarios`. A file of
    another controller's settings (``[controller] type = "lqr"`` with
    ``[controller.options]``, as ``quadlab tune --controller`` writes it) selects that
    controller with those options.
    """
    path = Path(path)
    data = _parse_toml(_read_text(path, "gains file", GainsError), str(path), GainsError)
    if "controller" in data:
        data = data["controller"]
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
                raise GainsError(_format_errors(exc, f"{path}: controller", ControllerModel)
                                 ) from None
            return {"controller": dict(data)}
    if "gains" in data:
        data = data["gains"]
        if not isinstance(data, dict):
            raise GainsError(f"{path}: 'gains' must be a table of [gains.LOOP] tables")
    unknown = sorted(map(str, set(data) - set(LOOPS)))
    if unknown:
        raise GainsError(f"{path}: unknown loop(s) {', '.join(unknown)}; loops: "
                         f"{', '.join(LOOPS)}")
    for loop, table in data.items():
        try:
            LoopGainsModel.model_validate(table)
        except ValidationError as exc:
            raise GainsError(_format_errors(exc, f"{path}: [{loop}]", LoopGainsModel)
                             ) from None
    return {"controller": {"gains": data}}


__all__ += ["load_gains_file", "THESIS_TABLE_5_1"]
