"""DQN baseline: exploration, target-network copies, Q-learning through the harness, resume."""

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tests.baselines.conftest import collect, parameters
from torchrl_em import preset, train
from torchrl_em.baselines import DQN
from torchrl_em.envs.make import make_env
from torchrl_em.models import make_qvalue_actor
from torchrl_em.training.algorithms import build_algorithm


def test_preset_follows_table_1():
    config = preset("dqn", "cartpole")
    assert (config.dqn.lr, config.dqn.epsilon, config.hidden) == (1e-3, 0.1, (32, 32))


def test_collection_policy_is_epsilon_greedy():
    config = preset("dqn", "cartpole")
    env = make_env("cartpole", num_envs=1, seed=0)
    algorithm = build_algorithm(config, env)
    obs = TensorDict({"observation": torch.randn(20_000, 4)}, [20_000])
    greedy = algorithm.update.qvalue_actor(obs.clone())["action"]
    with set_exploration_type(ExplorationType.RANDOM):
        acted = algorithm.policy(obs.clone())["action"]
    # a random action with probability 0.1, which is the greedy one half the time
    assert 0.035 < (acted != greedy).float().mean() < 0.065
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(algorithm.policy(obs.clone())["action"], greedy)


def test_target_network_is_copied_every_interval():
    torch.manual_seed(0)
    config = preset("dqn", "cartpole")
    env = make_env("cartpole", num_envs=8, seed=0)
    qvalue_actor = make_qvalue_actor(env)
    update = DQN(qvalue_actor, learning_starts=0, gradient_steps=7, target_update_interval=10)
    _, (batch,) = collect(config, build_algorithm(config, env), 1)
    online = update.loss.value_network_params
    target = update.loss.target_value_network_params
    start = target.clone()
    update.step(batch)  # 7 gradient steps: no copy yet
    assert (target == start).all()
    assert not (online.data == target).all()
    update.step(batch)  # steps 8-14: copied at step 10, then 4 more steps
    assert not (target == start).all()
    assert not (online.data == target).all()
    update.gradient_steps = 6  # steps 15-20: copied at step 20
    update.step(batch)
    assert (online.data == target).all()
    assert update.updates == 20


def test_q_values_change_and_fit_through_the_harness():
    config = preset("dqn", "cartpole", seed=0, iterations=12)
    result = train(config, progress=False)
    rows = result.rows
    assert [r["updates"] for r in rows][:3] == [0, 100, 200]  # learning starts at 1000
    assert [r["status"] for r in rows][:3] == ["waiting", "updated", "updated"]
    # Q(s, a) grows from ~0 towards the discounted return of a surviving pole
    q = [r["q_mean"] for r in rows[1:]]
    assert q[-1] > q[0] + 5, q
    assert rows[-1]["q_mean"] < 1 / (1 - config.gamma)
    returns = [r["mean_return"] for r in rows]
    assert max(returns[-4:]) > returns[0] + 5, returns


def test_the_online_network_is_the_one_collecting():
    config = preset("dqn", "cartpole", dqn=dict(learning_starts=0, gradient_steps=50))
    env = make_env("cartpole", num_envs=8, seed=0)
    algorithm = build_algorithm(config, env)
    before = parameters(algorithm.policy)
    _, (batch,) = collect(config, algorithm, 1)
    obs = batch.select("observation")[0]
    q_before = algorithm.update.qvalue_actor(obs.clone())["action_value"]
    algorithm.update.step(batch)
    q_after = algorithm.policy(obs.clone())["action_value"]
    assert not torch.allclose(q_before, q_after)
    assert not all(
        torch.equal(a, b) for a, b in zip(before, parameters(algorithm.policy), strict=True)
    )


def test_state_dict_round_trip_resumes_identically(resume_check):
    resume_check(preset("dqn", "cartpole", dqn=dict(learning_starts=1000, gradient_steps=20)))


def test_unwritten_buffer_slots_are_zeros_so_a_checkpoint_stays_finite():
    # Freed NaN memory is what a fresh allocation of the same size often gets back; a
    # buffer allocated with ``torch.empty`` would then checkpoint NaN it never stored.
    config = preset("dqn", "cartpole")
    env = make_env("cartpole", num_envs=2, seed=0)
    _, (batch,) = collect(config, build_algorithm(config, env), 1)
    for _ in range(5):
        update = DQN(make_qvalue_actor(env), buffer_size=2000)
        transitions = batch.numel()
        junk = torch.full((2000, 4), float("nan"))
        del junk
        update.step(batch)
        stored = TensorDict(update.state_dict()["buffer"]["_storage"]["_storage"], [2000])
        assert 0 < transitions < 2000
        for value in stored.values(True, True):
            assert torch.isfinite(value.float()).all()
            assert (value[transitions:] == 0).all()
