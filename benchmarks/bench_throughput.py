"""Whole-loop throughput: env steps/s of each algorithm's training loop (collection + update)
divided by the raw frames/s of the same vector env (same env, same number of copies)
stepping random actions without torch, measured side by side in one run; and collection
with 1 vs 2 worker processes.

    python benchmarks/bench_throughput.py                      # every preset below
    python benchmarks/bench_throughput.py --runs lem:lunarlander:paper,cbem:lunarlander:paper
    # collection overlapping the update (train(async_collection=True)): wall clock only,
    # since the collection then runs in another process
    python benchmarks/bench_throughput.py --clock wall \
        --runs lem:lunarlander:paper,lem:lunarlander:paper:async
    # overrides of a preset: TrainConfig fields, or an algorithm's field with a dot
    python benchmarks/bench_throughput.py --runs cbem:lunarlander:paper:cbem.hessian_subsample=5
    # the update on 2 torch threads (train(update_threads=2); collection stays on one)
    python benchmarks/bench_throughput.py --clock wall --runs lem:lunarlander:paper:update_threads=2
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import types
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
import common as common_module  # noqa: E402
from common import parse_overrides, raw_vector_env_fps  # noqa: E402

import torchrl_em.trainers.recorder as recorder_module  # noqa: E402
from torchrl_em import preset, train  # noqa: E402

DEFAULT_RUNS = (
    "lem:cartpole:paper,lem:cartpole:tuned,cbem:cartpole:paper,cbem:cartpole:tuned,"
    "trpo:cartpole:paper,ppo:cartpole:paper,ppo:cartpole:tuned,"
    "lem:lunarlander:paper,cbem:lunarlander:paper,trpo:lunarlander:paper,"
    "ppo:lunarlander:paper,ppo:lunarlander:tuned"
)
#: env steps measured per run (after the warm-up iterations)
MEASURED_STEPS = {"cartpole": 16_000, "lunarlander": 24_000, "bipedalwalker": 24_000}


def loop_fps(
    config, skip: int, workers: int = 1, async_collection: bool = False, update_threads: int = 1
) -> tuple[float, float, float]:
    """Env steps per second of the loop, of its collection alone, and the update's seconds
    per iteration, over the iterations after the first ``skip`` (warm-up, worker start,
    repository filling). With ``async_collection`` "collection" is the wait for the next
    batch (the part of collection the update did not hide)."""
    result = train(
        config,
        progress=False,
        workers=workers,
        async_collection=async_collection,
        update_threads=update_threads,
    )
    rows = result.rows[skip:]
    steps = rows[-1]["env_steps"] - result.rows[skip - 1]["env_steps"]
    seconds = rows[-1]["seconds"] - result.rows[skip - 1]["seconds"]
    collect = sum(r["collect_seconds"] for r in rows)
    update = sum(r["update_seconds"] for r in rows) / len(rows)
    return steps / seconds, steps / collect, update


def solve_with_copies(seeds: list[int], copies: list[int]) -> None:
    """Env steps to solve CartPole (LEM and CBEM paper presets) with each number of env
    copies: more copies collect faster, but each episode then spans more updates."""
    print("\n| algorithm | copies | solved | median env steps | per seed | loop steps/s |")
    print("|---|---|---|---|---|---|")
    for algo in ("lem", "cbem"):
        for n in copies:
            steps, rates = [], []
            for seed in seeds:
                result = train(
                    preset(algo, "cartpole", seed=seed, num_envs=n),
                    progress=False,
                    stop_when_solved=True,
                )
                steps.append(None if result.solved_at is None else result.solved_at["env_steps"])
                rates.append(result.rows[-1]["env_steps"] / result.rows[-1]["seconds"])
            solved = sorted(x for x in steps if x is not None)
            median = solved[len(solved) // 2] if solved else None
            print(
                f"| {algo} | {n} | {len(solved)}/{len(seeds)} | "
                f"{'-' if median is None else f'{median:,}'} | "
                f"{' / '.join('-' if x is None else f'{x:,}' for x in steps)} | "
                f"{sum(rates) / len(rates):,.0f} |",
                flush=True,
            )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", default=DEFAULT_RUNS, help="algo:env:preset,...")
    parser.add_argument("--skip", type=int, default=2, help="warm-up iterations left out")
    parser.add_argument(
        "--measured-steps",
        type=int,
        default=None,
        help="env steps measured per run after --skip (default 16k CartPole, 24k otherwise); "
        "at T = 1000 early episodes are short, so a longer window reads more of a run",
    )
    parser.add_argument("--workers", action="store_true", help="also 1 vs 2 collector workers")
    parser.add_argument(
        "--clock",
        choices=("cpu", "wall"),
        default="cpu",
        help="cpu: this process's CPU time (loop and raw env alike), which a machine shared "
        "with other jobs inflates far less than wall time; wall: perf_counter",
    )
    parser.add_argument(
        "--solve-copies",
        default="",
        help="only: CartPole env steps to solve with these env copies, e.g. 8,200",
    )
    parser.add_argument("--seeds", default="0,1,2", help="seeds of --solve-copies")
    args = parser.parse_args()
    if args.measured_steps is not None and args.measured_steps < 1:
        parser.error(f"--measured-steps must be >= 1, got {args.measured_steps}")
    torch.set_num_threads(1)
    if args.clock == "cpu":  # the loop's timestamps and the raw env's timer read CPU time
        recorder_module.time = types.SimpleNamespace(perf_counter=time.process_time)
        common_module.time = types.SimpleNamespace(perf_counter=time.process_time)
    print(f"clock: {args.clock}")
    if args.solve_copies:
        seeds = [int(x) for x in args.seeds.split(",")]
        solve_with_copies(seeds, [int(x) for x in args.solve_copies.split(",")])
        return
    raw: dict[tuple[str, int], float] = {}
    print("| algorithm | env | preset | copies | b | loop steps/s | collection frames/s |", end="")
    print(" update s/iter | raw frames/s | loop / raw | collection / raw |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for run in args.runs.split(","):
        algo, env, name, *extra = run.split(":")  # e.g. lem:cartpole:paper:num_envs=100
        async_collection = "async" in extra
        if async_collection and args.clock != "wall":
            parser.error("an :async run collects in another process: measure it with --clock wall")
        threads = [e for e in extra if e.startswith("update_threads=")]
        text = threads[-1].split("=", 1)[1] if threads else "1"
        if not (text.isdigit() and int(text) >= 1):
            parser.error(f"update_threads must be an integer >= 1, got {text!r}")
        update_threads = int(text)
        if update_threads > 1 and args.clock != "wall":
            parser.error("update_threads > 1 runs on several threads: measure it with --clock wall")
        overrides = parse_overrides(e for e in extra if e != "async" and e not in threads)
        base = preset(algo, env, name, **overrides)
        measured = args.measured_steps or MEASURED_STEPS[env]
        iterations = max(3, math.ceil(measured / base.batch_steps))
        config = preset(algo, env, name, iterations=iterations + args.skip, **overrides)
        key = (env, config.num_envs)
        if key not in raw:
            raw[key] = raw_vector_env_fps(env, config.num_envs, config.max_steps, steps=64_000)
        fps, collect_fps, update = loop_fps(
            config, args.skip, async_collection=async_collection, update_threads=update_threads
        )
        print(
            f"| {algo} | {env} | {name}{''.join(' ' + e for e in extra)} | {config.num_envs} | {config.batch_steps} | {fps:,.0f} "
            f"| {collect_fps:,.0f} | {update:.3f} | {raw[key]:,.0f} | {fps / raw[key]:.2f} "
            f"| {collect_fps / raw[key]:.2f} |",
            flush=True,
        )
    if args.workers:
        print(
            "\n| collector workers (LEM lunarlander loop) | loop env steps/s | collection frames/s |"
        )
        print("|---|---|---|")
        first = None
        for workers in (1, 2):
            num_envs = preset("lem", "lunarlander").num_envs // workers
            config = preset("lem", "lunarlander", iterations=5, num_envs=num_envs)
            fps, collect_fps, _ = loop_fps(config, args.skip, workers)
            first = first or collect_fps
            print(
                f"| {workers} (x{num_envs} envs) | {fps:,.0f} | {collect_fps:,.0f} "
                f"({collect_fps / first:.2f}x) |",
                flush=True,
            )


if __name__ == "__main__":
    main()
