"""The networks: FastTanh (``fast_tanh``) and where the setting reaches."""

import pytest
import torch

from torchrl_em.config.presets import preset
from torchrl_em.envs import make_env
from torchrl_em.models import FastTanh, tanh_mlp
from torchrl_em.trainers import make_trainer
from torchrl_em.training.algorithms import build_algorithm


def test_fast_tanh_is_tanh_to_float32_rounding_with_tanh_s_gradient():
    x = torch.cat([torch.linspace(-20, 20, 20001), torch.tensor([0.0, 1e-30, -1e-6])])
    y = FastTanh()(x)
    assert (y - torch.tanh(x)).abs().max() <= 2.5e-7
    assert y.abs().max() <= 1.0 and torch.isfinite(y).all()
    x64 = torch.randn(50, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(FastTanh(), (x64,))
    a = x64.detach().clone().requires_grad_(True)
    b = x64.detach().clone().requires_grad_(True)
    FastTanh()(a).sum().backward()
    torch.tanh(b).sum().backward()
    torch.testing.assert_close(a.grad, b.grad)


def _activations(module: torch.nn.Module) -> set[type]:
    return {type(m) for m in module.modules() if isinstance(m, torch.nn.Tanh | FastTanh)}


def test_tanh_mlp_takes_fast_tanh_for_every_hidden_layer():
    assert _activations(tanh_mlp(3, 2, (8, 8))) == {torch.nn.Tanh}
    fast = tanh_mlp(3, 2, (8, 8), fast_tanh=True)
    assert _activations(fast) == {FastTanh}
    assert sum(isinstance(m, FastTanh) for m in fast.modules()) == 2


@pytest.mark.parametrize(
    "algo, env", [("lem", "lunarlander"), ("cbem", "lunarlander"), ("trpo", "cartpole")]
)
def test_the_fast_tanh_setting_reaches_the_policy_and_the_critic(algo, env):
    probe = make_env(env, num_envs=1)
    for fast, expected in ((False, torch.nn.Tanh), (True, FastTanh)):
        update = build_algorithm(preset(algo, env, fast_tanh=fast), probe).update
        policy = update.loss_module.actor_network if algo == "lem" else update.actor
        critic = update.critic.value_network
        assert _activations(policy) == {expected} and _activations(critic) == {expected}
        trainer = make_trainer(preset(algo, env, fast_tanh=fast, iterations=1), collect=False)
        critic = trainer.update.critic.value_network
        assert _activations(trainer.policy) == {expected}
        assert _activations(critic) == {expected}
