"""Policy updates: LEM's lambda search (Algorithm 2), CBEM (Algorithm 1), TRPO+GAE, and the
trust-region engine and Bayesian-quadrature gradient they are built from."""

from torchrl_em.optimizers.bayesian_quadrature import (
    BQEstimate,
    bayesian_quadrature,
    bayesian_quadrature_gradient,
    fit_bq_hyperparameters,
    trajectory_scores,
)
from torchrl_em.optimizers.cbem import CBEM
from torchrl_em.optimizers.critic import ValueBaseline
from torchrl_em.optimizers.lem import LEM
from torchrl_em.optimizers.trpo import TRPO, make_value_network
from torchrl_em.optimizers.trust_region import (
    backtracking_line_search,
    conjugate_gradient,
    fisher_vector_product,
    flat_concat,
    trust_region_step,
)

__all__ = [
    "BQEstimate",
    "CBEM",
    "LEM",
    "TRPO",
    "ValueBaseline",
    "backtracking_line_search",
    "bayesian_quadrature",
    "bayesian_quadrature_gradient",
    "conjugate_gradient",
    "fisher_vector_product",
    "fit_bq_hyperparameters",
    "flat_concat",
    "make_value_network",
    "trajectory_scores",
    "trust_region_step",
]
