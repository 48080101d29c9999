"""Tables and figures of the published runs, from ``benchmarks/results/<task>/runs.csv``.

    python benchmarks/summarize_results.py              # every task README, docs/results.md, figures
    python benchmarks/summarize_results.py --headline   # print the README's results tables

Reads only the ``runs.csv`` files (one row per run) and ``curves.csv`` files (the
100-episode mean of the reporting runs, thinned) under ``--results``, and writes:

- ``<task>/README.md``: per algorithm, preset and variant, a table over the reporting
  seeds (none used to tune anything), then the same per batch (the runs of one folder,
  one machine), then the tuning-seed runs, labelled as such;
- ``<task>/solve.png``: env steps to solve per run of the headline groups (reporting
  seeds; unsolved runs drawn at the right edge), or their best 100-episode mean where no
  run solved;
- ``<task>/curves.png``: median and min-max band of the 100-episode mean over the
  reporting seeds of the headline groups, over env steps;
- ``docs/results.md``: every task's tables, each naming its seed sets.

Medians to solve count an unsolved run as slower than every solve: a median that falls
on an unsolved run reads "unsolved".
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
ALGO_ORDER = ["lem", "cbem", "trpo", "ppo", "reinforce", "dqn", "sb3-ppo"]
ALGO_NAME = {
    "lem": "LEM",
    "cbem": "CBEM",
    "trpo": "TRPO",
    "ppo": "PPO",
    "reinforce": "REINFORCE",
    "dqn": "DQN",
    "sb3-ppo": "PPO (stable-baselines3)",
}
TASK_ORDER = [
    "cartpole",
    "lunarlander",
    "lunarlander-t200",
    "bipedalwalker-t200",
    "bipedalwalker-continuous-t200",
    "pendulum",
    "lunarlander-continuous-t200",
    "hopper",
    "halfcheetah",
    "bipedalwalker-continuous",
]
TASK_TITLE = {
    "cartpole": "CartPole-v0, T = 200 (the paper's)",
    "lunarlander": "LunarLander-v3, T = 1000 (gymnasium's limit)",
    "lunarlander-t200": "LunarLander-v3, T = 200 (the paper's)",
    "bipedalwalker-t200": "BipedalWalker-v3, 81 joint actions, T = 200",
    "bipedalwalker-continuous-t200": "BipedalWalker-v3, native torques, T = 200",
    "bipedalwalker-continuous": "BipedalWalker-v3, native torques (T = 1600, gymnasium's limit)",
    "pendulum": "Pendulum-v1 (T = 200, gymnasium's limit)",
    "lunarlander-continuous-t200": "LunarLanderContinuous-v3, T = 200",
    "hopper": "Hopper-v5 (T = 1000, gymnasium's limit)",
    "halfcheetah": "HalfCheetah-v5 (T = 1000, gymnasium's limit)",
}
# Per task, the group (preset, variant, collection) of each algorithm that the headline
# table, the figures and docs/results.md lead with; PPO's is the reference.
HEADLINE = {
    "cartpole": {
        "lem": ("default", "", "sync"),
        "cbem": ("default", "", "sync"),
        "trpo": ("paper", "", "sync"),
        "ppo": ("default", "", "sync"),
    },
    "lunarlander": {a: ("default", "", "sync") for a in ("lem", "cbem", "trpo", "ppo")},
    "lunarlander-t200": {
        "lem": ("gae", "", "sync"),
        "cbem": ("optuna", "", "sync"),
        "trpo": ("optuna", "", "sync"),
        "ppo": ("default", "", "sync"),
    },
    "bipedalwalker-t200": {
        "lem": ("default", "", "sync"),
        "cbem": ("default", "", "sync"),
        "trpo": ("paper", "", "sync"),
        "ppo": ("paper", "", "sync"),
    },
    "bipedalwalker-continuous-t200": {
        a: ("default", "", "sync") for a in ("lem", "cbem", "trpo", "ppo")
    },
    "pendulum": {a: ("default", "", "sync") for a in ("lem", "cbem", "trpo", "ppo")},
    "lunarlander-continuous-t200": {
        "lem": ("default", "gae", "sync"),
        "cbem": ("default", "", "sync"),
        "trpo": ("default", "", "sync"),
        "ppo": ("default", "", "sync"),
    },
    "hopper": {"lem": ("default", "", "sync"), "ppo": ("default", "", "sync")},
    "halfcheetah": {"lem": ("default", "", "sync"), "ppo": ("default", "", "sync")},
    "bipedalwalker-continuous": {"lem": ("default", "", "sync")},
}
# stable-baselines3's PPO with rl-baselines3-zoo's settings for the task (its group key).
TUNED_PPO = ("sb3-ppo", "", "rl-baselines3-zoo settings", "sync")
# Tasks without a solve threshold, compared at their budget by the last 100-episode mean:
# per task, the groups (algorithm, preset, variant, collection) of the budget table, the
# last one the reference that the others are measured against.
BUDGET_HEADLINE = {
    "bipedalwalker-t200": [
        ("lem", "default", "", "sync"),
        ("cbem", "default", "", "sync"),
        ("trpo", "paper", "", "sync"),
        ("ppo", "paper", "", "sync"),
    ],
    "hopper": [("lem", "default", "", "sync"), ("ppo", "default", "", "sync"), TUNED_PPO],
    "halfcheetah": [("lem", "default", "", "sync"), ("ppo", "default", "", "sync"), TUNED_PPO],
    "bipedalwalker-continuous": [("lem", "default", "", "sync"), TUNED_PPO],
}

INT_FIELDS = (
    "run_id",
    "seed",
    "env_steps_to_solve",
    "env_steps_total",
    "budget_env_steps",
    "max_steps",
)
FLOAT_FIELDS = ("seconds_to_solve", "best_avg100", "last_avg100", "seconds_total")


# --------------------------------------------------------------------------- reading


def read_runs(path: Path) -> list[dict]:
    """The rows of one ``runs.csv``: numbers parsed (an empty cell -> ``None``),
    ``solved`` a bool."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for key in INT_FIELDS:
            row[key] = int(row[key]) if row.get(key) not in (None, "") else None
        for key in FLOAT_FIELDS:
            row[key] = float(row[key]) if row.get(key) not in (None, "") else None
        row["solved"] = row["solved"] == "true"
        for key in ("preset", "variant", "collection", "batch", "seed_role"):
            row[key] = row.get(key) or ""
    return rows


