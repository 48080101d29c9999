"""The policies of ``torchrl_em.models``: the uniform mixture of a categorical policy."""

import pytest
import torch
from tensordict import TensorDict

from tests.conftest import make_trajectories
from torchrl_em import TrainConfig
from torchrl_em.envs import make_env
from torchrl_em.functional import mean_state_kl, policy_distribution
from torchrl_em.models import UniformMixture, make_actor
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
