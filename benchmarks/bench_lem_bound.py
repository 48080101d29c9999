"""LEM's KL bound: the old behaviour (the paper's "keep the last try") against the bound
enforced by backtracking, and against rejecting, on CartPole (T = 200).

Per variant and seed: env steps to solve (mean return >= 195 over 100 episodes), the
number of updates applied over delta (counted from the metrics rows: ``kl > delta``), the
largest applied KL in units of delta, and the update statuses. Whole runs (no early stop),
so collapses after solving count too.

    python benchmarks/bench_lem_bound.py --preset tuned --seeds 100,101,102,103,104

Seeds 100-104 were never used to tune any preset. Results are cached in
benchmarks/_work/lem_bound.json (a rerun resumes).
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from common import fmt, median_or_none, run_seeds  # noqa: E402

from torchrl_em import preset, train  # noqa: E402

#: name -> LEMConfig overrides. "keep_last" with the full search is the old behaviour.
VARIANTS = {
    "keep_last (old)": dict(on_failure="keep_last"),
    "reject": dict(on_failure="reject"),
    "backtrack (new)": dict(on_failure="backtrack"),
    "backtrack + lambda_scale=returns": dict(on_failure="backtrack", lambda_scale="returns"),
}


def run_one(preset_name: str, overrides: dict, seed: int, iterations: int | None) -> dict:
    extra = {} if iterations is None else {"iterations": iterations}
    config = preset("lem", "cartpole", preset_name, seed=seed, lem=dict(overrides), **extra)
    if overrides.get("lambda_scale") == "returns":
        config.lem.lambda_init = 1.0  # lambda starts at the spread of the batch's returns
    result = train(config, progress=False)
    delta = config.lem.delta
    applied = [r for r in result.rows if r.get("applied")]
    over = [r["kl"] / delta for r in applied if r["kl"] > delta]
    return {
        "solved_steps": result.solved_at["env_steps"] if result.solved_at else None,
        "final_avg100": result.rows[-1]["avg100"],
        "applied_over_delta": len(over),
        "max_kl_over_delta": max((r["kl"] for r in applied), default=0.0) / delta,
        "statuses": dict(collections.Counter(r["status"] for r in result.rows)),
        "seconds": result.seconds,
        "mean_tries": statistics.mean(r["tries"] for r in result.rows if "tries" in r),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default="tuned")
    parser.add_argument("--seeds", default="100,101,102,103,104")
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--results", default="benchmarks/_work/lem_bound.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = []
    for name in args.variants.split(","):
        runs = run_seeds(
            f"{args.preset}/{name}",
            seeds,
            lambda s, name=name: run_one(args.preset, VARIANTS[name], s, args.iterations),
            Path(args.results),
        )
        runs = list(runs.values())
        statuses = collections.Counter()
        for r in runs:
            statuses.update(r["statuses"])
        rows.append(
            (
                name,
                sum(r["solved_steps"] is not None for r in runs),
                len(runs),
                median_or_none([r["solved_steps"] for r in runs]),
                statistics.median(r["final_avg100"] for r in runs),
                sum(r["applied_over_delta"] for r in runs),
                max(r["max_kl_over_delta"] for r in runs),
                statistics.mean(r["mean_tries"] for r in runs),
                ", ".join(f"{k} {v}" for k, v in sorted(statuses.items())),
            )
        )
    print(f"\nLEM {args.preset} preset on CartPole, seeds {args.seeds}")
    print(
        "| variant | solved | median env steps to solve | median final avg100 "
        "| updates applied over delta | max applied KL / delta | mean tries | statuses |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, solved, n, steps, final, over, max_kl, tries, statuses in rows:
        print(
            f"| {name} | {solved}/{n} | {fmt(steps)} | {final:.1f} | {over} | {max_kl:.2f} "
            f"| {tries:.2f} | {statuses} |"
        )


if __name__ == "__main__":
    main()
