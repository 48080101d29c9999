"""Where each segment of a run ran: ``provenance.json`` in the run directory.

A run is bit-reproducible on one machine, and a resumed run equals an uninterrupted one.
Across machines it is not. A different CPU instruction set (``cpu_capability``) or library
build changes float rounding, and a learning curve is chaotic enough to amplify that.
A LunarLander run of LEM (per-step GAE credit, seed 0) rerun on another machine with the
same torch first differed at iteration 7; at iteration 257 the 100-episode means were 202
and 140. Each start and each resume appends one entry
here: the iteration it began at, the library versions, the CPU and the thread count. A
difference between two runs can then be traced to the machine that produced it.
"""

from __future__ import annotations

import json
import platform
import subprocess
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

PROVENANCE_FILE = "provenance.json"

#: Distributions whose versions are recorded (those installed).
PACKAGES = (
    "torchrl-em",
    "torch",
    "torchrl",
    "tensordict",
    "gymnasium",
    "numpy",
    "box2d",
    "mujoco",
)


def cpu_model() -> str | None:
    """The CPU's model name (``/proc/cpuinfo``), or ``None`` where it cannot be read."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _git_commit() -> str | None:
    """The commit of the checkout this package was imported from, if it is one."""
    try:
        done = subprocess.run(
            ["git", "-C", str(Path(__file__).resolve().parent), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if done.returncode != 0:
        return None
    return done.stdout.strip() or None


def provenance(first_iteration: int, update_threads: int = 1) -> dict:
    """One entry: the machine and versions of a run segment starting at ``first_iteration``
    (``torch_threads``: collection's; ``update_threads``: the update's, ``train``'s)."""
    import torch

    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return {
        "first_iteration": first_iteration,
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch_threads": torch.get_num_threads(),
        "update_threads": update_threads,
        "git_commit": _git_commit(),
        "versions": versions,
    }


def append_provenance(out: Path, first_iteration: int, update_threads: int = 1) -> list[dict]:
    """Append :func:`provenance` to ``out/provenance.json``; returns all its entries.

    A file that does not hold a JSON list (edited by hand, truncated) is replaced rather
    than stopping the run: it is a record, not an input.
    """
    path = Path(out) / PROVENANCE_FILE
    entries: list = []
    if path.is_file():
        try:
            entries = json.loads(path.read_text())
        except json.JSONDecodeError:
            entries = []
        if not isinstance(entries, list):
            entries = []
    entries.append(provenance(first_iteration, update_threads))
    path.write_text(json.dumps(entries, indent=2))
    return entries
