"""CBEM (Algorithm 1): the update on trajectory batches, and CartPole learning."""

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import discounted_returns, policy_distribution
from torchrl_em.optimizers import CBEM, bayesian_quadrature_gradient, trajectory_scores
from torchrl_em.training import preset, train

MASK = ("collector", "mask")
DIAGNOSTICS = {"kl", "accepted", "applied", "backtracks", "step_fraction", "cg_residual", "skipped"}


def _snapshot(actor):
    return [p.detach().clone() for p in actor.parameters()]


def _bitwise_equal(actor, snapshot):
    return all(torch.equal(p, s) for p, s in zip(actor.parameters(), snapshot, strict=True))


def _kl(ref_logits, actor, td):
    mask = td[MASK]
    with torch.no_grad():
        new = torch.log_softmax(policy_distribution(actor, td).logits, -1)
        p = torch.softmax(ref_logits, -1)
        kl = (p * (torch.log_softmax(ref_logits, -1) - new)).sum(-1)
    return (kl[mask].sum() / mask.sum()).item()


@pytest.mark.parametrize("probabilistic", [True, False])
def test_step_returns_diagnostics_and_respects_delta(probabilistic):
    torch.manual_seed(0)
    actor = make_actor(hidden=16, probabilistic=probabilistic)
    td = make_trajectories(mu=10, T=12, seed=1, reward_scale=2.0)
    ref_logits = policy_distribution(actor, td).logits.detach()
    before = _snapshot(actor)
    out = CBEM(actor, delta=1e-3).step(td)
    assert out.batch_size == torch.Size([])
    assert DIAGNOSTICS <= set(out.keys())
    assert out["accepted"] and out["applied"] and not out["skipped"]
    assert not _bitwise_equal(actor, before)
    measured = _kl(ref_logits, actor, td)
    assert measured <= 1e-3 and measured == pytest.approx(out["kl"].item(), rel=1e-4)
    assert measured > 1e-3 * 0.8**15  # it moved by a step of the trust region's size


@pytest.mark.parametrize("seed", range(12))
def test_accepted_steps_have_measured_kl_within_delta(seed):
    """Property test over random policies, batches, deltas, kernels and subsampling."""
    torch.manual_seed(seed)
    actor = make_actor(hidden=int(torch.randint(3, 24, ()).item()))
    with torch.no_grad():
        for p in actor.parameters():
            p.mul_(torch.empty(()).uniform_(0.3, 3.0))
    td = make_trajectories(
        mu=int(torch.randint(2, 16, ()).item()), T=10, seed=100 + seed, reward_scale=5.0
    )
    delta = 10 ** torch.empty(()).uniform_(-5, -1).item()
    kernel = ["fisher", "identity"][seed % 2]
    ref_logits = policy_distribution(actor, td).logits.detach()
    before = _snapshot(actor)
    # hessian_subsample > 1: CG sees part of the batch, the constraint must still hold.
    out = CBEM(actor, delta=delta, kernel=kernel, hessian_subsample=1 + seed % 3).step(td)
    if out["accepted"]:
        assert _kl(ref_logits, actor, td) <= delta
    else:
        assert _bitwise_equal(actor, before)


def test_step_follows_the_bayesian_gradient():
    """The step is the CG solution of A Delta = g: to first order it increases g^T theta."""
    torch.manual_seed(0)
    actor = make_actor(hidden=16)
    td = make_trajectories(mu=10, T=12, seed=2, reward_scale=2.0)
    returns = discounted_returns(td["next", "reward"], td[MASK], 0.99)
    g = bayesian_quadrature_gradient(trajectory_scores(actor, td), returns)
    theta = torch.cat([p.detach().reshape(-1) for p in actor.parameters()])
    CBEM(actor, delta=1e-4).step(td)
    moved = torch.cat([p.detach().reshape(-1) for p in actor.parameters()]) - theta
    assert torch.dot(moved, g) > 0


def test_equal_returns_batch_is_skipped_without_touching_parameters():
    torch.manual_seed(0)
    actor = make_actor()
    td = make_trajectories(mu=6, T=5)
    td[MASK] = torch.ones(6, 5, dtype=torch.bool)  # every episode lasts T steps ...
    td["next", "reward"] = torch.ones(6, 5, 1)  # ... with reward 1: Y = 0 (CartPole at 200)
    before = _snapshot(actor)
    out = CBEM(actor).step(td)
    assert out["skipped"] and not out["accepted"] and not out["applied"]
    assert out["kl"] == 0
    assert _bitwise_equal(actor, before)


def test_return_fn_is_pluggable():
    torch.manual_seed(0)
    actor = make_actor(hidden=8)
    td = make_trajectories(mu=8, T=6, seed=3)
    calls = []

    def last_reward(reward, mask):
        calls.append(reward.shape)
        return (reward * mask).flip(-1).max(-1).values

    cbem = CBEM(actor, return_fn=last_reward)
    out = cbem.step(td)
    assert calls == [torch.Size([8, 6])] and out["accepted"]
    # A return_fn that makes every return equal makes the batch degenerate.
    out = CBEM(actor, return_fn=lambda r, m: torch.zeros(r.shape[0])).step(td)
    assert out["skipped"]


def test_argument_validation():
    actor = make_actor()
    for kwargs in (
        dict(delta=0.0),
        dict(delta=float("inf")),
        dict(kernel="rbf"),
        dict(noise=0.0),
        dict(cg_iterations=0),
        dict(backtrack_factor=1.5),
        dict(max_backtracks=0),
    ):
        with pytest.raises(ValueError):
            CBEM(actor, **kwargs)


def test_preset_builds_cbem_with_the_paper_delta():
    from torchrl_em.envs import make_env
    from torchrl_em.training.algorithms import build_algorithm

    config = preset("cbem", "cartpole")
    assert config.cbem.delta == 1e-4 and config.mu == 20
    algo = build_algorithm(config, make_env("cartpole", num_envs=1))
    assert isinstance(algo.update, CBEM) and algo.update.delta == 1e-4


@pytest.mark.learning
def test_cbem_solves_cartpole_with_the_paper_settings():
    """Table I (delta 1e-4, mu 20, b 800, 32x32): avg100 >= 195 within 200 iterations."""
    config = preset("cbem", "cartpole", seed=0)
    assert config.iterations == 200
    result = train(config, progress=False, stop_when_solved=True)
    assert result.solved_at is not None
    assert result.solved_at["iteration"] <= 200
    rows = [r for r in result.rows if r.get("applied") is not None]
    assert all(r["kl"] <= 1e-4 for r in rows)
