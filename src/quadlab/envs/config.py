"""The configuration of an environment: task, vehicle, action level and its affine map,
reward weights, limits, initial-state spread, domain randomisation, and the sensors and
estimator the observation comes from, checked once.

Everything here is plain Python (no gymnasium): :func:`env_config` turns the keyword
arguments of ``gymnasium.make("quadlab/Hover-v0", ...)`` into a frozen :class:`EnvConfig`,
or raises :class:`EnvError` naming the field and the fix.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from .._args import MAX_ANGLE
from ..controllers.commands import RateLoopGains
from ..errors import InputError
from ..estimation import Estimation, Estimator
from ..frames import check_frame, frame_signs
from ..mixer import mixing_matrix
from ..sensors import Sensors
from ..simulation import Disturbances, SimConfig
from ..simulation.trajectory import Circle, FigureEight, Trajectory, Waypoints
from ..studies.schema import Distribution
from ..vehicle import Vehicle

__all__ = ["EnvError", "EnvStateError", "EnvConfig", "RewardWeights", "RANDOMIZE_KEYS",
           "ACTION_LEVELS",
           "TASKS", "env_config"]

#: The action levels (``action=``): U1..U4, collective thrust + body rates, rotor speeds.
ACTION_LEVELS = ("U", "rates", "rotors")
#: The tasks.
TASKS = ("hover", "track")
#: |target position| at most, m (a hover target farther out is refused).
MAX_TARGET = 1e4

#: Randomisable parameters: name -> (unit, relative, lower limit). A relative parameter's
#: distribution is of the factor on its nominal value (``("uniform", 0.8, 1.2)``: 80 % to
#: 120 %); an absolute one's is of the value itself, in its unit. ``inertia`` scales Ixx,
#: Iyy and Izz by one factor.
RANDOMIZE_KEYS: dict[str, tuple[str, bool, float | None]] = {
    "m": ("kg", True, 0.0),
    "inertia": ("kg m^2", True, 0.0),
    "Ixx": ("kg m^2", True, 0.0),
    "Iyy": ("kg m^2", True, 0.0),
    "Izz": ("kg m^2", True, 0.0),
    "l": ("m", True, 0.0),
    "b": ("N s^2", True, 0.0),
    "d": ("N m s^2", True, 0.0),
    "motor_tau": ("s", False, -1.0),
    "wind_x": ("m/s", False, None),
    "wind_y": ("m/s", False, None),
    "wind_z": ("m/s", False, None),
    "gust_x": ("m/s", False, None),
    "gust_y": ("m/s", False, None),
    "gust_z": ("m/s", False, None),
    "gust_time": ("s", False, None),
    "gust_duration": ("s", False, -1.0),
    "drag_linear": ("N s/m", False, -1.0),
    "drag_quadratic": ("N s^2/m^2", False, -1.0),
    "turbulence_std": ("N", False, -1.0),
    "payload_mass": ("kg", False, None),
    "payload_time": ("s", False, None),
}
# (a lower limit of 0.0 means "> 0", -1.0 means ">= 0", None no limit)

_VEHICLE_KEYS = ("m", "Ixx", "Iyy", "Izz", "l", "b", "d")


class EnvError(InputError):
    """An invalid environment configuration; the message names the field and the fix."""


class EnvStateError(EnvError, RuntimeError):
    """A call out of order (``step()`` before ``reset()``, or after the episode ended); also
    a ``RuntimeError``, as before.
    """


@dataclass(frozen=True)
class RewardWeights:
    """The weights of the reward of one control period (all >= 0)::

        r = alive - pos |e_p| - vel |e_v| - tilt (1 - R33) - yaw (1 - cos(psi - psi_ref))
            - rate |omega| - action |a|^2 - smooth |a - a_prev|^2  [- fail, on termination]

    ``e_p`` (m) and ``e_v`` (m/s) are the position and velocity errors against the
    reference, ``R33`` the cosine of the tilt, ``psi`` the heading (rad), ``omega`` the
    body rates (rad/s), ``a`` the normalised action in [-1, 1]^4.
    """

    alive: float = 1.0
    pos: float = 1.0
    vel: float = 0.1
    tilt: float = 0.5
    yaw: float = 0.1
    rate: float = 0.05
    action: float = 0.01
    smooth: float = 0.05
    fail: float = 50.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise EnvError(f"reward weight {f.name!r} must be a finite number >= 0, got "
                               f"{v!r}")
            object.__setattr__(self, f.name, float(v))

    def as_array(self) -> np.ndarray:
        """The weights in the order the compiled step reads them (``_engine.step.W_*``)."""
        return np.array([self.alive, self.pos, self.vel, self.tilt, self.yaw, self.rate,
                         self.action, self.smooth, self.fail])


#: The default spread of the initial state about the reference: position (m, each axis),
#: velocity (m/s, each axis), roll and pitch (rad), yaw (rad, about the reference heading),
#: Euler rates (rad/s), each uniform in [-spread, spread].
INIT_SPREAD = {"position": 0.5, "velocity": 0.5, "attitude": 0.3, "yaw": 0.5, "rates": 0.5}


@dataclass(frozen=True)
class Randomized:
    """One randomised parameter: its key, the study's :class:`Distribution`, relative or not."""

    key: str
    dist: Any
    relative: bool


