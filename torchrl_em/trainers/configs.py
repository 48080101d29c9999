"""Hydra configs of the algorithm trainers, beside TorchRL's own (``PPOTrainerConfig`` ...).

``LEMTrainerConfig``, ``CBEMTrainerConfig`` and ``TRPOTrainerConfig`` are dataclasses with a
``_target_``, as in ``torchrl.trainers.algorithms.configs.trainers``; ``EMEnvConfig`` builds
:func:`torchrl_em.envs.make_env`. :func:`register_configs` stores them in Hydra's
``ConfigStore`` next to TorchRL's groups (importing this module does it, after importing
TorchRL's configs, which register theirs), so one YAML composes both::

    defaults:
      - env: cartpole          # ours: cartpole | lunarlander | bipedalwalker | pendulum ...
      - collector: sync        # TorchRL's CollectorConfig
      - logger: csv            # TorchRL's CSVLoggerConfig (tensorboard, wandb, ...)
      - trainer: lem           # ours: lem | cbem | trpo
      - _self_

and ``hydra.utils.instantiate(cfg.trainer).train()`` runs it (``examples/hydra/train.py``).

The collector config must be partial (``_partial_: true``): the trainer builds the
policy from the env's specs (categorical, or Gaussian for continuous actions) (``hidden`` sizes) and hands it to the collector,
so that the collector runs the very module the update trains. Hydra itself rejects a key a
config does not declare and a value of the wrong type; the trainers raise ``ValueError`` for
bad values (``mu: 1``, ``delta: 0``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Optional

import torch
from omegaconf import MISSING
from torchrl.collectors import BaseCollector
from torchrl.envs import EnvBase
from torchrl.trainers.algorithms import configs as torchrl_configs  # registers TorchRL's
from torchrl.trainers.algorithms.configs.envs import EnvConfig
from torchrl.trainers.algorithms.configs.trainers import TrainerConfig

from torchrl_em.config.schema import ALGO_CONFIGS, LEMConfig, TrainConfig, setting_info
from torchrl_em.envs.make import ENVS
from torchrl_em.models import make_actor
from torchrl_em.trainers.algorithms import CBEMTrainer, LEMTrainer, TRPOTrainer

__all__ = [
    "CBEMTrainerConfig",
    "EMEnvConfig",
    "EpisodeTrainerConfig",
    "LEMTrainerConfig",
    "TRPOTrainerConfig",
    "register_configs",
]


@dataclass
class EMEnvConfig(EnvConfig):
    """:func:`torchrl_em.envs.make_env` as a Hydra node (TorchRL's ``EnvConfig`` base).

    Partial by default: it instantiates to an env *factory*, which the collector calls for
    its env and the trainer for a probe of the specs.

    Attributes:
        name: one of :data:`torchrl_em.envs.ENVS` (``cartpole``, ``lunarlander``,
            ``bipedalwalker-t200``; beyond the paper ``pendulum``, ``lunarlander-continuous``, ...).
        num_envs: copies stepped together in one process.
        max_steps: ``T``, the episode cap; ``null``: the task's limit (``cartpole`` 200,
            ``lunarlander`` 1000, ``lunarlander-t200`` 200, ...).
        seed: seed of the copies (``None``: unseeded).
        normalize_observations: beyond the paper: standardise observations with running
            statistics (the setting of the same name in ``TrainConfig``).
    """

    name: str = "cartpole"
    num_envs: int = 8
    max_steps: Optional[int] = None  # noqa: UP045 (OmegaConf)
    seed: Optional[int] = 0  # noqa: UP045 (OmegaConf)
    normalize_observations: bool = TrainConfig.normalize_observations
    _target_: str = "torchrl_em.envs.make_env"
    _partial_: bool = True

    def __post_init__(self) -> None:  # TorchRL's EnvConfig would reset _partial_ to False
        if self.name not in ENVS:
            raise ValueError(f"unknown env {self.name!r}; choose one of {sorted(ENVS)}")


@dataclass
class EpisodeTrainerConfig(TrainerConfig):
    """Fields shared by the whole-episode trainers (:class:`~torchrl_em.trainers.EpisodeTrainer`).

    Attributes:
        env: a *partial* env config (``EMEnvConfig`` or one of TorchRL's, e.g. ``GymEnv``
            with ``categorical_action_encoding`` either way), probed for the specs.
        collector: a *partial* TorchRL collector config (it receives ``policy=``).
        total_frames: env steps to collect.
        logger: a TorchRL logger config, or ``None``.
        actor_network: a policy module config of your own (a ``ProbabilisticActor``);
            ``null``: a tanh MLP of ``hidden`` widths built from the env's specs
            (categorical, or Gaussian for continuous actions).
        hidden: tanh hidden sizes of the default policy (Table I: 32x32 CartPole, 150x150).
        log_std, init_log_std: beyond the paper, the default Gaussian policy's log-std
            (continuous actions; as ``torchrl-em train --log-std / --init-log-std``).
        mu, capacity, max_steps, min_episodes: the repository ``D`` (episodes per update,
            size, ``T``: ``null`` reads the env's time limit, episodes before the first
            update).
        min_new_episodes: beyond the paper, skip updates until this many episodes ended
            since the last one (0: an update after every batch).
        progress_bar, seed, log_interval, save_trainer_interval, save_trainer_file,
        checkpoint, frame_skip: as in ``torchrl.trainers.Trainer``.
    """

    env: Any = MISSING
    collector: Any = MISSING
    total_frames: int = MISSING
    logger: Any = None
    actor_network: Any = None
    hidden: list[int] = field(default_factory=lambda: [32, 32])
    log_std: str = TrainConfig.log_std
    init_log_std: float = TrainConfig.init_log_std
    mu: int = 20
    capacity: Optional[int] = None  # noqa: UP045 (OmegaConf)
    max_steps: Optional[int] = None  # noqa: UP045 (OmegaConf)
    min_episodes: int = 2
    min_new_episodes: int = 0
    progress_bar: bool = True
    seed: int | None = None
    log_interval: int = 0
    save_trainer_interval: int = 10000
    save_trainer_file: Any = None
    checkpoint: Any = None
    frame_skip: int = 1

    def __post_init__(self) -> None:
        """Nothing to check here: the trainers validate their values."""


def _hydra_field(info):
    """``(type, field)`` of a schema setting as OmegaConf takes it (lists, not tuples)."""
    kind = {tuple: list[int]}.get(info.kind, info.kind)
    if info.optional:
        kind = Optional[kind]  # noqa: UP045 (OmegaConf needs typing.Optional)
    default = list(info.default) if isinstance(info.default, tuple) else info.default
    if isinstance(default, list):
        return kind, field(default_factory=lambda d=default: list(d))
    return kind, field(default=default)


def _trainer_config(name: str, algo: str, target: str, doc: str, extra=()) -> type:
    """The Hydra config of one algorithm trainer: :class:`EpisodeTrainerConfig`'s fields,
    ``gamma``, every field of the algorithm's schema class (same names, same defaults:
    one declaration) and ``extra`` ``(name, type, field)`` entries."""
    fields = [("gamma", float, field(default=0.99)), *extra]
    taken = {name for name, *_ in fields}
    for info in setting_info(ALGO_CONFIGS[algo]).values():
        if info.name not in taken:
            fields.append((info.name, *_hydra_field(info)))
    fields.append(("_target_", str, field(default=target)))
    cls = dataclasses.make_dataclass(name, fields, bases=(EpisodeTrainerConfig,))
    cls.__module__ = __name__
    cls.__doc__ = doc
    return cls


LEMTrainerConfig = _trainer_config(
    "LEMTrainerConfig",
    "lem",
    "torchrl_em.trainers.configs._make_lem_trainer",
    """Hydra config of :class:`~torchrl_em.trainers.LEMTrainer` (Algorithm 2).

    The fields of :class:`~torchrl_em.config.schema.LEMConfig` with its defaults (Table
    I: ``lr`` and ``delta`` 1e-3), plus ``gamma`` and ``loss_module`` (a ``LEMLoss``
    config of your own; the loss fields are then the loss's). ``optimizer`` is the schema's
    ``adam`` or ``sgd`` at ``lr``, or a partial optimizer config of your own (``{_target_:
    torch.optim.RMSprop, _partial_: true, lr: 0.01}``).
    """,
    extra=(
        ("optimizer", Any, field(default=LEMConfig.optimizer)),
        ("loss_module", Any, field(default=None)),
    ),
)
CBEMTrainerConfig = _trainer_config(
    "CBEMTrainerConfig",
    "cbem",
    "torchrl_em.trainers.configs._make_cbem_trainer",
    """Hydra config of :class:`~torchrl_em.trainers.CBEMTrainer` (Algorithm 1): the fields
    of :class:`~torchrl_em.config.schema.CBEMConfig` with its defaults, plus ``gamma`` and
    ``critic`` (a ``ValueBaseline`` config of your own for ``credit: gae``).""",
    extra=(("critic", Any, field(default=None)),),
)
TRPOTrainerConfig = _trainer_config(
    "TRPOTrainerConfig",
    "trpo",
    "torchrl_em.trainers.configs._make_trpo_trainer",
    """Hydra config of :class:`~torchrl_em.trainers.TRPOTrainer` (the GAE baseline): the
    fields of :class:`~torchrl_em.config.schema.TRPOConfig` with its defaults, plus
    ``gamma`` and ``value_network`` (a ``V(s)`` module config of your own). On-policy: keep
    ``capacity`` = ``mu`` (the default ``null`` means so).""",
    extra=(("value_network", Any, field(default=None)),),
)


def _env_probe(env) -> EnvBase:
    """An env to read the specs and the time limit from: the ``env`` node's instance (a
    TorchRL env config such as ``GymEnvConfig``) or a call of its factory (a partial one,
    as ``EMEnvConfig``); a clear error for anything else."""
    if isinstance(env, EnvBase):
        return env
    probe = env() if callable(env) else None
    if not isinstance(probe, EnvBase):
        raise ValueError(
            "trainer.env must be an env config: a TorchRL one (e.g. GymEnvConfig) or a "
            f"partial one (`_partial_: true`) that builds a TorchRL env, got {type(env).__name__}"
        )
    return probe


def time_limit(env) -> int | None:
    """The episode limit of a TorchRL env: a ``StepCounter``'s ``max_steps`` or the
    gymnasium ``TimeLimit`` of a ``GymEnv`` / ``GymWrapper``; ``None`` when neither says."""
    from torchrl.envs import StepCounter, TransformedEnv

    while isinstance(env, TransformedEnv):
        transforms = env.transform if hasattr(env.transform, "__iter__") else [env.transform]
        for transform in transforms:
            if isinstance(transform, StepCounter) and transform.max_steps is not None:
                return int(transform.max_steps)
        env = env.base_env
    gym_env = getattr(env, "_env", None)
    for candidate in (gym_env, *getattr(gym_env, "envs", ())):
        spec = getattr(candidate, "spec", None)
        if getattr(spec, "max_episode_steps", None):
            return int(spec.max_episode_steps)
    return None


def _default_actor(env: EnvBase, hidden: tuple[int, ...], **gaussian):
    """A tanh-MLP policy for ``env``'s action spec: categorical over integer actions,
    one-hot categorical over a one-hot spec (TorchRL's ``GymEnv`` default), Gaussian over
    continuous ones."""
    from tensordict.nn import TensorDictModule
    from torchrl.data import OneHot
    from torchrl.modules import OneHotCategorical, ProbabilisticActor

    from torchrl_em.models import tanh_mlp

    spec = env.action_spec
    if isinstance(spec, OneHot):
        obs_dim = env.observation_spec["observation"].shape[-1]
        module = TensorDictModule(
            tanh_mlp(obs_dim, spec.shape[-1], hidden), in_keys=["observation"], out_keys=["logits"]
        )
        return ProbabilisticActor(
            module,
            in_keys=["logits"],
            distribution_class=OneHotCategorical,
            return_log_prob=True,
            spec=spec,
        )
    return make_actor(env, hidden, **gaussian)


def _policy_and_collector(kwargs: dict, actor=None):
    """Pop ``env``, ``collector``, ``hidden``, ``log_std``, ``init_log_std``,
    ``actor_network``; return (actor, collector running it). ``max_steps: null`` becomes
    the env's time limit."""
    probe = _env_probe(kwargs.pop("env"))
    collector, hidden = kwargs.pop("collector"), kwargs.pop("hidden")
    gaussian = dict(log_std=kwargs.pop("log_std"), init_log_std=kwargs.pop("init_log_std"))
    actor = kwargs.pop("actor_network", None) if actor is None else actor
    try:
        if actor is None:
            actor = _default_actor(probe, tuple(hidden), **gaussian)
        if kwargs.get("max_steps") is None:
            kwargs["max_steps"] = time_limit(probe)
            if kwargs["max_steps"] is None:
                raise ValueError(
                    "the env has no episode limit the trainer can read (no StepCounter, no "
                    "gymnasium TimeLimit): set trainer.max_steps (T)"
                )
    finally:
        probe.close()
    if isinstance(collector, BaseCollector):
        collector.shutdown()
        raise ValueError(
            "the collector config must be partial (collector._partial_=true): the trainer "
            "builds the policy and the collector must run that very module"
        )
    return actor, collector(policy=actor)


def _check_return_transform(env, kwargs: dict) -> None:
    """LEM on one of torchrl_em's tasks with negative returns (its presets transform them)
    and no ``return_transform``: said when the trainer is built, not at the first update
    (eq. 23's target is undefined below -lambda/e^2)."""
    from torchrl_em.config.presets import PRESETS

    task = getattr(env, "keywords", {}).get("name")
    needed = {
        p.settings.get("return_transform")
        for (algo, name, _), p in PRESETS.items()
        if (algo, name) == ("lem", task)
    } - {None}
    if needed and kwargs.get("return_transform") is None and kwargs.get("credit") == "trajectory":
        raise ValueError(
            f"{task}'s returns can be negative, which eq. 23's Lambert-W target cannot take: "
            f"set trainer.return_transform (its presets use {sorted(needed)}; e.g. shift)"
        )


def _make_lem_trainer(**kwargs) -> LEMTrainer:
    loss = kwargs.pop("loss_module")
    if loss is None:
        _check_return_transform(kwargs["env"], kwargs)
    actor, collector = _policy_and_collector(
        kwargs, actor=loss.actor_network if loss is not None else None
    )
    if loss is not None:
        for name in ("credit", "return_transform", "entropy_coeff", "psi"):
            kwargs.pop(name)  # the loss's own
    optimizer = kwargs.pop("optimizer")
    if optimizer is not None and not isinstance(optimizer, str | torch.optim.Optimizer):
        params = (loss if loss is not None else actor).parameters()
        optimizer = optimizer(params)  # a partial optimizer config
    if loss is None:
        return LEMTrainer(collector=collector, actor_network=actor, optimizer=optimizer, **kwargs)
    return LEMTrainer(collector=collector, loss_module=loss, optimizer=optimizer, **kwargs)


def _make_cbem_trainer(**kwargs) -> CBEMTrainer:
    actor, collector = _policy_and_collector(kwargs)
    return CBEMTrainer(collector=collector, actor_network=actor, **kwargs)


def _make_trpo_trainer(**kwargs) -> TRPOTrainer:
    actor, collector = _policy_and_collector(kwargs)
    return TRPOTrainer(collector=collector, actor_network=actor, **kwargs)


def register_configs() -> None:
    """Store our nodes in Hydra's ``ConfigStore``: ``env`` (cartpole, lunarlander,
    bipedalwalker) and ``trainer`` (lem, cbem, trpo), beside TorchRL's groups."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    for name in ENVS:
        store.store(group="env", name=name, node=EMEnvConfig(name=name))
    store.store(group="trainer", name="lem", node=LEMTrainerConfig)
    store.store(group="trainer", name="cbem", node=CBEMTrainerConfig)
    store.store(group="trainer", name="trpo", node=TRPOTrainerConfig)


assert torchrl_configs is not None  # imported for its side effect: TorchRL's groups exist
register_configs()
