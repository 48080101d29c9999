"""Environments of the paper's experiments (section V), built in one place."""

from torchrl_em.envs.discretize import JointActionDiscretizer
from torchrl_em.envs.make import (
    ENVS,
    EnvSpec,
    env_factory,
    env_spec,
    make_env,
    restore_env,
    snapshot_env,
)

__all__ = [
    "ENVS",
    "EnvSpec",
    "JointActionDiscretizer",
    "env_factory",
    "env_spec",
    "make_env",
    "restore_env",
    "snapshot_env",
]
