"""Environments of the paper's experiments (section V), built in one place."""

from torchrl_em.envs.discretize import JointActionDiscretizer
from torchrl_em.envs.make import (
    ENVS,
    NORMALIZATION_FILE,
    EnvSpec,
    RunningObservationNorm,
    env_factory,
    env_spec,
    find_normalizer,
    load_normalization_state,
    make_env,
    normalization_state,
    observation_normalizer,
    restore_env,
    snapshot_env,
)

__all__ = [
    "ENVS",
    "NORMALIZATION_FILE",
    "EnvSpec",
    "RunningObservationNorm",
    "JointActionDiscretizer",
    "env_factory",
    "env_spec",
    "find_normalizer",
    "load_normalization_state",
    "make_env",
    "normalization_state",
    "observation_normalizer",
    "restore_env",
    "snapshot_env",
]
