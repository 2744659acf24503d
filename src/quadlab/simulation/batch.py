"""Batch simulation: many vehicles at once, in parallel over the cores.

:func:`simulate_batch` runs N members, each with its own vehicle parameters,
controller (the PID cascade's gains, or any built-in controller with a compiled kernel:
LQR/LQI, LQG, feedback linearisation, backstepping, sliding mode, SE(3)), initial state,
references and disturbances, in a numba ``prange`` loop over groups of members. Each
member runs exactly the code of a single simulation (the engine's ``run_group``), so
member ``k`` equals ``simulate_loop`` with the same inputs (the tests check it bit for
bit). MPC and a user's Python controller have no compiled kernel and are refused here.

Two recording modes:

* ``record="summary"`` (default): per member only the status, the end time, the
  fraction of time with a rotor saturated (or beyond its limits with ideal
  actuators), the peak |commands|, the final state and the step metrics of every
  loop, computed while the member runs (streaming), so that 100,000 members fit
  in memory;
* ``record="full"``: also every member's time series (N x n x 35 floats).

The streaming metrics use the definitions of :func:`quadlab.metrics.step_metrics`
from each loop's last reference change; a roll or pitch set-point that the
position loop moves continuously has no final value known in advance, so those
two loops get NaN in the summaries when the position loop is on.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._args import describe, instance
from .._engine import layout
from .._engine import loop as core
from .._engine.control import kernel_of, pack_controller
from .._engine.lanes import NL
from ..controllers.base import Controller
from ..controllers.cascade import LOOPS, CascadeGains
from ..errors import ArgumentError, ArgumentTypeError, InputError, LimitError
from ..faults import run_faults
from ..frames import STATE_NAMES, check_frame, frame_signs
from ..limits import batch_bytes, check_memory
from ..metrics import METRIC_NAMES
from ..vehicle import Vehicle
from .inputs import INTEGRATORS, MODELS, Disturbances, ReferenceSchedule, SimConfig, initial_state
from .results import OUTCOMES, SimResult, SimStatus, outcome_message, status_of
from .single import finish_result, flown_trajectory

#: a float64 array (SI values)
_F64Array = NDArray[np.float64]

__all__ = ["BatchMember", "BatchResult", "simulate_batch", "STATUS_NAMES", "LOOP_NAMES"]

#: Loop names of the summaries, in order.
LOOP_NAMES = LOOPS
#: Status code -> name: derived from :data:`.results.OUTCOMES` (one table, one enum).
STATUS_NAMES = {code: st.value for code, (st, _) in OUTCOMES.items()}


@dataclass(frozen=True)
class BatchMember:
    """The inputs of one member.

    Attributes
    ----------
    vehicle : Vehicle
        The plant.
    gains : CascadeGains or a built-in controller
        The controller: the PID cascade's gains (the active loops must be the same for
        every member), or a built-in controller object with a compiled kernel (for
        example ``quadlab.controllers.LQRController(vehicle)``).
    references : ReferenceSchedule
    x0 : array_like, shape (12,), optional
    disturbances : Disturbances, optional
    controller_vehicle : Vehicle, optional
        The controller's model of the vehicle (hover feed-forward ``m g``); defaults
        to ``vehicle``. Give the nominal vehicle to study parameter mismatch.
    trajectory : Trajectory, optional
        Set-points and feed-forward at every control instant (default: the controller's
        own ``trajectory``, if it has one); every member of a batch flies the same one.
    estimation : quadlab.estimation.Estimation, optional
        Sensors and estimator (``docs/estimation.md``); the sensor noise is seeded from the
        member's ``disturbances.seed`` (plus ``sensors.seed``).
    """

    vehicle: Vehicle
    gains: Any
    references: ReferenceSchedule = field(default_factory=ReferenceSchedule)
    x0: Any = None
    disturbances: Disturbances = field(default_factory=Disturbances)
    controller_vehicle: Vehicle | None = None
    trajectory: Any = None
    estimation: Any = None


@dataclass
class BatchResult:
    """Results of a batch; arrays have a leading member axis.

    Attributes
    ----------
    status : numpy.ndarray of int, shape (N,)
        Status codes (:data:`STATUS_NAMES`).
    t_end : numpy.ndarray, shape (N,)
        Time of the last valid sample, s.
    saturation_fraction : numpy.ndarray, shape (N,)
    peak_commands : numpy.ndarray, shape (N, 4)
        Largest |U1..U4| commanded.
    final_state : numpy.ndarray, shape (N, 12)
    metrics : dict
        loop name -> metric name -> array (N,) (:data:`quadlab.metrics.METRIC_NAMES`).
    records : numpy.ndarray or None
        (N, n, 35) time series with ``record="full"``.
    """

    status: NDArray[np.int64]
    t_end: _F64Array
    saturation_fraction: _F64Array
    peak_commands: _F64Array
    final_state: _F64Array
    metrics: dict[str, dict[str, _F64Array]]
    config: SimConfig
    frame: str
    records: _F64Array | None = None
    members: Sequence[BatchMember] = ()
    record_every: int = 1
    #: with estimators: per member (N,) the samples after convergence, the mean NEES and,
    #: per state, the RMS error (``rms``) and two-sigma coverage (``coverage_2sigma``)
    estimation: dict[str, Any] | None = None

    def __len__(self) -> int:
        return int(self.status.shape[0])

    @property
    def completed(self) -> NDArray[np.bool_]:
        """True where the member completed its run."""
        done: NDArray[np.bool_] = self.status == layout.OK
        return done

    def statuses(self) -> list[SimStatus]:
        """The status of each member: the :class:`~quadlab.SimStatus` of single runs."""
        return [status_of(s) for s in self.status]

    def status_names(self) -> list[str]:
        """The status of each member as a word (the :class:`quadlab.SimStatus` values)."""
        return [st.value for st in self.statuses()]

    def messages(self) -> list[str]:
        """Each member's outcome: the time and the cause (as :attr:`SimResult.message`)."""
        dt = self.config.dt
        return [outcome_message(s, self.t_end[k] + dt, self.final_state[k], self.config,
                                run_faults(self.members[k].disturbances,
                                           self.members[k].estimation) if self.members
                                else ())
                for k, s in enumerate(self.status)]

    def member(self, k: int) -> SimResult:
        """Member ``k`` as a :class:`~quadlab.SimResult` (needs ``record="full"``)."""
        if self.records is None:
            raise InputError("member time series were not kept: run with record='full'")
        n_members = len(self.status)
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) \
                or not -n_members <= k < n_members:
            raise ArgumentError(f"k must be a member's index, 0 to {n_members - 1}, got {k!r}",
                                "k")
        status = int(self.status[k])
        n = int(self.t_end[k] / (self.config.dt * self.record_every) + 1e-9)
        m = self.members[k] if self.members else None
        # a BatchResult built without its members has no vehicle to give (None)
        vehicle: Any = m.vehicle if m else None
        res = finish_result(status, n, self.records[k].copy(), vehicle,
                            self.frame, self.config, f"member-{k}", xf=self.final_state[k],
                            faults=run_faults(m.disturbances, m.estimation) if m else ())
        res.position_loop = bool(m and isinstance(m.gains, CascadeGains)
                                 and "x" in m.gains.loops)
        return res

    def table(self) -> dict[str, NDArray[Any]]:
        """Flat columns (for CSV/Parquet): status, t_end, peaks, final state, metrics."""
        cols: dict[str, NDArray[Any]] = {"status": np.array(self.status_names()),
                                    "message": np.array(self.messages()),
                                    "t_end": self.t_end,
                                    "saturation_fraction": self.saturation_fraction}
        for j, name in enumerate(("U1", "U2", "U3", "U4")):
            cols[f"peak_{name}"] = self.peak_commands[:, j]
        for loop, mets in self.metrics.items():
            for name, arr in mets.items():
                cols[f"{loop}.{name}"] = arr
        return cols


