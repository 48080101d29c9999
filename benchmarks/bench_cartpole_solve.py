"""CartPole (T=200): env steps and seconds to solve over seeds, and throughput.

Solved = mean undiscounted return >= 195 over the last 100 episodes. Prints, per preset,
the median env steps and wall seconds to solve over the seeds, and the training loop's
collection frames/s beside the raw frames/s of the same vector env stepping random
actions, measured in the same run.

    python benchmarks/bench_cartpole_solve.py --algos lem,cbem,ppo --presets tuned --seeds 0,1,2,3,4

(a preset an algorithm lacks is skipped). ``--async-collection`` adds, for each preset, the
same runs with collection in a background process overlapping the update
(``train(async_collection=True)``): the policy then acts one update behind, and the table
shows what that lag costs in env steps to solve.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from common import fmt, median_or_none, raw_vector_env_fps, run_seeds  # noqa: E402

from torchrl_em import preset, train  # noqa: E402
from torchrl_em.training.config import PRESETS  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algos", default="lem")
    parser.add_argument("--presets", default="paper,tuned")
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument(
        "--results", default="benchmarks/_work/cartpole_solve.json", help="resumable cache"
    )
    parser.add_argument(
        "--async-collection",
        action="store_true",
        help="also run each preset with train(async_collection=True), side by side",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = [int(s) for s in args.seeds.split(",")]

    summary = []
    modes = [False, True] if args.async_collection else [False]
    cases = [
        (a, n, m) for a in args.algos.split(",") for n in args.presets.split(",") for m in modes
    ]
    for algo, name, overlap in cases:
        if (algo, "cartpole", name) not in PRESETS:
            continue

        def run_one(seed, name=name, algo=algo, overlap=overlap):
            config = preset(algo, "cartpole", name, seed=seed)
            result = train(config, progress=False, stop_when_solved=True, async_collection=overlap)
            rows = result.rows
            collect = sum(r["collect_seconds"] for r in rows)
            solved = result.solved_at
            return {
                "solved_steps": solved["env_steps"] if solved else None,
                "solved_seconds": rows[solved["iteration"] - 1]["seconds"] if solved else None,
                "loop_fps": result.env_steps / result.seconds,
                "collect_fps": result.env_steps / collect,
                "num_envs": config.num_envs,
            }

        label = f"{algo}-{name}" + ("-async" if overlap else "")
        runs = run_seeds(label, seeds, run_one, Path(args.results))
        runs = [runs[f"{label}/seed{s}"] for s in seeds]
        raw = raw_vector_env_fps("cartpole", runs[0]["num_envs"], 200)
        summary.append(
            (
                f"{algo} {name}" + (" async" if overlap else ""),
                sum(r["solved_steps"] is not None for r in runs),
                median_or_none([r["solved_steps"] for r in runs]),
                median_or_none([r["solved_seconds"] for r in runs]),
                median_or_none([r["collect_fps"] for r in runs]),
                median_or_none([r["loop_fps"] for r in runs]),
                raw,
                [r["solved_steps"] for r in runs],
            )
        )

    print(f"\nCartPole (T=200), seeds {args.seeds}")
    print(
        "| algorithm, preset | solved | median env steps | median seconds | collect fps | loop fps | raw env fps | collect/raw | per seed |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, n_solved, steps, secs, cfps, lfps, raw, per_seed in summary:
        print(
            f"| {name} | {n_solved}/{len(seeds)} | {fmt(steps)} | {fmt(secs, '.1f')} | {fmt(cfps)} | "
            f"{fmt(lfps)} | {fmt(raw)} | {cfps / raw:.2f} | {per_seed} |"
        )


if __name__ == "__main__":
    main()
