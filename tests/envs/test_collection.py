"""The lean collection policy collects exactly what the ProbabilisticActor would."""

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type

import torchrl_em.trainers.collection as collection_module
from tests.conftest import make_actor
from torchrl_em import preset, train
from torchrl_em.envs import make_env
from torchrl_em.envs.collection import COLLECTOR_OPTIONS, CategoricalSampler, collection_policy
from torchrl_em.models import make_categorical_actor, make_qvalue_actor

TRAJ_IDS = ("collector", "traj_ids")


def _batches(env_name, policy, options, n=3, num_envs=4, frames=160, seed=0):
    torch.manual_seed(seed)
    env = make_env(env_name, num_envs=num_envs, seed=seed)
    collector = Collector(
        env,
        policy,
        frames_per_batch=frames,
        total_frames=-1,
        auto_register_policy_transforms=False,
        **options,
    )
    batches = iter(collector)
    out = [next(batches) for _ in range(n)]
    collector.shutdown()
    return out


@pytest.mark.parametrize("env_name", ["cartpole", "lunarlander"])
def test_sampler_batches_equal_the_actors(env_name):
    torch.manual_seed(1)
    actor = make_categorical_actor(make_env(env_name, num_envs=1), (16, 16))
    sampler = collection_policy(actor)
    assert isinstance(sampler, CategoricalSampler)
    frames = 160 if env_name == "cartpole" else 400
    plain = _batches(env_name, actor, {}, frames=frames)
    fast = _batches(env_name, sampler, COLLECTOR_OPTIONS, frames=frames)
    compared = ended = 0
    for a, b in zip(plain, fast, strict=True):
        keys = set(a.keys(True, True)) - {TRAJ_IDS}
        assert keys == set(b.keys(True, True))
        for key in keys:
            assert torch.equal(a[key], b[key]), key
            compared += 1
        ended += int(a["next", "done"].sum())
    assert compared >= 3 * 10
    assert ended >= 4  # episodes ended (and were reset) inside the compared batches


@pytest.mark.parametrize(
    "mode", [None, ExplorationType.RANDOM, ExplorationType.DETERMINISTIC, ExplorationType.MODE]
)
def test_sampler_follows_the_exploration_type(mode):
    torch.manual_seed(0)
    actor = make_categorical_actor(make_env("cartpole", num_envs=1), (8, 8))
    sampler = CategoricalSampler(actor)
    td = make_env("cartpole", num_envs=5, seed=0).reset()
    outs = []
    for policy in (actor, sampler):
        torch.manual_seed(3)
        with set_exploration_type(mode) if mode is not None else torch.no_grad():
            outs.append(policy(td.clone()))
    for key in ("logits", "action", actor.log_prob_keys[0]):
        assert torch.equal(outs[0][key], outs[1][key]), key
    assert outs[1]["action"].dtype == outs[0]["action"].dtype


def test_unsupported_policies_are_left_alone():
    env = make_env("cartpole", num_envs=1)
    qvalue = make_qvalue_actor(env, (8,))
    assert collection_policy(qvalue) is qvalue
    module = make_actor(probabilistic=False)
    assert collection_policy(module) is module
    with pytest.raises(TypeError, match="CategoricalSampler"):
        CategoricalSampler(module)


def test_training_is_unchanged_by_the_fast_collection(monkeypatch):
    """Same metrics, update by update, as with the ProbabilisticActor and default options."""
    config = preset("lem", "cartpole", iterations=4, batch_steps=200)
    fast = train(config, progress=False)
    monkeypatch.setattr(collection_module, "collection_policy", lambda policy: policy)
    monkeypatch.setattr(collection_module, "COLLECTOR_OPTIONS", {})
    plain = train(config, progress=False)
    assert len(fast.rows) == len(plain.rows) == 4
    for a, b in zip(fast.rows, plain.rows, strict=True):
        for key in ("env_steps", "mean_return", "episodes", "kl", "lambda"):
            assert a[key] == b[key] or (a[key] != a[key] and b[key] != b[key]), key
    fast_params = torch.cat([p.reshape(-1) for p in fast.actor.parameters()])
    plain_params = torch.cat([p.reshape(-1) for p in plain.actor.parameters()])
    assert torch.equal(fast_params, plain_params)
