"""publish_weights: what an async collector's copy of the actor receives after an update."""

import copy

import torch

from torchrl_em.models import UniformMixture, lift_uniform_mixture, uniform_mixture_epsilon
from torchrl_em.trainers.collection import publish_weights


class _Collector:
    def __init__(self, actor_copy):
        self._torchrl_em_actor_copy = actor_copy
        self.synced = 0

    def update_policy_weights_(self):
        self.synced += 1


def test_publish_weights_copies_parameters_and_buffers_into_the_async_copy():
    actor = torch.nn.Sequential(torch.nn.Linear(4, 2), UniformMixture(0.05, 2))
    collector = _Collector(copy.deepcopy(actor))
    with torch.no_grad():
        actor[0].weight.add_(1.0)
    assert lift_uniform_mixture(actor)  # the update lifted the mixture
    publish_weights(collector, actor)
    copied = collector._torchrl_em_actor_copy
    torch.testing.assert_close(copied[0].weight, actor[0].weight)
    assert uniform_mixture_epsilon(copied) == 0.0  # the buffer travelled too
    assert collector.synced == 1
