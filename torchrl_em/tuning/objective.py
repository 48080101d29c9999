"""The tuner's objective: normalised area under the 100-episode-mean curve.

For one run with budget ``B`` environment steps,

    score = (1 / B) * integral_0^B  clip((avg100(s) - low) / (high - low), 0, 1)  ds

where ``avg100(s)`` is the mean undiscounted return of the last 100 finished episodes
after ``s`` environment steps (the quantity the solve criterion uses), held constant
between iterations (it changes only when an iteration ends) and at ``low`` before the
first episode ends; ``high`` is the solve threshold and ``low`` a reference floor per
environment (:data:`SCORE_RANGES`). The score lies in ``[0, 1]``: 1 would be solved from
the first step, and a run that solves at ``s*`` steps and stays solved scores at least
``1 - s*/B``. So it rewards sample efficiency (solving early) and still ranks runs that
never solve by how far they got. A run that solves early is stopped (``stop_when_solved``)
and counted as solved for the rest of its budget: the score assumes a solved policy
stays solved, as the env-steps-to-solve metric does.

A trial's objective is the mean score over its tuning seeds (maximised).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: ``env -> (low, high)`` of the normalised score. ``high`` is the solve threshold
#: (BipedalWalker has none in the paper; 300 is gymnasium's). ``low`` is about a random
#: policy's 100-episode mean (CartPole ~20, LunarLander ~-180) rounded down.
SCORE_RANGES: dict[str, tuple[float, float]] = {
    "cartpole": (0.0, 195.0),
    "lunarlander": (-200.0, 200.0),
    "lunarlander-t200": (-200.0, 200.0),
    "bipedalwalker-t200": (-120.0, 300.0),
    # Continuous control (beyond the paper). Pendulum: a random policy ~-1200, solved -200;
    # MuJoCo: ~0 at random, gymnasium's reward thresholds 3800 / 4800 as the top.
    "pendulum": (-1400.0, -200.0),
    "lunarlander-continuous": (-200.0, 200.0),
    "lunarlander-continuous-t200": (-200.0, 200.0),
    "bipedalwalker-continuous": (-120.0, 300.0),
    "bipedalwalker-continuous-t200": (-120.0, 300.0),
    "hopper": (0.0, 3800.0),
    "halfcheetah": (-300.0, 4800.0),
}


def normalised(value: float, low: float, high: float) -> float:
    """``value`` mapped to ``[0, 1]`` between ``low`` and ``high``; NaN (no episode yet) -> 0."""
    if math.isnan(value):
        return 0.0
    return min(1.0, max(0.0, (value - low) / (high - low)))


def curve_area(
    rows: Sequence[dict], upto: float, low: float, high: float, *, budget: float | None = None
) -> float:
    """``integral_0^upto`` of the normalised 100-episode mean, divided by ``budget``
    (default ``upto``).

    ``rows`` are the training loop's metrics rows (``env_steps``, ``avg100``), in order.
    Past the last row the curve is extended with its last value.
    """
    if upto <= 0:
        raise ValueError(f"upto must be positive, got {upto}")
    budget = upto if budget is None else budget
    area, previous_steps, value = 0.0, 0.0, 0.0
    for row in rows:
        steps = min(float(row["env_steps"]), upto)
        area += value * max(0.0, steps - previous_steps)  # held since the last iteration
        previous_steps = max(previous_steps, steps)
        value = normalised(float(row["avg100"]), low, high)
        if steps >= upto:
            break
    area += value * max(0.0, upto - previous_steps)
    return area / budget


def score_range(env: str) -> tuple[float, float]:
    try:
        return SCORE_RANGES[env]
    except KeyError:
        raise ValueError(f"no score range for env {env!r}; known: {sorted(SCORE_RANGES)}") from None
