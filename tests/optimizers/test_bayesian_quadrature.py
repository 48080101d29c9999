"""Per-trajectory scores ``U`` and the Bayesian-quadrature gradient (eq. 8-12)."""

import math

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import policy_distribution, trajectory_log_prob
from torchrl_em.optimizers import bayesian_quadrature_gradient, trajectory_scores
from torchrl_em.optimizers.bayesian_quadrature import (
    GRAM_BLOCK,
    bayesian_quadrature,
    fisher_kernel_eigenvalues,
    fit_bq_hyperparameters,
    gradient_signal_fraction,
    gram_matrix,
    restricted_log_evidence,
)

MASK = ("collector", "mask")


@pytest.fixture(autouse=True)
def _one_thread():
    """One BLAS thread: eigh and CG on small matrices run ~10x slower oversubscribed on
    the shared 2-core CI machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _to_double(td):
    return td.apply(lambda x: x.double() if x.is_floating_point() else x)


def _loop_scores(actor, td) -> torch.Tensor:
    """One autograd backward per trajectory: the reference for ``trajectory_scores``."""
    params = [p for p in actor.parameters() if p.requires_grad]
    rows = []
    for i in range(td.shape[0]):
        traj = td[i : i + 1]
        log_pr = trajectory_log_prob(policy_distribution(actor, traj), traj["action"], traj[MASK])
        grads = torch.autograd.grad(log_pr.sum(), params)
        rows.append(torch.cat([g.reshape(-1) for g in grads]))
    return torch.stack(rows)  # [mu, P]


def _dense_gradient(U, returns, fisher_damping, noise):
    """Eq. 8-12 with the P x P damped Fisher formed explicitly (paper notation U^T = U here)."""
    mu, P = U.shape
    Y = returns - returns.mean()
    M = U @ U.T
    eps = fisher_damping * torch.trace(M) / (mu * P)
    G = U.T @ U / mu + eps * torch.eye(P, dtype=U.dtype)  # eq. 11, damped, [P, P]
    K = U @ torch.linalg.solve(G, U.T)  # eq. 9, 12: k(xi_i, xi_j), [mu, mu]
    C = torch.linalg.inv(K + noise * mu * torch.eye(mu, dtype=U.dtype))  # eq. 12
    return U.T @ (C @ Y)  # eq. 8, [P]


@pytest.mark.parametrize("probabilistic", [True, False])
def test_trajectory_scores_match_one_backward_per_trajectory(probabilistic):
    torch.manual_seed(0)
    actor = make_actor(hidden=7, probabilistic=probabilistic).double()
    td = _to_double(make_trajectories(mu=9, T=8, seed=1))
    U = trajectory_scores(actor, td)
    P = sum(p.numel() for p in actor.parameters())
    assert U.shape == (9, P) and U.dtype == torch.float64
    torch.testing.assert_close(U, _loop_scores(actor, td), rtol=1e-12, atol=1e-12)


def test_padding_contributes_nothing_to_the_scores():
    torch.manual_seed(0)
    actor = make_actor(hidden=7).double()
    td = _to_double(make_trajectories(mu=6, T=10, seed=2))
    mask = td[MASK]
    assert (~mask).any()
    noisy = td.clone()
    noisy["observation"] = torch.where(
        mask[..., None], td["observation"], 100 * torch.randn_like(td["observation"])
    )
    noisy["action"] = torch.where(mask, td["action"], torch.randint_like(td["action"], 3))
    torch.testing.assert_close(
        trajectory_scores(actor, noisy), trajectory_scores(actor, td), rtol=0, atol=1e-13
    )
    # A trajectory of one valid step has the score of that single log-prob.
    single = td[:1].clone()
    single[MASK][:] = False
    single[MASK][0, 0] = True
    lp = policy_distribution(actor, single[:, :1]).log_prob(single["action"][:, :1]).sum()
    expected = torch.cat([g.reshape(-1) for g in torch.autograd.grad(lp, list(actor.parameters()))])
    torch.testing.assert_close(trajectory_scores(actor, single)[0], expected)


def test_trajectory_scores_chunking_gives_the_same_result():
    torch.manual_seed(0)
    actor = make_actor(hidden=6)
    td = make_trajectories(mu=7, T=5, seed=3)
    torch.testing.assert_close(
        trajectory_scores(actor, td, chunk_size=3), trajectory_scores(actor, td)
    )


@pytest.mark.parametrize(
    ("fisher_damping", "noise"), [(1.0, 1.0), (1e-2, 0.1), (10.0, 5.0), (1e-4, 1e-2)]
)
def test_bayesian_gradient_matches_dense_pxp_computation(fisher_damping, noise):
    torch.manual_seed(0)
    actor = make_actor(obs_dim=6, n_actions=4, hidden=24).double()  # P = 292
    td = _to_double(make_trajectories(mu=20, T=9, obs_dim=6, n_actions=4, seed=4, reward_scale=3.0))
    U = trajectory_scores(actor, td)  # [20, 292]
    assert U.shape[1] > 250 and U.shape[1] > U.shape[0]
    returns = td["next", "reward"].squeeze(-1).sum(-1)
    g = bayesian_quadrature_gradient(U, returns, fisher_damping=fisher_damping, noise=noise)
    dense = _dense_gradient(U, returns, fisher_damping, noise)
    assert g.dtype == torch.float64 and g.shape == dense.shape
    assert ((g - dense).norm() / dense.norm()).item() < 1e-6


def test_bayesian_gradient_limits_and_identity_kernel():
    g = torch.Generator().manual_seed(0)
    U = torch.randn(12, 300, generator=g, dtype=torch.float64)  # full column rank
    R = torch.randn(12, generator=g, dtype=torch.float64) * 5 + 3
    Y = R - R.mean()
    mc = U.T @ Y  # Monte-Carlo gradient with a mean baseline
    torch.testing.assert_close(bayesian_quadrature_gradient(U, R, kernel="identity"), mc)
    # eps -> 0: K -> mu I, g -> U^T Y / (mu + sigma) (docs/algorithms.md, CBEM's kernel hyperparameters).
    g0 = bayesian_quadrature_gradient(U, R, fisher_damping=1e-9, noise=0.5)
    torch.testing.assert_close(g0, mc / (12 + 0.5 * 12), rtol=1e-6, atol=0)
    # Large noise: C ~ I / sigma, the same direction as Monte Carlo.
    g_big = bayesian_quadrature_gradient(U, R, noise=1e6)
    cos = torch.nn.functional.cosine_similarity(g_big, mc, dim=0)
    assert cos > 1 - 1e-6
    # In between, the kernel changes the direction (it is not a rescaled MC gradient).
    g1 = bayesian_quadrature_gradient(U + 5 * U[:1], R, fisher_damping=1.0, noise=0.1)
    mc1 = (U + 5 * U[:1]).T @ Y
    assert torch.nn.functional.cosine_similarity(g1, mc1, dim=0) < 0.999
    # A constant shift of the returns changes nothing (Y is centred).
    torch.testing.assert_close(
        bayesian_quadrature_gradient(U, R + 100.0), bayesian_quadrature_gradient(U, R)
    )


@pytest.mark.parametrize(("fisher_damping", "noise"), [(1.0, 1.0), (4.9, 2.8), (1e-2, 0.1)])
def test_float32_gram_gives_the_float64_gradient(fisher_damping, noise):
    """``gram_precision="float32"`` (a speed option) changes g only at float32 rounding, on
    scores of a real policy with more parameters than samples and on correlated ones."""
    torch.manual_seed(0)
    actor = make_actor(obs_dim=6, n_actions=4, hidden=64)  # P = 4,868, float32
    td = make_trajectories(mu=120, T=9, obs_dim=6, n_actions=4, seed=4, reward_scale=3.0)
    scores = trajectory_scores(actor, td)  # [120, P] float32
    correlated = scores + 3 * scores[:1]  # a shared direction: M's spectrum spreads
    checked = 0
    for U in (scores, correlated):
        returns = torch.randn(U.shape[0], generator=torch.Generator().manual_seed(1))
        exact = bayesian_quadrature(U, returns, fisher_damping=fisher_damping, noise=noise)
        fast = bayesian_quadrature(
            U, returns, fisher_damping=fisher_damping, noise=noise, gram_precision="float32"
        )
        assert fast.gradient.dtype == torch.float32
        error = (fast.gradient - exact.gradient).norm() / exact.gradient.norm()
        # measured 2e-7 to 3e-6 at eps >= 1, 3e-4 at eps = 1e-2 (M's conditioning matters)
        assert error.item() < (1e-5 if fisher_damping >= 1 else 1e-3)
        assert not torch.equal(fast.gradient, exact.gradient)  # the float32 path did run
        torch.testing.assert_close(fast.log_evidence, exact.log_evidence, rtol=1e-4, atol=0)
        checked += 1
    assert checked == 2
    with pytest.raises(ValueError, match="gram_precision must be one of"):
        bayesian_quadrature(scores, returns, gram_precision="float16")


def _eigh_fixed_estimate(U, R, fisher_damping, noise):
    """The fixed-hyperparameter eq. 8-12 through ``eigh(M)`` (the path before the Cholesky
    solve): ``(g, log_evidence, weight_spread)``."""
    mu, P = U.shape
    Ud = U.double()
    M = Ud @ Ud.T
    m, V = torch.linalg.eigh(M)
    m = m.clamp_min(0)
    k = fisher_kernel_eigenvalues(m, fisher_damping * torch.trace(M) / (mu * P))
    a = k + noise * mu
    y = R.double() - R.double().mean()
    g = Ud.T @ (V @ ((V.T @ y) / a))
    evidence = restricted_log_evidence(
        k, torch.tensor(noise, dtype=torch.float64), V.T @ R.double(), V.T @ torch.ones_like(y)
    )[0]
    return g, evidence, a.max() / a.min()


@pytest.mark.parametrize(("fisher_damping", "noise"), [(1.0, 1.0), (4.894, 2.764), (1e-3, 1e-2)])
def test_fixed_cholesky_solve_equals_the_eigh_path(fisher_damping, noise):
    """The fixed settings solve ``C Y`` by Cholesky (a speed-up): the same gradient, log
    evidence and weight spread as ``eigh(M)``, with more samples than parameters (``M``
    singular), fewer, correlated scores, and more samples than one Gram block."""
    g = torch.Generator().manual_seed(5)
    cases = {
        "mu < P": torch.randn(40, 300, generator=g, dtype=torch.float64),
        "mu > P (M singular)": torch.randn(60, 25, generator=g, dtype=torch.float64),
        "correlated": torch.randn(30, 200, generator=g, dtype=torch.float64)
        + 4 * torch.randn(1, 200, generator=g, dtype=torch.float64),
        "mu > GRAM_BLOCK": torch.randn(GRAM_BLOCK + 44, 400, generator=g, dtype=torch.float64),
    }
    checked = 0
    for name, U in cases.items():
        R = 3 * torch.randn(U.shape[0], generator=g, dtype=torch.float64) + 7
        est = bayesian_quadrature(U, R, fisher_damping=fisher_damping, noise=noise)
        g_ref, evidence_ref, spread_ref = _eigh_fixed_estimate(U, R, fisher_damping, noise)
        error = (est.gradient - g_ref).norm() / g_ref.norm()
        assert error.item() < 1e-9, (name, error)
        torch.testing.assert_close(est.log_evidence, evidence_ref, rtol=1e-9, atol=0)
        torch.testing.assert_close(est.weight_spread, spread_ref, rtol=1e-9, atol=0)
        checked += 1
    assert checked == 4


def test_fixed_solve_falls_back_to_eigh_when_cholesky_fails(monkeypatch):
    g = torch.Generator().manual_seed(6)
    U = torch.randn(20, 100, generator=g, dtype=torch.float64)
    R = torch.randn(20, generator=g, dtype=torch.float64)
    calls = []
    real = torch.linalg.cholesky_ex

    def failing(A, **kw):
        calls.append(A.shape)
        L, info = real(A, **kw)
        return L, torch.ones_like(info)  # "not positive definite"

    monkeypatch.setattr(torch.linalg, "cholesky_ex", failing)
    est = bayesian_quadrature(U, R, fisher_damping=2.0, noise=0.5)
    assert calls == [(20, 20)]
    g_ref, evidence_ref, spread_ref = _eigh_fixed_estimate(U, R, 2.0, 0.5)
    torch.testing.assert_close(est.gradient, g_ref, rtol=1e-10, atol=0)
    torch.testing.assert_close(est.log_evidence, evidence_ref, rtol=1e-10, atol=0)
    torch.testing.assert_close(est.weight_spread, spread_ref, rtol=1e-10, atol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gram_matrix_from_its_upper_blocks_equals_u_ut(dtype):
    g = torch.Generator().manual_seed(7)
    U = torch.randn(23, 57, generator=g, dtype=torch.float64).to(dtype)
    reference = U.double() @ U.double().T
    checked = 0
    for block in (4, 5, 10, 22):  # 6, 5, 3 and 2 row blocks, the last ones short
        M = gram_matrix(U, dtype, block=block)
        assert M.dtype == torch.float64 and M.shape == (23, 23)
        below = torch.ones(23, 23).tril(-block).bool()  # strictly below the diagonal blocks
        assert torch.equal(M[below], M.T[below])  # mirrored from above
        torch.testing.assert_close(
            M,
            reference,
            rtol=1e-5 if dtype == torch.float32 else 1e-12,
            atol=1e-4 if dtype == torch.float32 else 1e-12,
        )
        checked += 1
    assert checked == 4
    # One block: exactly the plain product, bit for bit.
    assert torch.equal(gram_matrix(U, dtype, block=23), (U @ U.T).double())
    assert torch.equal(gram_matrix(U, torch.float64), U.double() @ U.double().T)


def test_no_pxp_matrix_is_formed():
    """P = 2,000,000: a P x P float32 matrix would need 16 TB; the Gram route needs mu x mu."""
    g = torch.Generator().manual_seed(0)
    U = torch.randn(8, 2_000_000, generator=g)
    R = torch.arange(8.0)
    out = bayesian_quadrature_gradient(U, R)
    assert out.shape == (2_000_000,) and out.dtype == torch.float32 and torch.isfinite(out).all()


def test_bayesian_gradient_degenerate_and_bad_inputs():
    U = torch.randn(5, 40)
    assert torch.equal(bayesian_quadrature_gradient(U, torch.full((5,), 3.0)), torch.zeros(40))
    assert torch.equal(
        bayesian_quadrature_gradient(torch.zeros(5, 40), torch.arange(5.0)), torch.zeros(40)
    )
    with pytest.raises(ValueError, match="returns"):
        bayesian_quadrature_gradient(U, torch.zeros(4))
    with pytest.raises(ValueError, match="mu, P"):
        bayesian_quadrature_gradient(U[0], torch.zeros(5))
    with pytest.raises(ValueError, match="kernel"):
        bayesian_quadrature_gradient(U, torch.zeros(5), kernel="rbf")
    with pytest.raises(ValueError, match="fisher_damping"):
        bayesian_quadrature_gradient(U, torch.zeros(5), fisher_damping=0.0)


# --- Fitted hyperparameters (marginal likelihood) --------------------------------------


def _spread_scores(mu=200, P=400, seed=0):
    """Scores whose Gram matrix has eigenvalues over 8 decades, so that ``K``'s eigenvalues
    cover ``(0, mu)`` and ``c``, ``sigma`` and ``eps`` are all identifiable."""
    g = torch.Generator().manual_seed(seed)
    left, _ = torch.linalg.qr(torch.randn(mu, mu, generator=g, dtype=torch.float64))
    right, _ = torch.linalg.qr(torch.randn(P, mu, generator=g, dtype=torch.float64))
    U = left @ torch.diag(torch.logspace(-2, 2, mu, dtype=torch.float64)) @ right.T
    M = U @ U.T
    m, V = torch.linalg.eigh(M)
    return U, m.clamp_min(0), V, torch.trace(M) / (mu * P), g


@pytest.mark.parametrize(
    ("scale", "relative_noise", "damping", "fit_damping"),
    [
        (3.0, 0.2, 1.0, True),
        (0.5, 0.02, 10.0, True),
        (10.0, 0.5, 0.3, True),
        (3.0, 0.2, 1.0, False),
    ],
)
def test_fit_recovers_known_hyperparameters(scale, relative_noise, damping, fit_damping):
    """Y ~ N(b, c K_eps + sigma I) with known (c, sigma, eps): the fit finds them."""
    U, m, V, unit, g = _spread_scores()
    mu = U.shape[0]
    k = fisher_kernel_eigenvalues(m, damping * unit)
    sigma = relative_noise * scale * mu
    cov = scale * (V * k) @ V.T + sigma * torch.eye(mu, dtype=torch.float64)
    chol = torch.linalg.cholesky(cov)
    draws = 16
    fits = []
    for _ in range(draws):
        R = -40.0 + chol @ torch.randn(mu, generator=g, dtype=torch.float64)  # any offset
        fit = fit_bq_hyperparameters(
            m, V, R, unit_damping=unit, fit_damping=fit_damping, fisher_damping=damping
        )
        fits.append([fit["scale"], fit["noise"], fit["fisher_damping"]])
        assert all(torch.isfinite(v) for v in fit.values())
    assert len(fits) == draws
    log_fit = torch.tensor(fits).log().mean(0)  # geometric means over the draws
    c_hat, sigma_hat, eps_hat = log_fit.exp().tolist()
    assert abs(c_hat / scale - 1) < 0.25, (c_hat, scale)
    assert abs(sigma_hat / sigma - 1) < 0.1, (sigma_hat, sigma)
    if fit_damping:
        assert abs(math.log(eps_hat / damping)) < math.log(1.6), (eps_hat, damping)
    else:
        assert eps_hat == pytest.approx(damping)


def test_restricted_log_evidence_matches_a_dense_density():
    """Profiled REML == log N(B^T R; 0, B^T c* A B) / (mu - 1), B an orthonormal basis of
    the centred vectors (the density of Y = R - mean R in its mu - 1 free directions)."""
    U, m, V, unit, g = _spread_scores(mu=30, P=50, seed=3)
    mu = 30
    R = 5 + 3 * torch.randn(mu, generator=g, dtype=torch.float64)
    checked = 0
    for damping in (0.1, 1.0, 10.0):
        for r in (1e-3, 0.1, 3.0):
            k = fisher_kernel_eigenvalues(m, damping * unit)
            evidence, scale = restricted_log_evidence(
                k, torch.tensor(r, dtype=torch.float64), V.T @ R, V.T @ torch.ones_like(R)
            )
            A = (V * k) @ V.T + r * mu * torch.eye(mu, dtype=torch.float64)
            basis = torch.linalg.qr(
                torch.eye(mu, dtype=torch.float64) - torch.full((mu, mu), 1.0 / mu).double()
            ).Q[:, : mu - 1]
            dist = torch.distributions.MultivariateNormal(
                torch.zeros(mu - 1, dtype=torch.float64), scale * basis.T @ A @ basis
            )
            dense = dist.log_prob(basis.T @ R) / (mu - 1)
            torch.testing.assert_close(evidence, dense, rtol=1e-6, atol=0)
            # c* maximises the evidence over the scale.
            for factor in (0.5, 2.0):
                other = torch.distributions.MultivariateNormal(
                    torch.zeros(mu - 1, dtype=torch.float64),
                    factor * scale * basis.T @ A @ basis,
                )
                assert other.log_prob(basis.T @ R) / (mu - 1) < evidence
            checked += 1
    assert checked == 9


def test_fitted_gradient_is_eq_8_with_the_fitted_hyperparameters():
    torch.manual_seed(0)
    actor = make_actor(obs_dim=6, n_actions=4, hidden=24).double()  # P = 292
    td = _to_double(make_trajectories(mu=20, T=9, obs_dim=6, n_actions=4, seed=4, reward_scale=3.0))
    U = trajectory_scores(actor, td)
    returns = td["next", "reward"].squeeze(-1).sum(-1)
    est = bayesian_quadrature(U, returns, hyperparameters="fitted")
    assert est.gradient.dtype == torch.float64 and est.gradient.shape == (U.shape[1],)
    dense = _dense_gradient(U, returns, est.fisher_damping.item(), est.relative_noise.item())
    assert ((est.gradient - dense).norm() / dense.norm()).item() < 1e-6
    assert est.scale > 0 and est.noise > 0 and est.weight_spread >= 1
    torch.testing.assert_close(est.noise, est.relative_noise * est.scale * 20)
    # The fit never does worse than the fixed settings on its own objective.
    fixed = bayesian_quadrature(U, returns)
    assert est.log_evidence >= fixed.log_evidence
    assert set(est.diagnostics()) == {
        "bq_scale",
        "bq_noise",
        "bq_relative_noise",
        "bq_fisher_damping",
        "bq_state_scale",
        "bq_log_evidence",
        "bq_weight_spread",
        "bq_signal_fraction",
    }


@pytest.mark.parametrize("kernel", ["fisher", "fisher+initial_state"])
def test_fitted_gradient_is_scale_free_float32_and_finite_on_degenerate_returns(kernel):
    g = torch.Generator().manual_seed(1)
    U = torch.randn(16, 200, generator=g)  # float32
    s0 = torch.randn(16, 4, generator=g)
    R = torch.randn(16, generator=g) * 10
    kw = dict(hyperparameters="fitted", kernel=kernel, initial_observation=s0)
    est = bayesian_quadrature(U, R, **kw)
    assert est.gradient.dtype == torch.float32 and est.gradient.shape == (200,)
    assert est.scale.dtype == torch.float64
    # Returns in other units (x 1e-6, x 1e6, + offset): the same direction.
    for factor, offset in ((1e-6, 0.0), (1e6, 3e6), (1.0, -500.0)):
        other = bayesian_quadrature(U, R * factor + offset, **kw).gradient
        cos = torch.nn.functional.cosine_similarity(other.double(), est.gradient.double(), dim=0)
        assert cos > 1 - 1e-4, (factor, offset, cos)
    # Nearly equal returns (spread 1e-7 of their size): finite; exactly equal: zero.
    near = (
        torch.full((16,), 200.0, dtype=torch.float64) + 1e-5 * torch.randn(16, generator=g).double()
    )
    out = bayesian_quadrature(U.double(), near, **kw)
    assert all(torch.isfinite(v).all() for v in (out.gradient, *out.diagnostics().values()))
    flat = bayesian_quadrature(U, torch.full((16,), 3.0), **kw)
    assert torch.equal(flat.gradient, torch.zeros(200))
    assert all(torch.isfinite(v) for v in flat.diagnostics().values())
    zero_scores = bayesian_quadrature(torch.zeros(16, 200), R, **kw)
    assert torch.equal(zero_scores.gradient, torch.zeros(200))


def test_fixed_defaults_make_c_nearly_a_multiple_of_the_identity():
    """The structural reason (docs/algorithms.md): mu < P, (1, 1) -> C's spread <= 2."""
    g = torch.Generator().manual_seed(2)
    U = (
        torch.randn(20, 1282, generator=g, dtype=torch.float64)
        * torch.rand(1282, generator=g).double()
    )
    est = bayesian_quadrature(U, torch.randn(20, generator=g))
    assert 1 < est.weight_spread.item() <= 2


