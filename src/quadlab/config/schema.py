"""The scenario file's schema (pydantic): every table, key, type and range.

Scenario files: TOML, validated with pydantic, one or several experiments.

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
                                   # effect = true, rotor_radius: the ground effect
    [actuators]                    # model = "ideal" | "rotors", motor_tau
    [controller]                   # type = "pid", loops, tilt_compensation, tilt_max,
                                   # feedforward (of [references.trajectory])
    [controller.pid]               # options for every loop: n, b, c, integrator, ...
    [controller.gains.z]           # per-loop kp, ki, kd (and any option)
    [initial]                      # position, velocity, attitude (or quaternion), rates
    [references]                   # z = [[0.0, 1.0]]: steps [time, value] per channel
                                   # waypoints = [[t, x, y, z, psi], ...]
    [[faults.rotor]]               # rotor = 1, time = 3.0, effectiveness = 0.5, stuck
    [[faults.sensor]]              # sensor = "gps", start, end, kind = "dropout", value
    [battery]                      # cells, capacity_mAh, internal_resistance, ...

    [[experiment]]
    name = "z-step"
    references = { z = [[0.0, 1.0]] }

Every key is checked: an unknown key, a wrong type or a value out of range is
a :class:`ScenarioError` naming the file, the experiment, the field and what
is allow
"""

from __future__ import annotations

import math
import sys
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from ..battery import Battery
from ..controllers import REGISTRY
from ..controllers.cascade import LOOPS
from ..controllers.pid import ANTI_WINDUP, METHODS
from ..estimation import Estimator
from ..sensors import BaroModel, GpsModel, ImuModel, MagModel, Sensors
from ..simulation import Disturbances
from ..units import parse_quantity

if sys.version_info >= (3, 11):
    pass
