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
# Below this p = sqrt(2 (e x + 1)) (x < -0.3660) the branch-point series alone is used: the
# iteration is ill-conditioned there (error ~ eps / p). The series also seeds the iteration
# for x < _SERIES_SEED_X, a [3/3] Pade approximant at 0 up to _ASYMPTOTIC_SEED_X and the
# asymptotic expansion above; each seed has relative error < 4% in its range.
_SERIES_P_MAX = 0.1
_SERIES_SEED_X = -0.3
_ASYMPTOTIC_SEED_X = 4.0
# The iteration runs on max(x, _ITER_X_MIN) (p = 0.09) from a seed >= _ITER_W_MIN.
_ITER_X_MIN = -_INV_E + 0.09**2 / (2.0 * math.e)
_ITER_W_MIN = -0.92
_N_ITER = 2  # Fritsch iterations (fourth order): 4e-2 -> 2e-7 -> < 1e-16.
_PADE_NUM = (1020.0, 2736.0, 1353.0)  # W ~ x (1020 + 2736 x + 1353 x^2) / (1020 + ...)
_PADE_DEN = (1020.0, 3756.0, 3579.0, 665.0)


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


# 14 terms: the truncation error at p = _SERIES_P_MAX is ~1e-17.
_SERIES = _branch_series_coefficients(14)


# 1/e = hi + lo with hi representable in the compute dtype.
_INV_E_SPLIT = {
    dt: (hi, (_INV_E - hi) + _INV_E_LO)
    for dt in (torch.float32, torch.float64)
    for hi in [float(torch.tensor(_INV_E, dtype=dt))]
}


