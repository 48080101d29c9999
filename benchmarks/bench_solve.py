"""Env steps and wall seconds to solve a task, against the environment-limited time.

Runs ``torchrl-em train --stop-when-solved`` (the library's :func:`torchrl_em.train`) for
each (algorithm, preset, variant) over the seeds, one run at a time, and prints per case:
runs solved, median env steps and wall seconds to solve, median update and collection
seconds per iteration, and the env-limited time: the median steps to solve over the raw
rate of the same vector env stepping random actions, measured in the same run (the time
the environment alone would need). ``--variant`` adds a case with preset overrides beside
the preset itself, on the same seeds (an option that changes numerics is then shown not
to change outcomes, or to change them).

    python benchmarks/bench_solve.py --env cartpole --algos lem,cbem,ppo --seeds 10,11,12,13,14
    python benchmarks/bench_solve.py --env lunarlander --algos lem --seeds 600,601,602,603,604 \\
        --variant critic4:lem.value_epochs=4 --csv benchmarks/results/profile/solve_wall.csv

Results are cached per run (``--results``, JSON): a rerun resumes where it stopped.
``--csv`` appends one row per run with its provenance (commit, CPU, load);
``--runs-csv`` appends rows to a task's results table and the reporting runs' curves
(the 100-episode mean over env steps, thinned) to the ``curves.csv`` beside it.
"""

from __future__ import annotations

import argparse
import csv
import functools
import math
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from common import (  # noqa: E402
    checkout_commit,
    cpu_name,
    fmt,
    median_or_none,
    parse_overrides,
    raw_vector_env_fps,
    run_seeds,
)
from report_runs import thin_points, write_curves, write_rows  # noqa: E402

from torchrl_em import preset, train  # noqa: E402
from torchrl_em.config.presets import presets_for  # noqa: E402


def _variants(items: list[str], with_preset: bool = True) -> list[tuple[str, dict]]:
    """``["critic4:lem.value_epochs=4,lem.value_minibatches=8"]`` -> named overrides,
    after the preset itself unless ``with_preset`` is false."""
    variants = [("preset", {})] if with_preset else []
    for item in items:
        label, _, settings = item.partition(":")
        variants.append((label, parse_overrides(settings.split(",")) if settings else {}))
    return variants