@dataclass(frozen=True)
class EnvConfig:
    """A checked environment configuration (see :func:`env_config` for the fields)."""

    task: str
    vehicle: Vehicle
    frame: str
    action: str
    config: SimConfig
    disturbances: Disturbances
    randomize: tuple[Randomized, ...]
    reward: RewardWeights
    rate_loop: RateLoopGains
    episode_steps: int
    target: tuple[float, float, float, float]
    trajectory: Any
    init_spread: dict[str, float]
    #: the affine map of the normalised action: physical = center + span * a
    #: (set by env_config after its checks)
    center: np.ndarray = field(repr=False, compare=False, default=None)  # type: ignore[arg-type]
    span: np.ndarray = field(repr=False, compare=False, default=None)  # type: ignore[arg-type]
    rate_max: tuple[float, float, float] = (4.0, 4.0, 2.0)
    #: the sensors and the estimator the observation comes from (None: the true state)
    estimation: Estimation | None = None

    @property
    def h(self) -> float:
        """The control period, s."""
        return self.config.n_sub * self.config.dt


#: The options of :func:`env_config` (after ``task``), in the order of its signature.
OPTIONS = ("vehicle", "scenario", "action", "frame", "episode_seconds", "config", "disturbances",
           "randomize", "reward", "target", "trajectory", "init_spread", "rate_loop", "rate_max",
           "sensors", "estimator")


