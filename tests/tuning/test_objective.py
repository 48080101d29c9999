"""The tuner's objective: normalised area under the 100-episode-mean curve."""

import math
import random

import pytest

from torchrl_em.tuning.objective import curve_area, normalised, score_range


def rows(*points):
    return [{"env_steps": s, "avg100": a} for s, a in points]


def test_area_by_hand():
    # avg100 is NaN (counts as low) until the first episodes end, then held between rows.
    curve = rows((100, math.nan), (200, 97.5), (300, 195.0))
    # [0, 200): 0, [200, 300): 0.5, [300, 400]: 1 (held past the last row)
    assert curve_area(curve, 400, 0.0, 195.0) == pytest.approx((0.5 * 100 + 1.0 * 100) / 400)
    # clipped above high and below low
    assert curve_area(rows((10, 500.0)), 20, 0.0, 195.0) == pytest.approx(0.5)
    assert curve_area(rows((10, -50.0)), 20, 0.0, 195.0) == 0.0
    # the part past upto is ignored; budget only rescales
    assert curve_area(curve, 250, 0.0, 195.0, budget=500) == pytest.approx(0.5 * 50 / 500)


def test_solving_earlier_scores_higher_and_score_stays_in_unit_interval():
    rng = random.Random(0)
    checked = 0
    for _ in range(200):
        steps = sorted(rng.sample(range(1, 5000), 12))
        values = [rng.uniform(-50, 250) for _ in steps]
        curve = rows(*zip(steps, values, strict=True))
        score = curve_area(curve, 5000, 0.0, 195.0)
        assert 0.0 <= score <= 1.0
        better = rows(*zip(steps, [v + 10 for v in values], strict=True))
        assert curve_area(better, 5000, 0.0, 195.0) >= score
        checked += 1
    assert checked == 200
    early = rows((1000, 195.0))
    late = rows((1000, 100.0), (3000, 195.0))
    assert curve_area(early, 5000, 0, 195) > curve_area(late, 5000, 0, 195)
    assert curve_area(early, 5000, 0, 195) == pytest.approx(1 - 1000 / 5000)


def test_bad_input_is_an_error():
    with pytest.raises(ValueError, match="upto must be positive"):
        curve_area([], 0, 0.0, 1.0)
    with pytest.raises(ValueError, match="no score range"):
        score_range("pong")
    assert normalised(math.nan, 0, 1) == 0.0
