"""Training ``pid-nn``'s networks with an evolution strategy over compiled batches.

The objective of a candidate (a vector of the networks' weights, laid out as
:meth:`quadlab.controllers.pidnn.PIDNNParams.vector`) is measured on a fixed, seeded set of
randomised flights (:func:`training_flights`): plant mass, inertia and motor lag drawn
around the nominal vehicle (the controller keeps the nominal one as its model), position
and heading steps, and gusts. Every candidate flies every flight in one
:func:`quadlab.simulate_batch` (the compiled pid-nn kernel), and::

    J = mean_f [ rms_f / rms_pid_f ] + w_u mean_f [ tv_f / tv_pid_f ]     (+10 per failed flight)

``rms_f`` the RMS position error of flight ``f`` (m, against the reference, every control
instant), ``tv_f`` the total variation of the commands U2..U4 (the chattering of
``quadlab compare``), each divided by the plain PID's on the same flight; so the PID scores
``1 + w_u``. The strategy is a plain numpy one: antithetic Gaussian perturbations of the
mean (``sigma``), centred-rank fitness shaping, and an Adam step on the estimated
gradient; the output layers start at zero, so generation 0 is the PID exactly, and the best
mean seen is returned (elitist). Every random draw comes from generators seeded by
``TrainSettings.seed``: the same settings give the same weights.

No printing here: :func:`train_pidnn` reports each generation to a ``progress`` callback
(``quadlab train pid-nn`` prints it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from quadlab.simulation import (
    BatchMember,
    Disturbances,
    ReferenceSchedule,
    SimConfig,
    simulate_batch,
)
from quadlab.vehicle import Vehicle

from .._engine.layout import C_R, C_UC, C_X, ST_X, ST_Y, ST_Z
from ..controllers.cascade import LOOPS, thesis_gains
from ..controllers.pidnn import PIDNN, PIDNNParams
from ..errors import ArgumentError, InputError
from ..limits import RECORD_COLUMNS, check_memory

__all__ = ["TrainSettings", "TrainResult", "Flight", "training_flights", "evaluate",
           "objective", "train_pidnn", "train_command", "training_bytes",
           "check_training_memory", "TrainingError"]

#: a failed flight (crashed, diverged, out of bounds) adds this to the objective
FAIL_PENALTY = 10.0
#: members simulated per batch call (bounds the memory of the recorded flights)
_CHUNK = 512
#: the shortest training flight, s
MIN_DURATION = 1.0
#: the training flights' control rate, Hz (``SimConfig``'s default)
_CONTROL_HZ = 100.0


class TrainingError(InputError, RuntimeError):
    """Settings the training cannot start from (also a ``RuntimeError``, as before)."""


@dataclass(frozen=True)
class TrainSettings:
    """Settings of a training run (all stored beside the weights).

    Attributes
    ----------
    seed : int
        Seeds the flights and the strategy (>= 0).
    generations : int
        Upper bound on the generations (``budget_s`` may stop it earlier).
    population : int
        Candidates per generation (even: antithetic pairs), besides the mean.
    flights : int
        Randomised training flights, flown by every candidate.
    hidden : int
        Hidden units of each network.
    duration : float
        Length of each flight, s (at least ``MIN_DURATION``; the memory limit bounds it:
        :func:`check_training_memory`).
    sigma : float
        Standard deviation of the perturbations of the weights.
    learning_rate : float
        Adam step size on the weights.
    effort_weight : float
        ``w_u``, the weight of the command-variation ratio.
    budget_s : float
        Wall-clock budget, s: no generation starts that the last one's time says would
        end beyond it.
    mass_rel, inertia_rel : float
        Plant mass and each moment of inertia drawn uniformly within ``+-rel`` of nominal.
    motor_tau_max : float
        Motor time constant drawn uniformly in ``[0, motor_tau_max]``, s (rotor layer on).
    gust_max : float
        Largest horizontal gust force, N (a gust in about 70 % of the flights).
    rotor_fraction : float
        Share of the flights flown through the rotor layer (motor lag, speed limits); the
        others apply U as commanded (``actuators = "ideal"``, as ``quadlab compare``).
    """

    seed: int = 0
    generations: int = 120
    population: int = 32
    flights: int = 32
    hidden: int = 8
    duration: float = 8.0
    sigma: float = 0.15
    learning_rate: float = 0.1
    effort_weight: float = 0.1
    budget_s: float = 360.0
    mass_rel: float = 0.25
    inertia_rel: float = 0.25
    motor_tau_max: float = 0.04
    gust_max: float = 3.0
    rotor_fraction: float = 0.5

    def __post_init__(self) -> None:
        ints = {"seed": 0, "generations": 1, "population": 2, "flights": 1, "hidden": 1}
        for name, lo in ints.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ArgumentError(f"{name} must be an integer >= {lo}, got {v!r}")
        if self.population % 2:
            raise ArgumentError(f"population must be even (antithetic pairs), got "
                                f"{self.population}", "population")
        if self.hidden > 32:
            raise ArgumentError(f"hidden must be at most 32 (the compiled row), got "
                                f"{self.hidden}", "hidden")
        unit = {"duration": " of seconds", "budget_s": " of seconds"}
        for name in ("duration", "sigma", "learning_rate", "budget_s"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ArgumentError(f"{name} must be a finite positive number{unit.get(name, '')}, "
                                 f"got {getattr(self, name)!r}")
        if self.duration < MIN_DURATION:
            raise ArgumentError(f"duration must be at least {MIN_DURATION:g} s (each flight has "
                                f"two waypoint changes per axis and a gust), got "
                                f"{self.duration!r}", "duration")
        for name in ("effort_weight", "motor_tau_max", "gust_max"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ArgumentError(f"{name} must be a number >= 0, got {getattr(self, name)!r}")
        if not 0.0 <= float(self.rotor_fraction) <= 1.0:
            raise ArgumentError(f"rotor_fraction must be in [0, 1], got {self.rotor_fraction!r}")
        for name in ("mass_rel", "inertia_rel"):
            v = float(getattr(self, name))
            if not (0 <= v < 0.9):
                raise ArgumentError(f"{name} must be in [0, 0.9), got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain values."""
        return asdict(self)


