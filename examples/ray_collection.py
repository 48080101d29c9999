"""LEM with experience collected by Ray actors (TorchRL's ``RayCollector``), on CartPole.

Each Ray actor runs a TorchRL ``Collector`` over its own vector env; every batch stacks
one rollout per actor, ``[actors, envs, L]``, and the episode repository assembles whole
episodes per environment row as usual. After each LEM update (Algorithm 2) the new
policy weights go to every actor before it collects again (``update_after_each_batch``).

Needs the extra: ``pip install "torchrl-em[ray]"``. By default a Ray instance starts on
this machine. To use a cluster instead:

1. on the head node: ``ray start --head --port=6379``; on each worker node:
   ``ray start --address=<head-ip>:6379``. Every node needs the same Python environment
   with ``torchrl-em`` installed (or pass a ``runtime_env`` in ``ray_init_config``, e.g.
   ``{"pip": ["torchrl-em"]}`` or ``{"py_modules": [torchrl_em]}``);
2. run this script anywhere on the cluster with ``--address auto`` (or
   ``--address ray://<head-ip>:10001`` from outside it, through Ray Client), and raise
   ``--actors`` to the number of CPUs you want collecting (one CPU per actor).

    python examples/ray_collection.py --iterations 20 --actors 2 [--address auto]
"""

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.collectors.distributed import RayCollector

from torchrl_em.envs import env_factory, make_env
from torchrl_em.models import make_categorical_actor
from torchrl_em.objectives import LEMLoss
from torchrl_em.trainers import LEMTrainer

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="LEM on CartPole with Ray collectors")
    parser.add_argument("--iterations", type=int, default=20, help="collected batches")
    parser.add_argument("--actors", type=int, default=2, help="Ray collector actors")
    parser.add_argument("--envs", type=int, default=4, help="environments per actor")
    parser.add_argument("--address", default=None, help="Ray cluster ('auto', 'ray://...')")
    args = parser.parse_args()
    torch.set_num_threads(1)  # collection-bound: one thread is much faster here
    torch.manual_seed(0)
    T, b = 200, 800  # episode cap, steps per batch (all actors together)

    make = env_factory("cartpole", num_envs=args.envs, max_steps=T)  # picklable
    actor = make_categorical_actor(make_env("cartpole", num_envs=1), hidden=(32, 32))
    collector = RayCollector(
        [make] * args.actors,
        actor,  # the learner's copy; actors receive its weights
        frames_per_batch=b,  # per batch, split evenly across the actors
        total_frames=b * args.iterations,  # RayCollector takes -1 literally: give a budget
        sync=True,  # one batch = one rollout from every actor
        update_after_each_batch=True,  # push the updated weights before each rollout
        collector_class=Collector,
        collector_kwargs={"auto_register_policy_transforms": False},
        # address None: the cluster in RAY_ADDRESS, else one `ray start`ed on this machine,
        # else a new local Ray instance (ray.init's rules).
        # log_to_driver False: keep each actor's startup banner off this console.
        ray_init_config={"address": args.address, "log_to_driver": False},
        remote_configs={"num_cpus": 1, "memory": 1024**3},
    )
    collector.set_seed(0)  # chained: every actor's environments get distinct seeds
    collector.update_policy_weights_()  # the actors start from the learner's weights
    trainer = LEMTrainer(
        collector=collector,
        total_frames=b * args.iterations,
        loss_module=LEMLoss(actor, gamma=0.99),
        lr=1e-2,
        delta=1e-2,
        mu=20,
        max_steps=T,
        progress_bar=False,
    )
    trainer.train()  # shuts the collector (and its actors) down at the end

    returns = trainer.returns  # mean return of the episodes each batch completed
    for i in range(0, len(returns), 5):
        print(f"batch {i + 1:3d}  mean return {returns[i]:6.1f}")
    print(f"frames {trainer.collected_frames}  batches {len(returns)}  actors {args.actors}")
    print(f"first mean return {returns[0]:.1f}  final mean return {returns[-1]:.1f}")
