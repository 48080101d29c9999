"""LEM on CartPole with TorchRL pieces only: a Collector, the episode repository, LEMLoss.

Reads top to bottom: build the env and the policy, collect b steps per iteration, keep
whole episodes, and run the lambda-searched LEM update (paper Algorithm 2) on mu of them.

    python examples/lem_cartpole.py
"""

import torch
from torchrl.collectors import Collector

from torchrl_em.data import MASK_KEY, REWARD_KEY, EpisodeRepository
from torchrl_em.envs import make_env
from torchrl_em.functional import undiscounted_returns
from torchrl_em.models import make_categorical_actor
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import LEM

if __name__ == "__main__":
    torch.set_num_threads(1)  # collection-bound: one thread is much faster here
    torch.manual_seed(0)
    T, b, mu, iterations = 200, 800, 20, 60

    env = make_env("cartpole", num_envs=8, max_steps=T, seed=0)
    actor = make_categorical_actor(env, hidden=(32, 32))  # softmax(MLP(s)), Table I
    collector = Collector(
        env,
        actor,
        frames_per_batch=b,
        total_frames=b * iterations,
        auto_register_policy_transforms=False,
    )
    repository = EpisodeRepository(capacity=mu, max_steps=T)  # whole episodes only

    loss = LEMLoss(actor, gamma=0.99)  # eq. 24-25, target W(e R / lambda) - 1
    lem = LEM(loss, torch.optim.Adam(loss.parameters(), lr=1e-2), delta=1e-2)  # Algorithm 2

    for iteration, batch in enumerate(collector, 1):
        episodes = repository.extend(batch)  # [E, T] finished episodes, or None
        info = lem.step(repository.sample(mu))  # lambda search: KL(theta, theta') <= delta
        if episodes is not None and iteration % 10 == 0:
            returns = undiscounted_returns(episodes[REWARD_KEY], episodes[MASK_KEY])
            print(
                f"iteration {iteration:3d}  mean return {returns.mean():6.1f}  "
                f"lambda {info['lambda'].item():g}  kl {info['kl'].item():.2e}"
            )
    collector.shutdown()
