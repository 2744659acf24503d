"""Gymnasium environments on quadlab's compiled core (``pip install gymnasium``: the ``gym`` extra).

Importing this package registers

* ``quadlab/Hover-v0``: reach and hold a hover point from randomised initial states;
* ``quadlab/Track-v0``: follow a trajectory of :mod:`quadlab.simulation.trajectory` (a
  circle by default, a figure-eight, any trajectory object, or a scenario's) from a
  randomised phase.

Both step quadlab's own plant (the quaternion plant, actuators and disturbances of
``simulate_loop``) one control period per step, and both have a vector form that steps N
vehicles in one compiled call::

    import gymnasium as gym
    import quadlab.envs  # noqa: F401  (registers the environments)

    env = gym.make("quadlab/Hover-v0", action="rates", randomize={"m": ("uniform", 0.8, 1.2)})
    venv = gym.make_vec("quadlab/Hover-v0", num_envs=1024,
                        vectorization_mode="vector_entry_point")

Spaces, action maps, reward, termination and randomisation: ``docs/envs.md``. Importing
this package sets ``OMP_WAIT_POLICY=PASSIVE`` for the whole process unless it is already set
(why and how to override: the "Throughput" section of ``docs/envs.md``). The same
environments without gymnasium's registry: :class:`QuadEnv`, :class:`QuadVectorEnv`, and
:func:`env_config` (the checked options) with :class:`EnvCore` (N members, plain numpy).
"""

from __future__ import annotations

from .._extras import install_hint
from . import _omp  # first: OMP_WAIT_POLICY=PASSIVE for the process unless set (see _omp)

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - exercised by a test that hides gymnasium
    raise ImportError(f"quadlab.envs needs gymnasium: {install_hint('gym')}") \
        from exc

from .config import (
    ACTION_LEVELS,
    RANDOMIZE_KEYS,
    TASKS,
    EnvConfig,
    EnvError,
    EnvStateError,
    RewardWeights,
    env_config,
)
from .core import OBS_NAMES, EnvCore
from .env import HoverEnv, QuadEnv, TrackEnv
from .vector import QuadVectorEnv

#: Who chose ``OMP_WAIT_POLICY`` for this process: ``"environment"`` (set before
#: ``import quadlab.envs``) or ``"quadlab.envs"`` (its default ``PASSIVE``, set on import).
OMP_WAIT_POLICY_SOURCE = _omp.SOURCE

__all__ = ["ACTION_LEVELS", "RANDOMIZE_KEYS", "TASKS", "OBS_NAMES", "EnvConfig", "EnvError",
           "EnvStateError",
           "RewardWeights", "env_config", "EnvCore", "QuadEnv", "HoverEnv", "TrackEnv",
           "QuadVectorEnv", "ENV_IDS", "OMP_WAIT_POLICY_SOURCE", "register"]

#: The ids this package registers.
ENV_IDS = ("quadlab/Hover-v0", "quadlab/Track-v0")


def register() -> None:
    """Register the environments with gymnasium (done on import; idempotent)."""
    for env_id, task in zip(ENV_IDS, TASKS):
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(env_id, entry_point="quadlab.envs.env:QuadEnv",
                           vector_entry_point="quadlab.envs.vector:QuadVectorEnv",
                           kwargs={"task": task})


register()
