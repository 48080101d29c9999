import math

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import (
    discounted_returns,
    lambertw,
    policy_distribution,
    trajectory_log_prob,
)
from torchrl_em.objectives import LEMLoss, lem_target


def _grad(loss_module, td, **kwargs):
    loss_module.zero_grad()
    loss_module(td, **kwargs)["loss_lem"].backward()
    return torch.cat([p.grad.reshape(-1) for p in loss_module.parameters()])


def _eq26_direction(actor, td, lmbda, gamma=0.99):
    """sum_i grad log Pr(xi_i) (W_i - mean W), each trajectory's gradient taken on its own."""
    mask = td["collector", "mask"]
    returns = discounted_returns(td["next", "reward"], mask, gamma)
    w = lambertw(math.e * returns / lmbda)
    params = list(actor.parameters())
    direction = torch.zeros(sum(p.numel() for p in params))
    for i in range(td.shape[0]):
        one = td[i : i + 1]
        logp = trajectory_log_prob(
            policy_distribution(actor, one), one["action"], one["collector", "mask"]
        )
        grads = torch.autograd.grad(logp.sum(), params)
        direction += torch.cat([g.reshape(-1) for g in grads]) * (w[i] - w.mean())
    return direction


@pytest.mark.parametrize("lmbda", [0.1, 1.0, 100.0])
def test_gradient_at_theta_is_eq26_direction(lmbda):
    torch.manual_seed(0)
    actor = make_actor()
    td = make_trajectories(mu=8, reward_scale=3.0, seed=2)
    loss = LEMLoss(actor, lmbda=lmbda)
    negative_grad = -_grad(loss, td)
    direction = _eq26_direction(actor, td, lmbda)
    cosine = torch.nn.functional.cosine_similarity(negative_grad, direction, dim=0)
    assert cosine > 0.9999
    # and the scale is exactly eq. 26's sum (the loss is eq. 24 halved)
    torch.testing.assert_close(negative_grad, direction, rtol=1e-4, atol=1e-6)


def test_loss_matches_eq24_explicitly():
    torch.manual_seed(1)
    actor = make_actor()
    td = make_trajectories(mu=5, seed=3)
    td["reference_log_prob"] = torch.randn(td.shape) * td["collector", "mask"]
    out = LEMLoss(actor, lmbda=2.0, gamma=0.9)(td)
    mask = td["collector", "mask"]
    d = trajectory_log_prob(policy_distribution(actor, td), td["action"], mask) - td[
        "reference_log_prob"
    ].sum(-1)
    returns = discounted_returns(td["next", "reward"], mask, 0.9)
    c = torch.log(returns / lambertw(math.e * returns / 2.0)) - math.log(
        2.0
    )  # eq. 23-24 as written
    psi = (d - c).mean()
    torch.testing.assert_close(out["loss_lem"], 0.5 * ((d - c - psi) ** 2).sum())
    torch.testing.assert_close(out["psi"], psi.detach())
    assert out.batch_size == torch.Size([])
    assert not out["psi"].requires_grad


def test_target_is_finite_at_zero_return_and_branch_point():
    lmbda = 3.0
    returns = torch.tensor([0.0, -lmbda / math.e**2, 5.0], dtype=torch.float64)
    target = lem_target(returns, lmbda)
    assert torch.isfinite(target).all()
    torch.testing.assert_close(target[:2], torch.tensor([-1.0, -2.0], dtype=torch.float64))


def test_negative_returns_raise_naming_the_minimum():
    actor = make_actor()
    td = make_trajectories(seed=4)
    td["next", "reward"] = td["next", "reward"] - 5.0 * td["collector", "mask"][..., None]
    with pytest.raises(ValueError, match="minimum return of -") as info:
        LEMLoss(actor)(td)
    assert "return_transform" in str(info.value)


@pytest.mark.parametrize("transform", ["shift", "minmax", lambda r: r - r.min() + 1])
def test_return_transform_handles_negative_returns(transform):
    actor = make_actor()
    td = make_trajectories(seed=4)
    td["next", "reward"] = td["next", "reward"] - 5.0 * td["collector", "mask"][..., None]
    out = LEMLoss(actor, return_transform=transform)(td)
    assert torch.isfinite(out["loss_lem"])


def test_non_finite_rewards_raise():
    td = make_trajectories()
    td["next", "reward"][0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        LEMLoss(make_actor())(td)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("inf"), float("nan")])
