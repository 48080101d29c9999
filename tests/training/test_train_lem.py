"""End-to-end LEM runs on CartPole: a seeded learning test and the CLI's outputs."""

import csv
import math
import subprocess
import sys

import pytest

from torchrl_em import preset, train
from torchrl_em.training.metrics import COLUMNS


@pytest.mark.learning
def test_lem_paper_settings_solve_cartpole_within_200_iterations():
    result = train(
        preset("lem", "cartpole", "paper", seed=0), progress=False, stop_when_solved=True
    )
    assert result.solved_at is not None, f"not solved; last avg100 {result.rows[-1]['avg100']:.1f}"
    assert result.solved_at["iteration"] <= 200
    last = result.rows[-1]
    assert last["avg100"] >= 195


def test_training_improves_and_logs_every_iteration(tmp_path):
    config = preset("lem", "cartpole", "default", seed=1, iterations=80)
    result = train(config, out_dir=tmp_path, progress=False)
    assert [r["iteration"] for r in result.rows] == list(range(1, 81))
    assert result.rows[-1]["env_steps"] == 80 * config.batch_steps
    first = [r["mean_return"] for r in result.rows[:10] if r["mean_return"] == r["mean_return"]]
    assert result.rows[-1]["avg100"] > sum(first) / len(first) + 40
    # the status column of a real run: every applied update met the bound
    statuses = [r["status"] for r in result.rows]
    assert set(statuses) <= {"accepted", "rejected", "skipped_degenerate", "waiting"}, statuses
    accepted = [r for r in result.rows if r["status"] == "accepted"]
    assert len(accepted) >= 60
    assert all(0 < r["kl"] <= config.lem.delta for r in accepted)
    assert all(r.get("kl", 0) == 0 for r in result.rows if r["status"] != "accepted")


def test_adapt_lr_moves_the_learning_rate_and_logs_it():
    """Beyond the paper: with adapt_lr=2 on LEM's paper settings (Adam 1e-3, delta 1e-3)
    the rate after each update, in the lr column, is 1e-3 times a power of 2 and moves
    (CartPole's first steps sit near delta: it goes up and back down); every applied step
    still meets delta."""
    config = preset("lem", "cartpole", "paper", seed=0, iterations=12, lem=dict(adapt_lr=2.0))
    rows = train(config, progress=False).rows
    rates = [r["lr"] for r in rows if r["status"] == "accepted"]
    assert len(rates) >= 10
    powers = [math.log2(rate / 1e-3) for rate in rates]
    assert all(abs(k - round(k)) < 1e-4 for k in powers), rates
    assert len({round(k) for k in powers}) >= 2, rates
    assert all(0 < r["kl"] <= config.lem.delta for r in rows if r["status"] == "accepted")


def test_cli_writes_metrics_curve_and_weights(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "torchrl_em.cli", "train", "--algo", "lem", "--env", "cartpole"]
    cmd += ["--preset", "paper", "--seed", "0", "--iterations", "3", "--out", str(out)]
    cmd += ["--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "env steps" in proc.stdout
    with (out / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3
    required = ["iteration", "env_steps", "mean_return", "max_return", "episodes", "kl", "lambda"]
    assert set(required) <= set(rows[0]) and list(rows[0]) == COLUMNS
    assert rows[-1]["env_steps"] == "2400"
    assert (out / "curve.png").stat().st_size > 10_000
    import torch

    state = torch.load(out / "policy.pt", weights_only=True)
    assert any(v.dim() == 2 for v in state.values())


@pytest.mark.parametrize(
    "args, message",
    [
        (["--delta", "0"], "delta must be positive"),
        (["--kernel", "fisher"], "does not apply"),
        (["--mu", "1"], "mu must be"),
        (["--hidden", "a,b"], "comma-separated"),
        (["--env", "pong"], "invalid choice"),
        (["--workers", "0"], "workers must be >= 1"),
        (["--checkpoint-every", "-1"], "checkpoint_every must be >= 0"),
        (["--batch-steps", "801"], "must divide batch_steps"),
        (["--algo", "cbem", "--kernel", "rbf"], "kernel"),
    ],
)
def test_cli_rejects_bad_input(args, message, tmp_path):
    cmd = [sys.executable, "-m", "torchrl_em.cli", "train", "--out", str(tmp_path / "x"), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert not (tmp_path / "x").exists()


def test_normalize_values_reaches_the_critic_of_a_run(tmp_path):
    import torch

    config = preset(
        "lem",
        "cartpole",
        "default",
        seed=1,
        iterations=4,
        credit="gae",
        return_transform="rank",
        normalize_values=True,
    )
    assert config.lem.credit == "gae" and config.lem.normalize_values
    result = train(config, out_dir=tmp_path, progress=False, checkpoint_every=4)
    assert all(math.isfinite(r["value_loss"]) for r in result.rows if r["status"] == "accepted")
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    found = []

    def walk(node):
        if isinstance(node, dict):
            if "value_statistics" in node:
                found.append(node["value_statistics"])
            for value in node.values():
                walk(value)

    walk(state)
    assert found and found[0]["scale"] != 1.0  # PopArt's statistics moved and were saved
