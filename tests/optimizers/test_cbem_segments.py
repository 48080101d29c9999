"""CBEM's beyond-the-paper credit="gae": the quadrature over segments valued by GAE."""

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import policy_distribution
from torchrl_em.optimizers import CBEM, ValueBaseline, bayesian_quadrature, trajectory_scores
from torchrl_em.optimizers.critic import make_value_network

MASK = ("collector", "mask")


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _cbem(actor, **kwargs):
    torch.manual_seed(5)
    critic = ValueBaseline(make_value_network(4, (16,)), gamma=0.9, gae_lambda=0.95, lr=1e-2)
    return CBEM(actor, credit="gae", critic=critic, gamma=0.9, **kwargs)


def test_one_step_segments_with_the_identity_kernel_give_the_per_step_gradient():
    """L = 1, C = I: g = sum_t grad log pi(a_t|s_t) (A_t - mean A), the Monte-Carlo
    policy gradient with GAE advantages (TRPO's surrogate gradient up to the mean)."""
    torch.manual_seed(0)
    actor = make_actor(hidden=8)
    td = make_trajectories(mu=6, T=9, seed=2)
    mask = td[MASK]
    cbem = _cbem(actor, segment_length=1, kernel="identity")
    samples, values, _, value_target = cbem.quadrature_samples(td, mask)
    assert samples.shape[0] == int(mask.sum()) >= 20 and value_target is not None
    advantage, _ = cbem.critic.advantages(td, mask)
    assert torch.allclose(values, advantage[mask])  # segment k is the k-th valid step
    U = trajectory_scores(actor, samples, mask_key=MASK)
    g = bayesian_quadrature(U, values, kernel="identity").gradient

    params = [p for p in actor.parameters() if p.requires_grad]
    log_prob = policy_distribution(actor, td).log_prob(td["action"])
    centred = advantage - advantage[mask].mean()
    surrogate = (log_prob * centred)[mask].sum()
    expected = torch.cat([x.reshape(-1) for x in torch.autograd.grad(surrogate, params)])
    assert torch.allclose(g, expected, atol=1e-5, rtol=1e-4)


def test_segments_as_long_as_the_batch_are_its_trajectories():
    torch.manual_seed(0)
    actor = make_actor(hidden=8)
    td = make_trajectories(mu=5, T=7, seed=1)
    cbem = _cbem(actor, segment_length=7)
    samples, values, _, _ = cbem.quadrature_samples(td, td[MASK])
    advantage, _ = cbem.critic.advantages(td, td[MASK])
    assert torch.equal(samples["observation"], td["observation"])
    assert torch.allclose(values, advantage[:, 0])


def test_ranks_replace_the_values():
    torch.manual_seed(0)
    actor = make_actor(hidden=8)
    td = make_trajectories(mu=8, T=9, seed=4)
    plain = _cbem(actor, segment_length=2).quadrature_samples(td, td[MASK])[1]
    ranked = _cbem(actor, segment_length=2, return_transform="rank").quadrature_samples(
        td, td[MASK]
    )[1]
    assert ranked.numel() >= 20
    assert ranked.min() == 0 and ranked.max() == 1
    assert torch.equal(torch.argsort(ranked), torch.argsort(plain))  # no ties here


def test_step_bounds_the_kl_and_fits_the_critic():
    torch.manual_seed(0)
    actor = make_actor(hidden=16)
    td = make_trajectories(mu=10, T=12, seed=1, reward_scale=2.0)
    cbem = _cbem(actor, delta=1e-3, segment_length=4, return_transform="rank")
    before_policy = [p.detach().clone() for p in actor.parameters()]
    out = cbem.step(td)  # builds nothing: the critic was given
    critic_before = [p.detach().clone() for p in cbem.critic.value_network.parameters()]
    out = cbem.step(td)
    assert out["accepted"] and not out["skipped"]
    assert 0 < out["kl"].item() <= 1e-3
    assert out["segments"].item() == int(((td[MASK].sum(1) + 3) // 4).sum())
    assert torch.isfinite(out["value_loss"])
    assert any(
        not torch.equal(p, q) for p, q in zip(actor.parameters(), before_policy, strict=True)
    )
    after = list(cbem.critic.value_network.parameters())
    assert any(not torch.equal(p, q) for p, q in zip(after, critic_before, strict=True))


def test_float32_gram_takes_the_same_step():
    """``gram_precision="float32"`` on many segments: the same step up to float32 rounding."""
    td = make_trajectories(mu=10, T=40, seed=2, reward_scale=2.0)
    steps = []
    for precision in ("float64", "float32"):
        torch.manual_seed(0)
        actor = make_actor(hidden=32)
        cbem = _cbem(actor, delta=1e-3, segment_length=2, gram_precision=precision)
        out = cbem.step(td)
        assert out["accepted"] and out["segments"].item() > 100
        steps.append(torch.cat([p.detach().flatten() for p in actor.parameters()]))
    assert cbem.gram_precision == "float32"
    torch.testing.assert_close(steps[1], steps[0], rtol=0, atol=1e-5)


def test_state_dict_carries_the_critic():
    torch.manual_seed(0)
    td = make_trajectories(mu=6, T=8, seed=3)
    first = _cbem(make_actor(hidden=8), segment_length=3)
    first.step(td)
    state = first.state_dict()
    assert set(state) == {"value_network", "value_optimizer"}
    second = _cbem(make_actor(hidden=8), segment_length=3)
    second.load_state_dict(state)
    for p, q in zip(
        first.critic.value_network.parameters(),
        second.critic.value_network.parameters(),
        strict=True,
    ):
        assert torch.equal(p, q)
    assert CBEM(make_actor()).state_dict() == {}
    with pytest.raises(RuntimeError, match="credit='trajectory'"):
        CBEM(make_actor()).load_state_dict(state)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(credit="steps"), "credit must be one of"),
        (dict(credit="gae"), "needs a critic"),
        (dict(segment_length=0), "segment_length must be an integer >= 1"),
        (dict(segment_length=2.5), "segment_length must be an integer >= 1"),
        (dict(return_transform="shift"), "return_transform must be one of"),
        (dict(gram_precision="half"), "gram_precision must be one of"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CBEM(make_actor(), **kwargs)


def test_a_return_function_needs_trajectory_credit():
    critic = ValueBaseline(make_value_network(4, (8,)))
    with pytest.raises(ValueError, match="return_fn sets whole-trajectory returns"):
        CBEM(make_actor(), credit="gae", critic=critic, return_fn=lambda r, m: r.sum(-1))