@dataclass(frozen=True)
class Flight:
    """One training flight: the plant, its references, start and disturbances (ENU), and
    its actuator model (``"rotors"`` or ``"ideal"``).
    """

    vehicle: Vehicle
    references: ReferenceSchedule
    x0: NDArray[np.float64]
    disturbances: Disturbances
    actuators: str = "rotors"


def training_flights(settings: TrainSettings, nominal: Vehicle) -> list[Flight]:
    """The seeded, randomised training flights of ``settings`` around ``nominal`` (ENU).

    Each starts at rest at (0, 0, 1) m and flies two waypoint changes per axis (x, y in
    +-1.5 m, z in [0.4, 2] m) at random times, half of them a heading step too, and about
    70 % of them meet a gust (random direction, up to ``gust_max`` N, 0.3-1.5 s). The
    evaluation cases of ``quadlab compare`` and the Monte Carlo of docs/pid-nn.md are other
    flights (fixed steps, other seeds).
    """
    rng = np.random.default_rng([settings.seed, 1])
    D = settings.duration
    out: list[Flight] = []
    for _ in range(settings.flights):
        r = rng.uniform(-1.0, 1.0, 4)
        ixx = nominal.Ixx * (1 + settings.inertia_rel * r[1])
        iyy = nominal.Iyy * (1 + settings.inertia_rel * r[2])
        izz = min(nominal.Izz * (1 + settings.inertia_rel * r[3]), 0.98 * (ixx + iyy))
        vehicle = nominal.replace(m=nominal.m * (1 + settings.mass_rel * r[0]), Ixx=ixx,
                                  Iyy=iyy, Izz=izz,
                                  motor_tau=float(rng.uniform(0.0, settings.motor_tau_max)))
        steps: dict[str, list[tuple[float, float]]] = {}
        for axis, lo, hi in (("x", -1.5, 1.5), ("y", -1.5, 1.5), ("z", 0.4, 2.0)):
            t1, t2 = rng.uniform(0.0, 0.3 * D), rng.uniform(0.5 * D, 0.7 * D)
            steps[axis] = [(float(t1), float(rng.uniform(lo, hi))),
                           (float(t2), float(rng.uniform(lo, hi)))]
        if rng.random() < 0.5:
            steps["psi"] = [(float(rng.uniform(0.0, 0.6 * D)), float(rng.uniform(-0.6, 0.6)))]
        refs = ReferenceSchedule(initial=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0), steps=steps)
        if rng.random() < 0.7:
            tg = float(rng.uniform(1.0, D - 2.0)) if D > 3.0 else 0.5 * D
            dur = float(rng.uniform(0.3, 1.5))
            mag, ang = rng.uniform(0.0, settings.gust_max), rng.uniform(0.0, 2 * math.pi)
            fz = float(rng.uniform(-0.3, 0.3) * settings.gust_max)
            dist = Disturbances(force_steps=((tg, float(mag * math.cos(ang)),
                                              float(mag * math.sin(ang)), fz),
                                             (tg + dur, 0.0, 0.0, 0.0)))
        else:
            rng.random(5)  # the same number of draws per flight either way
            dist = Disturbances()
        x0 = np.zeros(12)
        x0[ST_Z] = 1.0
        rotors = len(out) < round(settings.rotor_fraction * settings.flights)
        out.append(Flight(vehicle, refs, x0, dist, "rotors" if rotors else "ideal"))
    return out


