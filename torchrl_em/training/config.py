"""The settings and presets, re-exported for the training loop's users.

Declared in :mod:`torchrl_em.config.schema` and :mod:`torchrl_em.config.presets`."""

from torchrl_em.config.presets import (
    DEFAULT_PRESET,
    PRESETS,
    preset,
    preset_changes,
    presets_table,
    with_section_defaults,
)
from torchrl_em.config.schema import (
    ALGO_CONFIGS,
    RUN_SETTINGS,
    CBEMConfig,
    DQNConfig,
    LEMConfig,
    PPOConfig,
    ReinforceConfig,
    TrainConfig,
    TRPOConfig,
)

__all__ = [
    "ALGO_CONFIGS",
    "CBEMConfig",
    "DEFAULT_PRESET",
    "DQNConfig",
    "LEMConfig",
    "PPOConfig",
    "PRESETS",
    "RUN_SETTINGS",
    "ReinforceConfig",
    "TRPOConfig",
    "TrainConfig",
    "preset",
    "preset_changes",
    "presets_table",
    "with_section_defaults",
]
