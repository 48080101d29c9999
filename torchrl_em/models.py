"""The paper's policy: ``pi_theta(a|s) = softmax(MLP(s))`` with tanh hidden layers (Table I),
and the Q-network of the DQN baseline."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MLP, ProbabilisticActor, QValueActor


def make_categorical_actor(
    env: EnvBase, hidden: Sequence[int] = (32, 32), *, observation_key="observation"
) -> ProbabilisticActor:
    """A ``ProbabilisticActor`` over a categorical distribution for a discrete-action env.

    Writes ``"logits"``, ``"action"`` and the log-prob key (``actor.log_prob_keys``).
    """
    action_spec = env.action_spec
    n_actions = getattr(getattr(action_spec, "space", None), "n", None)
    if n_actions is None:
        raise TypeError(
            f"the env's action spec is {type(action_spec).__name__}, not discrete. "
            "LEM and CBEM need a categorical policy: discretize continuous actions first "
            "(torchrl_em.envs.JointActionDiscretizer)."
        )
    obs_dim = env.observation_spec[observation_key].shape[-1]
    net = MLP(
        in_features=obs_dim,
        out_features=n_actions,
        num_cells=list(hidden),
        activation_class=nn.Tanh,
    )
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
    n_actions = getattr(getattr(action_spec, "space", None), "n", None)
    if n_actions is None:
        raise TypeError(
            f"the env's action spec is {type(action_spec).__name__}, not discrete; "
            "a Q-network needs a finite action set"
        )
    obs_dim = env.observation_spec[observation_key].shape[-1]
    net = MLP(
        in_features=obs_dim,
        out_features=n_actions,
        num_cells=list(hidden),
        activation_class=nn.Tanh,
    )
    return QValueActor(net, in_keys=[observation_key], spec=action_spec)


def make_state_value_network(
    env: EnvBase, hidden: Sequence[int] = (32, 32), *, observation_key="observation"
) -> TensorDictModule:
    """A tanh MLP critic ``V(s)`` writing ``"state_value"`` (``[..., 1]``), for the
    REINFORCE baseline and PPO."""
    obs_dim = env.observation_spec[observation_key].shape[-1]
    net = MLP(in_features=obs_dim, out_features=1, num_cells=list(hidden), activation_class=nn.Tanh)
    return TensorDictModule(net, in_keys=[observation_key], out_keys=["state_value"])
