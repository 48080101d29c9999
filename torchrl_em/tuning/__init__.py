"""``torchrl-em tune``: Optuna studies over each algorithm's hyperparameters.

:mod:`.space` (search spaces), :mod:`.objective` (normalised curve area), :mod:`.seeds`
(tuning seeds apart from reporting seeds), :mod:`.study` (the resumable study and its
trials: ``TuneSettings``, ``tune``), :mod:`.outputs` (trials.csv, best.json, study.png),
:mod:`.command` (the subcommand). Optuna is imported only when a study runs, and the
training loop only with :mod:`.study`, so the command line starts fast.
"""

from torchrl_em.tuning.objective import SCORE_RANGES, curve_area
from torchrl_em.tuning.seeds import TUNING_SEED_MIN, check_tuning_seeds
from torchrl_em.tuning.space import SPACES, suggest

__all__ = [
    "SCORE_RANGES",
    "SPACES",
    "TUNING_SEED_MIN",
    "check_tuning_seeds",
    "curve_area",
    "suggest",
]
