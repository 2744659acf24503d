"""Optimisation-based PID tuning on simulated step responses of the nonlinear model.

For each loop to tune, the loop's step experiment (all loops active, as in the
thesis's experiments) is simulated with the compiled simulator, and a criterion
of the response is minimised over ``(kp, ki, kd)`` (searched in log space):

* ``itae`` (default), ``iae``, ``ise`` - integrals of the error normalised by
  the step size; ``settling`` - the 2 % settling time;
* subject to: overshoot at most ``max_overshoot`` percent; the peak command
  within what the rotors can deliver (``actuator_limits``); the loop stable
  (the run completes, and the sampled linear loop has all poles inside the unit
  circle); the response settled (2 %) before the end of the run. A violated
  constraint adds a penalty larger than any feasible value.

The search is scipy's differential evolution (global, seeded: the same seed
gives the same gains), then a Nelder-Mead polish from the best point. Loops are
tuned one after the other (``joint=False``, the default: single-axis steps are
decoupled), or all at once in one search (``joint=True``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import differential_evolution, minimize

from ..controllers.cascade import CascadeGains
from ..controllers.pid import PIDGains
from ..metrics import step_metrics
from ..mixer import input_range
from ..sim import ReferenceSchedule, SimConfig, simulate_loop
from ..vehicle import Vehicle
from .loops import DEFAULT_STEP, TUNABLE_LOOPS, loop_gain, sampled_loop_poles

__all__ = ["CRITERIA", "LoopExperiment", "OptimizeResult", "optimize_gains", "evaluate",
           "default_experiment"]

#: Criteria that can be minimised.
CRITERIA = ("itae", "iae", "ise", "settling")
# Penalties, in order: an unstable loop or a failed run is worse than any constraint
# violation, which is worse than any feasible value. Violations are capped so that the
# order holds.
_PENALTY = 1e6
_FAILED = 1e11
_UNSTABLE = 1e12


def _violation(excess: float) -> float:
    return _PENALTY * (1.0 + min(max(excess, 0.0), 1e3))


@dataclass(frozen=True)
class LoopExperiment:
    """The step experiment that scores one loop."""

    loop: str
    references: ReferenceSchedule
    step: float
    x0: np.ndarray
    config: SimConfig


@dataclass
class OptimizeResult:
    """Tuned gains with what it took to find them."""

    gains: CascadeGains
    start: CascadeGains
    loops: tuple[str, ...]
    criterion: str
    values: dict[str, tuple[float, float]]  # loop -> (start, tuned) criterion values
    n_simulations: int
    seconds: float
    seed: int
    notes: list[str] = field(default_factory=list)


def default_experiment(loop: str, config: SimConfig, x0: np.ndarray | None = None
                       ) -> LoopExperiment:
    """A single step of ``DEFAULT_STEP[loop]`` at t = 0 from hover."""
    x0 = np.zeros(12) if x0 is None else x0
    channel = TUNABLE_LOOPS[loop][2]
    col = TUNABLE_LOOPS[loop][0]
    size = DEFAULT_STEP[loop]
    refs = ReferenceSchedule(
        initial=(x0[0], x0[2], x0[4], x0[6], x0[8], x0[10]),
        steps={channel: [(0.0, float(x0[col]) + size)]},
    )
    return LoopExperiment(loop, refs, size, x0, config)


def evaluate(
    vehicle: Vehicle,
    frame: str,
    gains: CascadeGains,
    exp: LoopExperiment,
    criterion: str = "itae",
    max_overshoot: float | None = 10.0,
    actuator_limits: bool = True,
) -> tuple[float, dict[str, Any]]:
    """Criterion value (with penalties) of one loop's experiment, and its details."""
    loop = exp.loop
    info: dict[str, Any] = {}
    poles = sampled_loop_poles(vehicle, loop, gains.loop(loop), frame)
    if not np.all(np.abs(poles) < 1.0):
        return _UNSTABLE, {"reason": "unstable sampled loop"}
    res = simulate_loop(vehicle, gains, exp.references, frame=frame, config=exp.config,
                        x0=exp.x0)
    if not res.ok:
        return _FAILED, {"reason": res.message}
    col, inp, _ = TUNABLE_LOOPS[loop]
    y = res.x[:, col]
    ref = float(res.reference[-1, {"z": 2, "roll": 3, "pitch": 4, "yaw": 5}[loop]])
    m = step_metrics(res.t, y, ref, initial=float(y[0]))
    scale = abs(exp.step)
    value = {"itae": m.itae / scale, "iae": m.iae / scale, "ise": m.ise / scale**2,
             "settling": m.settling_time_2pct}[criterion]
    if math.isnan(value):
        value = _PENALTY
    penalty = 0.0
    if math.isnan(m.settling_time_2pct):  # a loop that has not settled is not tuned
        penalty += _violation(abs(m.steady_state_error) / scale)
    if max_overshoot is not None and m.overshoot_pct > max_overshoot:
        penalty += _violation((m.overshoot_pct - max_overshoot) / 100)
    if actuator_limits:
        lower, upper = input_range(vehicle, frame)
        cmd = res.u_cmd[:, inp]
        hi, lo = float(cmd.max()), float(cmd.min())
        span = upper[inp] - lower[inp]
        excess = max(hi - upper[inp], lower[inp] - lo, 0.0) / span
        if excess > 0:
            penalty += _violation(excess)
        info["command_range"] = (lo, hi)
        info["rotor_range"] = (float(lower[inp]), float(upper[inp]))
    info.update({"metrics": m, "value": value})
    return value + penalty, info


def _with_loop(gains: CascadeGains, loop: str, kp: float, ki: float, kd: float) -> CascadeGains:
    return gains.replace(**{loop: gains.loop(loop).with_gains(kp, ki, kd)})


