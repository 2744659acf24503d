"""PID tuning: Ziegler-Nichols (analytic, simulated, relay), optimisation, robustness reports.

:func:`tune` is the entry point the ``quadlab tune`` command uses::

    from quadlab import load_scenarios
    from quadlab.tuning import tune
    result = tune(load_scenarios("thesis"), method="optimize", loops=("z", "roll"))
    result.gains.z       # the tuned PIDGains
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config.scenarios import Scenario
from ..controllers.cascade import CascadeGains
from ..vehicle import Vehicle
from .frequency import LoopModel, Margins, loop_model, margins
from .loops import (
    TUNABLE_LOOPS,
    ZNResult,
    bare_loop_diagnosis,
    loop_gain,
    loop_margins,
    sampled_loop_poles,
    zn_tune,
)
from .optimize import (
    CRITERIA,
    STRUCTURE,
    Case,
    Constraints,
    LoopExperiment,
    LoopOutcome,
    OptimizeResult,
    default_experiment,
    optimize_gains,
)
from .zn import (
    RULES,
    NoUltimatePoint,
    UltimatePoint,
    apply_rule,
    relay_experiment,
    ultimate_point,
    ultimate_point_by_simulation,
)

__all__ = [
    "METHODS",
    "STRUCTURE",
    "TuneResult",
    "Constraints",
    "Case",
    "LoopOutcome",
    "LoopModel",
    "Margins",
    "loop_model",
    "margins",
    "cases_from_study",
    "tune",
    "experiments_from",
    "RULES",
    "CRITERIA",
    "NoUltimatePoint",
    "UltimatePoint",
    "ZNResult",
    "OptimizeResult",
    "LoopExperiment",
    "apply_rule",
    "ultimate_point",
    "ultimate_point_by_simulation",
    "relay_experiment",
    "zn_tune",
    "loop_gain",
    "loop_margins",
    "sampled_loop_poles",
    "bare_loop_diagnosis",
    "optimize_gains",
    "default_experiment",
]

#: ``--method`` values: every rule (analytic ultimate point after an inner rate loop),
#: ``zn-relay`` and ``zn-sim`` (classic rule on a relay / simulated ultimate point), and
#: ``optimize``.
METHODS = tuple(RULES) + ("zn-relay", "zn-sim", "optimize")


@dataclass
class TuneResult:
    """What :func:`tune` found."""

    method: str
    start: CascadeGains
    gains: CascadeGains
    loops: tuple[str, ...]
    experiments: dict[str, LoopExperiment]
    vehicle: Vehicle
    frame: str
    seconds: float
    n_simulations: int = 0
    notes: list[str] = field(default_factory=list)
    zn: dict[str, ZNResult] = field(default_factory=dict)
    outcomes: dict[str, LoopOutcome] = field(default_factory=dict)
    constraints: Constraints = field(default_factory=Constraints)
    cases: tuple[Case, ...] = ()

    @property
    def feasible(self) -> bool:
        """False if a loop's gains violate a constraint (the closest found is returned)."""
        return all(o.feasible for o in self.outcomes.values())


def experiments_from(scenarios: list[Scenario], loops: tuple[str, ...]
                     ) -> tuple[Scenario, dict[str, LoopExperiment]]:
    """For each loop, the first experiment that steps it (else a default step).

    Returns the scenario whose vehicle, frame and gains are the starting point (the
    first one) and the experiments.
    """
    if not scenarios:
        raise ValueError("no scenario to tune")
    base = scenarios[0]
    out = {}
    for loop in loops:
        col = TUNABLE_LOOPS[loop].state
        channel = TUNABLE_LOOPS[loop].channel
        chosen = None
        for sc in scenarios:
            steps = sc.references.steps.get(channel)
            if steps and any(v != sc.x0[col] for _, v in steps) and sc.frame == base.frame:
                chosen = sc
                break
        if chosen is not None:
            # the step the metrics measure: the last reference change
            values = [float(chosen.x0[col])] + [v for _, v in chosen.references.steps[channel]]
            size = values[-1] - values[-2]
            if size == 0:
                raise ValueError(f"experiment '{chosen.name}': the last change of the {channel} "
                                 "reference is zero; tuning scores the response to the last "
                                 "step, so end the reference on a change")
            out[loop] = LoopExperiment(loop, chosen.references, size, chosen.x0, chosen.config,
                                       chosen.disturbances)
        else:
            exp = default_experiment(loop, base.config, base.x0)
            out[loop] = LoopExperiment(exp.loop, exp.references, exp.step, exp.x0, exp.config,
                                       base.disturbances)
    return base, out


