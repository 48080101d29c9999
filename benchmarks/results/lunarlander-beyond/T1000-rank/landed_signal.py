"""Landed-state signal of LEM's per-step weights (eq. 26's R_hat) on a stalled checkpoint.

Under return_transform "shift" and "rank": the weight of "do nothing" minus that of a
side-engine push at landed states (both legs down), against the spread of the weights at
flying states. Output of the session-10 run: landed_signal.txt.

    python benchmarks/results/lunarlander-beyond/T1000-rank/landed_signal.py \
        benchmarks/results/lunarlander-beyond/T1000-gamma/runs/lem-gae-T1000-gamma999-seed1000-tuning/checkpoint.pt
"""

import sys

import torch

from torchrl_em.data.episodes import EpisodeRepository
from torchrl_em.envs.make import make_env
from torchrl_em.experiments.evaluate import config_from_dict
from torchrl_em.objectives.lem import RETURN_TRANSFORMS, LEMLoss
from torchrl_em.training.algorithms import build_algorithm
from torchrl_em.training.checkpoint import load_checkpoint

NOOP, LEFT, RIGHT = 0, 1, 3  # LunarLander's discrete actions (2 is the main engine)


def main(path: str) -> None:
    state = load_checkpoint(path)
    config = config_from_dict(state["config"])
    algorithm = build_algorithm(
        config, make_env(config.env, num_envs=1, max_steps=config.max_steps)
    )
    algorithm.policy.load_state_dict(state["policy"])
    algorithm.update.load_state_dict(state["update"])
    repository = EpisodeRepository(config.repository_capacity, config.max_steps)
    repository.load_state_dict(state["repository"])
    torch.manual_seed(0)
    batch = repository.sample(config.mu)
    mask = batch["collector", "mask"]
    advantage, _ = algorithm.update.critic.advantages(batch, mask)
    advantage = advantage[mask]
    observation = batch["observation"][mask]
    landed = (observation[:, 6] > 0.5) & (observation[:, 7] > 0.5)
    action = batch["action"][mask]
    if action.dim() > 1:  # one-hot actions
        action = action.argmax(-1)
    print(f"{int(mask.sum())} steps, {landed.float().mean():.2f} landed (both legs down)")
    side = (action == LEFT) | (action == RIGHT)
    for name in ("shift", "rank"):
        credit = RETURN_TRANSFORMS[name](advantage)
        first = config.lem.lambda_init * float(credit.max() - credit.min())  # search start
        for label, lmbda in (
            ("lambda_init x spread", first),
            ("floor (adapt_lambda)", first * 1e-6),
        ):
            weights = LEMLoss.modified_rewards(credit, lmbda)
            margin = weights[landed & (action == NOOP)].mean() - weights[landed & side].mean()
            spread = weights[~landed].std()
            print(
                f"{name:5s} {label:22s} landed: w(noop) - w(side) = {float(margin):+.4f}; "
                f"sd of w when flying {float(spread):.4f}; ratio {float(margin / spread):+.4f}"
            )


if __name__ == "__main__":
    main(sys.argv[1])
