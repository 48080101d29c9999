"""The collection of a run: a TorchRL collector of a :class:`TrainConfig`'s batches, the
weight publication to its workers after each update, and its shutdown."""

from __future__ import annotations

import contextlib
import copy

import torch
from torchrl.collectors import Collector

from torchrl_em.config.schema import TrainConfig
from torchrl_em.envs.collection import COLLECTOR_OPTIONS, collection_policy
from torchrl_em.envs.make import env_factory, make_env
from torchrl_em.training.interrupts import InterruptProofFactory

__all__ = [
    "make_collector",
    "publish_weights",
    "shutdown_collector",
    "statistics_source",
    "torch_threads",
]


def make_collector(config: TrainConfig, policy, workers: int = 1, async_collection: bool = False):
    """``(env, collector)`` of ``config``'s batches running ``policy``: one in-process
    ``Collector`` over one vector env (``env`` is returned, for exact resume), or with
    ``workers > 1`` / ``async_collection`` a multi-process one (``env`` is ``None``)."""
    common = dict(
        frames_per_batch=config.batch_steps, total_frames=-1, auto_register_policy_transforms=False
    )
    actor = policy
    # Same actions and batches, less per-step overhead (torchrl_em/envs/collection.py).
    policy = collection_policy(policy)
    if async_collection:
        # One collector process that runs ahead: it steps the envs for the next batch
        # while this process updates on the last one (TorchRL's MultiAsyncCollector). It
        # runs a copy of the policy: TorchRL maps the worker's parameters onto the
        # collector policy's (shared) memory, and the worker keeps acting during the
        # update, which must not expose its trial steps (rejected lambda tries, line-search
        # points). :func:`publish_weights` copies the accepted parameters after each update.
        factory = _worker_env_factory(config)
        actor_copy = copy.deepcopy(actor)
        policy = collection_policy(actor_copy)
        collector = Collector([factory], policy, num_collectors=1, sync=False, **common)
        collector.set_seed(config.seed)
        collector._torchrl_em_actor_copy = actor_copy
        collector._torchrl_em_env_factory = factory
        return None, collector
    if workers == 1:
        env = make_env(
            config.env,
            num_envs=config.num_envs,
            max_steps=config.max_steps,
            seed=config.seed,
            normalize_observations=config.normalize_observations,
        )
        return env, Collector(env, policy, **common, **COLLECTOR_OPTIONS)
    # Each worker steps its own vector env; MultiSyncCollector gathers equal shares
    # (:func:`~torchrl_em.trainers.run.train` checks that workers x num_envs divides
    # batch_steps).
    factory = _worker_env_factory(config)
    collector = Collector([factory] * workers, policy, num_collectors=workers, sync=True, **common)
    collector.set_seed(config.seed)
    collector._torchrl_em_env_factory = factory
    return None, collector


def _worker_env_factory(config: TrainConfig):
    """The workers' env factory: interrupt-proof, and with ``normalize_observations`` an
    ``EnvCreator`` whose statistics every worker shares."""
    return env_factory(
        config.env,
        num_envs=config.num_envs,
        max_steps=config.max_steps,
        normalize_observations=config.normalize_observations,
        wrapper=InterruptProofFactory,
    )


def statistics_source(env, collector):
    """Where a run's observation-normalisation statistics live: the in-process ``env``,
    or the workers' shared env factory (for :func:`~torchrl_em.envs.normalization_state`)."""
    if env is not None:
        return env
    return getattr(collector, "_torchrl_em_env_factory", None)


def publish_weights(collector, actor) -> None:
    """Send the actor's current parameters and buffers (e.g. a lifted
    :class:`~torchrl_em.models.UniformMixture`'s ``epsilon``) to the collector's workers:
    copied into the async collector's own actor (shared with its worker), then TorchRL's
    weight sync."""
    actor_copy = getattr(collector, "_torchrl_em_actor_copy", None)
    if actor_copy is not None:
        with torch.no_grad():
            for target, source in zip(
                [*actor_copy.parameters(), *actor_copy.buffers()],
                [*actor.parameters(), *actor.buffers()],
                strict=True,
            ):
                target.copy_(source)
    collector.update_policy_weights_()


def shutdown_collector(collector) -> None:
    """``collector.shutdown()``, then its weight-sync schemes' own shutdown.

    TorchRL 0.14.1's ``MultiSyncCollector.shutdown`` leaves its weight-sync schemes
    running; their ``__del__`` then shuts them down at interpreter exit, where the
    ``multiprocessing.Queue.put`` it makes cannot start its feeder thread and the process
    hangs after its last line (seen with ``--workers 2``). Shut down here, ``__del__`` is
    a no-op (the schemes' shutdown is idempotent)."""
    collector.shutdown()
    for scheme in (getattr(collector, "_weight_sync_schemes", None) or {}).values():
        scheme.shutdown()


@contextlib.contextmanager
def torch_threads(count: int):
    """Run the block on ``count`` torch threads, then go back to the current number."""
    before = torch.get_num_threads()
    if count == before:
        yield
        return
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)
