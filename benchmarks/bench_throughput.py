"""Training-loop throughput on LunarLander: env steps/s of each algorithm's whole loop
(collection + update) next to the raw frames/s of the same vector env stepping random
actions, measured in the same run; and collection with 1 vs 2 worker processes.

    python benchmarks/bench_throughput.py --algos lem,cbem,trpo,ppo,reinforce,dqn --iterations 4
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from common import raw_vector_env_fps  # noqa: E402

from torchrl_em.training import preset, train  # noqa: E402


def loop_fps(
    algo: str, env: str, iterations: int, num_envs: int, workers: int = 1
) -> tuple[float, float, float]:
    """Env steps per second of the loop, its collection alone, and the update's seconds per
    iteration; the first iteration (warm-up, worker start) is left out."""
    config = preset(algo, env, iterations=iterations + 1, num_envs=num_envs)
    result = train(config, progress=False, workers=workers)
    rows = result.rows[1:]
    steps = rows[-1]["env_steps"] - result.rows[0]["env_steps"]
    seconds = rows[-1]["seconds"] - result.rows[0]["seconds"]
    collect = sum(r["collect_seconds"] for r in rows)
    update = sum(r["update_seconds"] for r in rows) / len(rows)
    return steps / seconds, steps / collect, update


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="lunarlander")
    parser.add_argument("--algos", default="lem,cbem,trpo,ppo,reinforce,dqn")
    parser.add_argument(
        "--iterations", type=int, default=4, help="measured iterations per algorithm"
    )
    parser.add_argument("--num-envs", type=int, default=64)
    parser.add_argument("--skip-workers", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    raw = raw_vector_env_fps(args.env, args.num_envs, 200, steps=64_000)
    print(f"raw {args.env} SyncVectorEnv x{args.num_envs}, random actions: {raw:,.0f} frames/s\n")
    print(
        "| algorithm | loop env steps/s | collection frames/s | update s/iteration | loop / raw |"
    )
    print("|---|---|---|---|---|")
    for algo in args.algos.split(","):
        fps, collect_fps, update = loop_fps(algo, args.env, args.iterations, args.num_envs)
        print(
            f"| {algo} | {fps:,.0f} | {collect_fps:,.0f} | {update:.2f} | {fps / raw:.2f} |",
            flush=True,
        )
    if not args.skip_workers:
        print("\n| collector workers (LEM loop) | loop env steps/s | collection frames/s |")
        print("|---|---|---|")
        base = None
        for workers in (1, 2):
            fps, collect_fps, _ = loop_fps(
                "lem", args.env, args.iterations, args.num_envs // workers, workers
            )
            base = base or collect_fps
            print(
                f"| {workers} (x{args.num_envs // workers} envs) | {fps:,.0f} | {collect_fps:,.0f} ({collect_fps / base:.2f}x) |",
                flush=True,
            )


if __name__ == "__main__":
    main()
