"""Why CBEM's CartPole runs stall: per-iteration diagnostics of whole runs, and variants.

``run`` trains CBEM (``preset("cbem", "cartpole", PRESET)``, ``stop_when_solved``) for each
seed through :func:`torchrl_em.training.train` and records, per iteration, what the
update returned (``kl``, ``step_fraction``, ``backtracks``, ``cg_residual``,
``grad_norm``, ``step_scale``, ``expected_improvement``, ``entropy``, ``return_std``,
``bq_weight_spread`` = ``max / min`` eigenvalue of ``C`` of eq. 9-12, the status) and
the repository's staleness: how many updates ago the stored episodes were completed
(``age_mean``, ``age_max``; with ``mu = capacity`` every update uses all of them). One
CSV per run (``<variant>-seed<S>.csv``) and one JSON line per run in ``runs.jsonl``;
seeds already in ``runs.jsonl`` are skipped, so a killed sweep resumes.

``--variant`` names a set of extra :class:`~torchrl_em.optimizers.CBEM` keywords
(:data:`VARIANTS`) given to every CBEM the run builds (options that the configuration
does not carry yet), or ``PPO`` settings for the side-by-side runs (``ppo-tuned``).

``summarize`` reads those CSVs and writes the thinned ``diagnostics.csv``, the figure
``diagnosis.png`` and, with ``--runs-csv``, result rows (one per run).

    python benchmarks/diagnose_cbem_stalls.py run --seeds 300,316 --out /tmp/stalls
    python benchmarks/diagnose_cbem_stalls.py summarize --out /tmp/stalls \\
        --dest benchmarks/results/cbem-stalls
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import functools
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from collections import deque
from pathlib import Path

#: Per-iteration fields kept from each metrics row.
FIELDS = [
    "iteration",
    "env_steps",
    "avg100",
    "mean_return",
    "episodes",
    "status",
    "kl",
    "step_fraction",
    "backtracks",
    "cg_residual",
    "grad_norm",
    "step_scale",
    "expected_improvement",
    "entropy",
    "return_mean",
    "return_std",
    "bq_weight_spread",
    "bq_signal_fraction",
    "entropy_weight",
    "fresh",
    "age_mean",
    "age_max",
    "seconds",
]

#: ``--variant`` -> extra CBEM keywords (``{}``: the preset as published).
VARIANTS: dict[str, dict] = {
    "preset": {},
    "reuse1": {"max_reuse": 1},
    "reuse2": {"max_reuse": 2},
    "reuse3": {"max_reuse": 3},
    "ent0.03": {"entropy_bonus": 0.03},
    "ent0.1": {"entropy_bonus": 0.1},
    "ent0.3": {"entropy_bonus": 0.3},
    "ent0.5-floor0.3": {"entropy_bonus": 0.5, "entropy_floor": 0.3},
    "ent1-floor0.3": {"entropy_bonus": 1.0, "entropy_floor": 0.3},
    "ent1-floor0.2": {"entropy_bonus": 1.0, "entropy_floor": 0.2},
    "ent1-floor0.15": {"entropy_bonus": 1.0, "entropy_floor": 0.15},
    "ent1-floor0.3-stall50": {
        "entropy_bonus": 1.0,
        "entropy_floor": 0.3,
        "entropy_patience": 50,
    },
    "ent1-floor0.3-gated": {
        "entropy_bonus": 1.0,
        "entropy_floor": 0.3,
        "entropy_gate": "below_best",
    },
    "ent0.3-floor0.15": {"entropy_bonus": 0.3, "entropy_floor": 0.15},
}


def parse_seeds(text: str) -> list[int]:
    seeds: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds.extend(range(int(lo), int(hi or lo) + 1))
    return seeds


@contextlib.contextmanager
def cbem_keywords(extra: dict):
    """Every CBEM that :mod:`torchrl_em.training.algorithms` builds gets ``extra``."""
    import torchrl_em.training.algorithms as algorithms

    original = algorithms.CBEM
    algorithms.CBEM = functools.partial(original, **extra) if extra else original
    try:
        yield
    finally:
        algorithms.CBEM = original


def commit() -> str:
    """The package's commit: ``$RUN_COMMIT`` (for a run from an exported tree) or git's."""
    if os.environ.get("RUN_COMMIT"):
        return os.environ["RUN_COMMIT"]
    with contextlib.suppress(Exception):
        return subprocess.check_output(
            ["git", "rev-parse", "--short", "HEAD"], text=True, cwd=Path(__file__).parent
        ).strip()
    return "unknown"


def cpu_name() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


#: Former preset names of the recommended CartPole presets -> their current ones.
RENAMED = {("cbem", "optuna-4seeds"): "default", ("ppo", "tuned"): "default"}


def make_config(algo: str, preset_name: str, seed: int | None = None):
    """``preset(algo, "cartpole", preset_name)`` with ``seed``; a former name
    (:data:`RENAMED`) is looked up under its current one if the old one is gone."""
    import dataclasses

    from torchrl_em.training import preset

    try:
        config = preset(algo, "cartpole", preset_name)
    except ValueError:
        if (algo, preset_name) not in RENAMED:
            raise
        config = preset(algo, "cartpole", RENAMED[(algo, preset_name)])
    return config if seed is None else dataclasses.replace(config, seed=seed)


def run_one(algo: str, preset_name: str, variant: str, seed: int, out: Path) -> dict:
    from torchrl_em import train

    config = make_config(algo, preset_name, seed)
    capacity = config.repository_capacity
    stored: deque[int] = deque(maxlen=capacity)  # iteration each stored episode ended in
    rows: list[dict] = []

    def callback(row: dict) -> None:
        stored.extend([row["iteration"]] * int(row["episodes"]))
        ages = [row["iteration"] - i for i in stored]
        kept = {k: row.get(k, math.nan) for k in FIELDS}
        kept["age_mean"] = statistics.fmean(ages) if ages else math.nan
        kept["age_max"] = max(ages) if ages else math.nan
        rows.append(kept)

    extra = VARIANTS.get(variant, {}) if algo == "cbem" else {}
    t0 = time.perf_counter()
    with cbem_keywords(extra):
        result = train(config, progress=False, stop_when_solved=True, callback=callback)
    wall = time.perf_counter() - t0
    path = out / f"{variant}-seed{seed}.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _fmt(v) for k, v in row.items()})
    solved = result.solved_at
    solve_row = next((r for r in rows if solved and r["iteration"] == solved["iteration"]), None)
    return {
        "algo": algo,
        "preset": preset_name,
        "variant": variant,
        "seed": seed,
        "solved": solved is not None,
        "env_steps_to_solve": solved["env_steps"] if solved else None,
        "seconds_to_solve": round(solve_row["seconds"], 2) if solve_row else None,
        "best_avg100": round(
            max((r["avg100"] for r in rows if r["avg100"] == r["avg100"]), default=math.nan), 2
        ),
        "iterations": len(rows),
        "env_steps": rows[-1]["env_steps"] if rows else 0,
        "wall_seconds": round(wall, 1),
        "commit": commit(),
        "cpu": cpu_name(),
        "machine_shared": True,
    }


def _fmt(value):
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    return value


def cmd_run(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = out / "runs.jsonl"
    done = set()
    if log.exists():
        for line in log.read_text().splitlines():
            r = json.loads(line)
            done.add((r["algo"], r["variant"], r["seed"]))
    if args.algo == "cbem" and args.variant not in VARIANTS:
        raise SystemExit(f"unknown variant {args.variant!r}; known: {sorted(VARIANTS)}")
    for seed in parse_seeds(args.seeds):
        if (args.algo, args.variant, seed) in done:
            continue
        record = run_one(args.algo, args.preset, args.variant, seed, out)
        record["seed_role"] = args.seed_role
        with log.open("a") as f:
            f.write(json.dumps(record) + "\n")
        print(json.dumps(record), flush=True)


def read_run(path: Path) -> list[dict]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for k, v in row.items():
            if k != "status":
                row[k] = float(v) if v != "" else math.nan
    return rows


def stall_summary(rows: list[dict], delta: float, *, last: int = 200, mu: int = 5) -> dict:
    """Means over the last ``last`` iterations of a run (the plateau of a stalled run; a
    solved run's last iterations before its solve), and the entropy (mean over 25
    iterations) at 10k, 20k and 30k env steps."""
    tail = rows[-last:]
    updates = [r for r in tail if r["status"] in ("accepted", "rejected")]

    def mean(key, rs=tail):
        vals = [r[key] for r in rs if r[key] == r[key]]
        return statistics.fmean(vals) if vals else math.nan

    return {
        "iterations": len(rows),
        "final_avg100": rows[-1]["avg100"],
        "entropy": mean("entropy"),
        "kl_over_delta": mean("kl", updates) / delta if updates else math.nan,
        "step_fraction": mean("step_fraction", updates),
        "backtracks": mean("backtracks", updates),
        "cg_residual": mean("cg_residual", updates),
        "weight_spread": statistics.median(
            [
                r["bq_weight_spread"]
                for r in updates
                if r["bq_weight_spread"] == r["bq_weight_spread"]
            ]
            or [math.nan]
        ),
        "return_std": mean("return_std"),
        "skipped_share": sum(r["status"] == "skipped_degenerate" for r in tail) / len(tail),
        "age_mean": mean("age_mean"),
        # each update uses mu stored episodes: updates steered by one episode, on average
        "uses_per_episode": mu * len(updates) / max(1.0, sum(r["episodes"] for r in tail)),
        "expected_improvement": mean("expected_improvement", updates),
        **{f"entropy_{k}k": _entropy_at(rows, 1000 * k) for k in (10, 20, 30)},
    }


def _entropy_at(rows: list[dict], env_steps: int) -> float:
    before = [r["entropy"] for r in rows if r["env_steps"] <= env_steps][-25:]
    vals = [v for v in before if v == v]
    reached = rows and rows[-1]["env_steps"] >= env_steps
    return statistics.fmean(vals) if vals and reached else math.nan


def cmd_summarize(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    src, dest = Path(args.out), Path(args.dest)
    dest.mkdir(parents=True, exist_ok=True)
    records = [json.loads(x) for x in (src / "runs.jsonl").read_text().splitlines()]
    records = [r for r in records if r["variant"] in args.variants.split(",")]
    config = make_config("cbem", args.preset)
    delta = config.cbem.delta
    thinned = []
    print(
        "| variant | seed | solved | iterations | final avg100 | entropy | KL/delta | "
        "step fraction | backtracks | CG residual | spread of C | return std | skipped | "
        "age | uses per episode | entropy at 10k / 20k / 30k steps |"
    )
    print("|" + "---|" * 16)
    runs = []
    for r in records:
        if r["algo"] != "cbem":
            continue
        rows = read_run(src / f"{r['variant']}-seed{r['seed']}.csv")
        runs.append((r, rows))
        s = stall_summary(rows, delta, mu=config.mu)
        print(
            f"| {r['variant']} | {r['seed']} | {'yes' if r['solved'] else 'no'} | "
            f"{s['iterations']} | {s['final_avg100']:.1f} | {s['entropy']:.3f} | "
            f"{s['kl_over_delta']:.2f} | {s['step_fraction']:.2f} | {s['backtracks']:.2f} | "
            f"{s['cg_residual']:.2g} | {s['weight_spread']:.3g} | {s['return_std']:.1f} | "
            f"{s['skipped_share']:.2f} | {s['age_mean']:.1f} | {s['uses_per_episode']:.1f} | "
            + " / ".join(_num(s[f"entropy_{k}k"]) for k in (10, 20, 30))
            + " |"
        )
        for row in rows[:: args.thin]:
            thinned.append(
                {"variant": r["variant"], "seed": r["seed"], "solved": int(r["solved"]), **row}
            )
    split = args.entropy_split
    for low in (True, False):
        group = [
            (r, rows)
            for r, rows in runs
            if (_entropy_at(rows, 15000) <= split) == low
            and _entropy_at(rows, 15000) == _entropy_at(rows, 15000)
        ]
        solved = [r["env_steps_to_solve"] for r, _ in group if r["solved"]]
        print(
            f"entropy at 15k steps {'<=' if low else '>'} {split}: {len(group)} runs, "
            f"{len(group) - len(solved)} unsolved, median env steps of the solved "
            f"{statistics.median(solved) if solved else math.nan:,.0f}"
        )
    fields = ["variant", "seed", "solved", *FIELDS]
    with (dest / "diagnostics.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for row in thinned:
            writer.writerow({k: _fmt(row.get(k, math.nan)) for k in fields})

    panels = [
        ("avg100", "100-episode mean return"),
        ("entropy", "policy entropy (nats)"),
        ("kl", "accepted KL / delta"),
        ("step_fraction", "line-search step fraction"),
        ("backtracks", "line-search backtracks"),
        ("cg_residual", "CG residual |g - A Delta| / |g|"),
        ("return_std", "returns' std in the batch"),
        ("skipped", "share of batches skipped as degenerate"),
        ("bq_weight_spread", "spread of C (max/min eigenvalue)"),
        ("age_mean", "mean age of stored episodes (updates)"),
    ]
    fig, axes = plt.subplots(5, 2, figsize=(11, 14), sharex=True)
    window = 25
    for ax, (key, title) in zip(axes.flat, panels, strict=True):
        for r, rows in runs:
            x = [row["env_steps"] for row in rows]
            if key == "skipped":
                y = [float(row["status"] == "skipped_degenerate") for row in rows]
            else:
                y = [row[key] / (delta if key == "kl" else 1.0) for row in rows]
            if key in ("kl", "step_fraction", "backtracks", "cg_residual", "bq_weight_spread"):
                y = [
                    v if row["status"] == "accepted" else math.nan
                    for v, row in zip(y, rows, strict=True)
                ]
            y = _rolling(y, 1 if key == "avg100" else window)
            ax.plot(x, y, color="tab:blue" if r["solved"] else "tab:red", lw=1, alpha=0.8)
        ax.set_title(title, fontsize=10)
        if key == "cg_residual":
            ax.set_yscale("log")
    for ax in axes[-1]:
        ax.set_xlabel("env steps")
    fig.suptitle(
        f"CBEM {args.preset} on CartPole: stalled runs (red) vs solved (blue); "
        f"rolling mean over {window} iterations",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(dest / "diagnosis.png", dpi=72)
    if args.runs_csv:
        write_runs_csv(records, Path(args.runs_csv))


def _num(value: float) -> str:
    return "-" if value != value else f"{value:.3f}"


def _rolling(values: list[float], n: int) -> list[float]:
    """Mean of the finite values among the last ``n`` (NaN where there is none)."""
    out, buf = [], deque(maxlen=n)
    for v in values:
        buf.append(v)
        finite = [x for x in buf if x == x]
        out.append(statistics.fmean(finite) if finite else math.nan)
    return out


RUN_COLUMNS = [
    "algo",
    "preset",
    "variant",
    "seed",
    "seed_role",
    "solved",
    "env_steps_to_solve",
    "seconds_to_solve",
    "best_avg100",
    "commit",
    "cpu",
    "machine_shared",
]


def write_runs_csv(records: list[dict], path: Path) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=RUN_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for r in records:
            writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in RUN_COLUMNS})


def median_steps(records: list[dict]) -> float:
    """Median env steps to solve, an unsolved run counted as the slowest."""
    return statistics.median(r["env_steps_to_solve"] if r["solved"] else math.inf for r in records)


def cmd_table(args) -> None:
    """Per (algo, variant): solved, median env steps (unsolved = slowest), unsolved seeds,
    and against ``--reference`` the paired comparison on the seeds both ran."""
    records = []
    for folder in args.out:
        path = Path(folder) / "runs.jsonl"
        records += [json.loads(x) for x in path.read_text().splitlines()]
    groups: dict[str, list[dict]] = {}
    for r in records:
        groups.setdefault(f"{r['algo']} {r['variant']}", []).append(r)
    reference = groups.get(args.reference) if args.reference else None
    print(
        "| algo variant | seeds | solved | median env steps | reference on these seeds: "
        "solved, median | x reference | unsolved seeds | first vs reference |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, rs in groups.items():
        rs = sorted(rs, key=lambda r: r["seed"])
        med = median_steps(rs)
        unsolved = [r["seed"] for r in rs if not r["solved"]]
        first, ref_text, ref_median = "", "", math.nan
        if reference and name != args.reference:
            ref = {r["seed"]: r for r in reference}
            paired = [(r, ref[r["seed"]]) for r in rs if r["seed"] in ref]
            if paired:
                ref_median = median_steps([b for _, b in paired])
                ref_solved = sum(b["solved"] for _, b in paired)
                ref_text = f"{ref_solved}/{len(paired)}, {ref_median:,.0f}"
            steps = [
                (
                    a["env_steps_to_solve"] if a["solved"] else math.inf,
                    b["env_steps_to_solve"] if b["solved"] else math.inf,
                )
                for a, b in paired
            ]
            wins = sum(a < b for a, b in steps)
            losses = sum(a > b for a, b in steps)
            first = f"{wins} first, {losses} behind, {len(steps) - wins - losses} tied"
        print(
            f"| {name} | {len(rs)} | {len(rs) - len(unsolved)}/{len(rs)} | "
            f"{med:,.0f} | {ref_text} | {med / ref_median:.3f} | "
            f"{', '.join(map(str, unsolved)) or '-'} | {first} |"
        )
    if args.runs_csv:
        write_runs_csv(
            sorted(records, key=lambda r: (r["algo"], r["variant"], r["seed"])), Path(args.runs_csv)
        )


def cmd_stalls(args) -> None:
    """Replay each run's rows through :class:`~torchrl_em.training.health.StallDetector`
    (default settings): when the run would have warned, and with which cause."""
    from torchrl_em.training.health import StallDetector

    src = Path(args.out)
    print("| variant | seed | solved (env steps) | warned at iteration (env steps) | cause |")
    print("|---|---|---|---|---|")
    for line in (src / "runs.jsonl").read_text().splitlines():
        r = json.loads(line)
        if r["algo"] != "cbem":
            continue
        rows = read_run(src / f"{r['variant']}-seed{r['seed']}.csv")
        detector, warned = StallDetector(), []
        for row in rows:
            row["solved"] = bool(r["solved"] and row["env_steps"] >= r["env_steps_to_solve"])
            if detector.add(row) is not None:
                warned.append((int(row["iteration"]), int(row["env_steps"])))
        solved = f"yes ({r['env_steps_to_solve']:,})" if r["solved"] else "no"
        when = ", ".join(f"{i} ({e:,})" for i, e in warned) or "-"
        cause = "; ".join(", ".join(st["causes"]) or "not identified" for st in detector.stalls)
        print(f"| {r['variant']} | {r['seed']} | {solved} | {when} | {cause or '-'} |")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="train and record per-iteration diagnostics")
    run.add_argument("--seeds", required=True, help="e.g. 300,316 or 2000-2009")
    run.add_argument("--algo", default="cbem", choices=["cbem", "ppo"])
    run.add_argument("--preset", default="optuna-4seeds")
    run.add_argument("--variant", default="preset")
    run.add_argument("--seed-role", default="diagnosis")
    run.add_argument("--out", required=True)
    summ = sub.add_parser("summarize", help="thinned CSV, figure and table")
    summ.add_argument("--out", required=True, help="the run command's --out")
    summ.add_argument("--dest", required=True)
    summ.add_argument("--preset", default="optuna-4seeds")
    summ.add_argument("--variants", default="preset")
    summ.add_argument("--thin", type=int, default=10)
    summ.add_argument("--runs-csv", default=None)
    summ.add_argument("--entropy-split", type=float, default=0.3)
    table = sub.add_parser("table", help="solved and median env steps per variant")
    table.add_argument("--out", nargs="+", required=True, help="run folders (runs.jsonl)")
    table.add_argument("--reference", default=None, help='e.g. "cbem preset"')
    table.add_argument("--runs-csv", default=None)
    stalls = sub.add_parser("stalls", help="when the stall detector would have warned")
    stalls.add_argument("--out", required=True, help="the run command's --out")
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    commands = {"run": cmd_run, "summarize": cmd_summarize, "table": cmd_table}
    commands["stalls"] = cmd_stalls
    commands[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
