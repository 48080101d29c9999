"""Wiring into ``torchrl.trainers``: the algorithm trainers (``LEMTrainer``,
``CBEMTrainer``, ``TRPOTrainer``, as ``torchrl.trainers.algorithms``' ``PPOTrainer``), LEM /
CBEM as an ``OptimizationStepper``, and the hook that keeps the whole-episode repository
``D`` filled; :func:`make_trainer` builds the trainer of a preset (the baselines' too,
:class:`BaselineTrainer`), :class:`RunRecorder` records a run (metrics rows, solve point,
greedy evaluation, checkpoints, interrupts) and :func:`train` is ``torchrl-em train``:
the two together in a run directory. Hydra configs: :mod:`torchrl_em.trainers.configs`."""

from torchrl_em.trainers.algorithms import (
    BaselineTrainer,
    CBEMTrainer,
    EpisodeTrainer,
    LEMTrainer,
    TRPOTrainer,
)
from torchrl_em.trainers.build import make_trainer
from torchrl_em.trainers.recorder import RunRecorder
from torchrl_em.trainers.run import TrainResult, train
from torchrl_em.trainers.steppers import (
    EpisodeRepositoryHook,
    EpisodeUpdateStepper,
    register_episode_repository,
)

__all__ = [
    "BaselineTrainer",
    "CBEMTrainer",
    "EpisodeRepositoryHook",
    "EpisodeTrainer",
    "EpisodeUpdateStepper",
    "LEMTrainer",
    "RunRecorder",
    "TRPOTrainer",
    "TrainResult",
    "make_trainer",
    "register_episode_repository",
    "train",
]
