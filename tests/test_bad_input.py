"""Every user-facing entry rejects bad input with a clear message (table-driven)."""

import gymnasium as gym
import pytest
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.envs import GymWrapper
from torchrl.modules import ProbabilisticActor, TanhNormal

from tests.conftest import make_actor, make_trajectories
from torchrl_em.data import EpisodeRepository
from torchrl_em.models import make_categorical_actor
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import CBEM, LEM, TRPO
from torchrl_em.training import preset
from torchrl_em.training.checkpoint import CheckpointError, load_checkpoint


def _continuous_actor():
    net = torch.nn.Sequential(torch.nn.Linear(4, 2), NormalParamExtractor())
    return ProbabilisticActor(
        TensorDictModule(net, ["observation"], ["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=TanhNormal,
    )


def _lem(actor=None):
    loss = LEMLoss(actor or make_actor())
    return LEM(loss, torch.optim.Adam(loss.parameters(), lr=1e-3))


def _with_reward(value):
    td = make_trajectories()
    td["next", "reward"][0, 0] = value
    return td


def _corrupt_checkpoint(tmp_path):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(b"\x00garbage")
    return load_checkpoint(path)


CASES = {
    "delta <= 0 (LEM)": (
        lambda tmp: preset("lem", "cartpole", lem=dict(delta=0.0)),
        ValueError,
        "delta must be positive",
    ),
    "delta <= 0 (CBEM)": (lambda tmp: CBEM(make_actor(), delta=-1e-4), ValueError, "delta"),
    "delta <= 0 (TRPO)": (lambda tmp: TRPO(make_actor(), delta=0.0), ValueError, "delta"),
    "mu larger than the repository": (
        lambda tmp: preset("lem", "cartpole", mu=40, capacity=20),
        ValueError,
        "larger than the repository",
    ),
    "T <= 0 (config)": (
        lambda tmp: preset("lem", "cartpole", max_steps=0),
        ValueError,
        "max_steps (T)",
    ),
    "T <= 0 (repository)": (lambda tmp: EpisodeRepository(10, 0), ValueError, "max_steps (T)"),
    "continuous-action env": (
        lambda tmp: make_categorical_actor(GymWrapper(gym.make("Pendulum-v1"))),
        TypeError,
        "JointActionDiscretizer",
    ),
    "non-categorical actor (LEM)": (
        lambda tmp: _lem(_continuous_actor()).step(_tanh_batch()),
        TypeError,
        "categorical",
    ),
    "non-categorical actor (CBEM)": (
        lambda tmp: CBEM(_continuous_actor()).step(_tanh_batch()),
        TypeError,
        "categorical",
    ),
    "NaN reward (LEM)": (
        lambda tmp: _lem().step(_with_reward(float("nan"))),
        ValueError,
        "non-finite",
    ),
    "inf reward (LEM)": (
        lambda tmp: _lem().step(_with_reward(float("inf"))),
        ValueError,
        "non-finite",
    ),
    "NaN reward (CBEM)": (
        lambda tmp: CBEM(make_actor()).step(_with_reward(float("nan"))),
        ValueError,
        "non-finite",
    ),
    "inf reward (TRPO)": (
        lambda tmp: TRPO(make_actor()).step(_with_reward(float("inf"))),
        ValueError,
        "non-finite",
    ),
    "empty batch (LEM)": (lambda tmp: _lem().step(make_trajectories()[:0]), ValueError, "empty"),
    "empty batch (CBEM)": (
        lambda tmp: CBEM(make_actor()).step(make_trajectories()[:0]),
        ValueError,
        "empty",
    ),
    "empty batch (TRPO)": (
        lambda tmp: TRPO(make_actor()).step(make_trajectories()[:0]),
        ValueError,
        "empty",
    ),
    "empty repository": (lambda tmp: EpisodeRepository(5, 10).sample(2), ValueError, "empty"),
    "corrupt checkpoint": (_corrupt_checkpoint, CheckpointError, "corrupt"),
}


def _tanh_batch():
    td = make_trajectories()
    td["action"] = torch.zeros(*td.shape, 1)
    return td


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_rejected_with_a_clear_message(case, tmp_path):
    build, error, message = CASES[case]
    with pytest.raises(error, match=message.replace("(", r"\(").replace(")", r"\)")):
        build(tmp_path)
