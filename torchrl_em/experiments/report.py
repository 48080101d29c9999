"""Figures and tables of a reproduction: the paper's layout (Fig. 2-4, a: mean, b: max)."""

from __future__ import annotations

import math
import statistics
import warnings
from pathlib import Path

import numpy as np

from torchrl_em.envs.make import env_spec


def _curves(runs: list[dict], key: str, x_key: str):
    """Per-iteration ``key`` over seeds: x, mean, low, high (NaN where no episode ended)."""
    length = min(len(r["rows"]) for r in runs)
    values = np.array(
        [[row[key] for row in r["rows"][:length]] for r in runs], dtype=float
    )  # [seeds, it]
    x = np.array([row[x_key] for row in runs[0]["rows"][:length]], dtype=float)
    with warnings.catch_warnings():  # all-NaN iterations (no episode ended) stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        curves = np.nanmean(values, 0), np.nanmin(values, 0), np.nanmax(values, 0)
    return (x, *(_carry_forward(c) for c in curves))


def _carry_forward(values: np.ndarray) -> np.ndarray:
    """Iterations in which no episode finished (small batches, long episodes) show the
    last value instead of a gap."""
    index = np.where(np.isnan(values), 0, np.arange(len(values)))
    np.maximum.accumulate(index, out=index)
    return values[index]


def summarize(env: str, runs: dict[str, list[dict]]) -> list[dict]:
    """Per algorithm: final mean return, best max return, solve point, seconds (over seeds)."""
    summary = []
    for algo, seeds in runs.items():
        final = [_last_finite(r["rows"], "mean_return") for r in seeds]
        best = [
            max(
                (row["max_return"] for row in r["rows"] if not math.isnan(row["max_return"])),
                default=math.nan,
            )
            for r in seeds
        ]
        solved = [r["solved_at"] for r in seeds if r["solved_at"]]
        summary.append(
            {
                "algo": algo,
                "seeds": len(seeds),
                "final_mean_return": _mean(final),
                "best_max_return": max(best),
                "solved": len(solved),
                "solve_iteration": statistics.median(s["iteration"] for s in solved)
                if solved
                else None,
                "solve_env_steps": statistics.median(s["env_steps"] for s in solved)
                if solved
                else None,
                "seconds": statistics.median(r["seconds"] for r in seeds),
                "iterations": len(seeds[0]["rows"]),
                "env_steps": seeds[0]["rows"][-1]["env_steps"] if seeds[0]["rows"] else 0,
            }
        )
    return summary


def _last_finite(rows, key):
    for row in reversed(rows):
        if not math.isnan(row[key]):
            return row[key]
    return math.nan


def _mean(values):
    values = [v for v in values if not math.isnan(v)]
    return sum(values) / len(values) if values else math.nan


def write_table(
    env: str, summary: list[dict], path: Path, *, budget: float = 1.0, preset_name: str = "paper"
) -> Path:
    """The markdown table of :func:`summarize`."""
    spec = env_spec(env)
    threshold = (
        f"mean return >= {spec.solve_threshold:g} over 100 consecutive episodes"
        if spec.solve_threshold is not None
        else "no solve threshold"
    )
    lines = [
        f"# {spec.gym_id}: preset `{preset_name}`, budget {budget:g} of the paper's iterations",
        "",
        f"Solved: {threshold}. Values over seeds: final mean return = mean over seeds of the last "
        "iteration's mean episode return; solve point and seconds = median over the seeds that solved / all seeds.",
        "",
        "| algorithm | seeds | iterations | env steps | final mean return | best max return | solved | solve iteration | solve env steps | seconds |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summary:
        lines.append(
            f"| {s['algo']} | {s['seeds']} | {s['iterations']} | {int(s['env_steps']):,} | {_fmt(s['final_mean_return'], '.1f')} | "
            f"{_fmt(s['best_max_return'], '.1f')} | {s['solved']}/{s['seeds']} | {_fmt(s['solve_iteration'], '.0f')} | "
            f"{_fmt(s['solve_env_steps'], ',.0f')} | {s['seconds']:.0f} |"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def _fmt(value, spec):
    return (
        "-"
        if value is None or (isinstance(value, float) and math.isnan(value))
        else format(value, spec)
    )


def write_figure(env: str, runs: dict[str, list[dict]], path: Path) -> None:
    """(a) mean and (b) max undiscounted return per iteration, one line per algorithm (mean
    over seeds, band from min to max). Env steps on x when the algorithms' batches differ;
    an iteration where no episode finished carries the previous value."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = env_spec(env)
    batch_sizes = {r["config"]["batch_steps"] for seeds in runs.values() for r in seeds}
    x_key, x_label = (
        ("iteration", "iteration") if len(batch_sizes) == 1 else ("env_steps", "environment steps")
    )
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, key, title in zip(
        axes, ("mean_return", "max_return"), ("(a) mean return", "(b) max return"), strict=True
    ):
        for algo, seeds in runs.items():
            x, mean, low, high = _curves(seeds, key, x_key)
            (line,) = ax.plot(x, mean, lw=1.3, label=algo.upper())
            if len(seeds) > 1:
                ax.fill_between(x, low, high, color=line.get_color(), alpha=0.18, lw=0)
        if spec.solve_threshold is not None:
            ax.axhline(spec.solve_threshold, color="grey", ls="--", lw=0.8)
        ax.set_title(title)
        ax.set_xlabel(x_label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("undiscounted return per episode")
    axes[0].legend(fontsize=8, loc="upper left")
    n_seeds = max(len(s) for s in runs.values())
    fig.suptitle(
        f"{spec.gym_id} (T = {next(iter(runs.values()))[0]['config']['max_steps']}), mean over {n_seeds} seed(s), band: min-max"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
