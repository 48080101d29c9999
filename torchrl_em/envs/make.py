"""Environment construction, in one place for every algorithm and baseline."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gymnasium as gym
from torchrl.envs import EnvBase, GymWrapper


@dataclass(frozen=True)
class EnvSpec:
    """A named task of the paper's experiments (section V)."""

    gym_id: str
    #: undiscounted mean return over 100 consecutive episodes that counts as solved
    solve_threshold: float | None


ENVS: dict[str, EnvSpec] = {
    "cartpole": EnvSpec("CartPole-v1", 195.0),
    "lunarlander": EnvSpec("LunarLander-v3", 200.0),
}


def env_spec(name: str) -> EnvSpec:
    try:
        return ENVS[name]
    except KeyError:
        raise ValueError(f"unknown env {name!r}; choose one of {sorted(ENVS)}") from None


def _make_gym_env(gym_id: str, max_steps: int) -> gym.Env:
    return gym.make(gym_id, max_episode_steps=max_steps)


def make_env(
    name: str, *, num_envs: int = 8, max_steps: int = 200, seed: int | None = None
) -> EnvBase:
    """A TorchRL env over ``num_envs`` copies of task ``name`` in one process.

    The copies run in a gymnasium ``SyncVectorEnv`` with autoreset disabled, so TorchRL
    resets finished copies itself (faster, and episode boundaries stay exact), each
    capped at ``max_steps`` (T) steps. Actions are integer indices (``Categorical`` spec).
    Collection-heavy code should call ``torch.set_num_threads(1)``.
    """
    spec = env_spec(name)
    if num_envs <= 0:
        raise ValueError(f"num_envs must be positive, got {num_envs}")
    if max_steps <= 0:
        raise ValueError(f"max_steps (T) must be positive, got {max_steps}")
    factory = functools.partial(_make_gym_env, spec.gym_id, max_steps)
    vector_env = gym.vector.SyncVectorEnv(
        [factory] * num_envs, autoreset_mode=gym.vector.AutoresetMode.DISABLED
    )
    env = GymWrapper(vector_env, categorical_action_encoding=True)
    if seed is not None:
        env.set_seed(seed)
    return env


def env_factory(name: str, **kwargs) -> functools.partial:
    """A picklable zero-argument factory for :func:`make_env` (for spawned collectors)."""
    return functools.partial(make_env, name, **kwargs)
