"""``train(eval_every=...)``: greedy evaluation episodes logged as ``greedy_mean``."""

import math

import pytest
from torchrl.envs.utils import ExplorationType

from torchrl_em import preset, train
from torchrl_em.envs.rollout import run_episodes
from torchrl_em.training.metrics import read_metrics

TIMING = {"seconds", "collect_seconds", "update_seconds", "greedy_mean"}


def _config():
    return preset("lem", "cartpole", "default", seed=3, iterations=7)


def test_greedy_evaluations_are_logged_and_leave_the_run_unchanged(tmp_path):
    plain = train(_config(), progress=False)
    evaluated = train(_config(), out_dir=tmp_path, progress=False, eval_every=3, eval_episodes=2)
    assert len(plain.rows) == len(evaluated.rows) == 7
    applied = sum(r["status"] == "accepted" for r in plain.rows)
    assert applied >= 4  # the policy changed between evaluations
    for a, b in zip(plain.rows, evaluated.rows, strict=True):
        assert {k: v for k, v in a.items() if k not in TIMING} == {
            k: v for k, v in b.items() if k not in TIMING
        }
    # every 3rd iteration and the last one
    logged = [r["iteration"] for r in evaluated.rows if "greedy_mean" in r]
    assert logged == [3, 6, 7]
    assert all(math.isfinite(r["greedy_mean"]) for r in evaluated.rows if "greedy_mean" in r)
    # metrics.csv holds the column, empty where nothing was evaluated
    rows = read_metrics(tmp_path / "metrics.csv")
    assert [r["iteration"] for r in rows if r["greedy_mean"] == r["greedy_mean"]] == [3, 6, 7]
    # the last value is the greedy return of the final policy on evaluate's seeds
    final = run_episodes(
        _config(), evaluated.actor, 2, ExplorationType.DETERMINISTIC, progress=False
    )
    assert evaluated.rows[-1]["greedy_mean"] == pytest.approx(final.mean)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(eval_every=-1), "eval_every must be >= 0"),
        (dict(eval_every=2, eval_episodes=0), "eval_episodes must be >= 1"),
    ],
)
def test_bad_evaluation_settings_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        train(_config(), progress=False, **kwargs)
