"""Optimisation-based PID tuning on simulated step responses of the nonlinear model.

For each loop to tune, the loop's step experiment (all loops active, as in the
thesis's experiments) is simulated with the compiled simulator, and a criterion
of the response is minimised:

* ``itae`` (default), ``iae``, ``ise`` - integrals of the error normalised by
  the step size; ``settling`` - the 2 % settling time;
* over the gains ``kp, ki, kd`` (log space) and the PID's structure
  (``structure``): the set-point weights ``b`` and ``c`` (0..1), the derivative
  filter ``n`` (log space, from 5 rad/s to ``1/h``) and whether to use integral
  action at all (an integer decision variable);
* subject to :class:`Constraints`: the overshoot at most ``max_overshoot``
  percent; the rotors' limits (``actuator_limits``: no rotor asked for more than
  ``w_max`` or less than ``w_min``, and the loop's command within the range of
  its input); the loop stable (the run completes, and the sampled loop with the
  motor lag and the control delay has all poles inside the unit circle); the
  response settled (2 %) before the end of the run; optionally gain, phase and
  delay margins and the peak sensitivity (:mod:`quadlab.tuning.frequency`).

A violated constraint adds a penalty larger than any feasible value, graded by how
far it is violated, so that when no candidate is feasible the search still ends
at the closest one, which is returned with what it violates.

The search is scipy's differential evolution (global, Sobol initialisation,
seeded: the same seed gives the same gains) with each population evaluated as one
:func:`quadlab.simulate_batch` (``batch=True``, the default; ``batch=False``
simulates the candidates one at a time: the same search and numbers, slower), then
a compass-search polish whose steps are also batches. Loops are tuned one after the
other (``joint=False``; single-axis steps are decoupled), or all in one search.

Robust tuning (``cases``): every candidate is simulated on each of a set of plants
(vehicles and disturbances, for example a Monte Carlo study's members); the
objective is the ``percentile`` of the criterion over them and the constraints
must hold on every one (the worst member's violation is the penalty).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import differential_evolution
from scipy.stats import qmc

from ..controllers.base import loop_of_channel
from ..controllers.cascade import CascadeGains
from ..controllers.pid import PIDGains
from ..mixer import input_range
from ..simulation import (
    BatchMember,
    Disturbances,
    ReferenceSchedule,
    SimConfig,
    simulate_batch,
    simulate_loop,
)
from ..vehicle import Vehicle
from .frequency import LoopModel, Margins, loop_model, margins_many
from .loops import DEFAULT_STEP, TUNABLE_LOOPS, loop_gain
from .uncertainty import STANDARD, Uncertainty

__all__ = ["CRITERIA", "STRUCTURE", "Constraints", "Case", "LoopExperiment", "OptimizeResult",
           "LoopOutcome", "optimize_gains", "evaluate", "default_experiment"]

#: Criteria that can be minimised.
CRITERIA = ("itae", "iae", "ise", "settling")
#: Structure variables that can be searched next to kp, ki, kd.
STRUCTURE = ("b", "c", "n", "integral")
# Penalties, in order: an unstable loop or a failed run is worse than any constraint
# violation, which is worse than any feasible value. Violations are capped so that the
# order holds.
_PENALTY = 1e6
_FAILED = 1e11
_UNSTABLE = 1e12
_N_MIN = 5.0  # rad/s, lowest derivative filter searched
_GUARD_SETTLE = 4.0 / 3.0  # the uncertainty set's extremes settle within 80 % of the horizon


@dataclass(frozen=True)
class Constraints:
    """What tuned gains must satisfy (None: not constrained).

    Attributes
    ----------
    max_overshoot : float or None
        Percent.
    actuator_limits : bool
        No rotor beyond its speed range, the loop's command within its input's range.
    min_gain_margin_db, min_phase_margin_deg, min_delay_margin_s, max_sensitivity : float
        Margins of the sampled loop with motor lag and control delay (dB, degrees, s) on the
        robust loop model (below); ``max_sensitivity`` bounds ``Ms = max |1/(1 + L)|``
        (default 2: the usual robustness bound, about 30 degrees of phase margin and 6 dB of
        gain margin at least).
    min_delay_margin_periods : float or None
        Lower limit of the delay margin in control periods (default 2), beside
        ``min_delay_margin_s``.
    model_motor_tau : float
        The robust loop model's motor lag, s: the margins are those of the loop with at
        least this lag (default 0.02 s, a typical real motor; 0: the plant's own lag only).
        The uncertainty set's larger lags are flown (``uncertainty``).
    model_extra_delay : int
        Control periods of delay the robust loop model adds to the plant's (default 1).
    uncertainty : Uncertainty or None
        The search also flies every candidate that meets the other constraints on the
        extremes of this set (:meth:`~quadlab.tuning.uncertainty.Uncertainty.search_cases`,
        through the rotor layer), each of which must complete and settle within the set's
        overshoot limit (default: the standard set; None: nominal only).
    """

    max_overshoot: float | None = 10.0
    actuator_limits: bool = True
    min_gain_margin_db: float | None = None
    min_phase_margin_deg: float | None = None
    min_delay_margin_s: float | None = None
    max_sensitivity: float | None = 2.0
    min_delay_margin_periods: float | None = 2.0
    model_motor_tau: float = 0.02
    model_extra_delay: int = 1
    uncertainty: Uncertainty | None = STANDARD

    def __post_init__(self) -> None:
        checks = {"max_overshoot": (0.0, "a percentage >= 0"),
                  "min_gain_margin_db": (0.0, "dB >= 0"),
                  "min_phase_margin_deg": (0.0, "degrees >= 0 (and < 90)"),
                  "min_delay_margin_s": (0.0, "seconds >= 0"),
                  "min_delay_margin_periods": (0.0, "control periods >= 0"),
                  "model_motor_tau": (0.0, "seconds >= 0"),
                  "max_sensitivity": (1.0, "a number >= 1 (Ms is never below 1)")}
        for name, (low, what) in checks.items():
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < low:
                raise ValueError(f"constraint {name} must be {what}, got {v!r}")
        if isinstance(self.model_extra_delay, bool) or not isinstance(self.model_extra_delay, int) \
                or not 0 <= self.model_extra_delay <= 100:
            raise ValueError("constraint model_extra_delay must be a whole number of control "
                             f"periods within 0..100, got {self.model_extra_delay!r}")
        if self.min_phase_margin_deg is not None and self.min_phase_margin_deg >= 90:
            raise ValueError("constraint min_phase_margin_deg must be below 90 degrees, got "
                             f"{self.min_phase_margin_deg!r}")

    @property
    def frequency(self) -> bool:
        """True if a margin or the sensitivity is constrained."""
        return any(v is not None for v in (self.min_gain_margin_db, self.min_phase_margin_deg,
                                          self.min_delay_margin_s, self.max_sensitivity,
                                          self.min_delay_margin_periods))

    @classmethod
    def nominal(cls, **changes: Any) -> Constraints:
        """The nominal constraints (the previous release's defaults): margins on the plant's
        own loop model, no delay-margin limit, no uncertainty set; ``changes`` as the
        fields.
        """
        base = {"min_delay_margin_periods": None, "model_motor_tau": 0.0,
                "model_extra_delay": 0, "uncertainty": None}
        return cls(**{**base, **changes})

    def robust_model(self, model: LoopModel) -> LoopModel:
        """The loop model the margins are constrained on: ``model`` with at least
        ``model_motor_tau`` of motor lag and ``model_extra_delay`` more periods of delay.
        """
        return replace(model, motor_tau=max(model.motor_tau, float(self.model_motor_tau)),
                       delay=model.delay + self.model_extra_delay)

    def describe(self) -> str:
        """The constraints in one line."""
        parts = []
        if self.max_overshoot is not None:
            parts.append(f"overshoot <= {self.max_overshoot:g} %")
        parts.append("rotor limits " + ("respected" if self.actuator_limits else "ignored"))
        for name, label, unit in (("min_gain_margin_db", "GM >=", " dB"),
                                  ("min_phase_margin_deg", "PM >=", " deg"),
                                  ("min_delay_margin_s", "delay margin >=", " s"),
                                  ("min_delay_margin_periods", "delay margin >=", " periods"),
                                  ("max_sensitivity", "Ms <=", "")):
            v = getattr(self, name)
            if v is not None:
                parts.append(f"{label} {v:g}{unit}")
        if self.frequency and (self.model_motor_tau or self.model_extra_delay):
            parts.append(f"margins with motor lag >= {1000 * self.model_motor_tau:g} ms and "
                         f"delay +{self.model_extra_delay}")
        if self.uncertainty is not None and not self.uncertainty.empty:
            parts.append(f"overshoot <= {self.uncertainty.max_overshoot:g} % under the "
                         "uncertainty set's extremes")
        return ", ".join(parts)


@dataclass(frozen=True)
class Case:
    """One plant an experiment is run on (robust tuning runs many)."""

    vehicle: Vehicle
    disturbances: Disturbances = field(default_factory=Disturbances)
    controller_vehicle: Vehicle | None = None


@dataclass(frozen=True)
class LoopExperiment:
    """The step experiment that scores one loop."""

    loop: str
    references: ReferenceSchedule
    step: float
    x0: np.ndarray
    config: SimConfig
    disturbances: Disturbances = field(default_factory=Disturbances)


@dataclass(frozen=True)
class LoopOutcome:
    """How one loop's tuned gains score: feasible or not, and why."""

    loop: str
    feasible: bool
    criterion: float  # in the report's units (ITAE of the response, not normalised)
    violations: dict[str, float]  # constraint -> relative excess (worst member)
    margins: Margins | None


@dataclass
class OptimizeResult:
    """Tuned gains with what it took to find them."""

    gains: CascadeGains
    start: CascadeGains
    loops: tuple[str, ...]
    criterion: str
    values: dict[str, tuple[float, float]]  # loop -> (start, tuned) penalised objective
    n_simulations: int
    seconds: float
    seed: int
    notes: list[str] = field(default_factory=list)
    outcomes: dict[str, LoopOutcome] = field(default_factory=dict)
    constraints: Constraints = field(default_factory=Constraints)

    @property
    def feasible(self) -> bool:
        """True if every loop met every constraint."""
        return all(o.feasible for o in self.outcomes.values())


def default_experiment(loop: str, config: SimConfig, x0: np.ndarray | None = None
                       ) -> LoopExperiment:
    """A single step of ``DEFAULT_STEP[loop]`` at t = 0 from hover."""
    x0 = np.zeros(12) if x0 is None else x0
    channel = TUNABLE_LOOPS[loop].channel
    col = TUNABLE_LOOPS[loop].state
    size = DEFAULT_STEP[loop]
    refs = ReferenceSchedule(
        initial=(x0[0], x0[2], x0[4], x0[6], x0[8], x0[10]),
        steps={channel: [(0.0, float(x0[col]) + size)]},
    )
    return LoopExperiment(loop, refs, size, x0, config)


# ------------------------------------------------------------------ scoring
@dataclass(frozen=True)
class _Response:
    """What scoring needs from one simulated response."""

    completed: bool
    message: str
    metrics: dict[str, float]
    peak: float  # largest |command| of the loop's input
    saturation: float  # fraction of time with a rotor beyond its limits


_KEY = {"itae": "itae", "iae": "iae", "ise": "ise", "settling": "settling_time_2pct"}


def criterion_of(metrics: Any, criterion: str, step: float) -> tuple[float, float]:
    """``(raw, normalised)`` criterion of a step response: the ITAE, IAE, ISE or 2 % settling
    time from ``metrics`` (a mapping of :data:`quadlab.metrics.METRIC_NAMES`), and the same
    divided by the step (``|step|``, ``step^2`` for ISE, 1 for settling); NaN if undefined.
    """
    raw = float(metrics[_KEY[criterion]])
    norm = {"itae": abs(step), "iae": abs(step), "ise": step * step, "settling": 1.0}[criterion]
    return raw, (raw / norm if math.isfinite(raw) else math.nan)


def channel_scores(metrics: dict[str, dict[str, float]], name: str, steps: dict[str, float],
                   criterion: str, max_overshoot: float | None, *, cap: bool = False,
                   tag: str = "") -> tuple[float, float, dict[str, float]]:
    """``(penalised sum, raw sum, violations)`` of one completed flight ``name``'s stepped
    channels (``steps``: channel -> step size; ``metrics``: loop -> its metrics as a
    mapping): each channel's criterion normalised by its step (an undefined one counts 1e6
    in the penalised sum and inf in the raw one), a response that does not settle (its
    steady-state error over the step; at most 1 with ``cap``) and an overshoot beyond
    ``max_overshoot`` (percentage points / 100). Violation keys start with ``tag``.
    """
    total = raw = 0.0
    viol: dict[str, float] = {}
    for ch, size in steps.items():
        loop = loop_of_channel(ch).name
        m = metrics[loop]
        _, value = criterion_of(m, criterion, size)
        if not math.isfinite(value):
            value = math.inf
        total += value if math.isfinite(value) else 1e6  # penalised, not summed
        raw += value  # the reported sum: inf where a criterion is undefined
        key = f"{tag}{name}/{loop}"
        if math.isnan(m["settling_time_2pct"]):
            excess = abs(m["steady_state_error"]) / abs(size)
            viol[f"{key} settling"] = min(excess, 1.0) if cap else excess
        if max_overshoot is not None and m["overshoot_pct"] > max_overshoot:
            viol[f"{key} overshoot"] = (m["overshoot_pct"] - max_overshoot) / 100
    return total, raw, viol


def _violation(excess: float) -> float:
    return _PENALTY * (1.0 + min(max(excess, 0.0), 1e3))


def _margin_violations(m: Margins, c: Constraints, h: float) -> dict[str, float]:
    out = {}
    if not m.stable:
        out["robust stability"] = min(m.max_pole - 1.0, 1.0) + 1.0
        return out
    dm_min = c.min_delay_margin_s
    if c.min_delay_margin_periods is not None:
        dm_min = max(dm_min or 0.0, c.min_delay_margin_periods * h)
    if c.min_gain_margin_db is not None and m.gain_margin_db is not None \
            and m.gain_margin_db < c.min_gain_margin_db:
        out["gain margin"] = (c.min_gain_margin_db - m.gain_margin_db) / 20.0
    if c.min_phase_margin_deg is not None and m.phase_margin_deg is not None \
            and m.phase_margin_deg < c.min_phase_margin_deg:
        out["phase margin"] = (c.min_phase_margin_deg - m.phase_margin_deg) / 90.0
    if dm_min and m.delay_margin_s is not None and m.delay_margin_s < dm_min:
        out["delay margin"] = (dm_min - m.delay_margin_s) / dm_min
    if c.max_sensitivity is not None and m.peak_sensitivity > c.max_sensitivity:
        out["peak sensitivity"] = (m.peak_sensitivity - c.max_sensitivity) / c.max_sensitivity
    return out


def _score(r: _Response, exp: LoopExperiment, criterion: str, c: Constraints,
           upper: float, span: float, settle_by: float | None = None
           ) -> tuple[float, float, dict[str, float]]:
    """(penalised normalised value, criterion in report units, violations); ``settle_by``:
    the 2 % settling time (from the step) a response must meet (None: within the run).
    """
    if not r.completed:
        return _FAILED, math.nan, {"run": math.inf}
    m = r.metrics
    scale = abs(exp.step)
    raw, value = criterion_of(m, criterion, exp.step)
    if not math.isfinite(value):
        value = _PENALTY
    viol = {}
    if math.isnan(m["settling_time_2pct"]):  # a loop that has not settled is not tuned
        viol["settling"] = abs(m["steady_state_error"]) / scale
    elif settle_by is not None and m["settling_time_2pct"] > settle_by:
        viol["settling"] = (m["settling_time_2pct"] - settle_by) / settle_by
    if c.max_overshoot is not None and m["overshoot_pct"] > c.max_overshoot:
        viol["overshoot"] = (m["overshoot_pct"] - c.max_overshoot) / 100.0
    if c.actuator_limits:
        excess = max(r.peak - upper, 0.0) / span + r.saturation
        if excess > 0:
            viol["rotor limits"] = excess
    return value + sum(_violation(v) for v in viol.values()), raw, viol


class _Evaluator:
    """Scores gain sets on one loop's experiment over the cases (batch or one by one)."""

    def __init__(self, frame: str, exp: LoopExperiment, cases: Sequence[Case],
                 criterion: str, constraints: Constraints, percentile: float,
                 batch: bool, nominal: Vehicle | None = None,
                 settle_by: float | None = None) -> None:
        self.frame = frame
        self.settle_by = settle_by
        self.exp = exp
        self.cases = list(cases)
        self.criterion = criterion
        self.constraints = constraints
        self.percentile = percentile
        self.batch = batch
        self.n_simulations = 0
        inp = TUNABLE_LOOPS[exp.loop].command
        self.inp = inp
        self.limits = []
        self.models: list[LoopModel] = []
        h = 1.0 / exp.config.control_hz
        for case in self.cases:
            lower, upper = input_range(case.vehicle, frame)
            self.limits.append((float(upper[inp]), float(upper[inp] - lower[inp])))
            # the loop gain and the motor lag are the plant's (each member's own vehicle)
            self.models.append(loop_model(case.vehicle, exp.loop, frame, h, exp.config,
                                          case.disturbances))
        # the margins constrained: each plant's robust loop model (Constraints.robust_model)
        self.h = h
        self.robust_models = [constraints.robust_model(m) for m in self.models]
        # the margins reported: the nominal vehicle's robust model (the first case's when not
        # robust)
        self.nominal_model = (constraints.robust_model(
            loop_model(nominal, exp.loop, frame, h, exp.config, exp.disturbances))
            if nominal is not None else self.robust_models[0])
        # the uncertainty set's extremes (constraints only), flown through the rotor layer
        # with the nominal controller model
        unc = constraints.uncertainty
        base = nominal if nominal is not None else self.cases[0].vehicle
        self.guards: list[Case] = []
        self.guard_names: list[str] = []
        if unc is not None:
            for uc in unc.search_cases(base):
                dist = exp.disturbances
                if uc.extra_delay:
                    dist = replace(dist, control_delay=dist.control_delay + uc.extra_delay)
                self.guards.append(Case(uc.vehicle, dist, base))
                self.guard_names.append(uc.name)
            self.guard_config = unc.config(exp.config)

    def _responses(self, jobs: list[tuple[CascadeGains, int]],
                   cases: Sequence[Case] | None = None, config: SimConfig | None = None
                   ) -> list[_Response]:
        """The responses of ``(gains, case index)`` jobs (default: the evaluator's cases and
        the experiment's settings).
        """
        loop, exp, inp = self.exp.loop, self.exp, self.inp
        cases = self.cases if cases is None else cases
        config = exp.config if config is None else config
        self.n_simulations += len(jobs)
        if not jobs:
            return []
        if self.batch:
            members = [BatchMember(cases[j].vehicle, g, exp.references, exp.x0,
                                   cases[j].disturbances, cases[j].controller_vehicle)
                       for g, j in jobs]
            res = simulate_batch(members, frame=self.frame, config=config)
            done = res.completed
            names = res.status_names()
            out = []
            for k in range(len(jobs)):
                mets = {name: float(arr[k]) for name, arr in res.metrics[loop].items()}
                out.append(_Response(bool(done[k]), names[k], mets,
                                     float(res.peak_commands[k, inp]),
                                     float(res.saturation_fraction[k])))
            return out
        out = []
        for g, j in jobs:
            case = cases[j]
            r = simulate_loop(case.vehicle, g, exp.references, frame=self.frame,
                              config=config, x0=exp.x0, disturbances=case.disturbances,
                              controller_vehicle=case.controller_vehicle)
            mets = r.metrics()[loop].to_dict()
            mets = {k: (math.nan if v is None else float(v)) for k, v in mets.items()}
            peak = float(np.max(np.abs(r.u_cmd[:, inp]))) if len(r.t) else 0.0
            out.append(_Response(r.ok, r.status.value, mets, peak, r.saturation_fraction()))
        return out

    def __call__(self, gains: Sequence[CascadeGains], report: bool = False
                 ) -> list[tuple[float, float, dict[str, float], Margins]]:
        """Per gain set: (objective, criterion in report units, violations, nominal margins).

        The margins are computed when a constraint needs them or ``report`` is set;
        otherwise only the closed-loop poles.
        """
        loop = self.exp.loop
        pid = [g.loop(loop) for g in gains]
        quick = not (report or self.constraints.frequency)
        per_case = [margins_many(pid, model, stability_only=True) for model in self.models]
        robust = ([margins_many(pid, model, stability_only=quick)
                   for model in self.robust_models]
                  if self.constraints.frequency or report else None)
        nominal_m = (robust[0] if robust is not None and self.nominal_model
                     == self.robust_models[0]
                     else margins_many(pid, self.nominal_model, stability_only=quick))
        jobs, slots = [], []
        for i, g in enumerate(gains):
            if all(per_case[j][i].stable for j in range(len(self.cases))):
                for j in range(len(self.cases)):
                    jobs.append((g, j))
                    slots.append(i)
        responses = self._responses(jobs)
        by_gain: dict[int, list[tuple[float, float, dict[str, float]]]] = {}
        for (_, j), i, r in zip(jobs, slots, responses):
            upper, span = self.limits[j]
            value, raw, viol = _score(r, self.exp, self.criterion, self.constraints, upper, span,
                                      self.settle_by)
            mviol = (_margin_violations(robust[j][i], self.constraints, self.h)
                     if robust is not None and self.constraints.frequency else {})
            viol.update(mviol)
            value += sum(_violation(v) for v in mviol.values())
            by_gain.setdefault(i, []).append((value, raw, viol))
        self._guard(gains, by_gain)
        out = []
        for i in range(len(gains)):
            nominal = nominal_m[i]
            if i not in by_gain:
                out.append((_UNSTABLE, math.nan, {"stability": math.inf}, nominal))
                continue
            rows = by_gain[i]
            values = np.array([v for v, _, _ in rows])
            worst: dict[str, float] = {}
            for _, _, viol in rows:
                for k, v in viol.items():
                    worst[k] = max(worst.get(k, 0.0), v)
            raws = np.array([raw for _, raw, _ in rows])
            if worst:
                out.append((float(values.max()), float(np.percentile(raws, self.percentile)),
                            worst, nominal))
            else:
                out.append((float(np.percentile(values, self.percentile)),
                            float(np.percentile(raws, self.percentile)), worst, nominal))
        return out


    def _guard(self, gains: Sequence[CascadeGains],
               by_gain: dict[int, list[tuple[float, float, dict[str, float]]]]) -> None:
        """Fly every candidate that meets the nominal constraints on the uncertainty set's
        extremes (in place, on its first row): the criterion becomes the worst over the
        nominal plant and the extremes (robust performance), and what the extremes violate
        is added. A candidate not flown there (it violates a nominal constraint) counts as
        violating every extreme by the most a violation counts, so that none gains by
        failing nominally.
        """
        unc = self.constraints.uncertainty
        if not self.guards or unc is None:
            return
        ok = [i for i, rows in by_gain.items() if not any(viol for _, _, viol in rows)]
        for i, rows in by_gain.items():
            if i not in ok:
                value, raw, old = rows[0]
                rows[0] = (value + len(self.guards) * _violation(1.0), raw,
                           {**old, "uncertainty set": math.inf})
        jobs = [(gains[i], j) for i in ok for j in range(len(self.guards))]
        responses = self._responses(jobs, self.guards, self.guard_config)
        scale = abs(self.exp.step)
        worst: dict[int, float] = {}
        penalty: dict[int, float] = {}
        extra: dict[int, dict[str, float]] = {}
        for (_, j), r, i in zip(jobs, responses, [i for i in ok for _ in self.guards]):
            name = self.guard_names[j]
            viol = {}
            if not r.completed:
                viol[f"{name}: run"] = 1.0
            else:
                m = r.metrics
                value = criterion_of(m, self.criterion, self.exp.step)[1]
                if math.isfinite(value):
                    worst[i] = max(worst.get(i, 0.0), value)
                if math.isnan(m["settling_time_2pct"]):
                    viol[f"{name}: settling"] = min(abs(m["steady_state_error"]) / scale, 1.0)
                elif self.settle_by is not None \
                        and m["settling_time_2pct"] > _GUARD_SETTLE * self.settle_by:
                    lim = _GUARD_SETTLE * self.settle_by
                    viol[f"{name}: settling"] = min((m["settling_time_2pct"] - lim) / lim, 1.0)
                if m["overshoot_pct"] > unc.max_overshoot:
                    viol[f"{name}: overshoot"] = min(
                        (m["overshoot_pct"] - unc.max_overshoot) / 100.0, 1.0)
            if viol:  # one extreme counts at most _violation(1.0)
                penalty[i] = penalty.get(i, 0.0) + _violation(min(sum(viol.values()), 1.0))
                extra.setdefault(i, {}).update(viol)
        for i in ok:
            value, raw, old = by_gain[i][0]
            nominal = criterion_of({_KEY[self.criterion]: raw}, self.criterion,
                                   self.exp.step)[1]
            if math.isfinite(nominal) and worst.get(i, 0.0) > nominal:
                value += worst[i] - nominal
            by_gain[i][0] = (value + penalty.get(i, 0.0), raw, {**old, **extra.get(i, {})})


def evaluate(
    vehicle: Vehicle,
    frame: str,
    gains: CascadeGains,
    exp: LoopExperiment,
    criterion: str = "itae",
    max_overshoot: float | None = 10.0,
    actuator_limits: bool = True,
    constraints: Constraints | None = None,
) -> tuple[float, dict[str, Any]]:
    """Objective value (with penalties) of one loop's experiment, and its details.

    One simulation (``simulate_loop``), scored exactly as the optimiser scores a
    population; ``info`` holds the step metrics, the command and rotor ranges, the
    violations and the margins.
    """
    c = constraints or Constraints(max_overshoot, actuator_limits)
    ev = _Evaluator(frame, exp, [Case(vehicle, exp.disturbances)], criterion, c,
                    50.0, batch=False)
    value, raw, viol, marg = ev([gains], report=True)[0]
    info: dict[str, Any] = {"value": value, "criterion": raw, "violations": viol,
                            "margins": marg}
    if marg.stable:
        r = simulate_loop(vehicle, gains, exp.references, frame=frame, config=exp.config,
                          x0=exp.x0, disturbances=exp.disturbances)
        inp = TUNABLE_LOOPS[exp.loop].command
        lower, upper = input_range(vehicle, frame)
        cmd = r.u_cmd[:, inp]
        info.update({"metrics": r.metrics()[exp.loop],
                     "command_range": (float(cmd.min()), float(cmd.max())),
                     "rotor_range": (float(lower[inp]), float(upper[inp])),
                     "saturation_fraction": r.saturation_fraction()})
    return value, info


# ------------------------------------------------------------------ decision vector
# The gains are searched as the natural quantities of a PID on the double integrator
# k/s^2 (the hover loop): kp = w^2/k, kd = 2 zeta w/k, ki = r w^3/k, with the bandwidth w,
# the damping zeta and the integral ratio r in log space. These are the same gains as
# (kp, ki, kd) in log space, rotated onto the ridges of the criterion (kp ~ kd^2), which
# differential evolution follows far better; and a loop's optimum does not depend on k.
_W = (0.3, 60.0)  # rad/s
_ZETA = (0.05, 20.0)
_R = (1e-4, 4.0)  # the third-order loop is stable only for r < 2 zeta


@dataclass(frozen=True)
class _Var:
    loop: str
    name: str  # w, zeta, r (log10), n (log10), b, c, integral (0/1)
    lo: float
    hi: float
    integer: bool = False


def _variables(vehicle: Vehicle, loop: str, frame: str, base: PIDGains,
               structure: tuple[str, ...], integral: bool = False) -> list[_Var]:
    """Decision variables of one loop: log10 (w, zeta, r), and the structure;
    ``integral``: integral action required (no "integral" switch, ``r`` above the half-decade
    that means none).
    """
    del vehicle, frame
    r_lo = math.log10(_R[0]) + (0.5 + 1e-9 if integral else 0.0)
    out = [_Var(loop, "w", math.log10(_W[0]), math.log10(_W[1])),
           _Var(loop, "zeta", math.log10(_ZETA[0]), math.log10(_ZETA[1])),
           _Var(loop, "r", r_lo, math.log10(_R[1]))]
    if "n" in structure:
        out.append(_Var(loop, "n", math.log10(_N_MIN), math.log10(1.0 / base.h)))
    for name in ("b", "c"):
        if name in structure:
            out.append(_Var(loop, name, 0.0, 1.0))
    if "integral" in structure and not integral:
        out.append(_Var(loop, "integral", 0.0, 1.0, integer=True))
    return out


def _decode(x: NDArray[np.float64], variables: list[_Var], base: CascadeGains,
            k: dict[str, float]) -> CascadeGains:
    """Gains of a decision vector; ``k`` is each loop's signed hover gain."""
    values: dict[str, dict[str, float]] = {}
    for v, xi in zip(variables, x):
        values.setdefault(v.loop, {})[v.name] = float(xi)
    g = base
    for loop, d in values.items():
        w, zeta, r = 10.0 ** d["w"], 10.0 ** d["zeta"], 10.0 ** d["r"]
        kp, kd, ki = w * w / k[loop], 2 * zeta * w / k[loop], r * w**3 / k[loop]
        if "integral" in d:
            if round(d["integral"]) == 0:
                ki = 0.0
        elif d["r"] < math.log10(_R[0]) + 0.5:
            ki = 0.0  # the lowest half-decade of the range means "no integral action"
        changes: dict[str, Any] = {"kp": kp, "ki": ki, "kd": kd}
        if "n" in d:
            changes["n"] = 10.0 ** d["n"]
        for name in ("b", "c"):
            if name in d:
                changes[name] = min(max(d[name], 0.0), 1.0)
        g = g.replace(**{loop: replace(g.loop(loop), **changes)})
    return g


def _encode(gains: CascadeGains, variables: list[_Var], k: dict[str, float]
            ) -> NDArray[np.float64]:
    """The decision vector closest to ``gains`` (clipped to the bounds)."""
    x = []
    for v in variables:
        g = gains.loop(v.loop)
        kk = abs(k[v.loop])
        w = math.sqrt(max(abs(g.kp) * kk, 1e-300))
        val = {"w": math.log10(w),
               "zeta": math.log10(max(abs(g.kd) * kk / (2 * w), 1e-300)),
               "r": math.log10(max(abs(g.ki) * kk / w**3, 1e-300)),
               "n": math.log10(g.n if g.n is not None else 1.0 / g.h),
               "b": g.b, "c": g.c, "integral": 1.0 if g.ki != 0 else 0.0}[v.name]
        x.append(min(max(val, v.lo), v.hi))
    return np.array(x)


class _Search:
    """One search (a group of loops): the batch objective and the progress report."""

    def __init__(self, evaluators: dict[str, _Evaluator], variables: list[_Var],
                 base: CascadeGains, k: dict[str, float],
                 progress: Callable[[str, int, int, dict[str, float], bool], None] | None,
                 maxiter: int) -> None:
        self.evaluators = evaluators
        self.variables = variables
        self.base = base
        self.k = k
        self.progress = progress
        self.maxiter = maxiter
        self.label = ",".join(evaluators)
        self.best = math.inf
        self.best_raw: dict[str, float] = {}
        self.best_feasible = False
        self.gen = 0

    def values(self, X: NDArray[np.float64]) -> NDArray[np.float64]:
        """Objective of each row of ``X`` (candidates x variables)."""
        gains = [_decode(x, self.variables, self.base, self.k) for x in X]
        total = np.zeros(len(gains))
        raws: dict[str, NDArray[np.float64]] = {}
        feasible = np.ones(len(gains), dtype=bool)
        for loop, ev in self.evaluators.items():
            scored = ev(gains)
            total += np.array([s[0] for s in scored])
            raws[loop] = np.array([s[1] for s in scored])
            feasible &= np.array([not s[2] for s in scored])
        j = int(np.argmin(total))
        if total[j] < self.best:
            self.best = float(total[j])
            self.best_raw = {loop: float(r[j]) for loop, r in raws.items()}
            self.best_feasible = bool(feasible[j])
        return total

    def de_objective(self, xT: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.values(np.atleast_2d(xT.T))

    def generation(self, intermediate_result: Any = None) -> None:
        self.gen += 1
        if self.progress is not None:
            self.progress(self.label, self.gen, self.maxiter, dict(self.best_raw),
                          self.best_feasible)

    def finish(self) -> None:
        """The last report: the search's final best (after the polish)."""
        if self.progress is not None:
            self.progress(self.label, self.maxiter, self.maxiter, dict(self.best_raw),
                          self.best_feasible)


def _compass(search: _Search, x: NDArray[np.float64], fx: float, max_iter: int = 15
             ) -> tuple[NDArray[np.float64], float]:
    """Compass search from ``x``: each iteration one batch of the points ``x +- s e_i`` and
    ``x +- s e_i / 4`` over the continuous variables; move to the best, else halve ``s``.
    """
    cont = [i for i, v in enumerate(search.variables) if not v.integer]
    lo = np.array([v.lo for v in search.variables])
    hi = np.array([v.hi for v in search.variables])
    step = 0.05 * (hi - lo)
    for _ in range(max_iter):
        cands = []
        for i in cont:
            for delta in (step[i], -step[i], step[i] / 4, -step[i] / 4):
                y = x.copy()
                y[i] = min(max(y[i] + delta, lo[i]), hi[i])
                cands.append(y)
        f = search.values(np.array(cands))
        j = int(np.argmin(f))
        if f[j] < fx - 1e-12 * abs(fx):
            x, fx = cands[j], float(f[j])
        else:
            step[cont] *= 0.5
        if np.all(step[cont] < 1e-3 * (hi - lo)[cont]):
            break
    return x, fx


#: bandwidths of the textbook designs seeding a robust search, rad/s
_TEXTBOOK_W = (1.0, 2.0, 3.0, 4.5, 6.0, 8.0, 11.0, 16.0)


def _textbook(variables: list[_Var], current: CascadeGains, k: dict[str, float]
              ) -> list[NDArray[np.float64]]:
    """Decision vectors of textbook PIDs on ``k/s^2`` at the bandwidths
    :data:`_TEXTBOOK_W` (every loop of the group alike).
    """
    out = []
    for w in _TEXTBOOK_W:
        g = current
        for lp in dict.fromkeys(v.loop for v in variables):
            base = g.loop(lp)
            n = min(10.0 * w, 1.0 / base.h)
            g = g.replace(**{lp: replace(base, kp=w * w / k[lp], kd=1.4 * w / k[lp],
                                         ki=0.2 * w**3 / k[lp], n=n, b=0.5, c=0.0)})
        out.append(_encode(g, variables, k))
    return out


def sobol_population(d: int, n: int, seed: int) -> NDArray[np.float64]:
    """``n`` points of a scrambled, seeded Sobol sequence in the unit cube ``[0, 1)^d``: the
    first ``n`` of the next power of two (where the sequence has its balance properties).
    """
    m = max(int(math.ceil(math.log2(max(n, 2)))), 1)
    return qmc.Sobol(d, seed=seed).random_base2(m)[:n]


def _why(viol: dict[str, float]) -> str:
    parts = []
    for k, v in viol.items():
        if math.isinf(v):
            parts.append(k)
        else:
            parts.append(f"{k} (by {100 * v:.3g} % of its limit or range)")
    return ", ".join(parts)


def _mirrored(vehicle: Vehicle, frame: str, start: CascadeGains,
              experiments: dict[str, LoopExperiment]) -> bool:
    """True if tuning pitch is the same problem as tuning roll: a vehicle with ``Ixx ==
    Iyy``, the same loop gain and input range, the same start gains, and experiments that
    differ only by stepping theta instead of phi from rest at the origin.
    """
    roll, pitch = experiments.get("roll"), experiments.get("pitch")
    if roll is None or pitch is None or vehicle.Ixx != vehicle.Iyy:
        return False
    lower, upper = input_range(vehicle, frame)
    if lower[1] != lower[2] or upper[1] != upper[2] \
            or loop_gain(vehicle, "roll", frame) != loop_gain(vehicle, "pitch", frame):
        return False
    if start.roll != start.pitch or roll.step != pitch.step or roll.config != pitch.config \
            or roll.disturbances != pitch.disturbances or np.any(roll.x0) or np.any(pitch.x0):
        return False
    rr, pr = roll.references, pitch.references
    return (tuple(rr.initial) == tuple(pr.initial) and not any(rr.initial)
            and set(rr.steps) == {"phi"} and set(pr.steps) == {"theta"}
            and tuple(rr.steps["phi"]) == tuple(pr.steps["theta"]))


def optimize_gains(
    vehicle: Vehicle,
    start: CascadeGains,
    experiments: dict[str, LoopExperiment],
    *,
    frame: str = "ENU",
    criterion: str = "itae",
    max_overshoot: float | None = 10.0,
    actuator_limits: bool = True,
    constraints: Constraints | None = None,
    structure: Sequence[str] = STRUCTURE,
    cases: Sequence[Case] | None = None,
    percentile: float = 95.0,
    seed: int = 0,
    maxiter: int = 30,
    population: int = 32,
    joint: bool = False,
    batch: bool = True,
    polish: bool = True,
    horizon: float | None = 5.0,
    progress: Callable[[str, int, int, dict[str, float], bool], None] | None = None,
) -> OptimizeResult:
    """Tune the loops in ``experiments`` (``loop -> LoopExperiment``) from ``start``.

    Parameters
    ----------
    constraints : Constraints, optional
        Default: ``Constraints(max_overshoot, actuator_limits)``.
    structure : sequence of str
        Which of :data:`STRUCTURE` to search next to kp, ki, kd (``()``: keep the start's
        b, c, n; integral action then off in the lowest half-decade of ki).
    cases : sequence of Case, optional
        Plants for robust tuning (default: the nominal ``vehicle`` with each experiment's
        disturbances).
    percentile : float
        Percentile of the criterion over ``cases`` that is minimised.
    population, maxiter : int
        Differential evolution: candidates per generation (default 32: two full groups
        of SIMD lanes, one per core of a 2-core machine), generations.
    batch : bool
        Evaluate each population as one batch (False: one simulation at a time).
    horizon : float or None
        The search simulates each experiment for at most this long, s (default 3 s: every
        response the constraints accept settles well within it; None: the experiment's
        whole duration). The criterion is the same integral, cut at the horizon; the start
        and the result are then scored over the whole run, as reported, and a response that
        is not settled by the horizon is infeasible.
    progress : callable, optional
        ``progress(label, generation, maxiter, best, feasible)`` after each generation;
        ``best`` maps each loop to the best candidate's criterion in the report's units
        (the value of the final table).
    """
    if criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r}; criteria: {', '.join(CRITERIA)}")
    c = constraints or Constraints(max_overshoot, actuator_limits)
    structure = tuple(structure)
    bad = [s for s in structure if s not in STRUCTURE]
    if bad:
        raise ValueError(f"unknown structure variable(s) {', '.join(bad)}; choose from "
                         f"{', '.join(STRUCTURE)}")
    if not (0 <= percentile <= 100):
        raise ValueError(f"percentile must be within 0..100, got {percentile!r}")
    if maxiter < 1 or population < 5:
        raise ValueError(f"need maxiter >= 1 and population >= 5, got {maxiter}, {population}")
    loops = tuple(experiments)
    for loop in loops:
        if loop not in TUNABLE_LOOPS:
            raise ValueError(f"cannot tune loop {loop!r}; tunable: {', '.join(TUNABLE_LOOPS)}")
        if loop not in start.loops:
            raise ValueError(f"loop {loop!r} is not active in the scenario")
    if cases is not None and not list(cases):
        raise ValueError("robust tuning needs at least one case")
    if horizon is not None and not (isinstance(horizon, (int, float)) and horizon > 0
                                    and math.isfinite(horizon)):
        raise ValueError(f"horizon must be > 0 s (or None), got {horizon!r}")
    k = {lp: float(loop_gain(vehicle, lp, frame)) for lp in loops}
    t0 = time.perf_counter()

    def evaluators(lps: Sequence[str], nominal: bool = False, search: bool = False
                   ) -> dict[str, _Evaluator]:
        out = {}
        for lp in lps:
            exp = experiments[lp]
            settle_by = None
            if search and horizon is not None:
                # the horizon runs from the last reference change of any channel; a response
                # cut there must have settled within 60 % of it (one that enters the band
                # just before the cut may leave it later)
                last = max((t for seq in exp.references.steps.values() for t, _ in seq),
                           default=0.0)
                if exp.config.duration > last + horizon:
                    exp = replace(exp, config=replace(exp.config,
                                                      duration=float(last + horizon)))
                    settle_by = 0.6 * horizon
            cs = ([Case(vehicle, exp.disturbances)] if cases is None or nominal
                  else list(cases))
            out[lp] = _Evaluator(frame, exp, cs, criterion, c, percentile, batch,
                                 nominal=vehicle, settle_by=settle_by)
        return out

    groups = [loops] if joint else [(lp,) for lp in loops]
    current = start
    notes = []
    n_sims = 0
    for group in groups:
        if group == ("pitch",) and ("roll",) in groups and cases is None \
                and _mirrored(vehicle, frame, start, experiments):
            # the same search on the same problem would find the same gains
            current = current.replace(pitch=replace(current.roll))
            notes.append("pitch: the same problem as roll (the vehicle is symmetric, the "
                         "experiments mirror each other): roll's gains, without a second "
                         "search")
            continue
        variables: list[_Var] = []
        for lp in group:
            # the altitude loop's hover feed-forward is the controller's m g: with a mass the
            # uncertainty set changes, only integral action removes the offset
            integral = (lp == "z" and c.uncertainty is not None
                        and c.uncertainty.mass_inertia > 0)
            variables += _variables(vehicle, lp, frame, start.loop(lp), structure, integral)
        evs = evaluators(group, search=True)
        search = _Search(evs, variables, current, k, progress, maxiter)
        bounds = [(v.lo, v.hi) for v in variables]
        integrality = [v.integer for v in variables]
        lo, hi = np.array(bounds).T
        init = lo + sobol_population(len(bounds), population, seed) * (hi - lo)
        init[0] = _encode(current, variables, k)  # the start is a candidate too
        if c.uncertainty is not None:
            # and, for the robust search, textbook designs along the bandwidth (damping 0.7,
            # integral ratio 0.2, b = 0.5, c = 0): the narrow robust region is found from
            # there rather than by chance
            for row, x in zip(range(1, population), _textbook(variables, current, k)):
                init[row] = x
        de = differential_evolution(search.de_objective, bounds, seed=seed, maxiter=maxiter,
                                    tol=1e-6, polish=False, callback=search.generation, init=init,
                                    vectorized=True, updating="deferred",
                                    integrality=integrality if any(integrality) else None)
        x, fx = np.asarray(de.x, dtype=float), float(de.fun)
        if polish:
            x, fx = _compass(search, x, fx)
        search.finish()
        n_sims += sum(ev.n_simulations for ev in evs.values())
        label = search.label
        if fx >= _UNSTABLE:
            notes.append(f"{label}: every candidate gave an unstable loop; the start gains "
                         "are kept")
            continue
        if fx >= _FAILED:
            notes.append(f"{label}: every candidate's run failed; the start gains are kept")
            continue
        current = _decode(x, variables, current, k)
    # how the start and the result score, loop by loop (nominal and, if robust, over cases)
    outcomes = {}
    values = {}
    for lp in loops:
        ev = evaluators([lp])[lp]
        (v0, _, _, _), (v1, raw1, viol1, marg1) = ev([start, current], report=True)
        n_sims += ev.n_simulations
        if v0 < v1:  # the search ended worse than where it started: keep the start
            notes.append(f"{lp}: the search found nothing better than the start gains, which "
                         "are kept")
            current = current.replace(**{lp: start.loop(lp)})
            v1, raw1, viol1, marg1 = ev([current], report=True)[0]
            n_sims += 1
        values[lp] = (v0, v1)
        outcomes[lp] = LoopOutcome(lp, not viol1, raw1, viol1, marg1)
        if progress is not None:  # the display ends on the value of the final table
            progress(lp if not joint else ",".join(loops), maxiter, maxiter, {lp: raw1},
                     not viol1)
        if viol1:
            hint = ""
            g = current.loop(lp)
            if c.actuator_limits and "c" not in structure and g.c != 0:
                hint = ("; with the derivative on the error (c = 1) the set-point step kicks "
                        "the command through D: search c (or set c = 0)")
            notes.append(f"{lp}: no gains met every constraint ({c.describe()}); the closest "
                         f"found violates: {_why(viol1)}{hint}")
    return OptimizeResult(current, start, loops, criterion, values, n_sims,
                          time.perf_counter() - t0, seed, notes, outcomes, c)
