"""TRPO with GAE, the paper's strongest baseline, on CBEM's trust-region engine."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_em.data.episodes import DONE_KEY, MASK_KEY, REWARD_KEY
from torchrl_em.data.validate import validate_update_batch, warn_boundless_delta
from torchrl_em.functional.policy import (
    detached_distribution,
    policy_distribution,
)
from torchrl_em.functional.returns import scaled_ranks
from torchrl_em.objectives.keys import TensorKeysMixin, forward_shared_keys
from torchrl_em.optimizers.critic import ValueBaseline, make_value_network  # noqa: F401 (re-export)
from torchrl_em.optimizers.trust_region import (
    FVP_METHODS,
    flat_concat,
    policy_kl_functions,
    trust_region_step,
)

#: ``TRPO(return_transform=...)``: ``None`` or, beyond standard TRPO, ``"rank"``.
TRPO_RETURN_TRANSFORMS = (None, "rank")


class TRPO(TensorKeysMixin):
    """Trust Region Policy Optimization with GAE advantages (Schulman et al.).

    One :meth:`step` on padded trajectories ``[mu, T]``:

    1. GAE advantages ``A_t`` (TorchRL's :class:`~torchrl.objectives.value.GAE`, with
       the current value network; episode ends and time-limit truncation come from
       ``("next", "done")`` / ``("next", "terminated")``), normalised over valid steps;
    2. gradient ``g`` of the importance-weighted surrogate
       ``L(theta') = mean_t pi_theta'(a_t|s_t) / pi_theta(a_t|s_t) A_t`` at ``theta``;
    3. the same CG / Fisher-vector-product / line-search engine as CBEM
       (:func:`~torchrl_em.optimizers.trust_region_step`, eq. 13-16), with the extra
       line-search condition that ``L`` improves;
    4. a few Adam epochs of regression of ``V(s_t)`` on GAE's ``value_target``.

    TRPO is on-policy: feed it (about) the latest batch's episodes, e.g. a repository
    whose capacity equals ``mu`` (see the ``trpo`` presets).

    Supported action distributions: ``Categorical``, ``OneHotCategorical``, ``Normal``,
    ``IndependentNormal`` and ``TanhNormal`` (those of
    :func:`~torchrl_em.functional.policy.check_supported_policy`; any other raises
    ``TypeError``).

    Args:
        actor: a TensorDict actor over one of those distributions (a TorchRL
            ``ProbabilisticActor``, or a module writing ``"logits"``), updated in place.
        value_network: a TensorDict module writing ``"state_value"``; ``None`` builds a
            tanh MLP of ``value_hidden`` units on the first :meth:`step`.

    Keyword Args:
        delta (float): trust-region size on the mean state KL. Table I: 1e-3; 1e-3 to
            5e-2 sensible (1e-2 is the usual TRPO default).
        gamma (float): discount (0.99).
        gae_lambda (float): GAE's lambda in [0, 1] (0.97, rllab's; 0.9-1 usual).
        normalize_advantage (bool): standardise advantages over the batch's valid steps.
        return_transform (str, optional): ``None`` (standard TRPO) or, beyond it,
            ``"rank"``: each valid step's advantage replaced by its centred rank in the
            batch, in [-1/2, 1/2] (mean 0; the fitness shaping that LEM and CBEM use at
            LunarLander's T = 1000, here centred because the surrogate has no baseline of
            its own). Replaces the standardisation.
        value_lr (float): Adam learning rate of the value network (1e-4 to 1e-2).
        value_epochs (int): passes over the batch's states per update (1 to ~20).
        value_minibatches (int): Adam steps per pass (each on a random 1/n of the states).
        value_hidden: hidden widths of the default value network.
        cg_iterations, cg_damping, backtrack_factor, max_backtracks, hessian_subsample:
            the engine's
            settings, as for :class:`~torchrl_em.optimizers.CBEM`.
        fvp (str): Fisher-vector products of the KL Hessian: ``"double_backprop"``
            (default, the classic TRPO product) or ``"gauss_newton"``
            (:func:`~torchrl_em.optimizers.trust_region.gauss_newton_fisher_vector_product`:
            same products up to rounding, ~1.6x cheaper; see ``DEFAULT_FVP`` there for why
            it is not the default).

    Attributes:
        tensor_keys: the input keys, renamed with ``set_keys`` (which renames the
            critic's keys of the same names too, ``critic.tensor_keys``):

            - action (NestedKey): the action taken. Default ``"action"``.
            - mask (NestedKey): validity of each padded step. Default
              ``("collector", "mask")``.
            - reward (NestedKey): per-step reward. Default ``("next", "reward")``.
            - done (NestedKey): episode end, for GAE. Default ``("next", "done")``.
            - terminated (NestedKey): termination, for GAE (a ``done`` step that is not
              ``terminated`` is a time limit, bootstrapped). Default
              ``("next", "terminated")``.
            - observation (NestedKey): the input of the value network built here.
              Default ``"observation"``.
            - value (NestedKey): where the value network writes ``V(s)``. Default
              ``"state_value"``.
            - logits (NestedKey): logits written by a plain ``TensorDictModule`` actor.
              Default ``"logits"``.
    """

    @dataclass
    class _AcceptedKeys:
        """Input keys of :class:`TRPO` (see the class docstring)."""

        action: NestedKey = "action"
        mask: NestedKey = MASK_KEY
        reward: NestedKey = REWARD_KEY
        done: NestedKey = DONE_KEY
        terminated: NestedKey = ("next", "terminated")
        observation: NestedKey = "observation"
        value: NestedKey = "state_value"
        logits: NestedKey = "logits"

    default_keys = _AcceptedKeys

    def __init__(
        self,
        actor: nn.Module,
        value_network: TensorDictModule | None = None,
        *,
        delta: float = 1e-3,
        gamma: float = 0.99,
        gae_lambda: float = 0.97,
        normalize_advantage: bool = True,
        return_transform: str | None = None,
        value_lr: float = 1e-3,
        value_epochs: int = 5,
        value_minibatches: int = 16,
        value_hidden: Sequence[int] = (32, 32),
        cg_iterations: int = 10,
        cg_damping: float = 1e-3,
        backtrack_factor: float = 0.8,
        max_backtracks: int = 15,
        hessian_subsample: int = 1,
        fvp: str = "double_backprop",
    ) -> None:
        if not (delta > 0 and math.isfinite(delta)):
            raise ValueError(f"delta must be positive and finite, got {delta}")
        warn_boundless_delta(delta, "TRPO")
        if return_transform not in TRPO_RETURN_TRANSFORMS:
            raise ValueError(
                f"return_transform must be one of {TRPO_RETURN_TRANSFORMS}, got {return_transform!r}"
            )
        self.return_transform = return_transform
        # gamma, gae_lambda and the value settings are checked by ValueBaseline below
        self.actor = actor
        self.delta = delta
        self.gamma = gamma
        self.gae_lambda = gae_lambda
        self.normalize_advantage = normalize_advantage
        self.cg_iterations = cg_iterations
        self.cg_damping = cg_damping
        self.backtrack_factor = backtrack_factor
        self.max_backtracks = max_backtracks
        if hessian_subsample < 1:
            raise ValueError(f"hessian_subsample must be >= 1, got {hessian_subsample}")
        self.hessian_subsample = hessian_subsample
        if fvp not in FVP_METHODS:
            raise ValueError(f"fvp must be one of {FVP_METHODS}, got {fvp!r}")
        self.fvp = fvp
        self.critic = ValueBaseline(
            value_network,
            gamma=gamma,
            gae_lambda=gae_lambda,
            lr=value_lr,
            epochs=value_epochs,
            minibatches=value_minibatches,
            hidden=value_hidden,
        )
        self._params = [p for p in actor.parameters() if p.requires_grad]

    def _forward_keys(self, keys: dict[str, NestedKey]) -> None:
        forward_shared_keys(self.critic, keys)  # reward, done, terminated, observation, value

    @property
    def value_network(self) -> TensorDictModule | None:
        """The critic's ``V(s)`` (``None`` until the first :meth:`step` builds it)."""
        return self.critic.value_network

    def state_dict(self) -> dict:
        """The value network and its optimizer (the policy belongs to the actor)."""
        return self.critic.state_dict()

    def load_state_dict(self, state: dict) -> None:
        if state and self.value_network is None:
            raise RuntimeError("TRPO.load_state_dict needs a value network: pass value_network=")
        self.critic.load_state_dict(state)

    def step(self, trajectories: TensorDictBase) -> TensorDict:
        """One TRPO update plus the value-network fit; returns diagnostics.

        Diagnostics: those of :func:`~torchrl_em.optimizers.trust_region_step` (``kl``,
        ``accepted``, ``applied``, ``skipped``, ``backtracks``, ``step_fraction``,
        ``cg_residual``, ``surrogate_improvement``, ...) and ``value_loss`` (the value
        network's mean squared error over its fit's last pass, :meth:`ValueBaseline.fit`).
        """
        keys = self.tensor_keys
        mask = validate_update_batch(  # [mu, T]
            trajectories,
            who="TRPO",
            actor=self.actor,
            action_key=keys.action,
            mask_key=keys.mask,
            reward_key=keys.reward,
            renames={"action": "set_keys(action=...)", "reward": "set_keys(reward=...)"},
        )
        n_valid = mask.sum()
        ranked = self.return_transform == "rank"
        advantage, value_target = self.critic.advantages(
            trajectories, mask, normalize=self.normalize_advantage and not ranked
        )
        if ranked:  # centred ranks over the valid steps (padding stays 0)
            advantage = advantage.masked_scatter(mask, scaled_ranks(advantage[mask]) - 0.5)

        action = trajectories.get(keys.action)
        with torch.no_grad():
            dist = policy_distribution(self.actor, trajectories, logits_key=keys.logits)
            reference = detached_distribution(dist)
            reference_log_prob = reference.log_prob(action)  # [mu, T]

        def surrogate_fn() -> torch.Tensor:
            dist = policy_distribution(self.actor, trajectories, logits_key=keys.logits)
            log_prob = dist.log_prob(action)
            ratio = torch.exp(torch.where(mask, log_prob - reference_log_prob, 0.0))
            return (ratio * advantage).sum() / n_valid

        kl_fn, curvature_kl_fn = policy_kl_functions(
            self.actor,
            trajectories,
            mask,
            reference,
            hessian_subsample=self.hessian_subsample,
            fvp=self.fvp,
            logits_key=keys.logits,
        )

        with torch.enable_grad():
            g = flat_concat(torch.autograd.grad(surrogate_fn(), self._params))  # [P]
        out = trust_region_step(
            self._params,
            g,
            kl_fn,
            delta=self.delta,
            curvature_kl_fn=curvature_kl_fn,
            surrogate_fn=surrogate_fn,
            cg_iterations=self.cg_iterations,
            cg_damping=self.cg_damping,
            backtrack_factor=self.backtrack_factor,
            max_backtracks=self.max_backtracks,
        )
        out.set("value_loss", self.critic.fit(trajectories, mask, value_target))
        return out
