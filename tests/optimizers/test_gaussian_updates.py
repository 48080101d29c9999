"""LEM, CBEM and TRPO on Gaussian policies, through the same losses, trust-region engine
and scores as the categorical ones: the Gaussian Fisher-vector product (eq. 14), the
scores ``U`` (eq. 8), the LEM gradient (eq. 26), and one update of each algorithm."""

from __future__ import annotations

import math

import pytest
import torch
from torch import distributions as D
from torchrl.modules import IndependentNormal, TanhNormal

from tests.functional.test_gaussian import gaussian_actor, gaussian_trajectories
from torchrl_em.functional import (
    detached_distribution,
    discounted_returns,
    lambertw,
    mean_state_kl,
    policy_distribution,
    trajectory_log_prob,
)
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import CBEM, LEM, TRPO, flat_concat, trajectory_scores
from torchrl_em.optimizers.trust_region import (
    fisher_vector_product,
    gaussian_fisher_product,
    policy_kl_functions,
)

MASK = ("collector", "mask")
VARIANTS = [
    ("normal", "state_independent"),
    ("normal", "state_dependent"),
    ("tanh_normal", "state_independent"),
]


def _double(td):
    return td.apply(lambda x: x.double() if x.is_floating_point() else x)


def _setup(distribution, log_std, seed=0, mu=5, T=6):
    actor = gaussian_actor(
        hidden=(5,), seed=seed, dtype=torch.float64, distribution=distribution, log_std=log_std
    )
    td = _double(gaussian_trajectories(mu=mu, T=T, seed=seed))
    assert not td.get(MASK).all()  # padded
    params = [p for p in actor.parameters() if p.requires_grad]
    names = [n for n, p in actor.named_parameters() if p.requires_grad]
    return actor, td, params, names


def _explicit_kl_hessian(actor, td, params, names, distribution):
    """``d^2 D1 / d theta'^2`` at ``theta' = theta`` by ``torch.autograd.functional.hessian``
    over a flat parameter vector, the distributions built by hand from ``loc``/``scale``."""
    mask = td.get(MASK)
    shapes = [p.shape for p in params]
    theta = flat_concat([p.detach() for p in params])
    with torch.no_grad():
        reference = detached_distribution(policy_distribution(actor, td))

    def kl_of_flat(flat):
        chunks = torch.split(flat, [s.numel() for s in shapes])
        p = {n: c.view(s) for n, c, s in zip(names, chunks, shapes, strict=True)}
        out = torch.func.functional_call(actor, p, (td.copy(),))
        if distribution == "normal":
            new = IndependentNormal(out["loc"], out["scale"])
        else:
            new = TanhNormal(out["loc"], out["scale"], low=-1.0, high=1.0)
        return mean_state_kl(reference, new, mask)

    return torch.autograd.functional.hessian(kl_of_flat, theta), reference  # [P, P]


@pytest.mark.parametrize(("distribution", "log_std"), VARIANTS)
def test_gaussian_fvp_equals_explicit_kl_hessian(distribution, log_std):
    """Both Fisher-vector products (Gauss-Newton, the default, and double backprop) equal
    the explicit Hessian of ``D1`` (float64, a tiny net, padded batch) times a vector."""
    actor, td, params, names = _setup(distribution, log_std, seed=1)
    H, reference = _explicit_kl_hessian(actor, td, params, names, distribution)
    assert H.abs().max() > 0
    kl, _ = policy_kl_functions(actor, td, td.get(MASK), reference)
    damping = 1e-2
    cases = 0
    for method in ("gauss_newton", "double_backprop"):
        fvp = kl.fisher_vector_product(params, damping=damping, method=method)
        for k in range(3):
            v = torch.randn(H.shape[0], generator=torch.Generator().manual_seed(k), dtype=H.dtype)
            expected = H @ v + damping * v
            assert (fvp(v) - expected).norm() / expected.norm() < 1e-9
            cases += 1
    assert cases == 6


def test_gaussian_fisher_blocks_are_the_kl_hessian_in_mean_and_log_std():
    """Per state: ``diag(1 / sigma^2)`` on the mean block, ``2`` on the log-std block."""
    loc = torch.randn(3, 2, dtype=torch.float64)
    log_scale = 0.4 * torch.randn(3, 2, dtype=torch.float64)
    reference = D.Independent(D.Normal(loc, log_scale.exp()), 1)
    z, fisher = gaussian_fisher_product(loc, log_scale)
    assert z.shape == (3, 4)
    for s in range(3):

        def kl(w, s=s):
            new = D.Independent(D.Normal(w[:2], w[2:].exp()), 1)
            p = D.Independent(D.Normal(loc[s], log_scale[s].exp()), 1)
            return D.kl_divergence(p, new)

        H = torch.autograd.functional.hessian(kl, z[s].clone())
        u = torch.randn(3, 4, dtype=torch.float64)
        torch.testing.assert_close(fisher(u)[s], H @ u[s])
    assert reference.batch_shape == (3,)


