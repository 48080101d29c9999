"""Per-trajectory scores ``U`` and the Bayesian-quadrature gradient (eq. 8-12)."""

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import policy_distribution, trajectory_log_prob
from torchrl_em.optimizers import bayesian_quadrature_gradient, trajectory_scores

MASK = ("collector", "mask")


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
    # eps -> 0: K -> mu I, g -> U^T Y / (mu + sigma) (ALGORITHMS.md).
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
