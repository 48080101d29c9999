"""Environment construction, in one place for every algorithm and baseline."""

from __future__ import annotations

import copy
import functools
import importlib.util
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import DoubleToFloat, EnvBase, EnvCreator, GymWrapper, TransformedEnv
from torchrl.envs.transforms import Compose, VecNormV2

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
        self._observation = None  # the last one gymnasium returned (before any normaliser)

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
        obs, info = self.env.reset(seed=seed, options=options)
        self._observation = obs
        return obs, info

    def step(self, action):
        self._actions.append(np.array(action, copy=True))
        obs, *rest = self.env.step(action)
        self._observation = obs
        return obs, *rest

    def snapshot(self) -> dict:
        """What :meth:`restore` needs; plain Python and tensors (``torch.load``-safe)."""
        if self._reset_from is None:
            raise RuntimeError("the env was never reset: nothing to snapshot")
        actions = torch.as_tensor(np.stack(self._actions)) if self._actions else None
        observation = torch.as_tensor(np.array(self._observation, copy=True))
        return {
            "reset_from": copy.deepcopy(self._reset_from),
            "actions": actions,
            "observation": observation,
        }

    def restore(self, snapshot: dict):
        """Bring this env to the snapshot's state; returns the current observation.

        ``RuntimeError`` when the replay does not end at the snapshot's observation (a
        snapshot of another env or another gymnasium version)."""
        reset_from = snapshot["reset_from"]
        if "seed" in reset_from:
            obs, _ = self.reset(seed=reset_from["seed"])
        else:
            self.unwrapped.np_random.bit_generator.state = copy.deepcopy(reset_from["rng"])
            obs, _ = self.reset()
        actions = snapshot["actions"]
        for action in [] if actions is None else actions.numpy():
            obs, *_ = self.step(action)
        expected = snapshot.get("observation")  # absent from older snapshots
        if expected is not None and not torch.equal(torch.as_tensor(np.asarray(obs)), expected):
            raise RuntimeError("replaying the snapshot did not reproduce the env's observation")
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
    """Replay :func:`snapshot_env`'s output into ``env``; returns the observations ``[n, ...]``.

    They are gymnasium's, before any transform: with ``normalize_observations`` they are
    the raw observations, which the replay has already checked against the snapshot's
    (a normalised observation depends on the statistics at the step it was made)."""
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


#: The observation key that :func:`make_env`'s normaliser standardises in place.
OBSERVATION_KEY = "observation"
#: Names of the running statistics in :func:`normalization_state` (plain tensors).
NORMALIZATION_KEYS = ("mean", "mean_square", "count")
#: The file of a run directory that holds :func:`normalization_state` (``torch.save``).
NORMALIZATION_FILE = "normalization.pt"


class RunningObservationNorm(VecNormV2):
    """``VecNormV2`` whose variance ``E[s^2] - E[s]^2`` never goes below 0.

    TorchRL's ``VecNormV2`` takes the square root of that difference as it is: for a
    dimension that is (nearly) constant, float32 rounding makes it slightly negative and
    the normalised observation NaN (BipedalWalker's reset observation, identical in every
    copy, does this at its 18th dimension). Clamped at 0, such a dimension gets the
    ``eps`` scale instead, as VecNormalize's ``sqrt(var + eps)`` would.
    """

    def _norm(self, data, loc, var, count):
        var = var.apply(lambda v, m: torch.maximum(v, m.pow(2)), loc)
        return super()._norm(data, loc, var, count)

    def _get_loc_scale(self, loc_only: bool = False) -> tuple:
        loc, scale = super()._get_loc_scale(loc_only)
        if scale is not None:
            scale = scale.apply(lambda x: torch.nan_to_num(x, nan=self.eps))
        return loc, scale


