"""The pieces of a run below the trainers: configuration re-exports, update builders,
checkpoints, metrics, loggers, provenance, interrupts and the run directory
(:func:`torchrl_em.train` runs them on :mod:`torchrl_em.trainers`)."""

from torchrl_em.training.config import PRESETS, LEMConfig, TrainConfig, preset

__all__ = ["PRESETS", "LEMConfig", "TrainConfig", "preset"]
