"""How :func:`quadlab.tuning.controllers.tune_controller` scores PX4's parameters: the PID
tuner's constraints (:class:`~quadlab.tuning.optimize.Constraints`) on PX4's cascade.

A population of candidates is flown as one compiled batch per experiment (``K_PX4`` is one
of the engine's kernels); each candidate must complete every run, settle and stay within
the overshoot limit on every stepped channel it follows, keep the rotors within their
range, meet the margin and sensitivity limits on every loop of its cascade
(:mod:`quadlab.tuning.px4loops`, on the robust loop model: at least ``model_motor_tau`` of
motor lag, ``model_extra_delay`` more periods of delay; the delay margin in periods of the
loop's own period), and, when it meets all that, fly the uncertainty set's extremes
(:meth:`~quadlab.tuning.uncertainty.Uncertainty.search_cases`, through the rotor layer, the
controller keeping its nominal model), each of which must complete and settle within the
set's overshoot limit; the criterion is then the worst over the nominal plant and the
extremes. As for the PID, a candidate violating a nominal constraint counts as violating
every extreme by the most a violation counts.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..config.scenarios import Scenario
from ..mixer import input_range
from ..simulation import BatchMember, SimConfig, simulate_batch, simulate_loop
from .frequency import Margins
from .optimize import _FAILED, Constraints, _margin_violations, _violation, channel_scores
from .px4loops import PX4LoopModel, loop_period, px4_loop_model, px4_margins

__all__ = ["PX4Scorer", "robust_loop_model"]


def robust_loop_model(sc: Scenario, controller: Any, c: Constraints | None) -> PX4LoopModel:
    """The loop model of ``controller`` in scenario ``sc`` (its motor lag with the rotor
    layer, its control delay), made robust by ``c`` (:meth:`Constraints.robust_model`'s
    rule: at least ``model_motor_tau``, ``model_extra_delay`` more periods; None: as is).
    """
    cfg = sc.config
    tau = 0.0
    if cfg.actuators == "rotors":
        tau = float(cfg.motor_tau if cfg.motor_tau is not None else sc.vehicle.motor_tau)
    delay = int(sc.disturbances.control_delay)
    if c is not None:
        tau, delay = max(tau, float(c.model_motor_tau)), delay + c.model_extra_delay
    return px4_loop_model(controller, 1.0 / cfg.control_hz, tau, delay)


@dataclass
class _Flight:
    completed: bool
    status: str
    metrics: dict[str, dict[str, float]]
    peak: np.ndarray
    saturation: float


def _fly(members: list[BatchMember], frame: str, config: SimConfig, batch: bool
         ) -> list[_Flight]:
    """The members' flights: one compiled batch, or one simulation at a time."""
    if not members:
        return []
    if batch:
        res = simulate_batch(members, frame=frame, config=config)
        names = res.status_names()
        return [_Flight(bool(res.completed[k]), names[k],
                        {lp: {n: float(a[k]) for n, a in mets.items()}
                         for lp, mets in res.metrics.items()},
                        res.peak_commands[k], float(res.saturation_fraction[k]))
                for k in range(len(members))]
    out = []
    for mb in members:
        r = simulate_loop(mb.vehicle, mb.gains, mb.references, frame=frame, config=config,
                          x0=mb.x0, disturbances=mb.disturbances,
                          controller_vehicle=mb.controller_vehicle)
        mets = {lp: {n: (math.nan if v is None else float(v)) for n, v in m.to_dict().items()}
                for lp, m in r.metrics().items()}
        peak = np.max(np.abs(r.u_cmd), axis=0) if len(r.t) else np.zeros(4)
        out.append(_Flight(r.ok, r.status.value, mets, peak, r.saturation_fraction()))
    return out


