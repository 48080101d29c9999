"""Checks of a padded trajectory batch ``[mu, T]``, shared by every update."""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase

from torchrl_em.data.episodes import MASK_KEY, REWARD_KEY


def validate_trajectories(
    trajectories: TensorDictBase,
    *,
    mask_key: NestedKey = MASK_KEY,
    reward_key: NestedKey = REWARD_KEY,
    min_trajectories: int = 2,
    who: str = "update",
) -> torch.Tensor:
    """Raise ``ValueError`` for a batch no update can use; return its mask ``[mu, T]``.

    Rejected: a batch that is not ``[mu, T]``, an empty batch, fewer than
    ``min_trajectories`` trajectories (the updates use batch means), a trajectory with no
    valid step, and NaN or infinite rewards on valid steps.
    """
    if trajectories.batch_dims != 2:
        raise ValueError(
            f"{who}: expected padded trajectories of batch shape [mu, T], got {tuple(trajectories.batch_size)}"
        )
    if 0 in trajectories.batch_size:
        raise ValueError(
            f"{who}: empty batch (shape {tuple(trajectories.batch_size)}): collect episodes first"
        )
    if trajectories.shape[0] < min_trajectories:
        raise ValueError(
            f"{who}: needs at least {min_trajectories} trajectories, got {trajectories.shape[0]}"
        )
    mask = trajectories.get(mask_key)
    if mask.dim() == 3:
        mask = mask.squeeze(-1)
    mask = mask.bool()
    if not mask.any(-1).all():
        raise ValueError(f"{who}: a trajectory in the batch has no valid step (empty mask row)")
    reward = trajectories.get(reward_key, None)
    if reward is not None:
        reward = reward.reshape(mask.shape)
        if not torch.isfinite(reward[mask]).all():
            raise ValueError(f"{who}: the batch holds non-finite (NaN or inf) rewards")
    return mask
