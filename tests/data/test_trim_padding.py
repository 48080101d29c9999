"""``EpisodeRepository.sample`` cuts the batch to its longest episode (``trim_padding``):
every update must be the same on the cut batch as on the full one, bit for bit in float64."""

import pytest
import torch
from tensordict import TensorDict, pad

from tests.conftest import make_actor, make_trajectories
from torchrl_em.data import EpisodeRepository
from torchrl_em.data.episodes import trim_padding
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import CBEM, LEM, TRPO, ValueBaseline
from torchrl_em.optimizers.critic import make_value_network

MASK = ("collector", "mask")


def _padded(mu=6, T=9, extra=11, seed=0, dtype=torch.float64):
    """Ragged trajectories (the longest ``T``) padded by ``extra`` more invalid steps."""
    td = make_trajectories(mu=mu, T=T, seed=seed, reward_scale=3.0)
    td = td.apply(lambda x: x.to(dtype) if x.is_floating_point() else x)
    return pad(td, [0, 0, 0, extra])


def test_trim_padding_cuts_after_the_longest_episode():
    td = _padded(T=9, extra=11)
    assert td.shape == (6, 20)
    cut = trim_padding(td)
    assert cut.shape == (6, 9)
    assert torch.equal(cut[MASK], td[MASK][:, :9])
    assert torch.equal(cut["observation"], td["observation"][:, :9])
    assert cut["observation"].is_contiguous()
    assert trim_padding(cut) is cut  # nothing to cut: the same batch


def test_trim_padding_refuses_a_flat_batch():
    with pytest.raises(ValueError, match=r"\[mu, T\]"):
        trim_padding(TensorDict({MASK: torch.ones(3, dtype=torch.bool)}, [3]))


def test_repository_sample_is_trimmed_unless_told_not_to():
    td = _padded(mu=5, T=6, extra=14, seed=3)
    repository = EpisodeRepository(capacity=5, max_steps=20)
    repository.buffer.extend(td)
    assert repository.sample(5).shape == (5, 6)
    repository.trim = False
    assert repository.sample(5).shape == (5, 20)
    assert EpisodeRepository(5, 20, trim=False).trim is False


def _params(*modules):
    return [p.detach().clone() for m in modules for p in m.parameters()]


def _assert_same_step(build, td, *, keys=("kl", "accepted", "applied", "backtracks")):
    """Two copies of an update, stepped with the same seed on the full and the cut batch,
    end with the same parameters (policy and critic) and diagnostics, bit for bit."""
    full, cut = build(), build()
    results = []
    for update, batch in ((full, td), (cut, trim_padding(td))):
        torch.manual_seed(11)
        results.append(update.step(batch))
    a, b = results
    for key in keys:
        if key in a.keys():
            assert torch.equal(a[key], b[key]), key
    return full, cut, a, b


def _lem(dtype, **kwargs):
    torch.manual_seed(0)
    actor = make_actor(hidden=8).to(dtype)
    critic = ValueBaseline(
        make_value_network(4, (8,)).to(dtype),
        gamma=0.9,
        gae_lambda=0.95,
        lr=1e-2,
        epochs=3,
        minibatches=2,
    )
    loss = LEMLoss(actor, credit="advantage", return_transform="rank")
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-2)
    return LEM(loss, optimizer, critic=critic, **kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(delta=1e-2, epochs=2, minibatches=3, lambda_scale="returns", lambda_init=0.05),
        dict(delta=1e-6, epochs=2, minibatches=1),  # search, then backtracking
    ],
)
def test_lem_step_is_the_same_on_the_trimmed_batch(kwargs):
    td = _padded()
    full, cut, a, b = _assert_same_step(lambda: _lem(torch.float64, **kwargs), td)
    assert torch.equal(a["loss"], b["loss"]) and torch.equal(a["tries"], b["tries"])
    assert torch.equal(a["value_loss"], b["value_loss"])
    for x, y in zip(
        _params(full.loss_module, full.critic.value_network),
        _params(cut.loss_module, cut.critic.value_network),
        strict=True,
    ):
        assert torch.equal(x, y)
    assert bool(a["applied"])  # the comparison is about a real step


