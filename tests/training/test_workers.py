"""Multiprocess collection: MultiSyncCollector workers, each a vector env, and the
background MultiAsyncCollector of ``async_collection``."""

import pytest
import torch

from torchrl_em import preset, train
from torchrl_em.data import MASK_KEY, EpisodeRepository
from torchrl_em.envs import make_env
from torchrl_em.trainers.collection import make_collector, shutdown_collector
from torchrl_em.training.algorithms import build_algorithm


@pytest.mark.parametrize("workers, async_collection", [(2, False), (1, True)])
def test_two_workers_give_whole_episodes_and_lose_no_step(workers, async_collection):
    config = preset("lem", "cartpole", batch_steps=240 // (3 - workers), num_envs=4, max_steps=60)
    algorithm = build_algorithm(config, make_env("cartpole", num_envs=1))
    _, collector = make_collector(config, algorithm.policy, workers, async_collection)
    repository = EpisodeRepository(capacity=10_000, max_steps=60)
    collected = stored = 0
    batches = iter(collector)
    try:
        for i, batch in enumerate(batches):
            collected += batch.numel()
            episodes = repository.extend(batch)
            if episodes is not None:
                mask = episodes[MASK_KEY]
                stored += int(mask.sum())
                follow = mask[:, 1:]
                torch.testing.assert_close(
                    episodes["next", "observation"][:, :-1][follow],
                    episodes["observation"][:, 1:][follow],
                )
                assert (episodes["observation"][:, 0].abs() <= 0.05 + 1e-6).all()  # reset states
                assert episodes["next", "done"].squeeze(-1)[mask].sum() == mask.shape[0]
            if i == 9:
                break
    finally:
        batches.close()
        shutdown_collector(collector)  # collector.shutdown() alone: pytest hangs at exit
    assert batch.shape[:-1].numel() == 4 * workers, batch.shape  # workers x 4 env copies
    assert stored + repository.assembler.pending_steps == collected == 2400 // (3 - workers)
    assert len(repository) > 20


def test_training_with_two_workers_pushes_weights_and_learns():
    config = preset("lem", "cartpole", "default", seed=0, batch_steps=208, iterations=40)
    result = train(config, progress=False, workers=2)
    first = [r["mean_return"] for r in result.rows[:5] if r["mean_return"] == r["mean_return"]]
    assert result.rows[-1]["avg100"] > sum(first) / len(first) + 15


def test_async_collection_overlaps_the_update_and_learns():
    config = preset("lem", "cartpole", "default", seed=0, batch_steps=208, iterations=40)
    result = train(config, progress=False, async_collection=True)
    first = [r["mean_return"] for r in result.rows[:5] if r["mean_return"] == r["mean_return"]]
    assert result.rows[-1]["avg100"] > sum(first) / len(first) + 15  # weights reach the worker
    with pytest.raises(ValueError, match="use it with workers=1"):
        train(config, progress=False, workers=2, async_collection=True)


def test_two_worker_run_killed_interrupted_resumed_and_a_finished_resume_exits(tmp_path):
    """With 2 workers a resume is not bit-exact (the workers' environments restart from
    fresh episodes; see ``train``'s docstring), but it keeps exactly the checkpoint's
    rows and finishes the run. A Ctrl-C sent to the whole process group (as a terminal
    does) stops it cleanly (exit 130, policy and checkpoint written) instead of killing
    the workers under it; resuming the finished run exits (it used to hang in TorchRL's
    collector shutdown) under a timeout."""
    import csv
    import os
    import signal
    import subprocess
    import sys
    import time

    run = tmp_path / "run"
    command = [sys.executable, "-m", "torchrl_em.cli", "train", "--preset", "paper", "--workers", "2"]
    command += ["--iterations", "16", "--checkpoint-every", "3", "--seed", "1"]  # 16: not 3k
    command += ["--no-progress", "--out", str(run)]

    def rows():
        with (run / "metrics.csv").open() as f:
            return [
                {k: v for k, v in r.items() if not k.endswith("seconds")} for r in csv.DictReader(f)
            ]

    def start_and_wait(extra, more_rows_than):
        proc = subprocess.Popen(
            [*command, *extra],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,  # its own process group, as a terminal's job
        )
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None:
            metrics = run / "metrics.csv"
            if (
                (run / "checkpoint.pt").exists()
                and metrics.exists()
                and len(metrics.read_text().splitlines()) > more_rows_than + 1
            ):
                return proc
            time.sleep(0.05)
        raise AssertionError(f"no progress in time (exit {proc.poll()})")

    proc = start_and_wait([], 6)  # 1. killed mid-way: resumes from its last checkpoint
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    saved = torch.load(run / "checkpoint.pt", weights_only=True)["iteration"]
    assert 3 <= saved < 16, "the run was not killed mid-way"
    kept = rows()[:saved]

    proc = start_and_wait(["--resume"], saved + 1)  # 2. Ctrl-C to the process group
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    stopped = torch.load(run / "checkpoint.pt", weights_only=True)["iteration"]
    assert saved < stopped == len(rows()) < 16
    assert rows()[:saved] == kept
    assert (run / "policy.pt").exists()
    kept = rows()

    resumed = subprocess.run([*command, "--resume"], capture_output=True, text=True, timeout=240)
    assert resumed.returncode == 0, resumed.stderr  # 3. to the end
    finished = rows()
    assert finished[:stopped] == kept
    assert [int(r["iteration"]) for r in finished] == list(range(1, 17))

    again = subprocess.run([*command, "--resume"], capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr  # 4. a finished run: exits, changes nothing
    assert rows() == finished
