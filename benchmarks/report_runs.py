"""Table and figure over finished ``torchrl-em train`` runs, grouped by label.

    python benchmarks/report_runs.py --env lunarlander --out benchmarks/results/X \
        --runs "ppo tuned=/work/exp/ppo_s*" "lem gae=/work/exp/lemgae_s*"

Each run directory holds ``metrics.csv`` and ``config.json``. Per label the table gives
the seeds, the solve count, the median env steps and wall seconds to solve (over the seeds
that solved; the ``seconds`` column of the solving iteration), the best 100-episode mean
and the final one; the figure is :func:`torchrl_em.experiments.report.write_figure`'s
(mean over seeds, min-max band) over env steps. Nothing is trained here.
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import statistics
from pathlib import Path

from torchrl_em.experiments.report import write_figure
from torchrl_em.training.metrics import read_metrics


def load_run(run_dir: Path) -> dict:
    rows = read_metrics(run_dir / "metrics.csv")
    config = json.loads((run_dir / "config.json").read_text())
    config = config.get("config", config)
    solved = next((r for r in rows if r.get("solved") == 1.0), None)
    return {"dir": str(run_dir), "config": config, "rows": rows, "solved_row": solved}


def summary_line(label: str, runs: list[dict]) -> str:
    seeds = ",".join(str(r["config"]["seed"]) for r in runs)
    solved = [r["solved_row"] for r in runs if r["solved_row"] is not None]
    steps = statistics.median(r["env_steps"] for r in solved) if solved else math.nan
    secs = statistics.median(r["seconds"] for r in solved) if solved else math.nan
    best = [
        max((x["avg100"] for x in r["rows"] if not math.isnan(x["avg100"])), default=math.nan)
        for r in runs
    ]
    final = [r["rows"][-1]["avg100"] for r in runs]
    budget = max(r["rows"][-1]["env_steps"] for r in runs)

    def f(x, spec):
        return "-" if math.isnan(x) else format(x, spec)

    return (
        f"| {label} | {seeds} | {len(solved)}/{len(runs)} | {f(steps, ',.0f')} | {f(secs, '.0f')} | "
        f"{', '.join(f(b, '.0f') for b in best)} | {', '.join(f(x, '.0f') for x in final)} | "
        f"{budget:,.0f} |"
    )


def steps_to(rows: list[dict], threshold: float) -> float:
    """Env steps at the first iteration whose 100-episode mean reaches ``threshold``."""
    hit = next((r for r in rows if r["avg100"] >= threshold), None)  # NaN compares False
    return math.nan if hit is None else hit["env_steps"]


def threshold_lines(groups: dict, thresholds: list[float]) -> list[str]:
    """Per label and threshold: seeds that reached it, median steps (over those), per seed."""
    head = "| runs | " + " | ".join(f"env steps to {t:g} (reached; per seed)" for t in thresholds)
    lines = [head + " |", "|---|" + "---|" * len(thresholds)]
    for label, runs in groups.items():
        cells = []
        for t in thresholds:
            steps = [steps_to(r["rows"], t) for r in runs]
            hit = [x for x in steps if not math.isnan(x)]
            median = f"{statistics.median(hit):,.0f}" if hit else "-"
            per = " / ".join("-" if math.isnan(x) else f"{x:,.0f}" for x in steps)
            cells.append(f"{median} ({len(hit)}/{len(runs)}; {per})")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--out", required=True, help="folder for runs.md and runs.png")
    parser.add_argument("--runs", nargs="+", required=True, help="LABEL=GLOB of run folders")
    parser.add_argument(
        "--thresholds",
        default="",
        help="comma-separated 100-episode-mean levels: adds env steps to reach each",
    )
    args = parser.parse_args()
    groups = {}
    for spec in args.runs:
        label, pattern = spec.split("=", 1)
        dirs = sorted(Path(p) for p in glob.glob(pattern) if (Path(p) / "metrics.csv").exists())
        if not dirs:
            raise SystemExit(f"no run folders match {pattern!r}")
        groups[label] = [load_run(d) for d in dirs]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        "| runs | seeds | solved | median env steps to solve | median wall s to solve | "
        "best 100-episode mean per seed | last 100-episode mean per seed | env steps run |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [summary_line(label, runs) for label, runs in groups.items()]
    if args.thresholds:
        thresholds = [float(t) for t in args.thresholds.split(",")]
        lines += [""] + threshold_lines(groups, thresholds)
    (out / "runs.md").write_text("\n".join(lines) + "\n")
    write_figure(args.env, groups, out / "runs.png")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
