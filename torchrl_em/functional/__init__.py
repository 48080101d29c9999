"""Pure tensor functions behind the algorithms (Lambert W, returns, policy KL)."""

from torchrl_em.functional.lambertw import lambertw
from torchrl_em.functional.policy import (
    check_supported_policy,
    detached_distribution,
    gaussian_state_kl,
    mean_state_kl,
    policy_distribution,
    state_kls,
    step_log_prob,
    trajectory_log_prob,
)
from torchrl_em.functional.returns import ReturnFn, discounted_returns, undiscounted_returns

__all__ = [
    "ReturnFn",
    "check_supported_policy",
    "detached_distribution",
    "gaussian_state_kl",
    "discounted_returns",
    "lambertw",
    "mean_state_kl",
    "policy_distribution",
    "state_kls",
    "step_log_prob",
    "trajectory_log_prob",
    "undiscounted_returns",
]
