"""Baselines from TorchRL's own losses, not rewritten: REINFORCE (``ReinforceLoss``), DQN
(``DQNLoss``) and PPO (``ClipPPOLoss`` + ``GAE``). TRPO+GAE, which TorchRL lacks, is in
:mod:`torchrl_em.optimizers` on the trust-region engine shared with CBEM."""

from torchrl_em.baselines.dqn import DQN, epsilon_greedy
from torchrl_em.baselines.ppo import PPO
from torchrl_em.baselines.reinforce import Reinforce

__all__ = ["DQN", "PPO", "Reinforce", "epsilon_greedy"]
