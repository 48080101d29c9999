"""The Bayesian-quadrature policy gradient of CBEM (paper eq. 8-12), without P x P matrices.

Notation: ``mu`` trajectories, ``P`` policy parameters. The paper's ``U`` is ``P x mu``
(column ``i`` is ``grad_theta log Pr_theta(xi_i)``); here ``U`` is stored ``[mu, P]``, one
row per trajectory, i.e. the paper's ``U^T``.

* :func:`trajectory_scores` computes all ``mu`` score vectors in one batched
  ``torch.func`` pass (``vmap`` over trajectories of ``grad`` of the masked sum of
  log-probs), never ``mu`` separate backward passes.
* :func:`bayesian_quadrature_gradient` computes ``g = U C Y`` (eq. 8) with the Fisher
  kernel (eq. 9) of the damped sampled Fisher ``G = U U^T / mu + eps I`` (eq. 10-11,
  damped because ``P > mu`` makes it singular) and ``C = (K + sigma I)^-1`` (eq. 12), all
  through the ``mu x mu`` Gram matrix ``M = U^T U`` (paper notation): by the push-through
  identity ``K = U^T G^-1 U = mu M (M + mu eps I)^-1``, diagonalised in float64 with
  ``eigh(M)``.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import NestedKey, TensorDictBase
from torch import nn

from torchrl_em.data.episodes import MASK_KEY
from torchrl_em.functional.policy import policy_distribution


class _TrajectoryLogProb(nn.Module):
    """``(observations..., action, mask) -> log Pr(xi) = sum_t log pi(a_t|s_t)`` of one
    trajectory, a module so that ``torch.func.functional_call`` can swap its parameters."""

    def __init__(self, actor: nn.Module, in_keys: list[NestedKey]):
        super().__init__()
        self.actor = actor
        self.in_keys = in_keys

    def forward(self, inputs: TensorDictBase, action: torch.Tensor, mask: torch.Tensor):
        dist = policy_distribution(self.actor, inputs)
        log_prob = dist.log_prob(action)  # [T]
        return torch.where(mask, log_prob, torch.zeros_like(log_prob)).sum()


def trajectory_scores(
    actor: nn.Module,
    trajectories: TensorDictBase,
    *,
    action_key: NestedKey = "action",
    mask_key: NestedKey = MASK_KEY,
    chunk_size: int | None = None,
) -> torch.Tensor:
    """Per-trajectory scores ``U [mu, P]``: row ``i`` is ``grad_theta log Pr_theta(xi_i)``.

    ``log Pr_theta(xi) = sum_t log pi_theta(a_t|s_t)`` over the valid steps (the dynamics
    cancel), so padded steps contribute nothing. One ``torch.func.vmap`` over the
    trajectory dimension of ``torch.func.grad`` of that sum (eq. 8's columns of ``U``).

    Args:
        actor: a TensorDict actor (``ProbabilisticActor`` over a categorical, or a module
            writing ``"logits"``). The columns follow ``actor.parameters()`` (those with
            ``requires_grad``), flattened and concatenated in that order.
        trajectories: padded ``[mu, T]`` trajectories with the actor's inputs,
            ``action_key`` and ``mask_key``.

    Keyword Args:
        action_key, mask_key: where the actions and the validity mask are.
        chunk_size (int, optional): trajectories per vmapped chunk, to bound memory
            (``None``: all at once).

    Returns:
        ``U`` of shape ``[mu, P]`` in the parameters' dtype.
    """
    named = [(n, p) for n, p in actor.named_parameters() if p.requires_grad]
    if not named:
        raise ValueError("trajectory_scores: the actor has no trainable parameters")
    in_keys = list(getattr(actor, "in_keys", ["observation"]))
    module = _TrajectoryLogProb(actor, in_keys)
    params = {f"actor.{n}": p.detach() for n, p in named}
    mask = trajectories.get(mask_key).bool()
    if mask.dim() == trajectories.batch_dims + 1:
        mask = mask.squeeze(-1)
    inputs = trajectories.select(*in_keys)
    action = trajectories.get(action_key)

    def log_prob_sum(p, inputs_i, action_i, mask_i):
        return torch.func.functional_call(module, p, (inputs_i, action_i, mask_i), strict=False)

    grads = torch.func.vmap(
        torch.func.grad(log_prob_sum), in_dims=(None, 0, 0, 0), chunk_size=chunk_size
    )(params, inputs, action, mask)  # {name: [mu, *shape]}
    mu = mask.shape[0]
    return torch.cat([grads[f"actor.{n}"].reshape(mu, -1) for n, _ in named], dim=1)  # [mu, P]


def bayesian_quadrature_gradient(
    U: torch.Tensor,
    returns: torch.Tensor,
    *,
    fisher_damping: float = 1.0,
    noise: float = 1.0,
    kernel: Literal["fisher", "identity"] = "fisher",
) -> torch.Tensor:
    """The Bayesian-quadrature policy gradient ``g = U C Y`` of eq. 8 (paper notation).

    With ``Y_i = R(xi_i) - mean_j R(xi_j)`` and (``U`` here is ``[mu, P]``, the paper's
    transpose)::

        G = U^T U / mu + eps I                    # eq. 10-11, damped (P > mu)
        K = U G^-1 U^T = mu M (M + mu eps I)^-1    # eq. 9, 12; M = U U^T is mu x mu
        C = (K + sigma I)^-1                       # eq. 12
        g = U^T C Y                                # eq. 8

    computed as ``M = V diag(m) V^T`` (float64 ``eigh``), ``K = V diag(mu m / (m + mu eps))
    V^T``, ``C Y = V diag(1 / (k + sigma)) V^T Y``: the costs are ``O(mu^2 P)`` for ``M``
    and ``O(mu^3)`` for ``eigh``; no ``P x P`` matrix is formed.

    Both hyperparameters are scale-free (ALGORITHMS.md):

    * ``eps = fisher_damping * trace(M) / (mu P)``: ``trace(M) / (mu P)`` is the mean
      diagonal entry of the sampled Fisher ``U^T U / mu``, so ``fisher_damping`` says
      how much of it is added to the diagonal. Range ~1e-3 to 1e2; 1 default. As it goes
      to 0 (full column rank ``U``), ``K -> mu I`` and ``g`` becomes the Monte-Carlo
      gradient with a mean baseline (divided by ``mu + sigma``); large values make ``K``
      ``~ M / eps``, a kernel that down-weights the high-variance trajectory directions.
    * ``sigma = noise * mu``: the observation noise of the GP over returns, relative to
      the largest possible eigenvalue ``mu`` of ``K``. Range ~1e-2 to 1e2; 1 default.
      Large ``noise`` makes ``C ~ I / sigma`` (the Monte-Carlo direction); small values
      trust the kernel more. Only the direction of ``g`` matters to CBEM (the trust
      region fixes the step length), so the overall scale of ``C`` is irrelevant.

    ``kernel="identity"`` is the ``C = I`` ablation: ``g = U^T Y`` (REINFORCE with a mean
    baseline; with the trust region, the natural policy gradient of eq. 27).

    Args:
        U: per-trajectory scores ``[mu, P]`` (:func:`trajectory_scores`).
        returns: ``R(xi_i)``, ``[mu]``.

    Returns:
        ``g [P]`` in ``U``'s dtype.
    """
    if U.dim() != 2:
        raise ValueError(f"U must be [mu, P], got shape {tuple(U.shape)}")
    mu, P = U.shape
    returns = returns.reshape(-1)
    if returns.shape[0] != mu:
        raise ValueError(f"{returns.shape[0]} returns for {mu} trajectories")
    if kernel not in ("fisher", "identity"):
        raise ValueError(f"kernel must be 'fisher' or 'identity', got {kernel!r}")
    y = returns.to(torch.float64)
    y = y - y.mean()  # Y [mu]
    if kernel == "identity":
        return U.T @ y.to(U.dtype)  # [P]
    if not fisher_damping > 0:
        raise ValueError(f"fisher_damping must be positive, got {fisher_damping}")
    if not noise > 0:
        raise ValueError(f"noise must be positive, got {noise}")
    U64 = U.to(torch.float64)
    M = U64 @ U64.T  # [mu, mu], paper's U^T U
    eps = fisher_damping * torch.trace(M) / (mu * P)
    if not eps > 0:  # every score is zero: no direction at all
        return torch.zeros(P, dtype=U.dtype, device=U.device)
    m, V = torch.linalg.eigh(M)  # M = V diag(m) V^T
    m = m.clamp_min(0)  # M is PSD; eigh can return tiny negatives
    k = mu * m / (m + mu * eps)  # eigenvalues of K, in [0, mu)
    sigma = noise * mu
    cy = V @ ((V.T @ y) / (k + sigma))  # C Y [mu]
    return U.T @ cy.to(U.dtype)  # [P]
