"""Per-iteration metrics: solve detection, the CSV file and the paper-style curve."""

from __future__ import annotations

import csv
import math
from collections import deque
from pathlib import Path

#: Columns of ``metrics.csv``, in order.
COLUMNS = [
    "iteration",
    "env_steps",
    "mean_return",
    "max_return",
    "episodes",
    "avg100",
    "solved",
    "status",
    "kl",
    # LEM: the largest state KL of the kept parameters (eq. 13's mean is kl)
    "kl_max",
    "lambda",
    "tries",
    "accepted",
    "applied",
    "backtracks",
    "step_fraction",
    "loss",
    "value_loss",
    "lr",
    # CBEM: mean policy entropy of the batch's valid states (nats), the stall diagnostic
    "entropy",
    "seconds",
    "collect_seconds",
    "update_seconds",
    # mean return of greedy evaluation episodes (train(eval_every=...)); empty otherwise
    "greedy_mean",
]


#: Outcomes of an iteration's update, the ``status`` column of ``metrics.csv``.
STATUSES = (
    "accepted",  # a constrained update (LEM, CBEM, TRPO) met its KL bound and was applied
    "rejected",  # no try met the bound: the parameters were left unchanged
    "skipped_degenerate",  # no direction (equal returns, zero or non-finite step): untouched
    "diverged",  # a try gave non-finite parameters or KL: rolled back
    "kept_over_delta",  # applied although over delta (LEM on_failure="keep_last", the paper)
    "updated",  # an unconstrained first-order update (PPO, REINFORCE, DQN)
    "waiting",  # no update ran (too few episodes, or DQN before learning_starts)
)


def update_status(diagnostics: dict) -> str:
    """The :data:`STATUSES` entry of one update from its diagnostics (``{}``: no update)."""
    if not diagnostics or diagnostics.get("waiting"):
        return "waiting"
    if diagnostics.get("diverged"):
        return "diverged"
    if diagnostics.get("skipped"):
        return "skipped_degenerate"
    if "accepted" in diagnostics:
        if diagnostics["accepted"]:
            return "accepted"
        return "kept_over_delta" if diagnostics.get("applied") else "rejected"
    return "updated"


class SolveTracker:
    """Mean undiscounted return over the last ``window`` finished episodes, and the first
    point where it reached ``threshold`` (CartPole 195, LunarLander 200, window 100)."""

    def __init__(self, threshold: float | None, window: int = 100):
        self.threshold = threshold
        self.window = deque(maxlen=window)
        self.solved_at: dict | None = None

    def add(self, returns) -> None:
        self.window.extend(float(r) for r in returns)

    @property
    def average(self) -> float:
        return sum(self.window) / len(self.window) if self.window else math.nan

    @property
    def full(self) -> bool:
        return len(self.window) == self.window.maxlen

    def check(self, iteration: int, env_steps: int) -> bool:
        """Record and report the first iteration whose trailing window meets the threshold."""
        if self.solved_at is None and self.threshold is not None and self.full:
            if self.average >= self.threshold:
                self.solved_at = {"iteration": iteration, "env_steps": env_steps}
        return self.solved_at is not None


class MetricsWriter:
    """Appends one row per iteration to ``metrics.csv`` (flushed, so a killed run keeps it)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._file = self.path.open("w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=COLUMNS, extrasaction="ignore")
        self._writer.writeheader()

    def write(self, row: dict) -> None:
        self._writer.writerow({k: _fmt(row.get(k)) for k in COLUMNS})
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _fmt(value):
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


def read_metrics(path: Path) -> list[dict]:
    """Rows of a ``metrics.csv`` as dicts of floats (empty cells become NaN; text cells,
    such as ``status``, stay strings)."""
    with Path(path).open() as f:
        return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _parse(cell: str):
    if cell == "":
        return math.nan
    try:
        return float(cell)
    except ValueError:
        return cell


def plot_curve(rows: list[dict], path: Path, *, title: str = "", threshold: float | None = None):
    """The paper's figure layout, (a) mean and (b) max undiscounted return, over env steps.

    The x-axis counts environment steps (runs with different batch sizes compare by eye),
    with the iteration on a secondary axis at the top. An iteration in which no episode
    finished shows the last value instead of a gap. Panel (a) also draws the 100-episode
    mean (``avg100``, the solve criterion) and marks the first solved iteration. Returns
    the (closed) matplotlib figure.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    def carried(key: str) -> np.ndarray:
        values = np.array([r.get(key, math.nan) for r in rows], dtype=float)
        index = np.where(np.isnan(values), 0, np.arange(len(values)))
        np.maximum.accumulate(index, out=index)
        return values[index]  # NaN only before the first finished episode

    steps = np.array([r["env_steps"] for r in rows], dtype=float)
    iterations = np.array([r["iteration"] for r in rows], dtype=float)
    solved = next((r for r in rows if r.get("solved") and r["solved"] == r["solved"]), None)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), sharey=True)
    for ax, key, label in zip(
        axes, ("mean_return", "max_return"), ("(a) mean return", "(b) max return"), strict=True
    ):
        ax.plot(steps, carried(key), lw=1.2, label=key.replace("_", " ") + " per iteration")
        if threshold is not None:
            ax.axhline(threshold, color="grey", ls="--", lw=0.8, label=f"solved ({threshold:g})")
        ax.set_xlabel("environment steps")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        if len(rows) > 1 and np.all(np.diff(steps) > 0):
            top = ax.secondary_xaxis(
                "top",
                functions=(
                    lambda x: np.interp(x, steps, iterations),
                    lambda i: np.interp(i, iterations, steps),
                ),
            )
            top.set_xlabel("iteration", fontsize=8)
            top.tick_params(labelsize=7)
    axes[0].plot(steps, carried("avg100"), color="C1", lw=1.6, label="100-episode mean")
    greedy = np.array([r.get("greedy_mean", math.nan) for r in rows], dtype=float)
    if np.isfinite(greedy).any():
        shown = np.isfinite(greedy)
        axes[0].plot(
            steps[shown],
            greedy[shown],
            "s-",
            color="C2",
            ms=3,
            lw=0.8,
            label="greedy evaluation mean",
        )
    if solved is not None:
        axes[0].plot(
            [solved["env_steps"]],
            [solved["avg100"]],
            "o",
            color="C3",
            label=f"solved: {int(solved['env_steps']):,} steps (it. {int(solved['iteration'])})",
        )
        for ax in axes:
            ax.axvline(solved["env_steps"], color="C3", ls=":", lw=0.8)
    for ax in axes:
        ax.legend(loc="lower right", fontsize=7)
    axes[0].set_ylabel("undiscounted return per episode")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return fig