def test_initial_state_kernel_explains_returns_that_depend_on_the_start_state():
    """Returns driven by s_0 only: the extension gives that variance to the state kernel
    (large b); with s_0 shuffled against the returns it cannot (b far smaller)."""
    g = torch.Generator().manual_seed(5)
    mu = 60
    U = torch.randn(mu, 300, generator=g, dtype=torch.float64)
    s0 = torch.randn(mu, 3, generator=g, dtype=torch.float64)
    R = 20 * torch.sin(s0[:, 0]) + 0.1 * torch.randn(mu, generator=g, dtype=torch.float64)
    kw = dict(hyperparameters="fitted", kernel="fisher+initial_state")
    driven = bayesian_quadrature(U, R, initial_observation=s0, **kw)
    shuffled = bayesian_quadrature(
        U, R, initial_observation=s0[torch.randperm(mu, generator=g)], **kw
    )
    assert driven.state_scale > 10 * shuffled.state_scale
    assert driven.log_evidence > shuffled.log_evidence + 0.5


def test_fitted_and_extension_argument_errors():
    U = torch.randn(5, 40)
    with pytest.raises(ValueError, match="hyperparameters"):
        bayesian_quadrature(U, torch.arange(5.0), hyperparameters="learned")
    with pytest.raises(ValueError, match="initial_observation"):
        bayesian_quadrature(
            U, torch.arange(5.0), hyperparameters="fitted", kernel="fisher+initial_state"
        )
    with pytest.raises(ValueError, match="fitted"):
        bayesian_quadrature(
            U,
            torch.arange(5.0),
            kernel="fisher+initial_state",
            initial_observation=torch.zeros(5, 2),
        )


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (none here)")
@pytest.mark.parametrize("kernel", ["fisher", "fisher+initial_state"])
def test_fitted_bayesian_quadrature_on_cuda_matches_cpu(kernel):
    g = torch.Generator().manual_seed(0)
    U = torch.randn(24, 500, generator=g, dtype=torch.float64)
    R = torch.randn(24, generator=g, dtype=torch.float64)
    s0 = torch.randn(24, 4, generator=g, dtype=torch.float64)
    kw = dict(hyperparameters="fitted", kernel=kernel)
    cpu = bayesian_quadrature(U, R, initial_observation=s0, **kw)
    gpu = bayesian_quadrature(U.cuda(), R.cuda(), initial_observation=s0.cuda(), **kw)
    assert gpu.gradient.device.type == "cuda" and gpu.scale.device.type == "cuda"
    torch.testing.assert_close(gpu.gradient.cpu(), cpu.gradient, rtol=1e-6, atol=1e-9)


