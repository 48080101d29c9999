"""``torchrl-em reproduce``: run every (algorithm, seed) on one env, resumably."""

from __future__ import annotations

import json
import math
from pathlib import Path

from torchrl_em.trainers.run import train
from torchrl_em.training.checkpoint import CheckpointError
from torchrl_em.training.config import PRESETS, TrainConfig, preset, with_section_defaults
from torchrl_em.training.metrics import read_metrics
from torchrl_em.training.run_dir import CHECKPOINT_FILE, check_writable_directory

ALL_ALGOS = ("cbem", "lem", "trpo", "dqn", "reinforce", "ppo")
RESULT_FILE = "result.json"
#: Default reporting seeds: below torchrl_em.tuning.seeds.TUNING_SEED_MIN (1000), so
#: never a seed the tuner ran on (it refuses seeds below 1000).
REPORTING_SEEDS = (0, 1, 2)


def run_config(
    algo: str, env: str, seed: int, *, preset_name: str = "paper", budget: float = 1.0, **overrides
) -> TrainConfig:
    """The config of one run: the named preset, its iterations scaled by ``budget`` (at
    least 1). ``ValueError`` when ``algo`` has no such preset on ``env`` (no silent
    fallback to another preset)."""
    if not (0 < budget and math.isfinite(budget)):
        raise ValueError(f"budget must be a positive finite fraction, got {budget}")
    check_preset_name(env, preset_name)
    check_algos_have_preset([algo], env, preset_name)
    config = preset(algo, env, preset_name, seed=seed, **overrides)
    config.iterations = max(1, math.ceil(config.iterations * budget))
    return config


def check_preset_name(env: str, preset_name: str) -> None:
    """``ValueError`` listing the known presets unless some algorithm has ``preset_name``
    on ``env``."""
    known = sorted({n for _, e, n in PRESETS if e == env})
    if preset_name not in known:
        raise ValueError(f"unknown preset {preset_name!r} for env {env!r}; known: {known}")


def check_algos_have_preset(algos, env: str, preset_name: str) -> None:
    """``ValueError`` naming the ``algos`` that have no preset ``preset_name`` on ``env``
    (and those that have it), so that a report titled with a preset ran that preset."""
    missing = [a for a in algos if (a, env, preset_name) not in PRESETS]
    if missing:
        having = [a for a in ALL_ALGOS if (a, env, preset_name) in PRESETS]
        raise ValueError(
            f"preset {preset_name!r} does not exist on {env!r} for {', '.join(missing)} "
            f"(it does for {', '.join(having) or 'no algorithm'}): give --algos "
            f"{','.join(a for a in algos if a not in missing) or '...'} or another --preset"
        )


def reproduce(
    env: str,
    algos=ALL_ALGOS,
    seeds=REPORTING_SEEDS,
    out_dir: str | Path = "reproduce",
    *,
    preset_name: str = "paper",
    budget: float = 1.0,
    checkpoint_every: int = 10,
    workers: int = 1,
    jobs: int = 1,
    progress: bool = True,
    overrides: dict | None = None,
) -> Path:
    """Run each (algorithm, seed), then write ``ENV.png`` and ``ENV.md`` in ``out_dir``.

    Each run lives in ``out_dir/runs/ALGO-seedS`` (``metrics.csv``, ``curve.png``,
    ``policy.pt``, checkpoints). A finished run has a ``result.json`` and is skipped; an
    interrupted one resumes from its last checkpoint, with the same results as an
    uninterrupted run. ``jobs > 1`` runs that many at once, each in its own process
    (:mod:`torchrl_em.experiments.jobs`; the same results as one at a time). Returns the
    path of the markdown table.
    """
    from torchrl_em.experiments.report import summarize, write_figure, write_table

    algos, seeds = list(algos), list(seeds)
    if not algos:
        raise ValueError(f"give at least one algorithm, from {list(ALL_ALGOS)}")
    unknown = sorted(set(algos) - {a for a, _, _ in PRESETS})
    if unknown:
        raise ValueError(
            f"unknown algorithms {unknown}; choose from {sorted({a for a, _, _ in PRESETS})}"
        )
    if not seeds:
        raise ValueError("give at least one seed")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    check_preset_name(env, preset_name)
    check_algos_have_preset(algos, env, preset_name)  # all named at once
    configs = {
        (algo, seed): run_config(
            algo, env, seed, preset_name=preset_name, budget=budget, **(overrides or {})
        )
        for algo in algos
        for seed in seeds
    }  # built up front: bad settings fail before any run starts
    out = Path(out_dir)
    check_writable_directory(out)
    run_dirs = {key: out / "runs" / f"{key[0]}-seed{key[1]}" for key in configs}
    pending = [key for key in configs if finished_result(run_dirs[key], configs[key]) is None]
    if jobs > 1 and len(pending) > 1:
        from torchrl_em.experiments.jobs import Job, run_jobs

        run_jobs(
            [
                Job(
                    name=run_dirs[key].name,
                    target=run_and_record,
                    args=(configs[key], run_dirs[key], checkpoint_every, workers, False),
                    progress_file=run_dirs[key] / "metrics.csv",
                    iterations=configs[key].iterations,
                )
                for key in pending
            ],
            jobs,
            progress=progress,
        )
    else:
        for key in pending:
            run_and_record(configs[key], run_dirs[key], checkpoint_every, workers, progress)
    runs = {}
    for (algo, seed), config in configs.items():
        run_dir = run_dirs[algo, seed]
        result = finished_result(run_dir, config)
        runs.setdefault(algo, []).append({**result, "rows": read_metrics(run_dir / "metrics.csv")})
    summary = summarize(env, runs)
    write_figure(env, runs, out / f"{env}.png")
    return write_table(env, summary, out / f"{env}.md", budget=budget, preset_name=preset_name)


def finished_result(run_dir: Path, config: TrainConfig) -> dict | None:
    """The ``result.json`` of a run of ``config`` that finished in ``run_dir``, else ``None``."""
    result_path = run_dir / RESULT_FILE
    if not result_path.exists():
        return None
    result = json.loads(result_path.read_text())
    # compared as stored: JSON turns tuples into lists
    stored = with_section_defaults(result["config"])
    return result if stored == json.loads(json.dumps(config.to_dict())) else None


def run_and_record(
    config: TrainConfig, run_dir: Path, checkpoint_every: int, workers: int, progress: bool
) -> None:
    """Train ``config`` in ``run_dir`` and write its ``result.json``. Continues from the
    run's checkpoint; without one, starts again (a run killed before its first checkpoint
    leaves only partial metrics behind)."""
    resume = (run_dir / CHECKPOINT_FILE).is_file()
    try:
        run = train(
            config,
            out_dir=run_dir,
            progress=progress,
            checkpoint_every=checkpoint_every,
            resume=resume,
            overwrite=not resume,
            workers=workers,
        )
    except CheckpointError as error:  # train's advice (--overwrite) is not reproduce's
        raise CheckpointError(
            f"{error.reason}; reproduce continues each run from its checkpoint: rerun with "
            f"the settings it started with, give another --out, or remove {run_dir} to start "
            "that run again"
        ) from None
    result = {"config": config.to_dict(), "solved_at": run.solved_at, "seconds": run.seconds}
    (run_dir / RESULT_FILE).write_text(json.dumps(result, indent=2))
