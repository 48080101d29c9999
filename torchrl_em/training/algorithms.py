"""Wiring: build each algorithm (collection policy + update) from a :class:`TrainConfig`."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
from torchrl.envs import EnvBase

from torchrl_em.baselines import DQN, PPO, Reinforce, epsilon_greedy
from torchrl_em.config.schema import CBEMConfig, LEMConfig, TrainConfig, TRPOConfig
from torchrl_em.models import (
    make_actor,
    make_qvalue_actor,
    make_state_value_network,
)
from torchrl_em.objectives.lem import LEMLoss
from torchrl_em.optimizers.cbem import CBEM
from torchrl_em.optimizers.critic import ValueBaseline
from torchrl_em.optimizers.lem import LEM
from torchrl_em.optimizers.trpo import TRPO, make_value_network


def make_critic(
    settings, *, gamma: float, hidden: tuple[int, ...], obs_dim: int | None = None
) -> ValueBaseline:
    """The learned ``V(s)`` of a section's ``gae_lambda`` / ``value_*`` settings (LEM's
    and CBEM's beyond-the-paper ``credit="gae"``): built now for ``obs_dim``, or from the
    first batch's observation size when it is ``None``."""
    widths = tuple(settings.value_hidden or hidden)
    return ValueBaseline(
        make_value_network(obs_dim, widths) if obs_dim is not None else None,
        gamma=gamma,
        gae_lambda=settings.gae_lambda,
        lr=settings.value_lr,
        epochs=settings.value_epochs,
        minibatches=settings.value_minibatches,
        max_states=settings.value_max_states,
        normalize_values=settings.normalize_values,
        hidden=widths,
    )


def make_lem_loss(settings: LEMConfig, actor, *, gamma: float) -> LEMLoss:
    """The :class:`LEMLoss` of LEM's settings (eq. 23-25; ``credit="gae"`` is the loss's
    ``credit="advantage"`` fed by a critic)."""
    return LEMLoss(
        actor,
        gamma=gamma,
        return_transform=settings.return_transform,
        credit="advantage" if settings.credit == "gae" else settings.credit,
        entropy_coeff=settings.entropy_coeff,
        psi=settings.psi,
    )


def build_lem_update(
    settings: LEMConfig,
    actor=None,
    *,
    gamma: float,
    hidden: tuple[int, ...],
    obs_dim: int | None = None,
    loss: LEMLoss | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    critic: ValueBaseline | None = None,
) -> LEM:
    """LEM (Algorithm 2) from its settings: the loss (or the given ``loss``), the
    optimizer of ``settings.optimizer`` at ``settings.lr`` (or the given one) and, with
    ``credit="gae"``, the critic (or the given one)."""
    if loss is None:
        loss = make_lem_loss(settings, actor, gamma=gamma)
    if critic is None and settings.credit == "gae":  # beyond the paper: per-step GAE credit
        critic = make_critic(settings, gamma=gamma, hidden=hidden, obs_dim=obs_dim)
    if optimizer is None:
        optimizer_class = {"adam": torch.optim.Adam, "sgd": torch.optim.SGD}[settings.optimizer]
        # foreach: the same floats as the per-tensor loop on CPU, in fewer kernel calls
        optimizer = optimizer_class(loss.parameters(), lr=settings.lr, foreach=True)
    search = {  # the lambda search's own settings: the rest are the loss's, critic's, optimizer's
        k: v
        for k, v in dataclasses.asdict(settings).items()
        if k not in LEM_LOSS_SETTINGS + CRITIC_SETTINGS + ("optimizer", "lr")
    }
    return LEM(loss, optimizer, critic=critic, **search)


#: ``LEMConfig`` fields that configure :class:`LEMLoss` (see :func:`make_lem_loss`).
LEM_LOSS_SETTINGS = ("return_transform", "credit", "entropy_coeff", "psi")
#: Fields of the learned ``V(s)`` (:func:`make_critic`), shared by LEM's and CBEM's configs.
CRITIC_SETTINGS = (
    "gae_lambda",
    "value_lr",
    "value_epochs",
    "value_minibatches",
    "value_max_states",
    "value_hidden",
    "normalize_values",
)


def build_cbem_update(
    settings: CBEMConfig,
    actor,
    *,
    gamma: float,
    hidden: tuple[int, ...],
    obs_dim: int | None = None,
    critic: ValueBaseline | None = None,
) -> CBEM:
    """CBEM (Algorithm 1) from its settings; with ``credit="gae"`` its segments are valued
    by a critic (the given one, or one built from the ``value_*`` settings)."""
    if critic is None and settings.credit == "gae":
        critic = make_critic(settings, gamma=gamma, hidden=hidden, obs_dim=obs_dim)
    quadrature = {k: v for k, v in dataclasses.asdict(settings).items() if k not in CRITIC_SETTINGS}
    return CBEM(actor, gamma=gamma, critic=critic, **quadrature)


def build_trpo_update(
    settings: TRPOConfig,
    actor,
    *,
    gamma: float,
    hidden: tuple[int, ...],
    obs_dim: int | None = None,
    value_network=None,
) -> TRPO:
    """TRPO+GAE from its settings; the value network is the given one, or a tanh MLP of
    ``value_hidden`` (default ``hidden``) built now for ``obs_dim`` or on the first batch."""
    widths = tuple(settings.value_hidden or hidden)
    if value_network is None and obs_dim is not None:
        value_network = make_value_network(obs_dim, widths)
    fields = {**dataclasses.asdict(settings), "value_hidden": widths}
    return TRPO(actor, value_network=value_network, gamma=gamma, **fields)


