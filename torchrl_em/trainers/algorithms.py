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

TorchRL's ``Checkpoint`` has no component for the environments' state (a ``Collector``'s
``state_dict`` holds its policy and env transforms, not a gymnasium env's physics; Box2D
worlds cannot be pickled), so a trainer resumed from one continues with fresh episodes:
same policy, update state and stored episodes, different later batches. For an exact
resume register a :class:`~torchrl_em.trainers.RunRecorder` (what ``torchrl-em train``
does): its checkpoint replays every env copy to its saved state
(:func:`~torchrl_em.envs.make.snapshot_env`) and restores the collector's pending step.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.trainers import Trainer, UpdateWeights

from torchrl_em.config.schema import CBEMConfig, LEMConfig, TRPOConfig, setting_info
from torchrl_em.data.episodes import EpisodeRepository
from torchrl_em.objectives.lem import LEMLoss
from torchrl_em.trainers.steppers import EpisodeUpdateStepper, register_episode_repository
from torchrl_em.training.algorithms import build_cbem_update, build_lem_update, build_trpo_update
from torchrl_em.training.loggers import quiet_torchrl_info

__all__ = ["BaselineTrainer", "CBEMTrainer", "EpisodeTrainer", "LEMTrainer", "TRPOTrainer"]


class EpisodeTrainer(Trainer):
    """Shared base of the whole-episode trainers (LEM, CBEM, TRPO).

    One iteration: the collector's batch goes into the repository ``D`` (only complete
    episodes are stored), ``mu`` whole episodes are drawn from it and the update runs once
    on them (``optim_steps_per_batch=1``: one lambda search or one trust-region step per
    batch, as in Algorithms 1-2), then the collector gets the new policy weights. Logged
    per batch (and shown on the bar): ``mean_return`` (mean undiscounted return of the
    episodes the batch completed), ``max_return``, ``episodes``, and the update's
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
        min_new_episodes (int): beyond the paper (default 0: an update after every batch):
            skip updates until this many episodes have ended since the last one
            (:class:`~torchrl_em.trainers.EpisodeRepositoryHook`).
        consumes (str): ``"episodes"`` (default): the update gets ``mu`` whole episodes
            drawn from ``D``; ``"batch"``: the collector's raw batch (the baselines; ``D``
            then only records the returns of the episodes that finished).
        update_threads (int): torch threads for the update (default 1: collection-bound
            runs are fastest on one).
        publish_weights (callable, optional): ``publish_weights()`` sends the policy's
            new weights to the collector after each batch; default TorchRL's
            ``UpdateWeights`` for collectors other than an in-process ``Collector``.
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
        min_new_episodes: int = 0,
        consumes: str = "episodes",
        update_threads: int = 1,
        publish_weights=None,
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
        stepper = EpisodeUpdateStepper(update, consumes=consumes, threads=update_threads)
        super().__init__(
            collector=collector,
            total_frames=total_frames,
            frame_skip=frame_skip,
            optim_steps_per_batch=1,  # one whole update (search / line search) per batch
            loss_module=policy,  # only checkpointed: the update owns its loss
            optimization_stepper=stepper,  # the update owns its optimizer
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
        self.stepper = stepper
        self.repository_hook = register_episode_repository(
            self,
            repository,
            mu=mu,
            min_episodes=min_episodes,
            min_new_episodes=min_new_episodes,
            consumes=consumes,
        )
        # As OnPolicyTrainer: push the new weights to the collector after each batch, for
        # multi-process and Ray collectors. An in-process Collector runs this very module;
        # copying its weights onto themselves would only bump the parameters' autograd
        # version counters (LEM then fails its next backward), so it is skipped.
        if publish_weights is not None:
            self.register_op("post_steps", publish_weights)
        elif collector is not None and not isinstance(collector, Collector):
            weights = partial(TensorDict.from_module, policy)
            self.register_op(
                "post_steps", UpdateWeights(collector, 1, policy_weights_getter=weights)
            )

    def train(self):
        """``torchrl.trainers.Trainer.train``, then the run's closing warning (no update
        accepted), as ``torchrl-em train`` gives it."""
        result = super().train()
        if self.stepper.monitor is not None:
            self.stepper.monitor.finish()
        return result

    @property
    def returns(self) -> list[float]:
        """Mean return of the episodes each batch completed (batches without one are left out)."""
        return [h["mean_return"] for h in self.repository_hook.history]


def _settings(kwargs: dict, config_class):
    """Take the algorithm's settings (the fields of ``config_class``, its schema in
    :mod:`torchrl_em.config.schema`) out of ``kwargs`` and validate them; the rest go to
    :class:`EpisodeTrainer`."""
    names = set(setting_info(config_class))
    return config_class(**{name: kwargs.pop(name) for name in names & kwargs.keys()})


def policy_widths(actor: torch.nn.Module, default=(32, 32)) -> tuple[int, ...]:
    """The hidden widths of an MLP actor (the output sizes of its ``Linear`` layers but
    the last), for a critic of the same shape; ``default`` where it has fewer than two."""
    widths = [m.out_features for m in actor.modules() if isinstance(m, torch.nn.Linear)]
    return tuple(widths[:-1]) if len(widths) > 1 else tuple(default)


class LEMTrainer(EpisodeTrainer):
    """LEM (Algorithm 2): first-order steps on the LEM loss (eq. 24-26) inside the lambda
    search that keeps the mean state KL (eq. 13) under ``delta``.

    Every setting of :class:`~torchrl_em.config.schema.LEMConfig` is a keyword argument of
    the same name and default (``delta``, ``lr``, ``credit``, ...; ``torchrl-em train
    --help`` lists them); the rest go to :class:`EpisodeTrainer` (``collector``,
    ``total_frames``, ``mu``, ``max_steps``, ...). ``value_hidden=None``: the actor's widths.
    Categorical, Gaussian and TanhNormal actors.

    Keyword Args:
        actor_network: the collector's policy (a ``ProbabilisticActor``); the loss is
            built from the loss settings (``credit``, ``return_transform``, ...).
        loss_module (LEMLoss, optional): a loss of your own instead of ``actor_network``
            (the loss settings are then the loss's own, not keyword arguments).
        optimizer (str or torch.optim.Optimizer): the schema's ``"adam"`` (default) or
            ``"sgd"`` at ``lr``, or an optimizer of your own over the loss's parameters.
        critic (ValueBaseline, optional): the ``V(s)`` of ``credit="gae"``; default one
            built from the ``value_*`` settings.
        gamma (float): discount of the returns (0.99).

    Examples:
        >>> import torch
        >>> from torchrl.collectors import Collector
        >>> from torchrl_em.envs import make_env
        >>> from torchrl_em.models import make_categorical_actor
        >>> from torchrl_em.trainers import LEMTrainer
        >>> env = make_env("cartpole", num_envs=4, seed=0)
        >>> actor = make_categorical_actor(env)
        >>> collector = Collector(env, actor, frames_per_batch=200, total_frames=-1,
        ...                       auto_register_policy_transforms=False)
        >>> trainer = LEMTrainer(collector=collector, total_frames=400, mu=4, max_steps=200,
        ...                      actor_network=actor, lr=1e-2, delta=1e-2,
        ...                      progress_bar=False)
        >>> trainer.train()
        >>> trainer.collected_frames
        400
    """

    _algo_name = "LEM"

    def __init__(
        self,
        *,
        actor_network: torch.nn.Module | None = None,
        loss_module: LEMLoss | None = None,
        optimizer: str | torch.optim.Optimizer = LEMConfig.optimizer,
        critic=None,
        gamma: float = 0.99,
        **kwargs,
    ) -> None:
        if isinstance(optimizer, str):
            kwargs["optimizer"], optimizer = optimizer, None  # the schema's setting
        if loss_module is not None:
            if not isinstance(loss_module, LEMLoss):
                raise TypeError(f"loss_module must be a LEMLoss, got {type(loss_module).__name__}")
            given = sorted(set(_LOSS_SETTINGS) & kwargs.keys())
            if given:
                raise ValueError(
                    f"{given} are settings of the loss: with loss_module= set them on the "
                    "LEMLoss, or pass actor_network= instead"
                )
            if actor_network is not None and actor_network is not loss_module.actor_network:
                raise ValueError("actor_network is not the loss_module's actor")
            actor_network = loss_module.actor_network
        elif actor_network is None:
            raise TypeError("LEMTrainer needs actor_network= (or loss_module=)")
        settings = _settings(kwargs, LEMConfig)
        update = build_lem_update(
            settings,
            actor_network,
            gamma=gamma,
            hidden=policy_widths(actor_network),
            loss=loss_module,
            optimizer=optimizer,
            critic=critic,
        )
        super().__init__(update=update, policy=actor_network, **kwargs)


#: LEMConfig fields that configure the loss (given by ``loss_module=`` instead).
_LOSS_SETTINGS = ("credit", "return_transform", "entropy_coeff", "psi")


class CBEMTrainer(EpisodeTrainer):
    """CBEM (Algorithm 1): the Bayesian-quadrature policy gradient (eq. 8-12) and a
    conjugate-gradient natural step with a KL line search (eq. 14-16).

    Every setting of :class:`~torchrl_em.config.schema.CBEMConfig` is a keyword argument of
    the same name and default; the rest go to :class:`EpisodeTrainer`.
    ``value_hidden=None``: the actor's widths. Categorical, Gaussian and TanhNormal actors.

    Keyword Args:
        actor_network: the collector's policy (a ``ProbabilisticActor``).
        critic (ValueBaseline, optional): the ``V(s)`` of the beyond-the-paper
            ``credit="gae"``; default one built from the ``value_*`` settings.
        gamma (float): discount of the trajectory returns (0.99).
    """

    _algo_name = "CBEM"

    def __init__(
        self, *, actor_network: torch.nn.Module, critic=None, gamma: float = 0.99, **kwargs
    ) -> None:
        settings = _settings(kwargs, CBEMConfig)
        update = build_cbem_update(
            settings,
            actor_network,
            gamma=gamma,
            hidden=policy_widths(actor_network),
            critic=critic,
        )
        super().__init__(update=update, policy=actor_network, **kwargs)


class TRPOTrainer(EpisodeTrainer):
    """TRPO with GAE advantages (the paper's baseline) on the same trust-region engine as
    CBEM, updating on the latest ``mu`` whole episodes (on-policy: keep ``capacity = mu``).

    Every setting of :class:`~torchrl_em.config.schema.TRPOConfig` is a keyword argument of
    the same name and default; the rest go to :class:`EpisodeTrainer`.
    ``value_hidden=None``: the actor's widths. Categorical, Gaussian and TanhNormal actors.

    Keyword Args:
        actor_network: the collector's policy (a ``ProbabilisticActor``).
        value_network (TensorDictModule, optional): ``V(s)`` writing ``"state_value"``;
            default a tanh MLP of ``value_hidden``.
        gamma (float): discount of the returns (0.99).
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
        settings = _settings(kwargs, TRPOConfig)
        update = build_trpo_update(
            settings,
            actor_network,
            gamma=gamma,
            hidden=policy_widths(actor_network),
            value_network=value_network,
        )
        super().__init__(update=update, policy=actor_network, **kwargs)


class BaselineTrainer(EpisodeTrainer):
    """The baselines (PPO, DQN, REINFORCE: :mod:`torchrl_em.baselines`) in the same
    trainer: the update runs on the collector's raw batch (``consumes="batch"``), and the
    repository only records the returns of the episodes that finished, so the logged
    metrics are those of the whole-episode trainers.

    Keyword Args:
        update: a baseline's update (``step(batch) -> TensorDict``), e.g.
            :class:`~torchrl_em.baselines.PPO`; :func:`~torchrl_em.trainers.make_trainer`
            builds it from a preset.
        policy (nn.Module): the collector's policy (for DQN the epsilon-greedy one).
        The rest: as :class:`EpisodeTrainer`.
    """

    _algo_name = "baseline"

    def __init__(self, *, update: Any, policy: torch.nn.Module, **kwargs) -> None:
        kwargs.setdefault("mu", 2)  # D only records returns
        super().__init__(update=update, policy=policy, consumes="batch", **kwargs)
