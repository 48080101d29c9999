"""Checks of a padded trajectory batch ``[mu, T]``, shared by every update."""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase

from torchrl_em.data.episodes import MASK_KEY, REWARD_KEY


def validate_trajectories(
    trajectories: TensorDictBase,
    *,
    mask_key: NestedKey = MASK_KEY,
    reward_key: NestedKey = REWARD_KEY,
    min_trajectories: int = 2,
    who: str = "update",
) -> torch.Tensor:
    """Raise ``ValueError`` for a batch no update can use; return its mask ``[mu, T]``.

    Rejected: a batch that is not ``[mu, T]``, an empty batch, fewer than
    ``min_trajectories`` trajectories (the updates use batch means), a trajectory with no
    valid step, and NaN or infinite rewards on valid steps.
    """
    if trajectories.batch_dims != 2:
        raise ValueError(
            f"{who}: expected padded trajectories of batch shape [mu, T], got {tuple(trajectories.batch_size)}"
        )
    if 0 in trajectories.batch_size:
        raise ValueError(
            f"{who}: empty batch (shape {tuple(trajectories.batch_size)}): collect episodes first"
        )
    if trajectories.shape[0] < min_trajectories:
        raise ValueError(
            f"{who}: needs at least {min_trajectories} trajectories, got {trajectories.shape[0]}"
        )
    mask = trajectories.get(mask_key, None)
    if mask is None:
        raise ValueError(
            f"{who}: the batch has no validity mask {mask_key!r}: pass padded whole episodes "
            "(EpisodeRepository.sample, or a Collector with traj_format='padded'), or name "
            "the mask with set_keys(mask=...)"
        )
    if mask.dim() == 3:
        mask = mask.squeeze(-1)
    mask = mask.bool()
    if not mask.any(-1).all():
        raise ValueError(f"{who}: a trajectory in the batch has no valid step (empty mask row)")
    reward = trajectories.get(reward_key, None)
    if reward is not None:
        reward = reward.reshape(mask.shape)
        if not torch.isfinite(reward[mask]).all():
            raise ValueError(f"{who}: the batch holds non-finite (NaN or inf) rewards")
    return mask


def validate_update_batch(
    trajectories: TensorDictBase,
    *,
    who: str,
    actor=None,
    action_key: NestedKey = "action",
    mask_key: NestedKey = MASK_KEY,
    reward_key: NestedKey = REWARD_KEY,
    min_trajectories: int = 2,
    renames: dict[str, str] | None = None,
) -> torch.Tensor:
    """The checks at the top of every update's ``step`` (LEM, CBEM, TRPO); returns the
    mask ``[mu, T]``.

    :func:`validate_trajectories` (shape, mask, finite rewards), then the entries an
    update reads, each a ``ValueError`` naming it, as :class:`~torchrl_em.objectives.LEMLoss`
    does: the action, the reward (``("next", "reward")``), and the actor's inputs
    (``actor.in_keys``, default ``"observation"``), which must be finite on valid steps,
    as must ``("next", <input>)`` where the batch has it. ``renames`` says how to point
    the update at another key, by entry (default ``set_keys(action=...)``,
    ``set_keys(reward=...)``, TorchRL's key convention, which every update follows).
    """
    if renames is None:
        renames = {"action": "set_keys(action=...)", "reward": "set_keys(reward=...)"}
    mask = validate_trajectories(
        trajectories,
        mask_key=mask_key,
        reward_key=reward_key,
        min_trajectories=min_trajectories,
        who=who,
    )
    inputs = list(getattr(actor, "in_keys", None) or ["observation"]) if actor is not None else []
    if not inputs:
        inputs = ["observation"]
    for name, key in (("action", action_key), ("reward", reward_key)):
        if trajectories.get(key, None) is None:
            hint = (
                f", or point the update at another key with {renames[name]}"
                if name in renames
                else ""
            )
            raise ValueError(f"{who}: the batch has no {name} entry {key!r}; add it{hint}")
    for key in inputs:
        value = trajectories.get(key, None)
        if value is None:
            raise ValueError(
                f"{who}: the batch has no entry {key!r}, an input of the actor (its in_keys)"
            )
        for where, entry in ((key, value), (("next", key), _next_entry(trajectories, key))):
            if entry is None or not entry.is_floating_point():
                continue
            valid = entry[mask] if entry.shape[: mask.dim()] == mask.shape else entry
            if not torch.isfinite(valid).all():
                raise ValueError(
                    f"{who}: the batch holds non-finite (NaN or inf) values in {where!r} "
                    "on valid steps (a diverged env or a broken observation transform?)"
                )
    return mask


