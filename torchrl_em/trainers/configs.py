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

from dataclasses import dataclass, field
from typing import Any, Optional

import torch
from omegaconf import MISSING
from torchrl.collectors import BaseCollector
from torchrl.trainers.algorithms import configs as torchrl_configs  # registers TorchRL's
from torchrl.trainers.algorithms.configs.envs import EnvConfig
from torchrl.trainers.algorithms.configs.trainers import TrainerConfig

from torchrl_em.envs.make import ENVS
from torchrl_em.models import make_actor
from torchrl_em.objectives.lem import LEMLoss
from torchrl_em.optimizers.critic import ValueBaseline, make_value_network
from torchrl_em.trainers.algorithms import CBEMTrainer, LEMTrainer, TRPOTrainer
from torchrl_em.training.config import PRESETS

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
            ``bipedalwalker``; beyond the paper ``pendulum``, ``lunarlander-continuous``, ...).
        num_envs: copies stepped together in one process.
        max_steps: ``T``, the episode cap (Table I: 200).
        seed: seed of the copies (``None``: unseeded).
    """

    name: str = "cartpole"
    num_envs: int = 8
    max_steps: int = 200
    seed: int | None = 0
    _target_: str = "torchrl_em.envs.make_env"
    _partial_: bool = True

    def __post_init__(self) -> None:  # TorchRL's EnvConfig would reset _partial_ to False
        if self.name not in ENVS:
            raise ValueError(f"unknown env {self.name!r}; choose one of {sorted(ENVS)}")


@dataclass
class EpisodeTrainerConfig(TrainerConfig):
    """Fields shared by the whole-episode trainers (:class:`~torchrl_em.trainers.EpisodeTrainer`).

    Attributes:
        env: an env factory (``EMEnvConfig``), probed for the policy's input and output sizes.
        collector: a *partial* TorchRL collector config (it receives ``policy=``).
        total_frames: env steps to collect.
        logger: a TorchRL logger config, or ``None``.
        hidden: tanh hidden sizes of the softmax policy (Table I: 32x32 CartPole, 150x150).
        mu, capacity, max_steps, min_episodes: the repository ``D`` (episodes per update,
            size, ``T``, episodes before the first update).
        progress_bar, seed, log_interval, save_trainer_interval, save_trainer_file,
        checkpoint, frame_skip: as in ``torchrl.trainers.Trainer``.
    """

    env: Any = MISSING
    collector: Any = MISSING
    total_frames: int = MISSING
    logger: Any = None
    hidden: list[int] = field(default_factory=lambda: [32, 32])
    mu: int = 20
    capacity: int | None = None
    max_steps: int = 200
    min_episodes: int = 2
    progress_bar: bool = True
    seed: int | None = None
    log_interval: int = 0
    save_trainer_interval: int = 10000
    save_trainer_file: Any = None
    checkpoint: Any = None
    frame_skip: int = 1

    def __post_init__(self) -> None:
        """Nothing to check here: the trainers validate their values."""


@dataclass
class LEMTrainerConfig(EpisodeTrainerConfig):
    """Hydra config of :class:`~torchrl_em.trainers.LEMTrainer` (Algorithm 2).

    Defaults: the tuned CartPole step (lr and delta 1e-2; Table I has 1e-3). ``optimizer``
    may be a partial TorchRL optimizer config (``optimizer: adam``); default Adam(lr).
    ``return_transform: preset`` takes the env's paper preset (``shift`` on LunarLander and
    BipedalWalker, whose negative returns eq. 23's Lambert-W target cannot take; none on
    CartPole); ``null``, ``shift``, ``minmax`` or ``rank`` (beyond the paper) choose one.
    ``credit``: ``trajectory`` (the paper), or beyond it ``reward_to_go`` or ``gae`` (a
    learned ``V(s)`` of the policy's widths, with ``gae_lambda`` and the ``value_*`` fields; per-step advantages are signed,
    so set ``return_transform: shift``). See :class:`~torchrl_em.objectives.LEMLoss`.
    ``minibatches`` (beyond the paper): optimizer steps per epoch, each on a random part
    of the samples; ``adapt_lr`` (beyond the paper): the factor of a KL-adaptive learning
    rate, ``null`` to keep ``lr`` fixed; ``adapt_lambda`` (beyond the paper): carry the
    lambda search over updates (:class:`~torchrl_em.optimizers.LEM`); ``entropy_coeff``
    (beyond the paper): the loss's entropy bonus per valid step (0: none); ``psi``: eq. 25's
    normaliser, ``mean`` (the paper) or ``baseline`` (beyond it, with ``credit: gae``).
    """

    gamma: float = 0.99
    return_transform: str | None = "preset"
    optimizer: Any = None
    lr: float = 1e-2
    delta: float = 1e-2
    epochs: int = 1
    lambda_init: float = 1.0
    lambda_factor: float = 10.0
    max_tries: int = 10
    on_failure: str = "backtrack"
    lambda_scale: str = "absolute"
    minibatches: int = 1
    adapt_lr: float | None = None
    adapt_lambda: float | None = None
    credit: str = "trajectory"
    gae_lambda: float = 0.95
    value_lr: float = 1e-3
    value_epochs: int = 5
    value_minibatches: int = 16
    entropy_coeff: float = 0.0
    psi: str = "mean"
    _target_: str = "torchrl_em.trainers.configs._make_lem_trainer"


@dataclass
class CBEMTrainerConfig(EpisodeTrainerConfig):
    """Hydra config of :class:`~torchrl_em.trainers.CBEMTrainer` (Algorithm 1).

    Default ``delta`` 1e-2 learns CartPole in a few batches (Table I: 1e-4).
    ``credit``: ``trajectory`` (the paper) or, beyond it, ``gae`` (the quadrature over
    segments of ``segment_length`` steps valued by GAE advantages of a learned ``V(s)``,
    with ``gae_lambda`` and the ``value_*`` fields); ``return_transform``: ``null`` or
    ``rank`` (beyond the paper). See :class:`~torchrl_em.optimizers.CBEM`.
    """

    delta: float = 1e-2
    gamma: float = 0.99
    kernel: str = "fisher"
    fisher_damping: float = 1.0
    noise: float = 1.0
    cg_iterations: int = 10
    cg_damping: float = 1e-3
    backtrack_factor: float = 0.8
    max_backtracks: int = 15
    hessian_subsample: int = 1
    hyperparameters: str = "fixed"
    credit: str = "trajectory"
    segment_length: int = 50
    return_transform: str | None = None
    gae_lambda: float = 0.95
    value_lr: float = 1e-3
    value_epochs: int = 5
    value_minibatches: int = 16
    value_hidden: Optional[list[int]] = None  # noqa: UP045 (OmegaConf); None: the policy's
    gram_precision: str = "float64"
    _target_: str = "torchrl_em.trainers.configs._make_cbem_trainer"


@dataclass
class TRPOTrainerConfig(EpisodeTrainerConfig):
    """Hydra config of :class:`~torchrl_em.trainers.TRPOTrainer` (the GAE baseline).

    On-policy: keep ``capacity`` = ``mu`` (the default ``None`` means so).
    """

    delta: float = 1e-2
    gamma: float = 0.99
    gae_lambda: float = 0.97
    value_lr: float = 1e-3
    value_epochs: int = 5
    value_minibatches: int = 16
    value_hidden: Optional[list[int]] = None  # noqa: UP045 (OmegaConf); None: the policy's
    cg_iterations: int = 10
    cg_damping: float = 1e-3
    backtrack_factor: float = 0.8
    max_backtracks: int = 15
    hessian_subsample: int = 1
    return_transform: str | None = None
    _target_: str = "torchrl_em.trainers.configs._make_trpo_trainer"


def _policy_and_collector(kwargs: dict):
    """Pop ``env``, ``collector``, ``hidden``; return (actor, collector running it)."""
    make_env, collector, hidden = kwargs.pop("env"), kwargs.pop("collector"), kwargs.pop("hidden")
    probe = make_env()
    actor = make_actor(probe, tuple(hidden))  # categorical, or Gaussian for torques
    obs_dim = probe.observation_spec["observation"].shape[-1]
    probe.close()
    if isinstance(collector, BaseCollector):
        collector.shutdown()
        raise ValueError(
            "the collector config must be partial (collector._partial_=true): the trainer "
            "builds the policy and the collector must run that very module"
        )
    return actor, collector(policy=actor), obs_dim


def _preset_return_transform(make_env) -> str | None:
    """``return_transform`` of LEM's paper preset for the env ``make_env`` builds."""
    name = getattr(make_env, "keywords", {}).get("name")
    preset = PRESETS.get(("lem", name, "paper"))
    if preset is None:
        raise ValueError(
            f"return_transform: preset needs one of torchrl_em's envs {sorted(ENVS)}, got "
            f"{name!r}; set trainer.return_transform to null, shift or minmax"
        )
    return preset.get("lem", {}).get("return_transform")


