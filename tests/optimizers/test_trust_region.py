"""The shared trust-region engine: CG, Fisher-vector products, step scale, line search."""

import math

import pytest
import torch
from torch import distributions as D

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import detached_distribution, mean_state_kl, policy_distribution
from torchrl_em.optimizers import (
    backtracking_line_search,
    conjugate_gradient,
    fisher_vector_product,
    flat_concat,
    trust_region_step,
)
from torchrl_em.optimizers.trust_region import (
    FVP_METHODS,
    PolicyStateKL,
    categorical_fisher_product,
    policy_kl_functions,
    state_fisher_product,
)

MASK = ("collector", "mask")


def _kl_setup(actor, td):
    """``D1(theta, .)`` with the reference fixed at the actor's current parameters."""
    mask = td.get(MASK)
    with torch.no_grad():
        reference = detached_distribution(policy_distribution(actor, td))

    def kl_fn():
        return mean_state_kl(reference, policy_distribution(actor, td), mask)

    return reference, kl_fn


def _independent_kl(ref_logits, actor, td) -> float:
    """Mean state KL computed by hand (not through ``mean_state_kl``)."""
    mask = td.get(MASK)
    with torch.no_grad():
        new_logits = actor(td.copy())["logits"]
        p = torch.softmax(ref_logits, -1)
        kl = (p * (torch.log_softmax(ref_logits, -1) - torch.log_softmax(new_logits, -1))).sum(-1)
    return (kl[mask].sum() / mask.sum()).item()


def _params(actor):
    return [p for p in actor.parameters() if p.requires_grad]


def _snapshot(actor):
    return [p.detach().clone() for p in actor.parameters()]


def _bitwise_equal(actor, snapshot) -> bool:
    return all(torch.equal(p, s) for p, s in zip(actor.parameters(), snapshot, strict=True))


# --------------------------------------------------------------------------- CG


def test_conjugate_gradient_solves_spd_system():
    g = torch.Generator().manual_seed(0)
    n = 30
    Q = torch.randn(n, n, generator=g, dtype=torch.float64)
    A = Q @ Q.T + n * torch.eye(n, dtype=torch.float64)
    b = torch.randn(n, generator=g, dtype=torch.float64)
    x, residual = conjugate_gradient(lambda v: A @ v, b, iterations=n, residual_tol=0.0)
    exact = torch.linalg.solve(A, b)
    assert (x - exact).norm() / exact.norm() < 1e-10
    assert residual.item() == pytest.approx((b - A @ x).norm().item(), abs=1e-9)


def test_conjugate_gradient_is_exact_in_rank_many_steps_and_respects_the_cap():
    # A with 3 distinct eigenvalues: CG is exact after 3 iterations, not after 1.
    g = torch.Generator().manual_seed(1)
    V, _ = torch.linalg.qr(torch.randn(12, 12, generator=g, dtype=torch.float64))
    eig = torch.tensor([1.0] * 4 + [5.0] * 4 + [20.0] * 4, dtype=torch.float64)
    A = V @ torch.diag(eig) @ V.T
    b = torch.randn(12, generator=g, dtype=torch.float64)
    calls = []

    def matvec(v):
        calls.append(1)
        return A @ v

    x1, r1 = conjugate_gradient(matvec, b, iterations=1, residual_tol=0.0)
    assert len(calls) == 1 and r1 > 1e-3
    x3, r3 = conjugate_gradient(matvec, b, iterations=3, residual_tol=0.0)
    assert r3 < 1e-10
    assert torch.allclose(x3, torch.linalg.solve(A, b), atol=1e-10)


def test_conjugate_gradient_stops_on_tolerance_and_on_non_positive_curvature():
    b = torch.ones(5, dtype=torch.float64)
    x, r = conjugate_gradient(lambda v: 2 * v, b, iterations=10)
    assert torch.allclose(x, b / 2) and r < 1e-12
    x, _ = conjugate_gradient(lambda v: torch.zeros_like(v), b, iterations=10)
    assert torch.equal(x, torch.zeros_like(b))  # no step along a direction without curvature
    with pytest.raises(ValueError):
        conjugate_gradient(lambda v: v, b, iterations=0)


# ------------------------------------------------------------------------- FVP


