"""Wiring into ``torchrl.trainers``: the algorithm trainers (``LEMTrainer``,
``CBEMTrainer``, ``TRPOTrainer``, as ``torchrl.trainers.algorithms``' ``PPOTrainer``), LEM /
CBEM as an ``OptimizationStepper``, and the hook that keeps the whole-episode repository
``D`` filled; :func:`make_trainer` builds the trainer of a preset. Hydra configs:
:mod:`torchrl_em.trainers.configs`."""

from torchrl_em.trainers.algorithms import CBEMTrainer, EpisodeTrainer, LEMTrainer, TRPOTrainer
from torchrl_em.trainers.build import make_trainer
from torchrl_em.trainers.steppers import (
    EpisodeRepositoryHook,
    EpisodeUpdateStepper,
    register_episode_repository,
)

__all__ = [
    "CBEMTrainer",
    "EpisodeRepositoryHook",
    "EpisodeTrainer",
    "EpisodeUpdateStepper",
    "LEMTrainer",
    "TRPOTrainer",
    "make_trainer",
    "register_episode_repository",
]
