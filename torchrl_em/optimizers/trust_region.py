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
from tensordict import TensorDict

from torchrl_em.functional.policy import mean_state_kl, policy_distribution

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
    return x, rr.clamp_min(0).sqrt()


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
    fvp = fisher_vector_product(curvature_kl_fn or kl_fn, params, damping=cg_damping)
    step_dir, residual = conjugate_gradient(
        fvp, gradient, iterations=cg_iterations, residual_tol=cg_residual_tol
    )  # Delta [P]
    cg_residual = residual / grad_norm
    if not (torch.isfinite(step_dir).all() and step_dir.norm() > 0):
        return skipped_diagnostics(grad_norm, cg_residual)
    shs = step_dir.dot(fvp(step_dir))  # Delta^T A Delta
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


def policy_kl_functions(actor, trajectories, mask, reference, *, hessian_subsample: int = 1):
    """Closures for :func:`trust_region_step`: the measured mean state KL ``D1`` (eq. 13)
    of ``actor`` from ``reference`` on every valid state, and the KL whose Hessian ``A``
    CG uses (eq. 14): the same, or with ``hessian_subsample > 1`` the KL on every k-th
    trajectory only (``None`` then means "same as the first")."""

    def kl_fn() -> torch.Tensor:
        return mean_state_kl(reference, policy_distribution(actor, trajectories), mask)

    if hessian_subsample <= 1 or mask.shape[0] <= hessian_subsample:
        return kl_fn, None
    every = slice(None, None, hessian_subsample)
    sub, sub_mask = trajectories[every], mask[every]
    sub_reference = type(reference)(logits=reference.logits[every])

    def curvature_kl_fn() -> torch.Tensor:
        return mean_state_kl(sub_reference, policy_distribution(actor, sub), sub_mask)

    return kl_fn, curvature_kl_fn