def _config(settings: TrainSettings) -> SimConfig:
    return SimConfig(duration=settings.duration, control_hz=_CONTROL_HZ)


def training_bytes(settings: TrainSettings) -> tuple[float, str]:
    """Estimated bytes of one batch call of the training, and how the estimate is made: a
    chunk of members, each recording ``duration x control rate`` rows of
    :data:`quadlab.limits.RECORD_COLUMNS` numbers, twice (the record and the errors made
    from it).
    """
    members = min(_CHUNK, (settings.population + 1) * settings.flights)
    rows = settings.duration * _CONTROL_HZ + 1
    total = 2.0 * members * rows * RECORD_COLUMNS * 8
    return total, (f"{members} flights of {settings.duration:g} s x {_CONTROL_HZ:g} Hz x "
                   f"{RECORD_COLUMNS} recorded columns x 8 bytes, twice")


def check_training_memory(settings: TrainSettings, where: str = "training") -> None:
    """Raise :class:`quadlab.errors.LimitError` (naming ``where``) when a batch call of the
    training would need more memory than the limit (:func:`quadlab.limits.check_memory`).
    """
    estimate, how = training_bytes(settings)
    check_memory(estimate, where, how)


def evaluate(candidates: Sequence[PIDNNParams], flights: Sequence[Flight], nominal: Vehicle,
             config: SimConfig) -> dict[str, NDArray[Any]]:
    """Fly every candidate on every flight (compiled batches; ``config`` with each flight's
    actuator model): arrays (candidates, flights) ``rms`` (RMS position error, m), ``tv``
    (total variation of U2..U4) and ``ok``.
    """
    ctrls = [PIDNN(nominal, "ENU", params=p) for p in candidates]
    pairs = [(c, f) for c in ctrls for f in flights]
    n = len(pairs)
    rms, tv, ok = np.empty(n), np.empty(n), np.zeros(n, dtype=bool)
    pos = [C_X + ST_X, C_X + ST_Y, C_X + ST_Z]
    for act in ("rotors", "ideal"):
        idx = [i for i, (_, f) in enumerate(pairs) if f.actuators == act]
        cfg = replace(config, actuators=act)
        for a in range(0, len(idx), _CHUNK):
            chunk = np.array(idx[a:a + _CHUNK])
            members = [BatchMember(pairs[i][1].vehicle, pairs[i][0], pairs[i][1].references,
                                   pairs[i][1].x0, pairs[i][1].disturbances,
                                   controller_vehicle=nominal) for i in chunk]
            _fly(members, cfg, chunk, pos, rms, tv, ok)
    shape = (len(candidates), len(flights))
    return {"rms": rms.reshape(shape), "tv": tv.reshape(shape), "ok": ok.reshape(shape)}


def _fly(members: list[BatchMember], config: SimConfig, idx: NDArray[np.int64], pos: list[int],
         rms: NDArray[np.float64], tv: NDArray[np.float64], ok: NDArray[np.bool_]) -> None:
    """One batch; its members' measures into ``rms``, ``tv``, ``ok`` at ``idx``."""
    res = simulate_batch(members, config=config, record="full", record_every=config.n_sub)
    rec = res.records
    assert rec is not None
    err = rec[:, :, pos] - rec[:, :, C_R:C_R + 3]
    with np.errstate(invalid="ignore", over="ignore"):
        rms[idx] = np.sqrt(np.mean(np.sum(err**2, axis=2), axis=1))
        tv[idx] = np.sum(np.abs(np.diff(rec[:, :, C_UC + 1:C_UC + 4], axis=1)), axis=(1, 2))
    ok[idx] = (res.status == 0) & np.isfinite(rms[idx])



