"""Table and figure over finished ``torchrl-em train`` runs, grouped by label.

    python benchmarks/report_runs.py --env lunarlander --out /work/exp/report \
        --runs "ppo tuned=/work/exp/ppo_s*" "lem gae=/work/exp/lemgae_s*"

To publish runs, append them as rows of the task's ``runs.csv`` (and their curves to its
``curves.csv``) instead of committing the run folders, then rerun
``benchmarks/summarize_results.py``:

    python benchmarks/report_runs.py --env lunarlander --out /work/exp/report \
        --runs "ppo tuned=/work/exp/ppo_s*" \
        --append-csv benchmarks/results/lunarlander/runs.csv \
        --set preset=tuned machine_shared=false "machine_note=one run at a time"

Each run directory holds ``metrics.csv`` and ``config.json``. Per label the table gives
the seeds, the solve count, the median env steps and wall seconds to solve (over the seeds
that solved; the ``seconds`` column of the solving iteration), the best 100-episode mean
and the final one; ``--budgets`` adds the 100-episode mean at each of several env-step
budgets that the runs reached (for long runs still going, or read at shorter budgets);
``--paired A:B`` adds, over the seeds both labels ran, which solved
first per seed (an unsolved seed is slower than every solve), a two-sided sign test, and
the medians over every paired seed with unsolved seeds counted as slowest; the figure is :func:`torchrl_em.experiments.report.write_figure`'s
(mean over seeds, min-max band) over env steps. Nothing is trained here.
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import math
import statistics
from pathlib import Path

from torchrl_em.experiments.report import write_figure
from torchrl_em.training.metrics import read_metrics

RUN_FIELDS = [
    "run_id",
    "task",
    "algo",
    "preset",
    "preset_file",
    "former_preset",
    "variant",
    "flags",
    "collection",
    "seed",
    "seed_role",
    "solved",
    "env_steps_to_solve",
    "seconds_to_solve",
    "best_avg100",
    "last_avg100",
    "env_steps_total",
    "seconds_total",
    "budget_env_steps",
    "max_steps",
    "stopped_by_hand",
    "commit",
    "started",
    "cpu",
    "torch_threads",
    "update_threads",
    "machine_shared",
    "machine_note",
    "batch",
    "source_dir",
]  # the columns of benchmarks/results/<task>/runs.csv
CURVE_FIELDS = [
    "run_id",
    "algo",
    "preset",
    "preset_file",
    "former_preset",
    "seed",
    "env_steps",
    "avg100",
]


def _number(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def _round(x: float, digits: int = 2):
    return "" if math.isnan(x) else round(x, digits)


def run_row(run_dir: Path) -> dict:
    """One ``runs.csv`` row from a run folder's ``metrics.csv``, ``config.json`` and
    ``provenance.json`` (if any). Solved = the first iteration whose ``solved`` flag is set;
    best / last = the largest and the final 100-episode mean. Columns a run folder cannot
    tell (preset, variant, machine sharing) are left empty for the caller to fill; the
    env name is returned as ``_env``."""
    with open(run_dir / "metrics.csv", newline="") as f:
        metrics = list(csv.DictReader(f))
    config = json.loads((run_dir / "config.json").read_text())
    config = config.get("config", config)
    solved = next((r for r in metrics if _number(r.get("solved")) == 1.0), None)
    avg = [_number(r["avg100"]) for r in metrics]
    known = [a for a in avg if not math.isnan(a)]
    prov_path = run_dir / "provenance.json"
    prov = json.loads(prov_path.read_text()) if prov_path.exists() else []
    prov = [prov] if isinstance(prov, dict) else prov

    def joined(key):
        values = [str(p[key]) for p in prov if p.get(key) is not None]
        return ";".join(dict.fromkeys(values))

    cpus = [
        f"{p['cpu']} ({p['cpu_capability']})" if p.get("cpu_capability") else p["cpu"]
        for p in prov
        if p.get("cpu")
    ]
    seed = int(config["seed"])
    row = dict.fromkeys(RUN_FIELDS, "")
    row.update(
        _env=config["env"],
        algo=config["algo"],
        seed=seed,
        collection="sync",
        seed_role="tuning" if seed >= 1000 else "reporting",
        solved="true" if solved else "false",
        env_steps_to_solve=int(float(solved["env_steps"])) if solved else "",
        seconds_to_solve=_round(_number(solved["seconds"]), 1) if solved else "",
        best_avg100=_round(max(known)) if known else "",
        last_avg100=_round(avg[-1]) if avg else "",
        env_steps_total=int(float(metrics[-1]["env_steps"])) if metrics else 0,
        seconds_total=_round(_number(metrics[-1]["seconds"]), 1) if metrics else "",
        budget_env_steps=int(config["iterations"]) * int(config["batch_steps"]),
        max_steps=int(config["max_steps"]),
        stopped_by_hand="false",
        commit=joined("git_commit"),
        started=prov[0]["started"] if prov else "",
        cpu=";".join(dict.fromkeys(cpus)),
        torch_threads=joined("torch_threads"),
        update_threads=joined("update_threads"),
        source_dir=str(run_dir),
    )
    return row


def task_name(env: str, max_steps: int) -> str:
    """The task a run ran: its ``env`` (a task of :data:`torchrl_em.envs.ENVS`, which
    carries its episode limit), or ``ENV-tT`` where ``--max-steps`` changed the limit."""
    from torchrl_em.envs import ENVS

    for name in (env, env.removesuffix("-t200")):
        if name in ENVS and ENVS[name].max_steps == max_steps:
            return name
    return f"{env.removesuffix('-t200')}-t{max_steps}"


def write_rows(csv_path: Path, rows: list[dict]) -> None:
    """Append ``rows`` to a task's ``runs.csv``, numbered after its last ``run_id``, in
    its columns (``RUN_FIELDS``; a column a row lacks stays empty) and line endings; a
    new file gets the header and CRLF endings, as the published tables have."""
    if not csv_path.exists():
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        with open(csv_path, "w", newline="") as f:
            csv.DictWriter(f, RUN_FIELDS, lineterminator="\r\n").writeheader()
    with open(csv_path, newline="") as f:
        ending = "\r\n" if f.readline().endswith("\r\n") else "\n"
        f.seek(0)
        next_id = max((int(r["run_id"]) for r in csv.DictReader(f)), default=-1) + 1
    for row in rows:
        row["run_id"] = next_id
        next_id += 1
    with open(csv_path, "a", newline="") as f:
        writer = csv.DictWriter(f, RUN_FIELDS, restval="", lineterminator=ending)
        writer.writerows(rows)


def append_rows(csv_path: Path, run_dirs: list[Path], fields: dict[str, str]) -> list[dict]:
    """Append one :func:`run_row` per run folder to ``csv_path`` (a task's ``runs.csv``),
    ``fields`` filling the columns a run folder cannot tell (preset, variant, machine
    notes, ...), and the curves of the reporting runs to the ``curves.csv`` beside it."""
    unknown = set(fields) - set(RUN_FIELDS)
    if unknown:
        raise SystemExit(f"--set: unknown columns {sorted(unknown)}; columns are {RUN_FIELDS}")
    with open(csv_path, newline="") as f:
        known = {r["source_dir"] for r in csv.DictReader(f)}
    rows = []
    for run_dir in run_dirs:
        if str(run_dir) in known:
            raise SystemExit(f"{run_dir} is already a row of {csv_path}")
        row = run_row(run_dir)
        row["task"] = task_name(row.pop("_env"), int(row["max_steps"]))
        if row["task"] != csv_path.parent.name:
            raise SystemExit(f"{run_dir} is task {row['task']}, not {csv_path.parent.name}")
        row.update(fields)
        row["batch"] = row["batch"] or str(run_dir.parent)
        rows.append(row)
    write_rows(csv_path, rows)
    write_curves(csv_path, rows, [curve_points(run_dir) for run_dir in run_dirs])
    return rows


def write_curves(csv_path: Path, rows: list[dict], points: list[list[tuple]]) -> None:
    """Append the curve of each reporting run of ``rows`` (numbered by :func:`write_rows`;
    ``points[i]`` the (env steps, 100-episode mean) of ``rows[i]``) to the ``curves.csv``
    beside a task's ``runs.csv``, in that file's columns and line endings."""
    curves = csv_path.parent / "curves.csv"
    fields, ending = CURVE_FIELDS, "\r\n"  # a new file: CRLF, as the published tables
    if curves.exists():
        with open(curves, newline="") as f:
            header = f.readline()
        ending = "\r\n" if header.endswith("\r\n") else "\n"
        fields = next(csv.reader([header]))
    new = not curves.exists()
    with open(curves, "a", newline="") as f:
        writer = csv.DictWriter(f, fields, restval="", extrasaction="ignore", lineterminator=ending)
        if new:
            writer.writeheader()
        for row, run_points in zip(rows, points, strict=True):
            if row["seed_role"] != "reporting":
                continue
            for steps, avg in run_points:
                writer.writerow(
                    dict(
                        run_id=row["run_id"],
                        algo=row["algo"],
                        preset=row["preset"],
                        preset_file=row.get("preset_file", ""),
                        former_preset=row.get("former_preset", ""),
                        seed=row["seed"],
                        env_steps=steps,
                        avg100=avg,
                    )
                )


def curve_points(run_dir: Path, max_points: int = 120) -> list[tuple[int, float]]:
    """(env steps, 100-episode mean) of a run, thinned to at most ``max_points`` evenly
    spaced iterations (the last one always kept)."""
    with open(run_dir / "metrics.csv", newline="") as f:
        points = [
            (int(float(r["env_steps"])), round(_number(r["avg100"]), 1))
            for r in csv.DictReader(f)
            if not math.isnan(_number(r["avg100"]))
        ]
    return thin_points(points, max_points)


def thin_points(points: list[tuple], max_points: int = 120) -> list[tuple]:
    """At most ``max_points`` evenly spaced entries of ``points``, the last always kept."""
    if len(points) <= max_points:
        return points
    step = (len(points) - 1) / (max_points - 1)
    return [points[round(i * step)] for i in range(max_points)]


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


def solve_steps(run: dict) -> float:
    """Env steps to solve, ``inf`` when the run never solved (slower than every solve)."""
    return math.inf if run["solved_row"] is None else run["solved_row"]["env_steps"]


def sign_test_p(wins: int, losses: int) -> float:
    """Two-sided exact sign test of ``wins`` against ``losses`` (ties left out)."""
    n, k = wins + losses, min(wins, losses)
    if n == 0:
        return 1.0
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n)


def paired_lines(groups: dict, pairs: list[str]) -> list[str]:
    """Per ``A:B``, over the seeds both ran: solves, who solved first, the sign test, and
    the medians with unsolved seeds counted as slowest (``inf``), and their ratio."""
    lines = [
        "| A vs B | paired seeds | A solved | B solved | A first | B first | tied | "
        "sign test p | median env steps A | median B | A / B |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for pair in pairs:
        a, b = pair.split(":")
        if a not in groups or b not in groups:
            raise SystemExit(f"--paired {pair!r}: labels are {sorted(groups)}")
        by_seed = {r["config"]["seed"]: solve_steps(r) for r in groups[b]}
        steps = [
            (solve_steps(r), by_seed[r["config"]["seed"]])
            for r in groups[a]
            if r["config"]["seed"] in by_seed
        ]
        if not steps:
            raise SystemExit(f"--paired {pair!r}: no seed ran under both labels")
        first_a = sum(x < y for x, y in steps)
        first_b = sum(y < x for x, y in steps)
        med_a = statistics.median(x for x, _ in steps)
        med_b = statistics.median(y for _, y in steps)

        def f(x):
            return "unsolved" if math.isinf(x) else f"{x:,.0f}"

        ratio = med_a / med_b if math.isfinite(med_a) and math.isfinite(med_b) else math.nan
        lines.append(
            f"| {a} vs {b} | {len(steps)} | {sum(math.isfinite(x) for x, _ in steps)} | "
            f"{sum(math.isfinite(y) for _, y in steps)} | {first_a} | {first_b} | "
            f"{len(steps) - first_a - first_b} | {sign_test_p(first_a, first_b):.3g} | "
            f"{f(med_a)} | {f(med_b)} | {'-' if math.isnan(ratio) else f'{ratio:.2f}x'} |"
        )
    return lines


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


def mean_at(rows: list[dict], budget: float) -> float:
    """The 100-episode mean at the last iteration within ``budget`` env steps; NaN when the
    run has not reached ``budget`` (or ``budget`` lies before its first iteration)."""
    if not rows or rows[-1]["env_steps"] < budget:
        return math.nan
    within = [r for r in rows if r["env_steps"] <= budget]
    return within[-1]["avg100"] if within else math.nan


def budget_lines(groups: dict, budgets: list[float]) -> list[str]:
    """Per budget: each label's 100-episode mean at it, per seed ("-": not reached yet),
    and the label whose mean over its seeds there is highest, once every label has a seed
    there ("-" before)."""
    head = "| budget (env steps) | " + " | ".join(groups) + " | highest |"
    lines = [head, "|---|" + "---|" * (len(groups) + 1)]
    for budget in budgets:
        cells, means = [], {}
        for label, runs in groups.items():
            values = [mean_at(r["rows"], budget) for r in runs]
            reached = [v for v in values if not math.isnan(v)]
            if reached:
                means[label] = statistics.mean(reached)
            cells.append(" / ".join("-" if math.isnan(v) else f"{v:.0f}" for v in values))
        complete = len(means) == len(groups)
        best = max(means, key=means.get) if complete else "- (not every label reached it)"
        lines.append(f"| {budget:,.0f} | " + " | ".join(cells) + f" | {best} |")
    return lines


def greedy_lines(groups: dict, threshold: float, window: int = 1) -> list[str]:
    """Runs with greedy evaluations (``train --eval-every``): per seed, the env steps and
    wall seconds of the first evaluation where the mean of the last ``window``
    evaluations reaches ``threshold``, the share of the single evaluations from there on
    that reach it, and the last greedy mean."""
    level = f"greedy mean of {window} evaluations" if window > 1 else "greedy mean"
    lines = [
        f"| runs | seeds | {level} >= {threshold:g} at env steps (per seed) | wall s there | "
        f"later evaluations >= {threshold:g} | last greedy mean |",
        "|---|---|---|---|---|---|",
    ]
    for label, runs in groups.items():
        cells = {"steps": [], "secs": [], "share": [], "last": []}
        for run in runs:
            evals = [r for r in run["rows"] if not math.isnan(r.get("greedy_mean", math.nan))]
            if not evals:
                continue
            means = [
                statistics.fmean(r["greedy_mean"] for r in evals[k + 1 - window : k + 1])
                for k in range(window - 1, len(evals))
            ]
            hit = next((k + window - 1 for k, m in enumerate(means) if m >= threshold), None)
            later = [] if hit is None else evals[hit + 1 :]
            cells["steps"].append("-" if hit is None else f"{evals[hit]['env_steps']:,.0f}")
            cells["secs"].append("-" if hit is None else f"{evals[hit]['seconds']:.0f}")
            share = sum(r["greedy_mean"] >= threshold for r in later)
            cells["share"].append("-" if hit is None else f"{share}/{len(later)}")
            cells["last"].append(f"{evals[-1]['greedy_mean']:.0f}")
        if cells["steps"]:
            seeds = ",".join(str(r["config"]["seed"]) for r in runs)
            lines.append(
                f"| {label} | {seeds} | " + " | ".join(" / ".join(v) for v in cells.values()) + " |"
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--out", required=True, help="folder for runs.md and runs.png")
    parser.add_argument(
        "--runs",
        nargs="+",
        required=True,
        help="LABEL=GLOB of run folders (a repeated LABEL adds to its group)",
    )
    parser.add_argument(
        "--thresholds",
        default="",
        help="comma-separated 100-episode-mean levels: adds env steps to reach each",
    )
    parser.add_argument(
        "--budgets",
        default="",
        help="comma-separated env-step budgets (e.g. 2e6,4e6,8e6,16e6): adds each label's "
        "100-episode mean at every budget its runs reached, and the highest label there",
    )
    parser.add_argument(
        "--greedy",
        type=float,
        default=None,
        help="level for runs with greedy evaluations (train --eval-every): adds when their "
        "greedy mean first reached it",
    )
    parser.add_argument(
        "--greedy-window",
        type=int,
        default=1,
        help="with --greedy: the level is reached when the mean of this many consecutive "
        "evaluations reaches it (default 1)",
    )
    parser.add_argument(
        "--paired",
        nargs="+",
        default=[],
        metavar="A:B",
        help="label pairs compared seed by seed: who solved first, sign test, medians",
    )
    parser.add_argument(
        "--append-csv",
        type=Path,
        default=None,
        metavar="RUNS_CSV",
        help="also append every run of --runs as a row of this runs.csv "
        "(benchmarks/results/<task>/runs.csv) and its curve to the curves.csv beside it",
    )
    parser.add_argument(
        "--set",
        nargs="+",
        default=[],
        metavar="COLUMN=VALUE",
        help="with --append-csv: columns the run folders cannot tell (preset, variant, "
        "collection, seed_role, machine_shared, machine_note, batch, flags)",
    )
    args = parser.parse_args()
    groups = {}
    for spec in args.runs:
        label, pattern = spec.split("=", 1)
        dirs = sorted(Path(p) for p in glob.glob(pattern) if (Path(p) / "metrics.csv").exists())
        if not dirs:
            raise SystemExit(f"no run folders match {pattern!r}")
        groups.setdefault(label, []).extend(load_run(d) for d in dirs)  # a label may repeat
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
    if args.budgets:
        try:
            budgets = [float(b) for b in args.budgets.split(",")]
        except ValueError:
            raise SystemExit(
                f"--budgets takes comma-separated numbers, got {args.budgets!r}"
            ) from None
        if not all(b > 0 and math.isfinite(b) for b in budgets):
            raise SystemExit(f"--budgets must be positive and finite, got {args.budgets!r}")
        lines += [""] + budget_lines(groups, budgets)
    if args.paired:
        lines += [""] + paired_lines(groups, args.paired)
    if args.greedy is not None:
        lines += [""] + greedy_lines(groups, args.greedy, args.greedy_window)
    (out / "runs.md").write_text("\n".join(lines) + "\n")
    write_figure(args.env, groups, out / "runs.png")
    print("\n".join(lines))
    if args.append_csv is not None:
        fields = dict(item.split("=", 1) for item in args.set)
        rows = append_rows(
            args.append_csv, [Path(r["dir"]) for g in groups.values() for r in g], fields
        )
        print(f"appended {len(rows)} rows to {args.append_csv}")


if __name__ == "__main__":
    main()
