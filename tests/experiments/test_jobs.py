"""``reproduce --jobs N``: runs in parallel processes give the serial runs' results; a
failed run is named; SIGINT saves every running run and a rerun resumes them."""

import csv
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import learning_columns
from torchrl_em.experiments.jobs import RunsFailed
from torchrl_em.experiments.reproduce import reproduce

RUNS = ["lem-seed0", "lem-seed1", "trpo-seed0", "trpo-seed1"]  # the order they start in


def _metrics(run_dir):
    with open(run_dir / "metrics.csv") as f:
        return learning_columns(list(csv.DictReader(f)))


def test_parallel_runs_equal_serial_runs(tmp_path):
    common = dict(algos=["lem", "trpo"], seeds=[0, 1], budget=0.015, progress=False)
    serial = reproduce("cartpole", out_dir=tmp_path / "serial", **common)
    parallel = reproduce("cartpole", out_dir=tmp_path / "parallel", jobs=3, **common)
    for run in RUNS:
        rows = _metrics(tmp_path / "parallel" / "runs" / run)
        assert len(rows) == 3  # budget 0.015 of 200 iterations
        assert rows == _metrics(tmp_path / "serial" / "runs" / run)
    table = [line.split("|")[:5] for line in serial.read_text().splitlines()]
    assert table == [line.split("|")[:5] for line in parallel.read_text().splitlines()]


def test_a_failed_run_is_named_and_the_others_finish(tmp_path):
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "lem-seed0").write_text("a file where the run directory goes")
    with pytest.raises(RunsFailed, match="lem-seed0") as failure:
        reproduce("cartpole", ["lem", "trpo"], [0], tmp_path, budget=0.01, jobs=2, progress=False)
    assert "trpo-seed0" not in str(failure.value)
    assert (tmp_path / "runs" / "trpo-seed0" / "result.json").is_file()


def test_jobs_must_be_positive(tmp_path):
    cmd = [sys.executable, "-m", "torchrl_em.cli", "reproduce", "--jobs", "0"]
    proc = subprocess.run([*cmd, "--out", str(tmp_path / "r")], capture_output=True, text=True)
    assert proc.returncode == 2 and "jobs must be >= 1" in proc.stderr
    assert not (tmp_path / "r").exists()


def test_sigint_saves_every_running_run_and_a_rerun_resumes(tmp_path):
    """One SIGINT to the parent (as a Ctrl-C would be, the children having left the
    terminal's process group) is forwarded once to each running child: each finishes its
    iteration, saves, and the command exits 130 naming them; the TRPO runs never started.
    The rerun resumes both and ends with the uninterrupted runs' metrics."""
    cmd = [sys.executable, "-m", "torchrl_em.cli", "reproduce", "--algos", "lem,trpo"]
    cmd += ["--seeds", "0,1", "--budget", "0.2", "--jobs", "2", "--no-progress"]
    out = tmp_path / "cut"
    proc = subprocess.Popen([*cmd, "--out", str(out)], stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 240
    started = [out / "runs" / run / "metrics.csv" for run in RUNS[:2]]
    while time.time() < deadline and proc.poll() is None:
        if all(p.exists() and len(p.read_text().splitlines()) > 2 for p in started):
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the runs ended before they could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 130, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("interrupted by SIGINT; runs saved: "), stderr
    assert "lem-seed0" in last and "lem-seed1" in last and "rerun" in last
    for run in ("lem-seed0", "lem-seed1"):
        assert (out / "runs" / run / "checkpoint.pt").is_file()
        assert 2 <= len(_metrics(out / "runs" / run)) < 40
    assert not (out / "runs" / "trpo-seed0").exists() and not (out / "runs" / "trpo-seed1").exists()

    resumed = subprocess.run([*cmd, "--out", str(out)], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    full = tmp_path / "full"
    reproduce("cartpole", ["lem"], [0, 1], full, budget=0.2, progress=False)
    for run in ("lem-seed0", "lem-seed1"):
        assert _metrics(out / "runs" / run) == _metrics(full / "runs" / run)
