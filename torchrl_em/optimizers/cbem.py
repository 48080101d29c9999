"""CBEM: the constrained Bayesian EM update (paper section III, Algorithm 1)."""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import nn

from torchrl_em.data.episodes import MASK_KEY, REWARD_KEY
from torchrl_em.data.segments import split_into_segments
from torchrl_em.data.validate import validate_update_batch
from torchrl_em.functional.policy import (
    detached_distribution,
    policy_distribution,
)
from torchrl_em.functional.returns import ReturnFn, discounted_returns, scaled_ranks
from torchrl_em.objectives.keys import TensorKeysMixin, forward_shared_keys
from torchrl_em.optimizers.bayesian_quadrature import (
    GRAM_PRECISIONS,
    HYPERPARAMETERS,
    KERNELS,
    Hyperparameters,
    Kernel,
    bayesian_quadrature,
    trajectory_scores,
)
from torchrl_em.optimizers.trust_region import (
    policy_kl_functions,
    skipped_diagnostics,
    trust_region_step,
)

if TYPE_CHECKING:
    from torchrl_em.optimizers.critic import ValueBaseline

#: What one Bayesian-quadrature sample is (``CBEM(credit=...)``): ``"trajectory"`` (the
#: paper: a whole trajectory and its return) or, beyond the paper, ``"gae"`` (a segment of
#: ``segment_length`` steps and the GAE advantage of a learned ``V(s)`` at its first step).
CBEM_CREDITS = ("trajectory", "gae")
#: ``CBEM(return_transform=...)``: ``None`` (the paper) or, beyond it, ``"rank"`` (each
#: sample's value replaced by its rank in the batch, in [0, 1]).
CBEM_RETURN_TRANSFORMS = (None, "rank")
#: ``CBEM(entropy_gate=...)``: when the entropy bonus applies (beyond the paper).
ENTROPY_GATES = (None, "below_best")


def mean_policy_entropy(dist: torch.distributions.Distribution, mask: torch.Tensor):
    """Mean entropy of ``dist`` (per state, ``[mu, T]``) over the valid states of ``mask``;
    NaN where the distribution has no closed-form entropy (e.g. a tanh-squashed Gaussian).

    A diagnostic of the policy's exploration: ``log(A)`` for a uniform categorical
    policy over ``A`` actions, 0 for a deterministic one."""
    try:
        entropy = dist.entropy()
    except NotImplementedError:
        return torch.tensor(math.nan)
    while entropy.dim() > mask.dim():
        entropy = entropy.sum(-1)  # independent action dimensions
    n_valid = mask.sum().clamp_min(1)
    return (torch.where(mask, entropy, torch.zeros_like(entropy)).sum() / n_valid).float()


