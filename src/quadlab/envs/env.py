"""The single environments: :class:`QuadEnv` (``quadlab/Hover-v0``, ``quadlab/Track-v0``).

One vehicle on the compiled engine (an :class:`~quadlab.envs.core.EnvCore` of one member):
each :meth:`QuadEnv.step` is one control period of the plant ``simulate_loop`` flies. The
spaces, maps, reward, termination and randomisation are described in ``docs/envs.md``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .._engine import step as engine
from .config import EnvConfig, EnvStateError, env_config
from .core import OBS_NAMES, STATUS_FLYING, EnvCore, check_seed, physical_action

__all__ = ["QuadEnv", "HoverEnv", "TrackEnv", "spaces_of"]


def spaces_of(cfg: EnvConfig) -> tuple[spaces.Box, spaces.Box]:
    """``(observation_space, action_space)`` of one environment: float32 boxes of
    ``N_OBS`` entries (unbounded) and of 4 normalised actions in [-1, 1].
    """
    obs = spaces.Box(-np.inf, np.inf, (engine.N_OBS,), dtype=np.float32)
    act = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
    return obs, act


class QuadEnv(gym.Env):
    """A quadrotor on quadlab's compiled plant, commanded one control period at a time.

    Parameters
    ----------
    task : {"hover", "track"}
    render_mode : None
        No rendering (quadlab's figures live in :mod:`quadlab.report`).
    **options
        The options of :func:`quadlab.envs.config.env_config` (vehicle, scenario, action,
        frame, episode_seconds, config, disturbances, randomize, reward, target, trajectory,
        init_spread, rate_loop, rate_max, sensors, estimator).

    Observations
    ------------
    22 float32 entries (:data:`~quadlab.envs.OBS_NAMES`): position and velocity errors
    against the reference (world frame), ``R`` (body to world) row by row, body rates, the
    previous action. On the truth (the default) of the true state; with an estimator
    (``estimator="ekf"`` or ``"complementary"`` and ``sensors=``) of the estimate: its
    position, velocity and attitude, and the gyro less the estimated bias, and
    ``info["estimate_error"]`` gives its errors (|position| m, |velocity| m/s, attitude rad,
    |body rates| rad/s). The reward is always computed on the true state (the training
    signal; ``docs/envs.md``).

    Attributes
    ----------
    config : EnvConfig
        The checked configuration (``config.center``, ``config.span``: the action map).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, task: str = "hover", render_mode: str | None = None,
                 **options: Any) -> None:
        self.config = env_config(task, **options)
        self.render_mode = render_mode
        self._core = EnvCore(self.config, 1)
        self.observation_space, self.action_space = spaces_of(self.config)
        self._ended = True

    @property
    def obs_names(self) -> tuple[str, ...]:
        """The names of the observation's entries."""
        return OBS_NAMES

    @property
    def plant_vehicle(self) -> Any:
        """The (randomised) vehicle of the current episode."""
        return self._core.vehicles[0]

    def physical_action(self, action: Any) -> np.ndarray:
        """The physical command of a normalised action (see ``docs/envs.md``)."""
        return physical_action(self.config, action)

    def state(self) -> np.ndarray:
        """The true state (thesis order, 12) at the current instant."""
        m = self._core.members
        if not m.alive[0]:
            return m.xf[0].copy()
        return np.array([self._core.S[0][(engine.R_X + j) * engine.NL] for j in range(12)])

    def _info(self, status: str) -> dict[str, Any]:
        k = int(self._core.members.k[0])
        info: dict[str, Any] = {"status": status, "time": k * self.config.h}
        err = self._core.estimate_error
        if err is not None:  # flying on an estimate: its error, for the logs
            info["estimate_error"] = err[0].copy()
        return info

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode: randomised parameters, phase and initial state from the
        environment's generator (``seed`` reseeds it).
        """
        super().reset(seed=check_seed(seed))
        self._core.rngs[0] = self.np_random
        self._core.reset(np.ones(1, dtype=np.bool_))
        self._ended = False
        return self._core.obs[0].astype(np.float32), self._info(STATUS_FLYING)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One control period with the normalised ``action`` (4 in [-1, 1], clipped)."""
        if self._ended:
            raise EnvStateError("the episode has ended (or not started): call reset() first")
        self._core.step(action)
        terminated, truncated, status = self._core.outcome()
        self._ended = bool(terminated[0] or truncated[0])
        return (self._core.obs[0].astype(np.float32), float(self._core.reward[0]),
                bool(terminated[0]), bool(truncated[0]), self._info(str(status[0])))


class HoverEnv(QuadEnv):
    """``quadlab/Hover-v0``: reach and hold a hover point from randomised initial states."""

    def __init__(self, render_mode: str | None = None, **options: Any) -> None:
        options.pop("task", None)
        super().__init__("hover", render_mode, **options)


class TrackEnv(QuadEnv):
    """``quadlab/Track-v0``: follow a trajectory (circle, figure-eight, ...) from a
    randomised phase.
    """

    def __init__(self, render_mode: str | None = None, **options: Any) -> None:
        options.pop("task", None)
        super().__init__("track", render_mode, **options)
