"""Policy quantities on padded trajectory batches: log-probabilities and the state KL.

Every function takes a TensorDict actor: a TorchRL ``ProbabilisticActor`` (anything with
``get_dist``) or a plain ``TensorDictModule`` that writes categorical logits. Policies are
categorical (the paper) or Gaussian (``Normal``, ``IndependentNormal``, ``TanhNormal``:
continuous actions, beyond the paper); :func:`check_supported_policy` rejects the rest.
"""

from __future__ import annotations

import contextlib
import weakref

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
    which every caller masks out. A Gaussian policy likewise, its padded positions
    ``N(0, 1)``.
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
        gaussian = gaussian_parameters(dist)
        if gaussian is not None:
            loc, log_scale, _ = gaussian  # [N, A]

            def scatter(t, fill):
                return t.new_full((*mask.shape, *t.shape[1:]), fill).index_put((mask,), t)

            return _gaussian_like(dist, scatter(loc, 0.0), scatter(log_scale.exp(), 1.0))
    return _distribution(actor, trajectories, logits_key)


def valid_state_distribution(
    actor, states: TensorDictBase, *, logits_key: NestedKey = "logits"
) -> D.Distribution:
    """The action distribution of ``actor`` at the ``[N]`` valid states ``states`` of a
    padded batch (``trajectories.select(*actor.in_keys)[mask]``), packed: the same
    floats as :func:`policy_distribution` on the padded batch at those states, bit for
    bit, without the ``[mu, T]`` scatter (its normalisation of the scattered logits is
    repeated here on the packed ones)."""
    dist = _distribution(actor, states, logits_key)  # [N]
    if isinstance(dist, (D.Categorical, D.OneHotCategorical)):
        return type(dist)(logits=dist.logits)
    gaussian = gaussian_parameters(dist)
    if gaussian is not None:
        loc, log_scale, _ = gaussian
        return _gaussian_like(dist, loc, log_scale.exp())
    return dist


def pack_distribution(dist: D.Distribution, mask: torch.Tensor) -> D.Distribution:
    """``dist`` (``[mu, T]`` states) at the valid states ``mask``, ``[N]`` in mask order,
    with its stored parameters indexed as they are (not recomputed from one another:
    ``mean_state_kl`` of packed distributions equals the padded one bit for bit).
    Categorical or Gaussian (:func:`check_supported_policy`)."""
    check_supported_policy(dist)
    if isinstance(dist, (D.Categorical, D.OneHotCategorical)):
        logits = dist.logits[mask]
        packed = type(dist)(logits=logits)
        packed.logits = logits  # the stored log-probs themselves, not renormalised
        return packed
    base = dist.base_dist if isinstance(dist, D.TransformedDistribution) else dist
    if isinstance(base, D.Independent):
        base = base.base_dist
    return _gaussian_like(dist, base.loc[mask], base.scale[mask])


#: Categorical actors of the standard structure are evaluated by calling their network on
#: the input tensor (:func:`_lean_categorical`); ``False`` always goes through TorchRL's
#: ``get_dist`` (the reference path kept for benchmarks and tests).
LEAN_ACTORS = True
_LEAN: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _lean_categorical(actor):
    """``(network, input key)`` when ``actor.get_dist(td)`` is exactly
    ``Categorical(logits=network(td[input key]))``: a ``ProbabilisticActor`` of one
    ``TensorDictModule`` (one input, one output) and a ``SafeProbabilisticModule`` building a
    plain ``torch.distributions.Categorical`` from that output, with no other argument
    (what :func:`torchrl_em.models.make_actor` builds for discrete actions); else ``None``.
    TorchRL's ``get_dist`` then does the same computation through its TensorDict machinery
    (copies, key lookups), a third of the cost of a loss minibatch's forward."""
    if not LEAN_ACTORS:
        return None
    try:
        return _LEAN[actor]
    except (KeyError, TypeError):
        pass
    lean = None
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ProbabilisticActor, SafeProbabilisticModule

    modules = getattr(actor, "module", None)
    if type(actor) is ProbabilisticActor and isinstance(modules, torch.nn.ModuleList):
        if len(modules) == 2:
            net, head = modules
            if (
                type(net) is TensorDictModule
                and type(head) is SafeProbabilisticModule
                and len(net.in_keys) == 1
                and len(net.out_keys) == 1
                and head.distribution_class is D.Categorical
                and not head.distribution_kwargs
                and list(head.dist_keys) == ["logits"]
                and list(head.in_keys) == list(net.out_keys)
                and isinstance(net.module, torch.nn.Module)
            ):
                lean = (net.module, net.in_keys[0])
    with contextlib.suppress(TypeError):
        _LEAN[actor] = lean
    return lean