def _is_number(v: Any) -> bool:
    """A real number (int, float or numpy scalar; not a bool)."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(
        v, (bool, np.bool_))


def _numbers(name: str, value: Any, sizes: tuple[int, ...], what: str) -> tuple[float, ...]:
    """``value`` as a tuple of finite floats whose length is one of ``sizes``, or an
    EnvError naming ``name`` and saying ``what`` is expected.
    """
    if isinstance(value, np.ndarray):
        value = value.tolist() if value.ndim == 1 else None
    if not isinstance(value, (tuple, list)) or len(value) not in sizes \
            or not all(_is_number(v) and math.isfinite(v) for v in value):
        raise EnvError(f"{name} must be {what}, got {value!r}")
    return tuple(float(v) for v in value)


def _vehicle(value: Any) -> Vehicle:
    if isinstance(value, Vehicle):
        return value
    if isinstance(value, (str, Path)):
        if isinstance(value, str) and value in Vehicle.presets():
            return Vehicle.preset(value)
        if Path(value).suffix == ".toml" and Path(value).is_file():
            try:
                return Vehicle.from_toml(value)
            except InputError as exc:
                raise EnvError(f"vehicle: {exc}") from None
        raise EnvError(f"vehicle {str(value)!r} is neither a preset "
                       f"({', '.join(Vehicle.presets())}) nor a vehicle TOML file")
    raise EnvError(f"vehicle must be a preset name, a TOML file or a quadlab.Vehicle, got "
                   f"{type(value).__name__}")


def _distribution(key: str, spec: Any, relative: bool, lower: float | None) -> Any:
    """The study's Distribution of ``randomize[key]`` (tuple shorthand or a study table)."""
    where = f"randomize[{key!r}]"
    if isinstance(spec, Mapping):
        table = dict(spec)
    elif isinstance(spec, (tuple, list)) and spec and isinstance(spec[0], str):
        kind, args = spec[0], list(spec[1:])
        if kind == "uniform" and len(args) == 2:
            table = {"dist": "uniform", "low": args[0], "high": args[1]}
        elif kind == "normal" and len(args) in (2, 4):
            table = {"dist": "normal", "mean": args[0], "std": args[1]}
            if len(args) == 4:
                table["bounds"] = (args[2], args[3])
        elif kind == "lognormal" and len(args) == 1:
            table = {"dist": "lognormal", "rel_std": args[0]}
        else:
            raise EnvError(f"{where} = {spec!r}: write ('uniform', low, high), ('normal', mean, "
                           "std[, low, high]), ('lognormal', log_std) or a study table such as "
                           "{'dist': 'uniform', 'rel': 0.2}")
    else:
        raise EnvError(f"{where} = {spec!r}: write a tuple such as ('uniform', 0.8, 1.2) or a "
                       "study table such as {'dist': 'uniform', 'rel': 0.2}")
    if relative and table.get("dist") == "lognormal":
        table.setdefault("median", 1.0)
    try:
        dist = Distribution(**table)
    except ValidationError as exc:
        msgs = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'table'}: {e['msg']}"
                         for e in exc.errors())
        raise EnvError(f"{where}: {msgs}") from None
    except TypeError as exc:
        raise EnvError(f"{where}: {exc}") from None
    # the smallest value it can give (factors for a relative parameter, with nominal 1)
    if lower is not None:
        lo = _lowest(dist, 1.0 if relative else 0.0)
        what = "factor" if relative else "value"
        bad = lo <= 0.0 if lower == 0.0 else lo < 0.0
        if bad:
            need = "> 0" if lower == 0.0 else ">= 0"
            raise EnvError(f"{where}: the {what} can reach {lo:g}, but {key} must stay {need}"
                           f"{' (a factor of its nominal value)' if relative else ''}: give a "
                           f"range with low {need}" + (" or bounds" if dist.dist == "normal"
                                                       else ""))
    return dist


def _lowest(dist: Any, nominal: float) -> float:
    """The lowest value a distribution can draw about ``nominal`` (``-inf`` for an unbounded
    normal; a lognormal of a positive median gives ``1e-300``, "above zero").
    """
    if dist.dist == "uniform":
        lo = dist.low if dist.rel is None else min(nominal * (1 - dist.rel),
                                                   nominal * (1 + dist.rel))
    elif dist.dist == "normal":
        std = dist.std if dist.std is not None else dist.rel_std * abs(nominal)
        mean = nominal if dist.mean is None else dist.mean
        lo = mean if std == 0 else -math.inf
    else:
        med = nominal if dist.median is None else dist.median
        lo = 1e-300 if med > 0 else (0.0 if med == 0 else -math.inf)
    if dist.bounds is not None:
        lo = max(lo, dist.bounds[0])
    return lo