def _obs_dim(env: EnvBase) -> int:
    return env.observation_spec["observation"].shape[-1]


def build_lem(config: TrainConfig, actor, env: EnvBase) -> LEM:
    return build_lem_update(
        config.lem, actor, gamma=config.gamma, hidden=config.hidden, obs_dim=_obs_dim(env)
    )


def build_cbem(config: TrainConfig, actor, env: EnvBase) -> CBEM:
    return build_cbem_update(
        config.cbem, actor, gamma=config.gamma, hidden=config.hidden, obs_dim=_obs_dim(env)
    )


def build_trpo(config: TrainConfig, actor, env: EnvBase) -> TRPO:
    return build_trpo_update(
        config.trpo, actor, gamma=config.gamma, hidden=config.hidden, obs_dim=_obs_dim(env)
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
            from the repository (LEM, CBEM, TRPO); ``"batch"``: ``step`` gets
            the collector's raw batch ``[n_envs, L]`` (PPO, DQN, REINFORCE).
    """

    policy: torch.nn.Module
    update: object
    consumes: Literal["episodes", "batch"] = "episodes"


def _on_categorical_actor(build_update: Callable[[TrainConfig, object, EnvBase], object]):
    """Builder of a trajectory algorithm whose update trains the paper's softmax policy, or
    for a continuous-action env a Gaussian one (``Normal``, its log-std as the run's
    ``log_std`` / ``init_log_std`` say, the env clipping its samples:
    :func:`~torchrl_em.models.make_gaussian_actor`)."""

    def build(config: TrainConfig, env: EnvBase) -> Algorithm:
        # categorical or Gaussian, from the action spec
        actor = make_actor(env, config.hidden, **config.policy_settings)
        return Algorithm(policy=actor, update=build_update(config, actor, env))

    return build


def build_reinforce(config: TrainConfig, env: EnvBase) -> Algorithm:
    """REINFORCE with a value baseline on the collector's batch (on-policy; see
    :mod:`torchrl_em.baselines.reinforce` for why not the episode repository)."""
    settings = config.reinforce
    actor = make_actor(env, config.hidden, **config.policy_settings)
    critic = make_state_value_network(env, settings.value_hidden or config.hidden)
    update = Reinforce(
        actor,
        critic,
        lr=settings.lr,
        value_lr=settings.value_lr,
        value_steps=settings.value_steps,
        gamma=config.gamma,
        normalize_advantage=settings.normalize_advantage,
        max_grad_norm=settings.max_grad_norm,
    )
    return Algorithm(policy=actor, update=update, consumes="batch")


def build_dqn(config: TrainConfig, env: EnvBase) -> Algorithm:
    """DQN; the collection policy is the Q-network's argmax with epsilon-greedy exploration."""
    settings = config.dqn
    qvalue_actor = make_qvalue_actor(env, config.hidden)
    update = DQN(
        qvalue_actor,
        lr=settings.lr,
        gamma=config.gamma,
        buffer_size=settings.buffer_size,
        batch_size=settings.batch_size,
        gradient_steps=settings.gradient_steps,
        learning_starts=settings.learning_starts,
        target_update_interval=settings.target_update_interval,
        loss_function=settings.loss_function,
        double_dqn=settings.double_dqn,
        max_grad_norm=settings.max_grad_norm,
    )
    policy = epsilon_greedy(qvalue_actor, settings.epsilon)
    return Algorithm(policy=policy, update=update, consumes="batch")


def build_ppo(config: TrainConfig, env: EnvBase) -> Algorithm:
    """PPO with GAE on the collector's batch; continuous actions get TorchRL's usual
    ``TanhNormal`` actor squashed onto the action bounds."""
    settings = config.ppo
    actor = make_actor(env, config.hidden, distribution="tanh_normal", **config.policy_settings)
    critic = make_state_value_network(env, settings.value_hidden or config.hidden)
    update = PPO(
        actor,
        critic,
        lr=settings.lr,
        anneal_iterations=config.iterations if settings.anneal_lr else None,
        gamma=config.gamma,
        gae_lambda=settings.gae_lambda,
        clip_epsilon=settings.clip_epsilon,
        epochs=settings.epochs,
        minibatch_size=settings.minibatch_size,
        critic_coeff=settings.critic_coeff,
        entropy_coeff=settings.entropy_coeff,
        max_grad_norm=settings.max_grad_norm,
    )
    return Algorithm(policy=actor, update=update, consumes="batch")


#: ``algo name -> builder(config, env) -> Algorithm``; baselines register here too.
BUILDERS: dict[str, Callable[[TrainConfig, EnvBase], Algorithm]] = {
    "lem": _on_categorical_actor(build_lem),
    "cbem": _on_categorical_actor(build_cbem),
    "trpo": _on_categorical_actor(build_trpo),
    "reinforce": build_reinforce,
    "dqn": build_dqn,
    "ppo": build_ppo,
}


def build_algorithm(config: TrainConfig, env: EnvBase) -> Algorithm:
    """The :class:`Algorithm` of ``config.algo`` for ``env``."""
    try:
        builder = BUILDERS[config.algo]
    except KeyError:
        raise ValueError(
            f"unknown algo {config.algo!r}; choose one of {sorted(BUILDERS)}"
        ) from None
    return builder(config, env)