def _distribution(actor, td: TensorDictBase, logits_key: NestedKey) -> D.Distribution:
    lean = _lean_categorical(actor)
    if lean is not None:
        network, in_key = lean
        return D.Categorical(logits=network(td.get(in_key)))
    if hasattr(actor, "get_dist"):
        return _per_state(actor.get_dist(td.copy()), td.batch_dims)
    out = actor(td.copy())
    return D.Categorical(logits=out.get(logits_key))


def _per_state(dist: D.Distribution, batch_dims: int) -> D.Distribution:
    """A plain ``Normal`` over an action vector (batch shape ``[..., A]``) as one
    distribution per state: ``Independent`` over the action dimensions, so that
    ``log_prob`` sums over them (``log pi(a|s) = sum_k log N(a_k; mu_k, sigma_k)``) and
    every caller sees per-state log-probs, as for a categorical policy."""
    extra = len(dist.batch_shape) - batch_dims
    if isinstance(dist, D.Normal) and extra > 0:
        return D.Independent(dist, extra)
    return dist


def gaussian_parameters(dist: D.Distribution) -> tuple[torch.Tensor, torch.Tensor, int] | None:
    """``(loc, log_scale, event_dims)`` of a Gaussian policy's per-state distribution, or
    ``None`` when ``dist`` is not one of the supported Gaussians.

    Supported: ``Normal``; ``Independent(Normal)`` (TorchRL's ``IndependentNormal``);
    TorchRL's ``TanhNormal`` (its pre-tanh ``Normal``). The squashing of ``TanhNormal``
    (tanh, then the fixed affine map onto ``[low, high]``) is a fixed bijection, and a
    KL divergence is invariant under a bijection applied to both arguments, so the KL of
    two ``TanhNormal`` with the same bounds equals the KL of their pre-tanh Normals
    exactly (closed form, no sampling), and so does its Hessian (eq. 14).
    """
    event_dims = 0
    base = dist
    if isinstance(base, D.TransformedDistribution):
        if not _is_tanh_squash(base):
            return None
        base = base.base_dist
    if isinstance(base, D.Independent):
        event_dims = base.reinterpreted_batch_ndims
        base = base.base_dist
    if type(base) is not D.Normal:
        return None
    return base.loc, base.scale.log(), event_dims


def _is_tanh_squash(dist: D.TransformedDistribution) -> bool:
    from torchrl.modules import TanhNormal

    return isinstance(dist, TanhNormal)


def _same_squash(reference: D.Distribution, new: D.Distribution) -> bool:
    """Both unsquashed, or both ``TanhNormal`` onto the same ``[low, high]``."""
    ref_tanh = isinstance(reference, D.TransformedDistribution)
    if ref_tanh != isinstance(new, D.TransformedDistribution):
        return False
    if not ref_tanh:
        return True

    def same(a, b) -> bool:
        a, b = torch.as_tensor(a), torch.as_tensor(b)
        return bool((a.to(b.dtype) == b).all())  # broadcast: a scalar bound or one per dim

    return same(reference.low, new.low) and same(reference.high, new.high)


def _rebuild_gaussian(dist: D.Distribution, fn) -> D.Distribution:
    """``dist`` with ``fn`` applied to its (pre-tanh) ``loc`` and ``scale``."""
    params = gaussian_parameters(dist)
    if params is None:
        raise TypeError(f"not a supported Gaussian policy distribution: {type(dist).__name__}")
    loc, log_scale, _ = params
    return _gaussian_like(dist, fn(loc), fn(log_scale.exp()))


def _gaussian_like(dist: D.Distribution, loc: torch.Tensor, scale: torch.Tensor) -> D.Distribution:
    """A Gaussian of ``dist``'s kind (same event dims, same squashing) with new (pre-tanh)
    ``loc`` and ``scale``."""
    _, _, event_dims = gaussian_parameters(dist)
    if isinstance(dist, D.TransformedDistribution):
        from torchrl.modules import TanhNormal

        return TanhNormal(
            loc,
            scale,
            low=dist.low,
            high=dist.high,
            event_dims=event_dims,
            tanh_loc=False,  # loc is already the location of the pre-tanh Normal
        )
    normal = D.Normal(loc, scale)
    return D.Independent(normal, event_dims) if event_dims else normal


