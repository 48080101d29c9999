"""Wiring: build each algorithm (collection policy + update) from a :class:`TrainConfig`."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
from torchrl.envs import EnvBase

from torchrl_em.models import make_categorical_actor
from torchrl_em.objectives.lem import LEMLoss
from torchrl_em.optimizers.cbem import CBEM
from torchrl_em.optimizers.lem import LEM
from torchrl_em.optimizers.trpo import TRPO
from torchrl_em.training.config import TrainConfig


def build_lem(config: TrainConfig, actor) -> LEM:
    settings = config.lem
    loss = LEMLoss(actor, gamma=config.gamma, return_transform=settings.return_transform)
    optimizer_class = {"adam": torch.optim.Adam, "sgd": torch.optim.SGD}[settings.optimizer]
    optimizer = optimizer_class(loss.parameters(), lr=settings.lr)
    return LEM(
        loss,
        optimizer,
        delta=settings.delta,
        epochs=settings.epochs,
        lambda_init=settings.lambda_init,
        lambda_factor=settings.lambda_factor,
        max_tries=settings.max_tries,
        on_failure=settings.on_failure,
    )


def build_cbem(config: TrainConfig, actor) -> CBEM:
    settings = config.cbem
    return CBEM(
        actor,
        delta=settings.delta,
        gamma=config.gamma,
        kernel=settings.kernel,
        fisher_damping=settings.fisher_damping,
        noise=settings.noise,
        cg_iterations=settings.cg_iterations,
        cg_damping=settings.cg_damping,
        backtrack_factor=settings.backtrack_factor,
        max_backtracks=settings.max_backtracks,
        hessian_subsample=settings.hessian_subsample,
    )


def build_trpo(config: TrainConfig, actor) -> TRPO:
    settings = config.trpo
    return TRPO(
        actor,
        delta=settings.delta,
        gamma=config.gamma,
        gae_lambda=settings.gae_lambda,
        value_lr=settings.value_lr,
        value_epochs=settings.value_epochs,
        value_minibatches=settings.value_minibatches,
        value_hidden=settings.value_hidden or config.hidden,
        cg_iterations=settings.cg_iterations,
        cg_damping=settings.cg_damping,
        backtrack_factor=settings.backtrack_factor,
        max_backtracks=settings.max_backtracks,
        hessian_subsample=settings.hessian_subsample,
    )


@dataclass
class Algorithm:
    """What the training loop needs of an algorithm.

    Attributes:
        policy: the module the collector runs (it shares parameters with ``update``).
        update: has ``step(data) -> TensorDict`` of batch-less diagnostics, and
            ``state_dict()`` / ``load_state_dict()`` for whatever it holds beyond the
            policy's parameters (optimizer moments, value networks, ...).
        consumes: ``"episodes"``: ``step`` gets ``mu`` whole episodes ``[mu, T]`` drawn
            from the repository (LEM, CBEM, TRPO, REINFORCE); ``"batch"``: ``step`` gets
            the collector's raw batch ``[n_envs, L]`` (PPO, DQN).
    """

    policy: torch.nn.Module
    update: object
    consumes: Literal["episodes", "batch"] = "episodes"


def _on_categorical_actor(build_update: Callable[[TrainConfig, object], object]):
    """Builder of a trajectory algorithm whose update trains the paper's softmax policy."""

    def build(config: TrainConfig, env: EnvBase) -> Algorithm:
        actor = make_categorical_actor(env, config.hidden)
        return Algorithm(policy=actor, update=build_update(config, actor))

    return build


#: ``algo name -> builder(config, env) -> Algorithm``; baselines register here too.
BUILDERS: dict[str, Callable[[TrainConfig, EnvBase], Algorithm]] = {
    "lem": _on_categorical_actor(build_lem),
    "cbem": _on_categorical_actor(build_cbem),
    "trpo": _on_categorical_actor(build_trpo),
}


def build_algorithm(config: TrainConfig, env: EnvBase) -> Algorithm:
    """The :class:`Algorithm` of ``config.algo`` for ``env``."""
    try:
        builder = BUILDERS[config.algo]
    except KeyError:
        raise ValueError(f"unknown algo {config.algo!r}; choose one of {sorted(BUILDERS)}") from None
    return builder(config, env)
