"""Checkpoints of a training run: everything needed to resume it bit for bit.

A checkpoint holds the policy, the update's own state (optimizer moments, value nets),
the repository (stored episodes, write cursor, unfinished episodes), the environments
(:func:`torchrl_em.envs.make.snapshot_env`), the collector's current step, the RNG
state, the metrics so far and the iteration counter. It is written atomically (a temp
file, then a rename) and read with ``torch.load(weights_only=True)``: only tensors and
plain containers, TensorDicts flattened to dicts.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from torchrl_em.data.plain import td_from_plain, td_to_plain

__all__ = ["CheckpointError", "load_checkpoint", "save_checkpoint", "td_from_plain", "td_to_plain"]

FORMAT_VERSION = 1

#: Entries every checkpoint holds (``env`` and ``carrier`` are ``None`` with workers > 1).
REQUIRED_KEYS = (
    "config",
    "iteration",
    "env_steps",
    "elapsed",
    "policy",
    "update",
    "repository",
    "tracker",
    "rows",
    "rng",
    "env",
    "carrier",
)


class CheckpointError(RuntimeError):
    """A checkpoint file that cannot be used (corrupt, or from another configuration)."""


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Write ``state`` to ``path`` atomically (a killed write leaves the old file intact)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({"format_version": FORMAT_VERSION, **state}, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint`; ``CheckpointError`` if unusable."""
    path = Path(path)
    try:
        state = torch.load(path, weights_only=True)
    except Exception as error:  # torch raises several types for a damaged file
        raise CheckpointError(
            f"cannot read checkpoint {path}: it is corrupt or not a checkpoint ({error})"
        ) from None
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} is not a torchrl-em checkpoint (format {FORMAT_VERSION})")
    missing = [key for key in REQUIRED_KEYS if key not in state]
    if missing:
        raise CheckpointError(
            f"checkpoint {path} lacks {missing} (edited or truncated?): it cannot be resumed; "
            "use --overwrite to start the run again"
        )
    problems = _type_problems(state)
    if problems:
        raise CheckpointError(f"checkpoint {path} is damaged: {'; '.join(problems)}")
    return state


def _type_problems(state: dict) -> list[str]:
    expected = {
        "config": dict,
        "iteration": int,
        "env_steps": int,
        "elapsed": (int, float),
        "policy": dict,
        "update": dict,
        "repository": dict,
        "tracker": dict,
        "rows": list,
        "rng": torch.Tensor,
    }
    problems = [
        f"{key} is a {type(state[key]).__name__}"
        for key, kind in expected.items()
        if not isinstance(state[key], kind) or isinstance(state[key], bool)
    ]
    if not problems and (state["iteration"] < 0 or len(state["rows"]) != state["iteration"]):
        problems.append(f"iteration {state['iteration']} with {len(state['rows'])} metrics rows")
    if not problems and not {"window", "solved_at"} <= set(state["tracker"]):
        problems.append("tracker lacks window or solved_at")
    return problems
