"""Whether a run's constrained updates take effect: status counts and warnings.

Each iteration's ``status`` (:data:`torchrl_em.training.metrics.STATUSES`) is counted.
A run where ``streak`` constrained updates in a row were not accepted (rejected, rolled
back after diverging, or kept over delta), or where no constrained update was ever
accepted, learns nothing the KL bound vouches for: :class:`UpdateMonitor` says so once,
with counts, on the console (``warnings.warn``) and in :attr:`warnings`.

A run whose updates are accepted but that stops learning (the 100-episode mean
``avg100`` has not improved for ``patience`` iterations and the run is not solved) is a
*stall*: :class:`StallDetector`, fed each iteration's metrics row, says so with the
cause it measures over those iterations (a near-deterministic policy, updates skipped
as degenerate, updates rejected, or steps taken at the trust region's bound that gain
nothing). :class:`UpdateMonitor` runs one when :meth:`UpdateMonitor.add` is given the
row.
"""

from __future__ import annotations

import math
import statistics
import warnings
from collections import Counter, deque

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


class StallWarning(UpdateMonitorWarning):
    """The 100-episode mean stopped improving before the run was solved."""


def _finite(values) -> list[float]:
    out = []
    for v in values:
        try:
            v = float(v)
        except (TypeError, ValueError):
            continue
        if math.isfinite(v):
            out.append(v)
    return out


class StallDetector:
    """Warns while a run stalls: no gain of ``avg100`` over ``patience`` iterations.

    Fed one metrics row per iteration (:meth:`add`; the fields ``iteration``,
    ``avg100``, ``solved``, ``status`` and, where present, ``entropy``, ``kl`` and
    ``step_fraction``). A stall is ``patience`` iterations, none solved, in which the
    best ``avg100`` rose by less than ``min_gain`` over the best before them. The
    warning names what the rows measured over those iterations:

    - ``low entropy``: the policy's mean entropy (CBEM's ``entropy`` diagnostic) below
      ``low_entropy`` nats: a near-deterministic policy whose batches barely explore;
    - ``skipped``: at least ``skipped_share`` of the updates were skipped as degenerate
      (equal returns, no direction);
    - ``rejected``: at least ``skipped_share`` of the constrained updates were rejected;
    - ``steps at the bound without gain``: the updates were accepted at a mean step
      fraction (the line search's ``alpha``) of at least ``bound_fraction``, i.e. full
      trust-region steps that did not raise the return.
    - ``a fall``: the latest ``avg100`` lies below the best so far by at least
      ``max(2 min_gain, fall_share |best|)``: the run lost what it had learned (e.g. a
      walker that now falls in every episode), not only stopped gaining.

    After a warning the detector re-arms once ``avg100`` improves by ``min_gain``.

    Args:
        patience: iterations without gain before the warning (>= 2; 100).
        min_gain: the gain of ``avg100`` that counts as progress (> 0; 5.0, in return
            units).
        low_entropy: entropy (nats) below which the policy counts as near-deterministic
            (>= 0; 0.2: a two-action policy choosing one action ~95% of the time).
        skipped_share: share of skipped (or rejected) updates that names them the cause
            (in (0, 1]; 0.5).
        bound_fraction: mean accepted step fraction at or above which steps count as
            taken at the bound (in (0, 1]; 0.8).
        fall_share: the drop below the best ``avg100``, relative to its size, that
            counts as a fall (in (0, 1]; 0.25).
    """

    def __init__(
        self,
        patience: int = 100,
        *,
        min_gain: float = 5.0,
        low_entropy: float = 0.2,
        skipped_share: float = 0.5,
        bound_fraction: float = 0.8,
        fall_share: float = 0.25,
    ) -> None:
        if not (isinstance(patience, int) and patience >= 2):
            raise ValueError(f"patience must be an integer >= 2, got {patience!r}")
        if not (min_gain > 0 and math.isfinite(min_gain)):
            raise ValueError(f"min_gain must be positive and finite, got {min_gain}")
        if not (low_entropy >= 0 and math.isfinite(low_entropy)):
            raise ValueError(f"low_entropy must be >= 0 and finite, got {low_entropy}")
        for name, value in (
            ("skipped_share", skipped_share),
            ("bound_fraction", bound_fraction),
            ("fall_share", fall_share),
        ):
            if not 0 < value <= 1:
                raise ValueError(f"{name} must lie in (0, 1], got {value}")
        self.patience = patience
        self.min_gain = min_gain
        self.low_entropy = low_entropy
        self.skipped_share = skipped_share
        self.bound_fraction = bound_fraction
        self.fall_share = fall_share
        self.window: deque[dict] = deque(maxlen=patience)
        self.best_before = -math.inf  # best avg100 before the window
        self.armed = True
        self.stalls: list[dict] = []  # one entry per warning: iteration and causes

    def add(self, row: dict) -> str | None:
        """Take one iteration's row; returns the warning's text when a stall is found."""
        if len(self.window) == self.patience:
            oldest = _finite([self.window[0].get("avg100")])
            if oldest:
                self.best_before = max(self.best_before, oldest[0])
        self.window.append(row)
        window_best = max(_finite(r.get("avg100") for r in self.window), default=-math.inf)
        if window_best >= self.best_before + self.min_gain and not self.armed:
            self.armed = True  # progress again: a later stall warns anew
        if (
            not self.armed
            or len(self.window) < self.patience
            or any(_truthy(r.get("solved")) for r in self.window)
            or not math.isfinite(self.best_before)
            or window_best >= self.best_before + self.min_gain
        ):
            return None
        self.armed = False
        causes, measured = self.causes()
        iteration = row.get("iteration")
        self.stalls.append({"iteration": iteration, "causes": causes, **measured})
        first = self.window[0].get("iteration")
        return (
            f"stall: the 100-episode mean has not improved by {self.min_gain:g} in "
            f"{self.patience} iterations ({first}-{iteration}; best {window_best:.1f}, "
            f"{self.best_before:.1f} before); measured over them: "
            f"{self._measured_text(measured)}; cause: {', '.join(causes) or 'not identified'}"
        )

    def causes(self) -> tuple[list[str], dict[str, float]]:
        """``(causes, measured)`` over the current window (see the class docstring)."""
        rows = list(self.window)
        statuses = Counter(r.get("status") for r in rows)
        attempted = sum(n for s, n in statuses.items() if s not in (None, "waiting"))
        accepted = [r for r in rows if r.get("status") == "accepted"]
        entropy = _finite(r.get("entropy") for r in rows)
        fractions = _finite(r.get("step_fraction") for r in accepted)
        measured = {
            "entropy": statistics.fmean(entropy) if entropy else math.nan,
            "skipped_share": statuses["skipped_degenerate"] / attempted if attempted else 0.0,
            "rejected_share": statuses["rejected"] / attempted if attempted else 0.0,
            "accepted_share": len(accepted) / attempted if attempted else 0.0,
            "step_fraction": statistics.fmean(fractions) if fractions else math.nan,
        }
        causes = []
        latest = _finite([rows[-1].get("avg100")]) if rows else []
        best = max([self.best_before, *_finite(r.get("avg100") for r in rows)])
        if latest and best - latest[0] >= max(2 * self.min_gain, self.fall_share * abs(best)):
            causes.append(
                f"a fall (the 100-episode mean from its best {best:.1f} to {latest[0]:.1f})"
            )
            measured["fall"] = best - latest[0]
        if measured["entropy"] < self.low_entropy:
            causes.append(
                f"low entropy (policy near-deterministic: {measured['entropy']:.3f} < "
                f"{self.low_entropy:g} nats)"
            )
        if measured["skipped_share"] >= self.skipped_share:
            causes.append("skipped batches (equal returns: no direction)")
        if measured["rejected_share"] >= self.skipped_share:
            causes.append("rejected updates (no step met the KL bound)")
        if (
            measured["accepted_share"] >= self.skipped_share
            and measured["step_fraction"] >= self.bound_fraction
        ):
            causes.append("steps at the trust-region bound without gain")
        return causes, measured

    @staticmethod
    def _measured_text(measured: dict[str, float]) -> str:
        entropy = measured["entropy"]
        return (
            (f"entropy {entropy:.3f} nats, " if math.isfinite(entropy) else "")
            + f"accepted {measured['accepted_share']:.0%}, skipped "
            f"{measured['skipped_share']:.0%}, rejected {measured['rejected_share']:.0%}"
            + (
                f", mean step fraction {measured['step_fraction']:.2f}"
                if math.isfinite(measured["step_fraction"])
                else ""
            )
        )


