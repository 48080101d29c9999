"""Natural-gradient REINFORCE from our trust-region engine (remark under the paper's eq. 27).

The paper notes that CBEM's update (eq. 16) with the kernel ``C = I`` *is* the natural
policy gradient variant of REINFORCE (eq. 27). :func:`trust_region_step` takes any
gradient, so that variant is ten lines: the REINFORCE gradient ``g = sum_i grad log
Pr(xi_i) (R_i - mean R)`` (eq. 27 with a mean baseline), then ``Delta = CG(A, g)`` on the
KL Hessian ``A`` and a line search until the mean state KL ``D1 <= delta`` (eq. 13-16).
Here it trains through a stock ``torchrl.trainers.Trainer``.

    python examples/natural_reinforce.py --iterations 30
"""

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.trainers import Trainer

from torchrl_em.data import MASK_KEY, REWARD_KEY, EpisodeRepository
from torchrl_em.envs import make_env
from torchrl_em.functional import (
    detached_distribution,
    discounted_returns,
    policy_distribution,
    trajectory_log_prob,
)
from torchrl_em.models import make_categorical_actor
from torchrl_em.optimizers import flat_concat, trust_region_step
from torchrl_em.optimizers.trust_region import policy_kl_functions
from torchrl_em.trainers import EpisodeUpdateStepper, register_episode_repository


class NaturalReinforce:
    """REINFORCE's gradient (eq. 27) stepped by the trust-region engine (eq. 16, C = I)."""

    def __init__(self, actor, *, delta: float, gamma: float = 0.99):
        self.actor, self.delta, self.gamma = actor, delta, gamma

    def step(self, episodes):  # [mu, T] whole episodes
        mask = episodes[MASK_KEY]  # [mu, T]
        dist = policy_distribution(self.actor, episodes)
        reference = detached_distribution(dist)  # pi_theta, fixed during the step
        returns = discounted_returns(episodes[REWARD_KEY], mask, self.gamma)  # [mu]
        log_pr = trajectory_log_prob(dist, episodes["action"], mask)  # [mu]
        params = list(self.actor.parameters())
        g = flat_concat(torch.autograd.grad((log_pr * (returns - returns.mean())).sum(), params))

        # D1(theta, theta') of eq. 13 at the parameters being tried, as CBEM measures it
        kl, _ = policy_kl_functions(self.actor, episodes, mask, reference)
        return trust_region_step(params, g, kl, delta=self.delta)  # CG + line search


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="natural-gradient REINFORCE on CartPole")
    parser.add_argument("--iterations", type=int, default=30, help="collected batches")
    args = parser.parse_args()
    torch.set_num_threads(1)  # collection-bound: one thread is much faster here
    torch.manual_seed(0)
    T, b, mu = 200, 800, 20  # episode cap, steps per batch, episodes per update

    env = make_env("cartpole", num_envs=8, max_steps=T, seed=0)
    actor = make_categorical_actor(env, hidden=(32, 32))
    collector = Collector(
        env, actor, frames_per_batch=b, total_frames=-1, auto_register_policy_transforms=False
    )
    trainer = Trainer(
        collector=collector,
        total_frames=b * args.iterations,
        frame_skip=1,
        optim_steps_per_batch=1,
        loss_module=actor,
        optimization_stepper=EpisodeUpdateStepper(NaturalReinforce(actor, delta=1e-2)),
        progress_bar=False,
    )
    # capacity = mu: REINFORCE is on-policy, so update on the latest mu finished episodes
    episodes = register_episode_repository(
        trainer, EpisodeRepository(capacity=mu, max_steps=T), mu=mu
    )
    trainer.train()

    returns = [h["mean_return"] for h in episodes.history]  # one mean per batch
    for i in range(0, len(returns), 5):
        print(f"batch {i + 1:3d}  mean return {returns[i]:6.1f}")
    print(f"frames {trainer.collected_frames}  batches {len(returns)}")
    print(f"first mean return {returns[0]:.1f}  final mean return {returns[-1]:.1f}")
