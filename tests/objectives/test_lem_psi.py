"""LEMLoss(psi="baseline") (beyond the paper): eq. 25's normaliser anchored at the target
of a zero advantage, ``Psi = -c(0)``, instead of the batch's mean residual."""

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import policy_distribution
from torchrl_em.functional.policy import step_log_prob
from torchrl_em.objectives import LEMLoss
from torchrl_em.objectives.lem import lem_target
from torchrl_em.optimizers import LEM, ValueBaseline, make_value_network
from torchrl_em.training.config import LEMConfig


def _with_advantage(seed=0, mu=8, T=10, zero_every=3):
    td = make_trajectories(mu=mu, T=T, seed=seed)
    mask = td["collector", "mask"]
    g = torch.Generator().manual_seed(seed + 100)
    advantage = torch.randn(mask.shape, generator=g) * 3.0
    advantage.view(-1)[::zero_every] = 0.0  # steps the critic predicts exactly
    td["advantage"] = (advantage * mask).unsqueeze(-1)
    return td, mask


def test_baseline_is_the_transformed_zero_and_the_weights_are_targets_minus_its_target():
    td, mask = _with_advantage()
    loss = LEMLoss(make_actor(), credit="advantage", return_transform="shift", psi="baseline")
    returns, baseline = loss.transformed_returns_and_baseline(td)
    raw = td["advantage"].squeeze(-1)[mask]
    assert raw.min() < 0 < raw.max()
    torch.testing.assert_close(returns, raw - raw.min())  # the batch's shift, unchanged
    torch.testing.assert_close(baseline, -raw.min())  # where A = 0 lands
    weights = LEMLoss.modified_rewards(returns, 0.5, baseline)
    torch.testing.assert_close(weights, lem_target(returns, 0.5) - lem_target(-raw.min(), 0.5))
    zero = raw == 0
    assert int(zero.sum()) >= 10  # the property is exercised on many steps
    assert weights[zero].abs().max() < 1e-6  # a zero advantage carries no weight
    # the paper's mean normaliser gives those same steps a weight of c(0) - mean c != 0
    plain = LEMLoss.modified_rewards(returns, 0.5)
    assert plain[zero].abs().min() > 1e-3


def test_all_positive_advantages_shift_with_the_zero_in_the_batch():
    td, mask = _with_advantage(seed=1)
    td["advantage"] = td["advantage"].abs() + 1.0 * mask.unsqueeze(-1)
    loss = LEMLoss(make_actor(), credit="advantage", return_transform="shift", psi="baseline")
    returns, baseline = loss.transformed_returns_and_baseline(td)
    raw = td["advantage"].squeeze(-1)[mask]
    assert raw.min() > 0
    torch.testing.assert_close(returns, raw)  # min(A, 0) = 0: no shift
    assert baseline.item() == 0.0


@pytest.mark.parametrize("flat", [False, True])
def test_gradient_at_theta_is_minus_sum_of_weights_times_scores(flat):
    """At theta' = theta the loss's gradient is -sum_t (c_t - c(0)) grad log pi(a_t|s_t)."""
    torch.manual_seed(0)
    actor = make_actor()
    td, mask = _with_advantage(seed=2)
    loss = LEMLoss(actor, credit="advantage", return_transform="shift", psi="baseline")
    returns, baseline = loss.transformed_returns_and_baseline(td)
    lmbda = 0.7
    loss.zero_grad()
    if flat:
        steps = td.select("observation", "action")[mask]
        out = loss(steps, lmbda=lmbda, returns=returns, baseline=baseline)
    else:
        out = loss(td, lmbda=lmbda)
    out["loss_lem"].backward()
    got = torch.cat([p.grad.reshape(-1) for p in loss.parameters()])
    torch.testing.assert_close(out["psi"], -lem_target(baseline.reshape(1), lmbda)[0])

    weights = LEMLoss.modified_rewards(returns, lmbda, baseline)
    log_prob = step_log_prob(policy_distribution(actor, td), td["action"], mask)[mask]
    expected = torch.autograd.grad(-(weights.detach() * log_prob).sum(), list(actor.parameters()))
    torch.testing.assert_close(got, torch.cat([g.reshape(-1) for g in expected]))
    assert got.norm() > 1e-4


