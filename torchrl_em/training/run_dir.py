"""The output directory of a run: checked before anything is written, never clobbered.

``train(out_dir=...)`` (and ``torchrl-em train --out``) writes ``RUN_FILES`` there. A
directory that already holds files is only used when asked:

- ``resume=True`` (``--resume``): continue from its ``checkpoint.pt``; an error if it
  has none;
- ``overwrite=True`` (``--overwrite``): start again, removing the earlier run's files
  (``RUN_FILES``, the old checkpoint included; other files are left alone);
- neither: an error naming both options.

A run directory belongs to one process at a time: :func:`run_directory_lock` takes
``DIR/.lock`` (a POSIX record lock on a file naming the owner's PID and host) before
anything is written. The kernel drops the lock when its process ends, however it ends
(SIGKILL included), so a ``.lock`` file left by a dead process is taken over, with a
message; a second live process is refused with :class:`RunDirectoryLocked`.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
import socket
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

CHECKPOINT_FILE = "checkpoint.pt"

#: The lock file of a run directory (not a run file: ignored by the emptiness check).
LOCK_FILE = ".lock"

#: Folders of ``--logger`` outputs (``DIR/csv``, ``DIR/tensorboard``, ...): run files too.
LOGGER_DIRS = ("csv", "tensorboard", "wandb", "mlflow")

#: Files a run writes in its output directory.
RUN_FILES = (
    "metrics.csv",
    "curve.png",
    "policy.pt",
    "config.json",
    "provenance.json",
    CHECKPOINT_FILE,
    CHECKPOINT_FILE + ".tmp",
)


def check_writable_directory(out: Path) -> None:
    """Raise ``ValueError`` unless ``out`` is, or can be created as, a writable directory.

    Creates nothing: the nearest existing ancestor must be a writable directory.
    """
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is an existing file, not a directory")
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise ValueError(f"--out {out} lies under {probe}, which is a file, not a directory")
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: no permission to write in {probe}")


def prepare_run_directory(out: Path, *, resume: bool, overwrite: bool) -> Path | None:
    """Check ``out`` for a run started with these options; returns the checkpoint to
    resume from (``None``: a fresh start). Writes nothing and removes nothing (see
    :func:`clear_run_files`).

    Raises:
        ValueError: ``out`` unusable (a file, under a file, not writable), both options,
            ``resume`` without a checkpoint, or files there and neither option.
    """
    if resume and overwrite:
        raise ValueError("--resume continues a run and --overwrite starts it again: give one")
    check_writable_directory(out)
    checkpoint = out / CHECKPOINT_FILE
    if resume:
        if not checkpoint.is_file():
            has_files = out.is_dir() and any(p.name != LOCK_FILE for p in out.iterdir())
            fix = (
                "give --overwrite instead to start the run there again"
                if has_files
                else "run without --resume to start a new run there"
            )
            raise ValueError(
                f"--resume: {out} holds no {CHECKPOINT_FILE} to continue from (runs write one "
                f"every --checkpoint-every iterations); {fix}"
            )
        return checkpoint
    if overwrite or not out.is_dir():
        return None
    present = sorted(p.name for p in out.iterdir() if p.name != LOCK_FILE)
    if present:
        shown = ", ".join(present[:5]) + (", ..." if len(present) > 5 else "")
        raise ValueError(
            f"--out {out} is not empty ({shown}): give --resume to continue the run there, "
            "--overwrite to start it again, or another --out"
        )
    return None


def clear_run_files(out: Path) -> list[str]:
    """Remove an earlier run's :data:`RUN_FILES` and logger folders (:data:`LOGGER_DIRS`)
    from ``out``; returns the names removed. Other files are left alone."""
    removed = []
    for name in RUN_FILES:
        path = out / name
        if path.is_file():
            path.unlink()
            removed.append(name)
    for name in LOGGER_DIRS:
        path = out / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
            removed.append(name)
    return removed


class RunDirectoryLocked(ValueError):
    """Another live process holds the run directory's lock."""


# POSIX record locks belong to the process (a second lock of the same file by this
# process succeeds, and closing any descriptor of it drops the lock): the directories
# locked here are kept here too, so that two runs in one process are refused as well.
_HELD: set[str] = set()
_HELD_GUARD = threading.Lock()


def _describe_owner(text: str) -> str:
    try:
        owner = json.loads(text)
        return f"process {int(owner['pid'])} on {owner['host']}"
    except (ValueError, KeyError, TypeError):
        return "another process"


def _created_directories(out: Path) -> list[Path]:
    """``out`` and its missing ancestors, deepest first (what ``mkdir(parents=True)`` makes)."""
    missing = []
    probe = out
    while not probe.exists() and probe.parent != probe:
        missing.append(probe)
        probe = probe.parent
    return missing


@contextlib.contextmanager
def run_directory_lock(out: str | Path, *, message=None) -> Iterator[Path]:
    """Hold ``out``'s lock for the block: the directory belongs to this process.

    Creates ``out`` if needed and ``out/.lock`` (JSON: ``pid``, ``host``), locked with
    ``fcntl.lockf``: the kernel releases it when the process ends, so a lock file whose
    process died (SIGKILL, power loss) is free and taken over, with a line through
    ``message`` (default: stderr). Worker processes do not inherit the lock. On leaving
    the block the lock file is removed, and so are the directories this call created if
    they are still empty (a run refused before writing leaves nothing behind).

    Raises:
        RunDirectoryLocked: a live process holds the lock (nothing is written).
    """
    out = Path(out)
    say = message or (lambda text: print(text, file=sys.stderr, flush=True))
    key = os.path.realpath(out)
    with _HELD_GUARD:
        if key in _HELD:
            raise RunDirectoryLocked(
                f"--out {out} is in use by another run of this process (process "
                f"{os.getpid()}): wait for that run to end, or give another --out"
            )
        _HELD.add(key)
    try:
        with _locked_file(out, say) as locked:
            yield locked
    finally:
        with _HELD_GUARD:
            _HELD.discard(key)


@contextlib.contextmanager
def _locked_file(out: Path, say) -> Iterator[Path]:
    created = _created_directories(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        owner = ""
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            if error.errno not in (errno.EACCES, errno.EAGAIN):  # e.g. no locks on this FS
                say(
                    f"warning: cannot lock {path} ({error.strerror}): nothing keeps a second "
                    f"run out of {out}"
                )
                break
            with contextlib.suppress(OSError):
                owner = os.pread(fd, 4096, 0).decode(errors="replace")
            os.close(fd)
            _remove_empty(created)
            raise RunDirectoryLocked(
                f"--out {out} is in use by {_describe_owner(owner)} (lock {path}): wait for "
                "that run to end, or give another --out"
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the file was removed by its last owner meanwhile: lock the new one
    try:
        previous = os.pread(fd, 4096, 0).decode(errors="replace").strip()
        if previous:
            say(
                f"note: {out} was locked by {_describe_owner(previous)}, which is no longer "
                "running (killed?): taking the lock over"
            )
        record = json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, record, 0)
        yield out
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        os.close(fd)
        _remove_empty(created)


def _remove_empty(directories: list[Path]) -> None:
    for directory in directories:  # deepest first
        try:
            directory.rmdir()
        except OSError:
            return