def results_rows(args, cases, seeds, cached, key_of, command, cpu) -> list[dict]:
    """One row per run in the columns of ``benchmarks/results/TASK/runs.csv`` (written
    by :func:`report_runs.write_rows`); a variant's overrides go to ``flags``."""
    rows = []
    for algo, name, label, overrides in cases:
        for seed in seeds:
            r = cached[f"{key_of(algo, name, label)}/seed{seed}"]
            solved = r["solved_steps"] is not None
            best, note = r["best_avg100"], ""
            if not math.isfinite(best) and r.get("curve"):  # cached by an older version
                best = max(avg for _, avg in r["curve"])
                note = "; best_avg100 read off the thinned curve (a lower bound)"
            rows.append(
                {
                    "task": args.env,
                    "algo": algo,
                    "preset": name,
                    "preset_file": args.preset_file or "",
                    "variant": "" if label == "preset" else label,
                    "flags": command + (f" (variant {label}: {overrides})" if overrides else ""),
                    "collection": "async" if args.async_collection else "sync",
                    "seed": seed,
                    "seed_role": args.seed_role,
                    "solved": str(solved).lower(),
                    "env_steps_to_solve": r["solved_steps"] if solved else "",
                    "seconds_to_solve": round(r["solved_seconds"], 1) if solved else "",
                    "best_avg100": round(best, 2),
                    "last_avg100": round(r["last_avg100"], 2) if "last_avg100" in r else "",
                    "env_steps_total": r["env_steps"],
                    "seconds_total": round(r["seconds"], 1),
                    "budget_env_steps": r.get("budget", ""),
                    "max_steps": r["max_steps"],
                    "stopped_by_hand": "false",
                    "commit": r["commit"],
                    "cpu": cpu,
                    "torch_threads": 1,
                    "update_threads": args.update_threads,
                    "machine_shared": str(r["load"] > 1.5).lower(),
                    "machine_note": f"2-core machine, load {r['load']} at the run's end{note}",
                }
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="cartpole")
    parser.add_argument("--algos", default="lem")
    parser.add_argument("--presets", default="default")
    parser.add_argument(
        "--preset-file",
        default=None,
        help="a presets YAML beside the package's (e.g. benchmarks/configs/lem.yaml)",
    )
    parser.add_argument("--seeds", default="0,1,2,3,4")
    parser.add_argument("--seed-role", default="reporting", choices=["reporting", "tuning"])
    parser.add_argument(
        "--variant",
        action="append",
        default=[],
        help="LABEL:key=value,... preset overrides run beside the preset",
    )
    parser.add_argument(
        "--no-preset",
        action="store_true",
        help="run the variants only (the preset's runs are known, e.g. from another cache)",
    )
    parser.add_argument("--update-threads", type=int, default=1)
    parser.add_argument(
        "--async-collection",
        action="store_true",
        help="collection in a background process overlapping the update",
    )
    parser.add_argument("--results", default=None, help="resumable cache (JSON)")
    parser.add_argument("--csv", default=None, help="append one row per run to this CSV")
    parser.add_argument(
        "--runs-csv",
        default=None,
        help="also append one row per run to a results table (benchmarks/results/TASK/runs.csv)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = [int(s) for s in args.seeds.split(",")]
    results = Path(args.results or f"benchmarks/_work/solve_{args.env}.json")
    known = presets_for(args.preset_file)
    commit, cpu = checkout_commit(), cpu_name()

    cases = []
    for algo in args.algos.split(","):
        for name in args.presets.split(","):
            if (algo, args.env, name) not in known:
                print(f"{algo} has no preset {name!r} on {args.env}: skipped")
                continue
            cases += [
                (algo, name, label, overrides)
                for label, overrides in _variants(args.variant, not args.no_preset)
            ]

    def run_one(seed, algo, name, overrides):
        config = preset(algo, args.env, name, seed=seed, preset_file=args.preset_file, **overrides)
        result = train(
            config,
            progress=False,
            stop_when_solved=True,
            update_threads=args.update_threads,
            async_collection=args.async_collection,
        )
        rows, solved = result.rows, result.solved_at
        return {
            "solved_steps": solved["env_steps"] if solved else None,
            "solved_seconds": rows[solved["iteration"] - 1]["seconds"] if solved else None,
            "env_steps": result.env_steps,
            "seconds": result.seconds,
            "iterations": len(rows),
            "update_seconds": sum(r["update_seconds"] for r in rows) / len(rows),
            "collect_seconds": sum(r["collect_seconds"] for r in rows) / len(rows),
            "budget": config.iterations * config.batch_steps,
            # before the first episode ends the mean is NaN (1000-step episodes)
            "best_avg100": max(
                (r["avg100"] for r in rows if math.isfinite(r["avg100"])), default=math.nan
            ),
            "last_avg100": rows[-1]["avg100"],
            "num_envs": config.num_envs,
            "max_steps": config.max_steps,
            "commit": commit,
            "load": round(os.getloadavg()[0], 1),
            "curve": thin_points(
                [
                    (r["env_steps"], round(r["avg100"], 1))
                    for r in rows
                    if math.isfinite(r["avg100"])
                ]
            ),
        }

    def key_of(algo, name, label):
        return f"{algo}-{name}-{label}" + ("-async" if args.async_collection else "")

    cached = {}
    for seed in seeds:  # seed by seed, every case: the cases stay side by side if cut short
        for algo, name, label, overrides in cases:
            cached.update(
                run_seeds(
                    key_of(algo, name, label),
                    [seed],
                    functools.partial(run_one, algo=algo, name=name, overrides=overrides),
                    results,
                )
            )

    summary, raw_rates = [], {}
    for algo, name, label, overrides in cases:
        key = key_of(algo, name, label)
        runs = [cached[f"{key}/seed{s}"] for s in seeds]
        shape = (runs[0]["num_envs"], runs[0]["max_steps"])
        if shape not in raw_rates:  # measured in this run, once per env shape
            raw_rates[shape] = raw_vector_env_fps(args.env, *shape)
        raw = raw_rates[shape]
        steps = median_or_none([r["solved_steps"] for r in runs])
        seconds = median_or_none([r["solved_seconds"] for r in runs])
        limited = steps / raw if steps is not None else None
        summary.append(
            (
                f"{algo} {name} {label}",
                sum(r["solved_steps"] is not None for r in runs),
                steps,
                seconds,
                median_or_none([r["update_seconds"] for r in runs]),
                median_or_none([r["collect_seconds"] for r in runs]),
                raw,
                limited,
                [
                    r["solved_steps"]
                    or f"best {r['best_avg100']:.0f} last {r.get('last_avg100', math.nan):.0f}"
                    for r in runs
                ],
            )
        )
        if args.csv:
            path = Path(args.csv)
            new = not path.exists()
            path.parent.mkdir(parents=True, exist_ok=True)
            with path.open("a", newline="") as f:
                writer = csv.writer(f)
                if new:
                    writer.writerow(
                        [
                            "task",
                            "algo",
                            "preset",
                            "variant",
                            "overrides",
                            "seed",
                            "seed_role",
                            "solved",
                            "env_steps_to_solve",
                            "seconds_to_solve",
                            "update_seconds_per_iteration",
                            "collect_seconds_per_iteration",
                            "best_avg100",
                            "raw_env_steps_per_second",
                            "update_threads",
                            "commit",
                            "cpu",
                            "load",
                        ]
                    )
                for seed, r in zip(seeds, runs, strict=True):
                    writer.writerow(
                        [
                            args.env,
                            algo,
                            name,
                            label,
                            overrides,
                            seed,
                            args.seed_role,
                            r["solved_steps"] is not None,
                            r["solved_steps"],
                            r["solved_seconds"],
                            round(r["update_seconds"], 4),
                            round(r["collect_seconds"], 4),
                            r["best_avg100"],
                            round(raw),
                            args.update_threads,
                            r["commit"],
                            cpu,
                            r["load"],
                        ]
                    )

    if args.runs_csv:
        command = "bench_solve.py " + " ".join(sys.argv[1:])
        rows = results_rows(args, cases, seeds, cached, key_of, command, cpu)
        write_rows(Path(args.runs_csv), rows)
        curves = [  # runs cached before curves were kept have none
            cached[f"{key_of(algo, name, label)}/seed{seed}"].get("curve", [])
            for algo, name, label, _ in cases
            for seed in seeds
        ]
        write_curves(Path(args.runs_csv), rows, curves)

    print(f"\n{args.env}, {args.seed_role} seeds {args.seeds}; CPU {cpu}")
    print(
        "| algorithm, preset, variant | solved | median env steps | median seconds | "
        "update s/iter | collect s/iter | raw env steps/s | env-limited s | seconds / env-limited | per seed |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, n, steps, secs, upd, col, raw, limited, per_seed in summary:
        ratio = secs / limited if secs is not None and limited else None
        print(
            f"| {name} | {n}/{len(seeds)} | {fmt(steps)} | {fmt(secs, '.1f')} | {fmt(upd, '.3f')} | "
            f"{fmt(col, '.3f')} | {fmt(raw)} | {fmt(limited, '.1f')} | {fmt(ratio, '.1f')} | {per_seed} |"
        )


if __name__ == "__main__":
    main()
