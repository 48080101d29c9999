"""TorchRL loggers for training runs, and TorchRL's own console output kept off the bar.

:func:`make_logger` builds one of ``torchrl.record.loggers``' loggers (CSV, TensorBoard,
W&B, MLflow) by name; :class:`RowLogger` sends each ``metrics.csv`` row of
:func:`torchrl_em.training.train` to it, indexed by env steps (TorchRL's trainers index
by collected frames too). :func:`quiet_torchrl_info` lowers TorchRL's console logger to
warnings, so its INFO lines ("Initialized LazyTensorStorage with ...") no longer land in
the middle of a progress bar; warnings and errors still print.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import numbers
import os
import shutil
from collections.abc import Callable, Iterable
from pathlib import Path

from torchrl.record.loggers import Logger, get_logger

#: ``--logger`` choices: the backends of ``torchrl.record.loggers.get_logger``.
LOGGERS = ("csv", "tensorboard", "wandb", "mlflow")

#: The package each ``--logger`` needs (checked before the run starts, not at its first row).
_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}

#: ``metrics.csv`` columns that are bookkeeping, not metrics: not sent to the logger.
_NOT_LOGGED = {"iteration", "env_steps", "status"}


def make_logger(kind: str, log_dir: str | Path, exp_name: str = "torchrl_em") -> Logger:
    """``torchrl.record.loggers.get_logger(kind, ...)`` writing under ``log_dir``.

    ``csv`` writes ``log_dir/exp_name/scalars/<name>.csv``, ``tensorboard`` an events
    file under ``log_dir/exp_name``, ``wandb`` a run in ``log_dir`` (``WANDB_MODE=offline``
    keeps it local), ``mlflow`` a run in the tracking store ``log_dir/mlruns``.

    Examples:
        >>> import tempfile
        >>> from torchrl_em.training.loggers import make_logger
        >>> logger = make_logger("csv", tempfile.mkdtemp())
        >>> type(logger).__name__
        'CSVLogger'
    """
    if kind not in LOGGERS:
        raise ValueError(f"unknown logger {kind!r}; choose one of {list(LOGGERS)}")
    if kind == "mlflow":
        log_dir = Path(log_dir, "mlruns")
    extra = {"wandb_kwargs": {"project": "torchrl-em"}} if kind == "wandb" else {}
    return get_logger(kind, logger_name=str(log_dir), experiment_name=exp_name, **extra)


class RowLogger:
    """Logs the numeric cells of each training row through a TorchRL ``Logger``.

    The step is the row's ``env_steps``; NaN cells (no episode finished, no update) are
    skipped, so a curve in TensorBoard carries no false zeros. The logger's files are
    flushed after every row (a killed run keeps what it logged). Pass a zero-argument
    factory instead of a logger to open it only at the first row (``torchrl-em train``
    does, so that its ``--out`` is still empty when the run starts).

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> from torchrl.record.loggers import CSVLogger
        >>> from torchrl_em.training.loggers import RowLogger
        >>> folder = tempfile.mkdtemp()
        >>> RowLogger(CSVLogger("run", log_dir=folder)).log(
        ...     {"iteration": 1, "env_steps": 800, "mean_return": 21.5, "kl": float("nan")})
        >>> sorted(p.name for p in Path(folder, "run", "scalars").iterdir())
        ['mean_return.csv']
    """

    def __init__(self, logger: Logger | Callable[[], Logger], kind: str | None = None) -> None:
        #: the backend's name in :data:`LOGGERS` (``None``: not said)
        self.kind = kind
        self._logger = logger if isinstance(logger, Logger) else None
        self._factory = None if isinstance(logger, Logger) else logger

    @property
    def logger(self) -> Logger:
        if self._logger is None:
            self._logger = self._factory()
        return self._logger

    def log(self, row: dict, *, flush: bool = True) -> None:
        step = int(row["env_steps"])
        for key, value in row.items():
            if key in _NOT_LOGGED or not isinstance(value, numbers.Real):
                continue
            value = float(value)
            if math.isfinite(value):
                self.logger.log_scalar(key, value, step=step)
        if flush:
            self.flush()

    def flush(self) -> None:
        flush = getattr(getattr(self.logger, "experiment", None), "flush", None)
        if callable(flush):
            flush()

    __call__ = log


def row_logger(kind: str | None, out_dir: str | Path) -> RowLogger | None:
    """``torchrl-em train --logger KIND``: a :class:`RowLogger` writing under
    ``out_dir/KIND`` (opened at the first row), or ``None`` for no ``--logger``."""
    if kind is None:
        return None
    if kind not in LOGGERS:
        raise ValueError(f"unknown logger {kind!r}; choose one of {list(LOGGERS)}")
    package = _PACKAGES.get(kind)
    if package is not None and importlib.util.find_spec(package) is None:
        raise ValueError(f"--logger {kind} needs the {package} package: pip install {package}")
    return RowLogger(lambda: make_logger(kind, out_dir, exp_name=kind), kind)


#: Backends whose files only grow (CSV lines, TensorBoard events): rewritten on resume.
_FILE_LOGGERS = ("csv", "tensorboard")


def rewind_logger_outputs(
    out_dir: str | Path, rows: Iterable[dict], logger: RowLogger | None = None
) -> list[str]:
    """Make ``out_dir``'s CSV and TensorBoard logger outputs hold ``rows`` and nothing
    else (on resume); then log ``rows`` through ``logger`` if it is another backend.

    A run killed after its last checkpoint has logged iterations that the resumed run
    logs again, and TorchRL's file loggers only append. So ``out_dir/csv`` and
    ``out_dir/tensorboard`` are removed and written again with ``rows`` (the
    checkpoint's): through ``logger`` for its own backend, and through a fresh logger for
    a backend the earlier run used and this one does not (truncated to the checkpoint).
    The files then hold each iteration once, with the values of an uninterrupted run
    (TensorBoard's event wall times are those of the rewrite, in one new event file).
    W&B and MLflow keep their stores: TorchRL opens a new run in them on every start, and
    the resumed run logs ``rows`` there first, so it holds the whole history. Returns the
    folders rewritten.
    """
    rows = list(rows)
    current = getattr(logger, "kind", None)
    targets = [] if logger is None else [logger]
    rewritten = []
    for kind in _FILE_LOGGERS:
        folder = Path(out_dir, kind)
        if folder.is_dir() and not folder.is_symlink():
            shutil.rmtree(folder)
            rewritten.append(kind)
            if kind != current and (kind == "csv" or importlib.util.find_spec(kind)):
                targets.append(
                    RowLogger(lambda kind=kind: make_logger(kind, out_dir, exp_name=kind), kind)
                )
    for target in targets:
        for row in rows:
            target.log(row, flush=False)
        if rows:
            target.flush()
    return rewritten


def quiet_torchrl_info() -> None:
    """Show only TorchRL's warnings and errors on the console (not its INFO lines).

    Leaves the level alone when the user chose one through ``RL_LOGGING_LEVEL`` (TorchRL's
    own switch).

    Examples:
        >>> import logging
        >>> from torchrl_em.training.loggers import quiet_torchrl_info
        >>> quiet_torchrl_info()
        >>> logging.getLogger("torchrl").getEffectiveLevel() <= logging.WARNING
        True
    """
    if "RL_LOGGING_LEVEL" in os.environ:
        return
    torchrl_logger = logging.getLogger("torchrl")
    if torchrl_logger.getEffectiveLevel() < logging.WARNING:
        torchrl_logger.setLevel(logging.WARNING)