@pytest.mark.parametrize("damping", [0.0, 1e-2])
def test_fisher_vector_product_equals_explicit_kl_hessian(damping):
    torch.manual_seed(0)
    actor = make_actor(hidden=5).double()
    td = make_trajectories(mu=5, T=6, seed=3).apply(
        lambda x: x.double() if x.is_floating_point() else x
    )
    params = _params(actor)
    names = [n for n, p in actor.named_parameters() if p.requires_grad]
    shapes = [p.shape for p in params]
    theta = flat_concat([p.detach() for p in params])
    reference, kl_fn = _kl_setup(actor, td)
    mask = td.get(MASK)

    def kl_of_flat(flat):
        chunks = torch.split(flat, [s.numel() for s in shapes])
        p = {n: c.view(s) for n, c, s in zip(names, chunks, shapes, strict=True)}
        logits = torch.func.functional_call(actor, p, (td.copy(),))["logits"]
        return mean_state_kl(reference, D.Categorical(logits=logits), mask)

    H = torch.autograd.functional.hessian(kl_of_flat, theta)  # [P, P], explicit
    fvp = fisher_vector_product(kl_fn, params, damping=damping)
    for seed in range(3):
        v = torch.randn(
            theta.shape[0], generator=torch.Generator().manual_seed(seed), dtype=torch.float64
        )
        expected = H @ v + damping * v
        assert (fvp(v) - expected).norm() / expected.norm() < 1e-10


def _double(td):
    return td.apply(lambda x: x.double() if x.is_floating_point() else x)


@pytest.mark.parametrize("probabilistic", [True, False])
@pytest.mark.parametrize("damping", [0.0, 1e-2])
def test_gauss_newton_fvp_equals_double_backprop(probabilistic, damping):
    """J^T F J v (Gauss-Newton form) equals the double-backprop KL Hessian product."""
    cases = 0
    for seed in range(4):
        torch.manual_seed(seed)
        actor = make_actor(hidden=6, probabilistic=probabilistic).double()
        td = _double(make_trajectories(mu=6, T=8, seed=seed))  # padded, random lengths
        assert not td.get(MASK).all()
        params = _params(actor)
        reference, _ = _kl_setup(actor, td)
        kl, _ = policy_kl_functions(actor, td, td.get(MASK), reference)
        assert isinstance(kl, PolicyStateKL)
        plain = kl.fisher_vector_product(params, damping=damping, method="double_backprop")
        fast = kl.fisher_vector_product(params, damping=damping, method="gauss_newton")
        for k in range(3):
            v = torch.randn(
                sum(p.numel() for p in params),
                generator=torch.Generator().manual_seed(10 * seed + k),
                dtype=torch.float64,
            )
            expected = plain(v)
            assert (fast(v) - expected).norm() / expected.norm() < 1e-6
            cases += 1
    assert cases == 12


def test_gauss_newton_fvp_of_a_subsampled_hessian_matches():
    torch.manual_seed(0)
    actor = make_actor(hidden=6).double()
    td = _double(make_trajectories(mu=9, T=8, seed=2))
    params = _params(actor)
    reference, _ = _kl_setup(actor, td)
    _, curvature = policy_kl_functions(actor, td, td.get(MASK), reference, hessian_subsample=3)
    assert curvature.mask.shape[0] == 3
    v = torch.randn(sum(p.numel() for p in params), dtype=torch.float64)
    expected = curvature.fisher_vector_product(params, damping=1e-3, method="double_backprop")(v)
    got = curvature.fisher_vector_product(params, damping=1e-3, method="gauss_newton")(v)
    assert (got - expected).norm() / expected.norm() < 1e-6


def test_categorical_fisher_is_the_softmax_hessian():
    logits = torch.randn(5, 4, dtype=torch.float64)
    p = torch.softmax(logits, -1)
    product = categorical_fisher_product(logits)
    for s in range(5):
        H = torch.autograd.functional.hessian(
            lambda z, s=s: (p[s] * (p[s].log() - torch.log_softmax(z, -1))).sum(), logits[s]
        )
        u = torch.randn(5, 4, dtype=torch.float64)
        assert torch.allclose(product(u)[s], H @ u[s], atol=1e-12)
    with pytest.raises(TypeError, match="categorical"):
        state_fisher_product(D.Poisson(torch.ones(3)))


