"""Shared fixtures: tiny categorical actors and synthetic padded trajectory batches."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """Tiny networks and collection loops run fastest on one thread: torch's default of one
    thread per core oversubscribes small machines (up to ~10x slower when anything else
    runs)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def make_actor(obs_dim: int = 4, n_actions: int = 3, hidden: int = 8, probabilistic: bool = True):
    net = nn.Sequential(nn.Linear(obs_dim, hidden), nn.Tanh(), nn.Linear(hidden, n_actions))
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["logits"])
    if not probabilistic:
        return module
    return ProbabilisticActor(
        module,
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
    )


def make_trajectories(
    mu: int = 6,
    T: int = 7,
    obs_dim: int = 4,
    n_actions: int = 3,
    *,
    seed: int = 0,
    reward_scale: float = 1.0,
) -> TensorDict:
    """``mu`` padded trajectories of random lengths in ``[1, T]``, zeros past the end."""
    g = torch.Generator().manual_seed(seed)
    lengths = torch.randint(1, T + 1, (mu,), generator=g)
    lengths[0] = T
    mask = torch.arange(T)[None] < lengths[:, None]  # [mu, T]
    obs = torch.randn(mu, T, obs_dim, generator=g) * mask[..., None]
    action = torch.randint(n_actions, (mu, T), generator=g) * mask
    reward = (torch.rand(mu, T, 1, generator=g) * reward_scale) * mask[..., None]
    done = torch.zeros(mu, T, 1, dtype=torch.bool)
    done[torch.arange(mu), lengths - 1] = True
    return TensorDict(
        {
            "observation": obs,
            "action": action,
            ("collector", "mask"): mask,
            ("next", "reward"): reward,
            ("next", "done"): done,
            ("next", "terminated"): done.clone(),
            ("next", "observation"): torch.randn(mu, T, obs_dim, generator=g) * mask[..., None],
        },
        batch_size=[mu, T],
    )


@pytest.fixture
def actor():
    torch.manual_seed(0)
    return make_actor()


@pytest.fixture
def trajectories():
    return make_trajectories()


def learning_columns(rows):
    """Metrics rows without their wall-clock columns (``seconds``, ``*_seconds``), NaN made
    comparable: what two runs of the same config must agree on exactly."""
    return [
        {
            k: None if v != v else v
            for k, v in row.items()
            if k != "seconds" and not k.endswith("_seconds")
        }
        for row in rows
    ]
