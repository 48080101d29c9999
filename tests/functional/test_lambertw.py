"""Tests for torchrl_em.functional.lambertw against scipy (and mpmath near -1/e)."""

import math

import numpy as np
import pytest
import torch

from torchrl_em.functional.lambertw import _lambertw_forward, lambertw

special = pytest.importorskip("scipy.special")

INV_E = 1.0 / math.e  # float64(1/e) is 1.2e-17 above the true 1/e
F32_MAX = float(torch.finfo(torch.float32).max)
F64_MAX = float(torch.finfo(torch.float64).max)


def scipy_w(x: np.ndarray) -> np.ndarray:
    return special.lambertw(np.asarray(x, dtype=np.float64)).real


def rel_err(w: torch.Tensor, ref: np.ndarray) -> np.ndarray:
    """Relative error, absolute where W is 0 (W(0) = 0 exactly)."""
    w = w.detach().double().numpy()
    return np.abs(w - ref) / np.maximum(np.abs(ref), 1e-300)


def max_rel_err(x: np.ndarray, dtype: torch.dtype) -> float:
    xt = torch.tensor(x, dtype=dtype)
    w = lambertw(xt)
    assert w.dtype == dtype and w.shape == xt.shape
    err = rel_err(w, scipy_w(xt.double().numpy()))
    assert not np.isnan(err).any()
    return float(err.max())


F64_GRIDS = {
    "near_branch_point": -INV_E + np.logspace(-16, -1, 500),
    "negative": np.linspace(-INV_E, 0.0, 2001)[1:],  # scipy gives nan at float64(-1/e)
    "small": np.concatenate(
        [-np.logspace(-300, -1, 400), [-5e-324, -0.0, 0.0, 5e-324], np.logspace(-300, -1, 400)]
    ),
    "zero_to_ten": np.linspace(0.0, 10.0, 2001),
    "up_to_1e30": np.logspace(0, 30, 1001),
    "up_to_1e300": np.concatenate([np.logspace(30, 300, 1001), [1e308, F64_MAX]]),
}
# scipy's own error near -1/e is up to ~5e-9 (it evaluates e x + 1 with cancellation);
# the mpmath test below checks that grid at 1e-13.
F64_TOL = {"near_branch_point": 1e-6}


@pytest.mark.parametrize("name", sorted(F64_GRIDS))
def test_float64_matches_scipy(name):
    assert max_rel_err(F64_GRIDS[name], torch.float64) < F64_TOL.get(name, 1e-12)


def test_float64_near_branch_point_matches_mpmath():
    mpmath = pytest.importorskip("mpmath")
    mpmath.mp.dps = 40
    x = np.concatenate([-INV_E + np.logspace(-16, -1, 300), np.linspace(-0.367, -0.3, 200)])
    ref = np.array([float(mpmath.lambertw(mpmath.mpf(float(v)))) for v in x])
    assert rel_err(lambertw(torch.tensor(x, dtype=torch.float64)), ref).max() < 1e-13


def float32_grid() -> np.ndarray:
    branch = np.float32(-INV_E)
    above = [np.nextafter(branch, np.float32(0.0))]
    for _ in range(50):
        above.append(np.nextafter(above[-1], np.float32(0.0)))
    return np.concatenate(
        [
            np.array(above, dtype=np.float32),
            -INV_E + np.logspace(-7, -1, 200),
            np.linspace(-INV_E, 0.0, 1001)[1:],
            -np.logspace(-38, -1, 200),
            [0.0],
            np.logspace(-45, 38.5, 1001),
            [3e38, F32_MAX],
        ]
    ).astype(np.float32)


def test_float32_matches_scipy():
    assert max_rel_err(float32_grid(), torch.float32) < 1e-6


def test_float32_compute_path_matches_scipy():
    # _lambertw_forward in float32 is what runs on backends without float64 (MPS).
    x = torch.from_numpy(float32_grid())
    x = x[x > -INV_E]  # float32(-1/e) is below -1/e, where scipy's result is complex
    w = _lambertw_forward(x)
    assert w.dtype == torch.float32
    assert rel_err(w, scipy_w(x.double().numpy())).max() < 2e-6


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rounded_branch_point_gives_minus_one(dtype):
    # float32(-1/e) is 9.1e-9 below -1/e, float64(-1/e) 1.2e-17 below; both are accepted,
    # as is one more ulp below.
    x = torch.tensor(-INV_E, dtype=dtype)
    below = torch.nextafter(x, torch.tensor(-1.0, dtype=dtype))
    w = lambertw(torch.stack([x, below]))
    assert w.tolist() == [-1.0, -1.0]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_identity(dtype):
    if dtype == torch.float64:
        x = np.concatenate(list(F64_GRIDS.values()))
        tol = 1e-12
    else:
        x = float32_grid()
        x = x[x < 1e37]
        tol = 1e-5
    xt = torch.tensor(x, dtype=dtype)
    w = lambertw(xt).double()
    torch.testing.assert_close(w * torch.exp(w), xt.double(), rtol=tol, atol=1e-300)


