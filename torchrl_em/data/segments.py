"""Padded ``[mu, T]`` trajectories cut into ``[n, L]`` segments (CBEM's ``credit="gae"``).

Beyond the paper. CBEM's Bayesian quadrature integrates over whole trajectories, each
scored by ``grad log Pr(xi)`` and valued by its return. Cut into segments of ``L`` steps,
each segment is a short trajectory started from a visited state: scored by the sum of its
steps' ``grad log pi`` and valued by an advantage at its first step (see
:class:`~torchrl_em.optimizers.CBEM`). TorchRL has no such split of padded episodes.
"""

from __future__ import annotations

import math

import torch
from tensordict import NestedKey, TensorDictBase, pad


def split_into_segments(
    trajectories: TensorDictBase,
    mask: torch.Tensor,
    length: int,
    *,
    keys: list[NestedKey],
    mask_key: NestedKey,
) -> tuple[TensorDictBase, torch.Tensor, torch.Tensor]:
    """Cut ``[mu, T]`` trajectories into consecutive ``[n, length]`` segments.

    Time is padded at the end to a multiple of ``length`` (invalid steps); segments with no
    valid step are dropped.

    Args:
        trajectories: padded ``[mu, T]`` trajectories.
        mask: ``[mu, T]`` boolean validity.
        length: steps per segment (``>= 1``; ``>= T`` keeps whole trajectories).

    Keyword Args:
        keys: the entries to keep (e.g. the actor's inputs and the action).
        mask_key: where the segments keep their validity mask.

    Returns:
        ``(segments [n, length], trajectory [n], start [n])``: the segments, and for each
        the trajectory it comes from and the time index of its first valid step there.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"observation": torch.arange(10.0).reshape(2, 5, 1)}, [2, 5])
    >>> mask = torch.tensor([[True] * 5, [True, True, False, False, False]])
    >>> seg, traj, start = split_into_segments(
    ...     td, mask, 2, keys=["observation"], mask_key="mask")
    >>> seg.shape, traj.tolist(), start.tolist()
    (torch.Size([4, 2]), [0, 0, 0, 1], [0, 2, 4, 0])
    """
    if length < 1:
        raise ValueError(f"segment length must be >= 1, got {length}")
    if mask.dim() != 2 or tuple(mask.shape) != tuple(trajectories.batch_size):
        raise ValueError(
            f"mask must be [mu, T] like the trajectories {tuple(trajectories.batch_size)}, "
            f"got {tuple(mask.shape)}"
        )
    mu, T = mask.shape
    per_trajectory = math.ceil(T / length)
    td = trajectories.select(*keys).copy()
    td.set(mask_key, mask.bool())
    extra = per_trajectory * length - T
    if extra:
        td = pad(td, [0, 0, 0, extra])  # padding is invalid (mask False)
    segments = td.reshape(mu * per_trajectory, length)
    segment_mask = segments.get(mask_key)
    kept = segment_mask.any(-1).nonzero().squeeze(-1)  # [n]
    segments = segments[kept]
    first_valid = segment_mask[kept].to(torch.int8).argmax(-1)  # [n]
    trajectory = kept // per_trajectory
    start = (kept % per_trajectory) * length + first_valid
    return segments, trajectory, start
