"""A learned state-value baseline with GAE: TRPO's critic, and LEM's ``credit="gae"``.

One place for the value network, its Adam fit and TorchRL's
:class:`~torchrl.objectives.value.GAE` over padded ``[mu, T]`` episodes, so that the
TRPO baseline and the beyond-the-paper per-step credit of LEM share them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.objectives.value import GAE

from torchrl_em.models import tanh_mlp

VALUE_KEY = "state_value"


def make_value_network(
    obs_dim: int, hidden: Sequence[int] = (32, 32), *, observation_key: NestedKey = "observation"
) -> TensorDictModule:
    """A tanh MLP ``V(s)`` writing ``"state_value"`` (``[..., 1]``)."""
    return TensorDictModule(
        tanh_mlp(obs_dim, 1, hidden), in_keys=[observation_key], out_keys=[VALUE_KEY]
    )


class ValueBaseline:
    """``V(s)`` fitted by minibatch Adam on GAE's ``value_target``, and GAE advantages.

    Args:
        value_network: a TensorDict module writing ``"state_value"``; ``None`` builds a
            tanh MLP of ``hidden`` units on the first call (from the observation size).

    Keyword Args:
        gamma (float): discount in (0, 1].
        gae_lambda (float): GAE's lambda in [0, 1].
        lr (float): Adam learning rate of the value network (> 0).
        epochs (int): passes over the batch's valid states per fit (>= 0).
        minibatches (int): Adam steps per pass, each on a random 1/n of the states (>= 1).
        hidden: widths of the default value network.
        observation_key: the value network's input when it is built here.
    """

    def __init__(
        self,
        value_network: TensorDictModule | None = None,
        *,
        gamma: float = 0.99,
        gae_lambda: float = 0.97,
        lr: float = 1e-3,
        epochs: int = 5,
        minibatches: int = 16,
        hidden: Sequence[int] = (32, 32),
        observation_key: NestedKey = "observation",
    ) -> None:
        if not 0 < gamma <= 1:
            raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
        if not 0 <= gae_lambda <= 1:
            raise ValueError(f"gae_lambda must lie in [0, 1], got {gae_lambda}")
        if not (lr > 0 and math.isfinite(lr)):
            raise ValueError(f"value_lr must be positive and finite, got {lr}")
        if epochs < 0 or minibatches < 1:
            raise ValueError("value_epochs must be >= 0 and value_minibatches >= 1")
        self.gamma = gamma
        self.gae_lambda = gae_lambda
        self.lr = lr
        self.epochs = epochs
        self.minibatches = minibatches
        self.hidden = tuple(hidden)
        self.observation_key = observation_key
        self.value_network = None
        if value_network is not None:
            self._set_value_network(value_network)

    def _set_value_network(self, value_network: TensorDictModule) -> None:
        self.value_network = value_network
        self.optimizer = torch.optim.Adam(value_network.parameters(), lr=self.lr)
        # V(s) is evaluated here on the valid states only (see advantages); GAE gets
        # the values and runs its recursion.
        self.gae = GAE(
            gamma=self.gamma, lmbda=self.gae_lambda, value_network=None, average_gae=False
        )

    def ensure_network(self, trajectories: TensorDictBase) -> None:
        """Build the default value network from the observation size if there is none."""
        if self.value_network is None:
            observation = trajectories.get(self.observation_key)
            network = make_value_network(
                observation.shape[-1], self.hidden, observation_key=self.observation_key
            )
            self._set_value_network(network.to(observation.device))

    def advantages(
        self, trajectories: TensorDictBase, mask: torch.Tensor, *, normalize: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(advantage [mu, T], value_target [mu, T, 1])`` by GAE with the current ``V``;
        episode ends and time-limit truncation come from ``("next", "done")`` and
        ``("next", "terminated")``. ``normalize`` standardises the advantages over the
        valid steps. Padding holds 0.

        ``V`` is evaluated on the valid states and their next states only (one forward
        of ``2N`` states instead of ``2 mu T``: at T = 1000 most of a padded batch is
        padding); padded positions get ``V = 0``, which the episode ends keep out of
        every valid step's advantage."""
        self.ensure_network(trajectories)
        in_keys = self.value_network.in_keys
        states = trajectories.select(*in_keys)[mask]  # [N]
        next_states = trajectories.get("next").select(*in_keys)[mask]  # [N]
        batch = trajectories.select("next").copy()  # GAE reads rewards and episode ends
        n = states.shape[0]
        with torch.no_grad():
            values = self.value_network(torch.cat([states, next_states])).get(VALUE_KEY)
            for key, value in ((VALUE_KEY, values[:n]), (("next", VALUE_KEY), values[n:])):
                full = value.new_zeros(*mask.shape, *value.shape[1:])  # padding: V = 0
                batch.set(key, full.index_put((mask,), value))
            batch = self.gae(batch)
        advantage = batch.get("advantage").squeeze(-1)  # [mu, T]
        valid = advantage[mask]
        if normalize and valid.numel() > 1:
            advantage = (advantage - valid.mean()) / valid.std().clamp_min(1e-8)
        advantage = torch.where(mask, advantage, torch.zeros_like(advantage))
        return advantage, batch.get("value_target")

    def fit(
        self, trajectories: TensorDictBase, mask: torch.Tensor, value_target: torch.Tensor
    ) -> torch.Tensor:
        """``epochs`` passes of minibatch Adam on ``(V(s) - target)^2`` over the valid
        states; returns the final full-batch MSE."""
        self.ensure_network(trajectories)
        states = trajectories.select(*self.value_network.in_keys)[mask]  # [N]
        target = value_target[mask]  # [N, 1]
        n = states.shape[0]
        size = max(1, math.ceil(n / self.minibatches))
        network = self.value_network
        if (
            isinstance(network, TensorDictModule)
            and len(network.in_keys) == 1
            and list(network.out_keys) == [VALUE_KEY]
        ):
            # One input tensor (the default network): index tensors, not TensorDicts (the
            # same operations; per-minibatch TensorDict overhead dominates small batches).
            states = states.get(network.in_keys[0])
            module = network.module

            def value(x: torch.Tensor) -> torch.Tensor:
                return module(x)  # [n, 1]
        else:

            def value(td: TensorDictBase) -> torch.Tensor:
                return network(td.copy()).get(VALUE_KEY)  # [n, 1]

        for _ in range(self.epochs):
            order = torch.randperm(n)
            for start in range(0, n, size):
                index = order[start : start + size]
                self.optimizer.zero_grad(set_to_none=True)
                loss = (value(states[index]) - target[index]).pow(2).mean()
                loss.backward()
                self.optimizer.step()
        with torch.no_grad():
            return (value(states) - target).pow(2).mean()

    def state_dict(self) -> dict:
        """The value network and its optimizer (empty before the network exists)."""
        if self.value_network is None:
            return {}
        return {
            "value_network": self.value_network.state_dict(),
            "value_optimizer": self.optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        if not state:
            return
        if self.value_network is None:
            raise RuntimeError(
                "ValueBaseline.load_state_dict needs a value network: pass value_network="
            )
        self.value_network.load_state_dict(state["value_network"])
        self.optimizer.load_state_dict(state["value_optimizer"])
