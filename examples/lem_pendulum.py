"""LEM on Pendulum-v1 (continuous torque) with a Gaussian policy: beyond the paper, through
the same LEMLoss, lambda search and episode repository as the discrete examples.

The policy is ``N(mu_theta(s), sigma^2)``, a tanh-MLP mean and one state-independent
log-std (rllab / DBQPG's parameterisation); the env clips the sampled torque to [-2, 2].
Pendulum's returns are negative, so LEM shifts each batch's returns to start at 0.

    python examples/lem_pendulum.py [--iterations 60]
"""

import argparse

import torch
from torchrl.collectors import Collector

from torchrl_em.data import MASK_KEY, REWARD_KEY, EpisodeRepository
from torchrl_em.envs import make_env
from torchrl_em.functional import undiscounted_returns
from torchrl_em.models import make_gaussian_actor
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import LEM

if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--iterations", type=int, default=60)
    iterations = parser.parse_args().iterations
    torch.set_num_threads(1)  # collection-bound: one thread is much faster here
    torch.manual_seed(0)
    T, b, mu = 200, 2000, 10  # every Pendulum episode lasts T steps: b / T = mu episodes

    env = make_env("pendulum", num_envs=10, max_steps=T, seed=0)
    actor = make_gaussian_actor(env, hidden=(32, 32))  # Normal, state-independent log-std
    collector = Collector(
        env,
        actor,
        frames_per_batch=b,
        total_frames=b * iterations,
        auto_register_policy_transforms=False,
    )
    repository = EpisodeRepository(capacity=mu, max_steps=T)  # whole episodes only

    loss = LEMLoss(actor, gamma=0.99, return_transform="shift")  # eq. 24-25
    lem = LEM(loss, torch.optim.Adam(loss.parameters(), lr=1e-2), delta=1e-2)  # Algorithm 2

    first = final = None
    for iteration, batch in enumerate(collector, 1):
        episodes = repository.extend(batch)  # [E, T] finished episodes, or None
        info = lem.step(repository.sample(mu))  # lambda search: KL(theta, theta') <= delta
        if episodes is not None:
            final = undiscounted_returns(episodes[REWARD_KEY], episodes[MASK_KEY]).mean().item()
            first = final if first is None else first
            if iteration % 10 == 0:
                print(
                    f"iteration {iteration:3d}  mean return {final:7.1f}  "
                    f"lambda {info['lambda'].item():g}  kl {info['kl'].item():.2e}"
                )
    collector.shutdown()
    print(f"first mean return {first:.1f}  final mean return {final:.1f}")
