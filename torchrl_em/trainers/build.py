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
import functools

import torch

from torchrl_em.config.schema import TrainConfig
from torchrl_em.envs.make import make_env
from torchrl_em.models import make_actor
from torchrl_em.optimizers.critic import make_value_network
from torchrl_em.trainers.algorithms import (
    BaselineTrainer,
    CBEMTrainer,
    EpisodeTrainer,
    LEMTrainer,
    TRPOTrainer,
)
from torchrl_em.trainers.collection import make_collector, publish_weights, statistics_source
from torchrl_em.training.algorithms import build_algorithm, make_critic

__all__ = ["TRAINERS", "make_trainer"]

#: The trainer of each whole-episode algorithm.
TRAINERS: dict[str, type[EpisodeTrainer]] = {
    "lem": LEMTrainer,
    "cbem": CBEMTrainer,
    "trpo": TRPOTrainer,
}


def make_trainer(
    config: TrainConfig,
    *,
    workers: int = 1,
    async_collection: bool = False,
    update_threads: int = 1,
    collect: bool = True,
    **trainer_kwargs,
) -> EpisodeTrainer:
    """The trainer of ``config``, for ``config.iterations`` batches of
    ``config.batch_steps`` env steps: :data:`TRAINERS` for LEM, CBEM and TRPO, a
    :class:`~torchrl_em.trainers.BaselineTrainer` for PPO, DQN and REINFORCE.

    ``workers`` / ``async_collection``: the collection of
    :func:`~torchrl_em.trainers.collection.make_collector` (the trainer then sends the
    weights after every update); ``update_threads``: torch threads for the update.
    ``collect=False``: no collector is started (``trainer.collector`` is ``None``): a
    trainer that restores and saves a finished run but cannot train.
    ``trainer_kwargs`` go to the trainer (``logger``, ``progress_bar``, ``checkpoint``,
    ...); torch's RNG is seeded with ``config.seed`` first, and the collection runs on
    one torch thread (collection-bound: fastest). ``trainer.env`` is the in-process vector
    env (``None`` with workers or async collection), whose state an exact resume replays;
    ``trainer.statistics_source`` holds the observation normaliser's statistics
    (``normalize_observations``: the env, or the workers' shared env factory).
    """
    config.validate()
    torch.set_num_threads(1)
    torch.manual_seed(config.seed)
    probe = make_env(config.env, num_envs=1, max_steps=config.max_steps)
    try:
        if config.algo not in TRAINERS:  # the baselines: their own actor and update
            algorithm = build_algorithm(config, probe)
            actor = algorithm.policy
        else:
            obs_dim = probe.observation_spec["observation"].shape[-1]
            # categorical, or Gaussian for torques
            actor = make_actor(probe, config.hidden, **config.policy_settings)
    finally:
        probe.close()
    if config.algo in TRAINERS:  # built before the collector, in the RNG order of the CLI
        episode_kwargs = _episode_settings(config, actor, obs_dim)
    env = collector = None
    if collect:  # workers ignore SIGINT/SIGTERM (InterruptProofFactory): this process stops them
        env, collector = make_collector(config, actor, workers, async_collection)
    common = dict(
        collector=collector,
        total_frames=config.iterations * config.batch_steps,
        mu=config.mu,
        capacity=config.repository_capacity,
        max_steps=config.max_steps,
        min_new_episodes=config.min_new_episodes,
        seed=None,  # seeded above; Trainer.seed would reseed the collector's env
        update_threads=update_threads,
    )
    if collect and (workers > 1 or async_collection):
        common["publish_weights"] = functools.partial(publish_weights, collector, actor)
    if config.algo not in TRAINERS:
        trainer = BaselineTrainer(
            update=algorithm.update, policy=algorithm.policy, **common, **trainer_kwargs
        )
    else:
        kwargs = {**common, **episode_kwargs, **trainer_kwargs}
        trainer = TRAINERS[config.algo](**kwargs)
    trainer.env = env
    trainer.statistics_source = statistics_source(env, collector)
    return trainer


def _episode_settings(config: TrainConfig, actor, obs_dim: int) -> dict:
    """The keyword arguments of LEM's, CBEM's or TRPO's trainer: the schema's settings,
    the actor and (for GAE credit or TRPO) the value network."""
    settings = dataclasses.asdict(config.algo_config)
    extra = {}
    if config.algo == "trpo":  # built here, as the command line builds it (same RNG draws)
        widths = config.trpo.value_hidden or config.hidden
        extra["value_network"] = make_value_network(obs_dim, widths)
    elif config.algo_config.credit == "gae":
        extra["critic"] = make_critic(
            config.algo_config, gamma=config.gamma, hidden=config.hidden, obs_dim=obs_dim
        )
    return dict(gamma=config.gamma, actor_network=actor, **settings, **extra)
