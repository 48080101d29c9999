"""Policy quantities on padded trajectory batches: log-probabilities and the state KL.

Every function takes a TensorDict actor: a TorchRL ``ProbabilisticActor`` (anything with
``get_dist``) or a plain ``TensorDictModule`` that writes categorical logits.
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase
from torch import distributions as D

#: Validity mask of padded trajectories (as in :mod:`torchrl_em.data`).
_MASK_KEY: NestedKey = ("collector", "mask")


def policy_distribution(
    actor, trajectories: TensorDictBase, *, logits_key: NestedKey = "logits"
) -> D.Distribution:
    """The action distribution ``pi(.|s)`` of ``actor`` at every state of ``trajectories``.

    Works on a shallow copy: ``get_dist`` writes ``"logits"`` into its input, which would
    otherwise leave stale logits behind and make a later old-vs-new KL read 0.

    On a padded ``[mu, T]`` batch with a ``("collector", "mask")`` entry, a categorical
    policy is evaluated on the valid states only (padding can be most of a batch: early
    CartPole episodes last ~20 of T = 200 steps); padded positions get uniform logits,
    which every caller masks out.
    """
    mask = trajectories.get(_MASK_KEY, None) if trajectories.batch_dims == 2 else None
    if mask is not None and mask.shape == trajectories.shape and not mask.all():
        in_keys = getattr(actor, "in_keys", None)
        states = trajectories.select(*in_keys) if in_keys else trajectories
        dist = _distribution(actor, states[mask], logits_key)  # [N]
        if isinstance(dist, (D.Categorical, D.OneHotCategorical)):
            logits = dist.logits  # [N, A]
            full = logits.new_zeros(*mask.shape, logits.shape[-1])  # [mu, T, A]
            full = full.index_put((mask,), logits)
            return type(dist)(logits=full)
    return _distribution(actor, trajectories, logits_key)


def _distribution(actor, td: TensorDictBase, logits_key: NestedKey) -> D.Distribution:
    if hasattr(actor, "get_dist"):
        return actor.get_dist(td.copy())
    out = actor(td.copy())
    return D.Categorical(logits=out.get(logits_key))


def check_categorical(dist: D.Distribution) -> None:
    """Raise a clear error unless ``dist`` is a categorical distribution over actions."""
    if not isinstance(dist, (D.Categorical, D.OneHotCategorical)):
        raise TypeError(
            "torchrl_em algorithms need a categorical policy (paper section II: discrete "
            f"actions), got a {type(dist).__name__} distribution. Build the actor with "
            "distribution_class=torch.distributions.Categorical, and discretize continuous "
            "actions first (torchrl_em.envs.JointActionDiscretizer)."
        )


def trajectory_log_prob(
    dist: D.Distribution, action: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """``log Pr_theta(xi) = sum_t log pi_theta(a_t|s_t)`` over valid steps (the dynamics
    cancel in every ratio of the paper). Returns ``[mu]``."""
    log_prob = dist.log_prob(action)  # [mu, T]
    return torch.where(mask, log_prob, torch.zeros_like(log_prob)).sum(-1)


def mean_state_kl(
    reference: D.Distribution, new: D.Distribution, mask: torch.Tensor
) -> torch.Tensor:
    """``D1 = mean over valid states of KL(pi_theta(.|s) || pi_theta'(.|s))`` (eq. 4, 13).

    ``reference`` is the policy at the start of the update; padding is masked out.
    For categorical policies the KL is computed from log-softmaxed logits, which stays
    finite (and twice differentiable) where a probability underflows to 0 in float32;
    ``torch.distributions.kl_divergence`` returns inf there. It is summed as
    ``sum_a p_a (d_a + expm1(-d_a))`` with ``d = log p - log q``: equal to ``sum_a p_a d_a``
    (since ``sum_a p_a e^-d_a = sum_a q_a = 1``) but with terms that are all ``>= 0`` and
    ``O(d^2)``, so the small KLs of a trust region (1e-4) are not lost to cancellation in
    float32 (``sum_a p_a d_a`` adds ``O(d)`` terms of both signs).
    """
    if isinstance(reference, D.Categorical) and isinstance(new, D.Categorical):
        log_p, log_q = reference.logits, new.logits  # normalised log-probs, [mu, T, A]
        d = log_p - log_q
        kl = (log_p.exp() * (d + torch.expm1(-d))).sum(-1)  # [mu, T]
    else:
        kl = D.kl_divergence(reference, new)  # [mu, T]
    n_valid = mask.sum()
    if n_valid == 0:
        raise ValueError("mean_state_kl: the batch holds no valid state (empty mask)")
    return torch.where(mask, kl, torch.zeros_like(kl)).sum() / n_valid


def detached_distribution(dist: D.Distribution) -> D.Distribution:
    """A copy of a categorical ``dist`` with its logits detached (the reference policy)."""
    check_categorical(dist)
    return type(dist)(logits=dist.logits.detach())
