"""Wiring: build each algorithm's update from a :class:`TrainConfig`."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase

from torchrl_em.objectives.lem import LEMLoss
from torchrl_em.optimizers.cbem import CBEM
from torchrl_em.optimizers.lem import LEM
from torchrl_em.optimizers.trpo import TRPO
from torchrl_em.training.config import TrainConfig

#: An update takes ``[mu, T]`` trajectories and returns a batch-less diagnostics TensorDict.
Update = Callable[[TensorDictBase], TensorDictBase]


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


BUILDERS: dict[str, Callable[[TrainConfig, object], object]] = {
    "lem": build_lem,
    "cbem": build_cbem,
    "trpo": build_trpo,
}


def build_algorithm(config: TrainConfig, actor):
    """The update object (with a ``step(trajectories)`` method) of ``config.algo``."""
    try:
        builder = BUILDERS[config.algo]
    except KeyError:
        raise ValueError(
            f"unknown algo {config.algo!r}; choose one of {sorted(BUILDERS)}"
        ) from None
    return builder(config, actor)