def cases_from_study(path: str | Path) -> tuple[Case, ...]:
    """The plants of a Monte Carlo study file for robust tuning.

    Each member's vehicle (mass, inertia, motor lag, ...), disturbances, and the study's
    nominal vehicle as the controller's model; gains the study varies are ignored (the
    tuner chooses the gains).
    """
    from ..errors import StudyError
    from ..studies.members import study_members
    from ..studies.schema import load_study

    study = load_study(path)
    if not study.parameters:
        raise StudyError(f"{path}: robust tuning needs a Monte Carlo study (a [parameters] "
                         "table of distributions)")
    gain_keys = [k for k in study.parameters if k.startswith("gains.")]
    if gain_keys:
        raise StudyError(f"{path}: robust tuning chooses the gains itself; remove "
                         f"{', '.join(gain_keys)} from [parameters]")
    return tuple(Case(mb.vehicle, mb.disturbances, mb.controller_vehicle)
                 for mb in study_members(study))


def tune(
    scenarios: list[Scenario],
    method: str = "optimize",
    loops: tuple[str, ...] = ("z", "roll", "pitch", "yaw"),
    *,
    criterion: str = "itae",
    max_overshoot: float | None = 10.0,
    actuator_limits: bool = True,
    seed: int = 0,
    maxiter: int = 30,
    joint: bool = False,
    rate_bandwidth: float = 10.0,
    constraints: Constraints | None = None,
    structure: tuple[str, ...] = STRUCTURE,
    cases: tuple[Case, ...] | None = None,
    percentile: float = 95.0,
    population: int = 32,
    batch: bool = True,
    horizon: float | None = 5.0,
    progress: Callable[[str, int, int, dict[str, float], bool], None] | None = None,
) -> TuneResult:
    """Tune ``loops`` of the controller of ``scenarios[0]`` by ``method`` (see METHODS).

    ``method="optimize"`` searches the gains and the PID ``structure`` under
    ``constraints`` (default: ``Constraints(max_overshoot, actuator_limits)``), on the
    nominal vehicle or robustly over ``cases`` (the ``percentile`` of the criterion, the
    constraints on every case); see :func:`quadlab.tuning.optimize_gains`.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; methods: {', '.join(METHODS)}")
    loops = tuple(loops)
    for loop in loops:
        if loop not in TUNABLE_LOOPS:
            raise ValueError(f"cannot tune loop {loop!r}; tunable loops: "
                             f"{', '.join(TUNABLE_LOOPS)}")
    base, exps = experiments_from(scenarios, loops)
    if base.controller_type != "pid":
        raise ValueError(f"tuning works on the PID cascade; scenario '{base.name}' uses "
                         f"controller '{base.controller_type}'")
    start = base.controller
    for loop in loops:
        if loop not in start.loops:
            raise ValueError(f"loop {loop!r} is not active in scenario '{base.name}'")
    t0 = time.perf_counter()
    if method == "optimize":
        c = constraints or Constraints(max_overshoot, actuator_limits)
        opt = optimize_gains(base.vehicle, start, exps, frame=base.frame, criterion=criterion,
                             constraints=c, structure=structure, cases=cases,
                             percentile=percentile, seed=seed, maxiter=maxiter,
                             population=population, joint=joint, batch=batch,
                             horizon=horizon, progress=progress)
        return TuneResult(method, start, opt.gains, loops, exps, base.vehicle, base.frame,
                          opt.seconds, opt.n_simulations, list(opt.notes),
                          outcomes=opt.outcomes, constraints=c, cases=tuple(cases or ()))
    rule = "zn-classic" if method in ("zn-relay", "zn-sim") else method
    experiment = {"zn-relay": "relay", "zn-sim": "simulation"}.get(method, "analytic")
    gains = start
    zn = {}
    notes = [bare_loop_diagnosis(base.vehicle, loops[0], base.frame, start.h)
             .replace("\n", "\n  ")]
    for loop in loops:
        res = zn_tune(base.vehicle, loop, start, frame=base.frame, rule=rule, method=experiment,
                      rate_bandwidth=rate_bandwidth)
        zn[loop] = res
        notes.append(res.explanation)
        gains = gains.replace(**{loop: res.gains})
        poles = sampled_loop_poles(base.vehicle, loop, res.gains, base.frame)
        if not np.all(np.abs(poles) < 1):
            notes.append(f"WARNING: {loop}: the {rule} gains give an unstable sampled loop "
                         f"(max |z| = {np.abs(poles).max():.4f})")
    return TuneResult(method, start, gains, loops, exps, base.vehicle, base.frame,
                      time.perf_counter() - t0, 0, notes, zn)