def objective(ev: dict[str, NDArray[Any]], baseline: dict[str, NDArray[Any]],
              effort_weight: float) -> NDArray[np.float64]:
    """``J`` of each candidate (module docstring) from :func:`evaluate` and the PID's."""
    ok = ev["ok"]
    rms = np.where(ok, ev["rms"], 0.0) / baseline["rms"][0]
    tv = np.where(ok, ev["tv"], 0.0) / np.maximum(baseline["tv"][0], 1e-12)
    return (np.mean(rms, axis=1) + effort_weight * np.mean(tv, axis=1)
            + FAIL_PENALTY * np.mean(~ok, axis=1))


def _centred_ranks(j: NDArray[np.float64]) -> NDArray[np.float64]:
    """Utilities in [-0.5, 0.5], highest for the lowest ``j``."""
    ranks = np.empty(len(j))
    ranks[np.argsort(j)] = np.arange(len(j))
    return 0.5 - ranks / max(len(j) - 1, 1)


@dataclass
class TrainResult:
    """The outcome of :func:`train_pidnn`.

    Attributes
    ----------
    params : PIDNNParams
        The best weights found (the mean with the lowest objective).
    objective, baseline_objective : float
        Their ``J`` and the plain PID's (``1 + effort_weight``) on the training flights.
    rms_ratio : float
        Their mean ``rms / rms_pid`` over the training flights.
    history : list of dict
        One entry per generation: ``generation``, ``objective`` (of the mean), ``best``,
        ``population_best``, ``elapsed_s``.
    settings : TrainSettings
    elapsed_s : float
    stopped : str
        ``"generations"`` or ``"budget"``.
    """

    params: PIDNNParams
    objective: float
    baseline_objective: float
    rms_ratio: float
    history: list[dict[str, float]] = field(default_factory=list)
    settings: TrainSettings = field(default_factory=TrainSettings)
    elapsed_s: float = 0.0
    stopped: str = "generations"

    def provenance(self) -> dict[str, Any]:
        """What to store beside the weights: settings, seed, objectives, how it stopped, the
        command that reproduces them (:func:`train_command`) and the objective history, one
        entry per generation (``generation``, ``objective``, ``best``, ``population_best``,
        exact floats; the timings left out), so that a shorter training with the same
        settings can be checked against it entry for entry.
        """
        import quadlab

        return {"trainer": "quadlab.learn.pidnn (antithetic ES, centred ranks, Adam)",
                "quadlab": getattr(quadlab, "__version__", "unknown"),
                "numpy": np.__version__, "settings": self.settings.to_dict(),
                "seed": self.settings.seed, "objective": self.objective,
                "baseline_objective": self.baseline_objective, "rms_ratio": self.rms_ratio,
                "generations_run": len(self.history), "elapsed_s": round(self.elapsed_s, 1),
                "stopped": self.stopped, "command": train_command(self.settings),
                "history": [{k: v for k, v in e.items() if k != "elapsed_s"}
                            for e in self.history],
                "base": "thesis_gains(frame), all six loops",
                "training_frame": "ENU", "vehicle": "benigno2015 (nominal model)"}


#: the settings ``quadlab train pid-nn`` has an option for, in the order its command gives them
CLI_SETTINGS = ("generations", "budget_s", "seed", "population", "flights", "hidden", "duration")


def train_command(settings: TrainSettings) -> str | None:
    """The ``quadlab train pid-nn`` command of ``settings`` (the options that differ from
    the defaults, without ``--out``), or None when a setting it has no option for differs.
    A training stopped by its budget is not reproduced by it (the generations a budget
    allows depend on the machine): only one stopped by ``generations`` is.
    """
    default = TrainSettings()
    if any(getattr(settings, f) != getattr(default, f)
           for f in settings.to_dict() if f not in CLI_SETTINGS):
        return None
    args = [f"--{f.replace('_', '-')} {_exact(getattr(settings, f))}" for f in CLI_SETTINGS
            if getattr(settings, f) != getattr(default, f)]
    return " ".join(["quadlab train pid-nn", *args])


