"""Shared by the baseline tests: collected CartPole batches and a checkpoint round trip."""

from __future__ import annotations

import io

import pytest
import torch
from torchrl.collectors import Collector

from torchrl_em.envs.make import make_env
from torchrl_em.training.algorithms import build_algorithm


def collect(config, algorithm, n: int, seed: int = 0):
    """``n`` collector batches ``[num_envs, b / num_envs]`` from ``algorithm.policy``."""
    env = make_env(config.env, num_envs=config.num_envs, max_steps=config.max_steps, seed=seed)
    collector = Collector(
        env,
        algorithm.policy,
        frames_per_batch=config.batch_steps,
        total_frames=-1,
        auto_register_policy_transforms=False,
    )
    batches = []
    for batch in collector:
        batches.append(batch.clone())
        if len(batches) == n:
            break
    collector.shutdown()
    return env, batches


def parameters(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def check_resume(config) -> None:
    """Train a copy a few steps, checkpoint it through ``torch.save`` / ``torch.load(
    weights_only=True)`` into a fresh copy, and check both then take identical steps (and
    that a fresh copy given only the policy's weights would not)."""
    torch.manual_seed(0)
    env = make_env(config.env, num_envs=config.num_envs, max_steps=config.max_steps, seed=0)
    trained = build_algorithm(config, env)
    _, batches = collect(config, trained, 4)
    for batch in batches[:3]:
        trained.update.step(batch)
    buffer = io.BytesIO()
    torch.save(
        {"policy": trained.policy.state_dict(), "update": trained.update.state_dict()}, buffer
    )
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)

    torch.manual_seed(1)  # a different initialisation, overwritten by the checkpoint
    resumed = build_algorithm(config, env)
    resumed.policy.load_state_dict(state["policy"])
    resumed.update.load_state_dict(state["update"])
    torch.manual_seed(2)
    policy_only = build_algorithm(config, env)
    policy_only.policy.load_state_dict(state["policy"])

    outs = []
    for algorithm in (trained, resumed, policy_only):
        torch.manual_seed(3)  # same minibatch draws
        outs.append(algorithm.update.step(batches[3].clone()))
    after = [parameters(a.policy) for a in (trained, resumed, policy_only)]
    assert outs[0]["loss"] == outs[1]["loss"]
    assert all(torch.equal(a, b) for a, b in zip(after[0], after[1], strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(after[0], after[2], strict=True))


@pytest.fixture
def resume_check():
    return check_resume
