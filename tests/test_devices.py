"""Device-agnostic hot paths: the episode assembler, the repository and the LEM, CBEM and
TRPO updates run where their data lives. The CUDA case runs only where a GPU exists."""

import pytest
import torch
from tensordict import TensorDict

from tests.conftest import make_actor, make_trajectories
from torchrl_em.data import MASK_KEY, EpisodeRepository
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import CBEM, LEM, TRPO
from torchrl_em.optimizers.trpo import make_value_network

DEVICES = [
    "cpu",
    pytest.param(
        "cuda",
        marks=pytest.mark.skipif(
            not torch.cuda.is_available(), reason="no CUDA device on this machine"
        ),
    ),
]


def _collector_batch(device, n_envs=4, length=30, seed=0):
    g = torch.Generator().manual_seed(seed)
    done = torch.rand(n_envs, length, 1, generator=g) < 0.15
    return TensorDict(
        {
            "observation": torch.randn(n_envs, length, 4, generator=g),
            "action": torch.randint(3, (n_envs, length), generator=g),
            ("next", "done"): done,
            ("next", "terminated"): done.clone(),
            ("next", "reward"): torch.rand(n_envs, length, 1, generator=g),
            ("next", "observation"): torch.randn(n_envs, length, 4, generator=g),
        },
        batch_size=[n_envs, length],
    ).to(device)


@pytest.mark.parametrize("device", DEVICES)
def test_repository_keeps_episodes_on_the_batch_device(device):
    repository = EpisodeRepository(capacity=50, max_steps=30)
    stored = 0
    for seed in range(3):
        episodes = repository.extend(_collector_batch(device, seed=seed))
        if episodes is not None:
            assert episodes.device.type == device and episodes[MASK_KEY].device.type == device
            stored += episodes.shape[0]
    assert stored >= 5
    sample = repository.sample(5)
    assert sample["observation"].device.type == device


@pytest.mark.parametrize("device", DEVICES)
def test_updates_run_on_the_device_of_actor_and_data(device):
    td = make_trajectories(mu=8, T=10, seed=3, reward_scale=4.0).to(device)
    torch.manual_seed(0)
    actor = make_actor(hidden=8).to(device)
    loss = LEMLoss(actor)
    out = LEM(loss, torch.optim.Adam(loss.parameters(), lr=0.05), delta=1e-3).step(td)
    assert out["applied"]
    out = CBEM(actor, delta=1e-3).step(td)
    assert out["applied"] and 0 < out["kl"].item() <= 1e-3
    value = make_value_network(4, (8,)).to(device)
    out = TRPO(actor, value_network=value, delta=1e-3).step(td)
    assert not out["skipped"] and out["kl"].item() <= 1e-3
    assert all(p.device.type == device and torch.isfinite(p).all() for p in actor.parameters())
