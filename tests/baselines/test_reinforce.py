"""REINFORCE baseline: TD(1) targets, masked reduction, learning through the harness, resume."""

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from tests.conftest import make_actor, make_trajectories
from torchrl_em import preset, train
from torchrl_em.baselines import Reinforce


def make_critic(obs_dim: int = 4) -> TensorDictModule:
    return TensorDictModule(
        nn.Linear(obs_dim, 1), in_keys=["observation"], out_keys=["state_value"]
    )


def test_preset_follows_table_1():
    config = preset("reinforce", "cartpole")
    assert (config.reinforce.lr, config.batch_steps, config.hidden) == (1e-3, 800, (32, 32))
    assert preset("reinforce", "lunarlander-t200").hidden == (150, 150)


def test_advantage_is_monte_carlo_return_minus_baseline():
    """TD(1): ``G_t`` sums rewards to a termination and bootstraps V only at a cut."""
    torch.manual_seed(0)
    update = Reinforce(make_actor(), make_critic(), gamma=0.9, normalize_advantage=False)
    td = make_trajectories(mu=1, T=6)
    td.set(("collector", "mask"), torch.ones(1, 6, dtype=torch.bool))
    done = torch.zeros(1, 6, 1, dtype=torch.bool)
    done[0, 2] = True  # an episode terminates at t = 2; the next is cut at t = 5
    td.set(("next", "done"), done)
    td.set(("next", "terminated"), done.clone())
    td.set(("next", "reward"), torch.ones(1, 6, 1))
    loss = update.loss
    with torch.no_grad():
        loss.value_estimator(td, params=loss.critic_network_params.detach())
        v = loss.critic_network(td.select("observation"))["state_value"][0, :, 0]
        v_last = loss.critic_network(td["next"][:, -1:].select("observation"))["state_value"]
    g, vl = 0.9, v_last.item()
    first = [1 + g + g**2, 1 + g, 1]  # terminated: no bootstrap
    second = [1 + g + g**2 + g**3 * vl, 1 + g + g**2 * vl, 1 + g * vl]  # cut: V(s_6)
    returns = torch.tensor(first + second)
    torch.testing.assert_close(td["value_target"][0, :, 0], returns)
    torch.testing.assert_close(td["advantage"][0, :, 0], returns - v)


def test_padded_steps_do_not_count():
    """On padded episodes ``[mu, T]`` the loss averages over ``("collector", "mask")`` only:
    garbage in the padding changes nothing."""
    torch.manual_seed(0)
    actor, critic = make_actor(), make_critic()
    td = make_trajectories(mu=5, T=7, seed=1)
    mask = td["collector", "mask"]
    noisy = td.clone()
    noisy["observation"][~mask] = 100 * torch.randn(int((~mask).sum()), 4)
    noisy["action"][~mask] = 2
    losses = []
    for batch in (td, noisy):
        update = Reinforce(actor, critic, normalize_advantage=False)
        with torch.no_grad():
            out = update.loss(batch.copy())
        losses.append(out)
    torch.testing.assert_close(losses[0]["loss_actor"], losses[1]["loss_actor"])
    torch.testing.assert_close(losses[0]["loss_value"], losses[1]["loss_value"])
    # and the actor term is the mean of -log pi(a|s) A over the valid steps
    update = Reinforce(actor, critic, normalize_advantage=False)
    batch = td.copy()
    with torch.no_grad():
        update.loss.value_estimator(batch, params=update.loss.critic_network_params.detach())
        out = update.loss(batch)
        log_prob = actor.get_dist(td.copy()).log_prob(td["action"])
    expected = -(log_prob * batch["advantage"][..., 0])[mask].mean()
    torch.testing.assert_close(out["loss_actor"], expected)


def test_return_improves_through_the_harness():
    result = train(
        preset("reinforce", "cartpole", seed=0, iterations=20, reinforce=dict(lr=1e-2)),
        progress=False,
    )
    returns = [r["mean_return"] for r in result.rows]
    assert sum(returns[-3:]) / 3 > sum(returns[:3]) / 3 + 30, returns
    assert all(torch.isfinite(torch.tensor(r["loss"])) for r in result.rows)


def test_state_dict_round_trip_resumes_identically(resume_check):
    resume_check(preset("reinforce", "cartpole", reinforce=dict(value_steps=3)))
