"""make_trainer: a preset as a TorchRL trainer that learns exactly as `torchrl-em train`."""

import math

import pytest
import torch

from torchrl_em.config.presets import preset
from torchrl_em.trainers import CBEMTrainer, LEMTrainer, TRPOTrainer, make_trainer
from torchrl_em.training import train


@pytest.mark.parametrize(
    "algo, name, overrides",
    [
        ("lem", "default", dict(iterations=12)),
        ("lem", "default", dict(iterations=6, batch_steps=208, credit="gae", return_transform="shift")),
        ("cbem", "default", dict(iterations=12)),
        ("trpo", "paper", dict(iterations=4)),
    ],
)
def test_the_trainer_and_the_command_line_learn_the_same(algo, name, overrides):
    """Same settings and seed: the same batch returns and, at the end, the same policy
    parameters bit for bit (the trainer and train() use the same builders, in the same
    order)."""
    config = preset(algo, "cartpole", name, seed=5, **overrides)
    result = train(config, progress=False)
    cli_policy = {k: v.clone() for k, v in result.actor.state_dict().items()}
    trainer = make_trainer(config, progress_bar=False)
    assert isinstance(trainer, {"lem": LEMTrainer, "cbem": CBEMTrainer, "trpo": TRPOTrainer}[algo])
    trainer.train()
    cli_returns = [r["mean_return"] for r in result.rows if not math.isnan(r["mean_return"])]
    assert trainer.returns == pytest.approx(cli_returns, rel=0, abs=0)
    state = trainer.policy.state_dict()
    assert state.keys() == cli_policy.keys()
    assert all(torch.equal(state[k], cli_policy[k]) for k in state)
    assert trainer.collected_frames == config.iterations * config.batch_steps


def test_make_trainer_names_what_it_cannot_build():
    with pytest.raises(ValueError, match="whole-episode trainers"):
        make_trainer(preset("ppo", "cartpole"))