def _make_lem_trainer(**kwargs) -> LEMTrainer:
    return_transform = kwargs.pop("return_transform")
    if return_transform == "preset":
        return_transform = _preset_return_transform(kwargs["env"])
    hidden = tuple(kwargs["hidden"])
    actor, collector, obs_dim = _policy_and_collector(kwargs)
    gamma, credit = kwargs.pop("gamma"), kwargs.pop("credit")
    entropy_coeff, psi = kwargs.pop("entropy_coeff"), kwargs.pop("psi")
    critic_settings = {
        k: kwargs.pop(k) for k in ("gae_lambda", "value_lr", "value_epochs", "value_minibatches")
    }
    critic = None
    if credit == "gae":
        critic = ValueBaseline(
            make_value_network(obs_dim, hidden),
            gamma=gamma,
            gae_lambda=critic_settings["gae_lambda"],
            lr=critic_settings["value_lr"],
            epochs=critic_settings["value_epochs"],
            minibatches=critic_settings["value_minibatches"],
        )
    loss = LEMLoss(
        actor,
        gamma=gamma,
        return_transform=return_transform,
        credit="advantage" if credit == "gae" else credit,
        entropy_coeff=entropy_coeff,
        psi=psi,
    )
    optimizer = kwargs.pop("optimizer")
    if optimizer is not None and not isinstance(optimizer, torch.optim.Optimizer):
        optimizer = optimizer(loss.parameters())  # a partial optimizer config
    return LEMTrainer(
        collector=collector, loss_module=loss, optimizer=optimizer, critic=critic, **kwargs
    )


def _make_cbem_trainer(**kwargs) -> CBEMTrainer:
    kwargs["value_hidden"] = kwargs["value_hidden"] or kwargs["hidden"]  # None: the policy's
    actor, collector, _ = _policy_and_collector(kwargs)
    return CBEMTrainer(collector=collector, actor_network=actor, **kwargs)


def _make_trpo_trainer(**kwargs) -> TRPOTrainer:
    value_hidden = kwargs["value_hidden"] or kwargs["hidden"]  # None: the policy's widths
    actor, collector, _ = _policy_and_collector(kwargs)
    kwargs["value_hidden"] = tuple(value_hidden)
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
