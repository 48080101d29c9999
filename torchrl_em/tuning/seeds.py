"""Tuning seeds apart from reporting seeds.

Seeds below :data:`TUNING_SEED_MIN` are reserved for reporting (``torchrl-em reproduce``
defaults to :data:`torchrl_em.experiments.reproduce.REPORTING_SEEDS`, 0-2, and the
published runs use 0-4); the tuner refuses them, so a published comparison on seeds
0-999 never reuses a seed a preset was tuned on.
"""

from __future__ import annotations

TUNING_SEED_MIN = 1000
DEFAULT_TUNING_SEEDS = (1000, 1001)


def check_tuning_seeds(seeds) -> tuple[int, ...]:
    """``seeds`` as a tuple, or ``ValueError`` if empty, repeated or a reporting seed."""
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("give at least one tuning seed")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"tuning seeds repeat: {seeds}")
    reserved = sorted(s for s in seeds if s < TUNING_SEED_MIN)
    if reserved:
        raise ValueError(
            f"seeds {reserved} are reporting seeds (below {TUNING_SEED_MIN}; torchrl-em "
            f"reproduce reports on 0-4): tune on seeds >= {TUNING_SEED_MIN}, e.g. 1000,1001"
        )
    return seeds
