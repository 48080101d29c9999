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
    "lambda",
    "tries",
    "accepted",
    "applied",
    "backtracks",
    "step_fraction",
    "loss",
    "seconds",
    "collect_seconds",
    "update_seconds",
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
    if not diagnostics:
        return "waiting"
    if diagnostics.get("diverged"):
        return "diverged"
    if diagnostics.get("skipped"):
        return "skipped_degenerate"
    if "accepted" in diagnostics:
        if diagnostics["accepted"]:
            return "accepted"
        return "kept_over_delta" if diagnostics.get("applied") else "rejected"
    if "updates" in diagnostics and "buffer" in diagnostics:  # DQN
        return "updated" if diagnostics.get("loss") == diagnostics.get("loss") else "waiting"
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
    """Rows of a ``metrics.csv`` as dicts of floats (empty cells become NaN)."""
    with Path(path).open() as f:
        return [
            {k: float(v) if v != "" else math.nan for k, v in row.items()}
            for row in csv.DictReader(f)
        ]


def plot_curve(
    rows: list[dict], path: Path, *, title: str = "", threshold: float | None = None
) -> None:
    """The paper's figure layout: (a) mean and (b) max undiscounted return per iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    iterations = [r["iteration"] for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, key, label in zip(
        axes, ("mean_return", "max_return"), ("(a) mean return", "(b) max return"), strict=True
    ):
        ax.plot(iterations, [r[key] for r in rows], lw=1.4)
        if threshold is not None:
            ax.axhline(threshold, color="grey", ls="--", lw=0.8, label=f"solved ({threshold:g})")
            ax.legend(loc="lower right", fontsize=8)
        ax.set_xlabel("iteration")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("undiscounted return per episode")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