@pytest.mark.parametrize("seed", range(3))
def test_trust_region_step_is_the_same_with_either_fvp(seed):
    """Same update (to 1e-6) from the Gauss-Newton and the double-backprop products; the
    step scale uses CG's residual instead of an 11th product, checked against one."""
    results = {}
    for method in FVP_METHODS:
        torch.manual_seed(seed)
        actor = make_actor(hidden=8).double()
        td = _double(make_trajectories(mu=8, T=10, seed=seed))
        reference, _ = _kl_setup(actor, td)
        kl, _ = policy_kl_functions(actor, td, td.get(MASK), reference, fvp=method)
        g = torch.randn(
            sum(p.numel() for p in _params(actor)),
            generator=torch.Generator().manual_seed(seed),
            dtype=torch.float64,
        )
        out = trust_region_step(_params(actor), g, kl, delta=1e-3)
        assert out["applied"]
        results[method] = (flat_concat([p.detach() for p in actor.parameters()]), out)
    (a, out_a), (b, out_b) = results.values()
    assert (a - b).norm() / a.norm() < 1e-6
    assert out_a["step_scale"].item() == pytest.approx(out_b["step_scale"].item(), rel=1e-6)
    # Delta^T A Delta from CG's residual equals an explicit product.
    torch.manual_seed(seed)
    actor = make_actor(hidden=8).double()
    td = _double(make_trajectories(mu=8, T=10, seed=seed))
    reference, kl_fn = _kl_setup(actor, td)
    fvp = fisher_vector_product(kl_fn, _params(actor), damping=1e-3)
    x, _ = conjugate_gradient(fvp, g, iterations=10)
    shs_explicit = x.dot(fvp(x)).item()
    assert 2 * 1e-3 / shs_explicit == pytest.approx(out_a["step_scale"].item() ** 2, rel=1e-5)


def test_fvp_choice_is_validated():
    actor = make_actor()
    td = make_trajectories()
    reference, kl_fn = _kl_setup(actor, td)
    g = torch.ones(sum(p.numel() for p in _params(actor)))
    with pytest.raises(ValueError, match="fvp"):
        policy_kl_functions(actor, td, td.get(MASK), reference, fvp="exact")
    with pytest.raises(ValueError, match="PolicyStateKL"):
        trust_region_step(_params(actor), g, kl_fn, delta=1e-3, fvp="gauss_newton")
    with pytest.raises(ValueError, match="fvp"):
        trust_region_step(_params(actor), g, kl_fn, delta=1e-3, fvp="exact")


# ------------------------------------------------------------------ full step


def test_full_step_has_quadratic_model_kl_delta():
    """``beta = sqrt(2 delta / Delta^T A Delta)``: a small full step lands on ``D1 ~ delta``."""
    torch.manual_seed(0)
    actor = make_actor(hidden=8).double()
    td = make_trajectories(mu=8, T=10, seed=1).apply(
        lambda x: x.double() if x.is_floating_point() else x
    )
    reference, kl_fn = _kl_setup(actor, td)
    # A gradient in the range of A (a random one has parts along A's near-null space,
    # where CG with vanishing damping takes huge steps the quadratic model cannot see).
    w = torch.randn(sum(p.numel() for p in _params(actor)), dtype=torch.float64)
    g = fisher_vector_product(kl_fn, _params(actor), damping=0.0)(w)
    delta = 1e-7
    out = trust_region_step(
        _params(actor), g, kl_fn, delta=delta * 1.2, cg_iterations=200, cg_damping=1e-8
    )
    # Accept on the first try, at (1.2 delta) * (1 + O(sqrt(delta))) measured KL.
    assert out["accepted"] and out["backtracks"] == 0 and out["step_fraction"] == 1.0
    assert out["kl"].item() == pytest.approx(1.2 * delta, rel=0.02)
    assert out["cg_residual"] < 1e-3


def test_line_search_backtracks_by_the_factor_until_the_kl_fits():
    torch.manual_seed(0)
    actor = make_actor(hidden=8)
    params = _params(actor)
    theta = flat_concat([p.detach().clone() for p in params])
    delta = 1e-3
    step = torch.randn(theta.shape[0])
    step *= math.sqrt(4 * delta) / step.norm()  # a quadratic "KL" of 2 delta at alpha = 1

    def quadratic_kl():
        return 0.5 * (flat_concat(params) - theta).pow(2).sum()

    # alpha = 1: 2 delta; 0.8: 1.28 delta; 0.64: 0.82 delta -> two backtracks.
    out = backtracking_line_search(params, step, quadratic_kl, delta=delta)
    assert out["accepted"] and out["backtracks"] == 2
    assert out["step_fraction"].item() == pytest.approx(0.64)
    assert out["kl"].item() == pytest.approx(0.64**2 * 2 * delta, rel=1e-4)
    moved = flat_concat([p.detach() for p in params]) - theta
    assert torch.allclose(moved, 0.64 * step, atol=1e-6)
    # Factor 0.5 reaches 0.5^2 * 2 delta = 0.5 delta after one backtrack.
    with torch.no_grad():
        for p, s in zip(params, torch.split(theta, [p.numel() for p in params]), strict=True):
            p.copy_(s.view_as(p))
    out = backtracking_line_search(params, step, quadratic_kl, delta=delta, backtrack_factor=0.5)
    assert out["backtracks"] == 1 and out["step_fraction"] == 0.5


