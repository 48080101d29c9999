"""Algorithm trainers in the style of ``torchrl.trainers.algorithms``: ``LEMTrainer``,
``CBEMTrainer`` and ``TRPOTrainer``, so that ``LEMTrainer(...).train()`` is all a user writes.

Each is a thin subclass of :class:`EpisodeTrainer`, which builds on the stock
``torchrl.trainers.Trainer`` (keyword-only, TorchRL's argument names: ``collector``,
``total_frames``, ``logger``, ``progress_bar``, ``seed``, ``checkpoint``, ...) and wires
:class:`~torchrl_em.trainers.EpisodeRepositoryHook` (the whole-episode repository ``D``,
line 2 of Algorithms 1-2) and :class:`~torchrl_em.trainers.EpisodeUpdateStepper` (the
update) into it.

Why not ``torchrl.trainers.algorithms.OnPolicyTrainer`` (PPO's base): it does not forward
an ``optimization_stepper`` (our updates own their optimizer and line search); it wires a
``GAE`` value-estimator hook on ``loss_module.critic_network`` (LEM and CBEM weight whole
trajectories by their return, eq. 1 and 24, and have no critic; TRPO, and LEM with the
beyond-the-paper ``credit="gae"``, compute GAE themselves per padded episode, with
:class:`~torchrl_em.optimizers.ValueBaseline`); and its replay buffer flattens the batch into transitions, while our
updates need ``mu`` whole episodes ``[mu, T]``. What it does that fits is kept here too:
the collector receives the new weights after every batch (``UpdateWeights``), and a
``checkpoint=`` (``torchrl.checkpoint.Checkpoint``) saves the policy, the update's state
and the repository, which the hook and the stepper register as trainer modules.

``torchrl-em train`` keeps its own checkpoint (:mod:`torchrl_em.training.checkpoint`) for
its bit-exact resume: it replays every env copy to its saved state (Box2D worlds cannot
be pickled; :func:`~torchrl_em.envs.make.snapshot_env`) and restores the collector's
pending step. ``torchrl.checkpoint`` has no component for either (a ``Collector``'s
``state_dict`` holds its policy and env transforms, not a gymnasium env's physics), so a
trainer resumed from a ``Checkpoint`` continues with fresh episodes: same policy, update
state and stored episodes, different later batches.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.trainers import Trainer, UpdateWeights

from torchrl_em.data.episodes import EpisodeRepository
from torchrl_em.objectives.lem import LEMLoss
from torchrl_em.optimizers.cbem import CBEM
from torchrl_em.optimizers.critic import ValueBaseline
from torchrl_em.optimizers.lem import LEM
from torchrl_em.optimizers.trpo import TRPO
from torchrl_em.trainers.steppers import EpisodeUpdateStepper, register_episode_repository
from torchrl_em.training.config import CBEMConfig, TRPOConfig
from torchrl_em.training.loggers import quiet_torchrl_info

__all__ = ["CBEMTrainer", "EpisodeTrainer", "LEMTrainer", "TRPOTrainer"]


class EpisodeTrainer(Trainer):
    """Shared base of the whole-episode trainers (LEM, CBEM, TRPO).

    One iteration: the collector's batch goes into the repository ``D`` (only complete
    episodes are stored), ``mu`` whole episodes are drawn from it and the update runs once
    on them (``optim_steps_per_batch=1``: one lambda search or one trust-region step per
    batch, as in Algorithms 1-2), then the collector gets the new policy weights. Logged
    per batch (and shown on the bar): ``episode_return`` (mean undiscounted return of the
    episodes the batch completed), ``episode_return_max``, ``episodes``, and the update's
    diagnostics (``kl``, ``accepted``, ...).

    Keyword Args:
        collector: a TorchRL collector running ``policy`` (``Collector``,
            ``MultiSyncCollector``, ``RayCollector``, ...).
        total_frames (int): env steps to collect.
        update: an object with ``step(trajectories [mu, T]) -> TensorDict`` (``LEM``,
            ``CBEM``, ``TRPO``); the subclasses build it from their settings.
        policy (nn.Module): the module whose weights the collector runs; checkpointed as
            the trainer's ``loss_module``.
        mu (int): episodes per update (Table I: 20 on CartPole, 160 otherwise).
        repository (EpisodeRepository, optional): ``D``; default
            ``EpisodeRepository(capacity or mu, max_steps)``.
        capacity (int, optional): size of the default repository in episodes (default mu).
        max_steps (int, optional): ``T``, the episode cap; needed for the default repository.
        min_episodes (int): skip updates until ``D`` holds this many episodes (default 2).
        logger, progress_bar, seed, log_interval, save_trainer_interval,
        save_trainer_file, checkpoint, checkpoint_rotation, log_timings, frame_skip: as
            in ``torchrl.trainers.Trainer`` (``log_interval`` defaults to 0 here: every
            batch is logged).

    Attributes:
        repository_hook (EpisodeRepositoryHook): ``D`` and the per-batch ``history`` of
            returns.
    """

    _algo_name: str = "episode"

    def __init__(
        self,
        *,
        collector,
        total_frames: int,
        update: Any,
        policy: torch.nn.Module,
        mu: int,
        repository: EpisodeRepository | None = None,
        capacity: int | None = None,
        max_steps: int | None = None,
        min_episodes: int = 2,
        frame_skip: int = 1,
        logger=None,
        progress_bar: bool = True,
        seed: int | None = None,
        log_interval: int = 0,
        save_trainer_interval: int = 10000,
        save_trainer_file=None,
        checkpoint=None,
        checkpoint_rotation=None,
        log_timings: bool = False,
    ) -> None:
        if total_frames < 1:
            raise ValueError(
                f"total_frames must be >= 1 (a budget of env steps), got {total_frames}"
            )
        if repository is None:
            if max_steps is None:
                raise ValueError(
                    f"{type(self).__name__} needs repository= or max_steps= (T, the episode "
                    "cap) to build its episode repository"
                )
            repository = EpisodeRepository(capacity or mu, max_steps)
        if progress_bar:
            quiet_torchrl_info()  # TorchRL's INFO lines would break the bar
        super().__init__(
            collector=collector,
            total_frames=total_frames,
            frame_skip=frame_skip,
            optim_steps_per_batch=1,  # one whole update (search / line search) per batch
            loss_module=policy,  # only checkpointed: the update owns its loss
            optimization_stepper=EpisodeUpdateStepper(update),  # the update owns its optimizer
            logger=logger,
            progress_bar=progress_bar,
            seed=seed,
            log_interval=log_interval,
            save_trainer_interval=save_trainer_interval,
            save_trainer_file=save_trainer_file,
            checkpoint=checkpoint,
            checkpoint_rotation=checkpoint_rotation,
            log_timings=log_timings,
        )
        self.update = update
        self.policy = policy
        self.repository_hook = register_episode_repository(
            self, repository, mu=mu, min_episodes=min_episodes
        )
        # As OnPolicyTrainer: push the new weights to the collector after each batch, for
        # multi-process and Ray collectors. An in-process Collector runs this very module;
        # copying its weights onto themselves would only bump the parameters' autograd
        # version counters (LEM then fails its next backward), so it is skipped.
        if not isinstance(collector, Collector):
            weights = partial(TensorDict.from_module, policy)
            self.register_op(
                "post_steps", UpdateWeights(collector, 1, policy_weights_getter=weights)
            )

    @property
    def returns(self) -> list[float]:
        """Mean return of the episodes each batch completed (batches without one are left out)."""
        return [h["episode_return"] for h in self.repository_hook.history]


class LEMTrainer(EpisodeTrainer):
    """LEM (Algorithm 2): first-order steps on the LEM loss (eq. 24-26) inside the lambda
    search that keeps the mean state KL (eq. 13) under ``delta``.

    Keyword Args:
        loss_module (LEMLoss): the LEM loss over the collector's policy.
        optimizer (torch.optim.Optimizer, optional): default ``Adam(loss.parameters(), lr)``.
        lr (float): learning rate ``alpha`` of eq. 26 for the default optimizer (Table I 1e-3).
        delta, epochs, lambda_init, lambda_factor, max_tries, on_failure, lambda_scale: the
            lambda search (:class:`~torchrl_em.optimizers.LEM`; Table I: delta 1e-3).
        minibatches (int): optimizer steps per epoch, each on 1/n of the samples (beyond
            the paper; 1 = full batch).
        adapt_lr (float, optional): factor of LEM's KL-adaptive learning rate (beyond the
            paper; ``None`` keeps the optimizer's rate fixed).
        adapt_lambda (float, optional): factor of LEM's adaptive lambda start (beyond the
            paper; ``None``: every search starts at ``lambda_init``).
        **kwargs: :class:`EpisodeTrainer`'s (``collector``, ``total_frames``, ``mu``, ...).

    Examples:
        >>> import torch
        >>> from torchrl.collectors import Collector
        >>> from torchrl_em.envs import make_env
        >>> from torchrl_em.models import make_categorical_actor
        >>> from torchrl_em.objectives import LEMLoss
        >>> from torchrl_em.trainers import LEMTrainer
        >>> env = make_env("cartpole", num_envs=4, max_steps=200, seed=0)
        >>> actor = make_categorical_actor(env)
        >>> collector = Collector(env, actor, frames_per_batch=200, total_frames=-1,
        ...                       auto_register_policy_transforms=False)
        >>> trainer = LEMTrainer(collector=collector, total_frames=400, mu=4, max_steps=200,
        ...                      loss_module=LEMLoss(actor), lr=1e-2, delta=1e-2,
        ...                      progress_bar=False)
        >>> trainer.train()
        >>> trainer.collected_frames
        400
    """

    _algo_name = "LEM"

    def __init__(
        self,
        *,
        loss_module: LEMLoss,
        optimizer: torch.optim.Optimizer | None = None,
        lr: float = 1e-3,
        delta: float = 1e-3,
        epochs: int = 1,
        lambda_init: float = 1.0,
        lambda_factor: float = 10.0,
        max_tries: int = 10,
        on_failure: str = "backtrack",
        lambda_scale: str = "absolute",
        minibatches: int = 1,
        adapt_lr: float | None = None,
        adapt_lambda: float | None = None,
        critic=None,
        **kwargs,
    ) -> None:
        if not isinstance(loss_module, LEMLoss):
            raise TypeError(f"loss_module must be a LEMLoss, got {type(loss_module).__name__}")
        if optimizer is None:
            if not lr > 0:
                raise ValueError(f"lr must be positive, got {lr}")
            optimizer = torch.optim.Adam(loss_module.parameters(), lr=lr)
        update = LEM(
            loss_module,
            optimizer,
            delta=delta,
            epochs=epochs,
            lambda_init=lambda_init,
            lambda_factor=lambda_factor,
            max_tries=max_tries,
            on_failure=on_failure,
            lambda_scale=lambda_scale,
            minibatches=minibatches,
            adapt_lr=adapt_lr,
            adapt_lambda=adapt_lambda,
            critic=critic,
        )
        super().__init__(update=update, policy=loss_module.actor_network, **kwargs)


class CBEMTrainer(EpisodeTrainer):
    """CBEM (Algorithm 1): the Bayesian-quadrature policy gradient (eq. 8-12) and a
    conjugate-gradient natural step with a KL line search (eq. 14-16).

    Keyword Args:
        actor_network: the collector's categorical policy (a ``ProbabilisticActor``).
        delta (float): trust-region size on the mean state KL (Table I: 1e-4).
        gamma (float): discount of the trajectory returns (0.99).
        kernel, hyperparameters, fisher_damping, noise, cg_iterations, cg_damping,
        backtrack_factor, max_backtracks, hessian_subsample, credit, segment_length,
        return_transform, gram_precision: the fields of
            :class:`~torchrl_em.training.config.CBEMConfig` (CBEM's settings; same defaults).
        gae_lambda, value_lr, value_epochs, value_minibatches, value_hidden: the critic of
            the beyond-the-paper ``credit="gae"`` (a
            :class:`~torchrl_em.optimizers.ValueBaseline`; ``value_hidden=None``: its
            default widths).
        **kwargs: :class:`EpisodeTrainer`'s (``collector``, ``total_frames``, ``mu``, ...).
    """

    _algo_name = "CBEM"

    def __init__(self, *, actor_network: torch.nn.Module, gamma: float = 0.99, **kwargs) -> None:
        settings = _pop_settings(kwargs, CBEMConfig)  # the fields of CBEMConfig, as CBEM's
        critic_fields = {  # CBEMConfig's critic fields -> ValueBaseline's arguments
            argument: settings.pop(name, None) for name, argument in _CRITIC_ARGUMENTS.items()
        }
        critic_settings = {k: v for k, v in critic_fields.items() if v is not None}
        if "hidden" in critic_settings:
            critic_settings["hidden"] = tuple(critic_settings["hidden"])
        if settings.get("credit") == "gae":
            settings["critic"] = ValueBaseline(gamma=gamma, **critic_settings)
        update = CBEM(actor_network, gamma=gamma, **settings)
        super().__init__(update=update, policy=actor_network, **kwargs)


class TRPOTrainer(EpisodeTrainer):
    """TRPO with GAE advantages (the paper's baseline) on the same trust-region engine as
    CBEM, updating on the latest ``mu`` whole episodes (on-policy: keep ``capacity = mu``).

    Keyword Args:
        actor_network: the collector's categorical policy.
        value_network (TensorDictModule, optional): ``V(s)`` writing ``"state_value"``;
            default a tanh MLP of ``value_hidden``.
        delta (float): trust-region size on the mean state KL (Table I: 1e-3).
        gamma (float): discount of the returns (0.99).
        gae_lambda, value_lr, value_epochs, value_minibatches, value_hidden, cg_iterations,
        cg_damping, backtrack_factor, max_backtracks, hessian_subsample, return_transform:
            the fields of :class:`~torchrl_em.training.config.TRPOConfig` (TRPO's settings; same defaults,
            ``value_hidden=None``: TRPO's default widths).
        **kwargs: :class:`EpisodeTrainer`'s (``collector``, ``total_frames``, ``mu``, ...).
    """

    _algo_name = "TRPO"

    def __init__(
        self,
        *,
        actor_network: torch.nn.Module,
        value_network=None,
        gamma: float = 0.99,
        **kwargs,
    ) -> None:
        settings = _pop_settings(kwargs, TRPOConfig)  # the fields of TRPOConfig, as TRPO's
        if settings.get("value_hidden") is None:
            settings.pop("value_hidden", None)  # TRPO's default widths
        else:
            settings["value_hidden"] = tuple(settings["value_hidden"])
        update = TRPO(actor_network, value_network=value_network, gamma=gamma, **settings)
        super().__init__(update=update, policy=actor_network, **kwargs)


#: CBEMConfig's critic fields and the :class:`ValueBaseline` arguments they set.
_CRITIC_ARGUMENTS = {
    "gae_lambda": "gae_lambda",
    "value_lr": "lr",
    "value_epochs": "epochs",
    "value_minibatches": "minibatches",
    "value_hidden": "hidden",
}


def _pop_settings(kwargs: dict, config_class) -> dict:
    """Take the algorithm's settings (the fields of ``config_class``, the same names as the
    update's keyword arguments) out of ``kwargs``; the rest go to :class:`EpisodeTrainer`.
    One list of settings: the config dataclass (``torchrl_em.training.config``)."""
    names = {f.name for f in dataclasses.fields(config_class)}
    return {name: kwargs.pop(name) for name in names & kwargs.keys()}
