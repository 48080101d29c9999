"""UpdateMonitor and its stall detector: warnings with the measured cause."""

import math
import warnings

import pytest

from torchrl_em.training.health import (
    StallDetector,
    StallWarning,
    UpdateMonitor,
    UpdateMonitorWarning,
)


def _row(i, avg100, *, status="accepted", entropy=0.3, step_fraction=0.9, solved=False):
    return {
        "iteration": i,
        "avg100": avg100,
        "status": status,
        "entropy": entropy,
        "kl": 0.003 if status == "accepted" else 0.0,
        "step_fraction": step_fraction if status == "accepted" else 0.0,
        "solved": solved,
    }


def _feed(detector, rows):
    return [(row["iteration"], m) for row in rows if (m := detector.add(row)) is not None]


def _learning(n, start=1):
    return [_row(i, 10 + 0.5 * i) for i in range(start, start + n)]


def test_no_warning_while_the_mean_keeps_rising():
    assert _feed(StallDetector(patience=50), _learning(400)) == []


def test_entropy_collapse_plateau_warns_once_with_its_cause():
    detector = StallDetector(patience=50)
    rows = _learning(100)  # avg100 reaches 60
    rows += [_row(i, 60 + (i % 3), entropy=0.05, step_fraction=0.9) for i in range(101, 400)]
    found = _feed(detector, rows)
    assert len(found) == 1
    iteration, message = found[0]
    assert 140 <= iteration <= 160  # about patience iterations after the plateau began
    first = int(message.split("iterations (")[1].split("-")[0])
    expected = (max(0, 101 - first) * 0.3 + (iteration - max(first, 101) + 1) * 0.05) / 50
    assert "low entropy" in message and f"{expected:.3f}" in message
    assert "steps at the trust-region bound without gain" in message
    assert "skipped batches" not in message
    assert detector.stalls[0]["entropy"] == pytest.approx(expected)


def test_skipped_batches_are_named_and_high_entropy_is_not():
    detector = StallDetector(patience=40)
    rows = _learning(60)
    rows += [
        _row(i, 40.0, status="skipped_degenerate" if i % 4 else "accepted", entropy=0.5)
        for i in range(61, 200)
    ]
    ((_, message),) = _feed(detector, rows)
    assert "skipped batches" in message
    assert "low entropy" not in message and "trust-region bound" not in message


def test_rejected_updates_are_named():
    detector = StallDetector(patience=30)
    rows = _learning(40) + [_row(i, 30.0, status="rejected") for i in range(41, 120)]
    ((_, message),) = _feed(detector, rows)
    assert "rejected updates" in message


def test_small_steps_without_low_entropy_leave_the_cause_open():
    detector = StallDetector(patience=30)
    rows = [_row(i, 10 + 0.5 * i, step_fraction=0.1) for i in range(1, 41)]
    rows += [_row(i, 30.0, step_fraction=0.1) for i in range(41, 120)]
    ((_, message),) = _feed(detector, rows)
    assert "cause: not identified" in message
    assert "mean step fraction 0.10" in message


def test_a_solved_run_never_warns():
    detector = StallDetector(patience=30)
    rows = _learning(380) + [_row(i, 200.0, solved=True) for i in range(381, 600)]
    assert _feed(detector, rows) == []


def test_it_rearms_after_progress():
    detector = StallDetector(patience=30, min_gain=5.0)
    rows = _learning(40)  # up to 30
    rows += [_row(i, 30.0, entropy=0.01) for i in range(41, 120)]  # stall 1
    rows += [_row(i, 30.0 + (i - 119)) for i in range(120, 160)]  # progress to 70
    rows += [_row(i, 70.0, entropy=0.01) for i in range(160, 260)]  # stall 2
    found = _feed(detector, rows)
    assert len(found) == 2
    assert 60 <= found[0][0] <= 75 and found[1][0] >= 185


def test_rows_without_entropy_or_mean_do_not_break_it():
    detector = StallDetector(patience=10)
    rows = [{"iteration": i, "avg100": math.nan, "status": "waiting"} for i in range(1, 30)]
    rows += [{"iteration": i, "avg100": 20.0, "status": "updated"} for i in range(30, 60)]
    ((_, message),) = _feed(detector, rows)
    assert "entropy" not in message.split("cause:")[0]


def test_update_monitor_emits_a_stall_warning_given_rows():
    monitor = UpdateMonitor(stall=StallDetector(patience=20))
    rows = _learning(30) + [_row(i, 25.0, entropy=0.02) for i in range(31, 80)]
    with pytest.warns(StallWarning, match="low entropy"):
        for row in rows:
            monitor.add(row["iteration"], row["status"], row)
    assert len(monitor.warnings) == 1 and monitor.warnings[0].startswith("stall:")
    assert issubclass(StallWarning, UpdateMonitorWarning)  # the CLI shows it as one line


def test_update_monitor_without_rows_or_detector_counts_only():
    for monitor, with_rows in ((UpdateMonitor(), False), (UpdateMonitor(stall=None), True)):
        rows = _learning(30) + [_row(i, 25.0, entropy=0.02) for i in range(31, 400)]
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            for row in rows:
                monitor.add(row["iteration"], row["status"], row if with_rows else None)
        assert monitor.warnings == [] and monitor.counts["accepted"] == len(rows)


def test_resumed_rows_refill_the_window_without_warning():
    rows = _learning(30) + [_row(i, 25.0, entropy=0.02) for i in range(31, 200)]
    monitor = UpdateMonitor(stall=StallDetector(patience=20))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        monitor.load([r["status"] for r in rows[:35]], rows[:35])
    with pytest.warns(StallWarning):
        for row in rows[35:]:
            monitor.add(row["iteration"], row["status"], row)
    assert len(monitor.warnings) == 1


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(patience=1),
        dict(patience=2.5),
        dict(min_gain=0.0),
        dict(low_entropy=-1.0),
        dict(skipped_share=0.0),
        dict(bound_fraction=1.5),
        dict(fall_share=0.0),
    ],
)
def test_settings_are_validated(kwargs):
    with pytest.raises(ValueError):
        StallDetector(**kwargs)


def test_a_fall_from_the_best_is_named_and_a_plateau_is_not():
    """A mean that dropped far below its best is a fall (BipedalWalker: -38 to -117 within
    a few updates); a plateau at the best is not."""
    detector = StallDetector(patience=30)
    rows = [_row(i, -100 + 2 * i) for i in range(1, 31)]  # rises to -40
    rows += [_row(i, -117.0) for i in range(31, 120)]  # falls and stays down
    ((_, message),) = _feed(detector, rows)
    assert "a fall (the 100-episode mean from its best -40.0 to -117.0)" in message
    assert detector.stalls[0]["fall"] == pytest.approx(77.0)
    plateau = StallDetector(patience=30)
    ((_, message),) = _feed(
        plateau,
        [_row(i, -100 + 2 * i) for i in range(1, 31)] + [_row(i, -42.0) for i in range(31, 120)],
    )
    assert "a fall" not in message
