"""The tuner for the other built-in controllers: LQR/LQG weights and nonlinear gains.

The same search as the PID tuner (:mod:`quadlab.tuning.optimize`: differential
evolution from a Sobol population that contains the start, then a compass polish,
seeded), over each controller's natural parameters in log space (:data:`KNOBS`):

* ``lqr``, ``lqg``: the maxima of Bryson's rule, ``Q_ii = 1/x_i,max^2``,
  ``R_jj = 1/u_j,max^2``, grouped by physical meaning (horizontal position, altitude,
  velocities, tilt, heading, angular rates, integrators, thrust, roll/pitch torques, yaw
  torque); the result is written as the diagonals ``Q`` and ``R``;
* ``fl``: attitude and altitude bandwidths, damping, position bandwidth;
* ``backstepping``: ``c1`` and ``c2`` for attitude, yaw and altitude;
* ``smc``: ``lam``, ``k`` and ``eta`` for attitude, yaw and altitude (the boundary layer
  ``phi`` is kept);
* ``se3``: position and attitude bandwidths and dampings;
* ``px4``: PX4's parameters (roll = pitch rate P, I, D and attitude P, the velocity and
  position P gains), each inside PX4's range; written as a ``.params`` file.

The score is over the scenario's experiments: for every reference channel the controller
tracks (x, y, z and heading with a position loop; roll, pitch, z and heading without)
and that steps in an experiment, the criterion of that response normalised by the step
(ITAE by default), summed; each such response must meet the overshoot limit and settle,
every run must complete, and with ``actuator_limits`` no rotor may be asked beyond its
range. These controllers run one simulation at a time; the margins of the PID tuner do not
apply to them. ``px4`` has the PID tuner's constraints in full (the margins of every loop of
PX4's cascade, the uncertainty set's extremes: :mod:`quadlab.tuning.px4tune`), each
population flown as compiled batches. MPC is not tuned (a QP per step makes a search too
slow).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import differential_evolution

from ..config.scenarios import Scenario
from ..controllers.base import loop_of_channel
from ..controllers.lqr import DEFAULT_INPUT_MAX, DEFAULT_INTEGRAL_MAX, DEFAULT_STATE_MAX
from ..mixer import input_range
from ..simulation.single import simulate
from .optimize import (
    _FAILED,
    CRITERIA,
    Constraints,
    _violation,
    channel_scores,
    sobol_population,
)

__all__ = ["KNOBS", "TUNABLE_CONTROLLERS", "ControllerTuneResult", "tune_controller",
           "tracked_channels", "controller_options_toml"]



@dataclass(frozen=True)
class Knob:
    """One searched parameter: its default and bounds (searched in log10)."""

    name: str
    default: float
    lo: float
    hi: float


def _around(name: str, default: float, span: float = 10.0) -> Knob:
    return Knob(name, default, default / span, default * span)


_S = DEFAULT_STATE_MAX
_LQR = (
    _around("position_max", _S[0]), _around("altitude_max", _S[4]),
    _around("velocity_max", _S[1]), _around("tilt_max", _S[6]), _around("heading_max", _S[10]),
    _around("rate_max", _S[7]), _around("integral_max", DEFAULT_INTEGRAL_MAX[0]),
    _around("thrust_max", DEFAULT_INPUT_MAX[0]), _around("torque_max", DEFAULT_INPUT_MAX[1]),
    _around("yaw_torque_max", DEFAULT_INPUT_MAX[3]),
)
#: controller -> its searched parameters.
KNOBS: dict[str, tuple[Knob, ...]] = {
    "lqr": _LQR,
    "lqg": _LQR,
    "fl": (Knob("attitude_bandwidth", 12.0, 1.0, 60.0), Knob("altitude_bandwidth", 3.0, 0.3, 20.0),
           Knob("damping", 0.9, 0.3, 3.0), Knob("position_bandwidth", 1.0, 0.1, 5.0)),
    "backstepping": (Knob("c1_attitude", 10.0, 0.3, 100.0), Knob("c1_yaw", 10.0, 0.3, 100.0),
                     Knob("c1_altitude", 2.5, 0.1, 50.0), Knob("c2_attitude", 12.0, 0.3, 100.0),
                     Knob("c2_yaw", 12.0, 0.3, 100.0), Knob("c2_altitude", 3.0, 0.1, 50.0),
                     Knob("position_bandwidth", 1.0, 0.1, 5.0)),
    "smc": (Knob("lam_attitude", 8.0, 0.3, 60.0), Knob("lam_yaw", 8.0, 0.3, 60.0),
            Knob("lam_altitude", 2.0, 0.1, 30.0), Knob("k_attitude", 5.0, 0.1, 60.0),
            Knob("k_yaw", 5.0, 0.1, 60.0), Knob("k_altitude", 2.0, 0.1, 30.0),
            Knob("eta_attitude", 10.0, 0.1, 100.0), Knob("eta_yaw", 10.0, 0.1, 100.0),
            Knob("eta_altitude", 3.0, 0.1, 50.0), Knob("position_bandwidth", 1.0, 0.1, 5.0)),
    "se3": (Knob("position_bandwidth", 2.0, 0.2, 10.0), Knob("attitude_bandwidth", 15.0, 2.0, 80.0),
            Knob("damping", 0.9, 0.3, 3.0), Knob("attitude_damping", 0.8, 0.3, 3.0)),
    # PX4's parameters, searched inside PX4's ranges (an unbounded I: within 0.02..2);
    # roll and pitch share their values
    "px4": (Knob("MC_ROLLRATE_P", 0.15, 0.01, 0.5), Knob("MC_ROLLRATE_I", 0.2, 0.02, 2.0),
            Knob("MC_ROLLRATE_D", 0.003, 0.0001, 0.01), Knob("MC_ROLL_P", 6.5, 1.0, 12.0),
            Knob("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0), Knob("MPC_XY_P", 0.95, 0.1, 2.0),
            Knob("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0), Knob("MPC_Z_P", 1.0, 0.1, 1.5)),
}
#: Controllers this tuner handles (the PID cascade has its own, MPC none).
TUNABLE_CONTROLLERS = tuple(KNOBS)


def _knob_values(knobs: Sequence[Knob], x: NDArray[np.float64]) -> dict[str, float]:
    """Knob name -> value of the log10 decision vector ``x``, inside each knob's bounds:
    ``10 ** log10(hi)`` can exceed ``hi`` by an ulp (12.000000000000002), which PX4's range
    check refuses.
    """
    return {k.name: min(max(float(10.0 ** xi), k.lo), k.hi) for k, xi in zip(knobs, x)}


def _options(kind: str, values: dict[str, float], base: dict[str, Any]) -> dict[str, Any]:
    """The controller options for knob values (merged over the scenario's options)."""
    out = dict(base)
    v = values
    if kind in ("lqr", "lqg"):
        integral = bool(base.get("integral", True))
        state = [v["position_max"], v["velocity_max"], v["position_max"], v["velocity_max"],
                 v["altitude_max"], v["velocity_max"], v["tilt_max"], v["rate_max"],
                 v["tilt_max"], v["rate_max"], v["heading_max"], v["rate_max"]]
        if integral:
            state += [v["integral_max"], v["integral_max"]]
        inputs = [v["thrust_max"], v["torque_max"], v["torque_max"], v["yaw_torque_max"]]
        out["Q"] = [1.0 / s**2 for s in state]
        out["R"] = [1.0 / u**2 for u in inputs]
    elif kind == "backstepping":
        out["c1"] = (v["c1_attitude"], v["c1_attitude"], v["c1_yaw"], v["c1_altitude"])
        out["c2"] = (v["c2_attitude"], v["c2_attitude"], v["c2_yaw"], v["c2_altitude"])
    elif kind == "smc":
        for p in ("lam", "k", "eta"):
            out[p] = (v[f"{p}_attitude"], v[f"{p}_attitude"], v[f"{p}_yaw"], v[f"{p}_altitude"])
    elif kind == "px4":  # the knobs are PX4 parameters; pitch takes roll's
        params = dict(base.get("params") or {})
        params.update(v)
        for name in ("RATE_P", "RATE_I", "RATE_D", "_P"):
            params[f"MC_PITCH{name}"] = v[f"MC_ROLL{name}"]
        out["params"] = params
    else:  # fl, se3: the knobs are the options
        out.update(v)
    if kind in ("fl", "backstepping", "smc") and not out.get("position", True):
        out.pop("position_bandwidth", None)
    elif kind in ("backstepping", "smc"):
        out["position_bandwidth"] = v["position_bandwidth"]
    return out


def _uses_position(kind: str, options: dict[str, Any]) -> bool:
    if kind == "px4":
        return options.get("mode", "position") == "position"
    return kind in ("lqr", "lqg", "se3") or bool(options.get("position", True))


def tracked_channels(kind: str, options: dict[str, Any]) -> tuple[str, ...]:
    """Reference channels the controller follows: position and heading with an outer
    position loop (its roll/pitch references are its own), else attitude and altitude.
    """
    if _uses_position(kind, options):
        return ("x", "y", "z", "psi")
    return ("z", "phi", "theta", "psi")


@dataclass
class ControllerTuneResult:
    """What :func:`tune_controller` found."""

    kind: str
    start: dict[str, Any]
    options: dict[str, Any]
    knobs: dict[str, float]
    experiments: list[Scenario]
    criterion: str
    score: tuple[float, float]  # (start, tuned) criterion sums, feasible or not
    feasible: bool
    violations: dict[str, float]
    n_simulations: int
    seconds: float
    notes: list[str] = field(default_factory=list)
    #: px4: the tuned parameters' margins per loop of the cascade (the loop model the
    #: constraints apply to, ``loop_model``), None for the other controllers
    margins: dict[str, Any] | None = None
    loop_model: str = ""


def _steps(sc: Scenario, channels: Sequence[str]) -> dict[str, float]:
    """Channel -> step size, for the tracked channels that step in this experiment."""
    out = {}
    for ch in channels:
        steps = sc.references.steps.get(ch)
        if steps:
            size = steps[-1][1] - sc.x0[loop_of_channel(ch).state]
            if size != 0:
                out[ch] = float(size)
    return out


def tune_controller(
    scenarios: Sequence[Scenario],
    kind: str | None = None,
    *,
    criterion: str = "itae",
    constraints: Constraints | None = None,
    seed: int = 0,
    maxiter: int = 12,
    population: int = 16,
    polish: bool = True,
    batch: bool = True,
    progress: Callable[[str, int, int, dict[str, float], bool], None] | None = None,
) -> ControllerTuneResult:
    """Tune the parameters (:data:`KNOBS`) of controller ``kind`` (default: the scenario's)
    on the experiments of ``scenarios``.

    For ``px4`` the constraints are the PID tuner's in full (:mod:`quadlab.tuning.px4tune`:
    the margins of every loop of PX4's cascade, the uncertainty set's extremes), each
    population flown as compiled batches (``batch=False``: one simulation at a time, the
    same numbers), the polish a compass search of batches.

    ``progress(kind, generation, maxiter, {"score": best}, feasible)`` reports the best
    criterion sum, the value the final report prints.
    """
    if not scenarios:
        raise ValueError("no scenario to tune")
    kind = kind or scenarios[0].controller_type
    if kind not in KNOBS:
        raise ValueError(f"cannot tune controller {kind!r} with this tuner; tunable: "
                         f"{', '.join(TUNABLE_CONTROLLERS)} (the PID cascade: quadlab.tuning."
                         "tune; MPC is not tuned: one QP per step makes a search too slow)")
    if criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r}; criteria: {', '.join(CRITERIA)}")
    c = constraints or Constraints()
    notes = []
    if c.frequency and kind != "px4":  # margins of a PID loop on k/s^2: they do not apply
        default = Constraints()
        if (c.min_gain_margin_db, c.min_phase_margin_deg, c.min_delay_margin_s,
                c.max_sensitivity) != (default.min_gain_margin_db, default.min_phase_margin_deg,
                                       default.min_delay_margin_s, default.max_sensitivity):
            notes.append("the margin and sensitivity constraints apply to the PID loops only "
                         f"and are not used for '{kind}'")
        c = replace(c, min_gain_margin_db=None, min_phase_margin_deg=None,
                    min_delay_margin_s=None, max_sensitivity=None, min_delay_margin_periods=None)
    base_opts = dict(scenarios[0].controller_options) if \
        scenarios[0].controller_type == kind else {}
    channels = tracked_channels(kind, base_opts)
    exps = []
    for sc in scenarios:
        if sc.frame != scenarios[0].frame:
            continue
        st = _steps(sc, channels)
        if not st:
            notes.append(f"experiment '{sc.name}' is skipped: '{kind}' does not follow the "
                         f"references it steps (it follows {', '.join(channels)})")
            continue
        exps.append((replace(sc, controller_type=kind, controller_options=base_opts), st))
    if not exps:
        raise ValueError(f"no experiment steps a reference that '{kind}' follows "
                         f"({', '.join(channels)})")
    knobs = KNOBS[kind]
    if kind in ("fl", "backstepping", "smc") and not _uses_position(kind, base_opts):
        knobs = tuple(k for k in knobs if k.name != "position_bandwidth")
    lo = np.log10([k.lo for k in knobs])
    hi = np.log10([k.hi for k in knobs])
    count = [0]
    best = {"value": math.inf, "score": math.nan, "feasible": False}

    def score(opts: dict[str, Any]) -> tuple[float, float, dict[str, float]]:
        total = 0.0
        raw_total = 0.0
        viol: dict[str, float] = {}
        for sc, st in exps:
            count[0] += 1
            try:
                res = simulate(replace(sc, controller_options=opts))
            except (ValueError, np.linalg.LinAlgError) as exc:  # a design that cannot be made
                return _FAILED, math.nan, {f"design ({exc})": math.inf}
            if not res.ok:
                return _FAILED, math.nan, {f"run '{sc.name}' {res.status.value}": math.inf}
            mets = res.metrics()
            flown, raw, v = channel_scores(
                {loop_of_channel(ch).name: asdict(mets[loop_of_channel(ch).name]) for ch in st},
                sc.name, st, criterion, c.max_overshoot)
            total += flown
            raw_total += raw
            viol.update(v)
            if c.actuator_limits:
                lower, upper = input_range(sc.vehicle, sc.frame)
                beyond = (np.maximum(res.u_cmd.max(axis=0) - upper, 0.0)
                          + np.maximum(lower - res.u_cmd.min(axis=0), 0.0))
                excess = float(np.max(beyond / (upper - lower))) + res.saturation_fraction()
                if excess > 0:
                    viol[f"{sc.name} rotor limits"] = excess
        return total + sum(_violation(v) for v in viol.values()), raw_total, viol

    def knob_values(x: NDArray[np.float64]) -> dict[str, float]:
        return _knob_values(knobs, x)

    if kind == "px4":
        from .px4tune import PX4Scorer

        scorer = PX4Scorer(exps, criterion, c, batch)

        def score(opts: dict[str, Any]) -> tuple[float, float, dict[str, float]]:
            return scorer([opts])[0]

    def objective(x: NDArray[np.float64]) -> float:
        value, raw, viol = score(_options(kind, knob_values(x), base_opts))
        if value < best["value"]:
            best.update(value=value, score=raw, feasible=not viol)
        return value

    def objectives(X: NDArray[np.float64]) -> NDArray[np.float64]:
        """The objective of each row of ``X``, scored together (px4: batches)."""
        scored = scorer([_options(kind, knob_values(x), base_opts) for x in X])
        for value, raw, viol in scored:
            if value < best["value"]:
                best.update(value=value, score=raw, feasible=not viol)
        return np.array([v for v, _, _ in scored])

    gen = [0]

    def callback(intermediate_result: Any = None) -> None:
        gen[0] += 1
        if progress is not None:
            progress(kind, gen[0], maxiter, {"score": best["score"]}, bool(best["feasible"]))

    t0 = time.perf_counter()
    start_x = np.clip(np.log10([k.default for k in knobs]), lo, hi)
    start_value, start_raw, _ = score(_options(kind, knob_values(start_x), base_opts))
    init = lo + sobol_population(len(knobs), population, seed) * (hi - lo)
    init[0] = start_x
    if kind == "px4":  # each population one batch per experiment
        de = differential_evolution(lambda xT: objectives(np.atleast_2d(xT.T)),
                                    list(zip(lo, hi)), seed=seed, maxiter=maxiter, tol=1e-6,
                                    polish=False, callback=callback, init=init,
                                    vectorized=True, updating="deferred")
    else:
        de = differential_evolution(objective, list(zip(lo, hi)), seed=seed, maxiter=maxiter,
                                    tol=1e-6, polish=False, callback=callback, init=init,
                                    updating="deferred")
    x, fx = np.asarray(de.x, dtype=float), float(de.fun)
    if polish and kind == "px4":  # the PID tuner's compass search, its steps batches
        from .optimize import _compass, _Var

        search = SimpleNamespace(variables=[_Var(kind, k.name, a, b)
                                            for k, a, b in zip(knobs, lo, hi)],
                                 values=objectives)
        x, fx = _compass(search, x, fx, max_iter=4)  # type: ignore[arg-type]
    elif polish:
        step = 0.05 * (hi - lo)
        for _ in range(4):
            improved = False
            for i in range(len(knobs)):
                for delta in (step[i], -step[i]):
                    y = x.copy()
                    y[i] = min(max(y[i] + delta, lo[i]), hi[i])
                    fy = objective(y)
                    if fy < fx - 1e-12 * abs(fx):
                        x, fx, improved = y, fy, True
            if not improved:
                step *= 0.5
    if start_value <= fx:
        x, fx = start_x, start_value
        notes.append("the search found nothing better than the start parameters, which are "
                     "kept")
    values = knob_values(x)
    options = _options(kind, values, base_opts)
    _, raw, viol = score(options)
    if progress is not None:
        progress(kind, maxiter, maxiter, {"score": raw}, not viol)
    if viol:
        notes.append(f"{kind}: no parameters met every constraint ({c.describe()}); the "
                     f"closest found violates: {', '.join(viol)}")
    margins, model = None, ""
    if kind == "px4":  # the margins of the loop model the constraints apply to
        from .px4loops import px4_margins
        from .px4tune import robust_loop_model

        tuned = scorer.controllers(options)[0]
        lm = robust_loop_model(exps[0][0], tuned, c if c.frequency else None)
        margins, model = px4_margins(tuned, lm), lm.describe()
        count[0] += scorer.n_simulations
    return ControllerTuneResult(kind, _options(kind, knob_values(start_x), base_opts), options,
                                values, [sc for sc, _ in exps], criterion, (start_raw, raw),
                                not viol, viol, count[0], time.perf_counter() - t0, notes,
                                margins, model)


def controller_options_toml(result: ControllerTuneResult, header: str) -> str:
    """A file that ``quadlab simulate --gains`` reads: ``[controller] type`` and
    ``[controller.options]`` with the tuned options as plain TOML numbers.
    """
    from ..config.gains import toml_number

    lines = [f"# {line}" for line in header.splitlines()] + ["", "[controller]",
                                                               f'type = "{result.kind}"', "",
                                                               "[controller.options]"]
    for key, value in result.options.items():
        if isinstance(value, bool):
            lines.append(f"{key} = {'true' if value else 'false'}")
        elif isinstance(value, (list, tuple, np.ndarray)):
            lines.append(f"{key} = [{', '.join(toml_number(v) for v in value)}]")
        elif isinstance(value, (int, float, np.floating)):
            lines.append(f"{key} = {toml_number(value)}")
        else:
            raise ValueError(f"option {key!r} of type {type(value).__name__} has no TOML form "
                             "here")
    return "\n".join(lines) + "\n"
