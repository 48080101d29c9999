"""Environment construction, in one place for every algorithm and baseline."""

from __future__ import annotations

import copy
import functools
import importlib.util
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import DoubleToFloat, EnvBase, GymWrapper, TransformedEnv

from torchrl_em.envs.discretize import JointActionDiscretizer


@dataclass(frozen=True)
class EnvSpec:
    """A named task: a gymnasium environment, its episode limit ``T`` and solve level.

    A task's name says its episode limit wherever it differs from the gymnasium
    environment's own (``-t200``: the paper's T = 200). BipedalWalker's native torques are
    ``bipedalwalker-continuous*``; ``bipedalwalker-t200`` is the paper's 81 joint actions.
    """

    gym_id: str
    #: undiscounted mean return over 100 consecutive episodes that counts as solved
    solve_threshold: float | None
    #: ``T``, the episode limit (gymnasium's own unless the name says otherwise)
    max_steps: int
    #: continuous actions replaced by :class:`JointActionDiscretizer`'s joint indices
    discretize: bool = False
    #: a module the task needs beyond the base install (its optional extra has the same name)
    requires: str | None = None
    #: one of the paper's tasks (section V, Table I): ``torchrl-em reproduce`` runs these
    paper: bool = False


ENVS: dict[str, EnvSpec] = {
    # The paper's CartPole: gymnasium's CartPole-v0 task (200 steps, solved at 195), built
    # from CartPole-v1's registration (the same dynamics; v0's warns that it is outdated).
    "cartpole": EnvSpec("CartPole-v1", 195.0, 200, paper=True),
    "lunarlander": EnvSpec("LunarLander-v3", 200.0, 1000),
    # The paper's LunarLander: episodes cut at T = 200 (gymnasium's limit is 1000).
    "lunarlander-t200": EnvSpec("LunarLander-v3", 200.0, 200, paper=True),
    # The paper's BipedalWalker: 4 continuous joint torques discretized to {-1, 0, +1}^4 =
    # 81 joint actions, T = 200. Gymnasium's 300 needs its 1600-step episodes: no threshold.
    "bipedalwalker-t200": EnvSpec("BipedalWalker-v3", None, 200, discretize=True, paper=True),
    # Continuous actions (beyond the paper), for Gaussian policies (torchrl_em.models.make_actor).
    # Pendulum has no gymnasium threshold; -200 over its 200 steps is the usual "solved"
    # (SB3 zoo's and most reports' level: the pole swung up and held within ~10 steps).
    "pendulum": EnvSpec("Pendulum-v1", -200.0, 200),
    # LunarLander-v3 with continuous=True: 2 throttles in [-1, 1]; gymnasium's threshold.
    "lunarlander-continuous": EnvSpec("LunarLanderContinuous-v3", 200.0, 1000),
    "lunarlander-continuous-t200": EnvSpec("LunarLanderContinuous-v3", 200.0, 200),
    # BipedalWalker-v3's 4 native torques in [-1, 1]: gymnasium's task, and at T = 200.
    "bipedalwalker-continuous": EnvSpec("BipedalWalker-v3", 300.0, 1600),
    "bipedalwalker-continuous-t200": EnvSpec("BipedalWalker-v3", None, 200),
    # MuJoCo (pip install torchrl-em[mujoco]); gymnasium's limits and thresholds.
    "hopper": EnvSpec("Hopper-v5", 3800.0, 1000, requires="mujoco"),
    "halfcheetah": EnvSpec("HalfCheetah-v5", 4800.0, 1000, requires="mujoco"),
}

#: Former task names, for the error that names their successor.
RENAMED_ENVS = {
    "bipedalwalker": "bipedalwalker-t200 (the paper's 81 joint actions, T = 200)",
}


def env_spec(name: str) -> EnvSpec:
    try:
        return ENVS[name]
    except KeyError:
        if name in RENAMED_ENVS:
            raise ValueError(f"env {name!r} is now named {RENAMED_ENVS[name]}") from None
        raise ValueError(f"unknown env {name!r}; choose one of {sorted(ENVS)}") from None