def test_signal_fraction_from_explicit_centred_scores():
    """``1 - (a . a) sum_i |u_i - mean u|^2 / (mu - 1) / |sum_i a_i (u_i - mean u)|^2``."""
    g = torch.Generator().manual_seed(3)
    mu, P = 8, 300
    U = torch.randn(mu, P, generator=g, dtype=torch.float64) + 2.0  # a shared component
    a = torch.randn(mu, generator=g, dtype=torch.float64)
    centred = U - U.mean(0)
    noise = (a @ a) * (centred * centred).sum() / (mu - 1)
    expected = 1 - noise / (a @ centred).dot(a @ centred)
    got = gradient_signal_fraction(U @ U.T, a)
    assert got.item() == pytest.approx(expected.item(), rel=1e-9)
    R = torch.randn(mu, generator=g, dtype=torch.float64)
    est = bayesian_quadrature(U, R, fisher_damping=0.5, noise=0.3)
    assert est.diagnostics()["bq_signal_fraction"] is est.signal_fraction
    assert math.isfinite(est.signal_fraction.item())


def test_signal_fraction_tells_a_shared_direction_from_noise():
    g = torch.Generator().manual_seed(4)
    mu, P = 10, 2000
    noise_only, shared = [], []
    for _ in range(20):
        U = torch.randn(mu, P, generator=g, dtype=torch.float64)
        R = torch.randn(mu, generator=g, dtype=torch.float64)
        direction = torch.randn(P, generator=g, dtype=torch.float64)
        noise_only.append(bayesian_quadrature(U, R).signal_fraction.item())
        aligned = 0.3 * U + (R - R.mean())[:, None] * direction  # returns follow one direction
        shared.append(bayesian_quadrature(aligned, R).signal_fraction.item())
    assert abs(sum(noise_only) / 20) < 0.05 and max(map(abs, noise_only)) < 0.3
    assert min(shared) > 0.4


def test_signal_fraction_is_zero_without_a_direction_and_absent_without_a_gram_matrix():
    U = torch.randn(6, 40, dtype=torch.float64)
    assert (
        "bq_signal_fraction"
        not in bayesian_quadrature(U, torch.arange(6.0), kernel="identity").diagnostics()
    )
    flat = bayesian_quadrature(U, torch.ones(6)).diagnostics()["bq_signal_fraction"]
    assert flat.item() == 0.0
    assert gradient_signal_fraction(U @ U.T, torch.zeros(6)).item() == 0.0