else:  # pragma: no cover
    pass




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

    #: keys renamed since an earlier release: old key -> (new key, what it is)
    renamed: ClassVar[dict[str, tuple[str, str]]] = {}

    @model_validator(mode="before")
    @classmethod
    def _no_conversions(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for old in sorted(set(data) & set(cls.renamed)):
                new, what = cls.renamed[old]
                raise ValueError(f"key '{old}' is now called '{new}' ({what}); rename it")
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
    """``[ground]``: a flat ground; its presence enables contact. ``effect = true`` adds the
    ground effect on the rotors' thrust (``rotor_radius``, m: Cheeseman-Bennett).
    """

    height: Length = 0.0
    effect: bool = False
    rotor_radius: float | None = Field(None, gt=0, le=MAX_LENGTH)

    @model_validator(mode="after")
    def _radius(self) -> GroundModel:
        if self.effect and self.rotor_radius is None:
            raise ValueError("field 'rotor_radius': the ground effect (effect = true) needs "
                             "the rotors' radius in m")
        return self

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
        """The options set in this table, as keyword arguments of PIDGains."""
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
        """The options set in this table, as keyword arguments of PIDGains."""
        return super().options()


class ControllerModel(StrictModel):
    """``[controller]``."""

    type: Literal[tuple(REGISTRY)] = "pid"  # type: ignore[valid-type]
    options: dict[str, Any] = {}
    loops: list[Literal[LOOPS]] = ["z", "roll", "pitch", "yaw"]  # type: ignore[valid-type]
    tilt_compensation: bool = False
    tilt_max: float = Field(0.35, gt=0, lt=math.pi / 2)
    feedforward: bool = True  # track [references.trajectory] with its velocity, acceleration
    bumpless: bool = True  # start every PID at its equilibrium at the first measurement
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
    """``[references.trajectory]``: a smooth reference (:mod:`quadlab.simulation.trajectory`)."""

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
        """The :class:`~quadlab.simulation.Trajectory` this table describes."""
        from ..simulation import trajectory as tr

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
    from ..frames import STATE_NAMES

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

    renamed: ClassVar[dict[str, tuple[str, str]]] = {
        "wind": ("external_force", "a constant force, N, world frame; a wind velocity in m/s "
                 "is 'wind_velocity'")}

    force_steps: list[tuple[Time, Force, Force, Force]] = []
    external_force: tuple[Force, Force, Force] = (0.0, 0.0, 0.0)
    turbulence_std: float = Field(0.0, ge=0, le=MAX_FORCE)
    turbulence_tau: float = Field(1.0, gt=0, le=MAX_TIME)
    sensor_noise: dict[str, Annotated[float, Field(ge=0, le=MAX_LENGTH)]] = {}
    sensor_bias: dict[str, Length] = {}
    control_delay: int = Field(0, ge=0, le=MAX_DELAY)
    payload_time: Time = math.inf  # default: never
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
        """The :class:`~quadlab.Disturbances` this table describes.

        ``external_force`` is a constant force (N, world frame) from t = 0, added to every force
        step.
        """
        wx, wy, wz = self.external_force
        steps = [(t, fx + wx, fy + wy, fz + wz) for t, fx, fy, fz in self.force_steps]
        if any(self.external_force) and (not steps or steps[0][0] > 0):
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


class RotorFaultModel(StrictModel):
    """``[[faults.rotor]]``: one rotor fault (:class:`quadlab.faults.RotorFault`)."""

    rotor: int = Field(ge=1, le=4)
    time: Time
    effectiveness: float | None = Field(None, ge=0.0, le=1.0)
    stuck: bool = False

    def build(self) -> Any:
        """The :class:`~quadlab.faults.RotorFault` of this table."""
        from ..faults import RotorFault

        return RotorFault(self.rotor, self.time, self.effectiveness, self.stuck)


class SensorFaultModel(StrictModel):
    """``[[faults.sensor]]``: one sensor fault (:class:`quadlab.faults.SensorFault`; ``value``
    is checked there, against ``kind`` and ``sensor``).
    """

    sensor: Literal["gps", "baro", "mag", "imu", "gyro", "accel"]
    start: Time
    end: Time
    kind: Literal["dropout", "bias", "stuck", "noise"]
    value: float | list[float] | None = None

    def build(self) -> Any:
        """The :class:`~quadlab.faults.SensorFault` of this table."""
        from ..faults import SensorFault

        v = tuple(self.value) if isinstance(self.value, list) else self.value
        return SensorFault(self.sensor, self.start, self.end, self.kind, v)


class FaultsModel(StrictModel):
    """``[faults]``: ``[[faults.rotor]]`` and ``[[faults.sensor]]`` tables (at most 4 each)."""

    rotor: list[RotorFaultModel] = Field([], max_length=4)
    sensor: list[SensorFaultModel] = Field([], max_length=4)


class BatteryModel(StrictModel):
    """``[battery]``: the pack (:class:`quadlab.battery.Battery`, its defaults)."""

    cells: int = Field(Battery.cells, ge=1, le=100)
    capacity_mAh: float = Field(Battery.capacity_mAh, gt=0, le=1e9)
    internal_resistance: float = Field(Battery.internal_resistance, ge=0, le=1e6)
    v_full: float = Field(Battery.v_full, gt=0, le=1e3)
    v_empty: float = Field(Battery.v_empty, gt=0, le=1e3)
    v_cutoff: float = Field(Battery.v_cutoff, ge=0, le=1e3)
    efficiency: float = Field(Battery.efficiency, gt=0, le=1.0)
    avionics_w: float = Field(Battery.avionics_w, ge=0, le=1e9)
    initial_charge: float = Field(Battery.initial_charge, gt=0, le=1.0)

    @model_validator(mode="after")
    def _order(self) -> BatteryModel:
        if not self.v_empty < self.v_full:
            raise ValueError(f"field 'v_empty': {self.v_empty:g} V must be below v_full "
                             f"{self.v_full:g} V")
        return self

    def build(self) -> Any:
        """The :class:`~quadlab.battery.Battery` of this table."""
        return Battery(**self.model_dump())


NonNeg = Annotated[float, Field(ge=0, le=MAX_LENGTH)]
Rate = Annotated[float, Field(gt=0, le=MAX_RATE_HZ)]
Small3 = tuple[Angular, Angular, Angular]


class ImuTableModel(StrictModel):
    """``[sensors] imu = {...}`` (:class:`quadlab.sensors.ImuModel`: units and defaults)."""

    rate_hz: Rate = ImuModel.rate_hz
    gyro_noise: NonNeg = ImuModel.gyro_noise
    accel_noise: NonNeg = ImuModel.accel_noise
    gyro_bias_walk: NonNeg = ImuModel.gyro_bias_walk
    accel_bias_walk: NonNeg = ImuModel.accel_bias_walk
    gyro_bias: Small3 = ImuModel.gyro_bias
    accel_bias: Small3 = ImuModel.accel_bias
    gyro_scale: Small3 = ImuModel.gyro_scale
    accel_scale: Small3 = ImuModel.accel_scale
    gyro_range: float = Field(ImuModel.gyro_range, gt=0, le=MAX_ANGULAR)
    accel_range: float = Field(ImuModel.accel_range, gt=0, le=1e6)


class GpsTableModel(StrictModel):
    """``[sensors] gps = {...}`` (:class:`quadlab.sensors.GpsModel`)."""

    rate_hz: Rate = GpsModel.rate_hz
    position_std: NonNeg = GpsModel.position_std
    velocity_std: NonNeg = GpsModel.velocity_std
    latency: float = Field(GpsModel.latency, ge=0, le=10.0)


class BaroTableModel(StrictModel):
    """``[sensors] baro = {...}`` (:class:`quadlab.sensors.BaroModel`)."""

    rate_hz: Rate = BaroModel.rate_hz
    altitude_std: NonNeg = BaroModel.altitude_std
    drift: NonNeg = BaroModel.drift
    ground_altitude: float = Field(BaroModel.ground_altitude, ge=-500.0, le=11000.0)


class MagTableModel(StrictModel):
    """``[sensors] mag = {...}`` (:class:`quadlab.sensors.MagModel`)."""

    rate_hz: Rate = MagModel.rate_hz
    heading_std: NonNeg = MagModel.heading_std
    field_strength: float = Field(MagModel.field_strength, gt=0, le=1e6)
    inclination: float = Field(MagModel.inclination, ge=-1.55, le=1.55)
    declination: float = Field(MagModel.declination, ge=-math.pi, le=math.pi)
    hard_iron: tuple[float, float, float] = MagModel.hard_iron


class SensorsModel(StrictModel):
    """``[sensors]``: the IMU, GPS, barometer and magnetometer (absent: none), and an offset
    of the sensor generator's seed.
    """

    imu: ImuTableModel | None = None
    gps: GpsTableModel | None = None
    baro: BaroTableModel | None = None
    mag: MagTableModel | None = None
    seed: int = Field(0, ge=0, le=2**31)

    def build(self) -> Any:
        """The :class:`quadlab.sensors.Sensors` of this table."""

        def one(cls: Any, m: Any) -> Any:
            return None if m is None else cls(**m.model_dump())

        return Sensors(one(ImuModel, self.imu), one(GpsModel, self.gps),
                       one(BaroModel, self.baro), one(MagModel, self.mag), self.seed)


class EstimatorModel(StrictModel):
    """``[estimator]`` (:class:`quadlab.estimation.Estimator`)."""

    type: Literal["truth", "complementary", "ekf"] = "truth"  # Estimator.type (a Literal here)
    initial_attitude_error: Small3 = Estimator.initial_attitude_error
    attitude_std: float = Field(Estimator.attitude_std, gt=0, le=10.0)
    position_std: float = Field(Estimator.position_std, gt=0, le=MAX_LENGTH)
    velocity_std: float = Field(Estimator.velocity_std, gt=0, le=MAX_SPEED)
    gyro_bias_std: float = Field(Estimator.gyro_bias_std, gt=0, le=MAX_ANGULAR)
    accel_bias_std: float = Field(Estimator.accel_bias_std, gt=0, le=1e6)
    converge_time: Time = Estimator.converge_time
    kp: float = Field(Estimator.kp, ge=0, le=MAX_GAIN)
    ki: float = Field(Estimator.ki, ge=0, le=MAX_GAIN)
    position_gain: float = Field(Estimator.position_gain, ge=0, le=1.0)
    output_tau: float = Field(Estimator.output_tau, ge=0, le=10.0)

    def build(self) -> Any:
        """The :class:`quadlab.estimation.Estimator` of this table."""
        return Estimator(**self.model_dump())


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
    faults: FaultsModel | None = None
    battery: BatteryModel | None = None
    sensors: SensorsModel = SensorsModel()
    estimator: EstimatorModel = EstimatorModel()

    @field_validator("frame", mode="before")
    @classmethod
    def _upper(cls, v: Any) -> Any:
        return v.upper() if isinstance(v, str) else v
