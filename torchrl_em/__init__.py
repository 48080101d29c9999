"""torchrl-em: constrained Expectation-Maximization policy search for TorchRL.

Implements LEM and CBEM from "Constrained Expectation-Maximization Methods for Effective
Reinforcement Learning" (Chen, Peng, Zhang).
"""

from torchrl_em.data import EpisodeAssembler, EpisodeRepository
from torchrl_em.envs import JointActionDiscretizer, make_env
from torchrl_em.experiments import reproduce
from torchrl_em.functional import lambertw
from torchrl_em.models import make_categorical_actor
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import (
    CBEM,
    LEM,
    TRPO,
    conjugate_gradient,
    fisher_vector_product,
    trust_region_step,
)
from torchrl_em.trainers import (
    EpisodeRepositoryHook,
    EpisodeUpdateStepper,
    register_episode_repository,
)
from torchrl_em.trainers.run import train
from torchrl_em.training import TrainConfig, preset

__version__ = "0.1.0"

__all__ = [
    "CBEM",
    "LEM",
    "TRPO",
    "EpisodeAssembler",
    "EpisodeRepository",
    "EpisodeRepositoryHook",
    "EpisodeUpdateStepper",
    "JointActionDiscretizer",
    "LEMLoss",
    "TrainConfig",
    "conjugate_gradient",
    "fisher_vector_product",
    "lambertw",
    "make_categorical_actor",
    "make_env",
    "preset",
    "register_episode_repository",
    "reproduce",
    "train",
    "trust_region_step",
]