def _truthy(value) -> bool:
    try:
        return bool(float(value)) and float(value) == float(value)
    except (TypeError, ValueError):
        return bool(value)


class UpdateMonitor:
    """Counts update statuses; warns once per run on ``streak`` non-accepted in a row,
    and, given the metrics rows, on stalls (:class:`StallDetector`).

    Args:
        streak: consecutive constrained updates not accepted before the warning (10).
        stall: the :class:`StallDetector` that :meth:`add` feeds its rows (default one
            with default settings; ``None``: no stall detection).
    """

    def __init__(self, streak: int = 10, stall: StallDetector | None | str = "default") -> None:
        if streak < 1:
            raise ValueError(f"streak must be >= 1, got {streak}")
        self.streak = streak
        self.stall = StallDetector() if stall == "default" else stall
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

    def add(self, iteration: int, status: str, row: dict | None = None) -> str | None:
        """Count ``status``; returns (and emits) the warning it triggers, if any.

        ``row``: the iteration's metrics row (with the update's diagnostics), fed to the
        stall detector; without it only the status is counted."""
        self._count(status)
        if row is not None and self.stall is not None:
            message = self.stall.add(row)
            if message is not None:
                return self._warn(message, StallWarning)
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

    def load(self, statuses, rows=None) -> None:
        """Count the statuses of rows restored from a checkpoint (no warning); ``rows``
        (those rows themselves) also refill the stall detector's window silently."""
        for status in statuses:
            if status:
                self._count(status)
        self._streak_warned = self.run_length >= self.streak
        if rows is not None and self.stall is not None:
            for row in rows:
                self.stall.add(row)  # a stall found here was warned about before

    def _counts_text(self) -> str:
        return format_counts(self.counts)

    def _warn(self, message: str, category: type[Warning] = UpdateMonitorWarning) -> str:
        self.warnings.append(message)
        warnings.warn(message, category, stacklevel=3)
        return message
