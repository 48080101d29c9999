"""Environments of the paper's experiments (section V), built in one place."""

from torchrl_em.envs.make import ENVS, EnvSpec, env_factory, env_spec, make_env

__all__ = ["ENVS", "EnvSpec", "env_factory", "env_spec", "make_env"]
