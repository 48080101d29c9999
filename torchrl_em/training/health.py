"""Whether a run's constrained updates take effect: status counts and warnings.

Each iteration's ``status`` (:data:`torchrl_em.training.metrics.STATUSES`) is counted.
A run where ``streak`` constrained updates in a row were not accepted (rejected, rolled
back after diverging, or kept over delta), or where no constrained update was ever
accepted, learns nothing the KL bound vouches for: :class:`UpdateMonitor` says so once,
with counts, on the console (``warnings.warn``) and in :attr:`warnings`.
"""

from __future__ import annotations

import warnings
from collections import Counter

#: Statuses of a constrained update that took no accepted step.
NOT_ACCEPTED = ("rejected", "diverged", "kept_over_delta")


def format_counts(counts) -> str:
    """Status counts as text, e.g. ``"accepted 18, rejected 2"`` (``"none"`` if empty)."""
    return ", ".join(f"{name} {n}" for name, n in sorted(counts.items())) or "none"


def no_update_accepted(counts) -> bool:
    """Updates ran (any status but ``waiting``) and none was accepted (nor, for the
    unconstrained baselines, applied)."""
    attempted = sum(counts.values()) - counts.get("waiting", 0)
    return bool(attempted) and not (counts.get("accepted", 0) or counts.get("updated", 0))


class UpdateMonitorWarning(UserWarning):
    """Every update of a streak (or of the whole run) was rejected or diverged."""


class UpdateMonitor:
    """Counts update statuses; warns once per run on ``streak`` non-accepted in a row.

    Args:
        streak: consecutive constrained updates not accepted before the warning (10).
    """

    def __init__(self, streak: int = 10) -> None:
        if streak < 1:
            raise ValueError(f"streak must be >= 1, got {streak}")
        self.streak = streak
        self.counts: Counter[str] = Counter()
        self.run_length = 0  # current streak of non-accepted constrained updates
        self.warnings: list[str] = []
        self._streak_warned = False

    def _count(self, status: str) -> None:
        self.counts[status] += 1
        if status == "accepted":
            self.run_length = 0
        elif status in NOT_ACCEPTED:
            self.run_length += 1

    def add(self, iteration: int, status: str) -> str | None:
        """Count ``status``; returns (and emits) the warning it triggers, if any."""
        self._count(status)
        if self.run_length >= self.streak and not self._streak_warned:
            self._streak_warned = True
            return self._warn(
                f"{self.run_length} constrained updates in a row were not accepted "
                f"(iterations {iteration - self.run_length + 1}-{iteration}; so far "
                f"{self._counts_text()}): the settings (delta, lr, ...) may make learning "
                "impossible"
            )
        return None

    def finish(self) -> str | None:
        """End of run: the warning when updates ran and none was accepted (nor, for the
        unconstrained baselines, applied)."""
        if no_update_accepted(self.counts):
            return self._warn(
                f"no update of this run was accepted ({self._counts_text()}): the policy "
                "did not learn under its KL bound"
            )
        return None

    def load(self, statuses) -> None:
        """Count the statuses of rows restored from a checkpoint (no warning)."""
        for status in statuses:
            if status:
                self._count(status)
        self._streak_warned = self.run_length >= self.streak

    def _counts_text(self) -> str:
        return format_counts(self.counts)

    def _warn(self, message: str) -> str:
        self.warnings.append(message)
        warnings.warn(message, UpdateMonitorWarning, stacklevel=3)
        return message
