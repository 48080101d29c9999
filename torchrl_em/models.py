"""The paper's policy: ``pi_theta(a|s) = softmax(MLP(s))`` with tanh hidden layers (Table I),
and the Q-network of the DQN baseline."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MLP, ProbabilisticActor, QValueActor


def tanh_mlp(in_features: int, out_features: int, hidden: Sequence[int]) -> MLP:
    """The paper's network body: tanh hidden layers of widths ``hidden`` (Table I)."""
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden),
        activation_class=nn.Tanh,
    )


def _action_count(action_spec, needed_by: str) -> int:
    n_actions = getattr(getattr(action_spec, "space", None), "n", None)
    if n_actions is None:
        raise TypeError(
            f"the env's action spec is {type(action_spec).__name__}, not discrete. {needed_by}: "
            "discretize continuous actions first (torchrl_em.envs.JointActionDiscretizer)."
        )
    return n_actions


def make_categorical_actor(
    env: EnvBase, hidden: Sequence[int] = (32, 32), *, observation_key="observation"
) -> ProbabilisticActor:
    """A ``ProbabilisticActor`` over a categorical distribution for a discrete-action env.

    Writes ``"logits"``, ``"action"`` and the log-prob key (``actor.log_prob_keys``).
    """
    action_spec = env.action_spec
    n_actions = _action_count(action_spec, "LEM and CBEM need a categorical policy")
    net = tanh_mlp(env.observation_spec[observation_key].shape[-1], n_actions, hidden)
    module = TensorDictModule(net, in_keys=[observation_key], out_keys=["logits"])
    return ProbabilisticActor(
        module,
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        spec=action_spec,
    )


def make_qvalue_actor(
    env: EnvBase, hidden: Sequence[int] = (32, 32), *, observation_key="observation"
) -> QValueActor:
    """A greedy ``QValueActor``: a tanh MLP ``Q(s, .)`` and ``action = argmax_a Q(s, a)``.

    Writes ``"action_value"`` (``[..., n]``), ``"chosen_action_value"`` (``[..., 1]``) and
    ``"action"`` (an int64 index, like :func:`make_categorical_actor`'s). The DQN baseline
    wraps it with epsilon-greedy exploration for collection.
    """
    action_spec = env.action_spec_unbatched
    n_actions = _action_count(action_spec, "A Q-network needs a finite action set")
    net = tanh_mlp(env.observation_spec[observation_key].shape[-1], n_actions, hidden)
    return QValueActor(net, in_keys=[observation_key], spec=action_spec)


def make_state_value_network(
    env: EnvBase, hidden: Sequence[int] = (32, 32), *, observation_key="observation"
) -> TensorDictModule:
    """A tanh MLP critic ``V(s)`` writing ``"state_value"`` (``[..., 1]``), for the
    REINFORCE baseline and PPO."""
    net = tanh_mlp(env.observation_spec[observation_key].shape[-1], 1, hidden)
    return TensorDictModule(net, in_keys=[observation_key], out_keys=["state_value"])
