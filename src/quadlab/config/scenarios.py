"""Scenarios: the validated experiments of a scenario file, built into Vehicle, SimConfig,
controller gains, references and disturbances, ready to simulate.
"""

from __future__ import annotations

import copy
import math
import re
import sys
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import (
    ValidationError,
)

from ..controllers import REGISTRY
from ..controllers.cascade import LOOPS, Z_SIGN_NOTE, CascadeGains, thesis_gains
from ..errors import ScenarioError
from ..frames import quaternion_to_euler
from ..limits import check_memory, single_run_bytes
from ..linear import loop_stability_notes
from ..simulation import Disturbances, ReferenceSchedule, SimConfig
from ..units import UnitError
from ..vehicle import Vehicle, VehicleError
from .schema import ExperimentModel
from .toml import format_validation_error, parse_toml, read_text

if sys.version_info >= (3, 11):
    pass
else:  # pragma: no cover
    pass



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
    #: ``[sensors]`` and ``[estimator]`` (None: the controller flies on the true state)
    estimation: Any = None

    def make_controller(self) -> Any:
        """The controller this scenario runs: the PID cascade's gains (compiled) or a new
        instance of the built-in controller named by ``controller_type``.
        """
        options = dict(self.controller_options)
        if REGISTRY[self.controller_type].feedforward and self.controller_type != "pid":
            options.setdefault("feedforward", self.controller.feedforward)  # [controller]
            if self.trajectory is not None:
                options.setdefault("trajectory", self.trajectory)
        if self.controller_type == "lqg" and self.config.actuators == "rotors":
            options.setdefault("rotor_limits", True)  # its predictor: the applied command
        if self.controller_type == "px4":  # its rate loop's period from Python: the control's
            options.setdefault("h", 1.0 / self.config.control_hz)
        return make_controller(self.controller_type, options, self.vehicle, self.frame,
                                self.controller)




def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out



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
            ground_effect_radius=(model.ground.rotor_radius if model.ground is not None
                                  and model.ground.effect else None),
            battery=None if model.battery is None else model.battery.build(),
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
                             feedforward=ctrl.feedforward, bumpless=ctrl.bumpless)
    except ValueError as exc:
        raise ScenarioError(f"{where}: field 'controller': {exc}") from None
    if ctrl.type == "pid-nn":  # the networks act on the position loops: all six loops fly
        if "loops" in ctrl.model_fields_set and set(ctrl.loops) != set(LOOPS):
            raise ScenarioError(
                f"{where}: field 'controller.loops': pid-nn flies all six loops of its "
                f"cascade ({', '.join(LOOPS)}), got {', '.join(ctrl.loops)}; drop 'loops' "
                "or list all six")
        gains = gains.replace(loops=LOOPS)  # its base cascade: these gains, every loop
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
    if model.faults is not None and model.faults.rotor:
        faults = tuple(f.build() for f in model.faults.rotor)
        dist = replace(dist, rotor_faults=faults)
        if config.actuators == "ideal":
            notes.append("rotor faults fly the rotor layer: per-rotor thrusts with ideal motors "
                         "(no lag), speeds clipped to [w_min, w_max] ([actuators] model = "
                         "\"ideal\")")
        for j, f in enumerate(faults):
            if f.time > model.duration:
                notes.append(f"faults.rotor.{j} starts after the end of the run "
                             f"({f.time:g} s > {model.duration:g} s)")
    kind, options = ctrl.type, dict(ctrl.options)
    if kind != "pid":
        try:  # build it once so that a bad option fails at load time, naming the field
            if kind == "pid-nn":  # a weights file is relative to the scenario file
                from ..controllers.pidnn import scenario_options

                options = scenario_options(options, base_dir)
            make_controller(kind, options, vehicle, frame, gains)
        except (ValueError, TypeError, ImportError) as exc:
            raise ScenarioError(f"{where}: field 'controller.options': {exc}") from None
        if kind != "pid-nn":  # pid-nn flies these gains, z signs included
            notes = [n for n in notes if n != Z_SIGN_NOTE]
    elif options:
        raise ScenarioError(f"{where}: field 'controller.options': the pid controller takes "
                            "its settings from [controller.gains] and [controller.pid]")
    estimation = _estimation(model, config, frame, vehicle, where)
    for j, f in enumerate(estimation.sensors.faults if estimation is not None else ()):
        if f.start > model.duration:
            notes.append(f"faults.sensor.{j} starts after the end of the run "
                         f"({f.start:g} s > {model.duration:g} s)")
    return Scenario(model.name, vehicle, frame, config, gains, references, x0, tuple(notes),
                    source, model.description, dist, kind, options, traj,
                    estimation=estimation)


