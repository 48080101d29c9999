"""A learned state-value baseline with GAE: TRPO's critic, and LEM's ``credit="gae"``.

One place for the value network, its Adam fit and TorchRL's
:class:`~torchrl.objectives.value.GAE` over padded ``[mu, T]`` episodes, so that the
TRPO baseline and the beyond-the-paper per-step credit of LEM share them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.objectives.value import GAE

from torchrl_em.data.episodes import DONE_KEY, REWARD_KEY
from torchrl_em.models import tanh_mlp
from torchrl_em.objectives.keys import TensorKeysMixin

VALUE_KEY = "state_value"

#: ``V(s_{t+1})`` taken from the following step's ``V(s)`` where they are the same state,
#: and ``value_loss`` from the fit's last pass (``True``); ``False``, the reference path
#: kept for benchmarks and tests, evaluates every next state and adds a full-batch pass
#: for ``value_loss``.
SHARED_VALUES = True

#: The fit's minibatch gradients of a plain tanh MLP (TorchRL's ``MLP`` of ``nn.Linear``
#: and ``nn.Tanh`` layers, the default value network) written out by hand
#: (:func:`tanh_mlp_mse_step`) instead of recorded and replayed by autograd: the same
#: kernels in the same order, so the same floats bit for bit (tested in float32 and
#: float64), at about 1.1x less update time where minibatches are small and autograd's
#: per-operation bookkeeping dominates (``benchmarks/README.md``). ``False``: autograd for
#: every network (the reference path kept for benchmarks and tests). Other networks
#: always use autograd.
DIRECT_GRADIENTS = True


def make_value_network(
    obs_dim: int,
    hidden: Sequence[int] = (32, 32),
    *,
    observation_key: NestedKey = "observation",
    value_key: NestedKey = VALUE_KEY,
) -> TensorDictModule:
    """A tanh MLP ``V(s)`` from ``observation_key`` writing ``value_key`` (``[..., 1]``)."""
    return TensorDictModule(
        tanh_mlp(obs_dim, 1, hidden), in_keys=[observation_key], out_keys=[value_key]
    )


class ValueBaseline(TensorKeysMixin):
    """``V(s)`` fitted by minibatch Adam on GAE's ``value_target``, and GAE advantages.

    Args:
        value_network: a TensorDict module writing ``tensor_keys.value``; ``None`` builds
            a tanh MLP of ``hidden`` units on the first call (from the size of
            ``tensor_keys.observation``).

    Keyword Args:
        gamma (float): discount in (0, 1].
        gae_lambda (float): GAE's lambda in [0, 1].
        lr (float): Adam learning rate of the value network (> 0).
        epochs (int): passes over the batch's valid states per fit (>= 0).
        minibatches (int): Adam steps per pass, each on a random 1/n of the states (>= 1).
        max_states (int, optional): beyond the paper, the states of one pass: at most this
            many, drawn afresh each pass (the first ``max_states`` of its permutation);
            ``None`` (default): all. A fit then costs at most ``epochs * max_states``
            states however many the batch holds (a 32-episode repository of 1000-step
            episodes holds ~30,000); a batch of at most ``max_states`` states is fitted
            exactly as without it.
        normalize_values (bool): beyond the paper, PopArt (van Hasselt et al., 2016): the
            network's output ``n(s)`` is a standardised value, ``V(s) = sigma n(s) + m``,
            fitted to ``(target - m) / sigma`` with ``m`` and ``sigma`` the mean and std
            of the fit's targets; when they change, the last ``nn.Linear`` layer is
            rescaled so that ``V(s)`` is unchanged (Preserving Outputs Precisely). The
            fit's gradient steps then have the same size whatever the scale of the
            returns (hundreds on the MuJoCo tasks, a fall of -100 on BipedalWalker),
            as rl-baselines3-zoo's reward normalisation gives PPO's critic. The value
            network must end in an ``nn.Linear`` of one output. Default ``False``.
        hidden: widths of the default value network.

    Attributes:
        tensor_keys: the input keys, renamed with ``set_keys``:

            - observation (NestedKey): the input of the value network built here (a
              given ``value_network`` reads its own ``in_keys``, at each step and under
              ``"next"``). Default ``"observation"``.
            - reward (NestedKey): per-step reward. Default ``("next", "reward")``.
            - done (NestedKey): episode end (termination or truncation). Default
              ``("next", "done")``.
            - terminated (NestedKey): termination only; a ``done`` step that is not
              ``terminated`` (a time limit) is bootstrapped with ``V(s_{t+1})``. When the
              batch lacks it, every ``done`` counts as terminated. Default
              ``("next", "terminated")``.
            - value (NestedKey): where the value network writes ``V(s)``. Default
              ``"state_value"``.
    """

    @dataclass
    class _AcceptedKeys:
        """Input keys of :class:`ValueBaseline` (see the class docstring)."""

        observation: NestedKey = "observation"
        reward: NestedKey = REWARD_KEY
        done: NestedKey = DONE_KEY
        terminated: NestedKey = ("next", "terminated")
        value: NestedKey = VALUE_KEY

    default_keys = _AcceptedKeys

    def __init__(
        self,
        value_network: TensorDictModule | None = None,
        *,
        gamma: float = 0.99,
        gae_lambda: float = 0.97,
        lr: float = 1e-3,
        epochs: int = 5,
        minibatches: int = 16,
        max_states: int | None = None,
        normalize_values: bool = False,
        hidden: Sequence[int] = (32, 32),
    ) -> None:
        if not 0 < gamma <= 1:
            raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
        if not 0 <= gae_lambda <= 1:
            raise ValueError(f"gae_lambda must lie in [0, 1], got {gae_lambda}")
        if not (lr > 0 and math.isfinite(lr)):
            raise ValueError(f"value_lr must be positive and finite, got {lr}")
        if epochs < 0 or minibatches < 1:
            raise ValueError("value_epochs must be >= 0 and value_minibatches >= 1")
        if max_states is not None and (isinstance(max_states, bool) or max_states < 1):
            raise ValueError(f"value_max_states must be >= 1 or None, got {max_states!r}")
        self.gamma = gamma
        self.gae_lambda = gae_lambda
        self.lr = lr
        self.epochs = epochs
        self.minibatches = minibatches
        self.max_states = max_states
        self.normalize_values = bool(normalize_values)
        # PopArt's statistics of the value targets: V(s) = scale * n(s) + loc
        self.loc, self.scale = 0.0, 1.0
        self.hidden = tuple(hidden)
        self.value_network = None
        if value_network is not None:
            self._set_value_network(value_network)

    def _set_value_network(self, value_network: TensorDictModule) -> None:
        if self.normalize_values:
            _output_layer(value_network)  # fails early on a network PopArt cannot rescale
        self.value_network = value_network
        # foreach: the same floats as the per-tensor loop on CPU, in fewer kernel calls
        self.optimizer = torch.optim.Adam(value_network.parameters(), lr=self.lr, foreach=True)
        # V(s) is evaluated here on the valid states only (see advantages); GAE gets
        # the values and runs its recursion.
        self.gae = GAE(
            gamma=self.gamma, lmbda=self.gae_lambda, value_network=None, average_gae=False
        )

    def ensure_network(self, trajectories: TensorDictBase) -> None:
        """Build the default value network from the observation size if there is none."""
        if self.value_network is None:
            keys = self.tensor_keys
            observation = trajectories.get(keys.observation, None)
            if observation is None:
                raise ValueError(
                    f"ValueBaseline: the batch has no observation entry {keys.observation!r} "
                    "to size the value network; add it, pass value_network=, or point the "
                    "critic at another key with set_keys(observation=...)"
                )
            network = make_value_network(
                observation.shape[-1],
                self.hidden,
                observation_key=keys.observation,
                value_key=keys.value,
            )
            self._set_value_network(network.to(observation.device))

    def advantages(
        self, trajectories: TensorDictBase, mask: torch.Tensor, *, normalize: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(advantage [mu, T], value_target [mu, T, 1])`` by GAE with the current ``V``;
        episode ends and time-limit truncation come from ``tensor_keys.done`` and
        ``tensor_keys.terminated``. ``normalize`` standardises the advantages over the
        valid steps. Padding holds 0.

        ``V`` is evaluated on the valid states only, and on the next states of the steps
        whose next state is not the following stored state (episode ends): one forward
        of about ``N`` states instead of ``2 mu T`` (at T = 1000 most of a padded batch
        is padding). Where a batch's next observations are not its following
        observations (a transform that changes them), every next state is evaluated.
        Padded positions get ``V = 0``, which the episode ends keep out of every valid
        step's advantage."""
        self.ensure_network(trajectories)
        batch = self._estimator_input(trajectories)  # rewards and episode ends
        estimator = self.gae.tensor_keys
        with torch.no_grad():
            value, next_value = self._state_values(trajectories, mask, batch)
            batch.set(estimator.value, value)
            batch.set(("next", estimator.value), next_value)
            batch = self.gae(batch)
        advantage = batch.get(estimator.advantage).squeeze(-1)  # [mu, T]
        valid = advantage[mask]
        if normalize and valid.numel() > 1:
            advantage = (advantage - valid.mean()) / valid.std().clamp_min(1e-8)
        advantage = torch.where(mask, advantage, torch.zeros_like(advantage))
        return advantage, batch.get(estimator.value_target)

    def _state_values(
        self, trajectories: TensorDictBase, mask: torch.Tensor, batch: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``V(s_t)`` and ``V(s_{t+1})`` ``[mu, T, 1]`` (0 on padding) from one forward:
        a valid step followed in its row by a valid step of the same episode takes that
        step's ``V(s)`` as its ``V(s_{t+1})`` (the same state, so the same value),
        where the stored next observations are the following observations; only the
        others' next states are evaluated."""
        in_keys = self.value_network.in_keys
        done = batch.get(("next", self.gae.tensor_keys.done)).reshape(mask.shape)
        follows = mask[:, :-1] & mask[:, 1:] & ~done[:, :-1]  # [mu, T - 1]
        stored = trajectories.select(*in_keys)
        stored_next = trajectories.get("next").select(*in_keys)
        following = stored[:, 1:][follows]
        preceding = stored_next[:, :-1][follows]
        if not (SHARED_VALUES and (following == preceding).all()):  # next states of their own
            follows = torch.zeros_like(follows)
        own = mask.clone()  # the valid steps whose next state is evaluated
        own[:, :-1] &= ~follows
        states = stored[mask]  # [N]
        next_states = stored_next[own]  # [about one per episode]
        n = states.shape[0]
        values = self._read_values(self.value_network(torch.cat([states, next_states])))
        value = values.new_zeros(*mask.shape, *values.shape[1:])  # padding: V = 0
        value = value.index_put((mask,), values[:n])
        next_value = value.new_zeros(value.shape).index_put((own,), values[n:])
        next_value[:, :-1][follows] = value[:, 1:][follows]
        return value, next_value

    def _read_values(self, output: TensorDictBase, *, normalized: bool = False) -> torch.Tensor:
        """``V(s)`` ``[n, 1]`` at ``tensor_keys.value`` of the value network's output (with
        ``normalize_values``, the network's standardised ``n(s)`` where ``normalized``)."""
        key = self.tensor_keys.value
        values = output.get(key, None)
        if values is None:
            raise ValueError(
                f"ValueBaseline: the value network wrote no {key!r} entry (its out_keys: "
                f"{list(getattr(self.value_network, 'out_keys', []))}); point the critic at "
                "its output with set_keys(value=...)"
            )
        if self.normalize_values and not normalized:
            return values * self.scale + self.loc
        return values

    def _update_statistics(self, target: torch.Tensor) -> None:
        """PopArt: ``loc`` and ``scale`` from the targets ``[N, 1]``, with the output
        layer rescaled so that ``V(s) = scale n(s) + loc`` is the same before and after."""
        loc = float(target.mean())
        scale = float(target.std()) if target.numel() > 1 else 0.0
        scale = max(scale, 1e-3 * max(1.0, abs(loc)))  # all-equal targets: keep a scale
        if not (math.isfinite(loc) and math.isfinite(scale)):
            raise ValueError(
                "ValueBaseline: non-finite value targets (rewards or values); "
                "check the env's rewards"
            )
        layer = _output_layer(self.value_network)
        with torch.no_grad():
            layer.weight.mul_(self.scale / scale)
            layer.bias.mul_(self.scale).add_(self.loc - loc).div_(scale)
        self.loc, self.scale = loc, scale

    def _estimator_input(self, trajectories: TensorDictBase) -> TensorDict:
        """What GAE reads, under its own keys: ``("next", reward)``, ``("next", done)``
        and, when the batch has it, ``("next", terminated)`` (``[mu, T, 1]`` each)."""
        keys, estimator = self.tensor_keys, self.gae.tensor_keys
        batch = TensorDict(batch_size=trajectories.batch_size, device=trajectories.device)
        for name, key, target in (
            ("reward", keys.reward, estimator.reward),
            ("done", keys.done, estimator.done),
            ("terminated", keys.terminated, estimator.terminated),
        ):
            value = trajectories.get(key, None)
            if value is None and name != "terminated":
                raise ValueError(
                    f"ValueBaseline: the batch has no {name} entry {key!r} (GAE needs it); "
                    f"add it, or point the critic at another key with set_keys({name}=...)"
                )
            if value is not None:
                batch.set(("next", target), value)
        return batch

    def fit(
        self, trajectories: TensorDictBase, mask: torch.Tensor, value_target: torch.Tensor
    ) -> torch.Tensor:
        """``epochs`` passes of minibatch Adam on ``(V(s) - target)^2`` over the valid
        states (at most ``max_states`` of them per pass); returns the last pass's MSE,
        each minibatch's taken before its step (as stable-baselines3 logs its value
        loss; no extra pass over the batch), or with ``epochs=0`` the batch's MSE."""
        self.ensure_network(trajectories)
        states = trajectories.select(*self.value_network.in_keys)[mask]  # [N]
        target = value_target[mask]  # [N, 1]
        if self.normalize_values:  # PopArt: fit n(s) to the standardised targets
            self._update_statistics(target)
            target = (target - self.loc) / self.scale
        n = states.shape[0]
        per_pass = n if self.max_states is None else min(n, self.max_states)
        size = max(1, math.ceil(per_pass / self.minibatches))
        network = self.value_network
        value_key = self.tensor_keys.value
        if (
            isinstance(network, TensorDictModule)
            and len(network.in_keys) == 1
            and list(network.out_keys) == [value_key]
        ):
            # One input tensor (the default network): index tensors, not TensorDicts (the
            # same operations; per-minibatch TensorDict overhead dominates small batches).
            states = states.get(network.in_keys[0])
            module = network.module
            plain_shapes = states.dim() == 2 and target.dim() == 2 and target.shape[-1] == 1
            layers = tanh_mlp_layers(module) if DIRECT_GRADIENTS and plain_shapes else None

            def value(x: torch.Tensor) -> torch.Tensor:
                return module(x)  # [n, 1]
        else:
            layers = None

            def value(td: TensorDictBase) -> torch.Tensor:
                return self._read_values(network(td.copy()), normalized=True)  # [n, 1]

        for _ in range(self.epochs):
            order = torch.randperm(n)[:per_pass]
            squared_errors = target.new_zeros(())  # of the pass's states, before each step
            for start in range(0, per_pass, size):
                index = order[start : start + size]
                self.optimizer.zero_grad(set_to_none=True)
                if layers is not None:
                    loss = tanh_mlp_mse_step(layers, states[index], target[index])
                else:
                    loss = (value(states[index]) - target[index]).pow(2).mean()
                    loss.backward()
                self.optimizer.step()
                squared_errors += loss.detach() * index.numel()
        # the loss in the returns' units, with normalize_values as without
        units = self.scale**2 if self.normalize_values else 1.0
        if self.epochs > 0 and SHARED_VALUES:
            return squared_errors / per_pass * units
        with torch.no_grad():
            return (value(states) - target).pow(2).mean() * units

    def state_dict(self) -> dict:
        """The value network and its optimizer (empty before the network exists), and
        with ``normalize_values`` the targets' ``loc`` and ``scale``."""
        if self.value_network is None:
            return {}
        state = {
            "value_network": self.value_network.state_dict(),
            "value_optimizer": self.optimizer.state_dict(),
        }
        if self.normalize_values:
            state["value_statistics"] = {"loc": self.loc, "scale": self.scale}
        return state

    def load_state_dict(self, state: dict) -> None:
        if not state:
            return
        if self.value_network is None:
            raise RuntimeError(
                "ValueBaseline.load_state_dict needs a value network: pass value_network="
            )
        statistics = state.get("value_statistics")
        if self.normalize_values != (statistics is not None):
            raise RuntimeError(
                "ValueBaseline.load_state_dict: the state was saved "
                f"{'with' if statistics is not None else 'without'} normalize_values, "
                f"this critic has normalize_values={self.normalize_values}"
            )
        self.value_network.load_state_dict(state["value_network"])
        self.optimizer.load_state_dict(state["value_optimizer"])
        if statistics is not None:
            self.loc, self.scale = float(statistics["loc"]), float(statistics["scale"])


def tanh_mlp_layers(module: nn.Module) -> list[nn.Linear] | None:
    """The ``nn.Linear`` layers of ``module`` if it is a plain tanh MLP (an
    ``nn.Sequential`` of ``Linear``, ``Tanh``, ..., ``Linear``, as TorchRL's ``MLP`` with
    ``activation_class=nn.Tanh`` builds it), with no hooks and trainable leaf parameters
    with biases; ``None`` otherwise (autograd then fits it)."""
    if not isinstance(module, nn.Sequential):
        return None
    children = list(module)
    if not children or len(children) % 2 != 1:
        return None
    for i, child in enumerate(children):
        expected = nn.Linear if i % 2 == 0 else nn.Tanh
        if type(child) is not expected:  # subclasses may compute something else
            return None
    for m in [module, *children]:
        if m._forward_hooks or m._forward_pre_hooks or m._backward_hooks:
            return None
        if getattr(m, "_backward_pre_hooks", None):
            return None
    module_globals = nn.modules.module
    for name in (
        "_global_forward_hooks",
        "_global_forward_pre_hooks",
        "_global_backward_hooks",
        "_global_backward_pre_hooks",
    ):
        if getattr(module_globals, name, None):
            return None
    layers = children[::2]
    for layer in layers:
        params = [layer.weight, layer.bias]
        if layer.bias is None or not all(p.requires_grad and p.is_leaf for p in params):
            return None
        if any(p._backward_hooks for p in params):
            return None
    return layers


def tanh_mlp_mse_step(
    layers: Sequence[nn.Linear], x: torch.Tensor, target: torch.Tensor
) -> torch.Tensor:
    """``mean((f(x) - target)^2)`` of the tanh MLP ``f`` of ``layers`` (tanh between
    them, none after the last), with its gradient written into each parameter's
    ``.grad`` (accumulated as ``backward`` would); returns the loss (detached).

    The backward pass is autograd's own for these operations: ``addmm`` for each layer,
    ``2 (f - t) / n`` for the mean squared error, ``mm`` with the weight for the inputs'
    gradient, ``tanh_backward`` through each tanh, ``grad^T input`` for a weight and the
    sum over rows for a bias, so the gradients are the same floats as
    ``loss.backward()``'s."""
    with torch.no_grad():
        inputs = []
        h = x
        last = len(layers) - 1
        for i, layer in enumerate(layers):
            inputs.append(h)
            h = torch.addmm(layer.bias, h, layer.weight.t())
            if i < last:
                h = torch.tanh(h)
        error = h - target
        loss = error.pow(2).mean()
        grad = error.mul(2.0 / error.numel())
        for i in range(last, -1, -1):
            layer, inp = layers[i], inputs[i]
            _accumulate(layer.weight, grad.t().mm(inp))
            _accumulate(layer.bias, grad.sum(0))
            if i > 0:
                grad = torch.ops.aten.tanh_backward(grad.mm(layer.weight), inp)
    return loss


def _accumulate(param: torch.Tensor, grad: torch.Tensor) -> None:
    if param.grad is None:
        param.grad = grad
    else:
        param.grad += grad


def _output_layer(value_network: nn.Module) -> nn.Linear:
    """The last ``nn.Linear`` of ``value_network``, which must write the one value."""
    linear = [m for m in value_network.modules() if isinstance(m, nn.Linear)]
    if not linear or linear[-1].out_features != 1 or linear[-1].bias is None:
        raise ValueError(
            "normalize_values rescales the value network's output layer: it must end in an "
            "nn.Linear with one output and a bias"
        )
    return linear[-1]