class ReplayableEnv(gym.Wrapper):
    """Remembers how to rebuild the env's current state: the RNG state (or seed) of its
    last reset and the actions taken since.

    Box2D worlds (LunarLander, BipedalWalker) cannot be pickled, so a checkpoint stores
    this :meth:`snapshot` instead, and :meth:`restore` replays it into a fresh copy of the
    env: same RNG state, same reset, same actions, hence the same physics (gymnasium's
    environments are deterministic given their RNG). Written here: neither gymnasium nor
    TorchRL can save a running Box2D env.

    BipedalWalker reuses one Box2D world across resets, and that world's internal order
    (hence the float rounding of later episodes) depends on every earlier episode; each
    reset here starts the episode in a fresh world instead, as LunarLander already does,
    so an episode depends only on its RNG state and its actions.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._reset_from: dict | None = None
        self._actions: list = []

    def reset(self, *, seed=None, options=None):
        base = self.unwrapped
        world = getattr(base, "world", None)
        if world is not None and hasattr(base, "_destroy"):
            base._destroy()
            base.world = type(world)(gravity=world.gravity)
        if seed is not None:
            self._reset_from = {"seed": int(seed)}
        else:
            self._reset_from = {"rng": copy.deepcopy(self.unwrapped.np_random.bit_generator.state)}
        self._actions = []
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self._actions.append(np.array(action, copy=True))
        return self.env.step(action)

    def snapshot(self) -> dict:
        """What :meth:`restore` needs; plain Python and tensors (``torch.load``-safe)."""
        if self._reset_from is None:
            raise RuntimeError("the env was never reset: nothing to snapshot")
        actions = torch.as_tensor(np.stack(self._actions)) if self._actions else None
        return {"reset_from": copy.deepcopy(self._reset_from), "actions": actions}

    def restore(self, snapshot: dict):
        """Bring this env to the snapshot's state; returns the current observation."""
        reset_from = snapshot["reset_from"]
        if "seed" in reset_from:
            obs, _ = self.reset(seed=reset_from["seed"])
        else:
            self.unwrapped.np_random.bit_generator.state = copy.deepcopy(reset_from["rng"])
            obs, _ = self.reset()
        actions = snapshot["actions"]
        for action in [] if actions is None else actions.numpy():
            obs, *_ = self.step(action)
        return obs


def _make_gym_env(gym_id: str, max_steps: int) -> gym.Env:
    return ReplayableEnv(gym.make(gym_id, max_episode_steps=max_steps))


def _sub_envs(env: EnvBase) -> list[ReplayableEnv]:
    if isinstance(env, TransformedEnv):
        env = env.base_env
    vector_env = env._env  # GymWrapper keeps the gymnasium env here
    return list(vector_env.envs)


def snapshot_env(env: EnvBase) -> list[dict]:
    """Per-copy :meth:`ReplayableEnv.snapshot` of an env built by :func:`make_env`."""
    return [sub.snapshot() for sub in _sub_envs(env)]


def restore_env(env: EnvBase, snapshots: list[dict]) -> torch.Tensor:
    """Replay :func:`snapshot_env`'s output into ``env``; returns the observations ``[n, ...]``."""
    subs = _sub_envs(env)
    if len(subs) != len(snapshots):
        raise ValueError(f"snapshot holds {len(snapshots)} env copies, the env has {len(subs)}")
    return torch.as_tensor(
        np.stack([sub.restore(s) for sub, s in zip(subs, snapshots, strict=True)])
    )


def check_requirements(name: str) -> None:
    """Raise a clear ``ImportError`` when task ``name`` needs a package that is missing."""
    spec = env_spec(name)
    if spec.requires is not None and importlib.util.find_spec(spec.requires) is None:
        raise ImportError(
            f"env {name!r} needs the {spec.requires!r} package: pip install "
            f"'torchrl-em[{spec.requires}]'"
        )


def wrap_gym_env(gym_env, name: str, **wrapper_kwargs) -> EnvBase:
    """A gymnasium env (or vector env) of task ``name`` as the TorchRL env every entry
    point uses: integer discrete actions, BipedalWalker's 81 joint actions where the task
    asks for them, float32 observations (MuJoCo's are float64)."""
    env = GymWrapper(gym_env, categorical_action_encoding=True, **wrapper_kwargs)
    if env_spec(name).discretize:
        return TransformedEnv(env, JointActionDiscretizer())
    if env.observation_spec["observation"].dtype == torch.float64:
        return TransformedEnv(env, DoubleToFloat())
    return env


def make_env(
    name: str, *, num_envs: int = 8, max_steps: int | None = None, seed: int | None = None
) -> EnvBase:
    """A TorchRL env over ``num_envs`` copies of task ``name`` in one process.

    The copies run in a gymnasium ``SyncVectorEnv`` with autoreset disabled, so TorchRL
    resets finished copies itself (faster, and episode boundaries stay exact), each
    capped at ``max_steps`` (T) steps (default: the task's limit, :attr:`EnvSpec.max_steps`). Discrete actions are integer indices
    (``Categorical`` spec); continuous ones keep gymnasium's ``Box`` bounds (a
    ``Bounded`` spec; the tasks clip out-of-range actions themselves).
    Collection-heavy code should call ``torch.set_num_threads(1)``.
    """
    spec = env_spec(name)
    check_requirements(name)
    if num_envs <= 0:
        raise ValueError(f"num_envs must be positive, got {num_envs}")
    if max_steps is None:
        max_steps = spec.max_steps
    if max_steps <= 0:
        raise ValueError(f"max_steps (T) must be positive, got {max_steps}")
    factory = functools.partial(_make_gym_env, spec.gym_id, max_steps)
    vector_env = gym.vector.SyncVectorEnv(
        [factory] * num_envs, autoreset_mode=gym.vector.AutoresetMode.DISABLED
    )
    env = wrap_gym_env(vector_env, name)
    if seed is not None:
        env.set_seed(seed)
    return env


def env_factory(name: str, **kwargs) -> functools.partial:
    """A picklable zero-argument factory for :func:`make_env` (for spawned collectors)."""
    return functools.partial(make_env, name, **kwargs)
