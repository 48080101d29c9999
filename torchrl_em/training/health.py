"""Whether a run's constrained updates take effect: status counts and warnings.

Each iteration's ``status`` (:data:`torchrl_em.training.metrics.STATUSES`) is counted.
A run where ``streak`` constrained updates in a row were not accepted (rejected, rolled
back after diverging, or kept over delta), or where no constrained update was ever
accepted, learns nothing the KL bound vouches for: :class:`UpdateMonitor` says so once,
with counts, on the console (``warnings.warn``) and in :meth:`summary`.
"""

from __future__ import annotations

import warnings
from collections import Counter

#: Statuses of a constrained update that took no accepted step.
NOT_ACCEPTED = ("rejected", "diverged", "kept_over_delta")
#: Statuses of a constrained update (LEM, CBEM, TRPO) that ran.
CONSTRAINED = ("accepted", *NOT_ACCEPTED)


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

    def add(self, iteration: int, status: str) -> str | None:
        """Count ``status``; returns (and emits) the warning it triggers, if any."""
        self.counts[status] += 1
        if status == "accepted":
            self.run_length = 0
        elif status in NOT_ACCEPTED:
            self.run_length += 1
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
        attempted = sum(self.counts.values()) - self.counts["waiting"]
        if attempted and not (self.counts["accepted"] or self.counts["updated"]):
            return self._warn(
                f"no update of this run was accepted ({self._counts_text()}): the policy "
                "did not learn under its KL bound"
            )
        return None

    def summary(self) -> str:
        """The status counts, e.g. ``"accepted 18, rejected 2"``."""
        return self._counts_text()

    def load(self, statuses) -> None:
        """Count the statuses of rows restored from a checkpoint (no warning)."""
        for status in statuses:
            if status:
                self.counts[status] += 1
                if status == "accepted":
                    self.run_length = 0
                elif status in NOT_ACCEPTED:
                    self.run_length += 1
        self._streak_warned = self.run_length >= self.streak

    def _counts_text(self) -> str:
        return ", ".join(f"{name} {n}" for name, n in sorted(self.counts.items())) or "none"

    def _warn(self, message: str) -> str:
        self.warnings.append(message)
        warnings.warn(message, UpdateMonitorWarning, stacklevel=3)
        return message
