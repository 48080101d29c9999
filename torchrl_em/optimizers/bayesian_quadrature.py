"""The Bayesian-quadrature policy gradient of CBEM (paper eq. 8-12), without P x P matrices.

Notation: ``mu`` trajectories, ``P`` policy parameters. The paper's ``U`` is ``P x mu``
(column ``i`` is ``grad_theta log Pr_theta(xi_i)``); here ``U`` is stored ``[mu, P]``, one
row per trajectory, i.e. the paper's ``U^T``.

* :func:`trajectory_scores` computes all ``mu`` score vectors in one batched
  ``torch.func`` pass (``vmap`` over trajectories of ``grad`` of the masked sum of
  log-probs), never ``mu`` separate backward passes.
* :func:`bayesian_quadrature` (and its gradient-only form
  :func:`bayesian_quadrature_gradient`) computes ``g = U C Y`` (eq. 8) with the Fisher
  kernel (eq. 9) of the damped sampled Fisher ``G = U U^T / mu + eps I`` (eq. 10-11,
  damped because ``P > mu`` makes it singular) and ``C = (K + sigma I)^-1`` (eq. 12), all
  through the ``mu x mu`` Gram matrix ``M = U^T U`` (paper notation): by the push-through
  identity ``K = U^T G^-1 U = mu M (M + mu eps I)^-1``, diagonalised in float64 with
  ``eigh(M)``. Its GP hyperparameters are fixed (the paper) or fitted per batch by the
  restricted marginal likelihood of the returns (:func:`fit_bq_hyperparameters`,
  ``O(mu)`` per evaluation in ``M``'s eigenbasis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import NestedKey, TensorDictBase
from torch import nn

from torchrl_em.data.episodes import MASK_KEY
from torchrl_em.functional.policy import policy_distribution


class _TrajectoryLogProb(nn.Module):
    """``(observations..., action, mask) -> log Pr(xi) = sum_t log pi(a_t|s_t)`` of one
    trajectory, a module so that ``torch.func.functional_call`` can swap its parameters."""

    def __init__(self, actor: nn.Module, in_keys: list[NestedKey], logits_key: NestedKey):
        super().__init__()
        self.actor = actor
        self.in_keys = in_keys
        self.logits_key = logits_key

    def forward(self, inputs: TensorDictBase, action: torch.Tensor, mask: torch.Tensor):
        dist = policy_distribution(self.actor, inputs, logits_key=self.logits_key)
        log_prob = dist.log_prob(action)  # [T]
        return torch.where(mask, log_prob, torch.zeros_like(log_prob)).sum()


def trajectory_scores(
    actor: nn.Module,
    trajectories: TensorDictBase,
    *,
    action_key: NestedKey = "action",
    mask_key: NestedKey = MASK_KEY,
    logits_key: NestedKey = "logits",
    chunk_size: int | None = None,
) -> torch.Tensor:
    """Per-trajectory scores ``U [mu, P]``: row ``i`` is ``grad_theta log Pr_theta(xi_i)``.

    ``log Pr_theta(xi) = sum_t log pi_theta(a_t|s_t)`` over the valid steps (the dynamics
    cancel), so padded steps contribute nothing. One ``torch.func.vmap`` over the
    trajectory dimension of ``torch.func.grad`` of that sum (eq. 8's columns of ``U``).

    Args:
        actor: a TensorDict actor over a distribution :class:`~torchrl_em.optimizers.CBEM`
            supports (categorical, one-hot categorical, Gaussian), or a module writing
            ``"logits"``. The columns follow ``actor.parameters()`` (those with
            ``requires_grad``), flattened and concatenated in that order.
        trajectories: padded ``[mu, T]`` trajectories with the actor's inputs,
            ``action_key`` and ``mask_key``.

    Keyword Args:
        action_key, mask_key: where the actions and the validity mask are.
        logits_key: where a plain ``TensorDictModule`` actor writes its logits.
        chunk_size (int, optional): trajectories per vmapped chunk, to bound memory
            (``None``: all at once).

    Returns:
        ``U`` of shape ``[mu, P]`` in the parameters' dtype.
    """
    named = [(n, p) for n, p in actor.named_parameters() if p.requires_grad]
    if not named:
        raise ValueError("trajectory_scores: the actor has no trainable parameters")
    in_keys = list(getattr(actor, "in_keys", ["observation"]))
    module = _TrajectoryLogProb(actor, in_keys, logits_key)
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


Kernel = Literal["fisher", "identity", "fisher+initial_state"]
Hyperparameters = Literal["fixed", "fitted"]
KERNELS = ("fisher", "identity", "fisher+initial_state")
HYPERPARAMETERS = ("fixed", "fitted")
#: ``bayesian_quadrature(gram_precision=...)``: the dtype the Gram matrix is accumulated in.
GRAM_PRECISIONS = ("float64", "float32")

#: Search box of the marginal-likelihood fit, in the relative units of
#: :func:`bayesian_quadrature` (``fisher_damping = eps / (trace(M) / (mu P))``,
#: ``noise = sigma / (c mu)``).
DAMPING_RANGE = (1e-3, 1e3)
NOISE_RANGE = (1e-4, 1e2)
#: Extension: relative scale ``b`` of the initial-state kernel and its length scales (in
#: units of the batch's per-dimension standard deviation of the first observation).
STATE_SCALE_RANGE = (1e-3, 1e2)
STATE_LENGTHSCALES = (0.5, 1.0, 2.0, 4.0)


@dataclass
class BQEstimate:
    """The Bayesian-quadrature gradient and the GP hyperparameters that produced it.

    All fields but ``gradient`` are float64 0-d tensors on ``U``'s device.

    Attributes:
        gradient: ``g = U^T C Y`` (eq. 8), ``[P]`` in ``U``'s dtype.
        scale: kernel scale ``c`` of ``Y ~ N(0, c K + sigma I)``, in return units squared
            (1 with the fixed settings).
        noise: observation noise ``sigma`` (same units).
        relative_noise: ``sigma / (c mu)``, the CLI's ``noise``.
        fisher_damping: ``eps / (trace(M) / (mu P))``, the CLI's ``fisher_damping``.
        state_scale: extension only: ``b`` of ``c (K + b mu K0) + sigma I`` (0 otherwise).
        log_evidence: restricted log marginal likelihood of ``Y`` per degree of freedom
            (``mu - 1``) at these hyperparameters.
        weight_spread: ``max / min`` eigenvalue of ``C``: 1 means ``C`` is a multiple of
            ``I`` and ``g`` is the Monte-Carlo direction.
        signal_fraction: beyond the paper, how much of ``|g|^2`` is more than sampling
            noise (:func:`gradient_signal_fraction`; 0 for a zero gradient); ``None`` with
            the ``"identity"`` kernel, which forms no Gram matrix.
    """

    gradient: torch.Tensor
    scale: torch.Tensor
    noise: torch.Tensor
    relative_noise: torch.Tensor
    fisher_damping: torch.Tensor
    state_scale: torch.Tensor
    log_evidence: torch.Tensor
    weight_spread: torch.Tensor
    signal_fraction: torch.Tensor | None = None

    def diagnostics(self) -> dict[str, torch.Tensor]:
        """``bq_*`` entries for an update's diagnostics TensorDict."""
        return {
            "bq_scale": self.scale,
            "bq_noise": self.noise,
            "bq_relative_noise": self.relative_noise,
            "bq_fisher_damping": self.fisher_damping,
            "bq_state_scale": self.state_scale,
            "bq_log_evidence": self.log_evidence,
            "bq_weight_spread": self.weight_spread,
            **(
                {} if self.signal_fraction is None else {"bq_signal_fraction": self.signal_fraction}
            ),
        }


def gradient_signal_fraction(M: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """The share of ``|g|^2`` of ``g = U^T a`` (eq. 8, ``a = C Y``) that sampling noise does
    not explain, from the Gram matrix ``M = U U^T`` alone:
    ``1 - (a . a) tr(M~) / ((mu - 1) a^T M~ a)``, ``M~`` the Gram matrix of the centred
    scores ``u_i - mean_j u_j``.

    If the scores were unrelated to the returns (weights independent of the ``u_i``, and
    summing to 0 as with the mean baseline in ``Y``), ``E |g|^2 = (a . a) tr(Sigma_u)``
    with ``tr(Sigma_u)`` estimated by ``tr(M~) / (mu - 1)``: the fraction is then about 0
    (or below), and about 1 where the samples agree on a direction; 0 where ``g = 0``. A
    score direction shared by every sample cancels (centring). Treats the ``a_i`` as
    fixed; beyond the paper, a diagnostic.
    """
    a = weights.to(torch.float64)
    mu = a.shape[0]
    M = M.to(torch.float64)
    M = M - M.mean(0, keepdim=True) - M.mean(1, keepdim=True) + M.mean()  # centred scores
    total = a @ M @ a
    if mu < 2 or not total > 0:  # no direction: no signal
        return torch.zeros((), dtype=torch.float64, device=M.device)
    return 1 - (a @ a) * torch.trace(M) / ((mu - 1) * total)


def fisher_kernel_eigenvalues(m: torch.Tensor, eps: torch.Tensor | float) -> torch.Tensor:
    """Eigenvalues ``k = mu m / (m + mu eps)`` of ``K = mu M (M + mu eps I)^-1`` (eq. 9-12).

    ``m [..., mu]`` are the eigenvalues of the Gram matrix ``M = U U^T`` (``[mu, P]``
    storage); ``eps`` broadcasts against ``m``. ``K`` shares ``M``'s eigenvectors for
    every ``eps``, so one ``eigh(M)`` serves every damping. Values lie in ``[0, mu)``.
    """
    mu = m.shape[-1]
    return mu * m / (m + mu * eps)


def restricted_log_evidence(
    kernel_eigenvalues: torch.Tensor,
    relative_noise: torch.Tensor,
    z: torch.Tensor,
    w: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Profile restricted log marginal likelihood of the returns, ``O(mu)`` per point.

    Model: ``R = b 1 + f + noise`` with ``f ~ GP(0, c K)``, ``noise ~ N(0, sigma I)`` and a
    flat prior on the constant ``b`` (the mean baseline of eq. 8: the likelihood of the
    centred ``Y`` is the restricted likelihood, so centring costs one degree of freedom
    and is accounted for exactly). With ``Sigma = c A``, ``A = K + r mu I``
    (``r = sigma / (c mu)``) and ``K = V diag(k) V^T``, ``z = V^T R``, ``w = V^T 1``::

        Q(A)  = R^T A^-1 R - (1^T A^-1 R)^2 / (1^T A^-1 1)        # GLS residual
        c*    = Q / (mu - 1)                                       # profiled scale
        l     = -1/2 [(mu-1) (log(2 pi c*) + 1) + log|A| + log(1^T A^-1 1) - log mu]

    every term a sum over the ``mu`` eigen-directions. Returned per degree of freedom,
    ``l / (mu - 1)``.

    Args:
        kernel_eigenvalues: ``k [..., mu]``.
        relative_noise: ``r``, broadcasting against ``k[..., 0]``.
        z, w: ``V^T R`` and ``V^T 1``, ``[mu]``.

    Returns:
        ``(log_evidence [...], c* [...])``.
    """
    mu = z.shape[-1]
    a = kernel_eigenvalues + (relative_noise * mu).unsqueeze(-1)  # [..., mu]
    return _profiled_log_evidence(
        (z * z / a).sum(-1), (w * z / a).sum(-1), (w * w / a).sum(-1), torch.log(a).sum(-1), mu
    )


def _profiled_log_evidence(s_zz, s_wz, s_ww, log_det, mu: int):
    """:func:`restricted_log_evidence` from its four ingredients ``R^T A^-1 R``,
    ``1^T A^-1 R``, ``1^T A^-1 1`` and ``log|A|``: ``(log_evidence / (mu - 1), c*)``."""
    dof = mu - 1
    quadratic = (s_zz - s_wz * s_wz / s_ww).clamp_min(torch.finfo(s_zz.dtype).tiny)
    scale = quadratic / dof
    log_evidence = -0.5 * (
        dof * (torch.log(2 * math.pi * scale) + 1) + log_det + torch.log(s_ww) - math.log(mu)
    )
    return log_evidence / dof, scale


def _log_grid(low: float, high: float, n: int, like: torch.Tensor) -> torch.Tensor:
    return torch.logspace(
        math.log10(low), math.log10(high), n, dtype=torch.float64, device=like.device
    )


def _refine(best: float, low: float, high: float, step: float, n: int, like) -> torch.Tensor:
    """``n`` log-spaced points within one coarse ``step`` (log10) of ``best``, in bounds."""
    lb = max(math.log10(best) - step, math.log10(low))
    ub = min(math.log10(best) + step, math.log10(high))
    return torch.logspace(lb, ub, n, dtype=torch.float64, device=like.device)


def fit_bq_hyperparameters(
    m: torch.Tensor,
    V: torch.Tensor,
    returns: torch.Tensor,
    *,
    unit_damping: torch.Tensor,
    fit_damping: bool = True,
    fisher_damping: float = 1.0,
    refinements: int = 2,
) -> dict[str, torch.Tensor]:
    """Maximise the restricted marginal likelihood of the returns over ``(r, eps)``.

    ``Y ~ N(0, c K_eps + sigma I)`` with the Fisher kernel ``K_eps`` of eq. 9-12. The scale
    ``c`` is profiled out in closed form (:func:`restricted_log_evidence`), leaving the
    relative noise ``r = sigma / (c mu)`` and (``fit_damping``) the relative damping
    ``eps / unit_damping`` to search: a log-spaced grid over :data:`NOISE_RANGE` x
    :data:`DAMPING_RANGE` (25 x 13 points), then ``refinements`` rounds of a 9 x 9 grid
    around the best point, each a third as wide. Deterministic, no gradient steps, every
    evaluation ``O(mu)`` after the one ``eigh(M)`` (``m, V``); the ~490 evaluations cost a few
    ``[325, mu]`` tensor operations.

    Args:
        m, V: ``eigh`` of the Gram matrix ``M = U U^T`` (float64; ``m`` clamped >= 0).
        returns: ``R [mu]`` (float64).

    Keyword Args:
        unit_damping: ``trace(M) / (mu P)``, the unit of ``eps``.
        fit_damping: search ``eps`` too (else it stays at ``fisher_damping`` units).
        fisher_damping: the fixed relative ``eps`` when ``fit_damping`` is false.
        refinements: grid refinement rounds.

    Returns:
        ``relative_noise``, ``fisher_damping`` (relative), ``scale`` (``c``), ``noise``
        (``sigma``) and ``log_evidence``, float64 0-d tensors.
    """
    mu = m.shape[0]
    z = V.T @ returns  # [mu]
    w = V.T @ torch.ones(mu, dtype=V.dtype, device=V.device)  # [mu]
    noises = _log_grid(*NOISE_RANGE, 25, m)
    dampings = (
        _log_grid(*DAMPING_RANGE, 13, m)
        if fit_damping
        else torch.tensor([fisher_damping], dtype=torch.float64, device=m.device)
    )
    noise_step, damping_step = 0.25, 0.5  # log10 spacing of the coarse grid
    best = None
    for round_ in range(refinements + 1):
        k = fisher_kernel_eigenvalues(m, (dampings * unit_damping).unsqueeze(-1))  # [D, mu]
        evidence, scale = restricted_log_evidence(k.unsqueeze(1), noises.unsqueeze(0), z, w)
        flat = int(torch.argmax(evidence))  # [D, N] -> best point
        i, j = divmod(flat, noises.shape[0])
        best = dict(
            relative_noise=noises[j],
            fisher_damping=dampings[i],
            scale=scale[i, j],
            log_evidence=evidence[i, j],
        )
        if round_ == refinements:
            break
        noises = _refine(float(noises[j]), *NOISE_RANGE, noise_step, 9, m)
        noise_step /= 3
        if fit_damping:
            dampings = _refine(float(dampings[i]), *DAMPING_RANGE, damping_step, 9, m)
            damping_step /= 3
    best["noise"] = best["relative_noise"] * best["scale"] * mu
    return best


def _initial_state_kernel(initial_observation: torch.Tensor, lengthscale: float) -> torch.Tensor:
    """RBF kernel ``[mu, mu]`` over the first observations, each dimension standardised by
    its batch standard deviation (dimensions that do not vary are ignored)."""
    x = initial_observation.to(torch.float64)
    std = x.std(0, unbiased=False)
    x = torch.where(std > 1e-12, (x - x.mean(0)) / std.clamp_min(1e-12), torch.zeros_like(x))
    sq = torch.cdist(x, x).square()
    return torch.exp(-0.5 * sq / lengthscale**2)


def _fit_initial_state_kernel(
    K: torch.Tensor, initial_observation: torch.Tensor, returns: torch.Tensor
) -> dict[str, torch.Tensor]:
    """Extension fit: ``Sigma = c (K + b mu K0 + r mu I)`` over ``b``, the length scale
    and ``r`` (``K`` fixed at the Fisher-only fit's damping). One ``eigh`` per
    ``(b, lengthscale)`` pair, then ``r`` vectorised as in :func:`fit_bq_hyperparameters`."""
    mu = K.shape[0]
    ones = torch.ones(mu, dtype=K.dtype, device=K.device)
    noises = _log_grid(*NOISE_RANGE, 25, K)
    best = None
    for lengthscale in STATE_LENGTHSCALES:
        K0 = _initial_state_kernel(initial_observation, lengthscale)
        for b in _log_grid(*STATE_SCALE_RANGE, 11, K):
            k, V = torch.linalg.eigh(K + b * mu * K0)
            evidence, scale = restricted_log_evidence(
                k.clamp_min(0), noises, V.T @ returns, V.T @ ones
            )
            j = int(torch.argmax(evidence))
            if best is None or evidence[j] > best["log_evidence"]:
                best = dict(
                    log_evidence=evidence[j],
                    scale=scale[j],
                    relative_noise=noises[j],
                    state_scale=b,
                    lengthscale=lengthscale,
                    K0=K0,
                )
    return best


#: Rows per block of :func:`gram_matrix`: the fastest of 128 / 256 / 325 / 512 for
#: ``n = 1300`` segment scores of the 150x150 LunarLander policy on the 2-core CPU.
GRAM_BLOCK = 256


def gram_matrix(U: torch.Tensor, dtype: torch.dtype = torch.float64, block: int = GRAM_BLOCK):
    """The Gram matrix ``M = U U^T`` ``[n, n]`` of eq. 9-12, accumulated in ``dtype``,
    returned in float64.

    Only the blocks on and above the diagonal are multiplied (``block`` rows at a time)
    and the rest mirrored: ``(b + 1) / 2b`` of the ``n^2 P`` multiply-adds for ``b``
    blocks, and cache-sized products. Measured 1.9x faster than ``U @ U.T`` at
    ``n = 1300``, ``P = 24,604`` on one thread (benchmarks/bench_cbem_update.py
    ``--gram-only``). With ``n <= block`` it is exactly ``U @ U.T``, bit for bit.
    torch has no symmetric rank-k product (BLAS ``syrk``) to call instead.
    """
    U = U.to(dtype)
    n = U.shape[0]
    if n <= block:
        return (U @ U.T).to(torch.float64)
    M = torch.empty(n, n, dtype=torch.float64, device=U.device)
    for i in range(0, n, block):
        rows = U[i : i + block]
        for j in range(i, n, block):
            product = (rows @ U[j : j + block].T).to(torch.float64)
            M[i : i + block, j : j + block] = product
            if j != i:
                M[j : j + block, i : i + block] = product.T
    return M


def _fixed_fisher_solve(M, y, R, eps, r_mu):
    """``C Y / c`` and the restricted log evidence at fixed hyperparameters, by Cholesky.

    ``A = K + r_mu I`` with ``K = mu M D^-1``, ``D = M + mu eps I`` (eq. 9-12), so
    ``A^-1 = D B^-1`` with ``B = (mu + r_mu) M + r_mu mu eps I``, symmetric positive
    definite (its smallest eigenvalue is at least ``r_mu mu eps``; ``D`` and ``B`` commute).
    One Cholesky of ``B`` replaces ``eigh(M)`` (12x cheaper at ``n = 1300``); the
    eigenvalues alone (``eigvalsh``, 2.3x cheaper than ``eigh``) give ``log|A|`` and the
    weight spread. Returns ``None`` where ``B`` is not numerically positive definite
    (the caller then uses ``eigh``).
    """
    mu = M.shape[0]
    B = M * (mu + r_mu)
    B.diagonal().add_(r_mu * mu * eps)
    L, info = torch.linalg.cholesky_ex(B)
    if info.item() != 0:
        return None
    ones = torch.ones_like(R)
    X = torch.cholesky_solve(torch.stack([y, R, ones], dim=1), L)  # B^-1 [y, R, 1]
    AX = M @ X + mu * eps * X  # A^-1 [y, R, 1] = D B^-1 [y, R, 1]
    m = torch.linalg.eigvalsh(M).clamp_min(0)
    a = fisher_kernel_eigenvalues(m, eps) + r_mu  # eigenvalues of A
    log_evidence, _ = _profiled_log_evidence(
        R @ AX[:, 1], ones @ AX[:, 1], ones @ AX[:, 2], torch.log(a).sum(), mu
    )
    return AX[:, 0], log_evidence, a.max() / a.min()


def bayesian_quadrature(
    U: torch.Tensor,
    returns: torch.Tensor,
    *,
    fisher_damping: float = 1.0,
    noise: float = 1.0,
    kernel: Kernel = "fisher",
    hyperparameters: Hyperparameters = "fixed",
    initial_observation: torch.Tensor | None = None,
    gram_precision: str = "float64",
) -> BQEstimate:
    """The Bayesian-quadrature policy gradient ``g = U C Y`` of eq. 8 (paper notation), with
    its GP hyperparameters fixed or fitted to the batch.

    With ``Y_i = R(xi_i) - mean_j R(xi_j)`` (``U`` here is ``[mu, P]``, the paper's
    transpose)::

        G = U^T U / mu + eps I                    # eq. 10-11, damped (P > mu)
        K = U G^-1 U^T = mu M (M + mu eps I)^-1    # eq. 9, 12; M = U U^T is mu x mu
        C = (c K + sigma I)^-1                     # eq. 12, with a kernel scale c
        g = c U^T C Y                              # eq. 8

    computed from the Gram matrix ``M`` (:func:`gram_matrix`, ``O(mu^2 P)``, its upper
    block triangle only); no ``P x P`` matrix is formed. With fixed hyperparameters,
    ``C Y = (M + mu eps I) B^-1 Y`` with ``B = (mu + sigma) M + sigma mu eps I`` (``c = 1``)
    by one float64 Cholesky, and the eigenvalues of ``M`` alone for the diagnostics;
    fitted ones need ``M = V diag(m) V^T`` (float64 ``eigh``, ``O(mu^3)``), ``K = V diag(mu
    m / (m + mu eps)) V^T``, ``C Y = V diag(1 / (c k + sigma)) V^T Y``. ``M`` dominates
    when ``P`` is large (CBEM over segments: ``mu`` is the number of segments);
    ``gram_precision="float32"`` accumulates it in float32, 2-3x faster on CPU, and keeps
    everything after it in float64.

    **What the hyperparameters mean.** The GP prior is ``R(xi) = b + f(xi)``, ``f ~ GP(0,
    c k)`` with the Fisher kernel ``k(xi, xi') = u(xi)^T G^-1 u(xi')``: a Bayesian linear
    regression of the returns on the scores, ``f = u^T w``, ``w ~ N(0, c G^-1)``, whose
    gradient ``G w`` has posterior mean ``g``. ``c`` is the prior variance of that
    regression, ``sigma`` the variance of what it does not explain (the observation
    noise), ``eps`` the Fisher damping (how much the kernel trusts the score directions
    of little sample variance). Only the ratio ``sigma / c`` and ``eps`` change ``g``'s
    direction; CBEM's trust region fixes its length. Both are reported relative:

    * ``fisher_damping = eps / (trace(M) / (mu P))``: ``trace(M) / (mu P)`` is the mean
      diagonal entry of the sampled Fisher ``U^T U / mu``. As it goes to 0 (full column
      rank ``U``), ``K -> mu I`` and ``g`` becomes the Monte-Carlo gradient with a mean
      baseline; large values make ``K ~ M / eps``, a linear kernel on the scores.
    * ``noise = sigma / (c mu)``: relative to the largest possible eigenvalue ``mu`` of
      ``K``. Large values make ``C ~ I / sigma`` (the Monte-Carlo direction).

    **Why the fixed defaults (1, 1) give ``C ~ multiple of I``.** With ``mu < P`` the
    score vectors are nearly orthogonal and of similar length, so ``M``'s eigenvalues
    ``m_j`` are all of the order of ``trace(M) / mu = P x unit``; with ``eps = unit``,
    ``k_j = mu m_j / (m_j + mu eps)`` lies close to ``mu`` in every direction (``K`` is
    close to ``mu`` times a projection) and ``C``'s eigenvalues ``1 / (k_j + mu)`` lie
    within a factor 2 of each other (docs/algorithms.md: 0.753 vs 0.753
    mean cosine to the reference gradient on CartPole).

    **How ``hyperparameters="fitted"`` chooses them.** Per call, by maximising the
    restricted marginal likelihood of the returns (type-II maximum likelihood, what Deep
    Bayesian Quadrature Policy Optimization does for its kernel):
    :func:`fit_bq_hyperparameters` profiles ``c`` out in closed form and grid-searches
    ``sigma / (c mu)`` and ``eps`` in the eigenbasis of ``M`` (``O(mu)`` per evaluation,
    one ``eigh`` for every ``eps``). ``fisher_damping`` and ``noise`` are then ignored
    (``kernel="fisher"``); the fit's values are returned in the :class:`BQEstimate`.

    **Extension, ``kernel="fisher+initial_state"``** (needs ``initial_observation
    [mu, obs]`` and ``hyperparameters="fitted"``): the prior becomes ``f + h(s_0)`` with
    ``h ~ GP(0, c b mu k0)``, ``k0`` an RBF kernel over the first observation. Because
    ``E[grad log Pr(xi) | s_0] = 0``, ``h`` has quadrature weight 0 against the score
    (as DBQPG's state kernel, at the trajectory level): it only explains return
    variance due to the start state, i.e. acts as a fitted control variate.
    ``g = c U^T (c K + c b mu K0 + sigma I)^-1 Y``; ``b``, its length scale and ``sigma``
    are fitted with ``eps`` from the Fisher-only fit (one ``eigh`` per ``(b, length)``).

    ``kernel="identity"`` is the ``C = I`` ablation: ``g = U^T Y`` (REINFORCE with a mean
    baseline; with the trust region, the natural policy gradient of eq. 27).

    A batch with (numerically) equal returns or all-zero scores gives ``g = 0`` and the
    fixed settings' hyperparameters, never a NaN.

    Args:
        U: per-trajectory scores ``[mu, P]`` (:func:`trajectory_scores`).
        returns: ``R(xi_i)``, ``[mu]``.

    Keyword Args:
        fisher_damping (float): relative ``eps`` (fixed settings), ~1e-3 to 1e2.
        noise (float): relative ``sigma / mu`` (fixed settings), ~1e-2 to 1e2.
        kernel (str): ``"fisher"``, ``"identity"`` or ``"fisher+initial_state"``.
        hyperparameters (str): ``"fixed"`` (``c = 1``, the two values above) or
            ``"fitted"`` (marginal likelihood per call).
        initial_observation (Tensor, optional): ``[mu, obs]`` first observations, for the
            extension kernel.
        gram_precision (str): dtype of the Gram matrix ``M = U U^T``: ``"float64"``
            (default) or ``"float32"`` (faster; ``M`` is then cast to float64 for ``eigh``).

    Returns:
        a :class:`BQEstimate`.

    Example:
        >>> import torch
        >>> g = torch.Generator().manual_seed(0)
        >>> U = torch.randn(8, 50, generator=g, dtype=torch.float64)  # mu = 8, P = 50
        >>> est = bayesian_quadrature(U, torch.arange(8.0), hyperparameters="fitted")
        >>> est.gradient.shape, bool(est.weight_spread >= 1), bool(est.scale > 0)
        (torch.Size([50]), True, True)
        >>> fixed = bayesian_quadrature(U, torch.arange(8.0))  # the paper's settings
        >>> float(fixed.scale), float(fixed.relative_noise), float(fixed.fisher_damping)
        (1.0, 1.0, 1.0)
    """
    _check_quadrature_arguments(
        U,
        returns,
        fisher_damping=fisher_damping,
        noise=noise,
        kernel=kernel,
        hyperparameters=hyperparameters,
        initial_observation=initial_observation,
        gram_precision=gram_precision,
    )
    mu, P = U.shape
    R = returns.reshape(-1).to(torch.float64)
    y = R - R.mean()  # Y [mu]
    fixed = _fixed_hyperparameters(fisher_damping, noise, mu, U.device)
    if kernel == "identity":
        return BQEstimate(gradient=U.T @ y.to(U.dtype), **fixed)
    M = gram_matrix(U, getattr(torch, gram_precision))  # [mu, mu], paper's U^T U
    unit = torch.trace(M) / (mu * P)
    spread = (R.max() - R.min()).abs()
    if not (unit > 0 and spread > 1e-12 * R.abs().max().clamp_min(1.0)):
        # All-zero scores or equal returns: no direction at all.
        zero = torch.zeros(P, dtype=U.dtype, device=U.device)
        return BQEstimate(gradient=zero, **fixed, signal_fraction=torch.zeros_like(unit))
    solved = None
    if hyperparameters == "fixed" and kernel == "fisher":
        solved = _fixed_fisher_solve(M, y, R, fisher_damping * unit, noise * mu)
    if solved is not None:
        cy, log_evidence, weight_spread = solved
        params = dict(fixed, log_evidence=log_evidence, weight_spread=weight_spread)
    else:
        cy, params = _eigen_solve(
            M,
            y,
            R,
            unit,
            fixed,
            kernel=kernel,
            hyperparameters=hyperparameters,
            fisher_damping=fisher_damping,
            noise=noise,
            initial_observation=initial_observation,
        )
    params["signal_fraction"] = gradient_signal_fraction(M, cy)
    return BQEstimate(gradient=U.T @ cy.to(U.dtype), **params)  # eq. 8


def _check_quadrature_arguments(
    U: torch.Tensor,
    returns: torch.Tensor,
    *,
    fisher_damping: float,
    noise: float,
    kernel: str,
    hyperparameters: str,
    initial_observation: torch.Tensor | None,
    gram_precision: str,
) -> None:
    """``ValueError`` for arguments :func:`bayesian_quadrature` cannot use."""
    if U.dim() != 2:
        raise ValueError(f"U must be [mu, P], got shape {tuple(U.shape)}")
    mu = U.shape[0]
    n_returns = returns.reshape(-1).shape[0]
    if n_returns != mu:
        raise ValueError(f"{n_returns} returns for {mu} trajectories")
    if kernel not in KERNELS:
        raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
    if hyperparameters not in HYPERPARAMETERS:
        raise ValueError(
            f"hyperparameters must be one of {HYPERPARAMETERS}, got {hyperparameters!r}"
        )
    if gram_precision not in GRAM_PRECISIONS:
        raise ValueError(f"gram_precision must be one of {GRAM_PRECISIONS}, got {gram_precision!r}")
    if not fisher_damping > 0:
        raise ValueError(f"fisher_damping must be positive, got {fisher_damping}")
    if not noise > 0:
        raise ValueError(f"noise must be positive, got {noise}")
    if kernel == "fisher+initial_state":
        if hyperparameters != "fitted":
            raise ValueError("kernel='fisher+initial_state' needs hyperparameters='fitted'")
        if initial_observation is None or initial_observation.shape[0] != mu:
            raise ValueError(
                "kernel='fisher+initial_state' needs initial_observation of shape [mu, obs]"
            )


def _scalar(x, device: torch.device) -> torch.Tensor:
    return torch.as_tensor(x, dtype=torch.float64, device=device)


def _fixed_hyperparameters(
    fisher_damping: float, noise: float, mu: int, device: torch.device
) -> dict[str, torch.Tensor]:
    """The :class:`BQEstimate` fields of the fixed settings (``c = 1``, the paper), before
    the log evidence and weight spread of a batch are known."""
    return dict(
        scale=_scalar(1.0, device),
        noise=_scalar(noise * mu, device),
        relative_noise=_scalar(noise, device),
        fisher_damping=_scalar(fisher_damping, device),
        state_scale=_scalar(0.0, device),
        log_evidence=_scalar(0.0, device),
        weight_spread=_scalar(1.0, device),
    )


def _eigen_solve(
    M: torch.Tensor,
    y: torch.Tensor,
    R: torch.Tensor,
    unit: torch.Tensor,
    fixed: dict[str, torch.Tensor],
    *,
    kernel: str,
    hyperparameters: str,
    fisher_damping: float,
    noise: float,
    initial_observation: torch.Tensor | None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``(C Y / c [mu], hyperparameters)`` in the eigenbasis ``M = V diag(m) V^T``
    (eq. 9-12): the fixed settings where their Cholesky failed, fitted ones
    (:func:`fit_bq_hyperparameters`), and the ``"fisher+initial_state"`` extension."""
    mu = M.shape[0]
    m, V = torch.linalg.eigh(M)  # M = V diag(m) V^T
    m = m.clamp_min(0)  # M is PSD; eigh can return tiny negatives
    if hyperparameters == "fixed":
        params = dict(fixed)
        k = fisher_kernel_eigenvalues(m, fisher_damping * unit)
        params["log_evidence"] = restricted_log_evidence(
            k, _scalar(noise, M.device), V.T @ R, V.T @ torch.ones_like(R)
        )[0]
    else:
        fit = fit_bq_hyperparameters(m, V, R, unit_damping=unit)
        params = dict(fixed, **fit)
        k = fisher_kernel_eigenvalues(m, fit["fisher_damping"] * unit)
    if kernel == "fisher+initial_state":
        cy, a, fitted = _initial_state_solve(V, k, y, R, initial_observation)
        params.update(fitted)
    else:
        a = k + params["relative_noise"] * mu  # eigenvalues of C^-1 / c
        cy = V @ ((V.T @ y) / a)  # C Y / c [mu]
    params["weight_spread"] = a.max() / a.min()
    return cy, params


def _initial_state_solve(
    V: torch.Tensor,
    k: torch.Tensor,
    y: torch.Tensor,
    R: torch.Tensor,
    initial_observation: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """Extension ``kernel="fisher+initial_state"``: ``C = (c K + c b mu K0 + sigma I)^-1``
    with the Fisher kernel ``K = V diag(k) V^T`` (its damping from the Fisher-only fit)
    and ``b``, the RBF length scale and ``sigma`` fitted (:func:`_fit_initial_state_kernel`).
    Returns ``C Y / c [mu]``, the eigenvalues of ``C^-1 / c`` and the fitted fields."""
    mu = V.shape[0]
    K = (V * k) @ V.T  # [mu, mu]
    ext = _fit_initial_state_kernel(K, initial_observation.to(V.device), R)
    r_mu = ext["relative_noise"] * mu
    A = K + ext["state_scale"] * mu * ext["K0"]
    a, W = torch.linalg.eigh(A)
    a = a.clamp_min(0) + r_mu
    cy = W @ ((W.T @ y) / a)  # C Y / c [mu]
    fitted = dict(
        scale=ext["scale"],
        relative_noise=ext["relative_noise"],
        noise=ext["relative_noise"] * ext["scale"] * mu,
        state_scale=_scalar(ext["state_scale"], V.device),
        log_evidence=ext["log_evidence"],
    )
    return cy, a, fitted


def bayesian_quadrature_gradient(
    U: torch.Tensor,
    returns: torch.Tensor,
    *,
    fisher_damping: float = 1.0,
    noise: float = 1.0,
    kernel: Kernel = "fisher",
    hyperparameters: Hyperparameters = "fixed",
    initial_observation: torch.Tensor | None = None,
    gram_precision: str = "float64",
) -> torch.Tensor:
    """``g [P]`` of :func:`bayesian_quadrature` (eq. 8-12), without the hyperparameters."""
    return bayesian_quadrature(
        U,
        returns,
        fisher_damping=fisher_damping,
        noise=noise,
        kernel=kernel,
        hyperparameters=hyperparameters,
        initial_observation=initial_observation,
        gram_precision=gram_precision,
    ).gradient
