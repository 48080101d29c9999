"""A lean collection policy: the same actions as a categorical ``ProbabilisticActor``,
without its per-call TensorDict and distribution overhead.

TorchRL's ``ProbabilisticActor`` costs ~0.7 ms a call on these 2-core machines for a
32x32 MLP whose own forward costs well under 0.1 ms (``benchmarks/bench_profile.py``): on
CartPole that is more than the environment itself. :class:`CategoricalSampler` runs the
same network and draws the action with the very operations
``torch.distributions.Categorical.sample`` uses (log-softmax normalisation, ``softmax``,
``torch.multinomial``), so it consumes the global RNG identically and returns
bit-identical actions, logits and log-probabilities (tests/envs/test_collection.py).
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import distributions as D
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import ProbabilisticActor


class CategoricalSampler(TensorDictModuleBase):
    """Collection policy sharing ``actor``'s network (and so its parameters).

    Reads ``actor``'s observation keys and writes ``"logits"`` (the network's raw output,
    as the actor does), ``"action"`` (an integer index) and the actor's log-prob key.
    Under ``ExplorationType.RANDOM`` (a collector's default) the action is sampled,
    otherwise it is the mode (argmax); with no exploration type set, the actor's default
    interaction type decides, as in ``ProbabilisticActor``.

    Args:
        actor: a ``ProbabilisticActor`` over ``torch.distributions.Categorical`` whose
            module is one ``TensorDictModule`` writing ``"logits"`` (what
            :func:`torchrl_em.models.make_categorical_actor` builds).
    """

    def __init__(self, actor: ProbabilisticActor):
        super().__init__()
        module = supported_module(actor)
        if module is None:
            raise TypeError(
                "CategoricalSampler needs a ProbabilisticActor over torch.distributions."
                "Categorical with one TensorDictModule writing 'logits'; use the actor itself"
            )
        self.network = module.module
        self.default_interaction_type = actor.module[-1].default_interaction_type
        self.in_keys = list(module.in_keys)
        self.logits_key: NestedKey = module.out_keys[0]
        self.log_prob_key: NestedKey = actor.log_prob_keys[0]
        self.out_keys = [self.logits_key, "action", self.log_prob_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        logits = self.network(*(tensordict.get(k) for k in self.in_keys))  # [B, A]
        normalised = logits - logits.logsumexp(-1, keepdim=True)  # Categorical's .logits
        if (exploration_type() or self.default_interaction_type) == ExplorationType.RANDOM:
            probs = torch.softmax(normalised, -1)  # Categorical's .probs
            batch = probs.shape[:-1]
            action = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1, True).T
            action = action.reshape(batch)
        else:
            action = normalised.argmax(-1)
        log_prob = normalised.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        tensordict.set(self.logits_key, logits)
        tensordict.set("action", action)
        tensordict.set(self.log_prob_key, log_prob)
        return tensordict


def supported_module(actor) -> TensorDictModule | None:
    """The logits module of a categorical ``ProbabilisticActor`` that
    :class:`CategoricalSampler` can replace, else ``None``."""
    if not isinstance(actor, ProbabilisticActor):
        return None
    modules = list(actor.module)
    if len(modules) != 2 or not isinstance(modules[0], TensorDictModule):
        return None
    module, distribution = modules  # the logits network, the distribution builder
    if distribution.distribution_class is not D.Categorical or distribution.distribution_kwargs:
        return None
    if list(module.out_keys) != ["logits"] or list(distribution.in_keys) != ["logits"]:
        return None
    if len(actor.log_prob_keys) != 1 or list(module.in_keys) != list(actor.in_keys):
        return None
    return module


#: ``Collector`` options of the training loop's collection. ``trust_policy``: the policy's
#: output is not re-checked against the action spec each step (our policies write valid
#: integer actions; the actor's spec is checked once when it is built).
#: ``track_traj_ids``: no ``("collector", "traj_ids")`` bookkeeping; episodes are cut by
#: ``EpisodeAssembler`` from the done flags, and nothing reads the ids. Together ~10%
#: faster collection on CartPole (tests/envs/test_collection.py checks the batches are
#: unchanged apart from the missing ids).
COLLECTOR_OPTIONS = dict(trust_policy=True, track_traj_ids=False)


def collection_policy(policy):
    """The fastest policy that collects exactly what ``policy`` would:
    :class:`CategoricalSampler` for a supported categorical actor, else ``policy``."""
    return CategoricalSampler(policy) if supported_module(policy) is not None else policy
