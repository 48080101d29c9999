"""CBEM (paper Algorithm 1) on CartPole with ``CBEMTrainer``, a TorchRL algorithm trainer.

``CBEMTrainer`` is a ``torchrl.trainers.Trainer``: each batch of ``b`` steps feeds the whole
episodes it completes into the repository ``D``; ``mu`` of them go to CBEM's
Bayesian-quadrature gradient (eq. 8-12) and trust-region step with a line search (eq. 15-16).

    python examples/trainer_cbem.py --iterations 30 [--log-dir logs]
"""

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.record.loggers import CSVLogger

from torchrl_em.envs import make_env
from torchrl_em.models import make_categorical_actor
from torchrl_em.trainers import CBEMTrainer

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="CBEM on CartPole with CBEMTrainer")
    parser.add_argument("--iterations", type=int, default=30, help="collected batches")
    parser.add_argument("--log-dir", default=None, help="write CSV logs under this folder")
    args = parser.parse_args()
    torch.set_num_threads(1)  # collection-bound: one thread is much faster here
    torch.manual_seed(0)
    T, b = 200, 800  # episode cap, steps per batch

    env = make_env("cartpole", num_envs=8, max_steps=T, seed=0)
    actor = make_categorical_actor(env, hidden=(32, 32))  # softmax(MLP(s)), Table I
    collector = Collector(
        env, actor, frames_per_batch=b, total_frames=-1, auto_register_policy_transforms=False
    )
    trainer = CBEMTrainer(
        collector=collector,
        total_frames=b * args.iterations,
        actor_network=actor,
        delta=1e-2,  # trust region; Table I's 1e-4 learns CartPole in more batches
        mu=20,  # episodes per update
        max_steps=T,
        logger=CSVLogger("trainer_cbem", log_dir=args.log_dir) if args.log_dir else None,
        progress_bar=False,
    )
    trainer.train()

    returns = trainer.returns  # mean return of the episodes each batch completed
    for i in range(0, len(returns), 5):
        print(f"batch {i + 1:3d}  mean return {returns[i]:6.1f}")
    print(f"frames {trainer.collected_frames}  batches {len(returns)}")
    print(f"first mean return {returns[0]:.1f}  final mean return {returns[-1]:.1f}")