def _next_entry(trajectories: TensorDictBase, key: NestedKey):
    following = trajectories.get("next", None)
    if following is None or not isinstance(following, TensorDictBase):
        return None
    return following.get(key, None)


class BoundlessDeltaWarning(UserWarning):
    """A KL bound ``delta`` so large that it bounds nothing."""


def warn_boundless_delta(delta: float, who: str) -> None:
    """Warn (:class:`BoundlessDeltaWarning`) when ``delta`` > 1 nat: a mean state KL that
    large lets a step move the policy anywhere (Table I uses 1e-3 to 1e-4)."""
    if delta > 1.0:
        import warnings

        warnings.warn(
            f"{who}: delta={delta:g} bounds nothing (a mean state KL of more than 1 nat; "
            "Table I uses 1e-3 to 1e-4): steps may be huge, or rejected for non-finite KL",
            BoundlessDeltaWarning,
            stacklevel=3,
        )


def _one_hot_distribution(distribution_class) -> bool:
    from torchrl.modules import MaskedOneHotCategorical, OneHotCategorical

    return issubclass(
        distribution_class,
        (torch.distributions.OneHotCategorical, OneHotCategorical, MaskedOneHotCategorical),
    )


def _distribution_class(actor):
    """The distribution class of a TorchRL ``ProbabilisticActor`` (``None`` if it has none)."""
    found = getattr(actor, "distribution_class", None)
    if found is not None:
        return found
    modules = getattr(actor, "module", None)
    if isinstance(modules, torch.nn.ModuleList | list | tuple):
        for module in reversed(list(modules)):
            found = getattr(module, "distribution_class", None)
            if found is not None:
                return found
    return None


def check_actor_action_spec(actor, action_spec, *, action_key: NestedKey = "action") -> None:
    """Raise ``TypeError`` when ``actor``'s distribution cannot drive ``action_spec``.

    TorchRL's ``GymEnv`` gives discrete actions a one-hot spec by default. An actor over
    torch's ``Categorical`` writes integer indices, which such an env silently misreads
    (CartPole episodes of 8-11 steps, nothing learned); a one-hot actor on an integer
    (``Categorical``) spec is wrong the other way round. Actors without a distribution
    (Q-value actors, plain modules) and non-discrete specs are not checked here.
    """
    from torchrl.data import Categorical, Composite, MultiOneHot, OneHot

    if isinstance(action_spec, Composite):
        action_spec = action_spec.get(action_key, None)
    distribution_class = _distribution_class(actor)
    if distribution_class is None or action_spec is None:
        return
    one_hot_spec = isinstance(action_spec, OneHot | MultiOneHot)
    integer_spec = isinstance(action_spec, Categorical)
    if not (one_hot_spec or integer_spec):
        return
    one_hot_actor = _one_hot_distribution(distribution_class)
    is_categorical = issubclass(
        distribution_class, torch.distributions.Categorical | torch.distributions.OneHotCategorical
    )
    if not is_categorical:
        return  # a continuous actor on a discrete spec is check_supported_policy's business
    if one_hot_spec and not one_hot_actor:
        raise TypeError(
            f"the actor samples integer actions ({distribution_class.__name__}) but the env's "
            f"action spec is {type(action_spec).__name__} (one-hot, TorchRL's GymEnv default "
            "for discrete actions): the env would misread every action. Use "
            "distribution_class=torchrl.modules.OneHotCategorical, or build the env with "
            "GymEnv(..., categorical_action_encoding=True) (as torchrl_em.envs.make_env does) "
            "and keep Categorical."
        )
    if integer_spec and one_hot_actor:
        raise TypeError(
            f"the actor samples one-hot actions ({distribution_class.__name__}) but the env's "
            "action spec is Categorical (integer indices): use "
            "distribution_class=torch.distributions.Categorical, or an env with a one-hot "
            "action spec (GymEnv's default)."
        )