def _exact(v: float) -> str:
    """``v`` as short as it reads back exactly (3000.0 -> 3000, 8.123456789 unrounded)."""
    short = f"{v:g}"
    return short if float(short) == v else repr(float(v))


def _initial_vector(template: PIDNNParams, rng: np.random.Generator) -> NDArray[np.float64]:
    """Random hidden layers, zero output layers: the PID exactly, with live hidden units."""
    parts = []
    for net in (template.xy, template.z):
        h = net.hidden
        parts += [rng.normal(0.0, 0.7, h * 3), rng.normal(0.0, 0.5, h), np.zeros(h)]
    return np.concatenate(parts)


def train_pidnn(settings: TrainSettings | None = None, nominal: Vehicle | None = None,
                progress: Callable[[dict[str, float]], None] | None = None) -> TrainResult:
    """Train pid-nn's networks on the randomised flights of ``settings`` (module docstring).

    ``nominal`` is the controller's model (default: the thesis vehicle); ``progress`` gets
    each generation's history entry.
    """
    settings = settings or TrainSettings()
    check_training_memory(settings)  # before any flight is recorded
    nominal = nominal or Vehicle.preset("benigno2015")
    t0 = time.perf_counter()
    flights = training_flights(settings, nominal)
    config = _config(settings)
    template = PIDNNParams.zeros(thesis_gains("ENU").replace(loops=LOOPS), settings.hidden)
    baseline = evaluate([template], flights, nominal, config)
    if not np.all(baseline["ok"]):
        raise TrainingError("the plain PID fails a training flight: lower the randomisation "
                            "(mass_rel, inertia_rel, motor_tau_max, gust_max)")
    j_base = float(objective(baseline, baseline, settings.effort_weight)[0])
    rng = np.random.default_rng([settings.seed, 2])
    theta = _initial_vector(template, rng)
    n = theta.size
    m1, m2 = np.zeros(n), np.zeros(n)
    b1, b2, adam_eps = 0.9, 0.999, 1e-8
    pairs = settings.population // 2
    best_j, best_theta = j_base, theta.copy()  # w2 = 0: the initial mean is the PID
    history: list[dict[str, float]] = []
    stopped = "generations"
    last = 0.0
    for gen in range(settings.generations):
        elapsed = time.perf_counter() - t0
        if gen and elapsed + last > settings.budget_s:
            stopped = "budget"
            break
        g0 = time.perf_counter()
        eps = rng.standard_normal((pairs, n))
        cands = [template.with_vector(theta + settings.sigma * e) for e in eps]
        cands += [template.with_vector(theta - settings.sigma * e) for e in eps]
        cands.append(template.with_vector(theta))
        j = objective(evaluate(cands, flights, nominal, config), baseline,
                      settings.effort_weight)
        j_mean = float(j[-1])
        if j_mean < best_j:
            best_j, best_theta = j_mean, theta.copy()
        u = _centred_ranks(j[:-1])
        grad = (u[:pairs] - u[pairs:]) @ eps / (2 * pairs * settings.sigma)  # ascent on u
        m1 = b1 * m1 + (1 - b1) * grad
        m2 = b2 * m2 + (1 - b2) * grad**2
        step = settings.learning_rate * (m1 / (1 - b1 ** (gen + 1))) / (
            np.sqrt(m2 / (1 - b2 ** (gen + 1))) + adam_eps)
        theta = theta + step
        last = time.perf_counter() - g0
        entry = {"generation": gen, "objective": j_mean, "best": best_j,
                 "population_best": float(np.min(j[:-1])),
                 "elapsed_s": time.perf_counter() - t0}
        history.append(entry)
        if progress is not None:
            progress(entry)
    # the last update's mean has not been flown yet
    j_last = float(objective(evaluate([template.with_vector(theta)], flights, nominal, config),
                             baseline, settings.effort_weight)[0])
    if j_last < best_j:
        best_j, best_theta = j_last, theta
    params = template.with_vector(best_theta)
    final = evaluate([params], flights, nominal, config)
    rms_ratio = float(np.mean(final["rms"][0] / baseline["rms"][0]))
    return TrainResult(params, best_j, j_base, rms_ratio, history, settings,
                       time.perf_counter() - t0, stopped)
