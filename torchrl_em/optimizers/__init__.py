"""Policy updates: LEM's lambda search (Algorithm 2)."""

from torchrl_em.optimizers.lem import LEM

__all__ = ["LEM"]
