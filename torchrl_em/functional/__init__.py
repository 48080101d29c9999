"""Pure tensor functions behind the algorithms (Lambert W, returns, policy KL)."""

from torchrl_em.functional.lambertw import lambertw
from torchrl_em.functional.policy import (
    check_categorical,
    detached_distribution,
    mean_state_kl,
    policy_distribution,
    trajectory_log_prob,
)
from torchrl_em.functional.returns import ReturnFn, discounted_returns, undiscounted_returns

__all__ = [
    "ReturnFn",
    "check_categorical",
    "detached_distribution",
    "discounted_returns",
    "lambertw",
    "mean_state_kl",
    "policy_distribution",
    "trajectory_log_prob",
    "undiscounted_returns",
]