def _check_total_mass(vehicle: Vehicle, dist: Disturbances,
                      rnd: tuple[Randomized, ...]) -> None:
    """EnvError unless the plant's mass after the payload change, ``m * factor +
    payload_mass``, stays > 0 for every draw (the worst case over the ranges).
    """
    by_key = {r.key: r for r in rnd}
    if "payload_mass" not in by_key and dist.payload_mass == 0:
        return
    f_lo = _lowest(by_key["m"].dist, 1.0) if "m" in by_key else 1.0
    if "payload_mass" in by_key:
        p_lo = _lowest(by_key["payload_mass"].dist, dist.payload_mass)
        where = "randomize['payload_mass']"
    else:
        p_lo = dist.payload_mass
        where = f"disturbances.payload_mass = {p_lo:g} kg"
    m_lo = vehicle.m * f_lo
    if m_lo + p_lo > 0:
        return
    mass = (f"m = {vehicle.m:g} kg x the lowest factor {f_lo:g} of randomize['m']"
            if "m" in by_key else f"the vehicle's mass m = {vehicle.m:g} kg")
    raise EnvError(f"{where}: the plant's mass after the payload change, m + payload_mass, can "
                   f"reach {m_lo:g} + ({p_lo:g}) = {m_lo + p_lo:g} kg ({mass}), but it must stay "
                   f"> 0: keep payload_mass above {-m_lo:g} kg (a drop must be less than the "
                   "lightest vehicle's mass)" + (" and give a normal distribution bounds"
                                        if math.isinf(p_lo) else ""))


def _randomize(value: Any) -> tuple[Randomized, ...]:
    if value is None:
        return ()
    if not isinstance(value, Mapping):
        raise EnvError(f"randomize must be a mapping of parameter -> distribution, got "
                       f"{type(value).__name__}")
    out = []
    for key in sorted(value):
        if key not in RANDOMIZE_KEYS:
            raise EnvError(f"unknown randomisation key randomize[{key!r}]; keys: "
                           f"{', '.join(RANDOMIZE_KEYS)}")
        unit, relative, lower = RANDOMIZE_KEYS[key]
        out.append(Randomized(key, _distribution(key, value[key], relative, lower), relative))
    keys = {r.key for r in out}
    if "inertia" in keys and keys & {"Ixx", "Iyy", "Izz"}:
        raise EnvError("randomize: give 'inertia' (one factor for Ixx, Iyy, Izz) or the "
                       "separate 'Ixx', 'Iyy', 'Izz', not both")
    return tuple(out)


_HOW_TRAJECTORY = ("pass trajectory='circle', 'figure-eight' or a trajectory object "
                   "(quadlab.simulation.trajectory.Trajectory, e.g. Waypoints(...)), or use a "
                   "scenario with [references.trajectory] or references.waypoints")


def _trajectory(value: Any, sigma: float) -> Any:
    if value is None or (isinstance(value, str) and value == "circle"):
        return Circle(radius=1.0, period=8.0, z=1.5 * sigma)
    if isinstance(value, str) and value == "figure-eight":
        return FigureEight(size=1.0, period=10.0, z=1.5 * sigma)
    if isinstance(value, Trajectory):
        return value
    raise EnvError(f"trajectory must be 'circle', 'figure-eight' or a quadlab trajectory "
                   f"(quadlab.simulation.trajectory.Trajectory), got {value!r}")


def _scenario_trajectory(sc: Any) -> Trajectory:
    """The trajectory a tracking env follows for scenario ``sc``: its smooth
    ``[references.trajectory]``, or :class:`Waypoints` (minimum jerk, smooth) through its
    ``references.waypoints`` (x, y, z and psi stepping at the same times; the initial
    reference at t = 0 first if the waypoints start later); anything else is an EnvError.
    """
    if sc.trajectory is not None:
        return sc.trajectory
    steps = sc.references.steps
    channels = ("x", "y", "z", "psi")
    times = [t for t, _ in steps.get("x", ())]
    waypoints = (bool(times) and set(steps) == set(channels)
                 and all([t for t, _ in steps[ch]] == times for ch in channels))
    if not waypoints:
        have = ", ".join(sorted(steps)) if steps else "none"
        raise EnvError(f"scenario {sc.name!r} ({sc.source}) has no trajectory the tracking "
                       f"environment can follow (no [references.trajectory] and no "
                       f"references.waypoints; its step references: {have}): "
                       + _HOW_TRAJECTORY)
    rows = [(t, *(steps[ch][i][1] for ch in channels)) for i, t in enumerate(times)]
    if rows[0][0] > 0:
        ini = sc.references.initial
        rows.insert(0, (0.0, ini[0], ini[1], ini[2], ini[5]))
    try:
        return Waypoints(tuple(rows))
    except ValueError as exc:
        raise EnvError(f"scenario {sc.name!r}: its references.waypoints give no trajectory "
                       f"({exc}): " + _HOW_TRAJECTORY) from None


