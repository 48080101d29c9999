"""Standard categorical actors are evaluated by calling their network directly, and the
LEM loss skips the parameter swap when the actor holds the loss's parameters: the same
losses, gradients and updates as TorchRL's ``get_dist`` path, bit for bit."""

import contextlib

import pytest
import torch
from tensordict import TensorDict, pad

import torchrl_em.functional.policy as policy_module
from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional.policy import _lean_categorical, policy_distribution
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import CBEM, LEM, ValueBaseline
from torchrl_em.optimizers.critic import make_value_network

MASK = ("collector", "mask")


def test_the_standard_actor_is_recognised_and_others_are_not():
    actor = make_actor(hidden=8)
    network, key = _lean_categorical(actor)
    assert network is actor.module[0].module and key == "observation"
    assert _lean_categorical(make_actor(hidden=8, probabilistic=False)) is None


def test_lean_distribution_equals_get_dist(monkeypatch):
    actor = make_actor(hidden=8)
    td = make_trajectories(mu=4, T=6, seed=1)
    lean = policy_distribution(actor, td)
    monkeypatch.setattr(policy_module, "LEAN_ACTORS", False)
    plain = policy_distribution(actor, td)
    assert torch.equal(lean.logits, plain.logits)


def test_the_swap_is_kept_when_the_actor_holds_other_parameters():
    torch.manual_seed(0)
    actor = make_actor(hidden=8)
    loss = LEMLoss(actor)
    assert isinstance(loss._actor_params(), contextlib.nullcontext)
    other = loss.actor_network_params.apply(lambda p: p.detach() * 0)
    with other.to_module(loss.actor_network):  # the actor now holds other tensors
        assert not isinstance(loss._actor_params(), contextlib.nullcontext)
        td = make_trajectories(mu=3, T=4)
        out = loss(td)  # evaluated with the loss's own parameters, not the zeros
    assert torch.isfinite(out["loss_lem"])


def _steps(build, td, monkeypatch):
    results = []
    for lean in (True, False):
        monkeypatch.setattr(policy_module, "LEAN_ACTORS", lean)
        update, modules = build()
        torch.manual_seed(7)
        out = update.step(td)
        results.append((out, [p.detach().clone() for m in modules for p in m.parameters()]))
    (a, pa), (b, pb) = results
    assert bool(a["applied"])
    assert torch.equal(a["kl"], b["kl"])
    for x, y in zip(pa, pb, strict=True):
        assert torch.equal(x, y)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_updates_are_the_same_through_the_lean_path(monkeypatch, dtype):
    td = make_trajectories(mu=8, T=20, seed=3, reward_scale=3.0)
    td = pad(td.apply(lambda x: x.to(dtype) if x.is_floating_point() else x), [0, 0, 0, 10])

    def lem():
        torch.manual_seed(0)
        actor = make_actor(hidden=8).to(dtype)
        critic = ValueBaseline(make_value_network(4, (8,)).to(dtype), epochs=2, minibatches=2)
        loss = LEMLoss(actor, credit="advantage", return_transform="rank")
        optimizer = torch.optim.Adam(loss.parameters(), lr=1e-2)
        update = LEM(loss, optimizer, critic=critic, delta=1e-2, epochs=2, minibatches=3)
        return update, (loss,)

    def lem_trajectory():
        torch.manual_seed(0)
        loss = LEMLoss(make_actor(hidden=8).to(dtype), return_transform="shift")
        update = LEM(loss, torch.optim.SGD(loss.parameters(), lr=1e-2), delta=1e-6, epochs=2)
        return update, (loss,)

    def cbem():
        torch.manual_seed(0)
        actor = make_actor(hidden=8).to(dtype)
        critic = ValueBaseline(make_value_network(4, (8,)).to(dtype), epochs=2)
        update = CBEM(actor, critic=critic, credit="gae", segment_length=4, delta=1e-2)
        return update, (actor,)

    for build in (lem, lem_trajectory, cbem):
        _steps(build, td, monkeypatch)


def test_flat_loss_and_gradient_are_the_same(monkeypatch):
    torch.manual_seed(0)
    loss = LEMLoss(make_actor(hidden=8).double(), credit="advantage")
    n = 30
    steps = TensorDict(
        {
            "observation": torch.randn(n, 4, dtype=torch.float64),
            "action": torch.randint(3, (n,)),
            "reference_log_prob": -torch.rand(n, dtype=torch.float64),
        },
        [n],
    )
    returns = torch.rand(n, dtype=torch.float64)
    results = []
    for lean in (True, False):
        monkeypatch.setattr(policy_module, "LEAN_ACTORS", lean)
        loss.zero_grad()
        out = loss(steps, lmbda=0.4, returns=returns)
        out["loss_lem"].backward()
        results.append((out["loss_lem"].detach(), [p.grad.clone() for p in loss.parameters()]))
    assert torch.equal(results[0][0], results[1][0])
    for x, y in zip(results[0][1], results[1][1], strict=True):
        assert torch.equal(x, y)
