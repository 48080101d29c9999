"""One process per run directory (``DIR/.lock``), and logger outputs that hold one run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

import torchrl_em.trainers.run as run_module
from torchrl_em import preset, train
from torchrl_em.cli import main
from torchrl_em.training.run_dir import LOCK_FILE, RunDirectoryLocked, run_directory_lock

TRAIN = [sys.executable, "-m", "torchrl_em.cli", "train", "--no-progress", "--iterations", "3"]

HOLD = (
    "import sys, time\n"
    "from torchrl_em.training.run_dir import run_directory_lock\n"
    "with run_directory_lock(sys.argv[1]):\n"
    "    print('locked', flush=True)\n"
    "    time.sleep(120)\n"
)


def _snapshot(root):
    found = {}
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            path = os.path.join(dirpath, name)
            with open(path, "rb") as f:
                found[os.path.relpath(path, root)] = f.read()
    return found


@pytest.fixture
def holder(tmp_path):
    """Another process holding ``tmp_path/run``'s lock."""
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(run)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "locked"
    yield run, proc
    if proc.poll() is None:
        proc.kill()
    proc.wait()


def test_a_second_process_is_refused_and_writes_nothing(holder, tmp_path):
    run, proc = holder
    (run / "metrics.csv").write_text("iteration\n1\n")
    before = _snapshot(tmp_path)
    for extra in ([], ["--resume"]):
        second = subprocess.run(
            [*TRAIN, "--out", str(run), *extra], capture_output=True, text=True, timeout=120
        )
        assert second.returncode == 2, second.stderr
        assert f"is in use by process {proc.pid} on " in second.stderr
        assert "Traceback" not in second.stderr
        assert _snapshot(tmp_path) == before  # the holder's files untouched


def test_train_from_python_is_refused_while_another_process_holds_the_directory(holder):
    run, proc = holder
    with pytest.raises(RunDirectoryLocked, match=f"in use by process {proc.pid}"):
        train(preset("lem", "cartpole", iterations=1), out_dir=run, progress=False)
    assert sorted(p.name for p in run.iterdir()) == [LOCK_FILE]  # the holder's lock only


def test_a_lock_left_by_a_killed_process_is_taken_over(holder, capsys):
    run, proc = holder
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (run / LOCK_FILE).exists()  # left behind, naming the dead process
    result = train(
        preset("lem", "cartpole", iterations=2, batch_steps=200), out_dir=run, progress=False
    )
    assert len(result.rows) == 2
    err = capsys.readouterr().err
    assert f"locked by process {proc.pid} on " in err and "no longer running" in err
    assert not (run / LOCK_FILE).exists()  # released at the end


