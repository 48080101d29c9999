"""The trust-region engine shared by CBEM (Algorithm 1) and the TRPO baseline.

Given a policy-gradient direction ``g`` (eq. 8 for CBEM, the importance-weighted GAE
surrogate's gradient for TRPO) and the mean state KL ``D1(theta, theta')`` (eq. 13), one
:func:`trust_region_step` solves the linearised problem of eq. 15::

    max_Delta  Delta^T g    s.t.  1/2 Delta^T A Delta <= delta          (eq. 14-15)

where ``A`` is the Hessian of ``D1`` at ``theta' = theta`` (the Fisher information of the
state distributions). The steps are those of eq. 16 and Algorithm 1:

1. ``Delta = CG(A, g)``: :func:`conjugate_gradient` with Fisher-vector products
   (:func:`fisher_vector_product`, double backprop through ``D1`` plus a damping term);
   ``A`` is never formed.
2. ``beta = sqrt(2 delta / Delta^T A Delta)`` (eq. 16's ``1/g``).
3. :func:`backtracking_line_search`: try ``theta + alpha beta Delta`` for
   ``alpha = 1, 0.8, 0.64, ...`` and accept the first point whose *measured* ``D1 <= delta``
   (and, where a surrogate is given, that improves it); if none, restore ``theta``
   bit for bit and report the rejection.

A degenerate batch (zero or non-finite ``g``, CG result or ``Delta^T A Delta``; e.g. CBEM
when every trajectory has the same return) is *skipped*: the parameters are not touched
and the diagnostics say so, never NaN parameters.

Every function works on a list of parameter tensors (any TensorDict actor's
``parameters()``) and flat vectors ``[P]`` in the order of that list.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import nn

from torchrl_em.functional.policy import (
    distribution_rows,
    gaussian_parameters,
    mean_state_kl,
    pack_distribution,
    policy_distribution,
    valid_state_distribution,
)

#: Evaluates a scalar (``D1`` or a surrogate) at the current parameter values.
ScalarFn = Callable[[], torch.Tensor]


def flat_concat(tensors: Sequence[torch.Tensor]) -> torch.Tensor:
    """Concatenate tensors (parameters, gradients) into one flat vector ``[P]``."""
    return torch.cat([t.reshape(-1) for t in tensors])


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    *,
    iterations: int = 10,
    residual_tol: float = 1e-10,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Approximately solve ``A x = b`` for a symmetric positive-definite ``A`` (eq. 16).

    ``A`` is only touched through ``matvec(v) = A v``. Starts at ``x = 0`` and stops after
    ``iterations`` steps or once the squared residual ``|b - A x|^2`` drops below
    ``residual_tol`` (the rllab / TRPO convention).

    Args:
        matvec: ``v [P] -> A v [P]``.
        b: right-hand side ``[P]``.

    Keyword Args:
        iterations (int): at most this many CG steps (>= 1). The paper uses 10 (section
            III); 10-20 is the usual range, more only helps when ``A`` is ill-conditioned.
        residual_tol (float): stop once ``|r|^2 < residual_tol`` (>= 0); 1e-10 default.

    Returns:
        ``(x, residual_norm)``: the solution ``[P]`` and ``|b - A x|`` of the iterate
        returned (a 0-dim tensor), both in ``b``'s dtype.

    >>> A = torch.tensor([[4.0, 1.0], [1.0, 3.0]], dtype=torch.float64)
    >>> x, res = conjugate_gradient(lambda v: A @ v, torch.tensor([1.0, 2.0], dtype=torch.float64))
    >>> x
    tensor([0.0909, 0.6364], dtype=torch.float64)
    """
    x, r = _conjugate_gradient(matvec, b, iterations=iterations, residual_tol=residual_tol)
    return x, r.dot(r).clamp_min(0).sqrt()