def _scenario(value: Any) -> Any:
    if value is None:
        return None
    from .. import Scenario, load_scenarios

    if isinstance(value, Scenario):
        return value
    if isinstance(value, (str, Path)):
        try:
            return load_scenarios(value)[0]
        except InputError as exc:  # ScenarioError: keep its message, name the option
            raise EnvError(f"scenario: {exc}") from exc
    raise EnvError(f"scenario must be a quadlab.Scenario, a scenario file or a built-in name, "
                   f"got {type(value).__name__}")


def _table(name: str, value: Any, cls: type, model: Any) -> Any:
    """``value``: a ``cls`` instance as it is, or a mapping of the scenario's ``[name]`` table
    parsed by the scenario schema's ``model`` (its checks and defaults), built into a ``cls``;
    anything else, or an invalid table, an EnvError naming the key.
    """
    if isinstance(value, cls):
        return value
    if not isinstance(value, Mapping):
        raise EnvError(f"{name} must be a quadlab.{cls.__module__.split('.')[-1]}."
                       f"{cls.__name__} or a mapping of the scenario's [{name}] table, got "
                       f"{type(value).__name__}")
    try:
        return model(**dict(value)).build()
    except ValidationError as exc:
        msgs = "; ".join(f"{'.'.join(map(str, (name, *e['loc'])))}: {e['msg']}"
                         for e in exc.errors())
        raise EnvError(msgs) from None
    except (TypeError, ValueError) as exc:
        raise EnvError(f"{name}: {exc}") from None


def _estimation(sc: Any, sensors: Any, estimator: Any, config: SimConfig, frame: str,
                g: float) -> Estimation | None:
    """The checked sensors and estimator of the observation: the options', else the
    scenario's ``[sensors]`` and ``[estimator]``; None on the truth.
    """
    from ..config.schema import EstimatorModel, SensorsModel

    base = getattr(sc, "estimation", None)
    sens = base.sensors if base is not None else Sensors()
    est = base.estimator if base is not None else Estimator()
    if sensors is not None:
        sens = _table("sensors", sensors, Sensors, SensorsModel)
    if isinstance(estimator, str):
        estimator = {"type": estimator}
    if estimator is not None:
        est = _table("estimator", estimator, Estimator, EstimatorModel)
    if sens.faults:
        raise EnvError("faults.sensor (sensor faults) are not supported by the environments: "
                       "give sensors without faults")
    from .._engine.sensors import pack_estimation

    estimation = Estimation(sens, est)
    try:
        estimation.check(config.model)
        pack_estimation(sens, est, frame, config.physics_hz, config.control_hz, g)
    except InputError as exc:  # names the key (sensors.imu.rate_hz, estimator.type, ...)
        raise EnvError(str(exc)) from None
    return estimation if estimation.active else None


