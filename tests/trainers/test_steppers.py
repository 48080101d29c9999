"""LEM and CBEM in a stock ``torchrl.trainers.Trainer``: the stepper, the repository hook,
and seeded CartPole runs that must improve the mean return."""

from __future__ import annotations

import warnings

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.record.loggers import CSVLogger
from torchrl.trainers import OptimizationStepper, Trainer

from tests.conftest import make_actor, make_trajectories
from torchrl_em.data import EpisodeRepository
from torchrl_em.envs import make_env
from torchrl_em.models import make_categorical_actor
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import CBEM, LEM
from torchrl_em.trainers import (
    EpisodeRepositoryHook,
    EpisodeUpdateStepper,
    register_episode_repository,
)

T, B, MU = 200, 800, 20


@pytest.fixture(autouse=True)
def one_thread():
    """Collection-bound runs are ~5x faster on one thread (and then deterministic)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _build(algo: str, iterations: int, seed: int = 0, logger=None):
    """A Trainer built the stock way, plus our stepper and repository hook."""
    torch.manual_seed(seed)
    env = make_env("cartpole", num_envs=8, max_steps=T, seed=seed)
    actor = make_categorical_actor(env, hidden=(32, 32))
    collector = Collector(
        env, actor, frames_per_batch=B, total_frames=-1, auto_register_policy_transforms=False
    )
    if algo == "lem":
        loss_module = LEMLoss(actor, gamma=0.99)
        update = LEM(loss_module, torch.optim.Adam(loss_module.parameters(), lr=1e-2), delta=1e-2)
    else:
        loss_module, update = actor, CBEM(actor, delta=1e-2)
    trainer = Trainer(
        collector=collector,
        total_frames=B * iterations,
        frame_skip=1,
        optim_steps_per_batch=1,
        loss_module=loss_module,
        optimization_stepper=EpisodeUpdateStepper(update),
        logger=logger,
        log_interval=0,
        progress_bar=False,
    )
    hook = register_episode_repository(trainer, EpisodeRepository(MU, T), mu=MU)
    return trainer, hook, actor


@pytest.mark.parametrize("algo", ["lem", "cbem"])
@pytest.mark.parametrize("seed", [0, 1])
def test_stock_trainer_improves_cartpole_return(algo, seed):
    """15 batches of 800 steps (~3 s): mean return of the last 3 batches beats the first 3."""
    trainer, hook, _ = _build(algo, iterations=15, seed=seed)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        trainer.train()
    ours = [
        w
        for w in caught
        if issubclass(w.category, (FutureWarning, DeprecationWarning))
        and "torchrl_em" in str(w.filename)
    ]
    assert not ours, [f"{w.filename}:{w.lineno}: {w.message}" for w in ours]
    assert trainer.collected_frames == 15 * B
    returns = [h["mean_return"] for h in hook.history]
    assert len(returns) == 15  # every batch of 800 CartPole steps completes an episode
    first, last = sum(returns[:3]) / 3, sum(returns[-3:]) / 3
    assert last > first + 25, returns
    assert trainer._optim_count == 15


def test_trainer_logs_update_diagnostics_and_returns_to_csv(tmp_path):
    logger = CSVLogger("run", log_dir=str(tmp_path))
    trainer, _, _ = _build("lem", iterations=3, logger=logger)
    trainer.train()
    scalars = tmp_path / "run" / "scalars"
    for name in ["mean_return", "episodes", "kl", "lambda", "accepted", "optim_steps"]:
        rows = (scalars / f"{name}.csv").read_text().strip().splitlines()
        assert len(rows) == 3, (name, rows)
    frames = [int(r.split(",")[0]) for r in (scalars / "kl.csv").read_text().splitlines()]
    assert frames == [B, 2 * B, 3 * B]


def test_stepper_returns_float_scalars_and_changes_the_policy():
    torch.manual_seed(0)
    actor = make_actor()
    td = make_trajectories(mu=8, T=6, reward_scale=5.0)
    before = [p.detach().clone() for p in actor.parameters()]
    out = EpisodeUpdateStepper(CBEM(actor, delta=1e-2)).step(None, td)
    assert out.batch_size == torch.Size([])
    assert all(v.dtype == torch.float32 and v.dim() == 0 for v in out.values())
    assert out["applied"].item() == 1.0 and 0 < out["kl"].item() <= 1e-2
    assert any(not torch.equal(a, p) for a, p in zip(before, actor.parameters(), strict=True))


def test_stepper_rejects_a_raw_collector_batch_with_a_clear_message():
    actor = make_actor()
    raw = make_trajectories().exclude(("collector", "mask"))  # what a Collector yields
    with pytest.raises(ValueError, match="register an EpisodeRepositoryHook"):
        EpisodeUpdateStepper(CBEM(actor)).step(None, raw)


def test_stepper_needs_an_update_with_step():
    with pytest.raises(TypeError, match="step"):
        EpisodeUpdateStepper(make_actor())  # a module, not an update
    assert issubclass(EpisodeUpdateStepper, OptimizationStepper)


def test_stepper_checkpoints_the_update_state_where_it_has_one():
    class Update:
        def __init__(self):
            self.loaded = None

        def step(self, td):
            return TensorDict({}, [])

        def state_dict(self):
            return {"x": 1}

        def load_state_dict(self, state):
            self.loaded = state

    update = Update()
    stepper = EpisodeUpdateStepper(update)
    assert stepper.state_dict() == {"update": {"x": 1}}
    stepper.load_state_dict({"update": {"x": 2}})
    assert update.loaded == {"x": 2}

    class Stateless:
        def step(self, td):
            return TensorDict({}, [])

    assert EpisodeUpdateStepper(Stateless()).state_dict() == {}


def test_hook_skips_the_update_until_the_repository_holds_two_episodes():
    repository = EpisodeRepository(capacity=4, max_steps=7)
    hook = EpisodeRepositoryHook(repository, mu=3)
    # One environment, one whole 7-step episode per batch, as a Collector yields it.
    batches = [make_trajectories(mu=1, T=7, seed=s).exclude(("collector", "mask")) for s in (0, 1)]
    assert hook.extend(batches[0]) is batches[0]
    assert len(repository) == 1
    with pytest.raises(StopIteration):  # -> the Trainer skips the optimization step
        hook.sample(batches[0])
    hook.extend(batches[1])
    sample = hook.sample(batches[1])
    assert sample.shape == (2, 7) and sample.get(("collector", "mask")).all()
    logged = hook.log(batches[1])
    assert logged["episodes"] == 1.0 and logged["log_pbar"] is True
    assert hook.history[-1]["episodes"] == 1


def test_min_new_episodes_skips_updates_until_enough_episodes_ended_since_the_last():
    repository = EpisodeRepository(capacity=4, max_steps=7)
    hook = EpisodeRepositoryHook(repository, mu=2, min_new_episodes=2)
    batches = [
        make_trajectories(mu=1, T=7, seed=s).exclude(("collector", "mask")) for s in range(5)
    ]
    ran = []
    for batch in batches:  # one episode per batch
        hook.extend(batch)
        try:
            ran.append(hook.sample(batch).shape[0])
        except StopIteration:
            ran.append(None)
    assert ran == [None, 2, None, 2, None]  # after episodes 2 and 4; 5 is one new
    assert hook.new_episodes == 1
    state = hook.state_dict()
    fresh = EpisodeRepositoryHook(
        EpisodeRepository(capacity=4, max_steps=7), mu=2, min_new_episodes=2
    )
    fresh.load_state_dict(state)
    assert fresh.new_episodes == 1 and len(fresh.repository) == 4
    every = EpisodeRepositoryHook(EpisodeRepository(capacity=4, max_steps=7), mu=2)
    for batch in batches[:2]:
        every.extend(batch)
    every.sample(batches[1])
    every.sample(batches[1])  # the default (0): an update after every batch, new or not


def test_min_new_episodes_above_the_capacity_is_refused_before_training():
    from torchrl_em import preset

    with pytest.raises(ValueError, match=r"min_new_episodes \(6\) is larger than the repository"):
        preset("cbem", "cartpole", mu=5, capacity=5, min_new_episodes=6)
    assert preset("cbem", "cartpole", mu=5, capacity=5, min_new_episodes=5).min_new_episodes == 5


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(mu=1), "mu must be >= 2"),
        (dict(mu=10, min_new_episodes=21), "min_new_episodes must be an integer in"),
        (dict(mu=10, min_new_episodes=-1), "min_new_episodes must be an integer in"),
        (dict(mu=30), r"mu \(30\) is larger than the repository capacity \(20\)"),
        (dict(mu=10, min_episodes=1), "min_episodes must lie in"),
    ],
)
def test_hook_rejects_bad_mu(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EpisodeRepositoryHook(EpisodeRepository(20, 200), **kwargs)


@pytest.mark.parametrize("algo", ["lem", "cbem"])
def test_trainer_state_dict_carries_the_repository_and_the_update(algo):
    """``Trainer.state_dict()`` (its checkpoint content) restores policy and repository."""
    trainer, hook, actor = _build(algo, iterations=3)
    saved = {}  # the collector cannot be saved once train() has shut it down: save mid-run
    trainer.register_op("post_steps", lambda: saved.update(state=trainer.state_dict()))
    trainer.train()
    assert {"optimization_stepper", "episode_repository"} <= set(saved["state"])
    fresh, fresh_hook, fresh_actor = _build(algo, iterations=3, seed=5)
    fresh.load_state_dict(saved["state"])
    fresh.collector.shutdown()
    assert len(fresh_hook.repository) == len(hook.repository) == MU
    for p, q in zip(actor.parameters(), fresh_actor.parameters(), strict=True):
        torch.testing.assert_close(p, q)
