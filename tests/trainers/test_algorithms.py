"""LEMTrainer, CBEMTrainer, TRPOTrainer: seeded CartPole runs that must improve the
return, TorchRL's unified checkpoint round trip, and clear errors for bad input."""

from __future__ import annotations

import logging

import pytest
import torch
from torchrl.checkpoint import Checkpoint
from torchrl.collectors import Collector
from torchrl.trainers import Trainer

from torchrl_em.data import EpisodeRepository
from torchrl_em.envs import make_env
from torchrl_em.models import make_categorical_actor
from torchrl_em.objectives import LEMLoss
from torchrl_em.trainers import CBEMTrainer, EpisodeTrainer, LEMTrainer, TRPOTrainer

T, B, MU = 200, 800, 20


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def build(algo: str, batches: int, seed: int = 0, **kwargs):
    torch.manual_seed(seed)
    env = make_env("cartpole", num_envs=8, max_steps=T, seed=seed)
    actor = make_categorical_actor(env, hidden=(32, 32))
    collector = Collector(
        env, actor, frames_per_batch=B, total_frames=-1, auto_register_policy_transforms=False
    )
    settings = dict(
        collector=collector,
        total_frames=B * batches,
        mu=MU,
        max_steps=T,
        seed=seed,
        progress_bar=False,
        delta=1e-2,
    )
    settings.update(kwargs)
    if algo == "lem":
        settings.setdefault("lr", 1e-2)
        return LEMTrainer(loss_module=LEMLoss(actor, gamma=0.99), **settings)
    if algo == "cbem":
        return CBEMTrainer(actor_network=actor, **settings)
    return TRPOTrainer(actor_network=actor, **settings)


@pytest.mark.parametrize("algo", ["lem", "cbem", "trpo"])
def test_trainer_improves_the_cartpole_return(algo):
    """15 batches of 800 steps, seed 0 (3-9 s each): the mean return of the last 3 batches
    beats that of the first 3 by > 25 (measured: LEM 18 -> 84, CBEM 19 -> 66, TRPO 24 -> 164)."""
    trainer = build(algo, batches=15)
    assert isinstance(trainer, Trainer) and isinstance(trainer, EpisodeTrainer)
    trainer.train()
    assert trainer.collected_frames == 15 * B
    returns = trainer.returns
    assert len(returns) == 15  # every 800-step CartPole batch completes episodes
    first, last = sum(returns[:3]) / 3, sum(returns[-3:]) / 3
    assert last > first + 25, (algo, returns)
    assert trainer._optim_count == 15  # one update per batch


def test_progress_bar_run_keeps_torchrl_info_lines_off_the_console(monkeypatch, capsys):
    monkeypatch.delenv("RL_LOGGING_LEVEL", raising=False)
    torchrl_logger = logging.getLogger("torchrl")
    before = torchrl_logger.level
    torchrl_logger.setLevel(logging.INFO)  # TorchRL's default (setLevel clears the cache)
    messages = []
    handler = logging.Handler()
    handler.emit = lambda record: messages.append((record.levelno, record.getMessage()))
    torchrl_logger.addHandler(handler)
    try:
        build("lem", batches=2, progress_bar=False).train()
        assert any("LazyTensorStorage" in m for _, m in messages)  # TorchRL's INFO line
        messages.clear()
        build("lem", batches=2, progress_bar=True).train()
    finally:
        torchrl_logger.removeHandler(handler)
        torchrl_logger.setLevel(before)
    assert not [m for level, m in messages if level < logging.WARNING]
    assert torchrl_logger.isEnabledFor(logging.WARNING)  # warnings still print
    assert "mean_return" in capsys.readouterr().err  # the bar shows the returns


def test_unified_checkpoint_restores_policy_repository_and_update(tmp_path):
    """``checkpoint=torchrl.checkpoint.Checkpoint()``: the trainer's final save holds the
    policy, the repository D and LEM's optimizer state; ``load_from_file`` restores them."""
    path = tmp_path / "ckpt"
    trainer = build("lem", batches=3, checkpoint=Checkpoint(), save_trainer_file=path)
    trainer.train()
    assert Checkpoint.is_checkpoint(path)
    fresh = build("lem", batches=3, seed=7, checkpoint=Checkpoint())
    fresh.load_from_file(path)
    fresh.collector.shutdown()
    assert len(fresh.repository_hook.repository) == len(trainer.repository_hook.repository) == MU
    torch.testing.assert_close(
        fresh.repository_hook.repository.sample(MU).get("observation").sum(),
        trainer.repository_hook.repository.sample(MU).get("observation").sum(),
    )
    for p, q in zip(trainer.policy.parameters(), fresh.policy.parameters(), strict=True):
        torch.testing.assert_close(p, q)
    adam, fresh_adam = trainer.update.optimizer.state_dict(), fresh.update.optimizer.state_dict()
    torch.testing.assert_close(adam["state"][0]["exp_avg"], fresh_adam["state"][0]["exp_avg"])


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(total_frames=0), ValueError, "total_frames must be >= 1"),
        (dict(max_steps=None), ValueError, "needs repository= or max_steps="),
        (dict(mu=1), ValueError, "mu must be >= 2"),
        (dict(lr=-1.0), ValueError, "lr must be positive"),
        (dict(delta=0.0), ValueError, "delta must be positive"),
    ],
)
def test_lem_trainer_rejects_bad_settings(kwargs, error, message):
    with pytest.raises(error, match=message):
        build("lem", batches=1, **kwargs)


def test_lem_trainer_needs_a_lem_loss():
    env = make_env("cartpole", num_envs=2)
    actor = make_categorical_actor(env)
    with pytest.raises(TypeError, match="loss_module must be a LEMLoss"):
        LEMTrainer(collector=None, total_frames=10, mu=2, max_steps=10, loss_module=actor)


def test_trainer_uses_a_given_repository():
    repository = EpisodeRepository(capacity=40, max_steps=T)
    trainer = build("cbem", batches=1, repository=repository)
    assert trainer.repository_hook.repository is repository
    trainer.collector.shutdown()


def test_a_trainer_says_when_every_batch_is_skipped():
    """Episodes of one step all return 1: every CBEM batch is degenerate. The trainer
    logs skipped=1 (no NaN lambda) and warns as the command line does."""
    from torchrl_em.training.health import UpdateMonitorWarning

    torch.manual_seed(0)
    env = make_env("cartpole", num_envs=8, max_steps=1, seed=0)
    actor = make_categorical_actor(env, hidden=(8,))
    collector = Collector(
        env, actor, frames_per_batch=40, total_frames=-1, auto_register_policy_transforms=False
    )
    trainer = CBEMTrainer(
        actor_network=actor,
        collector=collector,
        total_frames=40 * 12,
        mu=4,
        max_steps=1,
        progress_bar=False,
    )
    logged = []
    step = trainer.stepper.step
    trainer.stepper.step = lambda t, batch: logged.append(step(t, batch)) or logged[-1]
    with pytest.warns(UpdateMonitorWarning, match="no update of this run was accepted"):
        trainer.train()
    assert logged and all(d["skipped"].item() == 1.0 for d in logged)
    assert all(torch.isfinite(v).all() for d in logged for v in d.values())
    assert trainer.stepper.monitor.counts["skipped_degenerate"] == len(logged)
