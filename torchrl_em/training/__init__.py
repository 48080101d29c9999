"""Wiring: configuration, presets, the training loop and its metrics."""

from torchrl_em.training.config import PRESETS, LEMConfig, TrainConfig, preset
from torchrl_em.training.loop import TrainResult, train

__all__ = ["PRESETS", "LEMConfig", "TrainConfig", "TrainResult", "preset", "train"]
