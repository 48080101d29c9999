"""Ablation of ``normalize_observations``: the same preset with and without it.

rl-baselines3-zoo trains PPO on BipedalWalker, Hopper and HalfCheetah with ``normalize:
true`` (VecNormalize); this study asks whether LEM and CBEM gain from the running
observation normaliser (docs/extensions.md, "Observation normalisation"). For each seed it
runs ``torchrl-em train`` twice, without and with ``--normalize-observations true`` (every
seed without first, then every seed with), one run at a time under ``nice -n 10``, each in its own ``--out`` folder with checkpoints, and
writes ``benchmarks/results/normalization/summary-ALGO-TASK.csv``: one row per run (algo,
task, seed, seed_role, normalize, env_steps, best and final 100-episode mean, commit,
cpu), from each run's ``metrics.csv`` and ``provenance.json``.

    python benchmarks/study_normalization.py --algo lem --env hopper --iterations 200

Rerunning the same command resumes: a run whose ``metrics.csv`` reaches ``--iterations``
is skipped, one with a checkpoint continues with ``--resume``, any other starts afresh.
Tuning seeds only (1000, 1001, 1002): the study chooses a setting, so its runs must not
be reported as held-out results. Before each normalised run the script checks, with a
one-iteration CartPole run, that ``torchrl-em train`` applies the option (it writes
``normalization.pt``); if it does not, that run is skipped with a message, and a later
rerun of the command does it. A folder keeps its budget: a rerun with another
``--iterations`` is refused by ``--resume`` (use another ``--runs``).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: Seeds this study may use: tuning seeds, apart from the reporting seeds of results.md.
TUNING_SEEDS = (1000, 1001, 1002)
RESULTS = ROOT / "benchmarks" / "results" / "normalization"
COLUMNS = [
    "algo",
    "task",
    "preset",
    "seed",
    "seed_role",
    "normalize",
    "iterations_done",
    "iterations",
    "env_steps",
    "best_avg100",
    "final_avg100",
    "seconds",
    "commit",
    "cpu",
    "run_dir",
]


def train_command(args, seed: int, normalize: bool, out: Path, resume: bool) -> list[str]:
    command = ["nice", "-n", str(args.nice), sys.executable, "-m", "torchrl_em.cli", "train"]
    command += ["--algo", args.algo, "--env", args.env, "--preset", args.preset]
    command += ["--seed", str(seed), "--iterations", str(args.iterations)]
    command += ["--checkpoint-every", str(args.checkpoint_every), "--no-progress"]
    command += ["--out", str(out)]
    if normalize:
        command += ["--normalize-observations", "true"]
    command += ["--resume"] if resume else (["--overwrite"] if out.exists() else [])
    return command + list(args.extra)


def read_metrics(run: Path) -> list[dict]:
    path = run / "metrics.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _number(text) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def summary_row(args, seed: int, normalize: bool, run: Path) -> dict | None:
    rows = read_metrics(run)
    if not rows:
        return None
    averages = [v for v in (_number(r.get("avg100")) for r in rows) if v is not None]
    provenance = []
    if (run / "provenance.json").is_file():
        provenance = json.loads((run / "provenance.json").read_text())
        provenance = provenance if isinstance(provenance, list) else [provenance]
    commits = list(dict.fromkeys(str(p.get("git_commit", ""))[:12] for p in provenance))
    cpus = list(dict.fromkeys(str(p.get("cpu", "")) for p in provenance))
    last = rows[-1]
    return {
        "algo": args.algo,
        "task": args.env,
        "preset": args.preset,
        "seed": seed,
        "seed_role": "tuning",
        "normalize": str(normalize).lower(),
        "iterations_done": int(last["iteration"]),
        "iterations": args.iterations,
        "env_steps": int(float(last["env_steps"])),
        "best_avg100": f"{max(averages):.2f}" if averages else "",
        "final_avg100": f"{averages[-1]:.2f}" if averages else "",
        "seconds": last.get("seconds", ""),
        "commit": "+".join(c for c in commits if c),
        "cpu": "+".join(c for c in cpus if c),
        "run_dir": str(run.relative_to(ROOT)) if run.is_relative_to(ROOT) else str(run),
    }


def complete(run: Path, iterations: int) -> bool:
    rows = read_metrics(run)
    return bool(rows) and int(rows[-1]["iteration"]) >= iterations


def normalization_applied() -> bool:
    """Whether ``torchrl-em train --normalize-observations true`` normalises: a
    one-iteration CartPole run must leave ``normalization.pt`` in its ``--out``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "probe"
        command = [sys.executable, "-m", "torchrl_em.cli", "train", "--algo", "lem"]
        command += ["--env", "cartpole", "--iterations", "1", "--no-progress"]
        command += ["--normalize-observations", "true", "--out", str(out)]
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
        return done.returncode == 0 and (out / "normalization.pt").is_file()


