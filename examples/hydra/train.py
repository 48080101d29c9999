"""Train LEM, CBEM or TRPO from a Hydra config, as TorchRL's ``sota-implementations/ppo_trainer``.

    python examples/hydra/train.py trainer=lem env=cartpole
    python examples/hydra/train.py trainer=cbem env=lunarlander trainer.total_frames=8000

Config groups: ``env`` and ``trainer`` are ours (``torchrl_em.trainers.configs``),
``collector`` and ``logger`` TorchRL's (``torchrl.trainers.algorithms.configs``).
"""

import hydra
import torch
from hydra.utils import instantiate

import torchrl_em.trainers.configs  # noqa: F401  (registers env=..., trainer=lem|cbem|trpo)


@hydra.main(config_path="config", config_name="config", version_base="1.3")
def main(cfg) -> None:
    torch.set_num_threads(1)  # collection-bound: one thread is much faster here
    trainer = instantiate(cfg.trainer)
    trainer.train()
    returns = trainer.returns  # mean return of the episodes each batch completed
    print(f"frames {trainer.collected_frames}  batches {len(returns)}")
    print(f"first mean return {returns[0]:.1f}  final mean return {returns[-1]:.1f}")


if __name__ == "__main__":
    main()
