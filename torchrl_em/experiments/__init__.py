"""The paper's experiments (section V): every (algorithm, seed) run, figures and tables."""

from torchrl_em.experiments.report import summarize, write_figure, write_table
from torchrl_em.experiments.reproduce import reproduce, run_config

__all__ = ["reproduce", "run_config", "summarize", "write_figure", "write_table"]
