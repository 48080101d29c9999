"""Losses (TorchRL ``LossModule`` s) of the paper's algorithms."""

from torchrl_em.objectives.lem import RETURN_TRANSFORMS, LEMLoss, lem_target

__all__ = ["RETURN_TRANSFORMS", "LEMLoss", "lem_target"]
