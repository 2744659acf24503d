"""N members of one environment configuration on the compiled engine (no gymnasium here).

:class:`EnvCore` holds the persistent arrays of N members (:mod:`quadlab._engine.step`),
draws each member's episode (randomised vehicle and disturbances, initial state, phase) from
that member's own numpy generator, and steps all of them one control period per compiled
call. The single environment is an :class:`EnvCore` of one member, the vector environment
one of N: the same draws and the same arithmetic, so member ``k`` of a vector equals a
single environment with the same seed.

With an estimator (``EnvConfig.estimation``) each member also carries its sensors and filter
(:class:`quadlab._engine.step.Estimators`), started at every reset from the episode's
disturbance seed (the draw after the randomised parameters, see :meth:`EnvCore._draw`) plus
``sensors.seed``, as a scenario's run seeds them: no extra draw from the member's generator.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from .._args import describe
from .._engine import layout
from .._engine import step as engine
from ..controllers.commands import rate_loop_row
from ..errors import LimitError, VehicleError
from ..frames import frame_signs
from ..limits import check_memory
from ..simulation import INTEGRATORS, MODELS, OUTCOMES, Disturbances
from .config import EnvConfig, EnvError

__all__ = ["EnvCore", "STATUS_FLYING", "OBS_NAMES", "check_actions", "check_seed",
           "ENV_BYTES_PER_MEMBER", "EST_BYTES_PER_MEMBER"]

#: ``info["status"]`` of a member whose episode goes on.
STATUS_FLYING = "flying"
_LEVELS = {"U": engine.LEVEL_U, "rates": engine.LEVEL_RATES, "rotors": engine.LEVEL_ROTORS}
_STATUS_NAMES = np.array([OUTCOMES[c][0].value for c in range(len(OUTCOMES))], dtype=object)

#: The names of the observation's entries, in order.
OBS_NAMES = (("ex", "ey", "ez", "evx", "evy", "evz")
             + tuple(f"R{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3))
             + ("p", "q", "r", "a1", "a2", "a3", "a4"))

#: The most control steps of a tracking episode's reference table (about 1 GB).
MAX_TABLE_STEPS = 10_000_000

#: Bytes of one member of an environment (its arrays, generator and vehicle; measured
#: 4.6 kB at 200,000 members, with a margin).
ENV_BYTES_PER_MEMBER = 6000
#: Bytes of one member's sensors and estimator (:class:`quadlab._engine.step.Estimators`:
#: 9.1 kB of arrays, the GPS history and the covariance most of it).
EST_BYTES_PER_MEMBER = 10000

_DIST_VECTORS = {"wind_x": ("wind_velocity", 0), "wind_y": ("wind_velocity", 1),
                 "wind_z": ("wind_velocity", 2), "gust_x": ("gust_velocity", 0),
                 "gust_y": ("gust_velocity", 1), "gust_z": ("gust_velocity", 2)}


class EnvCore:
    """``n`` members of the configuration ``cfg``, stepped together.

    Parameters
    ----------
    cfg : EnvConfig
    n : int
        Number of members (vehicles).
    """

    def __init__(self, cfg: EnvConfig, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise EnvError(f"num_envs must be a whole number >= 1, got {n!r}")
        per = ENV_BYTES_PER_MEMBER + (EST_BYTES_PER_MEMBER if cfg.estimation else 0)
        try:  # before the members' arrays exist
            check_memory(n * per, "the environment", f"{n} members x {per} bytes")
        except LimitError as exc:
            raise EnvError(f"num_envs = {n}: {exc}") from None
        self.cfg, self.n = cfg, int(n)
        c = cfg.config
        self.dt, self.n_sub = c.dt, c.n_sub
        self.method, self.model = INTEGRATORS.index(c.integrator), MODELS.index(c.model)
        self.sigma, _ = frame_signs(cfg.frame)
        self.level = _LEVELS[cfg.action]
        self.bounds = layout.pack_limits(c)
        self.weights = cfg.reward.as_array()
        self.rl = self._rate_loop_row()
        self.table, self.n_phase = self._reference_table()
        k = max(1, len(cfg.disturbances.force_steps))
        self.members = engine.new_members(self.n, k)
        self.S = engine.group_arrays(self.n)
        self.obs = np.zeros((self.n, engine.N_OBS))
        self.reward = np.zeros(self.n)
        self.zero_action = np.zeros((self.n, 4))
        self.x0 = np.zeros((self.n, 12))
        self.w0 = np.zeros((self.n, 4))
        self.seeds = np.zeros(self.n, dtype=np.int64)
        self.rngs: list[np.random.Generator | None] = [None] * self.n
        #: the plant vehicle and disturbances of each member's current episode
        self.vehicles: list[Any] = [cfg.vehicle] * self.n
        self.episode_disturbances: list[Disturbances] = [cfg.disturbances] * self.n
        #: the members' sensors and estimators (None: they observe the true state)
        self.est = self._estimators()

    @property
    def estimate_error(self) -> np.ndarray | None:
        """``(n, 4)``: each member's estimate minus the truth at its last observation,
        |position| (m), |velocity| (m/s), the attitude error angle (rad) and |body rates|
        (rad/s); None without an estimator.
        """
        return None if self.est is None else self.est.err

    # ------------------------------------------------------------------ set-up
    def _estimators(self) -> Any:
        est = self.cfg.estimation
        if est is None:
            return None
        from .._engine.sensors import pack_estimation

        c = self.cfg.config
        ep = pack_estimation(est.sensors, est.estimator, self.cfg.frame, c.physics_hz,
                             c.control_hz, self.cfg.vehicle.g, c.ground_height)
        return engine.new_estimators(self.n, ep)

    def _rate_loop_row(self) -> np.ndarray:
        cfg, v = self.cfg, self.cfg.vehicle
        g = cfg.rate_loop
        rl = rate_loop_row(g, (v.Ixx, v.Iyy, v.Izz))
        rl[engine.RL_ARM] = v.l
        rl[engine.RL_NSUB] = g.sub_steps(cfg.config.physics_hz, cfg.config.control_hz)
        return rl

    def _reference_table(self) -> tuple[np.ndarray, int]:
        cfg = self.cfg
        if cfg.task == "hover":
            tab = np.zeros((1, layout.N_REF))
            tab[0, layout.REF_POS:layout.REF_POS + 3] = cfg.target[:3]
            tab[0, layout.REF_ATT + 2] = cfg.target[3]
            return tab, 1
        h = cfg.h
        period = getattr(cfg.trajectory, "period", None)
        n_phase = max(1, int(round(period / h))) if period else 1
        n = n_phase + cfg.episode_steps + 1
        if n > MAX_TABLE_STEPS:  # before the table (12 numbers a step) is built
            raise EnvError(f"episode_seconds = {cfg.episode_steps * h:g} s: the tracking task's "
                           f"reference table would have {n:g} steps, beyond {MAX_TABLE_STEPS:g} "
                           f"({MAX_TABLE_STEPS * h:g} s at {1 / h:g} Hz); shorten the episode")
        return layout.reference_table(cfg.trajectory, n, lambda i: i * h), n_phase

    # ------------------------------------------------------------------ episodes
    def _draw(self, b: int, rng: np.random.Generator) -> None:
        """Member ``b``'s next episode from its generator: randomised parameters (in the
        order of their names), the disturbance seed, the phase, the initial state.
        """
        cfg = self.cfg
        veh, dist = cfg.vehicle, cfg.disturbances
        vchanges: dict[str, float] = {}
        dchanges: dict[str, Any] = {}
        tau = None
        for r in cfg.randomize:
            if r.relative:
                f = float(r.dist.sample(1.0, 1, rng)[0])
                names = ("Ixx", "Iyy", "Izz") if r.key == "inertia" else (r.key,)
                for name in names:
                    vchanges[name] = getattr(veh, name) * f
            elif r.key == "motor_tau":
                nominal = veh.motor_tau if cfg.config.motor_tau is None else cfg.config.motor_tau
                tau = max(0.0, float(r.dist.sample(nominal, 1, rng)[0]))
                vchanges["motor_tau"] = tau
            elif r.key in _DIST_VECTORS:
                attr, i = _DIST_VECTORS[r.key]
                vec = list(dchanges.get(attr, getattr(dist, attr)))
                vec[i] = float(r.dist.sample(vec[i], 1, rng)[0])
                dchanges[attr] = tuple(vec)
            else:
                value = float(r.dist.sample(getattr(dist, r.key), 1, rng)[0])
                if RANDOM_NONNEG.get(r.key):
                    value = max(0.0, value)
                dchanges[r.key] = value
        seed = int(rng.integers(0, 2**62))  # turbulence; plus sensors.seed: the sensors
        try:
            plant_vehicle = veh.replace(**vchanges) if vchanges else veh
        except VehicleError as exc:
            raise EnvError(f"randomize drew an invalid vehicle ({exc}); narrow the ranges of "
                           f"{', '.join(sorted(vchanges))}") from None
        try:
            episode = dataclasses.replace(dist, seed=seed, **dchanges)
        except ValueError as exc:
            raise EnvError(f"randomize drew invalid disturbances ({exc})") from None
        offs = int(rng.integers(0, self.n_phase)) if self.n_phase > 1 else 0
        u = rng.uniform(-1.0, 1.0, 12)
        sp = cfg.init_spread
        ref = self.table[min(offs, self.table.shape[0] - 1)]
        x0 = np.zeros(12)
        for a in range(3):
            x0[2 * a] = ref[layout.REF_POS + a] + sp["position"] * u[a]
            x0[2 * a + 1] = ref[layout.REF_VEL + a] + sp["velocity"] * u[3 + a]
        x0[6] = sp["attitude"] * u[6]
        x0[8] = sp["attitude"] * u[7]
        x0[10] = ref[layout.REF_ATT + 2] + sp["yaw"] * u[8]
        x0[7], x0[9], x0[11] = sp["rates"] * u[9], sp["rates"] * u[10], sp["rates"] * u[11]
        gh = cfg.config.ground_height
        if gh is not None and self.sigma * x0[4] < gh:  # start on the ground, at rest there
            x0[4] = self.sigma * gh
            x0[5] = 0.0
        plant = layout.pack_plant(plant_vehicle, cfg.frame, cfg.config, x0)
        env, steps, sensor, seed = layout.pack_environment(episode, cfg.config.rotor_gyroscopic)
        m = self.members
        m.p[b], m.act[b], m.mm[b], m.mminv[b] = plant.p, plant.act, plant.mixer, plant.mixer_inv
        if tau is not None:
            m.act[b, layout.A_TAU] = tau
        m.env[b], m.steps[b], m.sensor[b] = env, steps, sensor
        m.offs[b] = offs
        self.x0[b], self.w0[b], self.seeds[b] = x0, plant.w0, seed
        self.vehicles[b], self.episode_disturbances[b] = plant_vehicle, episode

    def reset(self, mask: np.ndarray) -> None:
        """Start a new episode for every member ``b`` with ``mask[b]`` (drawn from
        ``rngs[b]``); their observations land in :attr:`obs`.
        """
        idx = np.flatnonzero(mask)
        for b in idx:
            rng = self.rngs[b]
            if rng is None:
                rng = self.rngs[b] = np.random.default_rng()
            self._draw(int(b), rng)
        args = (self.S, self.members, np.asarray(mask, dtype=np.bool_), self.x0, self.w0,
                self.seeds, self.table, self.zero_action, self.cfg.h, self.model, self.obs)
        if self.est is None:
            engine.reset_members(*args)
        else:
            engine.reset_members(*args, self.est)

    def command(self, actions: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(a, cmd)``: the actions clipped to [-1, 1] (n x 4) and their physical commands
        ``center + span * a``.
        """
        a = np.clip(check_actions(actions, self.n), -1.0, 1.0)
        return a, self.cfg.center + self.cfg.span * a

    def step(self, actions: Any) -> None:
        """One control period of every live member with the normalised ``actions`` (n x 4);
        observations and rewards land in :attr:`obs` and :attr:`reward`, the outcome in
        ``members.alive`` / ``members.status``.
        """
        a, cmd = self.command(actions)
        step = engine.step_members if self.S.shape[0] > 1 else engine.step_members_serial
        args = (self.S, self.members, cmd, a, self.level, self.rl, self.table, self.bounds,
                self.dt, self.n_sub, self.method, self.model, self.weights, self.obs, self.reward)
        if self.est is None:
            step(*args)
        else:
            step(*args, self.est)

    def outcome(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(terminated, truncated, status)`` of every member after :meth:`step`: ended by an
        outcome, at the time limit, and the status names (``"flying"`` while it goes on).
        """
        m = self.members
        terminated = ~m.alive
        truncated = m.alive & (m.k >= self.cfg.episode_steps)
        status = np.where(terminated, _STATUS_NAMES[m.status],
                          np.where(truncated, "completed", STATUS_FLYING))
        return terminated, truncated, status

    def seed_members(self, seed: int | None, first: int = 0) -> None:
        """Generators for members ``first..n-1`` from ``seed + k`` (member ``k``; numpy's
        PCG64 of ``SeedSequence(seed + k)``, as gymnasium seeds an environment), or fresh
        entropy for None.
        """
        for b in range(first, self.n):
            self.rngs[b] = np.random.default_rng(None if seed is None else seed + b)


#: absolute parameters that cannot be negative (a draw below zero is clipped to 0)
RANDOM_NONNEG = {"gust_duration": True, "drag_linear": True, "drag_quadratic": True,
                 "turbulence_std": True}


def check_seed(seed: Any, name: str = "seed") -> int | None:
    """``seed`` (None or a whole number >= 0), or an EnvError naming it."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise EnvError(f"{name} must be None or a whole number >= 0, got {describe(seed)}")
    return int(seed)


def check_actions(actions: Any, n: int) -> np.ndarray:
    """``actions`` as an ``n x 4`` float array, or an :class:`EnvError` naming the action
    and what it must be: 4 finite numbers (``n x 4`` for a vector of ``n``; one environment
    also takes shape ``(4,)``). Values beyond [-1, 1] are clipped later, not refused.
    """
    shape = "4 numbers, shape (4,)" if n == 1 else f"{n} x 4 numbers, shape ({n}, 4)"
    if isinstance(actions, (str, bytes, dict)) or actions is None:
        raise EnvError(f"action must be {shape} in [-1, 1], got {describe(actions)}")
    try:
        raw = np.asarray(actions)
        if raw.dtype.kind not in "iuf":  # strings, objects, complex numbers, booleans
            raise TypeError
        a = raw.astype(float)
    except (TypeError, ValueError, OverflowError):
        raise EnvError(f"action must be {shape} in [-1, 1], got "
                       f"{describe(actions)}") from None
    if a.shape not in ((n, 4), (4,) if n == 1 else (n, 4)):
        raise EnvError(f"action must be {shape} in [-1, 1], got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise EnvError(f"action must be finite numbers in [-1, 1], got "
                       f"{np.asarray(a).tolist()}")
    return a.reshape(n, 4)


def physical_action(cfg: EnvConfig, a: Any) -> np.ndarray:
    """The physical command of a normalised action (clipped to [-1, 1]): U1..U4 (N, N, N,
    N m), thrust (N) and body rates (rad/s), or rotor speeds (rad/s).
    """
    arr = np.asarray(a) if not isinstance(a, (str, bytes, dict)) and a is not None else None
    n = arr.shape[0] if arr is not None and arr.ndim == 2 else 1
    a = check_actions(a, n)
    if arr is not None and arr.ndim == 1:
        a = a[0]
    return cfg.center + cfg.span * np.clip(a, -1.0, 1.0)
