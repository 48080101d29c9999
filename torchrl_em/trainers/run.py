"""``torchrl-em train``: a run directory around the trainer of a configuration.

:func:`train` builds the trainer of :func:`~torchrl_em.trainers.make_trainer` (LEM, CBEM,
TRPO or a baseline, all one engine: ``torchrl.trainers.Trainer``), registers a
:class:`~torchrl_em.trainers.RunRecorder` on it (metrics rows, solve tracking, greedy
evaluation, checkpoints, interrupts) and runs it, in a locked run directory that also gets
``config.json``, ``provenance.json``, ``policy.pt`` and ``curve.png``. Each iteration:
collect ``b`` environment steps with the current policy (a TorchRL ``Collector``;
``workers > 1`` gives a ``MultiSyncCollector``), add every episode that finished to the
repository ``D``, and run the algorithm's update, on ``mu`` whole episodes drawn from
``D`` or on the raw batch (PPO, DQN, REINFORCE).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from torchrl_em.config.presets import with_section_defaults
from torchrl_em.config.schema import TrainConfig
from torchrl_em.data.validate import check_memory, run_memory_bytes
from torchrl_em.envs.make import NORMALIZATION_FILE, env_spec, make_env
from torchrl_em.trainers.build import make_trainer
from torchrl_em.trainers.collection import publish_weights, shutdown_collector
from torchrl_em.trainers.recorder import RunRecorder, check_record_options
from torchrl_em.training.checkpoint import (
    CheckpointError,
    check_resume_environments,
    load_checkpoint,
    unusable_checkpoint,
)
from torchrl_em.training.interrupts import TrainingInterrupted, deferred_interrupts
from torchrl_em.training.loggers import RowLogger, rewind_logger_outputs, row_logger
from torchrl_em.training.metrics import plot_curve
from torchrl_em.training.provenance import append_provenance
from torchrl_em.training.run_dir import (
    CHECKPOINT_FILE,
    check_writable_directory,
    clear_run_files,
    prepare_run_directory,
    run_directory_lock,
)

__all__ = ["TrainResult", "train"]


@dataclass
class TrainResult:
    """What :func:`train` returns: one metrics row per iteration and the solve point."""

    rows: list[dict] = field(default_factory=list)
    solved_at: dict | None = None
    seconds: float = 0.0
    actor: torch.nn.Module | None = None
    resumed_from: int | None = None
    #: ``status`` column counts, e.g. ``{"accepted": 18, "rejected": 2}``
    status_counts: dict[str, int] = field(default_factory=dict)
    #: what :class:`~torchrl_em.training.health.UpdateMonitor` warned about
    warnings: list[str] = field(default_factory=list)

    @property
    def env_steps(self) -> int:
        return int(self.rows[-1]["env_steps"]) if self.rows else 0


def train(
    config: TrainConfig,
    *,
    out_dir: str | Path | None = None,
    progress: bool = True,
    stop_when_solved: bool = False,
    workers: int = 1,
    async_collection: bool = False,
    checkpoint_every: int = 0,
    resume: bool = False,
    overwrite: bool = False,
    callback: Callable[[dict], None] | None = None,
    eval_every: int = 0,
    eval_episodes: int = 10,
    update_threads: int = 1,
    logger: str | RowLogger | None = None,
) -> TrainResult:
    """Train ``config.algo`` on ``config.env``; write metrics, curve and weights to ``out_dir``.

    Files in ``out_dir``: ``metrics.csv`` (one row per iteration, columns
    :data:`~torchrl_em.training.metrics.COLUMNS`), ``curve.png`` (mean and max return per
    iteration), ``policy.pt`` (the actor's ``state_dict``), ``config.json``,
    ``provenance.json`` (versions, CPU and threads of each start and resume:
    :mod:`~torchrl_em.training.provenance`), and with ``checkpoint_every > 0`` a ``checkpoint.pt`` every that many iterations and at the end.

    Args:
        workers: collector processes (each with ``config.num_envs`` env copies); policy
            weights are pushed to them after every update.
        async_collection: collect in one background process that overlaps the update
            (TorchRL's ``MultiAsyncCollector``, on its own copy of the policy): each batch
            is collected while the previous one is learned from, so it comes from the
            policy of (about) one update earlier (the episode repository already mixes
            older policies' episodes).
            Needs ``workers == 1``; resume is then not exact (as with several workers).
            Refused for TRPO and REINFORCE (on-policy updates that take the current policy
            as the behaviour policy); PPO's ratio uses the log-probs recorded at collection.
        checkpoint_every: iterations between checkpoints, plus one at the last iteration
            (0: none). Needs ``out_dir``.
        resume: continue from ``out_dir/checkpoint.pt`` (``ValueError`` if there is
            none). With ``workers == 1`` the resumed run is identical to an uninterrupted
            one (the environments are replayed to their saved state); with several
            workers the environments restart from fresh episodes, so it is not: what is
            restored exactly is the policy, the update's state, the repository's finished
            episodes, the metrics rows and the RNG; the iterations after differ.
        overwrite: start again in an ``out_dir`` that holds an earlier run, removing its
            files (checkpoint included). Without ``resume`` or ``overwrite`` a non-empty
            ``out_dir`` is refused (:mod:`torchrl_em.training.run_dir`).
        callback: called with each iteration's metrics row after it is written (e.g.
            the tuner's pruning check); an exception it raises stops the run.
        eval_every: every that many iterations, and at ``config.iterations`` (a run
            that ``stop_when_solved`` ends earlier has no evaluation at its stop), run
            ``eval_episodes`` episodes of the greedy policy (the mode of the action
            distribution) on the evaluation seeds of ``torchrl-em evaluate`` and log their
            mean return as ``greedy_mean`` (0: never). The solve criterion stays the
            training episodes' 100-episode mean; the greedy one is what a deployed policy
            gets (on LunarLander a landed lander that samples its actions rarely comes to
            rest). The run is otherwise unchanged: the torch RNG is restored after each
            evaluation, and ``seconds`` leave evaluation time out.
        eval_episodes: episodes per greedy evaluation (>= 1).
        update_threads: torch threads for the update (>= 1; collection always runs on
            one, which is fastest for its small batches). 2 on a 2-core machine with
            nothing else running makes LEM's LunarLander update ~1.5x faster. Results
            then differ from a 1-thread run's in float rounding (matrix products split
            differently), not in distribution; exact resume needs the same value.
        logger: also log every row through a ``torchrl.record.loggers`` backend
            (``"csv"``, ``"tensorboard"``, ``"wandb"``, ``"mlflow"``) under
            ``out_dir/LOGGER`` (:func:`~torchrl_em.training.loggers.row_logger`), or
            through a given :class:`~torchrl_em.training.loggers.RowLogger`. Its
            outputs are run files: ``overwrite`` removes them, and ``resume`` rewrites
            them from the checkpoint's rows, so they hold each iteration once.

    The output directory is locked for the whole run
    (:func:`~torchrl_em.training.run_dir.run_directory_lock`): a second process on the
    same ``out_dir`` is refused with ``RunDirectoryLocked`` (a ``ValueError``).

    Raises:
        ValueError: bad settings or ``out_dir``, or a run that would not fit in memory,
            before anything is written. ``CheckpointError``: an unusable checkpoint.
        TrainingInterrupted: SIGINT/SIGTERM; the iteration under way is finished and,
            with ``out_dir``, ``policy.pt`` and ``checkpoint.pt`` are written first.
    """
    config.validate()
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if not (isinstance(update_threads, int) and update_threads >= 1):
        raise ValueError(f"update_threads must be an integer >= 1, got {update_threads!r}")
    if async_collection and config.algo in ("trpo", "reinforce"):
        raise ValueError(
            f"async_collection would feed {config.algo} batches of the previous policy while "
            "its update takes the current one as the behaviour policy (on-policy): use it "
            "with lem, cbem, ppo or dqn"
        )
    if async_collection and workers != 1:
        raise ValueError(
            "async_collection runs one background collector: use it with workers=1 "
            f"(got workers={workers})"
        )
    if workers > 1 and config.batch_steps % (workers * config.num_envs):
        raise ValueError(
            f"batch_steps ({config.batch_steps}) must be divisible by workers x num_envs "
            f"({workers} x {config.num_envs})"
        )
    out = Path(out_dir) if out_dir is not None else None
    check_record_options(checkpoint_every, eval_every, eval_episodes, out)
    if resume and out is None:
        raise ValueError("checkpoints need an output directory (out_dir / --out)")
    if overwrite and out is None:
        raise ValueError("overwrite needs an output directory (out_dir / --out)")
    if logger is not None and out is None:
        raise ValueError("logger needs an output directory (out_dir / --out)")
    if resume and overwrite:
        raise ValueError("--resume continues a run and --overwrite starts it again: give one")
    loggers = row_logger(logger, out) if isinstance(logger, str) else logger  # package checked
    options = dict(
        progress=progress,
        stop_when_solved=stop_when_solved,
        workers=workers,
        async_collection=async_collection,
        checkpoint_every=checkpoint_every,
        resume=resume,
        overwrite=overwrite,
        callback=callback,
        eval_every=eval_every,
        eval_episodes=eval_episodes,
        update_threads=update_threads,
        loggers=loggers,
    )
    if out is None:
        return _train(config, None, **options)
    check_writable_directory(out)  # before the lock creates anything
    with run_directory_lock(out):  # one process per run directory
        return _train(config, out, **options)


def _train(
    config: TrainConfig,
    out: Path | None,
    *,
    progress: bool,
    stop_when_solved: bool,
    workers: int,
    async_collection: bool,
    checkpoint_every: int,
    resume: bool,
    overwrite: bool,
    callback,
    eval_every: int,
    eval_episodes: int,
    update_threads: int,
    loggers,
) -> TrainResult:
    """:func:`train` once its arguments are checked (and ``out`` locked)."""
    checkpoint = None
    if out is not None:  # everything is checked before anything is written
        checkpoint_path = prepare_run_directory(out, resume=resume, overwrite=overwrite)
        if checkpoint_path is not None:
            checkpoint = load_checkpoint(checkpoint_path)
            if with_section_defaults(checkpoint["config"]) != config.to_dict():
                raise unusable_checkpoint(
                    f"{checkpoint_path} was written by a different configuration",
                    "use another --out, the same settings, or --overwrite",
                )
            check_resume_environments(
                checkpoint, checkpoint_path, exact=workers == 1 and not async_collection
            )
    probe_env = make_env(config.env, num_envs=1, max_steps=config.max_steps)
    try:
        check_memory(_memory_estimate(config, probe_env))
    finally:
        probe_env.close()

    finished = checkpoint is not None and (
        checkpoint["iteration"] >= config.iterations
        or (stop_when_solved and checkpoint["tracker"]["solved_at"] is not None)
    )
    trainer = recorder = None
    with deferred_interrupts(saving=out is not None) as interrupted:
        try:
            trainer = make_trainer(
                config,
                workers=workers,
                async_collection=async_collection,
                update_threads=update_threads,
                collect=not finished,  # a finished run (resumed at its end) collects nothing
                progress_bar=progress,
            )
            recorder = RunRecorder(
                config,
                out_dir=out,
                stop_when_solved=stop_when_solved,
                checkpoint_every=checkpoint_every,
                eval_every=eval_every,
                eval_episodes=eval_episodes,
                logger=loggers,
                callback=callback,
                interrupted=interrupted,
            )
            recorder.register(trainer)
            if checkpoint is not None:
                try:
                    recorder.restore(checkpoint)
                except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as error:
                    if isinstance(error, CheckpointError):
                        raise
                    raise unusable_checkpoint(
                        f"checkpoint {out / CHECKPOINT_FILE} does not fit this run "
                        f"({type(error).__name__}: {error})"
                    ) from None
            if out is not None:
                if overwrite:
                    clear_run_files(out)
                out.mkdir(parents=True, exist_ok=True)
                (out / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
                append_provenance(out, recorder.iteration + 1, update_threads)
                if checkpoint is not None:  # logger outputs: the checkpoint's rows, once
                    rewind_logger_outputs(out, recorder.rows, loggers)
            if not finished:
                if async_collection:
                    publish_weights(trainer.collector, trainer.policy)  # restored weights
                trainer.train()
            else:
                recorder.start()
        finally:
            if trainer is not None and trainer.collector is not None:
                shutdown_collector(trainer.collector)
            if recorder is not None:
                recorder.close_metrics()
    recorder.monitor.finish()
    result = TrainResult(
        rows=recorder.rows,
        solved_at=recorder.tracker.solved_at,
        seconds=recorder.seconds,
        actor=trainer.policy,
        resumed_from=checkpoint["iteration"] if checkpoint is not None else None,
        status_counts=dict(recorder.monitor.counts),
        warnings=list(recorder.monitor.warnings),
    )
    if out is not None:
        torch.save(trainer.policy.state_dict(), out / "policy.pt")
        statistics = recorder.normalization()
        if statistics is not None:  # what evaluate standardises observations with
            torch.save(statistics, out / NORMALIZATION_FILE)
        spec = env_spec(config.env)
        plot_curve(
            result.rows,
            out / "curve.png",
            title=f"{config.algo.upper()} on {spec.gym_id} (T={config.max_steps}, seed {config.seed})",
            threshold=spec.solve_threshold,
        )
    if recorder.stopped_by is not None:
        saved = [] if out is None else [str(out / "policy.pt"), str(out / CHECKPOINT_FILE)]
        raise TrainingInterrupted(*recorder.stopped_by, saved)
    return result


def _memory_estimate(config: TrainConfig, env) -> dict[str, int]:
    """:func:`~torchrl_em.data.validate.run_memory_bytes` of ``config`` on ``env``'s specs
    (one stored step: the env's own entries plus logits, log-prob and collector keys)."""
    fake = env.fake_tensordict()
    n_actions = getattr(getattr(env.action_spec, "space", None), "n", None) or 1
    step_bytes = sum(v.numel() * v.element_size() for v in fake.values(True, True))
    step_bytes += 4 * n_actions + 4 + 16
    obs_dim = env.observation_spec["observation"].shape[-1]
    widths = [obs_dim, *config.hidden, n_actions]
    weights = sum((a + 1) * b for a, b in zip(widths[:-1], widths[1:], strict=True))
    return {
        **run_memory_bytes(
            step_bytes=step_bytes,
            max_steps=config.max_steps,
            capacity=config.repository_capacity,
            batch_steps=config.batch_steps,
            iterations=config.iterations,
            num_envs=config.num_envs,
            replay_steps=config.dqn.buffer_size if config.algo == "dqn" else 0,
        ),
        # weights, gradients, optimizer moments, copies: ~8 float32 per weight per net
        "networks": 3 * 8 * 4 * weights,
    }