def test_special_values():
    x = torch.tensor([0.0, math.inf, math.nan, -INV_E, 1.0, math.e], dtype=torch.float64)
    w = lambertw(x)
    assert w[0].item() == 0.0
    assert w[1].item() == math.inf
    assert math.isnan(w[2].item())
    assert w[3].item() == -1.0
    assert w[4].item() == pytest.approx(0.5671432904097838, rel=1e-15)
    assert w[5].item() == pytest.approx(1.0, rel=1e-15)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_nan_propagates(dtype):
    x = torch.tensor([math.nan, 1.0, math.nan, -0.2], dtype=dtype)
    w = lambertw(x)
    assert torch.isnan(w).tolist() == [True, False, True, False]


@pytest.mark.parametrize("value", [-0.5, -1.0, -INV_E - 1e-6, -math.inf])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_below_branch_point_raises(value, dtype):
    x = torch.tensor([0.5, value, -0.1], dtype=dtype)
    with pytest.raises(ValueError, match="below the branch point -1/e") as info:
        lambertw(x)
    assert f"{float(x[1]):.10g}" in str(info.value)


def test_error_names_minimum():
    x = torch.tensor([[1.0, -0.4], [-0.5, math.nan]], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"argument -0\.5 is below"):
        lambertw(x)


@pytest.mark.parametrize("shape", [(), (3, 4), (0,), (2, 0, 3), (2, 3, 5)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_shape_and_dtype_preserved(shape, dtype):
    x = torch.rand(shape, dtype=dtype) * 10 - 0.3
    w = lambertw(x)
    assert w.shape == x.shape and w.dtype == dtype
    if x.numel():
        assert rel_err(w, scipy_w(x.double().numpy())).max() < 1e-6


def test_non_float_inputs():
    w = lambertw(torch.tensor([0, 1, 10]))
    assert w.dtype == torch.get_default_dtype()
    np.testing.assert_allclose(w.numpy(), scipy_w([0, 1, 10]), rtol=1e-6)
    with pytest.raises(TypeError, match="complex"):
        lambertw(torch.tensor([1.0 + 1.0j]))


GRAD_POINTS = [-0.3, -0.2, -0.05, -1e-3, 0.0, 1e-3, 0.3, 1.0, math.e, 10.0, 1e3, 1e6]


def test_gradcheck():
    x = torch.tensor(GRAD_POINTS, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambertw, (x,))


def test_gradgradcheck():
    x = torch.tensor(GRAD_POINTS, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradgradcheck(lambertw, (x,))


def test_gradient_formula():
    x = torch.tensor(GRAD_POINTS + [1e30, 1e300], dtype=torch.float64, requires_grad=True)
    w = lambertw(x)
    (g,) = torch.autograd.grad(w.sum(), x)
    wd, xd = w.detach(), x.detach()
    nonzero = xd != 0
    expected = wd[nonzero] / (xd[nonzero] * (1 + wd[nonzero]))
    torch.testing.assert_close(g[nonzero], expected, rtol=1e-13, atol=0)
    assert g[~nonzero].tolist() == [1.0]
    # Second derivative: W'' = -W^2 (W + 2) / (x^2 (1 + W)^3), or -2 at x = 0.
    x2 = torch.tensor([-0.2, 0.0, 1.0, 10.0], dtype=torch.float64, requires_grad=True)
    (g1,) = torch.autograd.grad(lambertw(x2).sum(), x2, create_graph=True)
    (g2,) = torch.autograd.grad(g1.sum(), x2)
    w2, xd2 = lambertw(x2.detach()), x2.detach()
    expected2 = -(w2**2) * (w2 + 2) / (xd2**2 * (1 + w2) ** 3)
    expected2[1] = -2.0
    torch.testing.assert_close(g2, expected2, rtol=1e-12, atol=0)


def test_gradient_special_values():
    x = torch.tensor([-INV_E, math.inf, math.nan], dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(lambertw(x).sum(), x)
    assert g[0].item() == math.inf  # dW/dx is infinite at the branch point
    assert g[1].item() == 0.0
    assert math.isnan(g[2].item())


def test_float32_gradient():
    x = torch.tensor([-0.2, 0.0, 1.0, 1e30], dtype=torch.float32, requires_grad=True)
    (g,) = torch.autograd.grad(lambertw(x).sum(), x)
    assert g.dtype == torch.float32
    w = lambertw(x.detach().double())
    torch.testing.assert_close(g.double(), 1 / (torch.exp(w) * (1 + w)), rtol=1e-5, atol=0)