def test_lem_with_baseline_psi_shared_first_step_and_minibatches_keep_delta():
    """The one-pass first step (eq. 26 with the anchored weights) equals the loss pass, and
    updates with minibatches and a critic keep the KL bound."""
    results = []
    for shared in (True, False):
        torch.manual_seed(0)
        actor = make_actor(hidden=16).double()
        td = make_trajectories(mu=8, T=10, seed=3, reward_scale=5.0)
        for key in ("observation", ("next", "observation"), ("next", "reward")):
            td[key] = td[key].double()
        loss = LEMLoss(actor, credit="advantage", return_transform="shift", psi="baseline")
        critic = ValueBaseline(make_value_network(4, (16,)).double(), lr=1e-2)
        lem = LEM(
            loss,
            torch.optim.Adam(loss.parameters(), lr=0.05),
            delta=1e-3,
            shared_gradient=shared,
            critic=critic,
        )
        outs = [lem.step(td) for _ in range(3)]
        results.append((outs, [p.detach().clone() for p in actor.parameters()]))
    (outs_a, params_a), (outs_b, params_b) = results
    assert sum(o["tries"].item() for o in outs_a) >= 4  # several lambdas were tried
    for a, b in zip(outs_a, outs_b, strict=True):
        assert a["lambda"].item() == b["lambda"].item()
    for p, q in zip(params_a, params_b, strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)

    torch.manual_seed(1)
    actor = make_actor(hidden=16)
    td = make_trajectories(mu=10, T=12, seed=4, reward_scale=5.0)
    loss = LEMLoss(actor, credit="advantage", return_transform="shift", psi="baseline")
    critic = ValueBaseline(make_value_network(4, (16,)), lr=1e-2)
    lem = LEM(
        loss,
        torch.optim.Adam(loss.parameters(), lr=0.05),
        delta=1e-3,
        minibatches=4,
        epochs=3,
        critic=critic,
    )
    outs = [lem.step(td) for _ in range(5)]
    assert sum(bool(o["applied"]) for o in outs) >= 4
    assert all(o["kl"].item() <= 1e-3 * (1 + 1e-6) for o in outs if bool(o["accepted"]))


def test_bad_psi_settings_raise():
    actor = make_actor()
    with pytest.raises(ValueError, match="psi must be one of"):
        LEMLoss(actor, psi="median")
    with pytest.raises(ValueError, match="credit='advantage'"):
        LEMLoss(actor, psi="baseline")  # the paper's trajectory credit has no baseline
    with pytest.raises(ValueError, match="credit='advantage'"):
        LEMLoss(actor, credit="reward_to_go", psi="baseline")
    td, mask = _with_advantage()
    loss = LEMLoss(actor, credit="advantage", return_transform="shift", psi="baseline")
    returns, baseline = loss.transformed_returns_and_baseline(td)
    with pytest.raises(ValueError, match="without baseline="):
        loss(td, returns=returns)
    with pytest.raises(ValueError, match="without baseline="):
        loss(td.select("observation", "action")[mask], returns=returns)
    with pytest.raises(ValueError, match="only with psi='baseline'"):
        LEMLoss(actor, credit="advantage", return_transform="shift")(
            td, returns=returns, baseline=baseline
        )
    with pytest.raises(ValueError, match="psi must be"):
        LEMConfig(psi="zero").validate()
    with pytest.raises(ValueError, match="credit='gae'"):
        LEMConfig(psi="baseline").validate()
    LEMConfig(psi="baseline", credit="gae", return_transform="shift").validate()
