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
    assert len(cli_returns) >= 3 and sum(r["status"] == "accepted" for r in result.rows) >= 2
    assert trainer.returns == pytest.approx(cli_returns, rel=0, abs=0)
    state = trainer.policy.state_dict()
    assert state.keys() == cli_policy.keys()
    assert all(torch.equal(state[k], cli_policy[k]) for k in state)
    assert trainer.collected_frames == config.iterations * config.batch_steps


def test_make_trainer_names_what_it_cannot_build():
    with pytest.raises(ValueError, match="whole-episode trainers"):
        make_trainer(preset("ppo", "cartpole"))


@pytest.mark.parametrize("algo", ["lem", "cbem", "trpo"])
def test_a_trainer_built_without_settings_has_the_schema_defaults(algo):
    """Every schema field the update keeps under its own name has the schema default when
    the trainer is given no settings (the trainers declare none of their own)."""
    import dataclasses

    from torchrl.collectors import Collector

    from torchrl_em.config.schema import ALGO_CONFIGS
    from torchrl_em.envs import make_env
    from torchrl_em.models import make_categorical_actor
    from torchrl_em.trainers.build import TRAINERS

    env = make_env("cartpole", num_envs=2, seed=0)
    actor = make_categorical_actor(env)
    collector = Collector(
        env, actor, frames_per_batch=40, total_frames=-1, auto_register_policy_transforms=False
    )
    trainer = TRAINERS[algo](
        collector=collector, total_frames=40, mu=4, max_steps=200, actor_network=actor,
        progress_bar=False,
    )
    collector.shutdown()
    defaults = dataclasses.asdict(ALGO_CONFIGS[algo]())
    kept = {k: getattr(trainer.update, k) for k in defaults if hasattr(trainer.update, k)}
    if algo == "lem":  # the built optimizer, at the schema's learning rate
        assert type(kept.pop("optimizer")).__name__ == "Adam"
        assert trainer.update.optimizer.param_groups[0]["lr"] == defaults["lr"]
    assert len(kept) >= 5, kept
    for name, value in kept.items():
        assert value == defaults[name] or (value is None and defaults[name] is None), name