def observation_normalizer() -> VecNormV2:
    """TorchRL's running observation normaliser as :func:`make_env` appends it
    (``normalize_observations``, beyond the paper; rl-baselines3-zoo's ``VecNormalize``).

    ``VecNormV2`` (:class:`RunningObservationNorm`) replaces ``"observation"`` by ``(s - m) / max(sqrt(v), 1e-4)``, with
    ``m`` and ``v`` the running mean and variance of every observation seen so far (each
    step of every copy, and the reset observations), counted with equal weight
    (``decay=1``, VecNormalize's cumulative statistics) and pooled over the copies
    (``reduce_batch_dims``), so one set of statistics serves any ``num_envs``. Unlike
    VecNormalize it neither clips the result nor normalises rewards.
    """
    return RunningObservationNorm(in_keys=[OBSERVATION_KEY], decay=1.0, reduce_batch_dims=True)


def _append_normalizer(env: EnvBase) -> TransformedEnv:
    with warnings.catch_warnings():
        # VecNormV2 calls batched containers "experimental"; the statistics pool the
        # batch (reduce_batch_dims), which is what a vector env of copies needs.
        warnings.filterwarnings(
            "ignore", message="Support of RunningObservationNorm", category=UserWarning
        )
        return env.append_transform(observation_normalizer())


def find_normalizer(env: EnvBase) -> VecNormV2 | None:
    """The observation normaliser of an env built by :func:`make_env`, or ``None``."""
    if not isinstance(env, TransformedEnv):
        return None
    transform = env.transform
    transforms = list(transform) if isinstance(transform, Compose) else [transform]
    found = [t for t in transforms if isinstance(t, VecNormV2)]
    return found[-1] if found else None


def _statistics(normalizer: VecNormV2) -> dict[str, TensorDict]:
    return {"loc": normalizer._loc, "var": normalizer._var, "count": normalizer._count}


def normalization_state(env) -> dict[str, torch.Tensor] | None:
    """The running statistics of ``env``'s observation normaliser, or ``None`` without one.

    ``env``: an env of :func:`make_env`, or a factory of :func:`env_factory` (whose
    envs, in any process, share one set of statistics). Plain tensors, cloned
    (``torch.save``/``torch.load(weights_only=True)``-safe): ``mean`` ``E[s]`` and
    ``mean_square`` ``E[s^2]`` per observation dimension, ``count`` the observations
    counted. :func:`load_normalization_state` restores them.
    """
    if isinstance(env, EnvCreator):
        stats = _creator_statistics(env)
    elif not isinstance(env, EnvBase):
        return None  # a factory of env_factory without normalize_observations
    else:
        normalizer = find_normalizer(env)
        if normalizer is None:
            return None
        stats = {key: value[OBSERVATION_KEY] for key, value in _statistics(normalizer).items()}
    return {
        name: stats[key].detach().clone()
        for name, key in zip(NORMALIZATION_KEYS, ("loc", "var", "count"), strict=True)
    }


def load_normalization_state(env, state: dict, *, frozen: bool = True) -> None:
    """Restore :func:`normalization_state`'s statistics into ``env``'s normaliser.

    ``frozen`` (the default, for evaluation) stops them from updating
    (``VecNormV2.freeze``): every observation is then standardised by the training run's
    statistics. ``env`` may also be a normalising :func:`env_factory` (to resume a run
    with workers; ``frozen=False`` only: its envs keep updating them). ``ValueError``,
    before anything is changed, when ``env`` has no normaliser or ``state`` does not fit.
    """
    normalizer = None
    if isinstance(env, EnvCreator):
        if frozen:
            raise ValueError("an env factory's shared statistics keep updating: pass frozen=False")
        targets = _creator_statistics(env)
    else:
        normalizer = find_normalizer(env) if isinstance(env, EnvBase) else None
        if normalizer is None:
            raise ValueError(
                "the env has no observation normaliser: build it with "
                "make_env(..., normalize_observations=True)"
            )
        targets = {key: value[OBSERVATION_KEY] for key, value in _statistics(normalizer).items()}
    if not isinstance(state, dict) or set(state) != set(NORMALIZATION_KEYS):
        got = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise ValueError(
            f"normalization statistics must hold {list(NORMALIZATION_KEYS)}, got {got}"
        )
    pairs = [
        (name, state[name], targets[key])
        for name, key in zip(NORMALIZATION_KEYS, ("loc", "var", "count"), strict=True)
    ]
    for name, value, target in pairs:  # every check before the first copy
        if not isinstance(value, torch.Tensor) or value.shape != target.shape:
            shape = tuple(value.shape) if isinstance(value, torch.Tensor) else type(value).__name__
            raise ValueError(
                f"normalization statistic {name!r} has shape {shape}, the env's "
                f"observations need {tuple(target.shape)}: written for another task?"
            )
        if value.is_floating_point() and not torch.isfinite(value).all():
            raise ValueError(f"normalization statistic {name!r} holds NaN or infinite values")
    for _, value, target in pairs:
        target.copy_(value)
    if normalizer is not None:
        normalizer.initialized.fill_(True)
        normalizer.freeze() if frozen else normalizer.unfreeze()


