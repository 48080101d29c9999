"""``torchrl-em train --logger``: rows through ``torchrl.record.loggers`` (TensorBoard read
back with its EventAccumulator), and TorchRL's INFO lines kept off the progress bar."""

from __future__ import annotations

import csv
import logging
import math

import pytest

from torchrl_em import preset, train
from torchrl_em.cli import main
from torchrl_em.training.loggers import LOGGERS, RowLogger, make_logger, row_logger

TRAIN = ["train", "--algo", "lem", "--preset", "default", "--iterations", "4", "--no-progress"]


def metrics(out):
    with (out / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def test_tensorboard_logger_writes_events_that_read_back(tmp_path):
    pytest.importorskip("tensorboard", reason="tensorboard is in the test extra")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "run"
    assert main([*TRAIN, "--out", str(out), "--logger", "tensorboard"]) == 0
    (events,) = (out / "tensorboard").glob("events.out.tfevents.*")
    accumulator = EventAccumulator(str(events.parent))
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    assert {"mean_return", "avg100", "kl", "episodes"} <= tags
    rows = metrics(out)  # metrics.csv is still written, one row per iteration
    assert len(rows) == 4
    logged = accumulator.Scalars("mean_return")
    expected = [(int(r["env_steps"]), float(r["mean_return"])) for r in rows if r["mean_return"]]
    assert [(e.step, round(e.value, 3)) for e in logged] == [(s, round(v, 3)) for s, v in expected]


def test_csv_logger_writes_one_file_per_metric(tmp_path):
    out = tmp_path / "run"
    assert main([*TRAIN, "--out", str(out), "--logger", "csv"]) == 0
    scalars = out / "csv" / "scalars"
    lines = (scalars / "avg100.csv").read_text().strip().splitlines()
    assert len(lines) == 4
    steps = [int(line.split(",")[0]) for line in lines]
    assert steps == [int(r["env_steps"]) for r in metrics(out)]


def test_wandb_logger_offline(tmp_path, monkeypatch):
    pytest.importorskip("wandb", reason="wandb is not installed (pip install wandb)")
    monkeypatch.setenv("WANDB_MODE", "offline")
    out = tmp_path / "run"
    assert main([*TRAIN, "--out", str(out), "--logger", "wandb"]) == 0
    assert any((out / "wandb").rglob("*.wandb"))


def test_a_missing_logger_package_is_said_before_the_run(tmp_path, capsys):
    import importlib.util

    if importlib.util.find_spec("mlflow") is not None:
        pytest.skip("mlflow is installed here")
    out = tmp_path / "run"
    with pytest.raises(SystemExit):
        main([*TRAIN, "--out", str(out), "--logger", "mlflow"])
    assert "--logger mlflow needs the mlflow package" in capsys.readouterr().err
    assert not (out / "metrics.csv").exists()  # nothing ran


def test_bad_logger_is_refused(capsys):
    with pytest.raises(SystemExit):
        main([*TRAIN, "--logger", "visdom"])
    assert "invalid choice: 'visdom'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown logger 'visdom'"):
        make_logger("visdom", "x")
    assert row_logger(None, "x") is None
    assert set(LOGGERS) == {"csv", "tensorboard", "wandb", "mlflow"}


def test_row_logger_skips_nan_and_bookkeeping_cells():
    calls = []

    class Recorder:
        def log_scalar(self, name, value, step=None):
            calls.append((name, value, step))

    rows = RowLogger(lambda: Recorder())
    rows({"iteration": 1, "env_steps": 10, "status": "waiting", "mean_return": math.nan})
    rows({"iteration": 2, "env_steps": 20, "mean_return": 9.0, "solved": False})
    assert calls == [("mean_return", 9.0, 20), ("solved", 0.0, 20)]


class Records(logging.Handler):
    """Collects what TorchRL's logger emits (it does not propagate, so caplog sees nothing)."""

    def __init__(self):
        super().__init__(logging.NOTSET)
        self.messages = []

    def emit(self, record):
        self.messages.append((record.levelno, record.getMessage()))


@pytest.fixture
def torchrl_records(monkeypatch):
    monkeypatch.delenv("RL_LOGGING_LEVEL", raising=False)
    torchrl_logger = logging.getLogger("torchrl")
    before = torchrl_logger.level
    torchrl_logger.setLevel(logging.INFO)  # TorchRL's default (setLevel clears the cache)
    records = Records()
    torchrl_logger.addHandler(records)
    yield records
    torchrl_logger.removeHandler(records)
    torchrl_logger.setLevel(before)


def test_progress_bar_run_emits_no_torchrl_info_line(torchrl_records):
    train(preset("lem", "cartpole", "default", iterations=3), progress=False)
    storage = [m for level, m in torchrl_records.messages if "LazyTensorStorage" in m]
    assert storage and logging.INFO in {lvl for lvl, _ in torchrl_records.messages}  # as before
    torchrl_records.messages.clear()
    train(preset("lem", "cartpole", "default", iterations=3), progress=True)
    assert not [m for level, m in torchrl_records.messages if level < logging.WARNING]
    assert logging.getLogger("torchrl").isEnabledFor(logging.WARNING)  # warnings still print


def test_rl_logging_level_still_wins(monkeypatch):
    monkeypatch.setenv("RL_LOGGING_LEVEL", "DEBUG")
    torchrl_logger = logging.getLogger("torchrl")
    before = torchrl_logger.level
    torchrl_logger.setLevel(logging.DEBUG)
    try:
        train(preset("lem", "cartpole", "default", iterations=1), progress=True)
        assert torchrl_logger.level == logging.DEBUG
    finally:
        torchrl_logger.setLevel(before)
