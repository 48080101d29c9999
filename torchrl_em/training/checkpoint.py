"""Checkpoints of a training run: everything needed to resume it bit for bit.

A checkpoint holds the policy, the update's own state (optimizer moments, value nets),
the repository (stored episodes, write cursor, unfinished episodes), the environments
(:func:`torchrl_em.envs.make.snapshot_env`), the collector's current step, the RNG
state, the metrics so far and the iteration counter. It is written atomically (a temp
file, then a rename) and read with ``torch.load(weights_only=True)``: only tensors and
plain containers, TensorDicts flattened to dicts.
"""

from __future__ import annotations

import math
import numbers
import os
from pathlib import Path

import torch

from torchrl_em.data.plain import td_from_plain, td_to_plain

__all__ = [
    "CheckpointError",
    "CheckpointWriteError",
    "checkpoint_problems",
    "load_checkpoint",
    "save_checkpoint",
    "td_from_plain",
    "td_to_plain",
]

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
    """A checkpoint file that cannot be used (corrupt, or from another configuration).

    ``reason``: the message without the advice of ``torchrl-em train`` (``--overwrite``),
    for callers that give their own (``torchrl-em reproduce``)."""

    def __init__(self, message: str, *, reason: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason or message


#: What ``torchrl-em train`` suggests for a checkpoint that cannot be resumed.
OVERWRITE_ADVICE = "use --overwrite to start the run again"


def unusable_checkpoint(reason: str, advice: str = OVERWRITE_ADVICE) -> CheckpointError:
    """``CheckpointError(f"{reason}; {advice}")`` that keeps ``reason`` apart."""
    return CheckpointError(f"{reason}; {advice}", reason=reason)


class CheckpointWriteError(OSError):
    """A checkpoint that could not be written (disk full, permissions); the previous
    checkpoint file, if any, is left as it was."""


def save_checkpoint(path: str | Path, state: dict, *, check: bool = True) -> None:
    """Write ``state`` to ``path`` atomically (a killed write leaves the old file intact).

    With ``check`` (and ``state`` holding every :data:`REQUIRED_KEYS`), ``state`` is
    first checked as :func:`load_checkpoint` checks a file (:func:`checkpoint_problems`):
    a state that could not be resumed raises ``CheckpointError`` and the file on disk is
    not replaced. A failed write raises :class:`CheckpointWriteError`, the old file intact.
    """
    path = Path(path)
    if check and all(key in state for key in REQUIRED_KEYS):
        problems = checkpoint_problems(state)
        if problems:
            raise CheckpointError(
                f"not writing {path}: the run's state is damaged ({'; '.join(problems)}); "
                "the previous checkpoint is kept"
            )
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        torch.save({"format_version": FORMAT_VERSION, **state}, tmp)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as error:  # torch reports a failed write as RuntimeError
        try:
            tmp.unlink()
        except OSError:
            pass
        raise CheckpointWriteError(
            f"cannot write checkpoint {path} ({error}); the previous checkpoint is kept"
        ) from None


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint written by :func:`save_checkpoint`; ``CheckpointError`` if unusable."""
    path = Path(path)
    try:
        state = torch.load(path, weights_only=True)
    except Exception as error:  # torch raises several types for a damaged file
        raise unusable_checkpoint(
            f"cannot read checkpoint {path}: it is corrupt or not a checkpoint ({error})"
        ) from None
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        raise unusable_checkpoint(
            f"{path} is not a torchrl-em checkpoint (format {FORMAT_VERSION})"
        )
    missing = [key for key in REQUIRED_KEYS if key not in state]
    if missing:
        raise unusable_checkpoint(
            f"checkpoint {path} lacks {missing} (edited or truncated?): it cannot be resumed"
        )
    problems = checkpoint_problems(state)
    if problems:
        raise unusable_checkpoint(
            f"checkpoint {path} is damaged: {'; '.join(problems)}; it cannot be resumed"
        )
    return state


def checkpoint_problems(state: dict) -> list[str]:
    """What makes ``state`` (a checkpoint's entries) unusable, field by field, each named
    (``tracker.solved_at``, ``rows[3].env_steps``, ``policy['0.weight']``, ...); empty
    when it can be resumed. Checked: the types of the entries, then ranges and
    consistency (iteration, env steps and elapsed seconds >= 0 and finite, one metrics
    row per iteration with increasing env steps, the solve window's finite returns, a
    solve point inside the run), and finite policy and update tensors."""
    problems = _type_problems(state)
    if problems:
        return problems
    iteration, env_steps, elapsed = state["iteration"], state["env_steps"], state["elapsed"]
    if env_steps < 0:
        problems.append(f"env_steps is {env_steps}, below 0")
    if not math.isfinite(elapsed) or elapsed < 0:
        problems.append(f"elapsed is {elapsed}, not a finite number of seconds >= 0")
    problems += _row_problems(state["rows"], env_steps)
    problems += _tracker_problems(state["tracker"], iteration, env_steps)
    problems += _tensor_problems("policy", state["policy"], require_tensors=True)
    problems += _tensor_problems("update", state["update"])
    rng = state["rng"]
    if rng.dtype != torch.uint8 or rng.dim() != 1:
        problems.append(f"rng is a {rng.dtype} tensor of shape {tuple(rng.shape)}, not torch's")
    repository = state["repository"]
    missing = [
        key for key in ("capacity", "stored", "writer", "assembler") if key not in repository
    ]
    if missing:
        problems.append(f"repository lacks {missing}")
    for key, kinds in (("env", (list, dict)), ("carrier", dict)):
        if state[key] is not None and not isinstance(state[key], kinds):
            problems.append(f"{key} is a {type(state[key]).__name__}: not the state saved")
    return problems


def _real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _row_problems(rows: list, env_steps: int) -> list[str]:
    problems, previous = [], 0
    for index, row in enumerate(rows):
        where = f"rows[{index}]"
        if not isinstance(row, dict):
            return [f"{where} is a {type(row).__name__}, not a dict"]
        if row.get("iteration") != index + 1 or not _integer(row.get("iteration")):
            return [f"{where}.iteration is {row.get('iteration')!r}, expected {index + 1}"]
        steps = row.get("env_steps")
        if not _integer(steps) or steps < previous:
            return [f"{where}.env_steps is {steps!r}: not an integer >= the row before's"]
        previous = steps
        for key, value in row.items():
            if key == "status":
                if not isinstance(value, str):
                    return [f"{where}.status is a {type(value).__name__}, not a string"]
            elif value is not None and not isinstance(value, numbers.Real):
                return [f"{where}.{key} is a {type(value).__name__} ({value!r}), not a number"]
    if rows and previous != env_steps:
        problems.append(f"env_steps is {env_steps} but the last row says {previous}")
    return problems


def _tracker_problems(tracker: dict, iteration: int, env_steps: int) -> list[str]:
    window = tracker["window"]
    if not isinstance(window, list | tuple):
        return [f"tracker.window is a {type(window).__name__}, not a list"]
    for index, value in enumerate(window):
        if not _real(value) or not math.isfinite(value):
            return [f"tracker.window[{index}] is {value!r}, not a finite return"]
    solved = tracker["solved_at"]
    if solved is None:
        return []
    if not isinstance(solved, dict):
        return [f"tracker.solved_at is a {type(solved).__name__} ({solved!r}), not a dict or None"]
    at, steps = solved.get("iteration"), solved.get("env_steps")
    if not _integer(at) or not 1 <= at <= iteration:
        return [f"tracker.solved_at.iteration is {at!r}, not an iteration in 1..{iteration}"]
    if not _integer(steps) or not 0 <= steps <= env_steps:
        return [f"tracker.solved_at.env_steps is {steps!r}, not in 0..{env_steps}"]
    return []


def _tensor_problems(name: str, tree, *, require_tensors: bool = False, path: str = "") -> list:
    """Non-finite floating tensors (and, with ``require_tensors``, non-tensor leaves)."""
    where = f"{name}{path}"
    if isinstance(tree, torch.Tensor):
        if tree.is_floating_point() and not torch.isfinite(tree).all():
            return [f"{where} holds NaN or infinite values"]
        return []
    if isinstance(tree, dict):
        found = []
        for key, value in tree.items():
            found += _tensor_problems(
                name, value, require_tensors=require_tensors, path=f"{path}[{key!r}]"
            )
            if found:
                return found
        return found
    if isinstance(tree, list | tuple) and not require_tensors:
        for index, value in enumerate(tree):
            found = _tensor_problems(name, value, path=f"{path}[{index}]")
            if found:
                return found
        return []
    if require_tensors:
        return [f"{where} is a {type(tree).__name__}, not a tensor"]
    return []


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


def check_resume_environments(state: dict, path: str | Path, *, exact: bool, say=None) -> None:
    """Check that ``state`` holds the environments' state when the resuming run replays
    them (``exact``: one worker, no async collection).

    A checkpoint that says it was written with them (``exact`` entry) but lacks them is
    damaged: ``CheckpointError``. One written by a run with several workers or async
    collection (none saved) resumes with fresh episodes: said through ``say`` (default:
    a ``warning:`` line on stderr), since the run is then not identical to an
    uninterrupted one.
    """
    if not exact:
        return
    if state["env"] is not None and state["carrier"] is not None:
        return
    if state["env"] is not None or state["carrier"] is not None or state.get("exact") is True:
        raise unusable_checkpoint(
            f"checkpoint {path} is damaged: it lacks the environments' state (env, carrier) "
            "that its run saved; it cannot be resumed exactly"
        )
    import sys

    message = (
        f"{path} holds no environment state (written with --workers > 1 or "
        "--async-collection): the environments restart from fresh episodes, so the resumed "
        "run is not identical to an uninterrupted one"
    )
    if say is None:
        print(f"warning: {message}", file=sys.stderr, flush=True)
    else:
        say(message)