def test_bad_lambda_raises(bad):
    with pytest.raises(ValueError, match="lambda"):
        LEMLoss(make_actor(), lmbda=bad)
    loss = LEMLoss(make_actor())
    with pytest.raises(ValueError, match="lambda"):
        loss(make_trajectories(), lmbda=bad)


def test_lambda_per_call_overrides_attribute():
    torch.manual_seed(0)
    loss = LEMLoss(make_actor(), lmbda=1.0)
    td = make_trajectories(reward_scale=2.0)
    assert loss(td, lmbda=50.0)["lambda"].item() == 50.0
    assert loss(td)["lambda"].item() == 1.0
    loss.lmbda = 7.0
    assert loss(td)["lambda"].item() == 7.0


def test_precomputed_returns_are_used():
    loss = LEMLoss(make_actor())
    td = make_trajectories(mu=4)
    td_returns = td.clone()
    td_returns["trajectory_return"] = torch.tensor([0.0, 1.0, 2.0, 3.0])[:, None].expand(td.shape)
    assert loss(td_returns)["return_mean"].item() == pytest.approx(1.5)
    assert loss(td)["return_mean"].item() != pytest.approx(1.5)


def test_custom_return_fn():
    loss = LEMLoss(make_actor(), return_fn=lambda reward, mask: (reward * mask).max(-1).values)
    td = make_trajectories()
    expected = (td["next", "reward"].squeeze(-1) * td["collector", "mask"]).max(-1).values.mean()
    torch.testing.assert_close(loss(td)["return_mean"], expected)


def test_set_keys_renames_inputs():
    torch.manual_seed(0)
    actor = make_actor()
    td = make_trajectories()
    renamed = td.clone().rename_key_("action", "act")
    renamed.rename_key_(("collector", "mask"), "valid")
    renamed.rename_key_(("next", "reward"), "rew")
    loss = LEMLoss(actor)
    loss.set_keys(action="act", mask="valid", reward="rew")
    torch.testing.assert_close(loss(renamed)["loss_lem"], LEMLoss(actor)(td)["loss_lem"])


def test_unknown_key_raises():
    with pytest.raises(ValueError):
        LEMLoss(make_actor()).set_keys(not_a_key="x")


def test_default_keys():
    keys = LEMLoss(make_actor()).tensor_keys
    assert keys.action == "action"
    assert keys.mask == ("collector", "mask")
    assert keys.reward == ("next", "reward")
    assert keys.reference_log_prob == "reference_log_prob"


def test_plain_tensordict_module_actor_gives_same_loss():
    torch.manual_seed(0)
    probabilistic = make_actor()
    plain = probabilistic.module[0]
    td = make_trajectories(reward_scale=2.0)
    td["reference_log_prob"] = torch.zeros(td.shape)
    torch.testing.assert_close(
        LEMLoss(plain)(td)["loss_lem"], LEMLoss(probabilistic)(td)["loss_lem"]
    )


def test_gradients_reach_only_actor_parameters(actor, trajectories):
    loss = LEMLoss(actor)
    trajectories["reference_log_prob"] = torch.zeros(trajectories.shape)
    loss(trajectories)["loss_lem"].backward()
    grads = [p.grad for p in loss.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)
    # the loss updates the very parameters the collector's policy uses
    assert {id(p) for p in loss.parameters()} == {id(p) for p in actor.parameters()}


def test_bad_batches_raise():
    loss = LEMLoss(make_actor())
    with pytest.raises(ValueError, match=r"\[mu, T\]"):
        loss(make_trajectories()[0])
    with pytest.raises(ValueError, match="at least 2"):
        loss(make_trajectories()[:1])
    td = make_trajectories()
    td["collector", "mask"][1] = False
    with pytest.raises(ValueError, match="no valid step"):
        loss(td)


def test_unknown_return_transform_raises():
    with pytest.raises(ValueError, match="return_transform"):
        LEMLoss(make_actor(), return_transform="log")


def test_unsupported_actor_is_rejected():
    # Gaussian policies are supported (tests/functional/test_gaussian.py); a Laplace is not.
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import ProbabilisticActor

    net = torch.nn.Sequential(torch.nn.Linear(4, 2), NormalParamExtractor())
    actor = ProbabilisticActor(
        TensorDictModule(net, ["observation"], ["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=torch.distributions.Laplace,
    )
    td = make_trajectories()
    td["action"] = torch.zeros(*td.shape, 1)
    with pytest.raises(TypeError, match="do not support a Laplace"):
        LEMLoss(actor)(td)