def test_gaussian_fvp_of_a_subsampled_hessian_uses_the_sliced_reference():
    actor, td, params, _ = _setup("normal", "state_independent", mu=9)
    with torch.no_grad():
        reference = detached_distribution(policy_distribution(actor, td))
    _, curvature = policy_kl_functions(actor, td, td.get(MASK), reference, hessian_subsample=3)
    assert curvature.mask.shape[0] == 3
    assert float(curvature().detach()) == 0.0  # the sliced reference is the same policy
    v = torch.randn(sum(p.numel() for p in params), dtype=torch.float64)
    expected = fisher_vector_product(curvature, params, damping=1e-3)(v)
    got = curvature.fisher_vector_product(params, damping=1e-3, method="gauss_newton")(v)
    assert (got - expected).norm() / expected.norm() < 1e-9


@pytest.mark.parametrize(("distribution", "log_std"), VARIANTS)
def test_scores_equal_per_trajectory_autograd_gradients(distribution, log_std):
    actor, td, params, _ = _setup(distribution, log_std, mu=6, T=7)
    U = trajectory_scores(actor, td)  # [mu, P]
    rows = []
    for i in range(td.shape[0]):
        one = td[i : i + 1]
        log_pr = trajectory_log_prob(policy_distribution(actor, one), one["action"], one[MASK])
        rows.append(flat_concat(torch.autograd.grad(log_pr.sum(), params)))
    expected = torch.stack(rows)
    assert expected.abs().max() > 0
    torch.testing.assert_close(U, expected, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("lmbda", [0.1, 1.0, 100.0])
@pytest.mark.parametrize("distribution", ["normal", "tanh_normal"])
def test_lem_gradient_at_theta_is_eq26_direction(lmbda, distribution):
    """As tests/objectives/test_lem_loss.py's categorical version."""
    actor = gaussian_actor(hidden=(8,), distribution=distribution, dtype=torch.float64)
    td = _double(gaussian_trajectories(mu=8, seed=2))
    td["next", "reward"] = 3.0 * td["next", "reward"]
    loss = LEMLoss(actor, lmbda=lmbda)
    loss.zero_grad()
    loss(td)["loss_lem"].backward()
    negative_grad = -torch.cat([p.grad.reshape(-1) for p in loss.parameters()])

    mask = td[MASK]
    w = lambertw(math.e * discounted_returns(td["next", "reward"], mask, 0.99) / lmbda)
    params = list(actor.parameters())
    direction = torch.zeros(sum(p.numel() for p in params), dtype=torch.float64)
    for i in range(td.shape[0]):  # eq. 26: sum_i grad log Pr(xi_i) (W_i - mean W)
        one = td[i : i + 1]
        logp = trajectory_log_prob(policy_distribution(actor, one), one["action"], one[MASK])
        direction += flat_concat(torch.autograd.grad(logp.sum(), params)) * (w[i] - w.mean())
    assert direction.norm() > 0
    torch.testing.assert_close(negative_grad, direction, rtol=1e-9, atol=1e-12)


def _kl_from(reference, actor, td):
    with torch.no_grad():
        return float(mean_state_kl(reference, policy_distribution(actor, td), td[MASK]))


@pytest.mark.parametrize("distribution", ["normal", "tanh_normal"])
def test_each_algorithm_updates_a_gaussian_policy_within_delta(distribution):
    cases = 0
    for seed in range(2):
        td = gaussian_trajectories(mu=12, T=9, seed=seed)
        td["next", "reward"] = td["next", "reward"] * torch.linspace(0.2, 3.0, 12)[:, None, None]
        for name in ("lem", "cbem", "trpo"):
            actor = gaussian_actor(hidden=(8,), seed=seed, distribution=distribution)
            before = [p.detach().clone() for p in actor.parameters()]
            with torch.no_grad():
                reference = detached_distribution(policy_distribution(actor, td))
            if name == "lem":
                loss = LEMLoss(actor, return_transform="shift")
                update = LEM(loss, torch.optim.Adam(loss.parameters(), lr=1e-2), delta=1e-2)
                delta = 1e-2
            elif name == "cbem":
                update, delta = CBEM(actor, delta=1e-3), 1e-3
            else:
                update, delta = TRPO(actor, delta=1e-2, value_hidden=(8,)), 1e-2
            out = update.step(td)
            assert bool(out["applied"]), (name, seed, out)
            kl = _kl_from(reference, actor, td)
            assert 0 < kl <= delta * (1 + 1e-4), (name, kl)
            assert math.isclose(float(out["kl"]), kl, rel_tol=1e-3)
            moved = [not torch.equal(b, p) for b, p in zip(before, actor.parameters(), strict=True)]
            assert all(moved), name  # the log-std moves too
            cases += 1
    assert cases == 6