def test_lem_loss_and_gradient_are_the_same_on_the_trimmed_batch():
    td = _padded(seed=4)
    lem = _lem(torch.float64)
    advantage, _ = lem.critic.advantages(td, td[MASK])
    td.set("advantage", advantage)
    cut = trim_padding(td)
    advantage_cut, _ = lem.critic.advantages(cut, cut[MASK])
    assert torch.equal(advantage_cut, advantage[:, : cut.shape[1]])
    grads = []
    for batch in (td, cut):
        lem.loss_module.zero_grad()
        out = lem.loss_module(batch, lmbda=0.3)
        out["loss_lem"].backward()
        grads.append((out["loss_lem"].detach(), [p.grad.clone() for p in lem._params]))
    assert torch.equal(grads[0][0], grads[1][0])
    for x, y in zip(grads[0][1], grads[1][1], strict=True):
        assert torch.equal(x, y)


def _cbem(dtype, **kwargs):
    torch.manual_seed(0)
    actor = make_actor(hidden=8).to(dtype)
    critic = ValueBaseline(
        make_value_network(4, (8,)).to(dtype), gamma=0.9, gae_lambda=0.95, lr=1e-2, epochs=2
    )
    return CBEM(actor, critic=critic, gamma=0.9, **kwargs)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(credit="gae", segment_length=4, return_transform="rank", delta=1e-2),
        dict(credit="gae", segment_length=3, hessian_subsample=2, delta=1e-2),
        dict(credit="trajectory", delta=1e-2),
    ],
)
def test_cbem_step_is_the_same_on_the_trimmed_batch(kwargs):
    td = _padded(mu=8, seed=2)
    full, cut, a, b = _assert_same_step(
        lambda: _cbem(torch.float64, **kwargs),
        td,
        keys=("kl", "accepted", "backtracks", "grad_norm"),
    )
    assert bool(a["applied"])
    for x, y in zip(_params(full.actor), _params(cut.actor), strict=True):
        assert torch.equal(x, y)


def test_trpo_step_is_the_same_on_the_trimmed_batch():
    td = _padded(mu=8, seed=5)

    def build():
        torch.manual_seed(0)
        actor = make_actor(hidden=8).to(torch.float64)
        value_network = make_value_network(4, (8,)).to(torch.float64)
        return TRPO(actor, value_network=value_network, delta=1e-2)

    full, cut, a, b = _assert_same_step(build, td)
    assert torch.equal(a["value_loss"], b["value_loss"])
    for x, y in zip(
        _params(full.actor, full.value_network), _params(cut.actor, cut.value_network), strict=True
    ):
        assert torch.equal(x, y)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_long_padded_batches_give_the_same_updates_in_either_precision(dtype):
    """A [32, 1000] batch whose episodes end by step 300 (LunarLander's repository early
    on): the KL checks, the critic and the loss passes see the same floats in the same
    order on [32, 300], so even float32 steps agree bit for bit."""
    td = _padded(mu=32, T=300, extra=700, seed=1, dtype=dtype)
    builds = {
        "lem": lambda: _lem(dtype, delta=1e-7, epochs=1, minibatches=1),
        "cbem": lambda: _cbem(
            dtype, credit="gae", segment_length=25, hessian_subsample=4, delta=1e-2
        ),
    }
    for name, build in builds.items():
        full, cut, a, b = _assert_same_step(build, td)
        assert bool(a["applied"]), name
        modules = (lambda u: (u.loss_module,)) if name == "lem" else (lambda u: (u.actor,))
        for x, y in zip(_params(*modules(full)), _params(*modules(cut)), strict=True):
            assert torch.equal(x, y), name
