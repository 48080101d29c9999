"""Seeded learning test of LEM with a Gaussian policy on Pendulum-v1 (continuous torque).

Budget: 25 iterations of b = 2000 steps (50,000 env steps, 10 fresh episodes per
iteration, mu = 10), the "paper" preset otherwise (Adam lr 1e-3, delta 1e-3, shifted
returns). A policy with sigma = 1 around a random mean scores about -1500 per 200-step
episode on seed 0; the solved level (-200) takes far longer than a CI budget. Threshold:
the mean return of the last 5 iterations beats that of the first 5 by at least 250.
Measured in the seed-0 run with these settings (machine shared with other jobs): first 5
iterations -1496, iterations 21-25 -1141, a gain of 355; 250 leaves room for float
differences between machines. The noise between 5-iteration means is much smaller: on
the plateau the same run reached later (iterations 36-50, about -1230) consecutive
5-iteration means differed by less than 10. The run then stays on that plateau (no
further gain by iteration 51 at these untuned settings).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_em import preset, train

GAIN = 250.0
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.learning
def test_lem_improves_pendulum_clearly_within_a_ci_budget():
    config = preset("lem", "pendulum", seed=0, iterations=25, batch_steps=2000, num_envs=10, mu=10)
    result = train(config, progress=False)
    returns = [r["mean_return"] for r in result.rows]
    assert len(returns) == 25
    first, last = sum(returns[:5]) / 5, sum(returns[-5:]) / 5
    assert last >= first + GAIN, f"first 5 iterations {first:.0f}, last 5 {last:.0f}: {returns}"
    accepted = [r for r in result.rows if r["status"] == "accepted"]
    assert len(accepted) >= 20
    assert all(0 < r["kl"] <= config.lem.delta * (1 + 1e-4) for r in accepted)


@pytest.mark.learning
def test_lem_pendulum_example_improves_in_ten_iterations():
    """examples/lem_pendulum.py (Adam lr 1e-2, delta 1e-2), 10 iterations of 2000 steps,
    run as a user would. Seed 0 measured here: -1517 -> -1261 (+256); asserted: +100."""
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / "lem_pendulum.py"), "--iterations", "10"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=EXAMPLES.parent,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    match = re.search(r"first mean return (-?[\d.]+)  final mean return (-?[\d.]+)", proc.stdout)
    assert match, proc.stdout
    first, final = float(match[1]), float(match[2])
    assert final > first + 100, proc.stdout
