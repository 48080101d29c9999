"""PPO (Schulman et al. 2017) on TorchRL's ``ClipPPOLoss`` and ``GAE``: what a user would
pick today, set up as the usual PPO rather than with ``ClipPPOLoss``'s defaults.

Per iteration, on the collector's batch ``[n_envs, L]`` (on-policy, each step's
``action_log_prob`` recorded by the collecting policy):

1. GAE advantages ``A_t`` and value targets ``V_t^targ = A_t + V_phi(s_t)`` once, with the
   value network before the update (as SB3 and CleanRL do). An episode cut at the batch
   edge bootstraps with ``V_phi(s_L)``; a time-limit truncation with ``V_phi(s')``.
2. ``epochs`` passes over the batch in random minibatches of ``minibatch_size`` steps,
   each one Adam step (gradient norm clipped) on

   ``-min(r_t A_t, clip(r_t, 1 - eps, 1 + eps) A_t) + c_V (V_phi(s_t) - V_t^targ)^2
   - c_H H[pi_theta(.|s_t)]``, ``r_t = pi_theta(a_t|s_t) / pi_old(a_t|s_t)``,

   with ``A_t`` standardised per minibatch.

``ClipPPOLoss``'s defaults differ from that (``docs/algorithms.md``, the baselines): smooth-L1
value loss with coefficient 1, no advantage normalisation, entropy bonus 0.01. Here
``loss_critic_type="l2"``, ``critic_coeff``, ``normalize_advantage=True`` and the entropy
coefficient are passed deliberately.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

#: Diagnostics averaged over the update's minibatches.
_LOGGED = ("loss_objective", "loss_critic", "entropy", "kl_approx", "clip_fraction")


class PPO:
    """Clipped-surrogate PPO with GAE, minibatch epochs and Adam.

    Args:
        actor: a TensorDict actor over a categorical distribution (the collection policy),
            updated in place; it must record ``action_log_prob``.
        critic: a TensorDict module writing ``"state_value"`` (``[..., 1]``).

    Keyword Args:
        lr (float): Adam learning rate (3e-4 usual; 1e-4 to 3e-3). Worth tuning.
        anneal_iterations (int | None): decay ``lr`` linearly to 0 over this many
            :meth:`step` calls (SB3 zoo's ``lin_`` schedules); ``None``: constant.
        gamma (float): discount (0.99; 0.98 to 0.999).
        gae_lambda (float): GAE's lambda (0.95; 0.8 to 1). Worth tuning.
        clip_epsilon (float): clip range of the probability ratio (0.2; 0.1 to 0.3).
        epochs (int): passes over each batch (10; 3 to 30).
        minibatch_size (int): steps per Adam step (64; 32 to the batch size).
        critic_coeff (float): weight ``c_V`` of the value loss (0.5).
        entropy_coeff (float): weight ``c_H`` of the entropy bonus (0 to 0.01; 0 turns it
            off).
        max_grad_norm (float | None): gradient-norm clip (0.5, SB3's; ``None``: off).
    """

    def __init__(
        self,
        actor: nn.Module,
        critic: TensorDictModule,
        *,
        lr: float = 3e-4,
        anneal_iterations: int | None = None,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        clip_epsilon: float = 0.2,
        epochs: int = 10,
        minibatch_size: int = 64,
        critic_coeff: float = 0.5,
        entropy_coeff: float = 0.0,
        max_grad_norm: float | None = 0.5,
    ) -> None:
        if lr <= 0 or epochs < 1 or minibatch_size < 1:
            raise ValueError("lr must be positive, epochs and minibatch_size >= 1")
        if not 0 <= gae_lambda <= 1:
            raise ValueError(f"gae_lambda must lie in [0, 1], got {gae_lambda}")
        self.advantage = GAE(gamma=gamma, lmbda=gae_lambda, value_network=critic, average_gae=False)
        self.loss = ClipPPOLoss(
            actor,
            critic,
            clip_epsilon=clip_epsilon,
            entropy_bonus=entropy_coeff > 0,
            entropy_coeff=entropy_coeff if entropy_coeff > 0 else None,
            critic_coeff=critic_coeff,
            loss_critic_type="l2",
            normalize_advantage=True,
        )
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=lr, eps=1e-5)
        self.lr = lr
        self.anneal_iterations = anneal_iterations
        self.epochs = epochs
        self.minibatch_size = minibatch_size
        self.max_grad_norm = max_grad_norm
        self.updates = 0  # step() calls so far

    def step(self, batch: TensorDictBase) -> TensorDict:
        """One PPO update on ``batch`` (``[n_envs, L]``, time last).

        Returns the means over all minibatches of ``loss`` (the summed ``loss_*`` terms),
        ``loss_objective``, ``loss_critic``, ``entropy``, ``kl_approx`` and
        ``clip_fraction``, and the ``lr`` used.
        """
        if self.anneal_iterations:
            lr = self.lr * max(0.0, 1.0 - self.updates / self.anneal_iterations)
            for group in self.optimizer.param_groups:
                group["lr"] = lr
        with torch.no_grad():
            data = self.advantage(batch.copy())  # adds advantage, value_target, state_value
        data = data.reshape(-1)  # [N] steps
        n = data.shape[0]
        size = min(self.minibatch_size, n)
        params = self.optimizer.param_groups[0]["params"]
        sums = dict.fromkeys(("loss", *_LOGGED), 0.0)
        count = 0
        for _ in range(self.epochs):
            order = torch.randperm(n)
            for start in range(0, n - size + 1, size):  # drop a ragged last minibatch
                out = self.loss(data[order[start : start + size]])
                loss = sum(v for k, v in out.items() if k.startswith("loss_"))
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if self.max_grad_norm is not None:
                    torch.nn.utils.clip_grad_norm_(params, self.max_grad_norm)
                self.optimizer.step()
                sums["loss"] += loss.item()
                for key in _LOGGED:
                    if key in out.keys():
                        sums[key] += out[key].detach().mean().item()
                count += 1
        self.updates += 1
        diagnostics = {k: v / count for k, v in sums.items()}
        diagnostics["lr"] = self.optimizer.param_groups[0]["lr"]
        return TensorDict(diagnostics, batch_size=[])

    def state_dict(self) -> dict:
        """Critic weights (with the actor's, harmless to load back), Adam moments and the
        update count (it drives the learning-rate schedule)."""
        return {
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(state["updates"])
