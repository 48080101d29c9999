"""The paper's policy: ``pi_theta(a|s) = softmax(MLP(s))`` with tanh hidden layers (Table I)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import EnvBase
from torchrl.modules import MLP, ProbabilisticActor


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
