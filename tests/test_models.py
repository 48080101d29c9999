"""The policies of ``torchrl_em.models``: the uniform mixture of a categorical policy, and
its lifting by ``action_epsilon_until``."""

import pytest
import torch
from tensordict import TensorDict

from tests.conftest import make_trajectories
from torchrl_em import TrainConfig, train
from torchrl_em.envs import make_env
from torchrl_em.functional import mean_state_kl, policy_distribution
from torchrl_em.models import (
    UniformMixture,
    lift_uniform_mixture,
    make_actor,
    uniform_mixture_epsilon,
)
from torchrl_em.optimizers import CBEM

MASK = ("collector", "mask")


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_uniform_mixture_is_a_normalised_distribution_with_a_floor(dtype):
    mix = UniformMixture(0.1, 3)
    logits = torch.tensor([[40.0, -40.0, 0.0], [0.0, 0.0, 0.0], [1.0, 2.0, 3.0]], dtype=dtype)
    log_probs = mix(logits)
    probs = log_probs.exp()
    assert log_probs.dtype == dtype
    torch.testing.assert_close(probs.sum(-1), torch.ones(3, dtype=dtype))
    expected = 0.9 * torch.softmax(logits, -1) + 0.1 / 3
    torch.testing.assert_close(probs, expected)
    assert probs.min() >= 0.1 / 3 * (1 - 1e-6)  # the saturated row sits on the floor
    assert probs[0, 1] == pytest.approx(0.1 / 3, rel=1e-5)


def test_uniform_mixture_rejects_a_bad_epsilon():
    for epsilon in (0.0, 1.0, -0.1, 1.5):
        with pytest.raises(ValueError, match="action_epsilon"):
            UniformMixture(epsilon, 2)


def test_config_builds_the_mixture_into_the_categorical_policy():
    env = make_env("cartpole", num_envs=1)
    try:
        config = TrainConfig(algo="cbem", env="cartpole", action_epsilon=0.2)
        actor = make_actor(env, (8,), **config.policy_settings)
        plain = make_actor(env, (8,))
        td = env.reset()
    finally:
        env.close()
    probs = actor.get_dist(td).probs
    assert probs.min() >= 0.1 * (1 - 1e-6)  # 0.2 / 2 actions
    assert not any(isinstance(m, UniformMixture) for m in plain.modules())
    # the lean path (the network called directly) and TorchRL's get_dist agree
    batch = TensorDict({"observation": torch.randn(5, 4)}, [5])
    torch.testing.assert_close(
        policy_distribution(actor, batch).probs, actor.get_dist(batch.copy()).probs
    )


def test_continuous_actions_refuse_action_epsilon():
    env = make_env("pendulum", num_envs=1)
    try:
        with pytest.raises(ValueError, match="continuous"):
            make_actor(env, (8,), action_epsilon=0.1)
    finally:
        env.close()


def test_cbem_step_on_a_mixed_policy_keeps_the_floor_and_the_trust_region():
    """A CBEM step on a mixed policy: the measured state KL of the mixture stays within
    delta, and no probability falls below eps / A, even with saturated logits."""
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 3), UniformMixture(0.15, 3)
    )
    with torch.no_grad():
        net[2].weight.mul_(50)  # near-deterministic softmax before the mixture
    from tensordict.nn import TensorDictModule

    actor = TensorDictModule(net, in_keys=["observation"], out_keys=["logits"])
    td = make_trajectories(mu=10, T=12, seed=1, reward_scale=2.0)
    reference = policy_distribution(actor, td)
    assert reference.probs.min() >= 0.05 * (1 - 1e-6)
    out = CBEM(actor, delta=1e-2).step(td)
    assert out["applied"]  # the property below was exercised on a step that moved
    with torch.no_grad():
        new = policy_distribution(actor, td)
        kl = mean_state_kl(reference, new, td[MASK]).item()
    assert 0 < kl <= 1e-2
    assert new.probs.min() >= 0.05 * (1 - 1e-6)


def test_lifting_the_mixture_leaves_the_plain_policy_and_travels_in_the_state_dict():
    net = torch.nn.Sequential(torch.nn.Linear(4, 2), UniformMixture(0.1, 2))
    x = torch.randn(6, 4)
    assert not torch.allclose(net(x), net[0](x).log_softmax(-1))
    assert lift_uniform_mixture(net) and uniform_mixture_epsilon(net) == 0.0
    torch.testing.assert_close(net(x), net[0](x).log_softmax(-1))
    assert not lift_uniform_mixture(net)  # already lifted
    fresh = torch.nn.Sequential(torch.nn.Linear(4, 2), UniformMixture(0.1, 2))
    fresh.load_state_dict(net.state_dict())  # the lifted eps is part of the weights
    assert uniform_mixture_epsilon(fresh) == 0.0


def test_action_epsilon_until_needs_action_epsilon():
    with pytest.raises(ValueError, match="action_epsilon_until"):
        TrainConfig(algo="cbem", env="cartpole", action_epsilon_until=150.0)


def test_dqn_refuses_action_epsilon_rather_than_ignoring_it():
    with pytest.raises(ValueError, match="epsilon-greedy"):
        TrainConfig(algo="dqn", env="cartpole", action_epsilon=0.05)


def test_a_run_lifts_the_mixture_once_the_100_episode_mean_reaches_the_threshold():
    lift = dict(action_epsilon=0.05, action_epsilon_until=18.0)
    config = TrainConfig(
        algo="cbem", env="cartpole", seed=0, batch_steps=96, num_envs=4, iterations=12, **lift
    )
    result = train(config, progress=False)
    epsilons = [row["action_epsilon"] for row in result.rows]
    means = [row["avg100"] for row in result.rows]
    lifted = [i for i, eps in enumerate(epsilons) if eps == 0.0]
    assert epsilons[0] == 0.05 and lifted  # both phases were exercised
    first = lifted[0]
    assert means[first] >= 18.0 and all(m < 18.0 for m in means[:first])
    assert all(eps == 0.0 for eps in epsilons[first:])  # for good, whatever the mean does
    assert uniform_mixture_epsilon(result.actor) == 0.0
