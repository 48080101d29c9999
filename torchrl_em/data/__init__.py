"""Whole-episode repository ``D`` (Algorithms 1-2)."""

from torchrl_em.data.episodes import (
    DONE_KEY,
    MASK_KEY,
    REWARD_KEY,
    EpisodeAssembler,
    EpisodeRepository,
)

__all__ = ["DONE_KEY", "MASK_KEY", "REWARD_KEY", "EpisodeAssembler", "EpisodeRepository"]