def _estimation(model: ExperimentModel, config: SimConfig, frame: str, vehicle: Vehicle,
                where: str) -> Any:
    """The scenario's sensors and estimator, checked (rates, needs); None on the truth."""
    from .._engine.sensors import pack_estimation
    from ..estimation import Estimation

    sensors = model.sensors.build()
    faults = model.faults.sensor if model.faults is not None else []
    built = []
    for j, f in enumerate(faults):
        try:
            built.append(f.build())
        except ValueError as exc:
            m = re.search(r"sensor fault '(\w+)'", str(exc))
            raise ScenarioError(f"{where}: field 'faults.sensor.{j}.{m.group(1) if m else 'value'}"
                                f"': {exc}") from None
    if built:
        try:
            sensors = replace(sensors, faults=tuple(built))
            Estimation(sensors, model.estimator.build()).check(config.model)
        except ValueError as exc:
            m = re.search(r"faults\.sensor\.(\d+)", str(exc))
            key = f"faults.sensor.{m.group(1)}.sensor" if m else "faults.sensor"
            raise ScenarioError(f"{where}: field '{key}': {exc}") from None
    try:
        est = Estimation(sensors, model.estimator.build())
        est.check(config.model)
        pack_estimation(est.sensors, est.estimator, frame, config.physics_hz,
                        config.control_hz, vehicle.g)
    except ValueError as exc:
        raise ScenarioError(f"{where}: field '{_key_of(str(exc))}': {exc}") from None
    return est if est.active else None


def _key_of(msg: str) -> str:
    """The dotted key an estimation error names first (``sensors.imu.rate_hz``)."""
    m = re.search(r"(sensors\.[a-z]+\.[a-z_]+|estimator\.[a-z_]+|simulation\.model)", msg)
    return m.group(1) if m else "sensors"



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
    if not isinstance(source, (str, Path)):
        raise ScenarioError(f"source must be a scenario file or a built-in scenario's name, "
                            f"got {type(source).__name__} {str(source)[:40]!r}")
    path = Path(source)
    base_dir: Path | None
    if path.exists() or str(source).endswith(".toml"):
        text = read_text(path, "scenario file", ScenarioError)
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
    data = parse_toml(text, origin, ScenarioError)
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
            raise ScenarioError(format_validation_error(exc, where, ExperimentModel)) from None
        if model.name in seen:
            raise ScenarioError(f"{where}: duplicate experiment name '{model.name}'")
        seen.add(model.name)
        out.append(_build(model, where, base_dir, origin, vehicle))
    return out


# the model-based laws fly the vehicle with their outer position loop unless told otherwise
_POSITION_DEFAULT = {name for name, info in REGISTRY.items() if info.position_default}


def make_controller(kind: str, options: dict[str, Any], vehicle: Vehicle, frame: str,
                     pid: CascadeGains) -> Any:
    """The controller a scenario's ``[controller]`` names: the PID cascade's gains (``pid``)
    or a new instance of the built-in controller ``kind`` built with ``options``; an unknown
    option is a ValueError listing the allowed ones.
    """
    if kind == "pid":
        if options:
            raise ValueError("the pid controller takes its settings from [controller.gains] and "
                             "[controller.pid], not [controller.options]")
        return pid
    import inspect

    cls = REGISTRY[kind].cls
    # a registry class (type): mypy cannot know that its __init__ is not overridden unsoundly
    params = inspect.signature(cls.__init__).parameters  # type: ignore[misc]
    allowed = [n for n, prm in params.items() if n not in ("self", "vehicle", "frame")
               and prm.kind is not inspect.Parameter.VAR_KEYWORD]
    if kind == "pid-nn":  # base: the scenario's gains (below); params: not from a file
        allowed = [n for n in allowed if n not in ("base", "params")]
    if kind == "lqg":
        allowed += ["Q", "R", "integral", "h"]
    if kind in _POSITION_DEFAULT:
        allowed += ["position", "position_bandwidth", "position_damping", "tilt_max",
                    "trajectory", "feedforward"]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"unknown option(s) {', '.join(map(repr, unknown))} for controller "
                         f"'{kind}'; options: {', '.join(sorted(set(allowed)))}")
    kwargs = dict(options)
    if kind in _POSITION_DEFAULT:
        kwargs.setdefault("position", True)
    if kind == "pid-nn":  # the residual on the scenario's own cascade
        kwargs["base"] = pid
    for key, value in list(kwargs.items()):
        if isinstance(value, list):
            kwargs[key] = tuple(value) if key not in ("Q", "R") else np.asarray(value, float)
    return cls(vehicle, frame, **kwargs)
