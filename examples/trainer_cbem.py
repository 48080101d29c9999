"""CBEM (paper Algorithm 1) trained by a stock ``torchrl.trainers.Trainer`` on CartPole.

The Trainer collects ``b`` steps per batch; an ``EpisodeRepositoryHook`` keeps the whole
episodes they complete (the repository ``D``) and hands ``mu`` of them to the
``EpisodeUpdateStepper``, which runs CBEM: the Bayesian-quadrature policy gradient
(eq. 8-12) and a conjugate-gradient trust-region step with a line search (eq. 15-16).

    python examples/trainer_cbem.py --iterations 30 [--log-dir logs]
"""

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.record.loggers import CSVLogger
from torchrl.trainers import Trainer

from torchrl_em.data import EpisodeRepository
from torchrl_em.envs import make_env
from torchrl_em.models import make_categorical_actor
from torchrl_em.optimizers import CBEM
from torchrl_em.trainers import EpisodeUpdateStepper, register_episode_repository

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="CBEM on CartPole through torchrl's Trainer")
    parser.add_argument("--iterations", type=int, default=30, help="collected batches")
    parser.add_argument("--log-dir", default=None, help="write CSV logs under this folder")
    args = parser.parse_args()
    torch.set_num_threads(1)  # collection-bound: one thread is much faster here
    torch.manual_seed(0)
    T, b, mu = 200, 800, 20  # episode cap, steps per batch, episodes per update

    env = make_env("cartpole", num_envs=8, max_steps=T, seed=0)
    actor = make_categorical_actor(env, hidden=(32, 32))  # softmax(MLP(s)), Table I
    collector = Collector(
        env, actor, frames_per_batch=b, total_frames=-1, auto_register_policy_transforms=False
    )
    # Table I's delta is 1e-4; 1e-2 learns CartPole in fewer batches for a short demo.
    cbem = CBEM(actor, delta=1e-2, gamma=0.99)

    trainer = Trainer(
        collector=collector,
        total_frames=b * args.iterations,
        frame_skip=1,
        optim_steps_per_batch=1,  # one CBEM update per batch
        loss_module=actor,  # CBEM has no LossModule: the Trainer only checkpoints this
        optimization_stepper=EpisodeUpdateStepper(cbem),
        logger=CSVLogger("trainer_cbem", log_dir=args.log_dir) if args.log_dir else None,
        log_interval=0,  # log every batch
        progress_bar=False,
    )
    episodes = register_episode_repository(
        trainer, EpisodeRepository(capacity=mu, max_steps=T), mu=mu
    )
    trainer.train()

    returns = [h["episode_return"] for h in episodes.history]  # one mean per batch
    for i in range(0, len(returns), 5):
        print(f"batch {i + 1:3d}  mean return {returns[i]:6.1f}")
    print(f"frames {trainer.collected_frames}  batches {len(returns)}")
    print(f"first mean return {returns[0]:.1f}  final mean return {returns[-1]:.1f}")
