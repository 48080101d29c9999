"""LEM and CBEM inside a stock :class:`torchrl.trainers.Trainer`.

A TorchRL ``Trainer`` collects a batch, runs its ``batch_process`` hooks, then, for each
of ``optim_steps_per_batch`` steps, turns the batch into a ``sub_batch`` with its
``process_optim_batch`` hooks and hands that to an ``OptimizationStepper``. The paper's
algorithms (Algorithms 1-2) update on ``mu`` *whole* episodes drawn from the repository
``D``, so two pieces plug in:

- :class:`EpisodeRepositoryHook` (the analogue of TorchRL's ``ReplayBufferTrainer``):
  ``batch_process`` adds each collector batch to an
  :class:`~torchrl_em.data.EpisodeRepository` (line 2 of Algorithms 1-2, episodes cut at
  batch edges are carried over and stored only once complete); ``process_optim_batch``
  replaces the batch with ``mu`` whole episodes ``[mu, T]`` drawn from it;
  ``pre_steps_log`` logs the returns of the episodes that just finished.
- :class:`EpisodeUpdateStepper`: ``step(trainer, sub_batch)`` runs the update
  (:class:`~torchrl_em.optimizers.LEM`'s lambda search, :class:`~torchrl_em.optimizers.CBEM`'s
  trust-region step, or anything with ``step(trajectories) -> TensorDict``) and returns
  its diagnostics as float scalars, which the Trainer averages and logs.

Neither uses a deprecated hook stage (``optimizer``, ``post_loss``, ``process_loss``).
"""

from __future__ import annotations

import math
from typing import Any, Literal, Protocol

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.trainers import OptimizationStepper, Trainer, TrainerHookBase

from torchrl_em.data.episodes import MASK_KEY, REWARD_KEY, EpisodeRepository
from torchrl_em.data.validate import check_collector_actions
from torchrl_em.functional.returns import undiscounted_returns
from torchrl_em.trainers.collection import torch_threads
from torchrl_em.training.health import UpdateMonitor
from torchrl_em.training.metrics import update_status


class EpisodeUpdate(Protocol):
    """What :class:`EpisodeUpdateStepper` drives: one policy update on whole episodes."""

    def step(self, trajectories: TensorDictBase) -> TensorDictBase: ...


