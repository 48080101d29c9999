"""LEMLoss with per-step credit (beyond the paper): eq. 24-26 with one sample per step."""

import math

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import lambertw, policy_distribution
from torchrl_em.functional.policy import step_log_prob
from torchrl_em.functional.returns import discounted_returns, rewards_to_go
from torchrl_em.objectives import LEMLoss


def _per_step_direction(actor, td, values, lmbda):
    """sum_(i,t) grad log pi(a_t|s_t) (W_it - mean W), each step's gradient on its own."""
    mask = td["collector", "mask"]
    w = lambertw(math.e * values / lmbda)
    weights = w - w.mean()
    params = list(actor.parameters())
    direction = torch.zeros(sum(p.numel() for p in params), dtype=torch.float64)
    log_prob = step_log_prob(policy_distribution(actor, td), td["action"], mask)
    steps = mask.nonzero().tolist()
    assert len(steps) >= 20  # the property is exercised on many steps
    for k, (i, t) in enumerate(steps):
        grads = torch.autograd.grad(log_prob[i, t], params, retain_graph=True)
        direction += torch.cat([g.reshape(-1) for g in grads]).double() * weights[k]
    return direction


def _grad(loss_module, td, lmbda):
    loss_module.zero_grad()
    loss_module(td, lmbda=lmbda)["loss_lem"].backward()
    return torch.cat([p.grad.reshape(-1) for p in loss_module.parameters()]).double()


@pytest.mark.parametrize("lmbda", [0.3, 3.0, 300.0])
def test_reward_to_go_gradient_is_the_per_step_eq26(lmbda):
    torch.manual_seed(0)
    actor = make_actor()
    td = make_trajectories(mu=8, T=10, reward_scale=2.0, seed=3)
    mask = td["collector", "mask"]
    values = rewards_to_go(td["next", "reward"], mask, 0.9)[mask]
    got = -_grad(LEMLoss(actor, gamma=0.9, credit="reward_to_go"), td, lmbda)
    want = _per_step_direction(actor, td, values, lmbda)
    assert want.norm() > 0
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)


def test_advantage_credit_reads_the_advantage_entry():
    torch.manual_seed(1)
    actor = make_actor()
    td = make_trajectories(mu=8, T=10, seed=4)
    mask = td["collector", "mask"]
    advantage = torch.randn(mask.shape) * mask
    td["advantage"] = advantage.unsqueeze(-1)  # [mu, T, 1], as TorchRL's GAE writes it
    loss = LEMLoss(actor, credit="advantage", return_transform="shift")
    values = advantage[mask] - advantage[mask].min()
    got = -_grad(loss, td, 2.0)
    torch.testing.assert_close(
        got, _per_step_direction(actor, td, values, 2.0), rtol=1e-4, atol=1e-6
    )
    del td["advantage"]
    with pytest.raises(ValueError, match="no advantage entry"):
        loss(td)


def test_trajectory_credit_is_unchanged_and_first_reward_to_go_is_the_return():
    td = make_trajectories(mu=5, T=9, seed=7)
    mask = td["collector", "mask"]
    g = rewards_to_go(td["next", "reward"], mask, 0.95)
    torch.testing.assert_close(g[:, 0], discounted_returns(td["next", "reward"], mask, 0.95))
    assert (g[~mask] == 0).all()
    loss = LEMLoss(make_actor(), gamma=0.95)
    torch.testing.assert_close(
        loss.transformed_returns(td), discounted_returns(td["next", "reward"], mask, 0.95)
    )


def test_unknown_credit_raises():
    with pytest.raises(ValueError, match="credit must be one of"):
        LEMLoss(make_actor(), credit="per_step")


def test_per_step_credit_refuses_a_trajectory_return_fn_and_misshapen_advantages():
    with pytest.raises(ValueError, match="only with credit='trajectory'"):
        LEMLoss(make_actor(), credit="reward_to_go", return_fn=lambda r, m: r.sum(-1))
    td = make_trajectories(mu=4, T=5, seed=1)
    td["advantage"] = torch.zeros(4, 5, 2)  # two values per step
    with pytest.raises(ValueError, match="one value per step"):
        LEMLoss(make_actor(), credit="advantage").transformed_returns(td)
    assert "advantage" in LEMLoss(make_actor(), credit="advantage").in_keys


def test_a_flat_batch_of_valid_steps_gives_the_padded_batchs_loss_and_gradient():
    """LEMLoss on the valid steps as a flat [N] batch (LEM's minibatches) = on [mu, T]."""
    torch.manual_seed(0)
    actor = make_actor(hidden=16)
    td = make_trajectories(mu=6, T=9, seed=2, reward_scale=3.0)
    mask = td["collector", "mask"]
    assert 20 <= mask.sum() < mask.numel()  # padding present, many steps
    loss = LEMLoss(actor, credit="reward_to_go", return_transform="shift")
    with torch.no_grad():  # a reference policy other than the current one
        ref = step_log_prob(policy_distribution(actor, td), td["action"], mask) - 0.1
    td["reference_log_prob"] = ref
    returns = loss.transformed_returns(td)
    padded = loss(td, lmbda=2.0, returns=returns)
    grad_padded = _grad_of(loss, padded["loss_lem"])
    flat = td.select("observation", "action", "reference_log_prob")[mask]
    flat_out = loss(flat, lmbda=2.0, returns=returns)
    torch.testing.assert_close(flat_out["loss_lem"], padded["loss_lem"])
    torch.testing.assert_close(_grad_of(loss, flat_out["loss_lem"]), grad_padded)
    with pytest.raises(ValueError, match="needs returns="):
        loss(flat, lmbda=2.0)


def _grad_of(loss_module, value):
    loss_module.zero_grad()
    value.backward()
    return torch.cat([p.grad.reshape(-1) for p in loss_module.parameters()])