class PX4Scorer:
    """Scores lists of PX4 controller options on the experiments (module docstring):
    ``scorer(options_list) -> [(penalised value, criterion sum, violations)]``.
    """

    def __init__(self, experiments: Sequence[tuple[Scenario, dict[str, float]]],
                 criterion: str, constraints: Constraints, batch: bool = True) -> None:
        self.exps = list(experiments)
        self.criterion = criterion
        self.c = constraints
        self.batch = batch
        self.n_simulations = 0
        sc0 = self.exps[0][0]
        self.vehicle = sc0.vehicle
        # a loop schedule the loop model cannot hold is refused before any flight
        robust_loop_model(sc0, sc0.make_controller(), None)
        unc = constraints.uncertainty
        self.guards = unc.search_cases(sc0.vehicle) if unc is not None else []

    def controllers(self, options: dict[str, Any]) -> list[Any]:
        """The candidate's controller in each experiment (ValueError: cannot be made)."""
        return [replace(sc, controller_options=options).make_controller()
                for sc, _ in self.exps]

    def margins(self, controller: Any) -> dict[str, Margins]:
        """The margins of every loop of ``controller`` on the robust loop model of the first
        experiment.
        """
        sc = self.exps[0][0]
        return px4_margins(controller, robust_loop_model(sc, controller, self.c))

    def __call__(self, options: Sequence[dict[str, Any]]
                 ) -> list[tuple[float, float, dict[str, float]]]:
        """Per options: (penalised value, criterion sum, violations)."""
        c = self.c
        n = len(options)
        out: list[tuple[float, float, dict[str, float]] | None] = [None] * n
        ctrls: dict[int, list[Any]] = {}
        viol: dict[int, dict[str, float]] = {}
        for i, opts in enumerate(options):
            try:
                ctrls[i] = self.controllers(opts)
            except ValueError as exc:  # a design that cannot be made
                out[i] = (_FAILED, math.nan, {f"design ({exc})": math.inf})
                continue
            viol[i] = {}
            if c.frequency:
                model = robust_loop_model(self.exps[0][0], ctrls[i][0], c)
                for loop, m in px4_margins(ctrls[i][0], model).items():
                    for k, v in _margin_violations(m, c, loop_period(loop, model)).items():
                        viol[i][f"{loop} {k}"] = v
        per_exp: dict[int, list[float]] = {i: [] for i in ctrls}
        raw = {i: 0.0 for i in ctrls}
        failed: set[int] = set()
        for e, (sc, steps) in enumerate(self.exps):
            idx = [i for i in ctrls if i not in failed]
            members = [BatchMember(sc.vehicle, ctrls[i][e], sc.references, sc.x0,
                                   sc.disturbances) for i in idx]
            self.n_simulations += len(members)
            lower, upper = input_range(sc.vehicle, sc.frame)
            for i, f in zip(idx, _fly(members, sc.frame, sc.config, self.batch)):
                if not f.completed:
                    out[i] = (_FAILED, math.nan, {f"run '{sc.name}' {f.status}": math.inf})
                    failed.add(i)
                    continue
                t, r, flown = channel_scores(f.metrics, sc.name, steps, self.criterion,
                                             c.max_overshoot, cap=True)
                per_exp[i].append(t)
                raw[i] += r
                viol[i].update(flown)
                if c.actuator_limits:
                    beyond = np.maximum(f.peak - upper, 0.0)
                    excess = float(np.max(beyond / (upper - lower))) + f.saturation
                    if excess > 0:
                        viol[i][f"{sc.name} rotor limits"] = excess
        for i in failed:
            ctrls.pop(i)
        total = self._guard(ctrls, per_exp, viol)
        for i in ctrls:
            out[i] = (total[i] + sum(_violation(v) for v in viol[i].values()), raw[i], viol[i])
        return [o for o in out if o is not None]

    def _guard(self, ctrls: dict[int, list[Any]], per_exp: dict[int, list[float]],
               viol: dict[int, dict[str, float]]) -> dict[int, float]:
        """The uncertainty set's extremes, flown by the candidates that meet every nominal
        constraint (as the PID tuner's ``_Evaluator._guard``): each candidate's criterion,
        summed over the experiments (each the worst over the nominal plant and the extremes),
        with the penalties; what the extremes violate added to ``viol``.
        """
        unc = self.c.uncertainty
        total = {i: float(sum(per_exp[i])) for i in ctrls}
        if not self.guards or unc is None:
            return total
        ok = [i for i in ctrls if not viol[i]]
        for i in ctrls:
            if i not in ok:
                total[i] += len(self.guards) * _violation(1.0)
                viol[i]["uncertainty set"] = math.inf
        worst: dict[tuple[int, int], float] = {}
        penalty: dict[int, float] = {}
        for e, (sc, steps) in enumerate(self.exps):
            members, keys = [], []
            for i in ok:
                for uc in self.guards:
                    dist = sc.disturbances
                    if uc.extra_delay:
                        dist = replace(dist, control_delay=dist.control_delay + uc.extra_delay)
                    members.append(BatchMember(uc.vehicle, ctrls[i][e], sc.references, sc.x0,
                                               dist, sc.vehicle))
                    keys.append((i, uc.name))
            self.n_simulations += len(members)
            for (i, name), f in zip(keys, _fly(members, sc.frame, unc.config(sc.config),
                                               self.batch)):
                if not f.completed:
                    v = {f"{name}: run '{sc.name}'": 1.0}
                    value = math.nan
                else:
                    value, _, v = channel_scores(f.metrics, sc.name, steps, self.criterion,
                                                 unc.max_overshoot, cap=True, tag=f"{name}: ")
                if math.isfinite(value):
                    worst[i, e] = max(worst.get((i, e), 0.0), value)
                if v:  # one extreme counts at most _violation(1.0)
                    penalty[i] = penalty.get(i, 0.0) + _violation(min(sum(v.values()), 1.0))
                    viol[i].update(v)
        for i in ok:  # robust performance: each experiment's worst plant
            total[i] = sum(max(t, worst.get((i, e), 0.0)) for e, t in enumerate(per_exp[i]))
            total[i] += penalty.get(i, 0.0)
        return total
