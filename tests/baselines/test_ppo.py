"""PPO baseline: deliberate ClipPPOLoss settings, zoo presets, learning, resume."""

import pytest

from torchrl_em import preset, train
from torchrl_em.envs.make import make_env
from torchrl_em.training.algorithms import build_algorithm


def test_clip_ppo_loss_is_set_up_as_the_usual_ppo():
    config = preset("ppo", "cartpole", "default")
    loss = build_algorithm(config, make_env("cartpole", num_envs=8)).update.loss
    assert loss.loss_critic_type == "l2"
    assert float(loss.critic_coeff) == 0.5
    assert loss.normalize_advantage
    assert not loss.entropy_bonus  # zoo CartPole: ent_coef 0
    lunar = preset("ppo", "lunarlander", "default")
    lunar_loss = build_algorithm(lunar, make_env("lunarlander", num_envs=2)).update.loss
    assert lunar_loss.entropy_bonus and float(lunar_loss.entropy_coeff) == pytest.approx(0.01)


def test_presets():
    tuned = preset("ppo", "cartpole", "default")
    assert (tuned.batch_steps, tuned.num_envs, tuned.gamma) == (256, 8, 0.98)
    assert (tuned.ppo.gae_lambda, tuned.ppo.epochs, tuned.ppo.minibatch_size) == (0.8, 20, 256)
    paper = preset("ppo", "cartpole", "paper")
    assert (paper.batch_steps, paper.hidden, paper.ppo.lr) == (800, (32, 32), 1e-3)
    with pytest.raises(ValueError, match="clip_epsilon"):
        preset("ppo", "cartpole", ppo=dict(clip_epsilon=0.0))


def test_return_improves_and_lr_anneals_through_the_harness():
    config = preset("ppo", "cartpole", "default", seed=0, iterations=40)
    result = train(config, progress=False)
    returns = [r["mean_return"] for r in result.rows if r["episodes"]]  # some finish none
    assert sum(returns[-5:]) / 5 > sum(returns[:5]) / 5 + 30, returns
    lrs = [r["lr"] for r in result.rows]
    assert lrs[0] == pytest.approx(1e-3) and lrs[-1] == pytest.approx(1e-3 / 40)
    assert all(0 <= r["clip_fraction"] <= 1 and r["kl_approx"] < 0.1 for r in result.rows)


def test_state_dict_round_trip_resumes_identically(resume_check):
    resume_check(preset("ppo", "cartpole", "default", ppo=dict(minibatch_size=64, epochs=2)))


@pytest.mark.learning
def test_tuned_ppo_learns_cartpole():
    """The tuned preset (SB3 zoo's settings) within its 100k-step budget, seed 0: the
    100-episode mean climbs from ~20 (random) to >= 185. Seed 0 ends at 189, just short of
    solving (195), with gymnasium 1.4 (seed 1 solves at 43,264 steps); the solve statistics
    over seeds are benchmarks' business (benchmarks/README.md), not a unit test's."""
    result = train(preset("ppo", "cartpole", "default", seed=0), progress=False)
    averages = [r["avg100"] for r in result.rows if r["avg100"] == r["avg100"]]
    assert averages[0] < 50
    assert max(averages) >= 185, max(averages)
