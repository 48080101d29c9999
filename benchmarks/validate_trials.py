"""Rerun chosen trials of a `torchrl-em tune` study on further tuning seeds.

A study's best trial is the best on its few tuning seeds, and can be lucky there. This
script replays trials (the preset overrides the tuner stored with each, as kept in
``benchmarks/results/tuning/trials.csv``) on other seeds >= 1000, still tuning seeds, so
that a preset can be checked, or chosen, before any reporting seed runs. It prints env
steps to solve per seed:

    python benchmarks/validate_trials.py --study cartpole-cbem-4seeds \
        --trials 26 --seeds 1004,1005,1006,1007,1008 --out /work/exp/validation.json

(``--out`` writes them as JSON, an unsolved seed as ``null``; ``--trials-csv`` reads
another table, e.g. one written from a fresh study's ``study.db``).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import torch

from torchrl_em import preset, train
from torchrl_em.tuning.seeds import check_tuning_seeds

TRIALS_CSV = Path(__file__).resolve().parent / "results" / "tuning" / "trials.csv"


def study_trials(trials_csv: Path, study: str) -> dict[int, dict]:
    """trial number -> its row of ``trials_csv`` for ``study`` (the study's folder name)."""
    with open(trials_csv, newline="") as f:
        rows = {int(r["trial"]): r for r in csv.DictReader(f) if r["study"] == study}
    if not rows:
        with open(trials_csv, newline="") as f:
            names = sorted({r["study"] for r in csv.DictReader(f)})
        raise SystemExit(f"no study {study!r} in {trials_csv}; studies: {names}")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--study", required=True, help="the study's name in trials.csv")
    parser.add_argument("--trials", required=True, help="comma-separated trial numbers")
    parser.add_argument("--seeds", required=True, help="comma-separated tuning seeds (>= 1000)")
    parser.add_argument("--trials-csv", type=Path, default=TRIALS_CSV)
    parser.add_argument("--out", type=Path, default=None, help="JSON file for the results")
    args = parser.parse_args()
    torch.set_num_threads(1)
    trials = study_trials(args.trials_csv, args.study)
    first = next(iter(trials.values()))
    tuned_seeds = {int(s) for s in first["seeds"].split(";") if s}
    seeds = check_tuning_seeds([int(s) for s in args.seeds.split(",")])
    overlap = set(seeds) & tuned_seeds
    if overlap:
        raise SystemExit(f"seeds {sorted(overlap)} already tuned this study; choose others")
    results = {}
    for number in (int(t) for t in args.trials.split(",")):
        if number not in trials:
            raise SystemExit(f"study {args.study!r} has no trial {number}")
        row = trials[number]
        overrides = json.loads(row["overrides"])
        steps = []
        for seed in seeds:
            config = preset(row["algo"], row["env"], row["base_preset"], seed=seed, **overrides)
            result = train(config, stop_when_solved=True, progress=False)
            steps.append(int(result.solved_at["env_steps"]) if result.solved_at else None)
            print(f"trial {number} seed {seed}: {steps[-1] or 'unsolved'}", flush=True)
        solved = [s for s in steps if s is not None]
        print(f"trial {number}: solved {len(solved)}/{len(steps)}")
        results[str(number)] = dict(zip(map(str, seeds), steps, strict=True))
    if args.out is not None:
        args.out.write_text(json.dumps(results, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
