"""The training loop shared by every trajectory-based algorithm (Algorithms 1-2).

Each iteration: collect ``b`` environment steps with the current policy (a TorchRL
``Collector``), add every episode that finished to the repository ``D``, draw ``mu``
whole episodes from it and run the algorithm's update on them.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torchrl.collectors import Collector
from tqdm.auto import tqdm

from torchrl_em.data.episodes import MASK_KEY, REWARD_KEY, EpisodeRepository
from torchrl_em.envs.make import env_spec, make_env
from torchrl_em.functional.returns import undiscounted_returns
from torchrl_em.training.algorithms import build_algorithm
from torchrl_em.training.config import TrainConfig
from torchrl_em.training.metrics import MetricsWriter, SolveTracker, plot_curve


@dataclass
class TrainResult:
    """What :func:`train` returns: one metrics row per iteration and the solve point."""

    rows: list[dict] = field(default_factory=list)
    solved_at: dict | None = None
    seconds: float = 0.0
    actor: torch.nn.Module | None = None

    @property
    def env_steps(self) -> int:
        return int(self.rows[-1]["env_steps"]) if self.rows else 0


def train(
    config: TrainConfig,
    *,
    out_dir: str | Path | None = None,
    progress: bool = True,
    stop_when_solved: bool = False,
) -> TrainResult:
    """Train ``config.algo`` on ``config.env``; write metrics, curve and weights to ``out_dir``.

    Files in ``out_dir``: ``metrics.csv`` (one row per iteration, columns
    :data:`~torchrl_em.training.metrics.COLUMNS`), ``curve.png`` (mean and max return per
    iteration), ``policy.pt`` (the actor's ``state_dict``) and ``config.json``.
    """
    config.validate()
    torch.set_num_threads(1)  # collection-bound: one thread is ~5x faster on small nets
    torch.manual_seed(config.seed)
    spec = env_spec(config.env)

    env = make_env(
        config.env, num_envs=config.num_envs, max_steps=config.max_steps, seed=config.seed
    )
    algorithm = build_algorithm(config, env)
    actor = algorithm.policy
    collector = Collector(
        env,
        actor,
        frames_per_batch=config.batch_steps,
        total_frames=-1,
        auto_register_policy_transforms=False,
    )
    repository = EpisodeRepository(config.repository_capacity, config.max_steps)
    tracker = SolveTracker(spec.solve_threshold)

    out = Path(out_dir) if out_dir is not None else None
    writer = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(config.to_dict(), indent=2))
        writer = MetricsWriter(out / "metrics.csv")

    result = TrainResult(actor=actor)
    start = time.perf_counter()
    env_steps = 0
    bar = tqdm(
        range(1, config.iterations + 1), desc=f"{config.algo} {config.env}", disable=not progress
    )
    batches = iter(collector)
    try:
        for iteration in bar:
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
            if algorithm.consumes == "batch":
                diagnostics = algorithm.update.step(batch).to_dict()
            elif len(repository) >= 2:
                diagnostics = algorithm.update.step(repository.sample(config.mu)).to_dict()
            t2 = time.perf_counter()
            solved = tracker.check(iteration, env_steps)
            row = {
                "iteration": iteration,
                "env_steps": env_steps,
                "mean_return": returns.mean().item() if returns.numel() else math.nan,
                "max_return": returns.max().item() if returns.numel() else math.nan,
                "episodes": returns.numel(),
                "avg100": tracker.average,
                "solved": solved,
                "seconds": t2 - start,
                "collect_seconds": t1 - t0,
                "update_seconds": t2 - t1,
                **{k: _scalar(v) for k, v in diagnostics.items()},
            }
            result.rows.append(row)
            if writer is not None:
                writer.write(row)
            bar.set_postfix(ret=f"{row['mean_return']:.1f}", avg100=f"{tracker.average:.1f}")
            if solved and stop_when_solved:
                break
    finally:
        bar.close()
        collector.shutdown()
        if writer is not None:
            writer.close()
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
    return result


def _scalar(value):
    if isinstance(value, torch.Tensor):
        value = value.item()
    return value
