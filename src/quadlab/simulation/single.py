"""Fixed-step closed-loop simulation with a compiled (numba) core.

The physics is integrated at ``physics_hz`` (default 1 kHz) with RK4 (or RK2,
explicit Euler); the controller runs at ``control_hz`` (default 100 Hz) and its
command is held between control instants (zero-order hold). With the built-in
cascaded PID the whole loop runs compiled; a user's Python controller (any
object with ``reset()`` and ``step(t, x, reference)``) is called at the control
rate while the physics between control instants stays compiled. Such a controller may
return U1..U4, collective thrust + body rates (``ThrustRates``, tracked by an onboard rate
loop at the physics rate or at its ``rate_hz``) or rotor speeds (``RotorSpeeds``, mixed by
the one mixer): :mod:`quadlab.controllers.commands`, ``docs/controllers.md``.

Actuators: ``"ideal"`` applies ``U`` as commanded (the thesis's set-up); the
rotor speeds the mixer would need are still recorded, and ``saturated`` marks
where they exceed ``[w_min, w_max]``. ``"rotors"`` sends ``U`` through the
mixer, clips each rotor to its limits (``saturated`` then marks the clipped
rotors) and applies an optional first-order motor lag ``motor_tau`` (the rotor
speed follows its command exactly as ``w += (w_cmd - w)(1 - exp(-dt/tau))`` per
physics step, held over the step).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._args import describe, instance
from .._engine import layout
from .._engine import loop as core
from .._engine.control import kernel_of, pack_controller
from .._engine.layout import C_R, C_S, C_T, C_UA, C_UC, C_W, C_X, N_COLS
from ..controllers.base import Controller
from ..controllers.cascade import CascadeGains
from ..controllers.commands import (
    RateLoopGains,
    RateLoopState,
    RotorSpeeds,
    ThrustRates,
    rate_loop_step,
)
from ..errors import ArgumentTypeError, InputError
from ..estimation import Estimation
from ..faults import run_faults
from ..frames import check_frame, euler_rates_matrix, frame_signs
from ..limits import check_memory, single_run_bytes
from ..vehicle import Vehicle
from .inputs import INTEGRATORS, MODELS, Disturbances, ReferenceSchedule, SimConfig, initial_state
from .results import SimResult, outcome_message, status_of

if TYPE_CHECKING:  # annotations only (a scenario is read by quadlab.config)
    from ..config.scenarios import Scenario

_OK, _CTRL = layout.OK, layout.CTRL
def _prepare(
    vehicle: Vehicle, frame: str, config: SimConfig, x0: Any
) -> tuple[str, layout.Plant, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
           int, int]:
    frame = check_frame(frame)
    x0 = initial_state(x0)
    plant = layout.pack_plant(vehicle, frame, config, x0)
    bounds = layout.pack_limits(config)
    if config.ground_height is not None:
        sigma, _ = frame_signs(frame)
        if sigma * x0[4] < config.ground_height - 1e-9:
            raise InputError(f"the initial position is below the ground (height "
                             f"{sigma * x0[4]:g} m < ground height {config.ground_height:g} m)")
    n = config.n_ctrl * config.n_sub + 1
    rec = np.zeros((n, N_COLS))
    method = INTEGRATORS.index(config.integrator)
    model = MODELS.index(config.model)
    return frame, plant, x0, bounds, rec, method, model


def finish_result(status: int, k: int, rec: NDArray[np.float64], vehicle: Vehicle,
                  frame: str, config: SimConfig, name: str, extra_msg: str = "",
                  xf: NDArray[np.float64] | None = None, faults: Any = ()) -> SimResult:
    """The result of a run that ended with ``status`` after step ``k`` (``xf``: the state
    where it stopped; default the last recorded one; ``faults``: its rotor faults, named by
    the message).
    """
    n = k + 1
    T = rec[:, C_T]
    if extra_msg:
        msg = extra_msg
    else:
        xs = rec[k, C_X:C_X + 12] if xf is None else xf
        t_stop = config.duration if status == _OK else T[k] + config.dt
        msg = outcome_message(status, t_stop, xs, config, faults)
    # views, not copies: the record arrays belong to this result alone
    rec = rec[:n]
    return SimResult(rec[:, C_T], rec[:, C_X:C_X + 12], rec[:, C_UA:C_UA + 4],
                     rec[:, C_UC:C_UC + 4], rec[:, C_W:C_W + 4], rec[:, C_S:C_S + 4] != 0.0,
                     rec[:, C_R:C_R + 6], status_of(status), msg, vehicle, frame, config, name)


def _flies_position(controller: Any) -> bool:
    """Whether a compiled controller sets its own roll and pitch from a position loop (their
    step metrics are then not reported, as for the cascade with x and y; batches alike).
    """
    gains = getattr(controller, "gains", None)
    if isinstance(gains, CascadeGains):  # CascadePID: the loops say
        return "x" in gains.loops
    return bool(getattr(controller, "position", True))  # LQR, SE(3), pid-nn: always


def simulate_loop(
    vehicle: Vehicle,
    controller: CascadeGains | Controller,
    references: ReferenceSchedule | None = None,
    *,
    frame: str = "ENU",
    config: SimConfig | None = None,
    x0: Any = None,
    name: str = "simulation",
    disturbances: Disturbances | None = None,
    controller_vehicle: Vehicle | None = None,
    trajectory: Any = None,
    estimation: Estimation | None = None,
) -> SimResult:
    """Simulate the closed loop of ``vehicle`` with a controller.

    Parameters
    ----------
    vehicle : Vehicle
    controller : CascadeGains or Controller
        Built-in cascade gains (run compiled) or any object with ``reset()`` and
        ``step(t, x, reference) -> U`` (called from Python at the control rate).
    references : ReferenceSchedule, optional
        Defaults to holding the initial state's position and heading.
    frame : {"ENU", "NED"}
    config : SimConfig, optional
    x0 : array_like, shape (12,), optional
        Initial state (default: at rest at the origin, level).
    name : str
        Label carried by the result.
    disturbances : Disturbances, optional
        Gusts, turbulence, sensor noise and bias, control delay, payload change. With a
        Python controller the same models apply, with numpy's generator for the random
        numbers (so the noise sequence differs from the compiled path's).
    controller_vehicle : Vehicle, optional
        The built-in controller's model of the vehicle (its hover feed-forward uses
        this ``m g``); defaults to ``vehicle``. Give the nominal vehicle to simulate a
        plant that differs from the model (parameter mismatch).
    trajectory : Trajectory, optional
        A compiled controller's reference (position, heading) and feed-forward (velocity,
        acceleration) at every control instant; default the controller's ``trajectory``
        attribute (the way to give one to the PID cascade's gains).
    estimation : Estimation, optional
        Sensors and an estimator (``docs/estimation.md``): the compiled controller flies
        on the estimate; ``SimResult.estimate`` and ``estimate_std`` record it. Default (or
        ``type = "truth"``): the true state, as without it.

    Returns
    -------
    SimResult
    """
    instance(vehicle, Vehicle, "vehicle", "a quadlab.Vehicle (Vehicle.preset(NAME), not a "
             "preset's name)")
    config = SimConfig() if config is None else instance(
        config, SimConfig, "config", "a quadlab.SimConfig or None")
    dist = Disturbances() if disturbances is None else instance(
        disturbances, Disturbances, "disturbances", "a quadlab.Disturbances or None")
    if references is not None:
        instance(references, ReferenceSchedule, "references",
                 "a quadlab.ReferenceSchedule or None")
    if controller_vehicle is not None:
        instance(controller_vehicle, Vehicle, "controller_vehicle", "a quadlab.Vehicle or None")
    if trajectory is not None and not callable(trajectory):
        raise ArgumentTypeError("trajectory must be a quadlab trajectory (Waypoints, Circle, "
                                f"FigureEight, ...: t -> p, v, a, psi) or None, got "
                                f"{describe(trajectory)}", "trajectory")
    if not isinstance(controller, (CascadeGains, Controller)):
        raise ArgumentTypeError(
            "controller must be CascadeGains or an object with reset() and "
            f"step(t, x, reference); got {describe(controller)}", "controller")
    dist.check_mass(vehicle)
    estimate, how = single_run_bytes(config.duration, config.physics_hz, config.control_hz,
                                     flown_trajectory(controller, trajectory) is not None,
                                     dist.control_delay)
    check_memory(estimate, "simulate_loop", how)  # before the record is allocated
    frame, plant, x0, bounds, rec, method, model = _prepare(vehicle, frame, config, x0)
    if dist.rotor_faults:
        layout.pack_faults(plant.act, dist.rotor_faults)
    if estimation is not None:
        instance(estimation, Estimation, "estimation", "a quadlab.estimation.Estimation or None")
        estimation.check(config.model)
        if not estimation.active:
            estimation = None
    named = run_faults(dist, estimation)  # what the outcome names
    if references is None:
        references = ReferenceSchedule(initial=(x0[0], x0[2], x0[4], 0.0, 0.0, x0[10]))
    model_v = controller_vehicle or vehicle
    from ..controllers import check_design_period

    check_design_period(controller, config.control_hz)
    trajectory = flown_trajectory(controller, trajectory)
    params: NDArray[np.float64] | None
    if isinstance(controller, CascadeGains):
        params = layout.pack_cascade(controller, model_v.m, model_v.g, frame)
        position_loop = "x" in controller.loops
    elif isinstance(controller, Controller):
        params = pack_controller(controller)
        if params is None:  # a user's controller (or MPC): called from Python
            est = (None if estimation is None else
                   pack_estimation_members([estimation], frame, config, model_v.g, trace=True))
            result = _simulate_python(controller, vehicle, frame, config, name, plant, bounds,
                                      rec, method, model, references, dist,
                                      model_v.m * model_v.g, model_v, trajectory, est,
                                      named)
            if estimation is not None and est is not None:
                attach_estimate(result, est.trace[0], estimation)
            return result
        position_loop = _flies_position(controller)
    else:  # pragma: no cover - checked above
        raise ArgumentTypeError(f"controller: got {describe(controller)}", "controller")
    dt, n_sub, n_ctrl = config.dt, config.n_sub, config.n_ctrl
    table = None
    if trajectory is not None:  # the set-points and feed-forward of a trajectory
        table = layout.reference_table(trajectory, n_ctrl, lambda i: i * n_sub * dt)
    refs = layout.pack_references(references, table)
    env, steps, sensor, seed = layout.pack_environment(dist, config.rotor_gyroscopic)
    ctrl = layout.Control(params, np.array([model_v.m * model_v.g, 0.0, 0.0, 0.0]),
                          kernel_of([params]))
    envs = layout.Environment(env, steps, sensor, seed)
    if estimation is None:
        status, k, xf = core.run_single(plant, refs, ctrl, envs, rec, dt, n_sub, n_ctrl, method,
                                        model, bounds)
    else:
        packed = pack_estimation_members([estimation], frame, config, model_v.g, trace=True)
        status, k, xf = core.run_single(plant, refs, ctrl, envs, rec, dt, n_sub, n_ctrl, method,
                                        model, bounds, packed)
        trace = packed.trace[0]
    result = finish_result(status, k, rec, vehicle, frame, config, name, xf=xf,
                           faults=named)
    result.position_loop = position_loop
    if estimation is not None:
        attach_estimate(result, trace, estimation)
    return result


def pack_estimation_members(estimations: list[Estimation], frame: str, config: SimConfig,
                            g: float, trace: bool) -> layout.Estimation:
    """The packed sensors and estimators of the members (one row each), with room for their
    traces (``trace``: one row per control instant, NaN where not reached) and statistics.
    """
    from .._engine.estimator import N_ES, N_TR
    from .._engine.sensors import pack_estimation

    memo: dict[int, NDArray[np.float64]] = {}
    rows = []
    for e in estimations:
        if id(e) not in memo:
            memo[id(e)] = pack_estimation(e.sensors, e.estimator, frame, config.physics_hz,
                                          config.control_hz, g, config.ground_height)
        rows.append(memo[id(e)])
    n = len(rows)
    tr = np.full((n, config.n_ctrl if trace else 0, N_TR), np.nan)
    return layout.Estimation(np.array(rows), tr, np.zeros((n, N_ES)))


def attach_estimate(result: SimResult, trace: NDArray[np.float64],
                    estimation: Estimation) -> None:
    """``result.estimate`` and ``estimate_std`` (the estimator's estimate over each control
    period, on the sample grid) and the trace at the control instants.
    """
    from .._engine.estimator import TR_EST, TR_IMU, TR_NEES, TR_STD

    n_sub = result.config.n_sub
    rows = np.minimum(np.arange(len(result.t)) // n_sub, trace.shape[0] - 1)
    result.estimate = trace[rows, TR_EST:TR_EST + 12]
    result.estimate_std = trace[rows, TR_STD:TR_STD + 12]
    result.estimator = estimation.estimator.type
    n_c = min(trace.shape[0], (len(result.t) - 1) // n_sub + 1)
    idx = np.arange(n_c) * n_sub
    result.estimation_trace = {
        "t": result.t[idx], "x": result.x[idx], "estimate": trace[:n_c, TR_EST:TR_EST + 12],
        "std": trace[:n_c, TR_STD:TR_STD + 12], "nees": trace[:n_c, TR_NEES],
        "imu": trace[:n_c, TR_IMU:TR_IMU + 6],
        "converge_time": estimation.estimator.converge_time}


def flown_trajectory(controller: Any, trajectory: Any = None) -> Any:
    """The trajectory a run flies: the one given, else the controller's own ``trajectory``
    (None: the reference schedule's set-points).
    """
    if trajectory is not None:
        return trajectory
    return getattr(controller, "trajectory", None)


def _takes_omega(controller: Any) -> bool:
    """True if ``controller.step`` accepts an ``omega`` keyword (body rates)."""
    import inspect

    try:
        return "omega" in inspect.signature(controller.step).parameters
    except (TypeError, ValueError):
        return False


_LEVEL_U, _LEVEL_RATES, _LEVEL_ROTORS = 0, 1, 2
_LEVEL_RULES = {
    _LEVEL_U: "4 finite numbers [U1, U2, U3, U4] (or a ThrustRates or RotorSpeeds command)",
    _LEVEL_RATES: "a finite thrust and finite body rates",
    _LEVEL_ROTORS: "4 finite rotor speeds",
}


def _as_inputs(raw: Any, controller: Any, t: float) -> NDArray[np.float64]:
    """A returned U as an array; a value that is not numbers is an error naming it."""
    try:
        return np.asarray(raw, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ArgumentTypeError(
            f"controller {type(controller).__name__}.step returned {raw!r} (a "
            f"{type(raw).__name__}) at t = {t:g} s, which is not a command: return U1..U4 "
            "(4 numbers), quadlab.controllers.ThrustRates or quadlab.controllers.RotorSpeeds"
        ) from exc


class _RateLoop:
    """The onboard rate loop of one run: gains (the controller's ``rate_loop`` attribute, or
    the defaults), its sample, the model's inertia and arm, and its state.
    """

    def __init__(self, controller: Any, vehicle: Vehicle, config: SimConfig, dt: float) -> None:
        gains = getattr(controller, "rate_loop", None)
        try:
            self.gains = RateLoopGains.from_options(gains)
        except ValueError as exc:
            raise InputError(f"controller {type(controller).__name__}.rate_loop: {exc}") from None
        self.n_phys = self.gains.sub_steps(config.physics_hz, config.control_hz)
        self.h = self.n_phys * dt
        self.J = np.array([vehicle.Ixx, vehicle.Iyy, vehicle.Izz])
        self.arm = vehicle.l
        self.state = RateLoopState()


def _simulate_python(controller: Any, vehicle: Vehicle, frame: str, config: SimConfig,
                     name: str, plant: layout.Plant, bounds: NDArray[np.float64],
                     rec: NDArray[np.float64], method: int, model: int,
                     references: ReferenceSchedule, dist: Disturbances, hover_thrust: float,
                     model_vehicle: Vehicle, trajectory: Any = None,
                     est: layout.Estimation | None = None,
                     faults: Any = ()) -> SimResult:
    """A Python controller's run: the engine's environment stage and physics between its
    control instants, in a one-lane group carried from interval to interval (the same
    operations and the same random numbers as the compiled loop). With ``est`` (packed
    sensors and estimator) the controller reads the estimate, as in the compiled loop.
    """
    dt, n_sub, n_ctrl = config.dt, config.n_sub, config.n_ctrl
    h = n_sub * dt
    controller.reset()
    p, M, Minv, act = plant.p, plant.mixer, plant.mixer_inv, plant.act
    w_state, w_cmd = plant.w0.copy(), plant.w0.copy()
    sat = np.zeros(4, dtype=np.int64)
    ref6 = np.zeros(6)
    u_cmd = np.zeros(4)
    table = None
    if trajectory is not None:  # its positions and heading, as the compiled path flies them
        table = layout.reference_table(trajectory, n_ctrl, lambda i: i * n_sub * dt)
    # a member axis on every array, as the compiled loop reads them
    REFS = layout.References(*(np.asarray(a)[None]
                               for a in layout.pack_references(references, table)))
    env, steps, sensor, seed = layout.pack_environment(dist, config.rotor_gyroscopic)
    ENV, STEPS, SENSOR, P = env[None], steps[None], sensor[None], p[None]
    S = np.zeros(layout.N_ROWS * core.NL)
    rng = np.zeros(1, dtype=np.uint64)
    turb = np.zeros((1, 5))
    core.python_start(S, plant.x0, p, ENV, h, seed, rng, turb)
    EG = None
    if est is not None:
        EG = core.est_group(est, 0, 1)
        core.est_start(S, 0, EG, seed)
    x = plant.x0.copy()
    xm, om, fsteps = np.zeros(12), np.zeros(3), np.zeros(3)
    ref = np.zeros(layout.N_REF)
    isfinite = math.isfinite
    has_att = hasattr(controller, "attitude_reference")
    wants_omega = model == 2 and _takes_omega(controller)
    delayed = [(_LEVEL_U, np.array([hover_thrust, 0.0, 0.0, 0.0]))] * dist.control_delay
    rate_loop = None  # the onboard rate loop, made at the first thrust + rates command
    tilted = np.zeros(1)
    for i in range(n_ctrl):
        t = i * h
        core.reference_at(i, t, 0, REFS, ref)
        core.env_stage(S, 0, t, P, ENV, STEPS, SENSOR, rng, turb, model, wants_omega, fsteps,
                       xm, om)
        if EG is not None and est is not None:
            core.est_control(S, 0, 0, i, t, EG, est.trace, est.summary, xm, om)
        try:
            if wants_omega:  # body rates, with the noise and bias of the rate channels
                raw = controller.step(t, xm.copy(), ref[:6].copy(), omega=om.copy())
            else:
                raw = controller.step(t, xm.copy(), ref[:6].copy())
        except Exception as exc:  # a user's controller failing is reported, not hidden
            raise RuntimeError(
                f"controller {type(controller).__name__}.step failed at t = {t:g} s: {exc}"
            ) from exc
        kind = _LEVEL_U
        if isinstance(raw, ThrustRates):
            kind, out = _LEVEL_RATES, raw.as_array()
        elif isinstance(raw, RotorSpeeds):
            kind, out = _LEVEL_ROTORS, raw.as_array()
        else:
            out = _as_inputs(raw, controller, t)
        if out.shape != (4,) or not isfinite(out[0] + out[1] + out[2] + out[3]):
            k = i * n_sub
            core.record_final(rec, k, dt, S, u_cmd, w_state if act[layout.A_ROTORS] == 1.0
                              else w_cmd, sat, ref6)
            what = _LEVEL_RULES[kind]
            shown = raw if kind != _LEVEL_U else out
            return finish_result(_CTRL, k, rec, vehicle, frame, config, name,
                           f"diverged at t = {t:g} s: the controller returned {shown!r}; it "
                           f"must return {what}")
        if kind == _LEVEL_ROTORS:  # the one mixer; the rotor layer clips them as any command
            kind, out = _LEVEL_U, M @ (out * out)
        ref6[:] = ref[:6]
        if has_att:
            att = controller.attitude_reference
            if len(att) == 2:
                ref6[3], ref6[4] = att[0], att[1]
        if delayed:
            delayed.append((kind, out))
            kind, out = delayed.pop(0)
        if kind == _LEVEL_U:
            status, k = core.python_interval(S, out, dt, n_sub, method, model, act, M, Minv,
                                             w_cmd, w_state, ref6, sat, i * n_sub, rec, bounds,
                                             u_cmd, tilted, x, EG)
            if status != _OK:
                return finish_result(status, k, rec, vehicle, frame, config, name, xf=x,
                                     faults=faults)
            continue
        # thrust + body rates: the onboard rate loop, every rate_loop.n_phys physics steps
        if rate_loop is None:
            rate_loop = _RateLoop(controller, model_vehicle, config, dt)
        u_rl = np.empty(4)
        u_rl[0] = out[0]
        for j in range(0, n_sub, rate_loop.n_phys):
            if model == 2:
                w_body = np.array([S[(layout.R_Q + layout.Q_RATES + c) * core.NL]
                                   for c in range(3)])
            else:
                w_body = euler_rates_matrix(x[6], x[8]) @ x[[7, 9, 11]]
            tau, rate_loop.state = rate_loop_step(rate_loop.gains, rate_loop.state, out[1:],
                                                  w_body, rate_loop.J, rate_loop.h)
            u_rl[1], u_rl[2], u_rl[3] = tau[0] / rate_loop.arm, tau[1] / rate_loop.arm, tau[2]
            status, k = core.python_interval(S, u_rl, dt, rate_loop.n_phys, method, model, act,
                                             M, Minv, w_cmd, w_state, ref6, sat, i * n_sub + j,
                                             rec, bounds, u_cmd, tilted, x, EG)
            if status != _OK:
                return finish_result(status, k, rec, vehicle, frame, config, name, xf=x,
                                     faults=faults)
    kf = n_ctrl * n_sub
    core.record_final(rec, kf, dt, S, u_cmd, w_state if act[layout.A_ROTORS] == 1.0 else w_cmd,
                      sat, ref6)
    return finish_result(_OK, kf, rec, vehicle, frame, config, name, faults=faults)


def simulate(scenario: Scenario, controller: Any = None) -> SimResult:
    """Run one scenario (:func:`quadlab.load_scenarios`); returns its :class:`SimResult`.

    ``controller`` replaces the scenario's own (any object with ``reset()`` and
    ``step(t, x, reference)``, for example an exported C controller,
    :class:`quadlab.deploy.export_c.CController`).
    """
    if not all(hasattr(scenario, a) for a in ("vehicle", "make_controller", "references")):
        raise ArgumentTypeError(f"scenario must be a quadlab.Scenario (quadlab.load_scenarios"
                                f"(...)[0]), not a file name; got {describe(scenario)}",
                                "scenario")
    result = simulate_loop(
        scenario.vehicle, controller if controller is not None else scenario.make_controller(),
        scenario.references, frame=scenario.frame,
        config=scenario.config, x0=scenario.x0, name=scenario.name,
        disturbances=scenario.disturbances,
        trajectory=scenario.trajectory if controller is None else None,  # the PID's
        estimation=getattr(scenario, "estimation", None),
    )  # fmt: skip
    result.notes.extend(scenario.notes)
    result.trajectory = scenario.trajectory
    return result