def read_curves(path: Path) -> dict[int, list[tuple[float, float]]]:
    """run_id -> [(env steps, 100-episode mean)] from one ``curves.csv``."""
    curves: dict[int, list[tuple[float, float]]] = defaultdict(list)
    if not path.exists():
        return curves
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            curves[int(row["run_id"])].append((float(row["env_steps"]), float(row["avg100"])))
    return curves


def load_tasks(results: Path) -> dict[str, list[dict]]:
    """task -> rows, for every ``<task>/runs.csv`` under ``results`` whose folder is a
    task (a study's folder, e.g. ``cbem-stalls/``, keeps its own hand-written README)."""
    from torchrl_em.envs.make import ENVS

    tasks = {
        p.parent.name: read_runs(p)
        for p in sorted(results.glob("*/runs.csv"))
        if p.parent.name in ENVS
    }
    order = {t: i for i, t in enumerate(TASK_ORDER)}
    return dict(sorted(tasks.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])))


# --------------------------------------------------------------------------- numbers


def seed_ranges(seeds) -> str:
    """``[0, 1, 2, 5, 7, 8]`` -> ``"0-2, 5, 7-8"`` (distinct seeds, sorted)."""
    out, run = [], []
    for s in sorted(set(seeds)):
        if run and s == run[-1] + 1:
            run.append(s)
            continue
        if run:
            out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
        run = [s]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ", ".join(out)


