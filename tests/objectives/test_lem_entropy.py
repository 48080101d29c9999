"""LEMLoss's entropy bonus (beyond the paper): ``loss_entropy = -c * sum_t H(pi(.|s_t))``."""

import pytest
import torch

from tests.conftest import make_actor, make_trajectories
from torchrl_em.functional import policy_distribution
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import LEM
from torchrl_em.training.config import LEMConfig


def _grads(loss_module, td, keys, **kwargs):
    loss_module.zero_grad()
    out = loss_module(td, **kwargs)
    sum(out[k] for k in keys).backward()
    return torch.cat([p.grad.reshape(-1) for p in loss_module.parameters()]), out


@pytest.mark.parametrize("credit", ["trajectory", "reward_to_go"])
def test_entropy_bonus_is_minus_the_coefficient_times_the_summed_step_entropy(credit):
    torch.manual_seed(0)
    actor = make_actor()
    td = make_trajectories(mu=8, T=10, seed=2)
    mask = td["collector", "mask"]
    assert int(mask.sum()) >= 20  # the sum runs over many valid steps, padding excluded
    out = LEMLoss(actor, credit=credit, entropy_coeff=0.05)(td, lmbda=2.0)
    entropy = policy_distribution(actor, td).entropy()[mask]
    torch.testing.assert_close(out["loss_entropy"], -0.05 * entropy.sum())
    torch.testing.assert_close(out["entropy"], entropy.mean())
    # loss_lem is unchanged by the bonus, and its gradient adds the entropy's
    plain = LEMLoss(actor, credit=credit)
    g_plain, out_plain = _grads(plain, td, ["loss_lem"], lmbda=2.0)
    bonus = LEMLoss(actor, credit=credit, entropy_coeff=0.05)
    g_both, out_both = _grads(bonus, td, ["loss_lem", "loss_entropy"], lmbda=2.0)
    torch.testing.assert_close(out_both["loss_lem"], out_plain["loss_lem"])
    g_entropy, _ = _grads(bonus, td, ["loss_entropy"], lmbda=2.0)
    assert g_entropy.norm() > 1e-3
    torch.testing.assert_close(g_both, g_plain + g_entropy)


def test_flat_step_batches_sum_the_entropy_of_their_steps():
    torch.manual_seed(1)
    actor = make_actor()
    td = make_trajectories(mu=6, T=8, seed=3)
    mask = td["collector", "mask"]
    loss = LEMLoss(actor, credit="reward_to_go", entropy_coeff=0.1)
    returns = loss.transformed_returns(td)
    steps = td.select("observation", "action")[mask]
    out = loss(steps, lmbda=1.0, returns=returns)
    entropy = policy_distribution(actor, td).entropy()[mask]
    torch.testing.assert_close(out["loss_entropy"], -0.1 * entropy.sum())


def test_no_bonus_by_default_and_bad_coefficients_raise():
    actor = make_actor()
    out = LEMLoss(actor)(make_trajectories())
    assert "loss_entropy" not in out.keys()
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError, match="entropy_coeff"):
            LEMLoss(actor, entropy_coeff=bad)
        with pytest.raises(ValueError, match="entropy_coeff"):
            LEMConfig(entropy_coeff=bad).validate()


def test_lem_steps_move_the_entropy_with_the_coefficients_sign_and_keep_the_kl_bound():
    """A large bonus moves the update towards uniform actions, a penalty (negative) towards
    sharper ones; every applied step still meets delta (the bound covers the whole loss)."""
    entropies = {}
    for coeff in (0.0, 5.0, -5.0):
        torch.manual_seed(0)
        actor = make_actor(hidden=16)
        td = make_trajectories(mu=10, T=12, seed=5, reward_scale=5.0)
        mask = td["collector", "mask"]
        loss = LEMLoss(actor, entropy_coeff=coeff)
        lem = LEM(loss, torch.optim.Adam(loss.parameters(), lr=0.01), delta=0.01, epochs=5)
        outs = [lem.step(td) for _ in range(6)]
        assert sum(bool(o["applied"]) for o in outs) >= 4  # the property was exercised
        assert all(o["kl"].item() <= 0.01 * (1 + 1e-6) for o in outs if bool(o["accepted"]))
        with torch.no_grad():
            entropies[coeff] = policy_distribution(actor, td).entropy()[mask].mean().item()
    assert entropies[5.0] > entropies[0.0] + 1e-3
    assert entropies[-5.0] < entropies[0.0] - 1e-3
