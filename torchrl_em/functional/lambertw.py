"""Principal branch of the Lambert W function for torch tensors.

PyTorch has no ``lambertw`` (pytorch/pytorch#108948). The LEM target of the paper
"Constrained EM methods for effective RL" (eq. 20-26) needs ``W(e R / lambda) - 1``, so
this module provides a real-valued, vectorised, differentiable ``W0``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import torch

__all__ = ["lambertw"]

# 1/e as an unevaluated float64 sum _INV_E + _INV_E_LO (about 34 significant digits).
_INV_E = 0.36787944117144233
_INV_E_LO = -1.2428753672788363e-17
# Inputs in [-1/e - _BRANCH_TOL_EPS * eps(dtype), -1/e) are treated as the branch point.
# 2 eps is 8 ulps of 1/e; it covers the rounding of -1/e to the input dtype (float32(-1/e)
# is 9.1e-9 below -1/e, float64(-1/e) is 1.2e-17 below it).
_BRANCH_TOL_EPS = 2.0
# Below this p = sqrt(2 (e x + 1)) the branch-point series alone is used (no iteration,
# which is ill-conditioned there); it also seeds the iteration for x < _SERIES_SEED_X.
_SERIES_P_MAX = 0.1
_SERIES_SEED_X = -0.25
# Above this the log-based asymptotic expansion seeds the iteration, below Winitzki's.
_ASYMPTOTIC_SEED_X = 3.0
_N_ITER = 2  # Fritsch iterations (fourth order); one is nearly enough from these seeds.


def _branch_series_coefficients(n: int) -> list[float]:
    """Coefficients mu_k of W = sum_k mu_k p^k, p = sqrt(2 (e x + 1)) (Corless et al. 1996)."""
    mu = [Fraction(-1), Fraction(1)]
    alpha = [Fraction(2), Fraction(-1)]
    for k in range(2, n):
        alpha.append(sum((mu[j] * mu[k + 1 - j] for j in range(2, k)), Fraction(0)))
        mu.append(
            Fraction(k - 1, k + 1) * (mu[k - 2] / 2 + alpha[k - 2] / 4)
            - alpha[k] / 2
            - mu[k - 1] / (k + 1)
        )
    return [float(m) for m in mu]


# 16 terms: the truncation error at p = _SERIES_P_MAX is ~1e-19.
_SERIES = _branch_series_coefficients(16)


def _compute_dtype(x: torch.Tensor) -> torch.dtype:
    # float64 everywhere except on backends without it (MPS), where float32 is used.
    return torch.float32 if x.device.type == "mps" else torch.float64


def _lambertw_forward(x: torch.Tensor) -> torch.Tensor:
    """W0(x) computed in ``x.dtype``; inputs below -1/e are treated as -1/e (no check)."""
    dtype = x.dtype
    inv_e_hi = float(torch.tensor(_INV_E, dtype=dtype))
    inv_e_lo = (_INV_E - inv_e_hi) + _INV_E_LO

    # Branch-point series. delta = x + 1/e is exact near -1/e (Sterbenz), so p keeps full
    # relative precision even a few ulps above the branch point.
    delta = ((x + inv_e_hi) + inv_e_lo).clamp_min(0.0)
    p = torch.sqrt((2.0 * math.e) * delta)
    series = torch.full_like(p, _SERIES[-1])
    for c in reversed(_SERIES[:-1]):
        series = torch.addcmul(torch.full_like(p, c), series, p)

    # Winitzki's approximation (mid range) and the asymptotic expansion (large x).
    l1p = torch.log1p(x.clamp(-0.5, _ASYMPTOTIC_SEED_X))
    winitzki = l1p * (1.0 - torch.log1p(l1p) / (2.0 + l1p))
    xl = x.clamp_min(_ASYMPTOTIC_SEED_X)
    l1 = torch.log(xl)
    l2 = torch.log(l1)
    asym = l1 - l2 + l2 / l1 + l2 * (l2 - 2.0) / (2.0 * l1 * l1)

    w = torch.where(
        x < _SERIES_SEED_X, series, torch.where(x < _ASYMPTOTIC_SEED_X, winitzki, asym)
    )
    # Fritsch-Shafer-Crowley iteration on w + log(w) = log(x); it never overflows.
    # x = 0 (w = 0) is substituted and fixed below.
    zero = x == 0
    xs = torch.where(zero, 1.0, x)
    w = torch.where(zero, 0.5671432904097838, w)
    for _ in range(_N_ITER):
        z = torch.log(xs / w) - w
        w1 = 1.0 + w
        q = 2.0 * w1 * (w1 + (2.0 / 3.0) * z)
        w = w * (1.0 + z / w1 * (q - z) / (q - 2.0 * z))

    w = torch.where(p < _SERIES_P_MAX, series, w)
    w = torch.where(zero, 0.0, w)
    w = torch.where(x == math.inf, math.inf, w)
    return torch.where(torch.isnan(x), x, w)


class _LambertW(torch.autograd.Function):
    generate_vmap_rule = True

    @staticmethod
    def forward(x: torch.Tensor) -> torch.Tensor:
        return _lambertw_forward(x.to(_compute_dtype(x))).to(x.dtype)

    @staticmethod
    def setup_context(ctx, inputs, output):
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad_output: torch.Tensor) -> torch.Tensor:
        (w,) = ctx.saved_tensors
        # dW/dx = W / (x (1 + W)) = 1 / (e^W (1 + W)); the second form is finite at x = 0.
        # Written with differentiable ops on the saved output, so double backward works.
        return grad_output / (torch.exp(w) * (1.0 + w))



def lambertw(x: torch.Tensor) -> torch.Tensor:
    """Principal branch ``W0`` of the Lambert W function, ``W(x) * exp(W(x)) = x``.

    Elementwise, real-valued, any shape; differentiable (also twice). torch has no
    ``lambertw`` (pytorch/pytorch#108948); the LEM target of "Constrained EM methods for
    effective RL" (eq. 20-26) uses ``W(e R / lambda) - 1``.

    Domain: ``x >= -1/e``. Inputs less than 2 eps(dtype) (8 ulps) below -1/e, such as
    ``float32(-1/e)``, are treated as the branch point and give -1; lower values raise
    ``ValueError``. ``nan`` gives ``nan``, ``+inf`` gives ``+inf``.

    Dtypes: the result has the input's dtype; floating inputs are computed in float64
    (float32 on MPS), integer and bool inputs are converted to the default float dtype,
    complex inputs raise ``TypeError``.

    Accuracy: relative error ~1e-15 in float64 (series in ``p = sqrt(2 (e x + 1))`` near
    the branch point, else a seed plus two fourth-order Fritsch iterations); float32
    results are correctly rounded float64 values.

    Gradient: ``dW/dx = 1 / (exp(W) (1 + W))`` (equal to ``W / (x (1 + W))`` and 1 at
    ``x = 0``); it is infinite at the branch point ``x = -1/e``.

    >>> import math, torch
    >>> lambertw(torch.tensor([-1 / math.e, 0.0, 1.0, math.e, 1e30], dtype=torch.float64))
    tensor([-1.0000,  0.0000,  0.5671,  1.0000, 64.2528], dtype=torch.float64)
    """
    if x.is_complex():
        raise TypeError(f"lambertw: complex input ({x.dtype}) is not supported")
    if not x.is_floating_point():
        x = x.to(torch.get_default_dtype())
    tol = _BRANCH_TOL_EPS * torch.finfo(x.dtype).eps
    bad = x < -(_INV_E + tol)
    if bool(bad.any()):
        raise ValueError(
            f"lambertw: argument {x[bad].min().item():.10g} is below the branch point "
            f"-1/e = {-_INV_E:.10g}; the principal branch is real only for x >= -1/e"
        )
    return _LambertW.apply(x)
