"""Evaluation episodes: a policy's undiscounted returns on fresh env seeds.

Used by ``torchrl-em evaluate`` and by the greedy evaluations of a training run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from torchrl_em.envs.make import load_normalization_state, make_env

__all__ = ["EVAL_SEED", "ReturnStats", "first_episode_returns", "run_episodes"]

#: Environment seeds of the evaluation episodes start here (training uses small seeds).
EVAL_SEED = 10_000


@dataclass
class ReturnStats:
    """Undiscounted returns of the evaluation episodes."""

    returns: list[float]

    @property
    def mean(self) -> float:
        return sum(self.returns) / len(self.returns)

    @property
    def std(self) -> float:
        mean = self.mean
        return math.sqrt(sum((r - mean) ** 2 for r in self.returns) / len(self.returns))

    @property
    def min(self) -> float:
        return min(self.returns)

    @property
    def max(self) -> float:
        return max(self.returns)

    def line(self, name: str) -> str:
        return (
            f"{name:<9} {len(self.returns)} episodes  mean {self.mean:8.2f}  std {self.std:7.2f}"
            f"  min {self.min:8.2f}  max {self.max:8.2f}"
        )


def first_episode_returns(rollout: TensorDictBase) -> torch.Tensor:
    """Undiscounted return of each row's first episode in a rollout ``[n, steps]``."""
    done = rollout.get(("next", "done")).squeeze(-1)  # [n, steps]
    reward = rollout.get(("next", "reward")).squeeze(-1)
    before_first_end = (done.long().cumsum(-1) - done.long()) == 0  # up to the first done
    if not done.any(-1).all():
        raise RuntimeError("an evaluation episode did not finish within max_steps")
    return (reward * before_first_end).sum(-1)


def run_episodes(
    config,
    policy,
    episodes: int,
    exploration: ExplorationType,
    *,
    chunk: int = 16,
    seed: int = EVAL_SEED,
    progress: bool = True,
    desc: str = "",
    normalization: dict | None = None,
) -> ReturnStats:
    """``episodes`` episodes of ``policy`` in copies of the run's env (``config.env``,
    ``config.max_steps``: a :class:`~torchrl_em.config.schema.TrainConfig`), ``chunk`` at a
    time, on the env seeds from ``seed`` on.

    A run with ``config.normalize_observations`` needs ``normalization``, the statistics
    it trained with (:func:`~torchrl_em.envs.normalization_state`): the episodes see
    observations standardised by them, frozen. Without them this raises ``ValueError``
    rather than show the policy observations it never saw in training.
    """
    normalize = bool(getattr(config, "normalize_observations", False))
    if normalize and normalization is None:
        raise ValueError(
            f"the run normalises observations (normalize_observations) but no "
            f"normalisation statistics were given: its policy cannot be evaluated on raw "
            f"{config.env} observations"
        )
    if normalization is not None and not normalize:
        raise ValueError("normalisation statistics given for a run without normalize_observations")
    returns: list[float] = []
    with tqdm(total=episodes, desc=desc, disable=not progress) as bar:
        while len(returns) < episodes:
            n = min(chunk, episodes - len(returns))
            env = make_env(
                config.env,
                num_envs=n,
                max_steps=config.max_steps,
                seed=seed + len(returns),
                normalize_observations=normalize,
            )
            if normalize:
                load_normalization_state(env, normalization, frozen=True)
            with torch.no_grad(), set_exploration_type(exploration):
                rollout = env.rollout(
                    config.max_steps, policy, break_when_any_done=False, auto_reset=True
                )
            env.close()
            returns.extend(first_episode_returns(rollout).tolist())
            bar.update(n)
    return ReturnStats(returns)