class CBEM(TensorKeysMixin):
    """Constrained Bayesian Expectation-Maximization policy update (Algorithm 1).

    One :meth:`step` on ``mu`` padded whole trajectories ``[mu, T]`` (lines 3-6):

    1. reference policy ``pi_theta`` at the current parameters (detached logits);
    2. returns ``R(xi_i)`` (eq. 1, discounted by ``gamma``, or any ``return_fn``) and
       ``Y = R - mean R``;
    3. scores ``U`` (:func:`~torchrl_em.optimizers.trajectory_scores`) and the Bayesian
       policy gradient ``g = U C Y`` (eq. 8-12,
       :func:`~torchrl_em.optimizers.bayesian_quadrature`), its GP hyperparameters
       fixed or fitted to the batch by marginal likelihood;
    4. ``Delta = CG(A, g)`` on the Hessian ``A`` of the mean state KL ``D1`` (eq. 13-16)
       and the line search ``theta + alpha sqrt(2 delta / Delta^T A Delta) Delta``,
       ``alpha = 1, 0.8, ...`` until the measured ``D1 <= delta``
       (:func:`~torchrl_em.optimizers.trust_region_step`). If no ``alpha`` passes,
       ``theta`` is kept (the paper's loop would run on; 15 tries is rllab's cap).

    A batch whose returns are all equal (``Y = 0``: CartPole once every episode lasts
    ``T`` steps) has no gradient; it is skipped (``skipped=True``) and the parameters are
    left untouched.

    Supported action distributions: ``Categorical``, ``OneHotCategorical``, ``Normal``,
    ``IndependentNormal`` and ``TanhNormal`` (those of
    :func:`~torchrl_em.functional.policy.check_supported_policy`; any other raises
    ``TypeError``).

    Args:
        actor: a TensorDict actor over one of those distributions (a TorchRL
            ``ProbabilisticActor``, or a module writing ``"logits"``); its parameters are
            updated in place.

    Keyword Args:
        delta (float): trust-region size on ``D1`` (eq. 15). Table I: 1e-4; 1e-4 to 1e-2
            sensible, larger learns faster on CartPole at some risk of collapse.
        gamma (float): discount of ``R(xi)`` (eq. 1), 0.99.
        return_fn: optional ``(reward [mu, T], mask [mu, T]) -> R [mu]`` replacing the
            discounted return (the paper's arbitrary ``F``).
        kernel (str): ``"fisher"`` (eq. 9-12), ``"identity"`` (``C = I``, ablation) or
            ``"fisher+initial_state"`` (extension: plus an RBF kernel over the first
            observation, a fitted control variate; needs ``hyperparameters="fitted"``).
        hyperparameters (str): ``"fixed"`` (the paper: ``fisher_damping`` and ``noise``
            below) or ``"fitted"`` (kernel scale, noise and damping chosen per update by
            the GP's restricted marginal likelihood of the returns; see
            :func:`~torchrl_em.optimizers.bayesian_quadrature`). Default ``"fixed"``: the
            fitted variant did not measure better (benchmarks/README.md).
        fisher_damping (float): relative ``eps`` of the damped sampled Fisher (1e-3 to
            1e2, default 1; see :func:`bayesian_quadrature`). Fixed settings only.
        noise (float): relative GP noise ``sigma / mu`` of eq. 12 (1e-2 to 1e2, default 1).
            Fixed settings only.
        cg_iterations (int): conjugate-gradient steps for ``Delta`` (10 in the paper).
        cg_damping (float): damping added to ``A`` in CG (1e-5 to 1e-1, default 1e-3).
        backtrack_factor (float): line-search shrink factor (0.8 in the paper, in (0, 1)).
        max_backtracks (int): line-search tries (15 in the paper).
        hessian_subsample (int): build the KL Hessian ``A`` of the CG solve from every
            k-th trajectory only (1 = all, the paper). CG dominates the update's cost,
            so k = 5 makes it ~3x cheaper (OpenAI baselines' TRPO uses every 5th
            state); the line search still measures ``D1`` on the whole batch.
        score_chunk_size (int, optional): trajectories per vmapped chunk in
            :func:`trajectory_scores` (``None``: all at once).
        gram_precision (str): ``"float64"`` (default) or ``"float32"``: the dtype of the
            Gram matrix of eq. 9-12 (see :func:`bayesian_quadrature`). Beyond the paper, a
            speed option: the Gram matrix costs ``O(n^2 P)`` over ``n`` segments, 8-28% of
            the update in early iterations of the LunarLander T = 1000 preset, and most of
            it once ~1,300 segments (1000-step episodes) are stored (benchmarks/README.md).
        credit (str): ``"trajectory"`` (the paper) or, beyond it, ``"gae"``: the batch is
            cut into segments of ``segment_length`` steps
            (:func:`~torchrl_em.data.segments.split_into_segments`), each a short
            trajectory from a visited state with score ``sum_t grad log pi(a_t|s_t)``
            over its steps and value ``Y`` the standardised GAE advantage of ``critic``
            at its first step (with ``gae_lambda = 1`` that is ``G_t - V(s_t)``, an
            unbiased value for every step of the segment). Eq. 8-12 then run over the
            segments instead of the trajectories, and ``critic`` is fitted after each
            update, as TRPO's. ``segment_length >= T`` keeps one segment per trajectory.
        segment_length (int): steps per segment with ``credit="gae"`` (>= 1). The Gram
            matrix is ``n x n`` over the ``n`` segments, so short segments on long
            batches cost ``O(n^2 P)``.
        critic: the :class:`~torchrl_em.optimizers.critic.ValueBaseline` of
            ``credit="gae"`` (required there, unused otherwise).
        return_transform (str, optional): ``None`` (the paper) or, beyond it, ``"rank"``:
            the samples' values (returns or advantages) replaced by their ranks in the
            batch, scaled to [0, 1] (the fitness shaping that makes LEM solve LunarLander
            at T = 1000).
        entropy_bonus (float): beyond the paper (0, the paper, by default): the ascent
            direction of eq. 15-16 becomes ``g + w |g| / |h| h``, with ``g`` the gradient
            of eq. 8-12, ``h = grad H(theta)`` the gradient of the policy's mean entropy
            over the batch's valid states (:func:`mean_policy_entropy`) and ``w =
            entropy_bonus`` (0 to ~1; ``w = 1`` weighs both directions alike). The
            trust region (eq. 13-16) then bounds the step as before. It counters an
            entropy collapse: with a few trajectories per update, steps at ``D1 = delta``
            along a noisy ``g`` can drive the policy towards a deterministic but poor
            one, from which the batches no longer say which way to go
            (benchmarks/results/cbem-stalls).
        entropy_floor (float, optional): with ``entropy_bonus``, apply it only while the
            mean entropy ``H(theta)`` is below this many nats (``None``: always). For two
            actions ``log 2 = 0.69`` is the uniform policy's entropy.
        entropy_gate (str, optional): with ``entropy_bonus``, ``None`` (apply it as
            above) or ``"below_best"``: apply it only while fewer than half of the batch's
            samples share its best value ``R`` (eq. 1), i.e. not once most episodes
            reach the best return (CartPole's time limit), where a bonus only adds
            failures to a nearly solved policy.
        entropy_patience (int, optional): with ``entropy_bonus``, apply it only once this
            many updates in a row (>= 1) set no new best of the running mean of the
            batches' mean return ``R`` (eq. 1; exponential, weight 0.05 per update): a
            stall. ``None``: whatever the returns do.
        max_reuse (int, optional): beyond the paper (``None``, the paper, by default):
            a trajectory enters the quadrature (eq. 8-12) and the KL bound (eq. 13) of at
            most this many updates (>= 1). Algorithm 1 draws ``mu`` trajectories from the
            repository each iteration, so with a small repository (``capacity = mu``)
            the same few trajectories steer many successive steps of size ``delta``
            along nearly the same direction. Trajectories are recognised by their
            length, return and first and last observations; the ones used up are left
            out of the batch, and with fewer than 2 left the update is skipped
            (``skipped=True``, ``stale=True``).

    Attributes:
        tensor_keys: the input keys, renamed with ``set_keys`` (which renames the
            ``critic``'s ``reward`` and ``observation`` keys too):

            - action (NestedKey): the action taken. Default ``"action"``.
            - mask (NestedKey): validity of each padded step. Default
              ``("collector", "mask")``.
            - reward (NestedKey): per-step reward. Default ``("next", "reward")``.
            - observation (NestedKey): the observation, read where a trajectory's
              states matter beyond the actor's inputs: the first observation of the
              ``"fisher+initial_state"`` kernel, and the first and last ones by which
              ``max_reuse`` recognises a trajectory. Default ``"observation"``.
            - logits (NestedKey): logits written by a plain ``TensorDictModule`` actor.
              Default ``"logits"``.
    """

    @dataclass
    class _AcceptedKeys:
        """Input keys of :class:`CBEM` (see the class docstring)."""

        action: NestedKey = "action"
        mask: NestedKey = MASK_KEY
        reward: NestedKey = REWARD_KEY
        observation: NestedKey = "observation"
        logits: NestedKey = "logits"

    default_keys = _AcceptedKeys

    def __init__(
        self,
        actor: nn.Module,
        *,
        delta: float = 1e-4,
        gamma: float = 0.99,
        return_fn: ReturnFn | None = None,
        kernel: Kernel = "fisher",
        hyperparameters: Hyperparameters = "fixed",
        fisher_damping: float = 1.0,
        noise: float = 1.0,
        cg_iterations: int = 10,
        cg_damping: float = 1e-3,
        backtrack_factor: float = 0.8,
        max_backtracks: int = 15,
        hessian_subsample: int = 1,
        score_chunk_size: int | None = None,
        gram_precision: str = "float64",
        credit: str = "trajectory",
        segment_length: int = 50,
        critic: ValueBaseline | None = None,
        return_transform: str | None = None,
        entropy_bonus: float = 0.0,
        entropy_floor: float | None = None,
        entropy_gate: str | None = None,
        entropy_patience: int | None = None,
        max_reuse: int | None = None,
    ) -> None:
        if credit not in CBEM_CREDITS:
            raise ValueError(f"credit must be one of {CBEM_CREDITS}, got {credit!r}")
        if credit == "gae" and critic is None:
            raise ValueError("credit='gae' needs a critic (a ValueBaseline): pass critic=")
        if credit == "gae" and return_fn is not None:
            raise ValueError(
                "return_fn sets whole-trajectory returns: it needs credit='trajectory'"
            )
        if not (isinstance(segment_length, int) and segment_length >= 1):
            raise ValueError(f"segment_length must be an integer >= 1, got {segment_length!r}")
        if return_transform not in CBEM_RETURN_TRANSFORMS:
            raise ValueError(
                f"return_transform must be one of {CBEM_RETURN_TRANSFORMS}, got {return_transform!r}"
            )
        if not (delta > 0 and math.isfinite(delta)):
            raise ValueError(f"delta must be positive and finite, got {delta}")
        if not 0 < gamma <= 1:
            raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {KERNELS}, got {kernel!r}")
        if hyperparameters not in HYPERPARAMETERS:
            raise ValueError(
                f"hyperparameters must be one of {HYPERPARAMETERS}, got {hyperparameters!r}"
            )
        if kernel == "fisher+initial_state" and hyperparameters != "fitted":
            raise ValueError("kernel='fisher+initial_state' needs hyperparameters='fitted'")
        if not (fisher_damping > 0 and noise > 0):
            raise ValueError(
                f"fisher_damping and noise must be positive, got {fisher_damping}, {noise}"
            )
        if cg_iterations < 1:
            raise ValueError(f"cg_iterations must be >= 1, got {cg_iterations}")
        if cg_damping < 0:
            raise ValueError(f"cg_damping must be >= 0, got {cg_damping}")
        if not 0 < backtrack_factor < 1:
            raise ValueError(f"backtrack_factor must lie in (0, 1), got {backtrack_factor}")
        if max_backtracks < 1:
            raise ValueError(f"max_backtracks must be >= 1, got {max_backtracks}")
        if gram_precision not in GRAM_PRECISIONS:
            raise ValueError(
                f"gram_precision must be one of {GRAM_PRECISIONS}, got {gram_precision!r}"
            )
        if not (math.isfinite(entropy_bonus) and entropy_bonus >= 0):
            raise ValueError(f"entropy_bonus must be finite and >= 0, got {entropy_bonus}")
        if entropy_floor is not None and not (math.isfinite(entropy_floor) and entropy_floor > 0):
            raise ValueError(f"entropy_floor must be positive (or None), got {entropy_floor}")
        if max_reuse is not None and not (isinstance(max_reuse, int) and max_reuse >= 1):
            raise ValueError(f"max_reuse must be an integer >= 1 (or None), got {max_reuse!r}")
        self.max_reuse = max_reuse
        self._uses: OrderedDict[tuple, int] = OrderedDict()  # trajectory -> updates
        if entropy_gate not in ENTROPY_GATES:
            raise ValueError(f"entropy_gate must be one of {ENTROPY_GATES}, got {entropy_gate!r}")
        self.entropy_gate = entropy_gate
        if entropy_patience is not None and not (
            isinstance(entropy_patience, int) and entropy_patience >= 1
        ):
            raise ValueError(
                f"entropy_patience must be an integer >= 1 (or None), got {entropy_patience!r}"
            )
        self.entropy_patience = entropy_patience
        self._progress = [math.nan, -math.inf, 0]  # running mean, its best, updates since
        self.entropy_bonus = entropy_bonus
        self.entropy_floor = entropy_floor
        self.gram_precision = gram_precision
        self.actor = actor
        self.delta = delta
        self.gamma = gamma
        self.return_fn = return_fn
        self.kernel = kernel
        self.hyperparameters = hyperparameters
        self.fisher_damping = fisher_damping
        self.noise = noise
        self.cg_iterations = cg_iterations
        self.cg_damping = cg_damping
        self.backtrack_factor = backtrack_factor
        self.max_backtracks = max_backtracks
        if hessian_subsample < 1:
            raise ValueError(f"hessian_subsample must be >= 1, got {hessian_subsample}")
        self.hessian_subsample = hessian_subsample
        self.score_chunk_size = score_chunk_size
        self.credit = credit
        self.segment_length = segment_length
        self.critic = critic if credit == "gae" else None
        self.return_transform = return_transform
        self._params = [p for p in actor.parameters() if p.requires_grad]

    def _forward_keys(self, keys: dict[str, NestedKey]) -> None:
        forward_shared_keys(self.critic, keys)  # the critic's reward and observation

    def state_dict(self) -> dict:
        """The critic's network and optimizer with ``credit="gae"``; with ``max_reuse``
        also the use counts (under ``"reuse"``, the critic's then under ``"critic"``);
        otherwise CBEM keeps no state between updates beyond the actor's parameters."""
        critic = {} if self.critic is None else self.critic.state_dict()
        if self.max_reuse is None and self.entropy_patience is None:
            return critic
        state = {"reuse": list(self._uses.items()), "progress": list(self._progress)}
        if self.critic is not None:
            state["critic"] = critic
        return state

    def load_state_dict(self, state: dict) -> None:
        if self.max_reuse is not None or self.entropy_patience is not None:
            self._uses = OrderedDict((tuple(k), int(v)) for k, v in state.get("reuse", []))
            self._progress = list(state.get("progress", [math.nan, -math.inf, 0]))
            state = state.get("critic", {})
        if self.critic is not None:
            self.critic.load_state_dict(state)
        elif state:
            raise RuntimeError("CBEM.load_state_dict: state for a critic, but credit='trajectory'")

    #: Use counts kept for at most this many trajectories (the oldest are forgotten).
    REUSE_MEMORY = 100_000

    def _fresh(self, trajectories: TensorDictBase, mask: torch.Tensor):
        """``max_reuse``: the rows of ``trajectories`` used in fewer than ``max_reuse``
        updates (a bool ``[mu]``) and their keys, whose counts :meth:`_count_use` raises."""
        keys = self.tensor_keys
        lengths = mask.sum(-1)  # [mu]
        reward = trajectories.get(keys.reward)
        if reward.dim() == mask.dim() + 1:
            reward = reward.squeeze(-1)
        totals = torch.where(mask, reward, torch.zeros_like(reward)).sum(-1)
        obs = self._observation(trajectories).flatten(2)  # [mu, T, d]
        last = (lengths - 1).clamp_min(0)
        first_obs = obs[:, 0]
        last_obs = obs[torch.arange(obs.shape[0]), last]
        ids = [
            (int(n), float(r), *map(float, a), *map(float, b))
            for n, r, a, b in zip(lengths, totals, first_obs, last_obs, strict=True)
        ]
        fresh = torch.tensor([self._uses.get(k, 0) < self.max_reuse for k in ids])
        return fresh, ids

    def _observation(self, trajectories: TensorDictBase) -> torch.Tensor:
        """``tensor_keys.observation`` of the batch, or a ``ValueError`` naming it."""
        key = self.tensor_keys.observation
        observation = trajectories.get(key, None)
        if observation is None:
            raise ValueError(
                f"CBEM: the batch has no observation entry {key!r} (max_reuse and the "
                "fisher+initial_state kernel read it); add it, or point the update at "
                "another key with set_keys(observation=...)"
            )
        return observation

    def _count_use(self, keys) -> None:
        for key in keys:
            self._uses[key] = self._uses.pop(key, 0) + 1
        while len(self._uses) > self.REUSE_MEMORY:
            self._uses.popitem(last=False)

    def returns(self, trajectories: TensorDictBase, mask: torch.Tensor) -> torch.Tensor:
        """``R(xi_i)`` of each trajectory, ``[mu]`` (eq. 1 or ``return_fn``)."""
        reward = trajectories.get(self.tensor_keys.reward)
        if reward.dim() == mask.dim() + 1:
            reward = reward.squeeze(-1)
        if self.return_fn is not None:
            return self.return_fn(reward, mask)
        return discounted_returns(reward, mask, self.gamma)

    def step(self, trajectories: TensorDictBase) -> TensorDict:
        """One CBEM update (Algorithm 1, lines 3-6) on ``[mu, T]`` trajectories.

        Returns a batch-less TensorDict of diagnostics: ``kl`` (measured ``D1`` of the kept
        parameters, 0 if unchanged), ``accepted``, ``applied``, ``skipped`` (degenerate
        batch: equal returns, zero or non-finite gradient / CG step), ``backtracks``,
        ``step_fraction`` (``alpha``), ``cg_residual`` (relative), ``grad_norm``,
        ``step_scale`` (``sqrt(2 delta / Delta^T A Delta)``), ``expected_improvement``,
        ``return_mean``, ``return_std``, ``entropy`` (the policy's mean entropy over the
        batch's valid states, :func:`mean_policy_entropy`), ``scores_seconds`` (time spent
        on ``U``) and, when
        the gradient was computed, the GP's ``bq_*`` values (:class:`BQEstimate`:
        ``bq_scale``, ``bq_noise``, ``bq_relative_noise``, ``bq_fisher_damping``,
        ``bq_state_scale``, ``bq_log_evidence``, ``bq_weight_spread``,
        ``bq_signal_fraction``); with
        ``entropy_bonus > 0`` also ``entropy_weight`` (the ``w`` applied, 0 above
        ``entropy_floor``); with ``max_reuse`` also ``fresh`` (trajectories not yet used
        up) and ``stale`` (skipped: fewer than 2 fresh); with
        ``credit="gae"`` also ``segments`` (their number) and ``value_loss`` (the
        critic's mean squared error over its fit's last pass).
        """
        keys = self.tensor_keys
        mask = validate_update_batch(  # [mu, T]
            trajectories,
            who="CBEM",
            actor=self.actor,
            action_key=keys.action,
            mask_key=keys.mask,
            reward_key=keys.reward,
            renames={"action": "set_keys(action=...)", "reward": "set_keys(reward=...)"},
        )
        reuse_stats = {}
        if self.max_reuse is not None:
            fresh, ids = self._fresh(trajectories, mask)
            reuse_stats = {"fresh": fresh.sum().float(), "stale": torch.tensor(False)}
            if int(fresh.sum()) < 2:
                out = skipped_diagnostics(torch.tensor(0.0))
                out.update({**reuse_stats, "stale": torch.tensor(True)})
                return out
            if not fresh.all():
                trajectories, mask = trajectories[fresh], mask[fresh]
            self._count_use([k for k, f in zip(ids, fresh.tolist(), strict=True) if f])
        returns = self.returns(trajectories, mask).detach()  # [mu]
        if self.entropy_patience is not None:
            self._track_progress(float(returns.float().mean()))
        stats = {
            "return_mean": returns.float().mean(),
            "return_std": returns.float().std(unbiased=False),
            "scores_seconds": torch.tensor(0.0),
            **reuse_stats,
        }
        samples, values, initial_observation, value_target = self.quadrature_samples(
            trajectories, mask, returns=returns
        )
        if self.credit == "gae":
            stats["segments"] = torch.tensor(float(values.shape[0]))
        out = self._update(trajectories, mask, samples, values, initial_observation, stats)
        if value_target is not None:
            out.set("value_loss", self.critic.fit(trajectories, mask, value_target))
        return out

    def quadrature_samples(
        self,
        trajectories: TensorDictBase,
        mask: torch.Tensor,
        *,
        returns: torch.Tensor | None = None,
    ) -> tuple[TensorDictBase, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """What eq. 8-12 integrate over: ``(samples, values, initial_observation,
        value_target)``.

        ``credit="trajectory"``: the ``[mu, T]`` trajectories and their returns ``R``.
        ``credit="gae"``: ``[n, segment_length]`` segments and the standardised GAE
        advantage at each one's first step (plus the critic's ``value_target`` for its fit
        after the update). ``return_transform="rank"`` replaces the values by their
        ranks. ``initial_observation`` (each sample's first observation) is set for the
        ``"fisher+initial_state"`` kernel only. ``returns``: the trajectories' returns if
        already computed.
        """
        value_target = initial_observation = None
        if self.credit == "trajectory":
            samples = trajectories
            if returns is None:
                returns = self.returns(trajectories, mask)
            values = returns.detach()  # [mu]
            if self.kernel == "fisher+initial_state":
                initial_observation = self._observation(trajectories)[:, 0]  # [mu, obs]
        else:
            keys = self.tensor_keys
            advantage, value_target = self.critic.advantages(trajectories, mask)  # [mu, T]
            inputs = getattr(self.actor, "in_keys", None) or [keys.observation]
            samples, trajectory, start = split_into_segments(
                trajectories,
                mask,
                self.segment_length,
                keys=[*inputs, keys.action],
                mask_key=keys.mask,
            )  # [n, L]
            values = advantage[trajectory, start].detach()  # [n]
            if self.kernel == "fisher+initial_state":
                initial_observation = self._observation(trajectories)[trajectory, start]
        if self.return_transform == "rank":
            values = scaled_ranks(values)
        return samples, values, initial_observation, value_target

    def _track_progress(self, batch_mean: float) -> None:
        """``entropy_patience``: the running mean of the batch means, its best, and the
        updates since that best."""
        running, best, since = self._progress
        running = batch_mean if math.isnan(running) else 0.95 * running + 0.05 * batch_mean
        if running > best:
            best, since = running, 0
        else:
            since += 1
        self._progress = [running, best, since]

    def _with_entropy_bonus(
        self,
        g: torch.Tensor,
        trajectories: TensorDictBase,
        mask: torch.Tensor,
        entropy: torch.Tensor,
        values: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(g + w |g| / |h| h, w)`` of ``entropy_bonus``; ``w = 0`` (``g`` unchanged)
        above ``entropy_floor``, where ``entropy_gate`` closes, or where ``h`` is zero or
        not finite."""
        zero = torch.tensor(0.0)
        if not torch.isfinite(entropy) or (
            self.entropy_floor is not None and float(entropy) >= self.entropy_floor
        ):
            return g, zero
        if self.entropy_patience is not None and self._progress[2] < self.entropy_patience:
            return g, zero
        if self.entropy_gate == "below_best":
            at_best = (values >= values.max() - 1e-6 * values.abs().max().clamp_min(1.0)).sum()
            if 2 * int(at_best) >= values.numel():
                return g, zero
        with torch.enable_grad():
            dist = policy_distribution(self.actor, trajectories, logits_key=self.tensor_keys.logits)
            h_mean = mean_policy_entropy(dist, mask)
            grads = torch.autograd.grad(h_mean, self._params, allow_unused=True)
        h = torch.cat(
            [
                (torch.zeros_like(p) if d is None else d).reshape(-1)
                for d, p in zip(grads, self._params, strict=True)
            ]
        ).to(g.dtype)  # [P]
        h_norm = h.norm()
        if not (torch.isfinite(h).all() and h_norm > 0):
            return g, zero
        w = torch.tensor(float(self.entropy_bonus))
        return g + w * (g.norm() / h_norm) * h, w

    def _update(
        self,
        trajectories: TensorDictBase,
        mask: torch.Tensor,
        samples: TensorDictBase,
        values: torch.Tensor,
        initial_observation: torch.Tensor | None,
        stats: dict,
    ) -> TensorDict:
        """Eq. 8-16 with the quadrature over ``samples`` (trajectories or segments) valued
        by ``values``; the KL bound over every valid state of ``trajectories``."""
        keys = self.tensor_keys
        with torch.no_grad():
            dist = policy_distribution(self.actor, trajectories, logits_key=keys.logits)
            reference = detached_distribution(dist)
        stats["entropy"] = mean_policy_entropy(reference, mask)
        spread = (values.max() - values.min()).abs()
        scale = values.abs().max().clamp_min(1.0)
        if not torch.isfinite(values).all() or spread <= 1e-6 * scale:
            # Y = R - mean R is 0 (up to rounding): no direction to step along.
            out = skipped_diagnostics(torch.tensor(0.0))
            out.update(stats)
            return out

        t0 = time.perf_counter()
        U = trajectory_scores(
            self.actor,
            samples,
            action_key=keys.action,
            mask_key=keys.mask,
            logits_key=keys.logits,
            chunk_size=self.score_chunk_size,
        )  # [mu, P] (or [n, P] segments)
        stats["scores_seconds"] = torch.tensor(time.perf_counter() - t0)
        estimate = bayesian_quadrature(
            U,
            values,
            fisher_damping=self.fisher_damping,
            noise=self.noise,
            kernel=self.kernel,
            hyperparameters=self.hyperparameters,
            initial_observation=initial_observation,
            gram_precision=self.gram_precision,
        )
        g = estimate.gradient  # [P]
        del U
        if self.kernel != "identity":
            stats.update(estimate.diagnostics())
        if self.entropy_bonus > 0:
            g, stats["entropy_weight"] = self._with_entropy_bonus(
                g, trajectories, mask, stats["entropy"], values
            )

        kl_fn, curvature_kl_fn = policy_kl_functions(
            self.actor,
            trajectories,
            mask,
            reference,
            hessian_subsample=self.hessian_subsample,
            logits_key=keys.logits,
        )

        out = trust_region_step(
            self._params,
            g,
            kl_fn,
            delta=self.delta,
            curvature_kl_fn=curvature_kl_fn,
            cg_iterations=self.cg_iterations,
            cg_damping=self.cg_damping,
            backtrack_factor=self.backtrack_factor,
            max_backtracks=self.max_backtracks,
        )
        out.update(stats)
        return out
