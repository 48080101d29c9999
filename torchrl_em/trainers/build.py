"""A preset (or any :class:`~torchrl_em.config.schema.TrainConfig`) as a TorchRL trainer.

:func:`make_trainer` builds what ``torchrl-em train`` builds for the same settings, in the
same order (so the same seed gives the same policy, the same batches and the same
updates): the task's env, the policy (categorical, or Gaussian for continuous actions),
the update with its critic, a TorchRL ``Collector`` of ``batch_steps`` steps, and the
:class:`~torchrl_em.trainers.LEMTrainer` / :class:`~torchrl_em.trainers.CBEMTrainer` /
:class:`~torchrl_em.trainers.TRPOTrainer` over them::

    from torchrl_em.config.presets import preset
    from torchrl_em.trainers import make_trainer

    trainer = make_trainer(preset("lem", "lunarlander"), progress_bar=True)
    trainer.train()
"""

from __future__ import annotations

import dataclasses

import torch

from torchrl_em.config.schema import TrainConfig
from torchrl_em.envs.make import make_env
from torchrl_em.models import make_actor
from torchrl_em.optimizers.critic import make_value_network
from torchrl_em.trainers.algorithms import CBEMTrainer, EpisodeTrainer, LEMTrainer, TRPOTrainer
from torchrl_em.training.algorithms import make_critic
from torchrl_em.training.loop import make_collector

__all__ = ["TRAINERS", "make_trainer"]

#: The trainer of each whole-episode algorithm.
TRAINERS: dict[str, type[EpisodeTrainer]] = {
    "lem": LEMTrainer,
    "cbem": CBEMTrainer,
    "trpo": TRPOTrainer,
}


def make_trainer(config: TrainConfig, **trainer_kwargs) -> EpisodeTrainer:
    """The trainer of ``config`` (``config.algo`` one of :data:`TRAINERS`), for
    ``config.iterations`` batches of ``config.batch_steps`` env steps.

    ``trainer_kwargs`` go to the trainer (``logger``, ``progress_bar``, ``checkpoint``,
    ...); torch's RNG is seeded with ``config.seed`` first, as ``torchrl-em train`` does,
    and the collection runs on one torch thread (collection-bound: fastest).
    """
    if config.algo not in TRAINERS:
        raise ValueError(
            f"make_trainer builds the whole-episode trainers {sorted(TRAINERS)}; "
            f"{config.algo!r} runs with torchrl-em train (torchrl_em.training.train)"
        )
    config.validate()
    torch.set_num_threads(1)
    torch.manual_seed(config.seed)
    probe = make_env(config.env, num_envs=1, max_steps=config.max_steps)
    try:
        obs_dim = probe.observation_spec["observation"].shape[-1]
        actor = make_actor(probe, config.hidden)  # categorical, or Gaussian for torques
    finally:
        probe.close()
    settings = dataclasses.asdict(config.algo_config)
    extra = {}
    if config.algo == "trpo":  # built here, as the command line builds it (same RNG draws)
        widths = config.trpo.value_hidden or config.hidden
        extra["value_network"] = make_value_network(obs_dim, widths)
    elif config.algo_config.credit == "gae":
        extra["critic"] = make_critic(
            config.algo_config, gamma=config.gamma, hidden=config.hidden, obs_dim=obs_dim
        )
    _, collector = make_collector(config, actor)  # the command line's own collector
    kwargs = dict(
        collector=collector,
        total_frames=config.iterations * config.batch_steps,
        mu=config.mu,
        capacity=config.repository_capacity,
        max_steps=config.max_steps,
        gamma=config.gamma,
        actor_network=actor,
        seed=None,  # seeded above; Trainer.seed would reseed the collector's env
        **settings,
        **extra,
    )
    kwargs.update(trainer_kwargs)
    return TRAINERS[config.algo](**kwargs)