def _conjugate_gradient(matvec, b, *, iterations: int, residual_tol: float):
    """:func:`conjugate_gradient`'s iteration; returns ``x`` and the residual vector
    ``r = b - A x`` (kept by the recursion), so that ``x^T A x = x . (b - r)`` costs no
    extra product."""
    if iterations < 1:
        raise ValueError(f"CG needs at least one iteration, got {iterations}")
    x = torch.zeros_like(b)
    r = b.clone()  # residual b - A x at x = 0
    p = r.clone()
    rr = r.dot(r)
    for _ in range(iterations):
        if rr < residual_tol:
            break
        Ap = matvec(p)
        pAp = p.dot(Ap)
        if not (torch.isfinite(pAp) and pAp > 0):
            break  # A is not positive definite along p (or NaN): keep the current iterate
        alpha = rr / pAp
        x = x + alpha * p
        r = r - alpha * Ap
        rr_new = r.dot(r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x, r


def fisher_vector_product(
    kl_fn: ScalarFn, params: Sequence[torch.Tensor], *, damping: float = 1e-3
) -> Callable[[torch.Tensor], torch.Tensor]:
    """``v -> (A + damping I) v``, ``A = d^2 D1 / d theta'^2`` at ``theta' = theta`` (eq. 14).

    ``kl_fn()`` must return ``D1(theta, theta')`` for the current parameter values
    ``theta'`` (set equal to ``theta``), differentiable in ``params``, with the reference
    policy ``pi_theta`` detached. The KL is evaluated and differentiated once with
    ``create_graph=True``; each product is then one more backward pass through
    ``grad D1 . v`` (double backprop, as TRPO does), so ``A`` is never formed.

    Keyword Args:
        damping (float): ``lambda`` of ``A + lambda I`` (>= 0). Keeps CG well posed where
            ``A`` is singular (always, when ``P`` exceeds the number of states). rllab
            uses 1e-5 to 1e-2; 1e-3 default. Larger values shorten and bend the step
            towards the plain gradient.
    """
    if damping < 0:
        raise ValueError(f"damping must be >= 0, got {damping}")
    params = list(params)
    with torch.enable_grad():
        kl = kl_fn()
        grads = torch.autograd.grad(kl, params, create_graph=True, allow_unused=True)
    grad_kl = flat_concat(_zeros_for_unused(grads, params))  # [P], graph kept for backward 2

    def fvp(v: torch.Tensor) -> torch.Tensor:
        v = v.detach().to(grad_kl.dtype)
        if not grad_kl.requires_grad:  # D1 at most linear in theta': no curvature
            return damping * v
        with torch.enable_grad():
            hv = torch.autograd.grad(grad_kl.dot(v), params, retain_graph=True, allow_unused=True)
        return flat_concat(_zeros_for_unused(hv, params)).detach() + damping * v  # [P]

    return fvp


def _zeros_for_unused(grads, params) -> list[torch.Tensor]:
    """Parameters the KL does not depend on get a zero gradient (not ``None``)."""
    return [torch.zeros_like(p) if g is None else g for g, p in zip(grads, params, strict=True)]


def _set_params(params, saved, direction, alpha: float) -> None:
    with torch.no_grad():
        offset = 0
        for p, s in zip(params, saved, strict=True):
            n = p.numel()
            p.copy_(s + alpha * direction[offset : offset + n].view_as(p).to(p.dtype))
            offset += n


def _restore(params, saved) -> None:
    with torch.no_grad():
        for p, s in zip(params, saved, strict=True):
            p.copy_(s)


def backtracking_line_search(
    params: Sequence[torch.Tensor],
    full_step: torch.Tensor,
    kl_fn: ScalarFn,
    *,
    delta: float,
    surrogate_fn: ScalarFn | None = None,
    backtrack_factor: float = 0.8,
    max_backtracks: int = 15,
) -> TensorDict:
    """Algorithm 1, lines 5-6: shrink ``full_step`` until the measured ``D1 <= delta``.

    Tries ``theta + alpha * full_step`` for ``alpha = 1, f, f^2, ...`` (``f =
    backtrack_factor``), at most ``max_backtracks`` tries, and keeps the first one whose
    measured ``kl_fn() <= delta`` (finite), and, when ``surrogate_fn`` is given, whose
    surrogate is larger than at ``theta`` (TRPO's extra condition). If no try passes,
    every parameter is restored bit for bit to its value on entry.

    Keyword Args:
        delta (float): the KL bound (> 0).
        surrogate_fn: optional objective to *increase* (evaluated without gradients).
        backtrack_factor (float): ``f`` in ``(0, 1)``; 0.8 in the paper (rllab). Values
            near 1 search finely but cost more tries.
        max_backtracks (int): tries (>= 1); 15 in the paper, so the smallest step tried is
            ``0.8^14 ~ 4%`` of the full one.

    Returns:
        Diagnostics: ``accepted``, ``kl`` (of the kept parameters, 0 if rejected),
        ``step_fraction`` (``alpha`` accepted, 0 if rejected), ``backtracks`` (tries
        rejected before acceptance; ``max_backtracks`` if none passed),
        ``surrogate_improvement`` (NaN without a surrogate or when rejected).
    """
    if not (delta > 0 and math.isfinite(delta)):
        raise ValueError(f"delta must be positive and finite, got {delta}")
    if not 0 < backtrack_factor < 1:
        raise ValueError(f"backtrack_factor must lie in (0, 1), got {backtrack_factor}")
    if max_backtracks < 1:
        raise ValueError(f"max_backtracks must be >= 1, got {max_backtracks}")
    params = list(params)
    full_step = full_step.detach()
    saved = [p.detach().clone() for p in params]
    with torch.no_grad():
        surrogate_before = float(surrogate_fn()) if surrogate_fn is not None else math.nan
    for tries in range(max_backtracks):
        alpha = backtrack_factor**tries
        _set_params(params, saved, full_step, alpha)
        with torch.no_grad():
            kl = float(kl_fn())
            ok = math.isfinite(kl) and kl <= delta
            improvement = math.nan
            if ok and surrogate_fn is not None:
                improvement = float(surrogate_fn()) - surrogate_before
                ok = math.isfinite(improvement) and improvement > 0
        if ok and all(torch.isfinite(p).all() for p in params):
            return _diagnostics(True, kl, alpha, tries, improvement)
    _restore(params, saved)
    return _diagnostics(False, 0.0, 0.0, max_backtracks, math.nan)


def _diagnostics(accepted, kl, step_fraction, backtracks, improvement) -> TensorDict:
    return TensorDict(
        {
            "accepted": torch.tensor(accepted),
            "kl": torch.tensor(kl),
            "step_fraction": torch.tensor(step_fraction),
            "backtracks": torch.tensor(backtracks),
            "surrogate_improvement": torch.tensor(improvement),
        },
        batch_size=[],
    )


def trust_region_step(
    params: Sequence[torch.Tensor],
    gradient: torch.Tensor,
    kl_fn: ScalarFn,
    *,
    delta: float,
    surrogate_fn: ScalarFn | None = None,
    curvature_kl_fn: ScalarFn | None = None,
    cg_iterations: int = 10,
    cg_damping: float = 1e-3,
    cg_residual_tol: float = 1e-10,
    backtrack_factor: float = 0.8,
    max_backtracks: int = 15,
    fvp: str | None = None,
) -> TensorDict:
    """One trust-region update of ``params`` along ``gradient`` (eq. 14-16, Algorithm 1).

    ``Delta = CG(A, g)`` with ``A`` the damped KL Hessian (:func:`fisher_vector_product`),
    full step ``beta Delta`` with ``beta = sqrt(2 delta / Delta^T A Delta)``, then
    :func:`backtracking_line_search`. ``Delta^T A Delta`` uses the same damped ``A`` as CG
    (as rllab does), so the quadratic model of eq. 14 predicts ``D1 <= delta`` at the
    full step.

    Args:
        params: the parameters to update in place (e.g. ``list(actor.parameters())``).
        gradient: ``g [P]``, the ascent direction in the order of ``params``.
        kl_fn: ``D1(theta, theta')`` at the current parameter values, differentiable
            (reference policy detached).

    Keyword Args:
        delta (float): trust-region size on ``D1`` (> 0). Table I: 1e-4 for CBEM, 1e-3
            for TRPO; 1e-4 to 1e-1 in practice. Larger means longer steps.
        surrogate_fn: optional objective the accepted point must improve (TRPO).
        curvature_kl_fn: optional ``D1`` on a subset of the states, used only for the
            Fisher-vector products (CG and ``Delta^T A Delta``); the line search always
            measures ``kl_fn``, so the constraint holds on the whole batch. ``None``:
            ``kl_fn``.
        cg_iterations (int): CG steps (>= 1); 10 in the paper.
        cg_damping (float): damping ``lambda`` of ``A + lambda I`` (>= 0); 1e-3 default,
            1e-5 to 1e-1 sensible.
        cg_residual_tol (float): CG stops once ``|r|^2`` is below it.
        backtrack_factor (float), max_backtracks (int): see
            :func:`backtracking_line_search` (0.8 and 15 in the paper).
        fvp (str, optional): how ``A v`` is computed: ``"double_backprop"``
            (:func:`fisher_vector_product`, works for any ``kl_fn``) or
            ``"gauss_newton"`` (:func:`gauss_newton_fisher_vector_product`, needs a
            :class:`PolicyStateKL`; ~1.6x cheaper, equal up to rounding). ``None``: the
            KL's own choice (:class:`PolicyStateKL`), else double backprop.

    Returns:
        A batch-less TensorDict: ``accepted`` (a try met the constraints), ``applied``
        (the parameters changed), ``skipped`` (degenerate batch, nothing tried), ``kl``
        (measured ``D1`` of the kept parameters; 0 when unchanged), ``step_fraction``
        (``alpha``), ``backtracks``, ``cg_residual`` (``|g - A Delta| / |g|``),
        ``grad_norm``, ``step_scale`` (``beta``), ``expected_improvement``
        (``beta g^T Delta``, the linear model's gain at the full step) and
        ``surrogate_improvement``.
    """
    params = list(params)
    gradient = gradient.detach()
    grad_norm = gradient.norm()
    if not (torch.isfinite(gradient).all() and grad_norm > 0):
        return skipped_diagnostics(grad_norm)
    fvp = _fisher_product(curvature_kl_fn or kl_fn, params, damping=cg_damping, method=fvp)
    step_dir, residual = _conjugate_gradient(
        fvp, gradient, iterations=cg_iterations, residual_tol=cg_residual_tol
    )  # Delta [P], r = g - A Delta [P]
    cg_residual = residual.norm() / grad_norm
    if not (torch.isfinite(step_dir).all() and step_dir.norm() > 0):
        return skipped_diagnostics(grad_norm, cg_residual)
    # Delta^T A Delta = Delta . (g - r): CG's residual saves the 11th product (rllab
    # spends one more Fisher-vector product here; the two agree up to rounding).
    shs = step_dir.dot(gradient - residual)
    if not (torch.isfinite(shs) and shs > 0):
        return skipped_diagnostics(grad_norm, cg_residual)
    beta = torch.sqrt(2 * delta / shs)
    result = backtracking_line_search(
        params,
        beta * step_dir,
        kl_fn,
        delta=delta,
        surrogate_fn=surrogate_fn,
        backtrack_factor=backtrack_factor,
        max_backtracks=max_backtracks,
    )
    result.update(
        {
            "applied": result["accepted"].clone(),
            "skipped": torch.tensor(False),
            "cg_residual": cg_residual.detach().float(),
            "grad_norm": grad_norm.float(),
            "step_scale": beta.detach().float(),
            "expected_improvement": (beta * gradient.dot(step_dir)).detach().float(),
        }
    )
    return result


def _fisher_product(kl_fn, params, *, damping: float, method: str | None):
    """The Fisher-vector product of ``kl_fn``'s Hessian by ``method`` (see
    :func:`trust_region_step`)."""
    if method is not None and method not in FVP_METHODS:
        raise ValueError(f"fvp must be one of {FVP_METHODS}, got {method!r}")
    if isinstance(kl_fn, PolicyStateKL):
        return kl_fn.fisher_vector_product(params, damping=damping, method=method)
    if method == "gauss_newton":
        raise ValueError(
            "fvp='gauss_newton' needs the KL as a PolicyStateKL (policy_kl_functions); "
            "a plain kl_fn only supports 'double_backprop'"
        )
    return fisher_vector_product(kl_fn, params, damping=damping)


def skipped_diagnostics(
    grad_norm: torch.Tensor, cg_residual: torch.Tensor | float = math.nan
) -> TensorDict:
    """Diagnostics of an update that was not attempted (degenerate batch)."""
    return TensorDict(
        {
            "accepted": torch.tensor(False),
            "applied": torch.tensor(False),
            "skipped": torch.tensor(True),
            "kl": torch.tensor(0.0),
            "step_fraction": torch.tensor(0.0),
            "backtracks": torch.tensor(0),
            "cg_residual": torch.as_tensor(cg_residual, dtype=torch.float32),
            "grad_norm": torch.as_tensor(grad_norm, dtype=torch.float32),
            "step_scale": torch.tensor(0.0),
            "expected_improvement": torch.tensor(0.0),
            "surrogate_improvement": torch.tensor(math.nan),
        },
        batch_size=[],
    )


#: Fisher-vector product of :func:`policy_kl_functions`' KLs when none is named.
#: Double backprop, the old behaviour: the Gauss-Newton product equals it to ~4e-8 per
#: product and is ~1.6x cheaper, but float32 CG amplifies that rounding (~1% different
#: steps) and CBEM's tuned CartPole preset then solved 6 of seeds 0-7 against 7 of 8 with
#: double backprop (benchmarks/README.md); opt in with ``fvp="gauss_newton"``.
DEFAULT_FVP = "double_backprop"
FVP_METHODS = ("double_backprop", "gauss_newton")


def categorical_fisher_product(logits: torch.Tensor) -> Callable[[torch.Tensor], torch.Tensor]:
    """``u -> F u`` per state, ``F = diag(p) - p p^T``: the Fisher of ``softmax(logits)``
    in logit space, i.e. the Hessian of ``KL(p || softmax(z'))`` in ``z'`` at ``z' = z``.

    ``logits [N, A]`` (normalised or not); ``u [N, A]``. ``F 1 = 0``: a constant shift of
    a state's logits changes nothing, so raw and log-softmaxed logits give the same
    Gauss-Newton product.
    """
    p = torch.softmax(logits.detach(), dim=-1)  # [N, A]

    def product(u: torch.Tensor) -> torch.Tensor:
        return p * u - p * (p * u).sum(-1, keepdim=True)  # [N, A]

    return product


def gaussian_fisher_product(
    loc: torch.Tensor, log_scale: torch.Tensor
) -> tuple[torch.Tensor, Callable[[torch.Tensor], torch.Tensor]]:
    """``(z [N, 2k], u -> F u)`` for a diagonal Gaussian per state, ``z = (mu, log sigma)``
    (``k`` action dimensions, flattened).

    ``F`` is the Fisher of ``N(mu, diag(sigma^2))`` in ``(mu, log sigma)``, i.e. the
    Hessian of the closed-form KL (:func:`~torchrl_em.functional.policy.gaussian_state_kl`)
    in ``(mu', log sigma')`` at equality: block diagonal, ``1 / sigma_k^2`` on the mean
    block and ``2`` on the log-std block, no cross terms. With a state-independent
    log-std, ``log sigma`` is the same parameter at every state; the Jacobian carries that.
    """
    log_scale = log_scale.expand_as(loc).reshape(loc.shape[0], -1)  # [N, k]
    loc = loc.reshape(loc.shape[0], -1)  # [N, k]
    precision = torch.exp(-2 * log_scale.detach())  # 1 / sigma^2, [N, k]
    weights = torch.cat([precision, torch.full_like(precision, 2.0)], dim=-1)  # [N, 2k]

    def product(u: torch.Tensor) -> torch.Tensor:
        return weights * u  # [N, 2k]

    return torch.cat([loc, log_scale], dim=-1), product


def state_fisher_product(dist: torch.distributions.Distribution):
    """The per-state Fisher of ``dist``'s parameters, as ``(parameters [N, k], u -> F u)``.

    Categorical (the paper's policies): the logits and ``diag(p) - p p^T``
    (:func:`categorical_fisher_product`). Gaussian (``Normal``, ``IndependentNormal``,
    ``TanhNormal``'s pre-tanh Normal): ``(mu, log sigma)`` and
    ``u -> u * (1 / sigma^2, 2)`` (:func:`gaussian_fisher_product`). Nothing else in
    :func:`gauss_newton_fisher_vector_product` depends on the distribution.
    """
    if isinstance(dist, (torch.distributions.Categorical, torch.distributions.OneHotCategorical)):
        return dist.logits, categorical_fisher_product(dist.logits)
    gaussian = gaussian_parameters(dist)
    if gaussian is not None:
        loc, log_scale, _ = gaussian
        return gaussian_fisher_product(loc, log_scale)
    raise TypeError(
        f"the Gauss-Newton Fisher-vector product supports categorical and Gaussian policies, "
        f"got a {type(dist).__name__}; use fvp='double_backprop'"
    )


def gauss_newton_fisher_vector_product(
    actor: nn.Module,
    states: TensorDictBase,
    params: Sequence[torch.Tensor],
    *,
    damping: float = 1e-3,
    logits_key: NestedKey = "logits",
) -> Callable[[torch.Tensor], torch.Tensor]:
    """``v -> (A + damping I) v`` for ``A`` the Hessian of ``D1`` at ``theta' = theta`` (eq. 14),
    in Gauss-Newton form, without double backprop through the KL.

    ``D1 = 1/N sum_s KL(pi_theta(.|s) || pi_theta'(.|s))`` over the ``N`` (valid) states.
    Its Hessian at ``theta' = theta`` is ``1/N sum_s J_s^T F_s J_s`` exactly: ``J_s`` is the
    Jacobian of state ``s``'s distribution parameters (logits) in ``theta``, ``F_s`` their
    Fisher (:func:`state_fisher_product`: ``diag(p_s) - p_s p_s^T``), and the term with
    second derivatives of the logits drops out because the KL's gradient in the logits,
    ``p' - p``, is 0 there. The same as :func:`fisher_vector_product` up to rounding.

    One forward pass is kept for every product; a product is ``J v`` by the double-vjp
    trick (the derivative of the linear map ``u -> J^T u`` in ``u``, which reuses the
    stored activations) followed by one vjp ``J^T (F J v) / N``; no KL graph is built.
    Cost per product against double backprop: ``benchmarks/bench_cbem_update.py``.

    Args:
        actor: the TensorDict actor.
        states: ``[N]`` TensorDict of the states (the actor's inputs), padding removed.
        params: the parameters ``theta`` to differentiate in (flat vectors follow their
            order).

    Keyword Args:
        damping (float): ``lambda`` of ``A + lambda I`` (>= 0), as in
            :func:`fisher_vector_product`.
        logits_key: where a plain ``TensorDictModule`` actor writes its logits.
    """
    if damping < 0:
        raise ValueError(f"damping must be >= 0, got {damping}")
    params = list(params)
    n_states = states.shape[0]
    if n_states == 0:
        raise ValueError("gauss_newton_fisher_vector_product: no state to measure the KL on")
    with torch.enable_grad():
        dist = policy_distribution(actor, states, logits_key=logits_key)
        z, fisher = state_fisher_product(dist)  # z [N, k]
        if not z.requires_grad:  # the policy does not depend on params: no curvature
            return lambda v: damping * v.detach()
        u = torch.zeros_like(z, requires_grad=True)
        grads = torch.autograd.grad(z, params, u, create_graph=True, allow_unused=True)
    used = [i for i, g in enumerate(grads) if g is not None]
    sizes = [p.numel() for p in params]

    def fvp(v: torch.Tensor) -> torch.Tensor:
        v = v.detach().to(z.dtype)
        pieces = [t.view_as(p) for t, p in zip(v.split(sizes), params, strict=True)]
        with torch.enable_grad():
            (jv,) = torch.autograd.grad(
                [grads[i] for i in used], u, [pieces[i] for i in used], retain_graph=True
            )  # J v, [N, k]
            jt = torch.autograd.grad(
                z, params, fisher(jv) / n_states, retain_graph=True, allow_unused=True
            )  # J^T F J v / N
        return flat_concat(_zeros_for_unused(jt, params)) + damping * v  # [P]

    return fvp


#: :class:`PolicyStateKL` evaluates the KL on the packed valid states (``True``) or, the
#: reference path kept for benchmarks and tests, on the padded ``[mu, T]`` batch.
PACKED_STATES = True


class PolicyStateKL:
    """``D1(theta, theta')`` (eq. 13) of ``actor`` from ``reference`` on the valid states of
    ``trajectories``, evaluated at the actor's current parameters when called; it also
    builds its Hessian's Fisher-vector products (:meth:`fisher_vector_product`).

    The valid states are gathered once, ``[N]``, and every evaluation (each line-search
    try, the graph the Fisher-vector products differentiate) runs on them: no ``[mu, T]``
    scatter of the policy's outputs and no KL terms on padding, the same floats bit for
    bit (:func:`~torchrl_em.functional.policy.valid_state_distribution`)."""

    def __init__(
        self,
        actor,
        trajectories,
        mask,
        reference,
        *,
        fvp: str | None = None,
        logits_key: NestedKey = "logits",
    ):
        fvp = DEFAULT_FVP if fvp is None else fvp
        if fvp not in FVP_METHODS:
            raise ValueError(f"fvp must be one of {FVP_METHODS}, got {fvp!r}")
        self.actor, self.trajectories, self.mask, self.reference = (
            actor,
            trajectories,
            mask,
            reference,
        )
        self.fvp = fvp
        self.logits_key = logits_key
        in_keys = getattr(actor, "in_keys", None)
        states = trajectories.select(*in_keys) if in_keys else trajectories
        self.states = states[mask]  # [N]
        self.packed = PACKED_STATES
        if self.packed:
            self.packed_reference = pack_distribution(reference, mask)  # [N]
            self.valid = torch.ones(self.states.shape, dtype=torch.bool, device=mask.device)

    def __call__(self) -> torch.Tensor:
        if self.packed:
            new = valid_state_distribution(self.actor, self.states, logits_key=self.logits_key)
            return mean_state_kl(self.packed_reference, new, self.valid)
        return mean_state_kl(
            self.reference,
            policy_distribution(self.actor, self.trajectories, logits_key=self.logits_key),
            self.mask,
        )

    def fisher_vector_product(self, params, *, damping: float, method: str | None = None):
        """``v -> (A + damping I) v`` by ``method`` (default: this KL's ``fvp``):
        :func:`gauss_newton_fisher_vector_product` or :func:`fisher_vector_product`."""
        method = method or self.fvp
        if method == "double_backprop":
            return fisher_vector_product(self, params, damping=damping)
        return gauss_newton_fisher_vector_product(
            self.actor, self.states, params, damping=damping, logits_key=self.logits_key
        )


def policy_kl_functions(
    actor,
    trajectories,
    mask,
    reference,
    *,
    hessian_subsample: int = 1,
    fvp: str | None = None,
    logits_key: NestedKey = "logits",
):
    """Closures for :func:`trust_region_step`: the measured mean state KL ``D1`` (eq. 13)
    of ``actor`` from ``reference`` on every valid state, and the KL whose Hessian ``A``
    CG uses (eq. 14): the same, or with ``hessian_subsample > 1`` the KL on every k-th
    trajectory only (``None`` then means "same as the first"). Both are
    :class:`PolicyStateKL`; ``fvp`` (``"double_backprop"``, the default
    :data:`DEFAULT_FVP`, or ``"gauss_newton"``) picks how their Hessian's products are
    computed; ``logits_key`` is where a plain ``TensorDictModule`` actor writes logits."""
    kl_fn = PolicyStateKL(actor, trajectories, mask, reference, fvp=fvp, logits_key=logits_key)
    if hessian_subsample <= 1 or mask.shape[0] <= hessian_subsample:
        return kl_fn, None
    every = slice(None, None, hessian_subsample)
    sub_reference = distribution_rows(reference, every)  # categorical or Gaussian
    curvature_kl_fn = PolicyStateKL(
        actor, trajectories[every], mask[every], sub_reference, fvp=fvp, logits_key=logits_key
    )
    return kl_fn, curvature_kl_fn
