"""Wiring into ``torchrl.trainers.Trainer``: LEM / CBEM as an ``OptimizationStepper`` and
the hook that keeps the whole-episode repository ``D`` filled."""

from torchrl_em.trainers.steppers import (
    EpisodeRepositoryHook,
    EpisodeUpdateStepper,
    register_episode_repository,
)

__all__ = ["EpisodeRepositoryHook", "EpisodeUpdateStepper", "register_episode_repository"]
