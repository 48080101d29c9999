"""Train LEM, CBEM or TRPO from a Hydra config, as TorchRL's ``sota-implementations/ppo_trainer``.

    python examples/hydra/train.py trainer=lem env=cartpole
    python examples/hydra/train.py trainer=cbem env=lunarlander trainer.total_frames=8000

Config groups: ``env`` and ``trainer`` are ours (``torchrl_em.trainers.configs``),
``collector`` and ``logger`` TorchRL's (``torchrl.trainers.algorithms.configs``).
"""

import sys

import hydra
import torch
from hydra.utils import instantiate

import torchrl_em.trainers.configs  # noqa: F401  (registers env=..., trainer=lem|cbem|trpo)

#: Counts that must be positive integers, as ``(config group, key)``.
POSITIVE = (
    ("collector", "frames_per_batch"),
    ("trainer", "total_frames"),
    ("trainer", "mu"),
    ("env", "num_envs"),
)


def config_problems(cfg) -> list[str]:
    """The settings of ``cfg`` that no run can use, as ``group.key=value`` lines (checked
    before anything is built: TorchRL's collector turns a negative ``frames_per_batch``
    into an "integer multiplication overflow")."""
    problems = []
    for group, key in POSITIVE:
        section = cfg.get(group)
        if section is None or key not in section:
            continue
        value = section[key]
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            problems.append(f"{group}.{key}={value!r} must be a positive integer")
    return problems


@hydra.main(config_path="config", config_name="config", version_base="1.3")
def main(cfg) -> None:
    problems = config_problems(cfg)
    if problems:
        print(f"train.py: error: {'; '.join(problems)}", file=sys.stderr)
        raise SystemExit(2)
    torch.set_num_threads(1)  # collection-bound: one thread is much faster here
    trainer = instantiate(cfg.trainer)
    trainer.train()
    returns = trainer.returns  # mean return of the episodes each batch completed
    print(f"frames {trainer.collected_frames}  batches {len(returns)}")
    print(f"first mean return {returns[0]:.1f}  final mean return {returns[-1]:.1f}")


if __name__ == "__main__":
    main()