def _metric_starts(refs: _F64Array, n_sub: int, position_loop: bool) -> tuple[_F64Array, _F64Array]:
    """Start index (last reference change) and final reference per loop."""
    k0 = np.zeros(6)
    final = refs[-1].copy()
    for c in range(6):
        if position_loop and c in (3, 4):
            k0[c] = -1.0
            continue
        ch = np.nonzero(np.diff(refs[:, c]) != 0)[0]
        k0[c] = (ch[-1] + 1) * n_sub if ch.size else 0.0
    return k0, final


def _check_member(mb: Any, i: int) -> None:
    """An ArgumentTypeError naming member ``i`` and its field unless ``mb`` is a
    BatchMember of a Vehicle, references and disturbances.
    """
    where = f"members[{i}]"
    instance(mb, BatchMember, where, "a quadlab.BatchMember(vehicle, gains, references)")
    instance(mb.vehicle, Vehicle, f"{where}.vehicle", "a quadlab.Vehicle")
    instance(mb.references, ReferenceSchedule, f"{where}.references",
             "a quadlab.ReferenceSchedule")
    instance(mb.disturbances, Disturbances, f"{where}.disturbances", "a quadlab.Disturbances")
    if mb.controller_vehicle is not None:
        instance(mb.controller_vehicle, Vehicle, f"{where}.controller_vehicle",
                 "a quadlab.Vehicle or None")
    if mb.trajectory is not None and not callable(mb.trajectory):
        raise ArgumentTypeError(f"{where}.trajectory must be a quadlab trajectory or None, got "
                                f"{describe(mb.trajectory)}", f"{where}.trajectory")
    if not isinstance(mb.gains, CascadeGains) and not isinstance(mb.gains, Controller):
        raise ArgumentTypeError(f"{where}.gains must be quadlab.CascadeGains or a built-in "
                                f"controller, got {describe(mb.gains)}", f"{where}.gains")