def make_env(
    name: str,
    *,
    num_envs: int = 8,
    max_steps: int | None = None,
    seed: int | None = None,
    normalize_observations: bool = False,
) -> EnvBase:
    """A TorchRL env over ``num_envs`` copies of task ``name`` in one process.

    The copies run in a gymnasium ``SyncVectorEnv`` with autoreset disabled, so TorchRL
    resets finished copies itself (faster, and episode boundaries stay exact), each
    capped at ``max_steps`` (T) steps (default: the task's limit, :attr:`EnvSpec.max_steps`). Discrete actions are integer indices
    (``Categorical`` spec); continuous ones keep gymnasium's ``Box`` bounds (a
    ``Bounded`` spec; the tasks clip out-of-range actions themselves).
    ``normalize_observations`` (beyond the paper) appends :func:`observation_normalizer`
    after the other transforms: ``"observation"`` is standardised in place, so policies
    keep reading ``"observation"``.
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
    if normalize_observations:
        env = _append_normalizer(env)
    if seed is not None:
        env.set_seed(seed)
    return env


def env_factory(
    name: str, *, normalize_observations: bool = False, wrapper=None, **kwargs
) -> Callable[[], EnvBase]:
    """A picklable zero-argument factory for :func:`make_env` (for spawned collectors).

    ``wrapper``, a picklable callable, is applied to the ``functools.partial`` of
    :func:`make_env` (a factory of its own that prepares the worker, then calls it).
    With ``normalize_observations`` the result is TorchRL's ``EnvCreator`` over that,
    which keeps the normaliser's statistics (and its lock) in shared memory: every env it
    builds, in whichever process, updates and uses the same statistics, which start
    empty, and :func:`normalization_state` reads them from the factory. (A collector
    shares them only when it is handed the ``EnvCreator`` itself: wrapped in anything
    else, each worker would get a copy. Hence ``wrapper`` goes inside.)
    """
    factory = functools.partial(
        make_env, name, normalize_observations=normalize_observations, **kwargs
    )
    if wrapper is not None:
        factory = wrapper(factory)
    if not normalize_observations:
        return factory
    creator = EnvCreator(factory)  # builds one env here to take its statistics
    for tensor in _creator_statistics(creator).values():
        tensor.zero_()  # forget the probe's reset and step
    return creator


def _creator_statistics(creator: EnvCreator) -> dict[str, torch.Tensor]:
    """``{"loc"|"var"|"count": tensor}`` of the normaliser whose state ``creator`` shares."""
    sep = RunningObservationNorm.SEP
    for key, value in creator.state_dict().items():
        if key.endswith("_extra_state") and isinstance(value, dict):
            stats = {
                k.split(sep)[0]: v for k, v in value.items() if k.endswith(sep + OBSERVATION_KEY)
            }
            if set(stats) == {"loc", "var", "count"}:
                return stats
    raise ValueError("the env factory holds no observation normaliser")