@pytest.mark.parametrize("seed", range(30))
def test_every_accepted_step_has_measured_kl_within_delta(seed):
    """Property test: random policies, batches, gradients, deltas and damping."""
    torch.manual_seed(seed)
    log10_delta = torch.empty(()).uniform_(-5, -0.5).item()
    weight_scale = torch.empty(()).uniform_(0.2, 4.0).item()
    damping = [0.0, 1e-3, 1e-1][seed % 3]
    actor = make_actor(hidden=int(torch.randint(2, 20, ()).item()))
    with torch.no_grad():
        for p in actor.parameters():
            p.mul_(weight_scale)
    td = make_trajectories(mu=int(torch.randint(2, 12, ()).item()), T=9, seed=seed)
    ref_logits = actor(td.copy())["logits"].detach()
    _, kl_fn = _kl_setup(actor, td)
    g = torch.randn(sum(p.numel() for p in _params(actor))) * 10 ** torch.empty(()).uniform_(-3, 3)
    delta = 10**log10_delta
    before = _snapshot(actor)
    out = trust_region_step(_params(actor), g, kl_fn, delta=delta, cg_damping=damping)
    assert all(torch.isfinite(p).all() for p in actor.parameters())
    if out["accepted"]:
        assert _independent_kl(ref_logits, actor, td) <= delta
        assert out["kl"].item() <= delta
    else:
        assert _bitwise_equal(actor, before)


# ------------------------------------------------------------- rejection, skip


def test_rejected_step_restores_parameters_bit_for_bit():
    torch.manual_seed(0)
    actor = make_actor(hidden=8)
    td = make_trajectories(seed=4)
    _, kl_fn = _kl_setup(actor, td)
    g = torch.randn(sum(p.numel() for p in _params(actor)))
    before = _snapshot(actor)

    # CG and the step scale see the true KL (built with gradients); the line search
    # (run without) measures it 1e8 times larger: no alpha >= 0.8^14 can satisfy delta.
    def inflated_kl():
        return kl_fn() * (1.0 if torch.is_grad_enabled() else 1e8)

    out = trust_region_step(_params(actor), g, inflated_kl, delta=1e-3)
    assert not out["accepted"] and not out["applied"] and not out["skipped"]
    assert out["backtracks"] == 15 and out["step_fraction"] == 0 and out["kl"] == 0
    assert _bitwise_equal(actor, before)


def test_line_search_requires_surrogate_improvement():
    torch.manual_seed(0)
    actor = make_actor(hidden=8)
    td = make_trajectories(seed=4)
    _, kl_fn = _kl_setup(actor, td)
    params = _params(actor)
    step = 1e-3 * torch.randn(sum(p.numel() for p in params))
    theta = flat_concat([p.detach().clone() for p in params])
    before = _snapshot(actor)

    def surrogate_decreasing_along_step():
        return -(flat_concat(params) - theta).dot(step)

    out = backtracking_line_search(
        params, step, kl_fn, delta=1.0, surrogate_fn=surrogate_decreasing_along_step
    )
    assert not out["accepted"] and _bitwise_equal(actor, before)
    out = backtracking_line_search(
        params, step, kl_fn, delta=1.0, surrogate_fn=lambda: -surrogate_decreasing_along_step()
    )
    assert out["accepted"] and out["surrogate_improvement"] > 0 and out["backtracks"] == 0


@pytest.mark.parametrize("bad", ["zero", "nan", "inf"])
def test_degenerate_gradient_is_skipped_and_parameters_untouched(bad):
    torch.manual_seed(0)
    actor = make_actor()
    td = make_trajectories()
    _, kl_fn = _kl_setup(actor, td)
    P = sum(p.numel() for p in _params(actor))
    g = torch.zeros(P)
    if bad != "zero":
        g[3] = float(bad)
    before = _snapshot(actor)
    out = trust_region_step(_params(actor), g, kl_fn, delta=1e-2)
    assert out["skipped"] and not out["accepted"] and not out["applied"]
    assert _bitwise_equal(actor, before)
    assert all(math.isfinite(v.item()) for k, v in out.items() if k in ("kl", "step_fraction"))


