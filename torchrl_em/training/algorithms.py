"""Wiring: build each algorithm's update from a :class:`TrainConfig`."""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase

from torchrl_em.objectives.lem import LEMLoss
from torchrl_em.optimizers.lem import LEM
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


BUILDERS: dict[str, Callable[[TrainConfig, object], object]] = {"lem": build_lem}


def build_algorithm(config: TrainConfig, actor):
    """The update object (with a ``step(trajectories)`` method) of ``config.algo``."""
    try:
        builder = BUILDERS[config.algo]
    except KeyError:
        raise ValueError(f"unknown algo {config.algo!r}; choose one of {sorted(BUILDERS)}") from None
    return builder(config, actor)
