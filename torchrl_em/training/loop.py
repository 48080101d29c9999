"""The training loop shared by every algorithm (Algorithms 1-2 and the baselines).

Each iteration: collect ``b`` environment steps with the current policy (a TorchRL
``Collector``; ``workers > 1`` gives a ``MultiSyncCollector``), add every episode that
finished to the repository ``D``, and run the algorithm's update, on ``mu`` whole
episodes drawn from ``D`` or on the raw batch (PPO, DQN).
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torchrl.collectors import Collector
from tqdm.auto import tqdm

from torchrl_em.data.episodes import MASK_KEY, REWARD_KEY, EpisodeRepository
from torchrl_em.data.plain import td_from_plain, td_to_plain
from torchrl_em.data.validate import check_memory, run_memory_bytes
from torchrl_em.envs.collection import COLLECTOR_OPTIONS, collection_policy
from torchrl_em.envs.make import env_factory, env_spec, make_env, restore_env, snapshot_env
from torchrl_em.envs.rollout import run_episodes
from torchrl_em.functional.returns import undiscounted_returns
from torchrl_em.training.algorithms import Algorithm, build_algorithm
from torchrl_em.training.checkpoint import (
    CheckpointError,
    check_resume_environments,
    load_checkpoint,
    save_checkpoint,
    unusable_checkpoint,
)
from torchrl_em.training.config import TrainConfig, with_section_defaults
from torchrl_em.training.health import UpdateMonitor
from torchrl_em.training.interrupts import (
    TrainingInterrupted,
    deferred_interrupts,
    signals_blocked_in_children,
)
from torchrl_em.training.loggers import (
    RowLogger,
    quiet_torchrl_info,
    rewind_logger_outputs,
    row_logger,
)
from torchrl_em.training.metrics import MetricsWriter, SolveTracker, plot_curve, update_status
from torchrl_em.training.provenance import append_provenance
from torchrl_em.training.run_dir import (
    CHECKPOINT_FILE,
    check_writable_directory,
    clear_run_files,
    prepare_run_directory,
    run_directory_lock,
)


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


def make_collector(
    config: TrainConfig, policy, workers: int = 1, async_collection: bool = False
):
    """``(env, collector)`` of ``config``'s batches running ``policy``: one in-process
    ``Collector`` over one vector env (``env`` is returned, for exact resume), or with
    ``workers > 1`` / ``async_collection`` a multi-process one (``env`` is ``None``)."""
    common = dict(
        frames_per_batch=config.batch_steps, total_frames=-1, auto_register_policy_transforms=False
    )
    actor = policy
    # Same actions and batches, less per-step overhead (torchrl_em/envs/collection.py).
    policy = collection_policy(policy)
    if async_collection:
        # One collector process that runs ahead: it steps the envs for the next batch
        # while this process updates on the last one (TorchRL's MultiAsyncCollector). It
        # runs a copy of the policy: TorchRL maps the worker's parameters onto the
        # collector policy's (shared) memory, and the worker keeps acting during the
        # update, which must not expose its trial steps (rejected lambda tries, line-search
        # points). :func:`_publish_weights` copies the accepted parameters after each update.
        factory = env_factory(config.env, num_envs=config.num_envs, max_steps=config.max_steps)
        actor_copy = copy.deepcopy(actor)
        policy = collection_policy(actor_copy)
        collector = Collector([factory], policy, num_collectors=1, sync=False, **common)
        collector.set_seed(config.seed)
        collector._torchrl_em_actor_copy = actor_copy
        return None, collector
    if workers == 1:
        env = make_env(
            config.env, num_envs=config.num_envs, max_steps=config.max_steps, seed=config.seed
        )
        return env, Collector(env, policy, **common, **COLLECTOR_OPTIONS)
    # Each worker steps its own vector env; MultiSyncCollector gathers equal shares
    # (train() has checked that workers x num_envs divides batch_steps).
    factory = env_factory(config.env, num_envs=config.num_envs, max_steps=config.max_steps)
    collector = Collector([factory] * workers, policy, num_collectors=workers, sync=True, **common)
    collector.set_seed(config.seed)
    return None, collector


def _publish_weights(collector, actor) -> None:
    """Send the actor's current parameters to the collector's workers: copied into the
    async collector's own actor (shared with its worker), then TorchRL's weight sync."""
    actor_copy = getattr(collector, "_torchrl_em_actor_copy", None)
    if actor_copy is not None:
        with torch.no_grad():
            for target, source in zip(actor_copy.parameters(), actor.parameters(), strict=True):
                target.copy_(source)
    collector.update_policy_weights_()


def shutdown_collector(collector) -> None:
    """``collector.shutdown()``, then its weight-sync schemes' own shutdown.

    TorchRL 0.14.1's ``MultiSyncCollector.shutdown`` leaves its weight-sync schemes
    running; their ``__del__`` then shuts them down at interpreter exit, where the
    ``multiprocessing.Queue.put`` it makes cannot start its feeder thread and the process
    hangs after its last line (seen with ``--workers 2``). Shut down here, ``__del__`` is
    a no-op (the schemes' shutdown is idempotent)."""
    collector.shutdown()
    for scheme in (getattr(collector, "_weight_sync_schemes", None) or {}).values():
        scheme.shutdown()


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
    if checkpoint_every < 0:
        raise ValueError(f"checkpoint_every must be >= 0, got {checkpoint_every}")
    if eval_every < 0:
        raise ValueError(f"eval_every must be >= 0 (0: no greedy evaluation), got {eval_every}")
    if eval_episodes < 1:
        raise ValueError(f"eval_episodes must be >= 1, got {eval_episodes}")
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
    if (checkpoint_every or resume) and out is None:
        raise ValueError("checkpoints need an output directory (out_dir / --out)")
    if overwrite and out is None:
        raise ValueError("overwrite needs an output directory (out_dir / --out)")
    if logger is not None and out is None:
        raise ValueError("logger needs an output directory (out_dir / --out)")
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
    if resume and overwrite:
        raise ValueError("--resume continues a run and --overwrite starts it again: give one")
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

    torch.set_num_threads(1)  # collection-bound: one thread is ~5x faster on small nets
    torch.manual_seed(config.seed)
    spec = env_spec(config.env)
    probe_env = make_env(config.env, num_envs=1, max_steps=config.max_steps)
    try:
        check_memory(_memory_estimate(config, probe_env))
        algorithm = build_algorithm(config, probe_env)  # its actor matches the env's spec
    finally:
        probe_env.close()
    actor = algorithm.policy
    repository = EpisodeRepository(config.repository_capacity, config.max_steps)
    tracker = SolveTracker(spec.solve_threshold)
    monitor = UpdateMonitor()
    result = TrainResult(actor=actor)
    first, env_steps, elapsed = 1, 0, 0.0
    # A finished run (resumed at its last iteration) needs no collector: none is started.
    finished = checkpoint is not None and checkpoint["iteration"] >= config.iterations
    env = collector = writer = bar = None
    stopped_by = None
    with deferred_interrupts(saving=out is not None) as interrupted:
        try:
            if not finished:
                with signals_blocked_in_children(workers > 1 or async_collection):
                    env, collector = make_collector(config, actor, workers, async_collection)
            if checkpoint is not None:
                try:
                    first, env_steps, elapsed = _restore(
                        checkpoint, algorithm, repository, tracker, result, env, collector
                    )
                except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as error:
                    if isinstance(error, CheckpointError):
                        raise
                    raise unusable_checkpoint(
                        f"checkpoint {out / CHECKPOINT_FILE} does not fit this run "
                        f"({type(error).__name__}: {error})"
                    ) from None
                monitor.load((row.get("status") for row in result.rows), result.rows)

            if out is not None:
                if overwrite:
                    clear_run_files(out)
                out.mkdir(parents=True, exist_ok=True)
                (out / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
                append_provenance(out, first, update_threads)
                writer = MetricsWriter(out / "metrics.csv")
                for row in result.rows:
                    writer.write(row)
                if checkpoint is not None:  # logger outputs: the checkpoint's rows, once
                    rewind_logger_outputs(out, result.rows, loggers)

            start = time.perf_counter() - elapsed
            if progress:
                quiet_torchrl_info()  # TorchRL's INFO lines would land inside the bar
            bar = tqdm(
                range(first, config.iterations + 1),
                desc=f"{config.algo} {config.env}",
                disable=not progress,
                initial=first - 1,
                total=config.iterations,
            )
            if collector is not None and async_collection:
                _publish_weights(collector, actor)  # the restored parameters, if resumed
            batches = iter(collector) if collector is not None else None
            for iteration in bar:
                if tracker.solved_at is not None and stop_when_solved:
                    break
                t0 = time.perf_counter()
                batch = next(batches)
                env_steps += batch.numel()
                episodes = repository.extend(batch)
                t1 = time.perf_counter()
                returns = (
                    undiscounted_returns(episodes.get(REWARD_KEY), episodes.get(MASK_KEY))
                    if episodes is not None
                    else torch.empty(0)
                )
                tracker.add(returns.tolist())
                diagnostics = {}
                with torch_threads(update_threads):
                    if algorithm.consumes == "batch":
                        diagnostics = algorithm.update.step(batch).to_dict()
                    elif len(repository) >= 2:
                        sample = repository.sample(config.mu)
                        diagnostics = algorithm.update.step(sample).to_dict()
                if workers > 1 or async_collection:
                    _publish_weights(collector, actor)
                t2 = time.perf_counter()
                diagnostics = {k: _scalar(v) for k, v in diagnostics.items()}
                solved = tracker.check(iteration, env_steps)
                row = {
                    "iteration": iteration,
                    "env_steps": env_steps,
                    "mean_return": returns.mean().item() if returns.numel() else math.nan,
                    "max_return": returns.max().item() if returns.numel() else math.nan,
                    "episodes": returns.numel(),
                    "avg100": tracker.average,
                    "solved": solved,
                    "status": update_status(diagnostics),
                    "seconds": t2 - start,
                    "collect_seconds": t1 - t0,
                    "update_seconds": t2 - t1,
                    **diagnostics,
                }
                if eval_every and (iteration % eval_every == 0 or iteration == config.iterations):
                    t3 = time.perf_counter()
                    row["greedy_mean"] = greedy_return(config, actor, eval_episodes)
                    start += time.perf_counter() - t3  # the clock leaves evaluations out
                result.rows.append(row)
                if writer is not None:
                    writer.write(row)
                if loggers is not None:
                    loggers.log(row)
                if callback is not None:
                    callback(row)
                monitor.add(iteration, row["status"], row)  # a rejected streak, a stall
                if returns.numel():  # iterations where no episode ended keep the last value
                    bar.set_postfix(
                        ret=f"{row['mean_return']:.1f}", avg100=f"{tracker.average:.1f}"
                    )
                # Every checkpoint_every iterations, and at the last one: a finished run
                # then resumes as finished (nothing to redo, no collector started).
                due = checkpoint_every and (
                    iteration % checkpoint_every == 0 or iteration == config.iterations
                )
                if out is not None and (due or interrupted):
                    state = _checkpoint_state(
                        config,
                        iteration,
                        env_steps,
                        t2 - start,
                        algorithm,
                        repository,
                        tracker,
                        result,
                        env,
                        collector,
                    )
                    save_checkpoint(out / CHECKPOINT_FILE, state)
                if interrupted:
                    stopped_by = (interrupted.signal_number, iteration)
                    break
        finally:
            if bar is not None:
                bar.close()
            if collector is not None:
                shutdown_collector(collector)
            if writer is not None:
                writer.close()
    monitor.finish()
    result.status_counts = dict(monitor.counts)
    result.warnings = list(monitor.warnings)
    result.solved_at = tracker.solved_at
    result.seconds = time.perf_counter() - start
    if out is not None:
        torch.save(actor.state_dict(), out / "policy.pt")
        plot_curve(
            result.rows,
            out / "curve.png",
            title=f"{config.algo.upper()} on {spec.gym_id} (T={config.max_steps}, seed {config.seed})",
            threshold=spec.solve_threshold,
        )
    if stopped_by is not None:
        saved = [] if out is None else [str(out / "policy.pt"), str(out / CHECKPOINT_FILE)]
        raise TrainingInterrupted(*stopped_by, saved)
    return result


def greedy_return(config: TrainConfig, actor, episodes: int) -> float:
    """Mean undiscounted return of ``episodes`` greedy episodes of ``actor`` on the
    evaluation seeds of ``torchrl-em evaluate``, the torch RNG left as it was."""
    from torchrl.envs.utils import ExplorationType

    with torch.random.fork_rng():
        stats = run_episodes(config, actor, episodes, ExplorationType.DETERMINISTIC, progress=False)
    return stats.mean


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


def _checkpoint_state(
    config,
    iteration,
    env_steps,
    elapsed,
    algorithm: Algorithm,
    repository,
    tracker,
    result,
    env,
    collector,
) -> dict:
    exact = env is not None
    return {
        "config": config.to_dict(),
        "iteration": iteration,
        "env_steps": env_steps,
        "elapsed": elapsed,
        "policy": algorithm.policy.state_dict(),
        "update": algorithm.update.state_dict(),
        "repository": repository.state_dict(),
        "tracker": {"window": list(tracker.window), "solved_at": tracker.solved_at},
        "rows": result.rows,
        "rng": torch.get_rng_state(),
        "env": snapshot_env(env) if exact else None,
        "carrier": td_to_plain(collector._carrier) if exact else None,
        "exact": exact,  # env and carrier saved: a resume replays the environments
    }


def _restore(state, algorithm: Algorithm, repository, tracker, result, env, collector):
    """Load a checkpoint into freshly built objects; returns (next iteration, steps, seconds)."""
    algorithm.policy.load_state_dict(state["policy"])
    algorithm.update.load_state_dict(state["update"])
    repository.load_state_dict(state["repository"])
    tracker.window.extend(state["tracker"]["window"])
    tracker.solved_at = state["tracker"]["solved_at"]
    result.rows = list(state["rows"])
    result.resumed_from = state["iteration"]
    if env is not None and state["env"] is not None:
        # Replay every env copy to its saved state, then put the collector's current step
        # (observation, flags) back; the observations must match exactly.
        observation = restore_env(env, state["env"])
        carrier = td_from_plain(state["carrier"])
        if not torch.equal(observation.to(carrier["observation"].dtype), carrier["observation"]):
            raise CheckpointError("replaying the saved environments did not reproduce their state")
        collector._carrier.update(carrier)  # TorchRL has no public setter for the next step
    else:
        repository.assembler.reset()  # fresh episodes in the workers: drop unfinished ones
    torch.set_rng_state(state["rng"])
    return state["iteration"] + 1, state["env_steps"], state["elapsed"]


@contextlib.contextmanager
def torch_threads(count: int):
    """Run the block on ``count`` torch threads, then go back to the current number."""
    before = torch.get_num_threads()
    if count == before:
        yield
        return
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _scalar(value):
    if isinstance(value, torch.Tensor):
        value = value.item()
    return value
