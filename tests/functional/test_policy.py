import pytest
import torch
from torch import distributions as D

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import (
    mean_state_kl,
    policy_distribution,
    trajectory_log_prob,
)


def test_policy_distribution_does_not_write_into_input(actor, trajectories):
    policy_distribution(actor, trajectories)
    assert "logits" not in trajectories.keys()


def test_plain_module_and_probabilistic_actor_agree(trajectories):
    torch.manual_seed(0)
    actor = make_actor()
    module = actor.module[0] if hasattr(actor, "module") else actor
    p = policy_distribution(actor, trajectories)
    q = policy_distribution(module, trajectories)
    torch.testing.assert_close(p.logits, q.logits)


def test_trajectory_log_prob_sums_valid_steps_only(actor, trajectories):
    dist = policy_distribution(actor, trajectories)
    mask = trajectories["collector", "mask"]
    action = trajectories["action"]
    per_step = dist.log_prob(action)
    expected = torch.stack([per_step[i][mask[i]].sum() for i in range(mask.shape[0])])
    torch.testing.assert_close(trajectory_log_prob(dist, action, mask), expected)


def test_mean_state_kl_averages_over_valid_states():
    g = torch.Generator().manual_seed(1)
    logits_p, logits_q = torch.randn(2, 3, 4, 5, generator=g)
    mask = torch.rand(3, 4, generator=g) > 0.3
    p, q = D.Categorical(logits=logits_p), D.Categorical(logits=logits_q)
    explicit = (p.probs * (p.logits - q.logits)).sum(-1)[mask].mean()
    torch.testing.assert_close(mean_state_kl(p, q, mask), explicit)
    assert mean_state_kl(p, p, mask).item() == pytest.approx(0.0, abs=1e-7)


def test_mean_state_kl_rejects_empty_mask():
    p = D.Categorical(logits=torch.zeros(2, 3, 2))
    with pytest.raises(ValueError, match="no valid state"):
        mean_state_kl(p, p, torch.zeros(2, 3, dtype=torch.bool))


def test_make_trajectories_fixture_is_padded_with_zeros():
    td = make_trajectories()
    mask = td["collector", "mask"]
    assert (td["next", "reward"][~mask] == 0).all()


def test_mean_state_kl_stays_finite_when_probabilities_underflow():
    ref = D.Categorical(logits=torch.tensor([[[0.0, -200.0]]]))
    new = D.Categorical(logits=torch.tensor([[[-200.0, 0.0]]]))
    assert D.kl_divergence(ref, new).isinf().all()  # what torch gives
    kl = mean_state_kl(ref, new, torch.ones(1, 1, dtype=torch.bool))
    assert torch.isfinite(kl) and kl.item() == pytest.approx(200.0, rel=1e-5)
