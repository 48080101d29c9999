"""REINFORCE with a learned state-value baseline, on TorchRL's ``ReinforceLoss``.

The paper's first-order baseline (Williams 1992; rllab's VPG). Per iteration, on the
collector's latest batch of ``b`` steps:

``A_t = G_t - V_phi(s_t)``, with ``G_t = sum_k gamma^k r_{t+k}`` the Monte-Carlo return
to go, then one gradient step on ``-mean_t log pi_theta(a_t|s_t) A_t`` (the policy
gradient) and ``mean_t (V_phi(s_t) - G_t)^2`` (the baseline's regression).

Why TD(1) and why the raw batch:

- ``G_t`` is TorchRL's TD(1) estimator (:class:`~torchrl.objectives.value.TD1Estimator`):
  it sums rewards to the episode's end, exactly the Monte-Carlo return, and bootstraps
  with ``V_phi(s')`` only where an episode is cut: at a time limit
  (``("next", "truncated")``) or at the batch edge. That is classic REINFORCE with a
  baseline; GAE with ``lambda = 1`` computes the same target.
- REINFORCE is on-policy with no importance weights, so it must learn from the steps the
  current policy just collected. The collector's batch ``[n_envs, L]`` is exactly that;
  the episode repository would mix in older policies' episodes once episodes outlast a
  batch (CartPole: 20 episodes of 200 steps span five batches of 800). Episodes cut at a
  batch edge are handled by the bootstrap above. :meth:`Reinforce.step` also accepts
  padded episodes ``[mu, T]``: ``ReinforceLoss`` then averages over the valid steps only
  (its ``_reduce_loss`` reads ``("collector", "mask")``).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives import ReinforceLoss
from torchrl.objectives.utils import ValueEstimators

from torchrl_em.data.episodes import MASK_KEY


class Reinforce:
    """REINFORCE with a value baseline: ``ReinforceLoss`` + TD(1) targets + Adam.

    Args:
        actor: a TensorDict actor over a categorical distribution (it writes ``"logits"``
            and reads ``"observation"``), updated in place.
        critic: a TensorDict module writing ``"state_value"`` (``[..., 1]``), the
            baseline ``V_phi``.

    Keyword Args:
        lr (float): Adam learning rate of the policy. Table I: 1e-3 (1e-4 to 1e-2).
        value_lr (float): Adam learning rate of the baseline (1e-4 to 1e-2).
        value_steps (int): Adam steps on the baseline per iteration, the first shared
            with the policy step (1 = plain ``ReinforceLoss``; 1 to ~20 fit the baseline
            better, as rllab's least-squares baseline does).
        gamma (float): discount of ``G_t`` (0.99).
        normalize_advantage (bool): standardise ``A_t`` over the batch's valid steps
            (rllab VPG's ``center_adv``, its default). Not in ``ReinforceLoss``, done here.
        max_grad_norm (float | None): clip the policy's gradient norm (``None``: no clip).

    Example:
        >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
        >>> from torchrl_em.baselines import Reinforce
        >>> from torchrl_em.envs import make_env
        >>> from torchrl_em.models import make_categorical_actor, make_state_value_network
        >>> env = make_env("cartpole", num_envs=4, seed=0)
        >>> actor = make_categorical_actor(env)
        >>> update = Reinforce(actor, make_state_value_network(env), lr=1e-3)
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     batch = env.rollout(50, actor, break_when_any_done=False)  # [envs, steps]
        >>> info = update.step(batch)  # one policy step, value_steps baseline steps
        >>> bool(info["loss"].isfinite())
        True
    """

    def __init__(
        self,
        actor: nn.Module,
        critic: TensorDictModule,
        *,
        lr: float = 1e-3,
        value_lr: float = 1e-3,
        value_steps: int = 1,
        gamma: float = 0.99,
        normalize_advantage: bool = True,
        max_grad_norm: float | None = None,
    ) -> None:
        if not (lr > 0 and value_lr > 0):
            raise ValueError(f"learning rates must be positive, got lr={lr}, value_lr={value_lr}")
        if value_steps < 1:
            raise ValueError(f"value_steps must be >= 1, got {value_steps}")
        self.loss = ReinforceLoss(actor, critic, loss_critic_type="l2")
        self.loss.make_value_estimator(ValueEstimators.TD1, gamma=gamma)
        params = dict(self.loss.named_parameters())
        self.actor_optimizer = torch.optim.Adam(_under(params, "actor_network_params"), lr=lr)
        self.critic_optimizer = torch.optim.Adam(
            _under(params, "critic_network_params"), lr=value_lr
        )
        self.value_steps = value_steps
        self.normalize_advantage = normalize_advantage
        self.max_grad_norm = max_grad_norm
        self.updates = 0

    def step(self, batch: TensorDictBase) -> TensorDict:
        """One REINFORCE update on ``batch`` (``[n_envs, L]`` steps or ``[mu, T]`` padded
        episodes, time last); returns ``loss``, ``loss_actor``, ``loss_value``,
        ``advantage_std`` and ``grad_norm``."""
        td = batch.copy()  # shallow: the advantage and value entries stay out of ``batch``
        loss = self.loss
        with torch.no_grad():
            loss.value_estimator(
                td,
                params=loss.critic_network_params.detach(),
                target_params=loss.target_critic_network_params,
            )
        advantage = td.get("advantage")  # [*B, 1]
        valid = _valid_mask(td, advantage)
        adv_valid = advantage[valid]
        adv_std = adv_valid.std() if adv_valid.numel() > 1 else torch.zeros(())
        if self.normalize_advantage and adv_valid.numel() > 1:
            td.set("advantage", (advantage - adv_valid.mean()) / adv_std.clamp_min(1e-8))

        self.actor_optimizer.zero_grad(set_to_none=True)
        self.critic_optimizer.zero_grad(set_to_none=True)
        out = loss(td)
        total = out["loss_actor"] + out["loss_value"]
        total.backward()
        grad_norm = _clip(self.actor_optimizer, self.max_grad_norm)
        self.actor_optimizer.step()
        self.critic_optimizer.step()
        loss_value = out["loss_value"].detach()
        for _ in range(self.value_steps - 1):
            self.critic_optimizer.zero_grad(set_to_none=True)
            value_loss, _ = loss.loss_critic(td)
            value_loss = loss._reduce_loss(value_loss, td).squeeze(-1)
            value_loss.backward()
            self.critic_optimizer.step()
            loss_value = value_loss.detach()
        self.updates += 1
        return TensorDict(
            {
                "loss": total.detach(),
                "loss_actor": out["loss_actor"].detach(),
                "loss_value": loss_value,
                "advantage_std": adv_std,
                "grad_norm": grad_norm,
            },
            batch_size=[],
        )

    def state_dict(self) -> dict:
        """The baseline's weights and both optimizers' moments (the policy's weights are
        in ``loss`` too; loading them back is harmless)."""
        return {
            "loss": self.loss.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.updates = int(state["updates"])


def _under(params: dict[str, nn.Parameter], prefix: str) -> list[nn.Parameter]:
    return [p for name, p in params.items() if name.startswith(prefix + ".")]


def _valid_mask(td: TensorDictBase, like: torch.Tensor) -> torch.Tensor:
    """``("collector", "mask")`` shaped like ``like`` (all True on a raw collector batch)."""
    mask = td.get(MASK_KEY, None)
    if mask is None:
        return torch.ones_like(like, dtype=torch.bool)
    mask = mask.bool()
    return mask.reshape(mask.shape + (1,) * (like.dim() - mask.dim())).expand_as(like)


def _clip(optimizer: torch.optim.Optimizer, max_norm: float | None) -> torch.Tensor:
    """Clip the gradient of ``optimizer``'s parameters to ``max_norm``; return its norm."""
    params = [p for group in optimizer.param_groups for p in group["params"]]
    norm = torch.nn.utils.clip_grad_norm_(params, math.inf if max_norm is None else max_norm)
    return norm.detach()
