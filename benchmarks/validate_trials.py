"""Rerun chosen trials of a `torchrl-em tune` study on further tuning seeds.

A study's best trial is the best on its few tuning seeds, and can be lucky there. This
script replays trials (the preset overrides the tuner stored with each) on
other seeds >= 1000, still tuning seeds, so that a preset can be checked, or chosen,
before any reporting seed runs. It prints and writes env steps to solve per seed:

    python benchmarks/validate_trials.py --study benchmarks/results/tuning/cartpole-cbem-4seeds \
        --trials 26 --seeds 1004,1005,1006,1007,1008

(writes STUDY/validation-seeds1004-1008.json; an unsolved seed is ``null``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import optuna
import torch

from torchrl_em.training import preset, train
from torchrl_em.tuning.seeds import check_tuning_seeds


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--study", required=True, help="folder with best.json and study.db")
    parser.add_argument("--trials", required=True, help="comma-separated trial numbers")
    parser.add_argument("--seeds", required=True, help="comma-separated tuning seeds (>= 1000)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    folder = Path(args.study)
    best = json.loads((folder / "best.json").read_text())
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(study_name=best["study"], storage=best["storage"])
    tuned = study.user_attrs  # the tuner's identity of the study: algo, env, seeds, ...
    seeds = check_tuning_seeds([int(s) for s in args.seeds.split(",")])
    overlap = set(seeds) & set(tuned["seeds"])
    if overlap:
        raise SystemExit(f"seeds {sorted(overlap)} already tuned this study; choose others")
    results = {}
    for number in (int(t) for t in args.trials.split(",")):
        overrides = study.trials[number].user_attrs["overrides"]
        steps = []
        for seed in seeds:
            config = preset(
                tuned["algo"], tuned["env"], tuned["base_preset"], seed=seed, **overrides
            )
            result = train(config, stop_when_solved=True, progress=False)
            steps.append(int(result.solved_at["env_steps"]) if result.solved_at else None)
            print(f"trial {number} seed {seed}: {steps[-1] or 'unsolved'}", flush=True)
        solved = [s for s in steps if s is not None]
        print(f"trial {number}: solved {len(solved)}/{len(steps)}")
        results[str(number)] = dict(zip(map(str, seeds), steps, strict=True))
    name = f"validation-seeds{seeds[0]}-{seeds[-1]}.json"
    (folder / name).write_text(json.dumps(results, indent=1) + "\n")
    print(f"wrote {folder / name}")


if __name__ == "__main__":
    main()