def distribution_rows(dist: D.Distribution, index) -> D.Distribution:
    """The per-state distributions of ``dist`` at ``index`` of its leading batch dimension
    (e.g. every k-th trajectory of a ``[mu, T]`` batch); categorical or Gaussian."""
    check_supported_policy(dist)
    if isinstance(dist, (D.Categorical, D.OneHotCategorical)):
        return type(dist)(logits=dist.logits[index])
    return _rebuild_gaussian(dist, lambda t: t[index])


#: What :func:`check_supported_policy` accepts, for its error message.
SUPPORTED_POLICIES = (
    "Categorical, OneHotCategorical (discrete actions, the paper's policies); Normal, "
    "Independent(Normal) / torchrl.modules.IndependentNormal, torchrl.modules.TanhNormal "
    "(continuous actions)"
)


def check_supported_policy(dist: D.Distribution) -> None:
    """Raise a clear ``TypeError`` unless ``dist`` is a policy distribution the algorithms
    support, those whose state KL (eq. 13) has a closed form and its Hessian a
    Gauss-Newton product: ``Categorical`` (the paper's softmax policies; a plain
    ``TensorDictModule`` writing logits gives one), ``OneHotCategorical`` (torch's or
    TorchRL's), and the diagonal Gaussians of :func:`gaussian_parameters`: ``Normal``,
    ``Independent(Normal)`` (TorchRL's ``IndependentNormal``) and TorchRL's ``TanhNormal``
    (whose KL is exactly that of its pre-tanh Normal)."""
    if isinstance(dist, (D.Categorical, D.OneHotCategorical)):
        return
    if gaussian_parameters(dist) is not None:
        return
    raise TypeError(
        f"torchrl_em algorithms do not support a {type(dist).__name__} policy distribution: "
        f"the state KL (eq. 13) is implemented for {SUPPORTED_POLICIES}. Build the actor "
        "with torchrl_em.models.make_actor (categorical or Gaussian from the env's action "
        "spec)."
    )


