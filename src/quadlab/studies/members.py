"""A study's members: the base scenario with each member's parameters applied, as batch
members (the controller designed once, on the nominal vehicle).
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from typing import Any

import numpy as np

from ..config.scenarios import Scenario
from ..errors import InputError, StudyError
from ..simulation import BatchMember
from ..vehicle import VehicleError
from .schema import VEHICLE_FIELDS, Study, controller_of, member_seeds, stream_of


def apply_member(base: Scenario, values: dict[str, float], seed: int) -> BatchMember:
    """The member for one set of parameter values (raises VehicleError/ValueError)."""
    vehicle_changes = {k: float(v) for k, v in values.items() if k in VEHICLE_FIELDS}
    vehicle = base.vehicle.replace(**vehicle_changes) if vehicle_changes else base.vehicle
    gains = base.controller if base.controller_type == "pid" else controller_of(base)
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
    force = [0.0, 0.0, 0.0]  # disturbances.force_x|y|z: a constant force, N
    for key, v in values.items():
        if key.startswith("disturbances."):
            f = key.split(".")[1]
            if f.startswith("force_"):
                force["xyz".index(f[-1])] = float(v)
            elif f == "control_delay":
                if not np.isfinite(v) or abs(v - round(v)) > 1e-9 or v < 0:
                    raise InputError(f"control_delay must be a whole number >= 0, got {v}")
                if v > base.config.n_ctrl:
                    raise InputError(f"control_delay {v:g} is longer than the run "
                                     f"({base.config.n_ctrl} control steps)")
                dchanges[f] = int(round(v))
            else:
                dchanges[f] = float(v)
    if any(force):
        steps = [(t, fx + force[0], fy + force[1], fz + force[2]) for t, fx, fy, fz in
                 dist.force_steps]
        if not steps or steps[0][0] > 0:
            steps.insert(0, (0.0, force[0], force[1], force[2]))
        dchanges["force_steps"] = tuple(steps)
    faults = list(dist.rotor_faults)
    for key, v in values.items():
        if key.startswith("faults.rotor."):  # faults.rotor.N.FIELD (checked by the schema)
            _, _, j, f = key.split(".")
            fault = faults[int(j)]
            faults[int(j)] = (replace(fault, time=float(v)) if f == "time"
                              else replace(fault, effectiveness=float(v)))
    if faults:
        dchanges["rotor_faults"] = tuple(faults)
    dchanges["seed"] = seed
    dist = replace(dist, **dchanges)
    if dist.payload_mass and not vehicle.m + dist.payload_mass > 0:
        raise InputError(f"payload_mass {dist.payload_mass:g} kg leaves the plant a mass of "
                         f"{vehicle.m + dist.payload_mass:g} kg (it must stay > 0)")
    return BatchMember(vehicle, gains, base.references, base.x0, dist,
                       controller_vehicle=base.vehicle, trajectory=base.trajectory,
                       estimation=getattr(base, "estimation", None))


def member_values(study: Study, kind: str) -> tuple[list[str], np.ndarray]:
    """Parameter names and their values per member (rows)."""
    if kind == "montecarlo":
        names = sorted(study.parameters)
        cols = []
        for name in names:
            nominal = _nominal(study.base, name)
            cols.append(study.parameters[name].sample(nominal, study.samples, seed=study.seed,
                                                      stream=stream_of(name)))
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
    names, values = member_values(study, kind)
    seeds = member_seeds(study.seed, values.shape[0])
    out = []
    for i in range(values.shape[0]):
        try:
            out.append(apply_member(study.base, dict(zip(names, values[i])), int(seeds[i])))
        except (VehicleError, ValueError):
            continue
    return out


def _nominal(base: Scenario, name: str) -> float:
    if name in VEHICLE_FIELDS:
        return float(getattr(base.vehicle, name))
    parts = name.split(".")
    if parts[0] == "gains":
        return float(getattr(base.controller.loop(parts[1]), parts[2]))
    d = base.disturbances
    if parts[0] == "faults":  # faults.rotor.N.FIELD
        return float(getattr(d.rotor_faults[int(parts[2])], parts[3]))
    f = parts[1]
    if f.startswith("force_"):  # added to the scenario's own force steps: nominal 0 N
        return 0.0
    return float(getattr(d, f))


