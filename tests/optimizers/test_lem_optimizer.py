import copy

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import mean_state_kl, policy_distribution
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import LEM


def _one_try_kl(actor, td, lmbda, lr):
    """KL of a single SGD step at ``lmbda`` from the current parameters (on a copy)."""
    clone = copy.deepcopy(actor)
    loss = LEMLoss(clone)
    opt = torch.optim.SGD(loss.parameters(), lr=lr)
    with torch.no_grad():
        ref = policy_distribution(clone, td)
        ref = type(ref)(logits=ref.logits.detach())
    loss(td, lmbda=lmbda)["loss_lem"].backward()
    opt.step()
    with torch.no_grad():
        return mean_state_kl(
            ref, policy_distribution(clone, td), td["collector", "mask"]
        ).item(), clone


def _setup():
    torch.manual_seed(0)
    actor = make_actor(hidden=16)
    td = make_trajectories(mu=10, T=12, seed=5, reward_scale=5.0)
    return actor, td


def test_lambda_search_stops_at_first_lambda_within_delta_and_restores_between_tries():
    actor, td = _setup()
    lr = 5.0
    kls = [_one_try_kl(actor, td, 10.0**k, lr)[0] for k in range(5)]
    assert kls == sorted(kls, reverse=True), "KL should shrink as lambda grows (SGD)"
    delta = (kls[1] + kls[2]) / 2  # lambda = 1 and 10 fail, 100 is the first to pass
    expected_params = list(_one_try_kl(actor, td, 100.0, lr)[1].parameters())

    loss = LEMLoss(actor)
    lem = LEM(loss, torch.optim.SGD(loss.parameters(), lr=lr), delta=delta)
    out = lem.step(td)
    assert out["tries"].item() == 3
    assert out["lambda"].item() == 100.0
    assert out["accepted"].item() and out["applied"].item()
    assert out["kl"].item() <= delta
    assert out["kl"].item() == pytest.approx(kls[2], rel=1e-4)
    # parameters equal ONE step at lambda = 100 from theta: the failed tries were undone
    for p, q in zip(actor.parameters(), expected_params, strict=True):
        torch.testing.assert_close(p, q)


def test_no_lambda_fits_keep_last_vs_reject():
    actor, td = _setup()
    theta = [p.detach().clone() for p in actor.parameters()]
    loss = LEMLoss(actor)
    lem = LEM(
        loss,
        torch.optim.SGD(loss.parameters(), lr=5.0),
        delta=1e-12,
        max_tries=3,
        on_failure="reject",
    )
    out = lem.step(td)
    assert out["tries"].item() == 3 and not out["accepted"].item() and not out["applied"].item()
    assert out["kl"].item() == 0.0
    for p, q in zip(actor.parameters(), theta, strict=True):
        assert torch.equal(p, q)

    lem.on_failure = "keep_last"
    out = lem.step(td)
    assert not out["accepted"].item() and out["applied"].item()
    assert out["lambda"].item() == 100.0
    assert out["kl"].item() > 1e-12
    assert any(not torch.equal(p, q) for p, q in zip(actor.parameters(), theta, strict=True))


def test_optimizer_state_is_restored_between_tries():
    actor, td = _setup()
    loss = LEMLoss(actor)
    optimizer = torch.optim.Adam(loss.parameters(), lr=0.5)
    lem = LEM(loss, optimizer, delta=1e-12, max_tries=4, on_failure="keep_last")
    lem.step(td)
    # four tries, each from a restored state: Adam has taken exactly one step
    steps = {int(state["step"]) for state in optimizer.state.values()}
    assert steps == {1}


def test_several_epochs_take_several_steps():
    actor, td = _setup()
    loss = LEMLoss(actor)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)
    out = LEM(loss, optimizer, delta=1.0, epochs=5).step(td)
    assert out["accepted"].item() and out["tries"].item() == 1
    assert {int(s["step"]) for s in optimizer.state.values()} == {5}


def test_diverging_update_is_rolled_back():
    actor, td = _setup()
    theta = [p.detach().clone() for p in actor.parameters()]
    loss = LEMLoss(actor)
    optimizer = torch.optim.SGD(loss.parameters(), lr=float("inf"))
    out = LEM(loss, optimizer, delta=1e-3, on_failure="keep_last").step(td)
    assert out["diverged"].item() and not out["applied"].item()
    for p, q in zip(actor.parameters(), theta, strict=True):
        assert torch.equal(p, q)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(delta=0.0), "delta"),
        (dict(delta=-1.0), "delta"),
        (dict(epochs=0), "epochs"),
        (dict(lambda_init=0.0), "lambda_init"),
        (dict(lambda_factor=1.0), "lambda_factor"),
        (dict(max_tries=0), "max_tries"),
        (dict(on_failure="retry"), "on_failure"),
    ],
)
def test_bad_settings_raise(kwargs, message):
    loss = LEMLoss(make_actor())
    with pytest.raises(ValueError, match=message):
        LEM(loss, torch.optim.Adam(loss.parameters()), **kwargs)
