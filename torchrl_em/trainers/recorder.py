"""A run's record, as hooks of the trainer: what ``torchrl-em train`` writes, for any
:class:`~torchrl_em.trainers.EpisodeTrainer` built in Python too.

:class:`RunRecorder` turns each trainer iteration (one collected batch and its update)
into one metrics row, with the columns of
:data:`~torchrl_em.training.metrics.COLUMNS` (the same names in ``metrics.csv`` and in
every logger): ``iteration``, ``env_steps``, ``mean_return`` / ``max_return`` /
``episodes`` of the episodes the batch completed, ``avg100`` (the solve criterion: the
mean of the last 100 training episodes), ``solved``, ``status``, the timings, the update's
diagnostics and, every ``eval_every`` iterations, ``greedy_mean``. It also warns on
unhealthy updates (:class:`~torchrl_em.training.health.UpdateMonitor`), stops the trainer
once solved or interrupted, and writes and restores checkpoints (with ``trainer.env``,
the in-process vector env, an exact resume: the environments are replayed to their saved
state)::

    from torchrl_em.config.presets import preset
    from torchrl_em.trainers import RunRecorder, make_trainer

    config = preset("lem", "cartpole")
    trainer = make_trainer(config, progress_bar=False)
    recorder = RunRecorder(config, out_dir="runs/lem-cartpole", stop_when_solved=True)
    recorder.register(trainer)
    trainer.train()
    recorder.close()
    print(recorder.tracker.solved_at)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torchrl.trainers import TrainerHookBase

from torchrl_em.config.schema import TrainConfig
from torchrl_em.data.plain import td_from_plain, td_to_plain
from torchrl_em.envs.make import (
    env_spec,
    find_normalizer,
    load_normalization_state,
    normalization_state,
    restore_env,
    snapshot_env,
)
from torchrl_em.envs.rollout import run_episodes
from torchrl_em.models import lift_uniform_mixture, uniform_mixture_epsilon
from torchrl_em.training.checkpoint import CheckpointError, save_checkpoint
from torchrl_em.training.health import StallDetector, UpdateMonitor
from torchrl_em.training.interrupts import InterruptFlag
from torchrl_em.training.loggers import RowLogger
from torchrl_em.training.metrics import MetricsWriter, SolveTracker, update_status
from torchrl_em.training.run_dir import CHECKPOINT_FILE

__all__ = ["RunRecorder", "check_record_options", "greedy_return"]


def greedy_return(config: TrainConfig, actor, episodes: int, normalization=None) -> float:
    """Mean undiscounted return of ``episodes`` greedy episodes of ``actor`` on the
    evaluation seeds of ``torchrl-em evaluate`` (observations standardised by the frozen
    ``normalization`` statistics, if the run normalises), the torch RNG left as it was."""
    from torchrl.envs.utils import ExplorationType

    with torch.random.fork_rng():
        stats = run_episodes(
            config,
            actor,
            episodes,
            ExplorationType.DETERMINISTIC,
            progress=False,
            normalization=normalization,
        )
    return stats.mean


def check_record_options(
    checkpoint_every: int, eval_every: int, eval_episodes: int, out_dir=None
) -> None:
    """``ValueError`` for :class:`RunRecorder` options out of range (``train`` checks them
    before it touches the run directory)."""
    if checkpoint_every < 0:
        raise ValueError(f"checkpoint_every must be >= 0, got {checkpoint_every}")
    if eval_every < 0:
        raise ValueError(f"eval_every must be >= 0 (0: no greedy evaluation), got {eval_every}")
    if eval_episodes < 1:
        raise ValueError(f"eval_episodes must be >= 1, got {eval_episodes}")
    if checkpoint_every and out_dir is None:
        raise ValueError("checkpoints need an output directory (out_dir / --out)")


class RunRecorder(TrainerHookBase):
    """One metrics row per iteration, solve tracking, greedy evaluation, update-health
    warnings, checkpoints and interrupts, registered on an
    :class:`~torchrl_em.trainers.EpisodeTrainer`. With ``config.action_epsilon_until`` it
    also lifts the policy's :class:`~torchrl_em.models.UniformMixture` for good once the
    100-episode mean reaches that value (before that iteration's update).

    Args:
        config: the run's settings (the task's solve threshold, ``iterations``; saved in
            checkpoints, which a resume checks against).

    Keyword Args:
        out_dir: where ``metrics.csv`` and ``checkpoint.pt`` go (``None``: rows in memory
            only, :attr:`rows`).
        stop_when_solved (bool): stop the trainer after the iteration at which the
            100-episode mean first reaches the task's threshold.
        checkpoint_every (int): iterations between checkpoints, plus one at
            ``config.iterations`` (0: none; needs ``out_dir``).
        eval_every (int): every that many iterations and at ``config.iterations``, run
            ``eval_episodes`` greedy episodes (the mode of the action distribution) on the
            evaluation seeds and record their mean as ``greedy_mean`` (0: never). The run
            is otherwise unchanged: the torch RNG is restored, and ``seconds`` leave the
            evaluation out.
        eval_episodes (int): episodes per greedy evaluation.
        logger (RowLogger, optional): also log every row through a TorchRL logger.
        callback: called with each row once it is written; an exception it raises stops
            the run (the tuner's pruning).
        interrupted (InterruptFlag, optional): set by SIGINT/SIGTERM
            (:func:`~torchrl_em.training.interrupts.deferred_interrupts`): the iteration
            under way is finished, a checkpoint written (with ``out_dir``) and the trainer
            stopped; :attr:`stopped_by` then says by which signal, at which iteration.

    Attributes:
        rows (list[dict]): the metrics rows, restored ones included.
        tracker (SolveTracker): the 100-episode mean and the solve point.
        monitor (UpdateMonitor): status counts and warnings.
    """

    def __init__(
        self,
        config: TrainConfig,
        *,
        out_dir: str | Path | None = None,
        stop_when_solved: bool = False,
        checkpoint_every: int = 0,
        eval_every: int = 0,
        eval_episodes: int = 10,
        logger: RowLogger | None = None,
        callback: Callable[[dict], None] | None = None,
        interrupted: InterruptFlag | None = None,
    ) -> None:
        check_record_options(checkpoint_every, eval_every, eval_episodes, out_dir)
        self.config = config
        self.out = Path(out_dir) if out_dir is not None else None
        self.stop_when_solved = stop_when_solved
        self.checkpoint_every = checkpoint_every
        self.eval_every = eval_every
        self.eval_episodes = eval_episodes
        self.logger = logger
        self.callback = callback
        self.interrupted = interrupted
        self.tracker = SolveTracker(env_spec(config.env).solve_threshold)
        self.monitor = self._new_monitor()
        self.rows: list[dict] = []
        self.iteration = 0  # the last finished iteration
        self.env_steps = 0
        self.elapsed = 0.0  # seconds of the iterations before this process's first
        self.stopped_by: tuple[int, int] | None = None
        self._trainer = None
        self._writer: MetricsWriter | None = None
        self._start: float | None = None
        self._mark = 0.0
        self._collected = 0.0
        self._returns = torch.empty(0)
        self._saved_normalization: dict | None = None

    def _new_monitor(self) -> UpdateMonitor:
        return UpdateMonitor(stall=StallDetector(self.config.stall_patience))

    # -- wiring ---------------------------------------------------------------------
    def register(self, trainer, name: str = "run_recorder") -> None:
        """Install the recorder on ``trainer``: ``setup`` opens ``metrics.csv``,
        ``batch_process`` (after the repository's) times the collection and counts the
        steps, ``post_steps`` (after the weights are sent) writes the row."""
        self._trainer = trainer
        trainer.stepper.monitor = None  # this recorder's monitor counts every iteration
        trainer.register_op("setup", self.start)
        trainer.register_op("batch_process", self._batch_collected)
        trainer.register_op("post_steps", self._iteration_done)
        trainer.register_module(name, self)

    def start(self) -> None:
        """Open ``metrics.csv`` (rewritten with the restored rows) and start the clock."""
        if self.out is not None and self._writer is None:
            self.out.mkdir(parents=True, exist_ok=True)
            self._writer = MetricsWriter(self.out / "metrics.csv")
            for row in self.rows:
                self._writer.write(row)
        now = time.perf_counter()
        self._start = now - self.elapsed
        self._mark = now

    def close(self) -> None:
        """Close ``metrics.csv`` and give the run's closing warning (no update accepted)."""
        self.close_metrics()
        self.monitor.finish()

    def close_metrics(self) -> None:
        """Close ``metrics.csv`` (rows written so far stay)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    @property
    def seconds(self) -> float:
        """Seconds of training so far (evaluations left out), restored ones included."""
        if self._start is None:
            return self.elapsed
        return time.perf_counter() - self._start

    # -- the iteration ----------------------------------------------------------------
    def _batch_collected(self, batch):
        """``batch_process``: count the batch's steps and the episodes it completed."""
        self._collected = time.perf_counter()
        self.iteration += 1
        self.env_steps += batch.numel()
        self._returns = self._trainer.repository_hook.latest_returns()
        self.tracker.add(self._returns.tolist())
        until = self.config.action_epsilon_until
        if until is not None and self.tracker.average >= until:
            lift_uniform_mixture(self._trainer.policy)  # for good: eps 0 from now on
        self._trainer.stepper.last_diagnostics = {}  # no update, no diagnostics
        return batch

    def _iteration_done(self) -> None:
        """``post_steps``: the row of this iteration; evaluation, checkpoint, stop."""
        done = time.perf_counter()
        trainer, iteration, returns = self._trainer, self.iteration, self._returns
        diagnostics = dict(trainer.stepper.last_diagnostics)
        solved = self.tracker.check(iteration, self.env_steps)
        row = {
            "iteration": iteration,
            "env_steps": self.env_steps,
            "mean_return": returns.mean().item() if returns.numel() else math.nan,
            "max_return": returns.max().item() if returns.numel() else math.nan,
            "episodes": returns.numel(),
            "avg100": self.tracker.average,
            "solved": solved,
            "status": update_status(diagnostics),
            "seconds": done - self._start,
            "collect_seconds": self._collected - self._mark,
            "update_seconds": done - self._collected,
            **diagnostics,
        }
        if self.config.action_epsilon:  # the mixture's eps during this iteration's update
            row["action_epsilon"] = uniform_mixture_epsilon(trainer.policy)
        last = self.config.iterations
        if self.eval_every and (iteration % self.eval_every == 0 or iteration == last):
            t0 = time.perf_counter()
            row["greedy_mean"] = greedy_return(
                self.config, trainer.policy, self.eval_episodes, self.normalization()
            )
            self._start += time.perf_counter() - t0  # the clock leaves evaluations out
        self.rows.append(row)
        if self._writer is not None:
            self._writer.write(row)
        if self.logger is not None:
            self.logger.log(row)
        if self.callback is not None:
            self.callback(row)
        self.monitor.add(iteration, row["status"], row)  # a rejected streak, a stall
        if returns.numel() and trainer.progress_bar:
            trainer._log(avg100=self.tracker.average, log_pbar=True)
        # Every checkpoint_every iterations, and at the last one: a finished run then
        # resumes as finished (nothing to redo, no collection).
        due = self.checkpoint_every and (
            iteration % self.checkpoint_every == 0 or iteration == last
        )
        if self.out is not None and (due or self.interrupted):
            self.save_checkpoint()  # elapsed: the clock now, evaluations left out
        if self.interrupted:
            self.stopped_by = (self.interrupted.signal_number, iteration)
            trainer.request_stop(f"interrupted by signal {self.interrupted.signal_number}")
        elif self.stop_when_solved and self.tracker.solved_at is not None:
            trainer.request_stop("solved")
        elif iteration >= last:
            trainer.request_stop("config.iterations reached")
        self._mark = time.perf_counter()

    def normalization(self) -> dict | None:
        """The run's observation-normalisation statistics now (``None``: it has none)."""
        source = getattr(self._trainer, "statistics_source", None)
        if source is None:  # a finished run restored without collection: the checkpoint's
            return self._saved_normalization
        return normalization_state(source)

    # -- checkpoints ------------------------------------------------------------------
    def checkpoint_state(self, elapsed: float | None = None) -> dict[str, Any]:
        """Everything a resume needs: settings, counters, policy, update, repository,
        solve window, rows, torch RNG and, with ``trainer.env``, the environments."""
        trainer = self._trainer
        env = getattr(trainer, "env", None)
        exact = env is not None
        return {
            **self.state_dict(),  # iteration, env_steps, rows, tracker
            "config": self.config.to_dict(),
            "elapsed": self.seconds if elapsed is None else elapsed,
            "policy": trainer.policy.state_dict(),
            "update": trainer.update.state_dict(),
            "repository": trainer.repository_hook.repository.state_dict(),
            "new_episodes": trainer.repository_hook.new_episodes,  # min_new_episodes' count
            "rng": torch.get_rng_state(),
            "env": snapshot_env(env) if exact else None,
            "carrier": td_to_plain(trainer.collector._carrier) if exact else None,
            "exact": exact,  # env and carrier saved: a resume replays the environments
            "normalization": self.normalization(),
        }

    def save_checkpoint(self, elapsed: float | None = None) -> None:
        """Write :meth:`checkpoint_state` to ``out_dir/checkpoint.pt``."""
        save_checkpoint(self.out / CHECKPOINT_FILE, self.checkpoint_state(elapsed))

    def restore(self, state: dict[str, Any]) -> None:
        """Load a checkpoint into the registered trainer (built fresh from the same
        settings); with ``trainer.env`` and a checkpoint that saved its environments, the
        environments are replayed to their saved state, so the run continues exactly."""
        trainer = self._trainer
        trainer.policy.load_state_dict(state["policy"])
        trainer.update.load_state_dict(state["update"])
        repository = trainer.repository_hook.repository
        repository.load_state_dict(state["repository"])
        trainer.repository_hook.new_episodes = int(state.get("new_episodes", 0))
        self.load_state_dict(state)  # counters, rows, solve window, status counts
        env = getattr(trainer, "env", None)
        if env is not None and state["env"] is not None:
            # Replay every env copy to its saved state, then put the collector's current
            # step (observation, flags) back; the observations must match exactly (a
            # normalising env's carrier holds standardised ones: restore_env checks the
            # raw ones itself).
            observation = restore_env(env, state["env"])
            carrier = td_from_plain(state["carrier"])
            if find_normalizer(env) is None and not torch.equal(
                observation.to(carrier["observation"].dtype), carrier["observation"]
            ):
                raise CheckpointError(
                    "replaying the saved environments did not reproduce their state"
                )
            trainer.collector._carrier.update(carrier)  # TorchRL has no public setter
        else:
            repository.assembler.reset()  # fresh episodes in the workers: drop unfinished ones
        if state.get("normalization") is not None:  # after the replay, which counted anew
            source = getattr(trainer, "statistics_source", None)
            if source is not None:
                load_normalization_state(source, state["normalization"], frozen=False)
            elif trainer.collector is None:  # finished: nothing collects, the file is kept
                self._saved_normalization = state["normalization"]
            else:
                raise CheckpointError(
                    "the checkpoint holds normalisation statistics but the run does not normalise"
                )
        torch.set_rng_state(state["rng"])
        self.elapsed = state["elapsed"]
        trainer.collected_frames = self.env_steps

    # -- TorchRL's checkpoint protocol (torchrl.trainers.Trainer.save_trainer) ----------
    def state_dict(self) -> dict[str, Any]:
        """The record: counters, rows and the solve window (:meth:`checkpoint_state` adds
        what an exact resume needs beyond it)."""
        return {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "rows": self.rows,
            "tracker": {"window": list(self.tracker.window), "solved_at": self.tracker.solved_at},
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.iteration = state_dict["iteration"]
        self.env_steps = state_dict["env_steps"]
        self.rows = list(state_dict["rows"])
        self.tracker.window.clear()
        self.tracker.window.extend(state_dict["tracker"]["window"])
        self.tracker.solved_at = state_dict["tracker"]["solved_at"]
        self.monitor = self._new_monitor()  # the restored rows' counts, once
        self.monitor.load((row.get("status") for row in self.rows), self.rows)