def _bounds(vehicle: Vehicle, loop: str, frame: str, base: PIDGains) -> list[tuple[float, float]]:
    """log10 bounds for (|kp|, |ki|, |kd|) around natural scales of the loop."""
    k = abs(loop_gain(vehicle, loop, frame))
    # closed-loop bandwidths from 0.3 to 60 rad/s: kp ~ w^2/k, kd ~ 2w/k
    kp_lo, kp_hi = 0.3**2 / k, 60.0**2 / k
    kd_lo, kd_hi = 2 * 0.3 / k, 2 * 60.0 / k
    ki_lo, ki_hi = 1e-4 * kp_hi, 0.5 * kp_hi
    return [(math.log10(kp_lo), math.log10(kp_hi)), (math.log10(ki_lo), math.log10(ki_hi)),
            (math.log10(kd_lo), math.log10(kd_hi))]


class _Search:
    """The objective of one search (a group of loops), with the progress report."""

    def __init__(self, objective, group, base, progress, maxiter) -> None:
        self.objective = objective
        self.group = group
        self.base = base
        self.progress = progress
        self.maxiter = maxiter
        self.label = ",".join(group)
        self.best = math.inf
        self.gen = 0

    def __call__(self, vec: np.ndarray) -> float:
        v = self.objective(vec, self.group, self.base)
        self.best = min(self.best, v)
        return v

    def generation(self, xk: np.ndarray, convergence: float = 0.0) -> None:
        self.gen += 1
        if self.progress is not None:
            self.progress(self.label, self.gen, self.maxiter, self.best)


def optimize_gains(
    vehicle: Vehicle,
    start: CascadeGains,
    experiments: dict[str, LoopExperiment],
    *,
    frame: str = "ENU",
    criterion: str = "itae",
    max_overshoot: float | None = 10.0,
    actuator_limits: bool = True,
    seed: int = 0,
    maxiter: int = 25,
    popsize: int = 10,
    joint: bool = False,
    progress: Callable[[str, int, int, float], None] | None = None,
) -> OptimizeResult:
    """Tune the loops in ``experiments`` (``loop -> LoopExperiment``) from ``start``.

    ``progress(loop, generation, maxiter, best)`` is called after each generation.
    """
    if criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r}; criteria: {', '.join(CRITERIA)}")
    if max_overshoot is not None and not max_overshoot >= 0:
        raise ValueError(f"max_overshoot must be >= 0 percent, got {max_overshoot!r}")
    loops = tuple(experiments)
    for loop in loops:
        if loop not in TUNABLE_LOOPS:
            raise ValueError(f"cannot tune loop {loop!r}; tunable: {', '.join(TUNABLE_LOOPS)}")
        if loop not in start.loops:
            raise ValueError(f"loop {loop!r} is not active in the scenario")
    signs = {lp: math.copysign(1.0, loop_gain(vehicle, lp, frame)) for lp in loops}
    count = [0]
    t0 = time.perf_counter()

    def gains_from(vec: np.ndarray, group: tuple[str, ...], base: CascadeGains) -> CascadeGains:
        g = base
        for i, lp in enumerate(group):
            kp, ki, kd = (signs[lp] * 10.0 ** vec[3 * i + j] for j in range(3))
            if vec[3 * i + 1] < ki_floor[lp]:
                ki = 0.0  # the lowest half-decade of the range means "no integral action"
            g = _with_loop(g, lp, kp, ki, kd)
        return g

    def objective(vec: np.ndarray, group: tuple[str, ...], base: CascadeGains) -> float:
        g = gains_from(vec, group, base)
        total = 0.0
        for lp in group:
            count[0] += 1
            total += evaluate(vehicle, frame, g, experiments[lp], criterion, max_overshoot,
                              actuator_limits)[0]
        return total

    ki_floor = {lp: _bounds(vehicle, lp, frame, start.loop(lp))[1][0] + 0.5 for lp in loops}
    groups = [loops] if joint else [(lp,) for lp in loops]
    current = start
    notes = []
    for group in groups:
        bounds = []
        for lp in group:
            bounds += _bounds(vehicle, lp, frame, start.loop(lp))
        search = _Search(objective, group, current, progress, maxiter)
        de = differential_evolution(search, bounds, seed=seed, maxiter=maxiter,
                                    popsize=popsize, tol=1e-6, polish=False,
                                    callback=search.generation, init="sobol")
        local = minimize(search, de.x, method="Nelder-Mead", bounds=bounds,
                         options={"xatol": 1e-3, "fatol": 1e-6, "maxfev": 150 * len(group)})
        label = search.label
        best = local.x if local.fun <= de.fun else de.x
        best_value = min(local.fun, de.fun)
        if best_value >= _FAILED:
            notes.append(f"{label}: every candidate was unstable or failed; the start gains "
                         "are kept")
            continue
        if best_value >= _PENALTY:
            hint = ""
            if actuator_limits and any(start.loop(lp).c != 0 for lp in group):
                hint = ("; with the derivative on the error (c = 1) the set-point step kicks "
                        "the command through D: try the derivative on the measurement (c = 0)")
            notes.append(f"{label}: no gains met every constraint, so the start gains are kept "
                         f"(relax the overshoot or actuator limits{hint})")
            continue
        current = gains_from(best, group, current)
    values = {}
    for lp in loops:
        v0 = evaluate(vehicle, frame, start, experiments[lp], criterion, max_overshoot,
                      actuator_limits)[0]
        v1 = evaluate(vehicle, frame, current, experiments[lp], criterion, max_overshoot,
                      actuator_limits)[0]
        values[lp] = (v0, v1)
    return OptimizeResult(current, start, loops, criterion, values, count[0],
                          time.perf_counter() - t0, seed, notes)