def _action_map(vehicle: Vehicle, frame: str, level: str,
                rate_max: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """``(center, span)``: the physical command is ``center + span * a`` for a in [-1, 1]."""
    th = vehicle.m * vehicle.g
    if level == "U":
        return (np.array([th, 0.0, 0.0, 0.0]),
                np.array([th, 0.25 * th, 0.25 * th, 0.25 * th * vehicle.d / vehicle.b]))
    if level == "rates":
        return np.array([th, 0.0, 0.0, 0.0]), np.array([th, *rate_max])
    M = mixing_matrix(vehicle, frame)
    w2 = np.linalg.solve(M, np.array([th, 0.0, 0.0, 0.0]))
    wh = np.sqrt(np.clip(w2, 0.0, None))
    up = vehicle.w_max - wh if math.isfinite(vehicle.w_max) else wh
    span = np.minimum(np.minimum(up, wh - vehicle.w_min), wh)
    span = np.where(span > 0, span, wh)
    return wh, span


def env_config(task: str = "hover", *, vehicle: Any = None, scenario: Any = None,
               action: str = "U", frame: str | None = None, episode_seconds: float | None = None,
               config: SimConfig | None = None, disturbances: Disturbances | None = None,
               randomize: Mapping[str, Any] | None = None,
               reward: RewardWeights | Mapping[str, float] | None = None,
               target: Any = None, trajectory: Any = None,
               init_spread: Mapping[str, float] | None = None,
               rate_loop: RateLoopGains | Mapping[str, Any] | None = None,
               rate_max: Any = (4.0, 4.0, 2.0), sensors: Sensors | Mapping[str, Any] | None = None,
               estimator: Estimator | Mapping[str, Any] | str | None = None,
               **unknown: Any) -> EnvConfig:
    """Check an environment's options and return its :class:`EnvConfig`.

    Parameters
    ----------
    task : {"hover", "track"}
    vehicle : str, Path or Vehicle, optional
        A preset name, a vehicle TOML file or a :class:`quadlab.Vehicle` (the nominal one:
        the action map and the rate loop use it; randomisation varies the plant's). Default
        the scenario's, else ``"benigno2015"``.
    scenario : Scenario, str or Path, optional
        A scenario (its first experiment) supplies the defaults of ``vehicle``, ``frame``,
        ``config``, ``disturbances``, ``sensors`` and ``estimator``, and for tracking the
        ``trajectory`` (its ``[references.trajectory]``, or
        :class:`~quadlab.simulation.trajectory.Waypoints` through its
        ``references.waypoints``). Its ``config`` replaces the environment's
        default whole: the scenario's actuators, limits and ground (quadlab's ``SimConfig``
        defaults where the file sets none: ideal actuators, no ground, ``max_distance``
        50 m). Its duration, references (hover), initial state and controller are not used.
    action : {"U", "rates", "rotors"}
        The command level of the normalised action (see ``docs/envs.md``).
    frame : {"ENU", "NED"}, optional
        Default the scenario's, else ENU.
    episode_seconds : float, optional
        The time limit (truncation), s, a whole number of control periods: default 5
        (hover) or 10 (track), also with a scenario.
    config : SimConfig, optional
        Rates, integrator, plant, actuators and limits. Default the scenario's, else a 1 kHz
        RK4 quaternion plant, 100 Hz control, ``actuators="rotors"``, a ground at height 0,
        ``max_distance`` 5 m.
    disturbances : Disturbances, optional
        The base disturbances of every episode (randomisation overrides fields).
    randomize : mapping, optional
        Parameter -> distribution (:data:`RANDOMIZE_KEYS`), drawn at every reset.
    reward : RewardWeights or mapping, optional
    target : 3 or 4 floats, optional
        Hover point ``(x, y, z[, psi])`` (m, rad); default 1.5 m above the origin. Hover
        only.
    trajectory : "circle", "figure-eight" or Trajectory, optional
        The tracking reference (default the scenario's, else a 1 m circle at 1.5 m, 8 s per
        lap). Tracking only.
    init_spread : mapping, optional
        Overrides of :data:`INIT_SPREAD`.
    rate_loop : RateLoopGains or mapping, optional
        The onboard rate loop of ``action="rates"``.
    rate_max : float or 3 floats
        Body rates (rad/s, > 0) of a normalised rate action of 1 (one number: all three).
    sensors : Sensors or mapping, optional
        The vehicle's sensors (:class:`quadlab.sensors.Sensors`, or the mapping of a
        scenario's ``[sensors]`` table, e.g. ``{"imu": {"rate_hz": 1000.0}, "gps": {}}``).
        Default the scenario's, else none.
    estimator : Estimator, mapping or str, optional
        What the observation comes from (:class:`quadlab.estimation.Estimator`, the mapping
        of a scenario's ``[estimator]`` table, or its ``type``: ``"truth"``,
        ``"complementary"``, ``"ekf"``). Default the scenario's, else ``"truth"`` (the true
        state). The reward stays on the true state (``docs/envs.md``, "Flying on the
        estimate").

    Raises
    ------
    EnvError
        On any invalid option, naming it, also an unknown option. A scenario that does not
        load is an EnvError ``"scenario: ..."`` carrying the :class:`~quadlab.ScenarioError`
        message (and chained to it).
    """
    if unknown:
        names = ", ".join(map(repr, sorted(unknown)))
        raise EnvError(f"unknown environment option(s) {names}; options: {', '.join(OPTIONS)}")
    if not isinstance(task, str) or task not in TASKS:
        raise EnvError(f"unknown task {task!r}; tasks: {', '.join(TASKS)}")
    if not isinstance(action, str) or action not in ACTION_LEVELS:
        raise EnvError(f"unknown action level action={action!r}; levels: "
                       f"{', '.join(map(repr, ACTION_LEVELS))} (U1..U4, collective thrust + body "
                       "rates, rotor speeds)")
    sc = _scenario(scenario)
    if vehicle is None:
        vehicle = sc.vehicle if sc is not None else "benigno2015"
    veh = _vehicle(vehicle)
    try:
        frame = check_frame(frame or (sc.frame if sc is not None else "ENU"))
    except ValueError as exc:
        raise EnvError(f"frame: {exc}") from None
    sigma, _ = frame_signs(frame)
    if episode_seconds is None:
        episode_seconds = 5.0 if task == "hover" else 10.0
    if not _is_number(episode_seconds) or not math.isfinite(episode_seconds) \
            or episode_seconds <= 0:
        raise EnvError(f"episode_seconds must be a number > 0 s, got {episode_seconds!r}")
    if config is None:
        config = sc.config if sc is not None else SimConfig(actuators="rotors",
                                                            ground_height=0.0, max_distance=5.0)
    elif not isinstance(config, SimConfig):
        raise EnvError(f"config must be a quadlab.SimConfig, got {type(config).__name__}")
    periods = float(episode_seconds) * config.control_hz
    if abs(periods - round(periods)) > 1e-9 * max(1.0, periods) or round(periods) < 1:
        raise EnvError(f"episode_seconds = {episode_seconds!r} s must be a whole number >= 1 of "
                       f"control periods (1/control_hz = {1 / config.control_hz:g} s)")
    try:
        config = dataclasses.replace(config, duration=float(episode_seconds))
    except ValueError as exc:  # pragma: no cover - the checks above cover duration
        raise EnvError(f"config: {exc}") from None
    dist = disturbances if disturbances is not None else (
        sc.disturbances if sc is not None else Disturbances())
    if not isinstance(dist, Disturbances):
        raise EnvError(f"disturbances must be a quadlab.Disturbances, got {type(dist).__name__}")
    if dist.control_delay:
        raise EnvError("disturbances.control_delay is not supported by the environments "
                       "(give 0): the agent's action applies in its own control period")
    if dist.rotor_faults:
        raise EnvError("disturbances.rotor_faults ([[faults.rotor]]) are not supported by the "
                       "environments (the engine's step would not apply them at their times): "
                       "give none, or fly the fault with quadlab simulate / montecarlo")
    if any(dist.sensor_noise_std) or any(dist.sensor_bias):
        raise EnvError("disturbances.sensor_noise_std and sensor_bias are not supported by the "
                       "environments: give zeros, and sensors= with estimator= for a noisy "
                       "observation (the sensors' estimate)")
    reward = _reward(reward)
    try:
        rl = RateLoopGains.from_options(rate_loop)
        rl.sub_steps(config.physics_hz, config.control_hz)
    except (ValueError, TypeError) as exc:
        raise EnvError(f"rate_loop: {exc}") from None
    if _is_number(rate_max):
        rate_max = (rate_max,) * 3
    rate_max = _numbers("rate_max", rate_max, (3,), "3 body rates > 0 rad/s (p, q, r) or one "
                        "number for all three")
    if not all(0 < v <= MAX_ANGLE for v in rate_max):
        raise EnvError(f"rate_max must be 3 body rates in (0, {MAX_ANGLE:g}] rad/s, got "
                       f"{rate_max!r}")
    if target is not None and task != "hover":
        raise EnvError("target is for the hover task (quadlab/Hover-v0); the tracking task "
                       "follows trajectory")
    if target is None:
        target = (0.0, 0.0, 1.5 * sigma, 0.0)
    target = _numbers("target", target, (3, 4), "(x, y, z[, psi]): 3 or 4 finite numbers (m, "
                      "rad)")
    if len(target) == 3:
        target = target + (0.0,)
    if max(abs(v) for v in target[:3]) > MAX_TARGET or abs(target[3]) > MAX_ANGLE:
        raise EnvError(f"target = {target!r}: the position must be within {MAX_TARGET:g} m of "
                       f"the origin and psi within {MAX_ANGLE:g} rad (the observations are "
                       "float32: farther out they lose their millimetres)")
    spread = _init_spread(init_spread)
    traj = None
    if task == "track":
        if trajectory is None and sc is not None:
            traj = _scenario_trajectory(sc)
        else:
            traj = _trajectory(trajectory, sigma)
    elif trajectory is not None:
        raise EnvError("trajectory is for the tracking task (quadlab/Track-v0)")
    rnd = _randomize(randomize)
    if any(r.key == "motor_tau" for r in rnd) and config.actuators != "rotors":
        raise EnvError("randomize['motor_tau'] needs config.actuators = 'rotors'")
    _check_total_mass(veh, dist, rnd)
    if config.ground_height is not None:
        z0 = sigma * target[2] - spread["position"]
        if task == "hover" and z0 < config.ground_height:
            raise EnvError(f"target height {sigma * target[2]:g} m minus the initial spread "
                           f"{spread['position']:g} m is below the ground "
                           f"({config.ground_height:g} m): raise the target")
    estimation = _estimation(sc, sensors, estimator, config, frame, veh.g)
    center, span = _action_map(veh, frame, action, rate_max)
    n = config.duration * config.control_hz
    return EnvConfig(task, veh, frame, action, config, dist, rnd, reward, rl, int(round(n)),
                     target, traj, spread, center, span, rate_max, estimation)


def _reward(value: Any) -> RewardWeights:
    if value is None:
        return RewardWeights()
    if isinstance(value, RewardWeights):
        return value
    if not isinstance(value, Mapping):
        raise EnvError(f"reward must be a quadlab.envs.RewardWeights or a mapping of its "
                       f"weights, got {type(value).__name__}")
    names = [f.name for f in dataclasses.fields(RewardWeights)]
    unknown = sorted(set(value) - set(names), key=str)
    if unknown:
        raise EnvError(f"unknown reward weight(s) {', '.join(map(repr, unknown))}; weights: "
                       f"{', '.join(names)}")
    return RewardWeights(**value)


def _init_spread(value: Any) -> dict[str, float]:
    spread = dict(INIT_SPREAD)
    if value is None:
        return spread
    if not isinstance(value, Mapping):
        raise EnvError(f"init_spread must be a mapping of {', '.join(INIT_SPREAD)} to spreads "
                       f"(m, m/s, rad, rad, rad/s), got {value!r}")
    for k, v in value.items():
        if k not in INIT_SPREAD:
            raise EnvError(f"unknown init_spread key {k!r}; keys: {', '.join(INIT_SPREAD)}")
        if not _is_number(v) or not (math.isfinite(v) and v >= 0):
            raise EnvError(f"init_spread[{k!r}] must be a number >= 0, got {v!r}")
        spread[k] = float(v)
    return spread
