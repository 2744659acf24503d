"""Run several controllers on the same vehicle, scenarios and metrics (cf. thesis Table 6.1).

Table 6.1 of the thesis compares settling times and overshoots reported by works that
used different vehicles, steps and criteria. :func:`run_comparison` runs every
controller on the same cases and measures them the same way:

* per stepped axis: 2 % settling time and overshoot (:func:`quadlab.metrics.step_metrics`);
* RMS and maximum position error against the reference (against the trajectory for a
  trajectory case);
* control effort: the integral of the squared rotor-speed deviation from hover,
  ``sum_i int (w_i - w_hover)^2 dt`` (rad^2/s);
* time with a rotor saturated (or beyond its limits with ideal actuators), s;
* chattering: the total variation of the commands ``sum_k |U[k+1] - U[k]|`` (U2..U4 in N
  and N m, summed);
* compute time per control step (wall time of the run divided by its control steps; the
  PID cascade runs compiled, the others are Python laws over compiled physics).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..config.scenarios import Scenario
from ..controllers import BUILTIN, REGISTRY
from ..controllers.base import LOOP_TABLE, Controller
from ..controllers.cascade import CascadeGains, thesis_gains
from ..errors import InputError
from ..metrics import step_metrics, total_variation
from ..simulation import Disturbances, ReferenceSchedule, SimConfig, SimResult, simulate_loop
from ..simulation.trajectory import Circle, Trajectory, tracking_metrics
from ..vehicle import Vehicle

__all__ = ["Case", "default_cases", "cases_from_scenarios", "run_comparison", "CONTROLLERS",
           "COMPARED_LOOPS", "RETUNED", "retuned_pid"]

#: Controllers ``--controllers`` accepts.
CONTROLLERS = tuple(BUILTIN)
#: the loops whose step metrics a comparison reports (rows of the one loop table)
COMPARED_LOOPS = {name: LOOP_TABLE[name] for name in ("x", "y", "z", "yaw")}


@dataclass(frozen=True)
class Case:
    """One comparison case: the plant, the references and what disturbs them."""

    name: str
    vehicle: Vehicle
    model: Vehicle
    frame: str = "ENU"
    references: ReferenceSchedule = field(default_factory=ReferenceSchedule)
    x0: Any = None
    config: SimConfig = field(default_factory=lambda: SimConfig(duration=10.0))
    disturbances: Disturbances = field(default_factory=Disturbances)
    trajectory: Trajectory | None = None
    pid: CascadeGains | None = None
    description: str = ""


def default_cases(vehicle: Vehicle, frame: str = "ENU") -> list[Case]:
    """The thesis steps (z, yaw, the position flight), a circle, a gust, a mass mismatch.

    All on ``vehicle``; the mismatch case flies a plant 20 % heavier than the model.
    """
    up = 1.0 if frame == "ENU" else -1.0
    cfg = SimConfig(duration=10.0)
    circle = Circle(radius=1.0, period=10.0, z=up, ramp=3.0)
    x0c = np.zeros(12)
    x0c[[0, 4]] = [1.0, up]
    x0h = np.zeros(12)
    x0h[4] = up
    hold = ReferenceSchedule(initial=(0.0, 0.0, up, 0.0, 0.0, 0.0))
    return [
        Case("z-step", vehicle, vehicle, frame, ReferenceSchedule(steps={"z": [(0.0, up)]}),
             config=cfg, description="thesis z step 0 -> 1 m"),
        Case("yaw-step", vehicle, vehicle, frame,
             ReferenceSchedule(steps={"psi": [(0.0, 0.1)]}), config=cfg,
             description="thesis yaw step 0 -> 0.1 rad"),
        Case("position", vehicle, vehicle, frame,
             ReferenceSchedule(steps={"x": [(0.0, 1.0)], "y": [(0.0, 1.0)], "z": [(0.0, up)]}),
             config=cfg, description="fly to (1, 1, 1) m"),
        Case("circle", vehicle, vehicle, frame, circle.schedule(20.0), x0c,
             SimConfig(duration=20.0), trajectory=circle,
             description="circle r = 1 m, 10 s per lap"),
        Case("gust", vehicle, vehicle, frame, hold, x0h, cfg,
             Disturbances(force_steps=((2.0, 2.0, 1.0, 0.0), (3.0, 0.0, 0.0, 0.0))),
             description="hover, 2 N x 1 N gust for 1 s at t = 2 s"),
        Case("mismatch", vehicle.replace(m=1.2 * vehicle.m), vehicle, frame,
             ReferenceSchedule(steps={"z": [(0.0, up)]}), config=cfg,
             description="z step with the plant 20 % heavier than the model"),
    ]


def cases_from_scenarios(scenarios: list[Scenario]) -> list[Case]:
    """One case per experiment of scenario files, as the scenario flies it: the PID runs
    the scenario's own gains and loops (a roll-step scenario keeps its position loops
    off, as under ``quadlab simulate``), with its references, trajectory, initial state,
    settings and disturbances.
    """
    return [Case(sc.name, sc.vehicle, sc.vehicle, sc.frame, sc.references, sc.x0, sc.config,
                 sc.disturbances, trajectory=sc.trajectory, pid=sc.controller,
                 description=sc.description) for sc in scenarios]


#: the controller name of the PID retuned on each case (``run_comparison(retune=True)``)
RETUNED = "pid-retuned"
#: the loops the retune tunes (as ``quadlab tune``); x and y keep the case's gains
RETUNED_LOOPS = ("z", "roll", "pitch", "yaw")


def retuned_pid(case: Case, cache: dict[str, CascadeGains] | None = None, *,
                seed: int = 0) -> CascadeGains:
    """The case's PID (as ``pid`` flies it) with z, roll, pitch and yaw tuned by the default
    ``quadlab tune`` (:func:`quadlab.tuning.optimize_gains`, every default: the same search,
    criterion and constraints) on the case's plant, controller model and disturbances: each
    loop's step from hover at the case's control and physics rates. The position loops keep
    their gains (``quadlab tune`` does not tune them). ``cache`` shares one tune among the
    cases with the same plant, model, disturbances, frame and rates.
    """
    from ..tuning import Case as TuneCase
    from ..tuning import default_experiment, optimize_gains

    base = _controller("pid", case)
    assert isinstance(base, CascadeGains)
    cfg = replace(case.config, duration=10.0)
    key = repr((case.vehicle, case.model, case.disturbances, case.frame, cfg.control_hz,
                cfg.physics_hz, cfg.actuators, base, seed))
    if cache is not None and key in cache:
        return cache[key]
    start = base.replace(loops=RETUNED_LOOPS)
    exps = {}
    for lp in RETUNED_LOOPS:
        exp = default_experiment(lp, cfg)
        exps[lp] = replace(exp, disturbances=case.disturbances)
    plant = None if case.vehicle == case.model else [
        TuneCase(case.vehicle, case.disturbances, case.model)]
    res = optimize_gains(case.model, start, exps, frame=case.frame, cases=plant, seed=seed)
    gains = res.gains.replace(loops=base.loops)
    if cache is not None:
        cache[key] = gains
    return gains


def _controller(name: str, case: Case) -> CascadeGains | Controller:
    if name == "pid":
        gains = case.pid or thesis_gains(case.frame).replace(
            loops=("x", "y", "z", "roll", "pitch", "yaw"))
        return gains
    if case.trajectory is not None and REGISTRY[name].feedforward:  # tracks with feed-forward
        return BUILTIN[name](case.model, case.frame, trajectory=case.trajectory)
    return BUILTIN[name](case.model, case.frame)


def _measure(name: str, case: Case, res: SimResult, wall: float) -> dict[str, Any]:
    row: dict[str, Any] = {"case": case.name, "controller": name, "status": res.status.value,
                           "message": res.message}
    p = res.x[:, [0, 2, 4]]
    if case.trajectory is not None:
        tm = tracking_metrics(res.t, p, res.x[:, 10], case.trajectory, skip=5.0)
        row["rms_position_error"] = tm["rms_position_error"]
        row["max_position_error"] = tm["max_position_error"]
    else:
        err = np.linalg.norm(p - res.reference[:, :3], axis=1)
        row["rms_position_error"] = float(np.sqrt(np.mean(err**2)))
        row["max_position_error"] = float(err.max())
    for axis, lp in COMPARED_LOOPS.items():
        r = res.reference[:, lp.reference]
        y = res.x[:, lp.state]
        if case.trajectory is None and np.any(r != y[0]):
            m = step_metrics(res.t, y, float(r[-1]), initial=float(y[0]))
            row[f"{axis}.settling_2pct"] = m.settling_time_2pct
            row[f"{axis}.overshoot_pct"] = m.overshoot_pct
    # an attitude step of the case's own references (a roll-step scenario): only the PID
    # cascade without its position loop flies roll and pitch set-points; the others
    # regulate the position and never see it, so their zero error must not read as tracking
    scheduled = case.references.steps
    attitude_step = any(scheduled.get(ch) for ch in ("phi", "theta"))
    flies_attitude = name in ("pid", RETUNED) and "x" not in getattr(case.pid, "loops", ("x",))
    if attitude_step and not flies_attitude:
        row["note"] = "ignores the case's roll/pitch reference (not tracked)"
    w_hover = case.vehicle.hover_rotor_speed
    row["effort"] = float(np.trapezoid(np.sum((res.w - w_hover) ** 2, axis=1), res.t))
    row["saturated_s"] = float(np.mean(res.saturated.any(axis=1)) * res.t[-1])
    row["chattering"] = float(np.sum(total_variation(res.u_cmd)[1:]))
    row["compute_us_per_step"] = 1e6 * wall / max(case.config.n_ctrl, 1)
    return row


def run_comparison(cases: list[Case], controllers: tuple[str, ...], *, retune: bool = False
                   ) -> tuple[list[dict[str, Any]], dict[tuple[str, str], SimResult]]:
    """Every controller on every case: rows of metrics and the results behind them.

    ``retune``: also fly :data:`RETUNED` (``"pid-retuned"``, right after ``pid``), the PID
    tuned on each case by :func:`retuned_pid`; it may also be named in ``controllers``.
    """
    controllers = tuple(controllers)
    if retune and RETUNED not in controllers:
        at = controllers.index("pid") + 1 if "pid" in controllers else len(controllers)
        controllers = controllers[:at] + (RETUNED,) + controllers[at:]
    unknown = [c for c in controllers if c not in BUILTIN and c != RETUNED]
    if unknown:
        raise InputError(f"unknown controller(s) {', '.join(unknown)}; available: "
                         f"{', '.join(CONTROLLERS)}")
    rows = []
    results = {}
    tuned: dict[str, CascadeGains] = {}
    for case in cases:
        for name in controllers:
            try:
                ctrl = (retuned_pid(case, tuned) if name == RETUNED
                        else _controller(name, case))
            except ImportError as exc:
                raise InputError(f"{name}: {exc}") from None
            # warm up (JIT loading, first-call costs) on one control period, then time
            simulate_loop(case.vehicle, ctrl, case.references, frame=case.frame,
                          config=replace(case.config, duration=1.0 / case.config.control_hz),
                          x0=case.x0, controller_vehicle=case.model, trajectory=case.trajectory)
            t0 = time.perf_counter()
            res = simulate_loop(case.vehicle, ctrl, case.references, frame=case.frame,
                                config=case.config, x0=case.x0, name=f"{case.name}-{name}",
                                disturbances=case.disturbances, controller_vehicle=case.model,
                                trajectory=case.trajectory)  # the PID's gains take it here
            wall = time.perf_counter() - t0
            res.position_loop = True
            rows.append(_measure(name, case, res, wall))
            results[(case.name, name)] = res
    return rows, results