def step_log_prob(dist: D.Distribution, action: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``log pi_theta(a_t|s_t)`` per step, shaped like ``mask`` (``[mu, T]``).

    A Gaussian over an action vector gives one log-density per action dimension when its
    event shape is empty (a plain ``Normal``); those are summed here, in one place, so
    that ``log pi(a|s) = sum_k log N(a_k; mu_k, sigma_k)`` whatever the distribution's
    event shape.
    """
    log_prob = dist.log_prob(action)
    extra = log_prob.dim() - mask.dim()
    if extra > 0:
        log_prob = log_prob.sum(tuple(range(-extra, 0)))  # [mu, T, A] -> [mu, T]
    return log_prob


def trajectory_log_prob(
    dist: D.Distribution, action: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """``log Pr_theta(xi) = sum_t log pi_theta(a_t|s_t)`` over valid steps (the dynamics
    cancel in every ratio of the paper). Returns ``[mu]``; a Gaussian's per-dimension
    log-densities are summed by :func:`step_log_prob`."""
    log_prob = step_log_prob(dist, action, mask)  # [mu, T]
    return torch.where(mask, log_prob, torch.zeros_like(log_prob)).sum(-1)


def mean_state_kl(
    reference: D.Distribution, new: D.Distribution, mask: torch.Tensor
) -> torch.Tensor:
    """``D1 = mean over valid states of KL(pi_theta(.|s) || pi_theta'(.|s))`` (eq. 4, 13).

    ``reference`` is the policy at the start of the update; padding is masked out, and the
    result does not depend on how much of it there is (bit for bit). The per-state terms
    are :func:`state_kls`'s.
    """
    kl = state_kls(reference, new, mask)
    # The sum over the valid states in mask order: the same floats summed in the same
    # order whatever padding surrounds them (a sum over [mu, T] with zeros on padding
    # groups its terms by position, so float32 rounding would depend on T).
    return kl.sum() / mask.sum()


def state_kls(reference: D.Distribution, new: D.Distribution, mask: torch.Tensor) -> torch.Tensor:
    """``KL(pi_theta(.|s) || pi_theta'(.|s))`` of each valid state, ``[N]`` in mask order
    (the terms of eq. 13's mean, :func:`mean_state_kl`).

    For categorical policies the KL is computed from log-softmaxed logits, which stays
    finite (and twice differentiable) where a probability underflows to 0 in float32;
    ``torch.distributions.kl_divergence`` returns inf there. It is summed as
    ``sum_a p_a (e^-d_a - 1 + d_a)`` with ``d = log p - log q``: equal to ``sum_a p_a d_a``
    (since ``sum_a p_a e^-d_a = sum_a q_a = 1``) but with terms that are all ``>= 0`` and
    ``O(d^2)``, so the small KLs of a trust region (1e-4) are not lost to cancellation in
    float32 (``sum_a p_a d_a`` adds ``O(d)`` terms of both signs).
    """
    if isinstance(reference, D.Categorical) and isinstance(new, D.Categorical):
        log_p, log_q = reference.logits, new.logits  # normalised log-probs, [mu, T, A]
        d, p = log_p - log_q, log_p.exp()
        # p e^-d = q overflows as a product where p << q (p underflowed): there the plain
        # p d + q - p has no cancellation to fear. Elsewhere p (e^-d - 1 + d), all >= 0.
        far = d < -20
        near = p * _expm1_minus_x(torch.where(far, torch.zeros_like(d), -d))
        kl = torch.where(far, p * d + log_q.exp() - p, near).sum(-1)  # [mu, T]
    elif gaussian_parameters(reference) is not None and gaussian_parameters(new) is not None:
        kl = gaussian_state_kl(reference, new, mask.dim())  # [mu, T]
    else:
        kl = D.kl_divergence(reference, new)  # [mu, T]
    valid = kl[mask]
    if valid.numel() == 0:
        raise ValueError("state KL: the batch holds no valid state (empty mask)")
    return valid


def _expm1_minus_x(x: torch.Tensor) -> torch.Tensor:
    """``e^x - 1 - x`` without cancellation: its Taylor series (to ``x^6``, relative error
    < 1e-9) where ``|x| < 0.1``, the direct form elsewhere (cancellation there costs at
    most ~1.3 of float32's 7 digits)."""
    small = x.abs() < 0.1
    xs = torch.where(small, x, torch.zeros_like(x))
    series = xs * xs * (1 / 2 + xs * (1 / 6 + xs * (1 / 24 + xs * (1 / 120 + xs / 720))))
    xl = torch.where(small, torch.ones_like(x), x)
    return torch.where(small, series, torch.expm1(xl) - xl)


def gaussian_state_kl(
    reference: D.Distribution, new: D.Distribution, batch_dims: int
) -> torch.Tensor:
    """``KL(pi_theta(.|s) || pi_theta'(.|s))`` per state for Gaussian policies (eq. 13), in
    closed form, summed over the action dimensions (the dimensions are independent):

    ``KL = sum_k [ (mu_k - mu'_k)^2 / (2 sigma'_k^2) + (e^x_k - 1 - x_k) / 2 ]``,
    ``x_k = 2 (log sigma_k - log sigma'_k)``,

    which is the usual ``log(sigma'/sigma) + (sigma^2 + (mu - mu')^2) / (2 sigma'^2) - 1/2``
    rearranged so that every term is ``>= 0`` and ``O(step^2)``: the small KLs of a
    trust region are not lost to cancellation in float32. For ``TanhNormal`` it is the
    KL of the pre-tanh Normals, which is exact (:func:`gaussian_parameters`); both must
    squash onto the same bounds. Returns the KL with ``batch_dims`` dimensions
    (``[mu, T]``).
    """
    if not _same_squash(reference, new):
        raise TypeError(
            "gaussian_state_kl: both policies must be TanhNormal onto the same bounds, or "
            f"both unsquashed; got {type(reference).__name__} and {type(new).__name__}"
        )
    loc_p, log_scale_p, _ = gaussian_parameters(reference)
    loc_q, log_scale_q, _ = gaussian_parameters(new)
    per_dim = 0.5 * ((loc_p - loc_q) / log_scale_q.exp()).pow(2) + 0.5 * _expm1_minus_x(
        2 * (log_scale_p - log_scale_q)
    )  # [mu, T, A]
    extra = per_dim.dim() - batch_dims
    return per_dim.sum(tuple(range(-extra, 0))) if extra > 0 else per_dim


def detached_distribution(dist: D.Distribution) -> D.Distribution:
    """A copy of ``dist`` with its parameters detached (the reference policy): the logits
    of a categorical, the (pre-tanh) ``loc`` and ``scale`` of a Gaussian."""
    check_supported_policy(dist)
    if isinstance(dist, (D.Categorical, D.OneHotCategorical)):
        return type(dist)(logits=dist.logits.detach())
    return _rebuild_gaussian(dist, torch.Tensor.detach)
