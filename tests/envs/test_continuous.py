"""Continuous-action tasks (beyond the paper): the env table, Gaussian actors chosen from
the action spec, every algorithm building and running on them, and MuJoCo behind its
optional extra."""

from __future__ import annotations

import importlib.util
import math

import pytest
import torch
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type
from torchrl.modules import IndependentNormal, TanhNormal

from torchrl_em import train
from torchrl_em.envs import ENVS, make_env
from torchrl_em.functional import policy_distribution
from torchrl_em.functional.policy import gaussian_parameters
from torchrl_em.models import make_actor
from torchrl_em.training import PRESETS, preset
from torchrl_em.training.algorithms import build_algorithm

CONTINUOUS = {  # name -> (observation size, action size)
    "pendulum": (3, 1),
    "lunarlander-continuous": (8, 2),
    "bipedalwalker-continuous": (24, 4),
}
MUJOCO = {"hopper": (11, 3), "halfcheetah": (17, 6)}
HAS_MUJOCO = importlib.util.find_spec("mujoco") is not None
SKIP_MUJOCO = "MuJoCo tasks need the optional extra: pip install 'torchrl-em[mujoco]'"


def _check_continuous_env(name, obs_dim, act_dim, max_steps=200):
    env = make_env(name, num_envs=2, seed=0, max_steps=max_steps)
    assert isinstance(env.action_spec, Bounded)
    assert env.action_spec.shape == (2, act_dim)
    assert env.observation_spec["observation"].shape == (2, obs_dim)
    check_env_specs(env)
    actor = make_actor(env, (8,))
    with set_exploration_type(ExplorationType.RANDOM):
        rollout = env.rollout(5, actor)
    assert rollout["action"].shape == (2, 5, act_dim)
    assert torch.isfinite(rollout["next", "reward"]).all()
    assert type(policy_distribution(actor, rollout)) is IndependentNormal
    env.close()


@pytest.mark.parametrize("name", sorted(CONTINUOUS))
def test_continuous_envs_have_native_bounded_actions(name):
    _check_continuous_env(name, *CONTINUOUS[name])
    assert not ENVS[name].discretize


def test_out_of_range_actions_are_clipped_by_the_task():
    """A Normal policy's samples reach the env unclipped; Pendulum clips its torque to
    [-2, 2] itself, so 100 and 2 give the same step."""
    rewards = []
    for torque in (2.0, 100.0):
        env = make_env("pendulum", num_envs=1, seed=3)
        td = env.reset()
        td["action"] = torch.full((1, 1), torque)
        rewards.append(env.step(td)["next", "reward"])
    torch.testing.assert_close(rewards[0], rewards[1])


def test_every_trajectory_algorithm_and_ppo_build_a_gaussian_policy_on_pendulum():
    env = make_env("pendulum", num_envs=2)
    td = env.reset()
    for algo, expected in (
        ("lem", IndependentNormal),
        ("cbem", IndependentNormal),
        ("trpo", IndependentNormal),
        ("reinforce", IndependentNormal),
        ("ppo", TanhNormal),
    ):
        algorithm = build_algorithm(preset(algo, "pendulum"), env)
        dist = policy_distribution(algorithm.policy, td)
        assert type(dist) is expected, algo
        if expected is TanhNormal:  # squashed onto Pendulum's [-2, 2]
            assert float(dist.high.max()) == 2.0 and float(dist.low.min()) == -2.0


@pytest.mark.parametrize("algo", ["lem", "ppo"])
def test_the_log_std_settings_reach_the_policy(algo):
    """``log_std`` / ``init_log_std`` build the Gaussian's scale; the defaults keep a
    state-independent sigma of 1 (rllab's), and a discrete task ignores both."""
    env = make_env("pendulum", num_envs=2)
    td = env.reset()
    td2 = td.clone()
    td2["observation"] = td["observation"] + 1.0  # other states

    def scales(config):
        policy = build_algorithm(config, env).policy
        return [gaussian_parameters(policy_distribution(policy, x))[1].exp() for x in (td, td2)]

    default = scales(preset(algo, "pendulum", seed=0))
    torch.testing.assert_close(default[0], torch.ones_like(default[0]))
    assert torch.equal(default[0], default[1])  # one vector for every state
    low = scales(preset(algo, "pendulum", seed=0, init_log_std=-2.0))
    torch.testing.assert_close(low[0], torch.full_like(low[0], math.exp(-2.0)))
    state = scales(preset(algo, "pendulum", seed=0, log_std="state_dependent"))
    assert not torch.allclose(state[0], state[1])  # a function of the state
    with pytest.raises(ValueError, match="log_std"):
        preset(algo, "pendulum", log_std="per_state")
    cartpole = make_env("cartpole", num_envs=2)
    policy = build_algorithm(preset("lem", "cartpole", log_std="state_dependent"), cartpole).policy
    assert policy_distribution(policy, cartpole.reset()).logits.shape[-1] == 2


def test_continuous_tasks_have_defaults_and_no_paper_presets():
    tasks = ("pendulum", "lunarlander-continuous-t200", "bipedalwalker-continuous-t200", *MUJOCO)
    for env in tasks:
        for algo in ("lem", "cbem", "trpo", "ppo", "reinforce"):
            assert (algo, env, "default") in PRESETS, (algo, env)
            assert preset(algo, env).env == env
        assert not any((a, e) == ("dqn", env) for a, e, _ in PRESETS)  # DQN: discrete only
        assert not any((e, n) == (env, "paper") for _, e, n in PRESETS)  # not in Table I
    assert preset("trpo", "hopper").max_steps == 1000


@pytest.mark.parametrize("algo", ["lem", "cbem", "trpo", "ppo"])
def test_two_training_iterations_on_pendulum(algo):
    config = preset(algo, "pendulum", seed=0, iterations=2, batch_steps=400, num_envs=2, mu=2)
    if algo == "trpo":
        config = preset(
            algo, "pendulum", seed=0, iterations=2, batch_steps=400, num_envs=2, mu=2, capacity=2
        )
    result = train(config, progress=False)
    assert [r["iteration"] for r in result.rows] == [1, 2]
    assert all(math.isfinite(r["mean_return"]) for r in result.rows)
    assert all(r["episodes"] == 2 for r in result.rows)  # Pendulum episodes: 200 steps
    if algo != "ppo":
        delta = config.algo_config.delta
        applied = [r for r in result.rows if r["status"] == "accepted"]
        assert applied, [r["status"] for r in result.rows]
        assert all(0 < r["kl"] <= delta * (1 + 1e-4) for r in applied)


@pytest.mark.skipif(not HAS_MUJOCO, reason=SKIP_MUJOCO)
@pytest.mark.parametrize("name", sorted(MUJOCO))
def test_mujoco_envs(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to ./MUJOCO_LOG.TXT
    _check_continuous_env(name, *MUJOCO[name], max_steps=1000)


def test_mujoco_env_without_the_extra_names_it(monkeypatch):
    import torchrl_em.envs.make as make_module

    real = make_module.importlib.util.find_spec
    monkeypatch.setattr(  # as if mujoco were not installed (CI installs the extra)
        make_module.importlib.util,
        "find_spec",
        lambda name, *args: None if name == "mujoco" else real(name, *args),
    )
    with pytest.raises(ImportError, match=r"torchrl-em\[mujoco\]"):
        make_env("hopper")