def test_two_training_processes_on_one_directory(tmp_path):
    """The real case: a long run, then a second ``--resume`` on its directory."""
    run = tmp_path / "run"
    first = subprocess.Popen(
        [*TRAIN[:-1], "400", "--batch-steps", "200", "--out", str(run)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 120
        while not (run / "metrics.csv").exists() and time.time() < deadline:
            assert first.poll() is None, first.stderr.read()
            time.sleep(0.05)
        second = subprocess.run(
            [*TRAIN, "--out", str(run), "--resume"], capture_output=True, text=True, timeout=120
        )
        assert second.returncode == 2
        assert f"is in use by process {first.pid}" in second.stderr
        assert first.poll() is None  # the first run goes on
    finally:
        first.send_signal(signal.SIGTERM)
        first.wait(timeout=120)
    assert not (run / LOCK_FILE).exists()


def test_the_lock_is_released_and_created_directories_removed_on_refusal(tmp_path):
    run = tmp_path / "a" / "b"
    with pytest.raises(ValueError, match="must be >= 1"):
        train(preset("lem", "cartpole", iterations=1), out_dir=run, workers=0)
    with pytest.raises(RunDirectoryLocked), run_directory_lock(run):
        with run_directory_lock(run):  # the same process twice: refused as well
            pass
    assert not (tmp_path / "a").exists()


# --- logger outputs -----------------------------------------------------------------------


class _Interrupt(Exception):
    pass


def _scalars(run, kind):
    if kind == "csv":
        folder = run / "csv" / "scalars"
        return {p.stem: p.read_text() for p in sorted(folder.glob("*.csv"))}
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = list((run / "tensorboard").rglob("events.out.tfevents.*"))
    assert len(files) == 1, files
    accumulator = EventAccumulator(str(files[0].parent))
    accumulator.Reload()
    return {
        tag: [(e.step, e.value) for e in accumulator.Scalars(tag)]
        for tag in accumulator.Tags()["scalars"]
        if not tag.endswith("seconds")
    }


@pytest.mark.parametrize("kind", ["csv", "tensorboard"])
def test_resume_rewrites_logger_outputs_to_equal_an_uninterrupted_run(tmp_path, monkeypatch, kind):
    if kind == "tensorboard":
        pytest.importorskip("tensorboard")
    config = preset("lem", "cartpole", seed=1, iterations=6, batch_steps=400)
    train(config, out_dir=tmp_path / "full", progress=False, logger=kind)

    build = run_module.make_trainer

    def build_and_break(*args, **kwargs):
        trainer = build(*args, **kwargs)
        step, calls = trainer.update.step, [0]

        def step_until_killed(data):
            calls[0] += 1
            if calls[0] == 6:  # iterations 4 and 5 logged after the checkpoint of 3
                raise _Interrupt
            return step(data)

        trainer.update.step = step_until_killed
        return trainer

    monkeypatch.setattr(run_module, "make_trainer", build_and_break)
    with pytest.raises(_Interrupt):
        train(config, out_dir=tmp_path / "cut", progress=False, checkpoint_every=3, logger=kind)
    monkeypatch.setattr(run_module, "make_trainer", build)
    cut = tmp_path / "cut"
    if kind == "csv":
        assert len((cut / "csv" / "scalars" / "avg100.csv").read_text().splitlines()) == 5
    train(config, out_dir=cut, progress=False, checkpoint_every=3, resume=True, logger=kind)
    full, resumed = _scalars(tmp_path / "full", kind), _scalars(cut, kind)
    if kind == "csv":
        for name in ("seconds", "collect_seconds", "update_seconds"):
            full.pop(name), resumed.pop(name)
        assert len(resumed["avg100"].splitlines()) == 6
    assert resumed == full


def test_overwrite_clears_the_logger_outputs(tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "--no-progress", "--iterations", "2", "--batch-steps", "200"]
    assert main([*args, "--out", str(run), "--logger", "csv"]) == 0
    stale = run / "tensorboard" / "events.out.tfevents.old"
    stale.parent.mkdir()
    stale.write_text("an earlier run's events")
    assert main([*args, "--out", str(run), "--logger", "csv", "--overwrite"]) == 0
    assert not stale.parent.exists()
    assert len((run / "csv" / "scalars" / "avg100.csv").read_text().splitlines()) == 2


def test_sigkill_then_resume_logs_each_iteration_once(tmp_path):
    """The real case: ``--logger csv``, SIGKILL after the checkpoint, ``--resume``."""
    import csv

    run = tmp_path / "run"
    command = [*TRAIN[:-1], "12", "--batch-steps", "200", "--checkpoint-every", "3"]
    command += ["--logger", "csv", "--seed", "4", "--out", str(run)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = run / "csv" / "scalars" / "avg100.csv"
    deadline = time.time() + 180
    while time.time() < deadline and proc.poll() is None:
        if (run / "checkpoint.pt").exists() and log.exists():
            if len(log.read_text().splitlines()) >= 5:  # iterations logged past the checkpoint
                break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    logged = len(log.read_text().splitlines())
    import torch

    saved = torch.load(run / "checkpoint.pt", weights_only=True)["iteration"]
    assert logged > saved  # rows past the checkpoint: the resumed run logs them again
    resumed = subprocess.run([*command, "--resume"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    with (run / "metrics.csv").open() as f:
        steps = [row["env_steps"] for row in csv.DictReader(f)]
    lines = log.read_text().splitlines()
    assert len(steps) == 12 and len(lines) == 12, (logged, lines)
    assert [line.split(",")[0] for line in lines] == steps  # once each, in order


def test_a_filesystem_without_locks_warns_and_runs(tmp_path, monkeypatch, capsys):
    import errno

    import torchrl_em.training.run_dir as run_dir

    def no_locks(fd, operation):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(run_dir.fcntl, "lockf", no_locks)
    with run_directory_lock(tmp_path / "run") as out:
        assert (out / LOCK_FILE).exists()
    assert "cannot lock" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
