"""CBEM's gradient on CartPole (T=200): C = I vs the Bayesian gradient, fixed vs fitted.

Every variant is the ``tuned`` CartPole preset of CBEM (b = 200 steps, mu = 20,
delta = 3e-3, 400 iterations) with only the gradient changed:

* ``identity``: ``C = I`` (Monte Carlo with a mean baseline; with the trust region the
  natural policy gradient of eq. 27);
* ``fixed``: eq. 8-12 at the fixed settings (``fisher_damping = noise = 1``, the default);
* ``fitted``: eq. 8-12 with ``c``, ``sigma`` and ``eps`` fitted per update by marginal
  likelihood (``hyperparameters="fitted"``);
* ``initial-state``: ``fitted`` plus the initial-state kernel extension
  (``kernel="fisher+initial_state"``).

Seeds 100-104 by default (never used for tuning: the presets were tuned on 0-4). Prints
the median env steps to solve (mean undiscounted return >= 195 over 100 episodes), the
number of seeds solved, and the median of the fitted hyperparameters over updates.

    python benchmarks/bench_cbem_ablation.py --seeds 100,101,102,103,104
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from common import fmt, median_or_none, run_seeds  # noqa: E402

from torchrl_em import preset, train  # noqa: E402

VARIANTS = {
    "identity": dict(kernel="identity"),
    "fixed": dict(),
    "fitted": dict(hyperparameters="fitted"),
    "initial-state": dict(kernel="fisher+initial_state", hyperparameters="fitted"),
}
BQ_KEYS = ("bq_relative_noise", "bq_fisher_damping", "bq_weight_spread")


def run_one(seed: int, variant: str) -> dict:
    config = preset("cbem", "cartpole", "tuned", seed=seed, cbem=VARIANTS[variant])
    result = train(config, progress=False, stop_when_solved=True)
    rows = result.rows
    solved = result.solved_at
    statuses = [r["status"] for r in rows]
    out = {
        "solved_steps": solved["env_steps"] if solved else None,
        "env_steps": result.env_steps,
        "seconds": result.seconds,
        "update_seconds": sum(r["update_seconds"] for r in rows),
        "accepted": statuses.count("accepted"),
        "rejected": statuses.count("rejected"),
        "skipped": statuses.count("skipped_degenerate"),
        "final_avg100": rows[-1]["avg100"],
    }
    for key in BQ_KEYS:
        values = [r[key] for r in rows if key in r]
        out[key] = statistics.median(values) if values else None
    return out


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--seeds", default="100,101,102,103,104")
    parser.add_argument("--results", default="benchmarks/_work/cbem_ablation.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = [int(s) for s in args.seeds.split(",")]
    table = []
    for variant in args.variants.split(","):
        runs = run_seeds(
            f"cbem-{variant}",
            seeds,
            lambda seed, v=variant: run_one(seed, v),
            Path(args.results),
        )
        values = list(runs.values())
        steps = [r["solved_steps"] for r in values]
        unsolved_last = sorted(s if s is not None else math.inf for s in steps)
        table.append(
            (
                variant,
                statistics.median(unsolved_last) if values else None,
                sum(s is not None for s in steps),
                len(values),
                steps,
                median_or_none([r["update_seconds"] / max(r["accepted"] + r["rejected"], 1)
                                for r in values]),
                [median_or_none([r[k] for r in values]) for k in BQ_KEYS],
                [r.get("final_avg100") for r in values],
            )
        )
    print("| variant | median steps to solve (unsolved = inf) | solved | steps per seed "
          "| final avg100 per seed | s per update | fitted sigma/(c mu) | fitted eps "
          "| C spread |")
    print("|---|---|---|---|---|---|---|---|---|")
    for variant, med, n_solved, n, steps, per_update, bq, final in table:
        per_seed = ", ".join(fmt(s) if s is not None else "unsolved" for s in steps)
        finals = ", ".join(fmt(f, ".0f") for f in final)
        bq_cells = " | ".join(fmt(v, ".3g") for v in bq)
        med_text = "> 80000" if med == math.inf else fmt(med)
        print(f"| {variant} | {med_text} | {n_solved}/{n} | {per_seed} | {finals} | "
              f"{fmt(per_update, '.3f')} | {bq_cells} |")


if __name__ == "__main__":
    main()
