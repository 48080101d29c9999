"""The output directory of a run: checked before anything is written, never clobbered.

``train(out_dir=...)`` (and ``torchrl-em train --out``) writes ``RUN_FILES`` there. A
directory that already holds files is only used when asked:

- ``resume=True`` (``--resume``): continue from its ``checkpoint.pt``; an error if it
  has none;
- ``overwrite=True`` (``--overwrite``): start again, removing the earlier run's files
  (``RUN_FILES``, the old checkpoint included; other files are left alone);
- neither: an error naming both options.
"""

from __future__ import annotations

import os
from pathlib import Path

CHECKPOINT_FILE = "checkpoint.pt"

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
            has_files = out.is_dir() and any(out.iterdir())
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
    present = sorted(p.name for p in out.iterdir())
    if present:
        shown = ", ".join(present[:5]) + (", ..." if len(present) > 5 else "")
        raise ValueError(
            f"--out {out} is not empty ({shown}): give --resume to continue the run there, "
            "--overwrite to start it again, or another --out"
        )
    return None


def clear_run_files(out: Path) -> list[str]:
    """Remove an earlier run's :data:`RUN_FILES` from ``out``; returns the names removed."""
    removed = []
    for name in RUN_FILES:
        path = out / name
        if path.is_file():
            path.unlink()
            removed.append(name)
    return removed