def _horner(coefficients, t: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """sum_k coefficients[k] t^k, written into ``out``."""
    torch.mul(t, coefficients[-1], out=out)
    for c in reversed(coefficients[1:-1]):
        out.add_(c).mul_(t)
    return out.add_(coefficients[0])


def _compute_dtype(x: torch.Tensor) -> torch.dtype:
    # float64 everywhere except on backends without it (MPS), where float32 is used.
    return torch.float32 if x.device.type == "mps" else torch.float64


def _lambertw_forward(x: torch.Tensor) -> torch.Tensor:
    """W0(x) computed in ``x.dtype``; inputs below -1/e are treated as -1/e (no check)."""
    # Branch free: every candidate is computed everywhere on clamped, finite inputs, and
    # lerp with 0/1 float weights selects exactly (torch.where and bool masks are slow on
    # CPU). In-place ops into a few reused buffers: on CPU, fresh temporaries dominate.
    dtype = x.dtype
    inv_e_hi, inv_e_lo = _INV_E_SPLIT[dtype]
    # Finite copy of x: +inf and nan are restored by the exact "+ (x - xf)" at the end.
    xf = x.clamp_max(torch.finfo(dtype).max)
    t1, t2, t3, t4 = (torch.empty_like(xf) for _ in range(4))

    # Branch-point series. x + 1/e is exact near -1/e (Sterbenz), so p keeps full relative
    # precision even a few ulps above the branch point.
    p = xf.add(inv_e_hi).add_(inv_e_lo).clamp_min_(0.0).mul_(2.0 * math.e).sqrt_()
    series = _horner(_SERIES, torch.clamp(p, max=1.0, out=t1), torch.empty_like(xf))

    # Seeds away from the branch point: Pade approximant (t2) and asymptotic expansion (w).
    xm = torch.clamp(xf, _SERIES_SEED_X, _ASYMPTOTIC_SEED_X, out=t1)
    pade = _horner(_PADE_NUM, xm, t2).mul_(xm).div_(_horner(_PADE_DEN, xm, t3))
    l1 = torch.clamp(xf, min=_ASYMPTOTIC_SEED_X, out=t1).log_()
    l2 = torch.log(l1, out=t3)
    # l1 - l2 + l2 / l1 + l2 (l2 - 2) / (2 l1^2)
    w = l2.sub(2.0).mul_(0.5).div_(l1).add_(1.0).mul_(l2).div_(l1).add_(l1).sub_(l2)
    w.lerp_(pade, torch.lt(xf, _ASYMPTOTIC_SEED_X, out=t1))
    w.lerp_(series, torch.lt(xf, _SERIES_SEED_X, out=t1))

    # Fritsch-Shafer-Crowley iteration on w + log(w) = log(x); it never overflows. It is
    # kept away from the branch point (where the series is used), and the seed is 0 only
    # at x = 0, where the 0 / 0 ratio is replaced by its limit 1.
    xi = torch.clamp(xf, min=_ITER_X_MIN, out=t2)
    w.clamp_min_(_ITER_W_MIN)
    z, w1, q, num = t1, t3, t4, p.new_empty(p.shape)
    for _ in range(_N_ITER):
        torch.div(xi, w, out=z).nan_to_num_(nan=1.0).log_().sub_(w)
        torch.add(w, 1.0, out=w1)
        torch.mul(z, 2.0 / 3.0, out=q).add_(w1).mul_(w1).mul_(2.0)
        torch.sub(q, z, out=num)
        den = q.sub_(z).sub_(z)
        w.addcmul_(w, z.div_(w1).mul_(num).div_(den))  # w (1 + z / (1 + w) num / den)

    w.lerp_(series, torch.lt(p, _SERIES_P_MAX, out=t1))
    return w.add_(torch.sub(x, xf, out=t1))


class _LambertW(torch.autograd.Function):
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


def lambertw(x: torch.Tensor | float) -> torch.Tensor:
    """Principal branch ``W0`` of the Lambert W function, ``W(x) * exp(W(x)) = x``.

    Elementwise, real-valued, any shape; differentiable (also twice). torch has no
    ``lambertw`` (pytorch/pytorch#108948); the LEM target of "Constrained EM methods for
    effective RL" (eq. 20-26) uses ``W(e R / lambda) - 1``.

    Domain: ``x >= -1/e``. Inputs less than 2 eps(dtype) (8 ulps) below -1/e, such as
    ``float32(-1/e)``, are treated as the branch point and give -1; lower values raise
    ``ValueError``. ``nan`` gives ``nan``, ``+inf`` gives ``+inf``.

    Dtypes: the result has the input's dtype; floating inputs are computed in float64
    (float32 on MPS), integer and bool inputs are converted to the default float dtype,
    complex inputs raise ``TypeError``. A Python ``int`` or ``float`` gives a 0-dim tensor
    of the default float dtype; a tensor on the ``meta`` device gives an empty ``meta``
    tensor of the same shape (shape inference; no values to check).

    Accuracy: relative error ~1e-15 in float64 (series in ``p = sqrt(2 (e x + 1))`` near
    the branch point, else a seed plus two fourth-order Fritsch iterations); float32
    results are the float64 values rounded (error < 1e-7). The domain check reads a
    value back (device sync, a graph break under ``torch.compile``, no ``vmap``).

    Gradient: ``dW/dx = 1 / (exp(W) (1 + W))`` (equal to ``W / (x (1 + W))`` and 1 at
    ``x = 0``); it is infinite at the branch point ``x = -1/e``.

    >>> import math, torch
    >>> lambertw(torch.tensor([-1 / math.e, 0.0, 1.0, math.e, 1e30], dtype=torch.float64))
    tensor([-1.0000,  0.0000,  0.5671,  1.0000, 64.9046], dtype=torch.float64)
    """
    if not isinstance(x, torch.Tensor):
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise TypeError(f"lambertw: expected a tensor or a real number, got {type(x).__name__}")
        x = torch.tensor(float(x), dtype=torch.get_default_dtype())
    if x.is_complex():
        raise TypeError(f"lambertw: complex input ({x.dtype}) is not supported")
    if not x.is_floating_point():
        x = x.to(torch.get_default_dtype())
    if x.device.type == "meta":  # no values: shape and dtype only (no domain check)
        return torch.empty_like(x)
    tol = _BRANCH_TOL_EPS * torch.finfo(x.dtype).eps
    bad = x < -(_INV_E + tol)
    if bool(bad.any()):
        raise ValueError(
            f"lambertw: argument {x[bad].min().item():.10g} is below the branch point "
            f"-1/e = {-_INV_E:.10g}; the principal branch is real only for x >= -1/e"
        )
    return _LambertW.apply(x)