def solve_median(rows: list[dict], field: str) -> float | None:
    """Median of ``field`` over the runs, an unsolved run counted as ``inf`` (slower than
    every solve); ``None`` when a solved run lacks the value or there is no run."""
    values = []
    for row in rows:
        if not row["solved"]:
            values.append(math.inf)
        elif row[field] is None:
            return None
        else:
            values.append(row[field])
    return statistics.median(values) if values else None


def group_key(row: dict) -> tuple[str, str, str, str]:
    return (row["algo"], row["preset"], row["variant"], row["collection"])


def _group_fields(key: tuple) -> dict:
    """The named fields of a :func:`group_key` (its first four entries)."""
    return dict(algo=key[0], preset=key[1], variant=key[2], collection=key[3])


def _key_order(key):
    algo = key[0]
    return (ALGO_ORDER.index(algo) if algo in ALGO_ORDER else len(ALGO_ORDER), key)


def summarize(rows: list[dict], by_batch: bool = False) -> list[dict]:
    """One summary per (algorithm, preset, variant, collection) -- and batch, with
    ``by_batch`` -- over ``rows``: runs, distinct seeds, solved, the solve medians, and the
    median (min-max) of the best and last 100-episode means."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        key = group_key(row) + ((row["batch"],) if by_batch else ())
        groups[key].append(row)
    out = []
    for key in sorted(groups, key=_key_order):
        runs = groups[key]
        best = [r["best_avg100"] for r in runs if r["best_avg100"] is not None]
        last = [r["last_avg100"] for r in runs if r["last_avg100"] is not None]
        totals = [r["env_steps_total"] for r in runs if r["env_steps_total"] is not None]
        out.append(
            dict(
                **_group_fields(key),
                batch=key[4] if by_batch else "",
                runs=len(runs),
                seeds=sorted({r["seed"] for r in runs}),
                solved=sum(r["solved"] for r in runs),
                steps=solve_median(runs, "env_steps_to_solve"),
                seconds=solve_median(runs, "seconds_to_solve"),
                best=(statistics.median(best), min(best), max(best)) if best else None,
                last=(statistics.median(last), min(last), max(last)) if last else None,
                max_env_steps=max(totals) if totals else None,
                shared=sorted({r.get("machine_shared") or "unknown" for r in runs}),
                cpus=sorted({r.get("cpu") or "" for r in runs} - {""}),
            )
        )
    return out


def pick_per_seed(rows: list[dict]) -> dict[int, dict]:
    """seed -> one run among ``rows``: where a seed ran more than once, the run from the
    batch holding the most seeds of ``rows`` (ties: the later start, then file order)."""
    count: dict[str, set] = defaultdict(set)
    for row in rows:
        count[row["batch"]].add(row["seed"])
    out: dict[int, dict] = {}
    for row in rows:
        old = out.get(row["seed"])
        rank = (len(count[row["batch"]]), row.get("started") or "")
        if old is None or rank >= (len(count[old["batch"]]), old.get("started") or ""):
            out[row["seed"]] = row
    return out


def _fmt_steps(x: float | None) -> str:
    if x is None:
        return "-"
    return "unsolved" if math.isinf(x) else f"{x:,.0f}"


def _fmt_seconds(x: float | None) -> str:
    if x is None:
        return "-"
    return "unsolved" if math.isinf(x) else f"{x:,.0f}"


def _fmt_mean(t) -> str:
    return "-" if t is None else f"{t[0]:.0f} ({t[1]:.0f} to {t[2]:.0f})"


def _label(s: dict) -> str:
    text = f"`{s['preset']}`" if s["preset"] else "(no preset)"
    if s["variant"]:
        text += f" + {s['variant']}"
    if s["collection"] == "async":
        text += ", async collection"
    return text


# --------------------------------------------------------------------------- tables


def summary_table(summaries: list[dict], by_batch: bool = False) -> str:
    head = ["algorithm", "preset (+ variant)"] + (
        ["batch (folder it came from)"] if by_batch else []
    )
    head += [
        "seeds",
        "runs",
        "solved",
        "median env steps to solve",
        "median wall s to solve",
        "best 100-ep. mean: median (range)",
        "last 100-ep. mean: median (range)",
        "most env steps run",
        "machine shared",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for s in summaries:
        cells = [ALGO_NAME.get(s["algo"], s["algo"]), _label(s)]
        if by_batch:
            cells.append(s["batch"])
        cells += [
            seed_ranges(s["seeds"]),
            str(s["runs"]),
            f"{s['solved']}/{s['runs']}",
            _fmt_steps(s["steps"]),
            _fmt_seconds(s["seconds"]),
            _fmt_mean(s["best"]),
            _fmt_mean(s["last"]),
            "-" if s["max_env_steps"] is None else f"{s['max_env_steps']:,}",
            ", ".join(s["shared"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def headline_rows(task: str, rows: list[dict]) -> list[dict]:
    """Per algorithm of ``HEADLINE[task]``: one reporting run per seed (:func:`pick_per_seed`)
    and its median env steps to solve against PPO's over the seeds both ran, PPO's run of
    a seed taken from the same batch where it ran there."""
    picks = HEADLINE.get(task, {})
    report = [r for r in rows if r["seed_role"] == "reporting"]

    def group(algo):
        preset, variant, collection = picks[algo]
        return [r for r in report if group_key(r) == (algo, preset, variant, collection)]

    ppo_rows = group("ppo") if "ppo" in picks else []
    ppo = pick_per_seed(ppo_rows)
    ppo_in = {(r["batch"], r["seed"]): r for r in ppo_rows}
    out = []
    for algo in sorted(picks, key=lambda a: ALGO_ORDER.index(a)):
        runs = pick_per_seed(group(algo))
        if not runs:
            continue
        chosen = list(runs.values())
        paired = sorted(set(runs) & set(ppo))
        a = solve_median([runs[s] for s in paired], "env_steps_to_solve") if paired else None
        b = (
            solve_median(
                [ppo_in.get((runs[s]["batch"], s), ppo[s]) for s in paired], "env_steps_to_solve"
            )
            if paired
            else None
        )
        best = [r["best_avg100"] for r in chosen if r["best_avg100"] is not None]
        out.append(
            dict(
                algo=algo,
                preset=picks[algo][0],
                variant=picks[algo][1],
                collection=picks[algo][2],
                seeds=sorted(runs),
                solved=sum(r["solved"] for r in chosen),
                steps=solve_median(chosen, "env_steps_to_solve"),
                seconds=solve_median(chosen, "seconds_to_solve"),
                best=statistics.median(best) if best else None,
                vs_ppo=(a, b),
                paired=paired,
            )
        )
    return out


def vs_ppo_text(h: dict) -> str:
    """``0.66x (seeds)``; where a median is unsolved, which one."""
    if h["algo"] == "ppo":
        return "reference"
    a, b = h["vs_ppo"]
    if a is None or b is None:
        return "-"
    seeds = seed_ranges(h["paired"])
    if math.isinf(a) and math.isinf(b):
        return f"both medians unsolved ({seeds})"
    if math.isinf(b):
        return f"PPO's median unsolved ({seeds})"
    if math.isinf(a):
        return f"median unsolved, PPO's {b:,.0f} ({seeds})"
    return f"{a / b:.2f}x ({seeds})"


def headline_table(results: Path = RESULTS) -> str:
    """The README's results table of the tasks with a solve threshold: task x algorithm
    over reporting seeds (out of sample; one run per seed, :func:`pick_per_seed`), seeds
    solved, median env steps and wall seconds to solve, and the median env steps against
    PPO's over the seeds both ran. The tasks of ``BUDGET_HEADLINE`` are in
    :func:`budget_table` instead."""
    lines = [
        "| task | algorithm | preset | reporting seeds | solved | median env steps to solve "
        "| median wall s to solve | median best 100-ep. mean | env steps vs PPO (paired seeds) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for task, rows in load_tasks(results).items():
        if task in BUDGET_HEADLINE:
            continue
        for h in headline_rows(task, rows):
            ratio = vs_ppo_text(h)
            lines.append(
                f"| {task} | {ALGO_NAME[h['algo']]} | {_label(h)} | {seed_ranges(h['seeds'])} | "
                f"{h['solved']}/{len(h['seeds'])} | {_fmt_steps(h['steps'])} | "
                f"{_fmt_seconds(h['seconds'])} | "
                f"{'-' if h['best'] is None else format(h['best'], '.0f')} | {ratio} |"
            )
    return "\n".join(lines)


def budget_rows(task: str, rows: list[dict]) -> list[dict]:
    """Per group of ``BUDGET_HEADLINE[task]`` with reporting runs: one run per seed
    (:func:`pick_per_seed`), their last 100-episode means, and the mean over the seeds the
    group shares with the reference (the last group) against the reference's there."""
    report = [r for r in rows if r["seed_role"] == "reporting"]
    keys = BUDGET_HEADLINE.get(task, [])
    per_group = {key: pick_per_seed([r for r in report if group_key(r) == key]) for key in keys}
    reference = per_group.get(keys[-1], {}) if keys else {}
    out = []
    for key in keys:
        runs = per_group[key]
        if not runs:
            continue
        seeds = sorted(s for s in runs if runs[s]["last_avg100"] is not None)
        paired = [s for s in seeds if s in reference and reference[s]["last_avg100"] is not None]
        budgets = [r["budget_env_steps"] or r["env_steps_total"] for r in runs.values()]
        out.append(
            dict(
                **_group_fields(key),
                seeds=seeds,
                last=[runs[s]["last_avg100"] for s in seeds],
                budget=max((b for b in budgets if b), default=None),
                paired=paired,
                mean_paired=(
                    statistics.mean(runs[s]["last_avg100"] for s in paired) if paired else None
                ),
                reference_paired=(
                    statistics.mean(reference[s]["last_avg100"] for s in paired) if paired else None
                ),
                is_reference=key == keys[-1],
            )
        )
    return out


