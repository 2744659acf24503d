"""The vector environment: N vehicles stepped in ONE compiled call per control period.

``gymnasium.make_vec("quadlab/Hover-v0", num_envs=N, vectorization_mode="vector_entry_point")``
returns a :class:`QuadVectorEnv`: an :class:`~quadlab.envs.core.EnvCore` of N members, whose
:func:`quadlab._engine.step.step_members` advances every vehicle in SIMD lanes, the groups in
parallel over the cores. Autoreset is gymnasium's default, next-step
(``AutoresetMode.NEXT_STEP``): the step after a member's episode ends resets it, returns its
first observation with reward 0 and both flags false, and ignores its action. With
``reset(seed=s)`` member ``k`` is seeded ``s + k``, so it equals
``gymnasium.make(id).reset(seed=s + k)`` stepped with the same actions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..errors import InputError
from .config import EnvStateError, env_config
from .core import STATUS_FLYING, EnvCore, check_actions, check_seed, physical_action
from .env import spaces_of

__all__ = ["QuadVectorEnv"]


class QuadVectorEnv(VectorEnv):
    """``num_envs`` quadrotors of one configuration, stepped together.

    Parameters
    ----------
    num_envs : int
    task : {"hover", "track"}
    render_mode : None
    **options
        As :class:`quadlab.envs.QuadEnv`.
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, task: str = "hover", render_mode: str | None = None,
                 **options: Any) -> None:
        self.config = env_config(task, **options)
        self._core = EnvCore(self.config, num_envs)
        self.num_envs = self._core.n
        self.render_mode = render_mode
        self.single_observation_space, self.single_action_space = spaces_of(self.config)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._started = False

    def physical_action(self, actions: Any) -> np.ndarray:
        """The physical commands of normalised actions (N x 4; see ``docs/envs.md``)."""
        return physical_action(self.config, actions)

    @property
    def plant_vehicles(self) -> list[Any]:
        """The (randomised) vehicle of each member's current episode."""
        return list(self._core.vehicles)

    def _infos(self, status: np.ndarray) -> dict[str, Any]:
        k = self._core.members.k
        ones = np.ones(self.num_envs, dtype=np.bool_)
        infos = {"status": status, "_status": ones, "time": k * self.config.h, "_time": ones}
        err = self._core.estimate_error
        if err is not None:  # flying on an estimate: its errors (n x 4), for the logs
            infos["estimate_error"], infos["_estimate_error"] = err.copy(), ones
        return infos

    def reset(self, *, seed: int | list[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every member (``seed``: an int seeds member ``k`` with ``seed + k``; a list
        gives each its own; None keeps the generators, fresh ones on the first reset).
        """
        if isinstance(seed, (list, tuple)):
            for k, s in enumerate(seed):
                check_seed(s, f"seed[{k}]")
        else:
            seed = check_seed(seed)
        super().reset(seed=seed if isinstance(seed, int) else None)
        core = self._core
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise InputError(f"reset(seed=...) needs {self.num_envs} seeds, got {len(seed)}")
            for b, s in enumerate(seed):
                core.rngs[b] = np.random.default_rng(s)
        elif seed is not None or not self._started:
            core.seed_members(seed)
        core.reset(np.ones(self.num_envs, dtype=np.bool_))
        self._autoreset[:] = False
        self._started = True
        status = np.full(self.num_envs, STATUS_FLYING, dtype=object)
        return core.obs.astype(np.float32), self._infos(status)

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        """One control period of every member (next-step autoreset, see the module)."""
        if not self._started:
            raise EnvStateError("call reset() before step()")
        core = self._core
        actions = check_actions(actions, self.num_envs)  # before any member changes
        mask = self._autoreset.copy()
        core.members.alive[mask] = False  # waiting for their reset: not stepped
        core.step(actions)
        terminated, truncated, status = core.outcome()
        reward = core.reward.copy()
        if mask.any():
            core.reset(mask)
            terminated[mask] = False
            truncated[mask] = False
            reward[mask] = 0.0
            status[mask] = STATUS_FLYING
        self._autoreset = terminated | truncated
        return core.obs.astype(np.float32), reward, terminated, truncated, self._infos(status)
