"""Trajectory returns ``R(xi)`` (paper eq. 1) on padded ``[mu, T]`` batches."""

from __future__ import annotations

from collections.abc import Callable

import torch

#: A return function maps per-step rewards ``[mu, T]`` and a validity mask ``[mu, T]``
#: to one scalar per trajectory ``[mu]`` (the paper's arbitrary ``F`` of eq. 1).
ReturnFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def discounted_returns(
    reward: torch.Tensor, mask: torch.Tensor, gamma: float, *, dtype: torch.dtype | None = None
) -> torch.Tensor:
    """``R(xi) = sum_t gamma^t r_t`` over the valid steps of each trajectory (eq. 1).

    Args:
        reward: ``[mu, T]`` (a trailing singleton dim ``[mu, T, 1]`` is accepted).
        mask: ``[mu, T]`` boolean, ``True`` on the steps that happened.
        gamma: discount factor in ``(0, 1]``.

    Returns:
        ``[mu]`` returns, in the reward's floating dtype; integer or bool rewards are
        cast to ``dtype`` (default: torch's default float dtype) first, so that
        ``gamma`` is never truncated to an integer.

    >>> r = torch.ones(2, 3)
    >>> m = torch.tensor([[True, True, True], [True, False, False]])
    >>> discounted_returns(r, m, 0.5)
    tensor([1.7500, 1.0000])
    """
    if not isinstance(reward, torch.Tensor) or not isinstance(mask, torch.Tensor):
        raise TypeError(
            f"reward and mask must be tensors, got {type(reward).__name__} and "
            f"{type(mask).__name__}"
        )
    reward, mask = _checked(reward, mask, gamma, dtype)
    steps = torch.arange(reward.shape[-1], device=reward.device, dtype=reward.dtype)
    discounts = torch.pow(torch.as_tensor(gamma, dtype=reward.dtype), steps)  # [T]
    return torch.where(mask, reward, torch.zeros_like(reward)).mul(discounts).sum(-1)


def _checked(reward, mask, gamma: float, dtype):
    """``(reward, mask)`` as ``[mu, T]`` float and bool tensors, or the error naming what is
    wrong (shared by :func:`discounted_returns` and :func:`rewards_to_go`)."""
    if reward.is_complex():
        raise TypeError(f"rewards must be real, got {reward.dtype}")
    if not reward.is_floating_point():
        reward = reward.to(dtype or torch.get_default_dtype())
    elif dtype is not None:
        reward = reward.to(dtype)
    if mask.dtype != torch.bool:
        mask = mask.bool()
    if reward.dim() == mask.dim() + 1 and reward.shape[-1] == 1:
        reward = reward.squeeze(-1)
    if reward.shape != mask.shape:
        raise ValueError(
            f"reward shape {tuple(reward.shape)} does not match mask {tuple(mask.shape)}"
        )
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
    return reward, mask


def undiscounted_returns(
    reward: torch.Tensor, mask: torch.Tensor, *, dtype: torch.dtype | None = None
) -> torch.Tensor:
    """Sum of rewards over the valid steps: the score the solve thresholds use."""
    return discounted_returns(reward, mask, 1.0, dtype=dtype)


def rewards_to_go(reward: torch.Tensor, mask: torch.Tensor, gamma: float) -> torch.Tensor:
    """``G_t = sum_{k >= t} gamma^(k - t) r_k`` over the valid steps, ``[mu, T]`` (0 on
    padding): the per-step credit of ``LEMLoss(credit="reward_to_go")`` (beyond the paper,
    which weights every step of a trajectory by its whole return ``R(xi) = G_0``).

    >>> r = torch.ones(1, 3)
    >>> rewards_to_go(r, torch.tensor([[True, True, False]]), 0.5)
    tensor([[1.5000, 1.0000, 0.0000]])
    """
    reward, mask = _checked(reward, mask, gamma, None)
    reward = torch.where(mask, reward, torch.zeros_like(reward))
    out = torch.empty_like(reward)
    running = torch.zeros_like(reward[..., 0])
    for t in range(reward.shape[-1] - 1, -1, -1):  # T vector ops: no gamma^-t overflow
        running = reward[..., t] + gamma * running
        out[..., t] = running
    return out


def scaled_ranks(values: torch.Tensor) -> torch.Tensor:
    """The rank of each entry of a 1-d tensor among all of them, ``0`` (smallest) to ``1``
    (largest); equal values share the mean of their ranks. A single value gets 0."""
    n = values.numel()
    if n < 2:
        return torch.zeros_like(values)
    order = torch.argsort(values)
    sorted_values = values[order]
    _, inverse, counts = torch.unique_consecutive(
        sorted_values, return_inverse=True, return_counts=True
    )
    ends = torch.cumsum(counts, 0).to(values.dtype)  # 1-based rank of each group's last
    mean_rank = ends - (counts.to(values.dtype) + 1) / 2  # 0-based mean rank of a group
    ranks = torch.empty_like(values)
    ranks[order] = mean_rank[inverse]
    return ranks / (n - 1)