def test_zero_curvature_is_skipped_not_nan():
    """No KL curvature and no damping: CG gives 0 and ``Delta^T A Delta = 0``."""
    torch.manual_seed(0)
    actor = make_actor()
    params = _params(actor)
    before = _snapshot(actor)
    flat_kl = lambda: 0.0 * flat_concat(params).sum()  # noqa: E731
    out = trust_region_step(
        params, torch.ones(sum(p.numel() for p in params)), flat_kl, delta=1e-2, cg_damping=0.0
    )
    assert out["skipped"] and not out["applied"]
    assert _bitwise_equal(actor, before)


def test_argument_validation():
    actor = make_actor()
    params = _params(actor)
    step = torch.zeros(sum(p.numel() for p in params))
    for kwargs in (
        dict(delta=0.0),
        dict(delta=1e-2, backtrack_factor=1.0),
        dict(delta=1e-2, max_backtracks=0),
    ):
        with pytest.raises(ValueError):
            backtracking_line_search(params, step, lambda: torch.tensor(0.0), **kwargs)
    with pytest.raises(ValueError):
        fisher_vector_product(lambda: flat_concat(params).sum(), params, damping=-1.0)


def _packed_vs_padded(monkeypatch, build, td, dtype):
    """The same update stepped with the KL on the packed valid states and on the padded
    batch (``PACKED_STATES``): parameters and diagnostics bit for bit."""
    import torchrl_em.optimizers.trust_region as engine

    results = []
    for packed in (True, False):
        monkeypatch.setattr(engine, "PACKED_STATES", packed)
        update = build()
        torch.manual_seed(3)
        out = update.step(td)
        results.append((out, [p.detach().clone() for p in update.actor.parameters()]))
    (a, pa), (b, pb) = results
    assert bool(a["applied"])
    for key in ("kl", "accepted", "backtracks", "cg_residual", "step_scale"):
        assert torch.equal(a[key], b[key]), key
    for x, y in zip(pa, pb, strict=True):
        assert torch.equal(x, y)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("fvp", ["double_backprop", "gauss_newton"])
def test_packed_kl_gives_the_padded_updates_bit_for_bit(monkeypatch, dtype, fvp):
    from tensordict import pad

    from tests.conftest import make_actor, make_trajectories
    from torchrl_em.optimizers import CBEM, TRPO, ValueBaseline
    from torchrl_em.optimizers.critic import make_value_network

    td = make_trajectories(mu=12, T=40, seed=2, reward_scale=3.0)
    td = pad(td.apply(lambda x: x.to(dtype) if x.is_floating_point() else x), [0, 0, 0, 30])

    def cbem():
        torch.manual_seed(0)
        critic = ValueBaseline(make_value_network(4, (8,)).to(dtype), gamma=0.9, epochs=2)
        actor = make_actor(hidden=8).to(dtype)
        return CBEM(
            actor, critic=critic, credit="gae", segment_length=5, hessian_subsample=3, delta=1e-2
        )

    def trpo():
        torch.manual_seed(0)
        actor = make_actor(hidden=8).to(dtype)
        value = make_value_network(4, (8,)).to(dtype)
        return TRPO(actor, value_network=value, delta=1e-2, fvp=fvp)

    if fvp == "double_backprop":
        _packed_vs_padded(monkeypatch, cbem, td, dtype)
    _packed_vs_padded(monkeypatch, trpo, td, dtype)


@pytest.mark.parametrize("distribution", ["normal", "tanh_normal"])
def test_packed_kl_of_a_gaussian_policy_equals_the_padded_one(monkeypatch, distribution):
    import torchrl_em.optimizers.trust_region as engine
    from tests.functional.test_gaussian import gaussian_actor, gaussian_trajectories
    from torchrl_em.functional import detached_distribution, policy_distribution

    actor = gaussian_actor(hidden=(5,), seed=1, dtype=torch.float64, distribution=distribution)
    td = gaussian_trajectories(mu=5, T=6, seed=1)
    td = td.apply(lambda x: x.double() if x.is_floating_point() else x)
    mask = td.get(("collector", "mask"))
    assert not mask.all()
    with torch.no_grad():
        reference = detached_distribution(policy_distribution(actor, td))
        for p in actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    values = []
    for packed in (True, False):
        monkeypatch.setattr(engine, "PACKED_STATES", packed)
        values.append(engine.PolicyStateKL(actor, td, mask, reference)())
    assert values[0] > 0 and torch.equal(values[0], values[1])
