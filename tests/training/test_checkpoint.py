"""Checkpoints: a run killed mid-training resumes and ends with the same metrics."""

import csv
import signal
import subprocess
import sys
import time

import pytest
import torch

import torchrl_em.training.loop as loop
from torchrl_em.training import preset, train
from torchrl_em.training.checkpoint import CheckpointError, load_checkpoint

TIMING = {"seconds"}  # and every "*_seconds" column


def _learning_columns(rows):
    """Rows without wall-clock columns, NaN made comparable."""
    return [
        {
            k: None if v != v else v
            for k, v in row.items()
            if k not in TIMING and not k.endswith("_seconds")
        }
        for row in rows
    ]


def _read(path):
    with open(path) as f:
        return _learning_columns(list(csv.DictReader(f)))


def test_sigkill_mid_training_then_resume_matches_uninterrupted(tmp_path):
    args = [
        "--algo",
        "lem",
        "--iterations",
        "24",
        "--seed",
        "2",
        "--checkpoint-every",
        "3",
        "--no-progress",
    ]
    base = [sys.executable, "-m", "torchrl_em.cli", "train", *args]
    full, killed = tmp_path / "full", tmp_path / "killed"
    subprocess.run([*base, "--out", str(full)], check=True, capture_output=True, timeout=180)

    proc = subprocess.Popen(
        [*base, "--out", str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 120
    while time.time() < deadline:
        metrics = killed / "metrics.csv"
        if (
            (killed / "checkpoint.pt").exists()
            and metrics.exists()
            and len(metrics.read_text().splitlines()) >= 12
        ):
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    interrupted_rows = len((killed / "metrics.csv").read_text().splitlines()) - 1
    assert 0 < interrupted_rows < 24, "the run was not interrupted mid-way"

    resumed = subprocess.run(
        [*base, "--out", str(killed), "--resume"], capture_output=True, text=True, timeout=180
    )
    assert resumed.returncode == 0, resumed.stderr
    assert _read(killed / "metrics.csv") == _read(full / "metrics.csv")


class _Interrupt(Exception):
    pass


@pytest.mark.parametrize(
    "algo, env, overrides",
    [
        ("trpo", "cartpole", dict(batch_steps=400)),
        ("cbem", "lunarlander", dict(batch_steps=400, num_envs=8, mu=8, hidden=(16, 16))),
        ("lem", "lunarlander", dict(batch_steps=400, num_envs=8, mu=8, hidden=(16, 16))),
    ],
)
def test_interrupted_run_resumes_identically(tmp_path, monkeypatch, algo, env, overrides):
    config = preset(algo, env, seed=1, iterations=8, **overrides)
    full = train(config, out_dir=tmp_path / "full", progress=False)

    build = loop.build_algorithm

    def build_and_break(*args, **kwargs):
        algorithm = build(*args, **kwargs)
        step, calls = algorithm.update.step, [0]

        def step_until_interrupted(data):
            calls[0] += 1
            if calls[0] == 7:
                raise _Interrupt
            return step(data)

        algorithm.update.step = step_until_interrupted
        return algorithm

    monkeypatch.setattr(loop, "build_algorithm", build_and_break)
    with pytest.raises(_Interrupt):
        train(config, out_dir=tmp_path / "cut", progress=False, checkpoint_every=2)
    monkeypatch.setattr(loop, "build_algorithm", build)
    assert load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["iteration"] == 6
    resumed = train(
        config, out_dir=tmp_path / "cut", progress=False, checkpoint_every=2, resume=True
    )
    assert resumed.resumed_from == 6
    assert _learning_columns(resumed.rows) == _learning_columns(full.rows)
    for p, q in zip(resumed.actor.parameters(), full.actor.parameters(), strict=True):
        assert torch.equal(p, q)


def test_corrupt_checkpoint_is_a_clear_error(tmp_path):
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        train(
            preset("lem", "cartpole", iterations=2), out_dir=tmp_path, progress=False, resume=True
        )
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torchrl_em.cli",
            "train",
            "--iterations",
            "2",
            "--out",
            str(tmp_path),
            "--resume",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "corrupt" in proc.stderr


def test_checkpoint_from_other_settings_is_refused(tmp_path):
    train(
        preset("lem", "cartpole", iterations=2),
        out_dir=tmp_path,
        progress=False,
        checkpoint_every=1,
    )
    with pytest.raises(CheckpointError, match="different configuration"):
        train(
            preset("lem", "cartpole", iterations=3), out_dir=tmp_path, progress=False, resume=True
        )


def test_checkpoints_need_an_output_directory():
    with pytest.raises(ValueError, match="output directory"):
        train(preset("lem", "cartpole", iterations=2), progress=False, checkpoint_every=1)