def simulate_batch(
    members: Sequence[BatchMember],
    *,
    frame: str = "ENU",
    config: SimConfig | None = None,
    record: str = "summary",
    record_every: int = 1,
    max_record_bytes: float = 4e9,
    lanes: int = NL,
) -> BatchResult:
    """Simulate every member in parallel (numba ``prange`` over the cores).

    Parameters
    ----------
    members : sequence of BatchMember
    frame : {"ENU", "NED"}
    config : SimConfig, optional
        Shared by every member (rates, duration, integrator, actuators).
    record : {"summary", "full"}
    record_every : int
        With ``record="full"``, keep every n-th physics step (a divisor of the steps per
        control period, or a multiple of it).
    max_record_bytes : float
        Refuse ``record="full"`` beyond this memory (use summaries instead).
    lanes : int
        Vehicles advanced together in SIMD lanes (1..16, default 16). 1 runs each member
        alone, one vehicle at a time: slower, the same numbers (for comparison).

    Returns
    -------
    BatchResult
    """
    frame = check_frame(frame)
    config = SimConfig() if config is None else instance(
        config, SimConfig, "config", "a quadlab.SimConfig or None")
    if isinstance(members, (str, bytes, Mapping)) or not isinstance(members, Iterable):
        raise ArgumentTypeError(f"members must be a sequence of quadlab.BatchMember, got "
                                f"{describe(members)}", "members")
    if not isinstance(record_every, (int, np.integer)) or isinstance(record_every, bool):
        raise ArgumentTypeError(f"record_every must be an integer, got "
                                f"{describe(record_every)}", "record_every")
    if record not in ("summary", "full"):
        raise InputError(f"record must be 'summary' or 'full', got {record!r}")
    if not (isinstance(lanes, int) and 1 <= lanes <= NL):
        raise InputError(f"lanes must be an integer from 1 to {NL}, got {lanes!r}")
    members = list(members)
    n = len(members)
    if n == 0:
        raise InputError("a batch needs at least one member")
    n_sub, n_ctrl, dt = config.n_sub, config.n_ctrl, config.dt
    if record_every < 1 or (n_ctrl * n_sub) % record_every:
        raise InputError(f"record_every must be >= 1 and divide the {n_ctrl * n_sub} steps of "
                         f"the run, got {record_every}")
    n_samples = n_ctrl * n_sub // record_every + 1
    full = record == "full"
    if full and n * n_samples * layout.N_COLS * 8 > max_record_bytes:
        raise LimitError(
            f"record='full' needs {n * n_samples * layout.N_COLS * 8 / 1e9:.1f} GB for {n} "
            "members; "
            "use record='summary' (metrics per member) or fewer members"
        )
    least, how = batch_bytes(n, 1, 1, n_samples if full else 0, n_ctrl)
    check_memory(least, "simulate_batch", how)  # a lower bound, before a pass over the members
    checked: set[int] = set()
    for i, mb in enumerate(members):  # the members' types, before anything is packed
        if id(mb) not in checked:  # [member] * N: one check
            _check_member(mb, i)
            checked.add(id(mb))
    kmax_ref = max(max([len(s) for s in mb.references.steps.values()] + [1]) for mb in members)
    kmax_steps = max(max(len(mb.disturbances.force_steps), 1) for mb in members)
    estimate, how = batch_bytes(n, kmax_ref, kmax_steps, n_samples if full else 0, n_ctrl)
    check_memory(estimate, "simulate_batch", how)  # before any array of the batch exists
    h = 1.0 / config.control_hz
    sigma, _ = frame_signs(frame)
    first = members[0].gains
    loops = first.loops if isinstance(first, CascadeGains) else None
    from ..controllers import check_design_period

    for i, mb in enumerate(members):
        try:
            check_design_period(mb.gains, config.control_hz)
        except ValueError as exc:
            raise InputError(f"member {i}: {exc}") from None
        if isinstance(mb.gains, CascadeGains):
            if loops is None:
                raise InputError(f"member {i}: the PID cascade's gains, but member 0 runs "
                                 f"{type(first).__name__}: give every member the same kind")
            if mb.gains.loops != loops:
                raise InputError(f"member {i}: every member must run the same loops {loops}")
        elif loops is not None:
            raise InputError(f"member {i}: every member must run the PID cascade, as member 0")
    # a controller other than the cascade sets its own attitude: no roll/pitch step metrics
    position_loop = loops is None or "x" in loops
    X0 = np.zeros((n, layout.N_STATE))
    P = np.zeros((n, layout.N_PARAMS))
    ACT = np.zeros((n, layout.N_ACT))
    MM = np.zeros((n, 4, 4))
    MMinv = np.zeros((n, 4, 4))
    W0 = np.zeros((n, 4))
    REF0 = np.zeros((n, 6))
    REF_T = np.full((n, 6, kmax_ref), np.inf)
    REF_V = np.zeros((n, 6, kmax_ref))
    REF_N = np.zeros((n, 6), dtype=np.int64)
    CP = np.zeros((n, layout.N_CP))
    HOVER = np.zeros((n, 4))
    ENV = np.zeros((n, layout.N_ENV))
    STEPS = np.full((n, kmax_steps, 4), np.inf)
    STEPS[:, :, layout.FS_F:] = 0.0
    SENSOR = np.zeros((n, 2, layout.N_STATE))
    SEEDS = np.zeros(n, dtype=np.int64)
    K0M = np.zeros((n, layout.N_LOOPS))
    REFM = np.zeros((n, layout.N_LOOPS))
    refs_buf = np.zeros((n_ctrl, 6))
    # members often share their vehicle, controller, references or disturbances: pack each
    # distinct object once (keyed by identity; `members` keeps them alive meanwhile)
    plant_memo: dict[int, layout.Plant] = {}
    gains_memo: dict[tuple[int, float, float], NDArray[np.float64]] = {}
    refs_memo: dict[int, tuple[Any, _F64Array, _F64Array]] = {}
    dist_memo: dict[int, tuple[Any, ...]] = {}
    for i, mb in enumerate(members):
        ctrl = mb.controller_vehicle or mb.vehicle
        key: Any = id(mb.vehicle)  # an object's identity (or with the model's m, g)
        if key not in plant_memo:
            plant_memo[key] = layout.pack_plant(mb.vehicle, frame, config, np.zeros(12))
        plant = plant_memo[key]
        P[i], MM[i], MMinv[i], ACT[i], W0[i] = (plant.p, plant.mixer, plant.mixer_inv,
                                                plant.act, plant.w0)
        if mb.disturbances.rotor_faults:
            layout.pack_faults(ACT[i], mb.disturbances.rotor_faults)
        X0[i] = initial_state(mb.x0)
        if config.ground_height is not None and sigma * X0[i, 4] < config.ground_height - 1e-9:
            raise InputError(f"member {i}: the initial position is below the ground")
        key = (id(mb.gains), ctrl.m, ctrl.g)
        if key not in gains_memo:
            if isinstance(mb.gains, CascadeGains):
                gains_memo[key] = layout.pack_cascade(mb.gains, ctrl.m, ctrl.g, frame)
            else:
                row = pack_controller(mb.gains)
                if row is None:
                    raise InputError(
                        f"member {i}: {type(mb.gains).__name__} has no compiled kernel (batches "
                        "run the PID cascade, LQR/LQI, LQG, FL, backstepping, sliding mode, "
                        "SE(3) with output 'inputs', PID-NN and the controllers registered with "
                        "a kernel); simulate it alone with simulate_loop")
                gains_memo[key] = row
        CP[i] = gains_memo[key]
        HOVER[i, 0] = ctrl.m * ctrl.g
        key = id(mb.references)
        if key not in refs_memo:
            r = layout.pack_references(mb.references)
            core.eval_refs(n_ctrl, h, r.ref0, r.ref_t, r.ref_v, r.ref_n, refs_buf)
            refs_memo[key] = (r, *_metric_starts(refs_buf, n_sub, position_loop))
        r, K0M[i], REFM[i] = refs_memo[key]
        REF0[i] = r.ref0
        REF_T[i, :, : r.ref_t.shape[1]] = r.ref_t
        REF_V[i, :, : r.ref_v.shape[1]] = r.ref_v
        REF_N[i] = r.ref_n
        key = id(mb.disturbances)
        try:
            mb.disturbances.check_mass(mb.vehicle)
        except ValueError as exc:
            raise InputError(f"member {i}: {exc}") from None
        if key not in dist_memo:
            dist_memo[key] = layout.pack_environment(mb.disturbances, config.rotor_gyroscopic)
        ENV[i], steps, SENSOR[i], SEEDS[i] = dist_memo[key]
        STEPS[i, : steps.shape[0]] = steps
    flown = [flown_trajectory(mb.gains, mb.trajectory) for mb in members]
    trajectories = {id(t): t for t in flown if t is not None}
    if len(trajectories) > 1:
        raise InputError("every member of a batch flies the same trajectory (or none); "
                         f"got {len(trajectories)} different ones")
    if trajectories and any(t is None for t in flown):
        raise InputError("some members fly a trajectory and others do not; give it to all")
    table = np.zeros((1, 0, layout.N_REF))
    if trajectories:  # one table of set-points and feed-forward, shared by the members
        (traj,) = trajectories.values()
        table = layout.reference_table(traj, n_ctrl, lambda k: k * n_sub * dt)[None]
    bounds = layout.pack_limits(config)
    RECS = (np.zeros((n, n_samples, layout.N_COLS)) if full
            else np.zeros((1, 1, layout.N_COLS)))
    SUMMARY = np.zeros((n, layout.N_SUMMARY))
    est = _batch_estimation(members, frame, config)
    args = (layout.Plant(X0, P, ACT, MM, MMinv, W0),
            layout.References(REF0, REF_T, REF_V, REF_N, table),
            layout.Control(CP, HOVER, kernel_of(CP)),
            layout.Environment(ENV, STEPS, SENSOR, SEEDS),
            layout.Outputs(K0M, REFM, RECS, SUMMARY), dt, n_sub, n_ctrl,
            INTEGRATORS.index(config.integrator), MODELS.index(config.model), bounds, full,
            record_every, lanes)
    if est is None:
        core.run_batch(*args)
    else:
        core.run_batch(*args, est)
    metrics = {}
    for c, loop in enumerate(LOOP_NAMES):
        base = layout.S_MET + c * layout.N_MET
        metrics[loop] = {name: SUMMARY[:, base + j].copy() for j, name in enumerate(METRIC_NAMES)}
    return BatchResult(
        status=SUMMARY[:, layout.S_STATUS].astype(np.int64),
        t_end=SUMMARY[:, layout.S_TEND].copy(),
        saturation_fraction=SUMMARY[:, layout.S_SAT].copy(),
        peak_commands=SUMMARY[:, layout.S_PEAK:layout.S_PEAK + 4].copy(),
        final_state=SUMMARY[:, layout.S_XF:layout.S_XF + 12].copy(),
        metrics=metrics, config=config, frame=frame, records=RECS if full else None,
        members=members, record_every=record_every,
        estimation=None if est is None else _estimation_summary(est.summary),
    )