#: Bytes kept per iteration by a run (its metrics row, as a Python dict).
ROW_BYTES = 2_000


def run_memory_bytes(
    *,
    step_bytes: int,
    max_steps: int,
    capacity: int,
    batch_steps: int,
    iterations: int,
    num_envs: int = 1,
    replay_steps: int = 0,
) -> dict[str, int]:
    """Estimate of the memory a training run allocates, in bytes, by part.

    ``step_bytes`` is what one stored environment step takes (observation, next
    observation, action, logits, reward and flags). The repository stores ``capacity``
    episodes padded to ``T = max_steps``, and an update works on ``mu <= capacity`` of
    them padded the same way (the sample and its log-probs, logits, references): counted
    as three repositories. One collector batch of ``batch_steps`` steps is held three
    times over, and every episode that ends in it is padded to ``T``: at least one per
    env copy, and ``batch_steps / 20`` for episodes of 20 steps on average (an untrained
    CartPole policy's). A replay buffer (DQN) holds ``replay_steps`` transitions, the
    metrics ``ROW_BYTES`` per iteration.

    Checked against a run here: CartPole with ``T = 10^5`` (20 episodes, ``b = 800``)
    peaked 0.79 GB above the ``T = 200`` run; this estimate gives 0.78 GB.
    """
    ending = min(batch_steps, max(num_envs, batch_steps // 20))  # episodes ending per batch
    return {
        "repository": 3 * capacity * max_steps * step_bytes,
        "batch": (3 * batch_steps + ending * max_steps) * step_bytes,
        "replay buffer": replay_steps * step_bytes,
        "metrics rows": iterations * ROW_BYTES,
    }


def physical_memory_bytes() -> int | None:
    """Physical memory of this machine (``None`` where ``os.sysconf`` cannot tell)."""
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(parts: dict[str, int], *, fraction: float = 0.5, limit: int | None = None) -> int:
    """Raise ``ValueError`` (with the estimate) when ``parts`` exceed ``fraction`` of the
    physical memory (or ``limit`` bytes); return the total."""
    total = sum(parts.values())
    if limit is None:
        physical = physical_memory_bytes()
        if physical is None:
            return total
        limit = int(physical * fraction)
    if total > limit:
        detail = ", ".join(f"{name} {_gib(size)}" for name, size in parts.items() if size)
        largest = max(parts, key=parts.get)
        fix = MEMORY_HINTS.get(largest, "--capacity, --max-steps, --batch-steps or --iterations")
        raise ValueError(
            f"this run would need about {_gib(total)} of memory ({detail}), more than the "
            f"{_gib(limit)} allowed ({fraction:.0%} of this machine's memory): most of it "
            f"is the {largest}; lower {fix}"
        )
    return total


#: The settings that size each part of :func:`run_memory_bytes` (and the networks).
MEMORY_HINTS = {
    "repository": "--capacity or --max-steps",
    "batch": "--batch-steps or --max-steps",
    "replay buffer": "DQN's buffer_size",
    "metrics rows": "--iterations",
    "networks": "--hidden (the widths of the hidden layers; --value-hidden for the critic)",
}


def _gib(size: int) -> str:
    return f"{size / 2**30:.3g} GiB"


def check_collector_actions(collector, actor=None) -> None:
    """:func:`check_actor_action_spec` for a TorchRL collector's policy (or ``actor``) and
    env; collectors whose env lives in other processes are not checked."""
    env = getattr(collector, "env", None)
    policy = actor if actor is not None else getattr(collector, "policy", None)
    spec = getattr(env, "action_spec", None)
    if policy is not None and spec is not None:
        check_actor_action_spec(policy, spec)