def vs_reference_text(b: dict) -> str:
    """``-15% (0-1)`` against the reference's mean over the paired seeds (a difference,
    ``+12.3``, where the reference's mean is not positive)."""
    if b["is_reference"]:
        return "reference"
    if not b["paired"]:
        return "-"
    a, ref = b["mean_paired"], b["reference_paired"]
    seeds = seed_ranges(b["paired"])
    if ref > 0:
        return f"{100 * (a / ref - 1):+.0f}% ({seeds})"
    return f"{a - ref:+.1f} ({seeds})"


def _fmt_budget(steps: int | None) -> str:
    if not steps:
        return "-"
    return f"{round(steps / 1e6, 1):g}M" if steps >= 1e6 else f"{steps:,}"


def budget_table(results: Path = RESULTS) -> str:
    """The README's table of the tasks without a solve threshold (``BUDGET_HEADLINE``):
    per task and group, the last 100-episode mean of each reporting seed at the budget,
    their mean, and the mean over the seeds shared with the task's reference (the tuned
    PPO where one ran) against the reference's on those seeds."""
    lines = [
        "| task | budget (env steps) | algorithm | preset | reporting seeds | last 100-ep. mean "
        "per seed | mean | vs the reference (paired seeds) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    tasks = load_tasks(results)
    for task in BUDGET_HEADLINE:
        for b in budget_rows(task, tasks.get(task, [])):
            per_seed = " / ".join(f"{x:,.0f}" for x in b["last"])
            lines.append(
                f"| {task} | {_fmt_budget(b['budget'])} | {ALGO_NAME[b['algo']]} | {_label(b)} "
                f"| {seed_ranges(b['seeds'])} | {per_seed} | {statistics.mean(b['last']):,.0f} "
                f"| {vs_reference_text(b)} |"
            )
    return "\n".join(lines)


def task_readme(task: str, rows: list[dict], figures: list[str]) -> str:
    report = [r for r in rows if r["seed_role"] == "reporting"]
    tuning = [r for r in rows if r["seed_role"] == "tuning"]
    title = TASK_TITLE.get(task, task)
    parts = [
        f"# {title}",
        "",
        "Generated by `benchmarks/summarize_results.py` from [runs.csv](runs.csv) (one row "
        "per run) and [curves.csv](curves.csv); do not edit by hand. `source_dir` in runs.csv "
        "names the run folder each row came from (the raw files are in git history).",
        "",
        f"{len(rows)} runs: {len(report)} on reporting seeds (none used to tune anything), "
        f"{len(tuning)} on tuning seeds. Medians to solve count an unsolved run as slower "
        'than every solve ("unsolved" where the median falls on one). Wall seconds depend '
        "on the machine and its load: see the `machine shared` column and `machine_note` in "
        "runs.csv.",
    ]
    for name in figures:
        parts += ["", f"![{name}]({name})"]
    if report:
        parts += [
            "",
            "## Reporting seeds",
            "",
            summary_table(summarize(report)),
            "",
            "### Per batch (the runs of one folder, side by side on one machine)",
            "",
            summary_table(summarize(report, by_batch=True), by_batch=True),
        ]
    if tuning:
        parts += [
            "",
            "## Tuning seeds (in sample: these seeds chose the settings)",
            "",
            summary_table(summarize(tuning, by_batch=True), by_batch=True),
        ]
    return "\n".join(parts) + "\n"


def results_md(tasks: dict[str, list[dict]], results: Path = RESULTS) -> str:
    rel = Path("..") / results.relative_to(ROOT) if results.is_relative_to(ROOT) else results
    parts = [
        "# Results",
        "",
        "Generated by `python benchmarks/summarize_results.py` from "
        "`benchmarks/results/<task>/runs.csv`; do not edit by hand. Each table names its "
        "seed sets: reporting seeds were used to tune nothing; tuning seeds (1000 and up, "
        "and seeds 0-4 for the CartPole `tuned` LEM and CBEM presets) chose the settings "
        "and are summarised per task in its README. A solve is a 100-episode mean of at "
        "least the task's threshold; medians to solve count an unsolved run as slower than "
        "every solve.",
        "",
        "## Headline: each algorithm's leading preset against PPO (reporting seeds)",
        "",
        "One run per seed: where a seed ran more than once with the same settings, the run "
        "from the batch (folder, machine) holding the most seeds of that preset. The ratio "
        "to PPO compares the medians over the seeds both ran, PPO's run of a seed taken from "
        "the same batch where it ran there.",
        "",
        headline_table(results),
        "",
        "## At a fixed budget: the tasks without a solve threshold (reporting seeds)",
        "",
        "The last 100-episode mean of each reporting seed at the budget (one run per seed, as "
        "above); the last column compares the mean over the seeds a row shares with the "
        "task's reference (its last row: the tuned PPO where one ran) with the reference's "
        "mean on those seeds.",
        "",
        budget_table(results),
    ]
    for task, rows in tasks.items():
        report = [r for r in rows if r["seed_role"] == "reporting"]
        parts += [
            "",
            f"## {TASK_TITLE.get(task, task)}",
            "",
            f"Task `{task}`: {len(rows)} runs ({len(report)} on reporting seeds); "
            f"per batch and tuning runs: [{task}/README.md]({rel}/{task}/README.md).",
        ]
        for name in ("curves.png", "solve.png"):
            if (results / task / name).exists():
                parts += ["", f"![{task} {name}]({rel}/{task}/{name})"]
        if report:
            parts += ["", summary_table(summarize(report))]
    return "\n".join(parts) + "\n"


# --------------------------------------------------------------------------- figures


def _headline_groups(task: str, rows: list[dict]) -> list[tuple[str, list[dict]]]:
    picks = HEADLINE.get(task, {})
    out = []
    for algo in sorted(picks, key=lambda a: ALGO_ORDER.index(a)):
        key = (algo,) + picks[algo]
        runs = list(
            pick_per_seed(
                [r for r in rows if r["seed_role"] == "reporting" and group_key(r) == key]
            ).values()
        )
        if runs:
            label = f"{ALGO_NAME[algo]} {picks[algo][0]}" + (
                f" + {picks[algo][1]}" if picks[algo][1] else ""
            )
            out.append((label, runs))
    return out


def solve_figure(task: str, rows: list[dict], path: Path) -> bool:
    """Strip plot of env steps to solve per headline group, one run per seed
    (:func:`pick_per_seed`; best 100-episode mean where no run solved). False when there
    is nothing to draw."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _headline_groups(task, rows)
    if not groups:
        return False
    any_solved = any(r["solved"] for _, runs in groups for r in runs)
    fig, ax = plt.subplots(figsize=(6, 0.5 + 0.45 * len(groups)), dpi=80)
    solves = [r["env_steps_to_solve"] for _, runs in groups for r in runs if r["solved"]]
    right = 1.1 * max(solves, default=0)
    for i, (_, runs) in enumerate(groups):
        jitter = [(k % 5 - 2) * 0.06 for k in range(len(runs))]
        if any_solved:
            xs = [r["env_steps_to_solve"] for r in runs if r["solved"]]
            ax.scatter(xs, [i + j for j, r in zip(jitter, runs, strict=True) if r["solved"]], s=14)
            miss = [i + j for j, r in zip(jitter, runs, strict=True) if not r["solved"]]
            ax.scatter([right] * len(miss), miss, marker="x", color="grey", s=14)
        else:
            xs = [r["best_avg100"] for r in runs if r["best_avg100"] is not None]
            ax.scatter(
                xs,
                [i + j for j, r in zip(jitter, runs, strict=True) if r["best_avg100"] is not None],
                s=14,
            )
    ax.set_yticks(range(len(groups)), [g[0] for g in groups], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel(
        "env steps to solve (x at right: unsolved)"
        if any_solved
        else "best 100-episode mean (no run solved)",
        fontsize=8,
    )
    ax.tick_params(axis="x", labelsize=7)
    ax.set_title(f"{task}: reporting seeds", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


def curves_figure(task: str, rows: list[dict], curves: dict, path: Path) -> bool:
    """Median and min-max band of the 100-episode mean over the reporting seeds of each
    headline group (one run per seed, :func:`pick_per_seed`), on a common env-steps grid;
    a run stopped at its solve point leaves the band there. False when there is nothing
    to draw."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups = [
        (label, [curves[r["run_id"]] for r in runs if curves.get(r["run_id"])])
        for label, runs in _headline_groups(task, rows)
    ]
    groups = [(label, cs) for label, cs in groups if cs]
    if not groups:
        return False
    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=80)
    for label, cs in groups:
        end = max(c[-1][0] for c in cs)
        grid = np.linspace(min(c[0][0] for c in cs), end, 120)
        values = np.full((len(cs), grid.size), np.nan)
        for k, c in enumerate(cs):
            x, y = np.array(c).T
            inside = (grid >= x[0]) & (grid <= x[-1])
            values[k, inside] = np.interp(grid[inside], x, y)
        seen = ~np.isnan(values).all(axis=0)
        med = np.nanmedian(values[:, seen], axis=0)
        (line,) = ax.plot(grid[seen], med, lw=1.2, label=f"{label} ({len(cs)} seeds)")
        ax.fill_between(
            grid[seen],
            np.nanmin(values[:, seen], axis=0),
            np.nanmax(values[:, seen], axis=0),
            color=line.get_color(),
            alpha=0.15,
        )
    ax.set_xlabel("env steps", fontsize=8)
    ax.set_ylabel("100-episode mean return", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.legend(fontsize=7)
    ax.set_title(
        f"{task}: median and range over reporting seeds\n(a run stopped at its solve leaves the band)",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


# --------------------------------------------------------------------------- main


def index_md(tasks: dict[str, list[dict]]) -> str:
    """``benchmarks/results/README.md``: what each task folder and the tuning table hold."""
    lines = [
        "# Published runs",
        "",
        "Generated by `benchmarks/summarize_results.py`; do not edit by hand. One folder per "
        "task (the env, and the episode limit T where it differs from gymnasium's own). Each "
        "holds `runs.csv` (one row per run: settings, seed and its role, solve point, best "
        "and last 100-episode mean, commit, CPU, whether the machine was shared, and "
        "`source_dir`, the run folder it came from, whose raw files are in git history), "
        "`curves.csv` (the 100-episode mean of the reporting runs over env steps, thinned), "
        "and the generated `README.md` and figures. All tasks: "
        "[docs/results.md](../../docs/results.md).",
        "",
        "| task | runs | reporting seeds | tuning-seed runs |",
        "|---|---|---|---|",
    ]
    for task, rows in tasks.items():
        report = [r for r in rows if r["seed_role"] == "reporting"]
        lines.append(
            f"| [{task}]({task}/README.md) | {len(rows)} | {seed_ranges(r['seed'] for r in report)} "
            f"| {len(rows) - len(report)} |"
        )
    lines += [
        "",
        "[tuning/trials.csv](tuning/trials.csv): every trial of the `torchrl-em tune` studies "
        "(study, trial, state, objective value, the preset a trial became, params and preset "
        "overrides as JSON, tuning seeds, budget, per-seed scores, commit, command).",
        "",
        "New runs are published as rows, not folders: `python benchmarks/report_runs.py ... "
        "--append-csv benchmarks/results/<task>/runs.csv --set preset=... machine_shared=...`, "
        "then `python benchmarks/summarize_results.py`.",
    ]
    return "\n".join(lines) + "\n"


def write_all(results: Path = RESULTS, docs: Path | None = ROOT / "docs") -> list[Path]:
    """Write every task README and figure under ``results`` and ``docs/results.md``."""
    written = []
    tasks = load_tasks(results)
    for task, rows in tasks.items():
        folder = results / task
        figures = []
        if curves_figure(task, rows, read_curves(folder / "curves.csv"), folder / "curves.png"):
            figures.append("curves.png")
        if solve_figure(task, rows, folder / "solve.png"):
            figures.append("solve.png")
        (folder / "README.md").write_text(task_readme(task, rows, figures))
        written += [folder / "README.md"] + [folder / f for f in figures]
    (results / "README.md").write_text(index_md(tasks))
    written.append(results / "README.md")
    if docs is not None:
        docs.mkdir(parents=True, exist_ok=True)
        (docs / "results.md").write_text(results_md(tasks, results))
        written.append(docs / "results.md")
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=RESULTS, help="folder of <task>/runs.csv")
    parser.add_argument("--docs", type=Path, default=ROOT / "docs", help="folder for results.md")
    parser.add_argument(
        "--headline",
        action="store_true",
        help="print the README's two results tables only (to solve; at a fixed budget)",
    )
    args = parser.parse_args()
    if args.headline:
        print(headline_table(args.results) + "\n\n" + budget_table(args.results))
        return
    for path in write_all(args.results, args.docs):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