class EpisodeRepositoryHook(TrainerHookBase):
    """Feeds a Trainer's collected batches into the whole-episode repository ``D``.

    :meth:`register` installs three ops on the trainer (all non-deprecated stages):

    - ``batch_process`` -> :meth:`extend`: ``repository.extend(batch)``; the batch itself
      is passed on unchanged (so the Trainer still counts its frames);
    - ``process_optim_batch`` -> :meth:`sample`: ``mu`` whole episodes ``[mu, T]`` (with
      ``("collector", "mask")``); while the repository holds fewer than ``min_episodes``
      the Trainer skips that optimization step;
    - ``pre_steps_log`` -> :meth:`log`: ``mean_return`` (mean undiscounted return of
      the episodes completed by the latest batch, shown on the progress bar),
      ``max_return`` and ``episodes``: the names of ``torchrl-em train``'s metrics.csv.

    Args:
        repository: the :class:`~torchrl_em.data.EpisodeRepository` to fill and draw from.

    Keyword Args:
        mu (int): episodes per update (>= 2; Table I: 20 on CartPole, 160 on LunarLander).
            Fewer are drawn while the repository holds fewer.
        min_episodes (int): skip the update until the repository holds this many
            episodes (>= 2: the updates subtract a batch mean). Default 2.
        min_new_episodes (int): beyond the paper (0, the paper: an update after every
            batch): skip the update until this many episodes have been completed since
            the last one, so that no stored episode steers more than about
            ``capacity / min_new_episodes`` updates (Algorithm 1 updates after every
            batch: with a small repository and long episodes each episode then steers
            many successive steps of size ``delta``). On CBEM's CartPole stalls it did
            not help (benchmarks/results/cbem-stalls).

    Attributes:
        history (list[dict]): one entry per collected batch that completed an episode:
            ``{"frames", "mean_return", "episodes"}`` (``frames`` counted by the
            trainer before the batch).

    Examples:
        >>> from torchrl_em.data import EpisodeRepository
        >>> from torchrl_em.trainers import EpisodeRepositoryHook
        >>> hook = EpisodeRepositoryHook(EpisodeRepository(capacity=20, max_steps=200), mu=20)
        >>> hook.mu
        20
    """

    def __init__(
        self,
        repository: EpisodeRepository,
        *,
        mu: int,
        min_episodes: int = 2,
        min_new_episodes: int = 0,
        consumes: Literal["episodes", "batch"] = "episodes",
    ) -> None:
        if consumes not in ("episodes", "batch"):
            raise ValueError(f"consumes must be 'episodes' or 'batch', got {consumes!r}")
        if mu < 2:
            raise ValueError(f"mu must be >= 2 (the update uses batch means), got {mu}")
        if mu > repository.capacity:
            raise ValueError(
                f"mu ({mu}) is larger than the repository capacity ({repository.capacity})"
            )
        if not 2 <= min_episodes <= repository.capacity:
            raise ValueError(
                f"min_episodes must lie in [2, capacity={repository.capacity}], got {min_episodes}"
            )
        if isinstance(min_new_episodes, bool) or not (
            isinstance(min_new_episodes, int) and 0 <= min_new_episodes <= repository.capacity
        ):
            raise ValueError(
                f"min_new_episodes must be an integer in [0, capacity={repository.capacity}], "
                f"got {min_new_episodes!r}"
            )
        self.repository = repository
        self.mu = mu
        self.min_episodes = min_episodes
        self.min_new_episodes = min_new_episodes
        self.new_episodes = 0  # completed since the last update
        self.consumes = consumes
        self.history: list[dict] = []
        self._latest: TensorDictBase | None = None
        self._latest_returns: torch.Tensor | None = None
        self._trainer: Trainer | None = None

    def latest_returns(self) -> torch.Tensor:
        """Undiscounted returns of the episodes the latest batch completed (maybe empty;
        computed once per batch)."""
        if self._latest_returns is None:
            episodes = self._latest
            self._latest_returns = (
                torch.empty(0)
                if episodes is None
                else undiscounted_returns(episodes.get(REWARD_KEY), episodes.get(MASK_KEY))
            )
        return self._latest_returns

    def extend(self, batch: TensorDictBase) -> TensorDictBase:
        """``batch_process``: store the episodes ``batch`` completes; return ``batch``."""
        self._latest = self.repository.extend(batch)
        self._latest_returns = None
        if self._latest is not None:
            self.new_episodes += self._latest.shape[0]
        return batch

    def sample(self, batch: TensorDictBase) -> TensorDictBase:
        """``process_optim_batch``: ``mu`` whole episodes ``[mu, T]``; while the repository
        holds fewer than ``min_episodes``, or fewer than ``min_new_episodes`` episodes
        ended since the last update, ``StopIteration``, which makes the Trainer skip the
        optimization step (a ``None`` would hand the stepper the raw batch). With
        ``consumes="batch"`` (PPO, DQN, REINFORCE): the collector's batch itself."""
        if self.consumes == "batch":
            return batch
        if len(self.repository) < self.min_episodes or self.new_episodes < self.min_new_episodes:
            raise StopIteration
        self.new_episodes = 0
        return self.repository.sample(self.mu)

    def log(self, batch: TensorDictBase) -> dict[str, Any] | None:
        """``pre_steps_log``: returns of the episodes the latest batch completed."""
        if self._latest is None:
            return None
        returns = self.latest_returns()
        mean = returns.mean().item()
        frames = self._trainer.collected_frames if self._trainer is not None else math.nan
        self.history.append({"frames": frames, "mean_return": mean, "episodes": len(returns)})
        return {
            "mean_return": mean,
            "max_return": returns.max().item(),
            "episodes": float(len(returns)),
            "log_pbar": True,
        }

    def state_dict(self) -> dict[str, Any]:
        return {
            "mu": self.mu,
            "repository": self.repository.state_dict(),
            "new_episodes": self.new_episodes,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.repository.load_state_dict(state_dict["repository"])
        self.new_episodes = int(state_dict.get("new_episodes", 0))

    def register(self, trainer: Trainer, name: str = "episode_repository") -> None:
        """Install :meth:`extend`, :meth:`sample` and :meth:`log` on ``trainer``."""
        check_collector_actions(getattr(trainer, "collector", None))  # one-hot spec trap
        trainer.register_op("batch_process", self.extend)
        trainer.register_op("process_optim_batch", self.sample)
        trainer.register_op("pre_steps_log", self.log)
        trainer.register_module(name, self)
        self._trainer = trainer


class EpisodeUpdateStepper(OptimizationStepper):
    """A TorchRL ``OptimizationStepper`` running LEM or CBEM on whole episodes.

    ``step(trainer, sub_batch)`` calls ``update.step(sub_batch)``: for
    :class:`~torchrl_em.optimizers.LEM` the lambda search of Algorithm 2 (first-order
    steps on eq. 24 until the mean state KL of eq. 13 is within ``delta``), for
    :class:`~torchrl_em.optimizers.CBEM` Algorithm 1 (Bayesian-quadrature gradient,
    eq. 8-12, and the trust-region step of eq. 15-16). The update owns its optimizer, so
    build the Trainer with ``optimizer=None``. ``sub_batch`` must be padded whole
    episodes with ``("collector", "mask")``: register an :class:`EpisodeRepositoryHook`
    (or use a collector that yields whole episodes, ``traj_format="padded"``).

    The returned diagnostics (``kl``, ``lambda``, ``accepted``, ``applied``, ...; see the
    update's ``step``) are float32 scalars, so the Trainer can average and log them; a
    batch skipped as degenerate (e.g. every return equal) logs ``skipped=1`` and no NaN
    ``lambda`` or loss. :attr:`monitor` counts the statuses and warns (once) on a streak of
    skipped or rejected updates, as ``torchrl-em train`` does.

    Args:
        update: an object with ``step(trajectories [mu, T]) -> TensorDict`` of batch-less
            diagnostics, e.g. ``LEM(loss, optimizer)`` or ``CBEM(actor)``. Its
            ``state_dict`` / ``load_state_dict``, where it has them, are checkpointed
            with the trainer.

    Keyword Args:
        consumes (str): ``"episodes"`` (default): ``sub_batch`` is ``[mu, T]`` whole
            episodes; ``"batch"``: the collector's raw batch (the PPO, DQN and REINFORCE
            baselines).
        threads (int): torch threads for the update (>= 1; default 1). Results then
            differ from a 1-thread run's in float rounding, not in distribution.

    Attributes:
        last_diagnostics (dict): the latest step's diagnostics as Python scalars, at their
            own precision (``{}`` until a step ran); what ``metrics.csv`` records.

    Examples:
        >>> import torch
        >>> from torchrl_em.envs import make_env
        >>> from torchrl_em.models import make_categorical_actor
        >>> from torchrl_em.optimizers import CBEM
        >>> from torchrl_em.trainers import EpisodeUpdateStepper
        >>> actor = make_categorical_actor(make_env("cartpole", num_envs=2))
        >>> stepper = EpisodeUpdateStepper(CBEM(actor, delta=1e-3))
        >>> type(stepper.update).__name__
        'CBEM'
    """

    def __init__(
        self,
        update: EpisodeUpdate,
        *,
        consumes: Literal["episodes", "batch"] = "episodes",
        threads: int = 1,
    ) -> None:
        if not (isinstance(threads, int) and threads >= 1):
            raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
        if not callable(getattr(update, "step", None)):
            raise TypeError(
                f"update must have a step(trajectories) method (LEM, CBEM, ...), got "
                f"{type(update).__name__}"
            )
        self.update = update
        self.consumes = consumes
        self.threads = threads
        #: update-status counts and warnings (a run's recorder brings its own and sets
        #: this to ``None``)
        self.monitor: UpdateMonitor | None = UpdateMonitor(stall=None)
        self.steps = 0
        self.last_diagnostics: dict[str, Any] = {}

    def step(self, trainer: Trainer, sub_batch: TensorDictBase) -> TensorDictBase:
        """One update on ``sub_batch`` (``[mu, T]`` whole episodes); float diagnostics."""
        if self.consumes == "episodes" and (
            MASK_KEY not in sub_batch.keys(include_nested=True) or sub_batch.batch_dims != 2
        ):
            raise ValueError(
                "EpisodeUpdateStepper needs padded whole episodes [mu, T] with "
                f"{MASK_KEY}, got a batch of shape {tuple(sub_batch.shape)}: register an "
                "EpisodeRepositoryHook(repository, mu=...) on the trainer"
            )
        with torch_threads(self.threads):
            diagnostics = self.update.step(sub_batch)
        self.last_diagnostics = {k: _scalar(v) for k, v in diagnostics.to_dict().items()}
        values = {k: torch.as_tensor(v).detach().float() for k, v in diagnostics.items()}
        self.steps += 1
        status = update_status(self.last_diagnostics)
        if self.monitor is not None:  # warns on a streak of skipped or rejected steps
            self.monitor.add(self.steps, status)
        # A skipped (degenerate) batch has no lambda or loss: leave them out rather than
        # log NaN, and say it was skipped, so accepted=False reads as no bound failure.
        logged = {k: v for k, v in values.items() if v.numel() != 1 or torch.isfinite(v)}
        logged["skipped"] = torch.tensor(float(status == "skipped_degenerate"))
        return TensorDict(logged, batch_size=[])

    def state_dict(self) -> dict[str, Any]:
        state = getattr(self.update, "state_dict", None)
        return {"update": state()} if state is not None else {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        load = getattr(self.update, "load_state_dict", None)
        if load is not None and "update" in state_dict:
            load(state_dict["update"])


def _scalar(value):
    return value.item() if isinstance(value, torch.Tensor) and value.numel() == 1 else value


def register_episode_repository(
    trainer: Trainer,
    repository: EpisodeRepository,
    *,
    mu: int,
    min_episodes: int = 2,
    min_new_episodes: int = 0,
    consumes: Literal["episodes", "batch"] = "episodes",
) -> EpisodeRepositoryHook:
    """Register an :class:`EpisodeRepositoryHook` on ``trainer`` and return it.

    Equivalent to ``EpisodeRepositoryHook(repository, mu=mu).register(trainer)``.
    """
    hook = EpisodeRepositoryHook(
        repository,
        mu=mu,
        min_episodes=min_episodes,
        min_new_episodes=min_new_episodes,
        consumes=consumes,
    )
    hook.register(trainer)
    return hook
