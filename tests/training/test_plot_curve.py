"""``curve.png``: env steps on the x-axis, iterations on top, the last value carried over
iterations without a finished episode, the 100-episode mean and the solve point."""

from __future__ import annotations

import math

import numpy as np

from torchrl_em.training.metrics import plot_curve

NAN = math.nan


def rows():
    # iterations of 104 steps; no episode finishes in iterations 2, 3 and 5
    means = [20.0, NAN, NAN, 60.0, NAN, 199.0]
    avg100 = [20.0, 20.0, 20.0, 40.0, 40.0, 196.0]
    return [
        {
            "iteration": i + 1,
            "env_steps": 104 * (i + 1),
            "mean_return": m,
            "max_return": m if m != m else m + 1,
            "avg100": a,
            "solved": i == 5,
        }
        for i, (m, a) in enumerate(zip(means, avg100, strict=True))
    ]


def test_curve_over_env_steps_carries_values_and_marks_the_solve_point(tmp_path):
    path = tmp_path / "curve.png"
    fig = plot_curve(rows(), path, title="LEM", threshold=195.0)
    assert path.stat().st_size > 10_000
    mean_ax, max_ax = fig.axes[:2]
    assert mean_ax.get_xlabel() == "environment steps"
    lines = {line.get_label(): line for line in mean_ax.get_lines()}
    mean = lines["mean return per iteration"]
    np.testing.assert_array_equal(mean.get_xdata(), [104, 208, 312, 416, 520, 624])
    np.testing.assert_array_equal(mean.get_ydata(), [20, 20, 20, 60, 60, 199])  # no gaps
    max_line = next(line for line in max_ax.get_lines() if "max" in line.get_label())
    assert not np.isnan(max_line.get_ydata()).any()
    np.testing.assert_array_equal(lines["100-episode mean"].get_ydata(), [20, 20, 20, 40, 40, 196])
    (solve,) = [line for name, line in lines.items() if name.startswith("solved:")]
    assert list(solve.get_xdata()) == [624] and list(solve.get_ydata()) == [196.0]
    assert "624 steps (it. 6)" in solve.get_label()
    # the iteration axis on top of each panel (secondary axes)
    tops = [child for ax in (mean_ax, max_ax) for child in ax.child_axes]
    assert [top.get_xlabel() for top in tops] == ["iteration", "iteration"]


def test_unsolved_run_with_csv_rows_has_no_solve_marker(tmp_path):
    data = [dict(r, solved=0.0) for r in rows()]  # read_metrics gives floats
    fig = plot_curve(data, tmp_path / "curve.png")
    labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert not any(label.startswith("solved:") for label in labels)
    assert "100-episode mean" in labels


def test_single_row_run_plots(tmp_path):
    fig = plot_curve(rows()[:1], tmp_path / "curve.png")
    assert not fig.axes[0].child_axes  # no iteration axis for a single point