def write_summary(args, runs) -> Path:
    rows = [row for row in (summary_row(args, s, n, r) for s, n, r in runs) if row is not None]
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"summary-{args.algo}-{args.env}.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return path


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", default="lem")
    parser.add_argument("--env", default="hopper")
    parser.add_argument("--preset", default="default")
    parser.add_argument("--seeds", default=",".join(map(str, TUNING_SEEDS)))
    parser.add_argument(
        "--iterations", type=int, required=True, help="budget: iterations of every run"
    )
    parser.add_argument("--checkpoint-every", type=int, default=5)
    parser.add_argument("--nice", type=int, default=10, help="nice level of each run")
    parser.add_argument(
        "--runs",
        default=str(ROOT / "benchmarks" / "_work" / "normalization"),
        help="where the run folders go",
    )
    parser.add_argument(
        "--skip-check",
        action="store_true",
        help="run the normalised runs without checking that train applies the option",
    )
    parser.add_argument("--summary-only", action="store_true", help="only rewrite the CSV")
    parser.add_argument("extra", nargs="*", help="after --: more torchrl-em train flags")
    args = parser.parse_args(argv)
    args.seed_list = [int(s) for s in args.seeds.split(",")]
    outside = sorted(set(args.seed_list) - set(TUNING_SEEDS))
    if outside:
        parser.error(f"seeds {outside} are not tuning seeds {list(TUNING_SEEDS)}")
    if args.iterations < 1:
        parser.error("--iterations must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    root = Path(args.runs)
    # every seed without the option first, then with it (paired rows once both are done)
    runs = [
        (seed, normalize, root / f"{args.algo}-{args.env}-{args.preset}-seed{seed}-{kind}")
        for normalize, kind in ((False, "raw"), (True, "normalized"))
        for seed in args.seed_list
    ]
    applied = False  # checked before each normalised run until it holds
    for seed, normalize, run in runs if not args.summary_only else []:
        label = f"{args.algo} {args.env} seed {seed} normalize={normalize}"
        if complete(run, args.iterations):
            print(f"{label}: complete, skipped", flush=True)
            continue
        if normalize and not args.skip_check:
            applied = applied or normalization_applied()
            if not applied:
                print(
                    f"{label}: skipped: torchrl-em train does not apply "
                    "--normalize-observations yet (no normalization.pt); rerun later",
                    flush=True,
                )
                continue
        resume = (run / "checkpoint.pt").is_file()
        command = train_command(args, seed, normalize, run, resume)
        print(f"{label}: {'resuming' if resume else 'starting'}: {' '.join(command)}", flush=True)
        run.parent.mkdir(parents=True, exist_ok=True)
        with (run.parent / f"{run.name}.log").open("a") as log:
            code = subprocess.run(
                command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT
            ).returncode
        print(f"{label}: exit {code}", flush=True)
        write_summary(args, runs)
        if code != 0:
            print(f"{label}: failed; see {run.parent / (run.name + '.log')}", flush=True)
    path = write_summary(args, runs)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