def _batch_estimation(members: list[BatchMember], frame: str, config: SimConfig) -> Any:
    """The members' packed sensors and estimators (None when every member flies on the
    truth); an estimator's missing sensor is an InputError naming the member.
    """
    from ..estimation import Estimation
    from .single import pack_estimation_members

    ests = [mb.estimation for mb in members]
    if not any(e is not None and e.active for e in ests):
        return None
    truth = Estimation()
    for i, e in enumerate(ests):
        if e is not None:
            instance(e, Estimation, f"members[{i}].estimation",
                     "a quadlab.estimation.Estimation or None")
            try:
                e.check(config.model)
            except ValueError as exc:
                raise InputError(f"member {i}: {exc}") from None
    g = [mb.vehicle.g for mb in members]
    return pack_estimation_members([e if e is not None else truth for e in ests], frame,
                                   config, g[0], trace=False)


def _estimation_summary(summary: _F64Array) -> dict[str, Any]:
    """Per-member estimation statistics from the compiled loop's sums."""
    from .._engine.estimator import ES_IN2, ES_N, ES_NEES, ES_SQ

    n = summary[:, ES_N]
    with np.errstate(invalid="ignore", divide="ignore"):
        return {
            "samples": n.copy(),
            "nees_mean": summary[:, ES_NEES] / n,
            "rms": {name: np.sqrt(summary[:, ES_SQ + i] / n)
                    for i, name in enumerate(STATE_NAMES)},
            "coverage_2sigma": {name: summary[:, ES_IN2 + i] / n
                                for i, name in enumerate(STATE_NAMES)},
        }

