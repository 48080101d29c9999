"""LEM's update: first-order steps on the LEM loss inside a lambda search (Algorithm 2),
with the KL bound of eq. 4 / 13 enforced whatever the optimizer."""

from __future__ import annotations

import copy
import functools
import math
from typing import Literal, NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_em.data.validate import validate_update_batch, warn_boundless_delta
from torchrl_em.functional.policy import (
    detached_distribution,
    policy_distribution,
    state_kls,
    step_log_prob,
)
from torchrl_em.objectives.lem import LEMLoss
from torchrl_em.optimizers.critic import ValueBaseline
from torchrl_em.optimizers.trust_region import backtracking_line_search, flat_concat

#: What :meth:`LEM.step` does when no lambda of the search meets ``delta``.
ON_FAILURE = ("backtrack", "reject", "keep_last")
#: How ``lambda_init`` is read: as lambda itself, or relative to the spread of the returns.
LAMBDA_SCALES = ("absolute", "returns")
#: Range of ``adapt_lambda``'s start, relative to ``lambda_init``.
LAMBDA_START_BOUNDS = (1e-6, 1e6)


class LEM:
    """Lagrangian EM policy update with the lambda search of Algorithm 2.

    One :meth:`step` on ``mu`` padded trajectories:

    1. a batch whose returns are all equal has eq. 26's direction 0: it is skipped
       (``skipped=True``) and neither the parameters nor the optimizer state change
       (Adam's momentum would otherwise still move them);
    2. evaluate the reference policy ``pi_theta`` (detached log-probs and logits);
    3. ``lambda = lambda_init`` (times the spread of the batch's returns with
       ``lambda_scale="returns"``); take ``epochs`` optimizer steps on the LEM loss (eq. 24;
       ``epochs=1`` with ``torch.optim.SGD(lr=alpha)`` is eq. 26 with that ``alpha``);
    4. measure the mean state KL ``D1(theta, theta')`` (eq. 13); if it exceeds ``delta``,
       restore ``theta`` and the optimizer state, multiply lambda by ``lambda_factor`` and
       retry, at most ``max_tries`` times;
    5. if no lambda met ``delta``: ``on_failure="backtrack"`` (default) shrinks the last
       try's change ``theta' - theta`` with the trust-region engine's line search
       (:func:`~torchrl_em.optimizers.trust_region.backtracking_line_search`) until the
       measured ``D1 <= delta``, and restores ``theta`` if no fraction passes;
       ``"reject"`` restores ``theta``; ``"keep_last"`` keeps the last try over ``delta``
       (the paper, literally).

    **Why the search alone does not bound the step under Adam.** With plain SGD a larger
    lambda shrinks the step: the target ``W(eR/lambda) - 1`` flattens towards
    ``e R / lambda - 1``, so the gradient, and the SGD step, scale like ``1 / lambda``
    (measured: KL 1.02 -> 0.06 -> 1.5e-5). Adam divides each coordinate by its running
    gradient scale, so multiplying the gradient by ``1 / lambda`` barely changes the step:
    from a fresh Adam state the first step is ``lr * sign(g)`` whatever lambda is, and from a
    warmed-up state the KL of one try levels off once the new gradient is small next to the
    stored second moment. The search then climbs to huge lambdas and the paper's "keep the
    last try" applies a step lambda no longer controls. The bound is therefore enforced on
    the step itself: after the search, the last try's change is backtracked until
    ``D1 <= delta``; every applied update (``status`` accepted) meets the bound. With
    ``stop_when_flat`` the search stops as soon as growing lambda no longer shrinks the KL
    (Adam's regime), saving the remaining tries. Resetting Adam's moments per try does not
    help: a fresh Adam step ignores lambda entirely.

    **Minibatches (beyond the paper).** ``minibatches=k`` splits each epoch into ``k``
    optimizer steps, each on the loss of a random ``1/k`` of the samples (trajectories,
    or valid steps with per-step credit; eq. 25's mean is then the minibatch's), as PPO
    does: more steps per pass over the repository, so fewer ``epochs`` for the same
    progress. The KL check and the bound stay on the whole batch. The first step then
    is a minibatch's, so the shared first-step gradient is not used. ``max_samples=m``
    passes over at most ``m`` samples per epoch (drawn afresh each epoch), so an epoch's
    cost stops growing with the repository (32 episodes of 1000 steps are ~30,000 valid
    steps); a batch of at most ``m`` samples is updated exactly as without it.

    **KL-adaptive learning rate (beyond the paper).** Under Adam the step length is set by
    the learning rate, and ``delta`` only caps it: on LunarLander the tuned preset's
    applied steps have a KL of ~5e-5 against ``delta = 3.4e-3``. ``adapt_lr=f`` (> 1)
    makes ``delta`` the step-size knob, as PPO's KL-adaptive schedules do: after each
    update, the optimizer's learning rate is divided by ``f`` if the last try overshot
    ``delta`` (the step was backtracked, rejected or diverged), and multiplied by ``f`` if
    the applied KL stayed below ``delta / 2``, within ``lr_bounds``. The rate lives in the
    optimizer's state, so checkpoints carry it.

    **Adaptive lambda start (beyond the paper).** The paper starts every search at the
    same lambda, so once the first try's KL is below ``delta`` the search never runs and
    ``delta`` does nothing (the tuned LunarLander preset: KL ~1e-5 against 3.4e-3).
    ``adapt_lambda=f`` (> 1) carries the search over updates, as a dual ascent on the KL
    constraint would: the next search starts at the lambda of the kept try, divided by
    ``f`` when the applied KL stayed below ``delta / 2`` without backtracking (a smaller
    lambda means a larger M-step target, eq. 23), and multiplied by ``lambda_factor``
    after a diverged try. The start is relative (to ``lambda_init``, and to the returns'
    spread with ``lambda_scale="returns"``), bounded by ``LAMBDA_START_BOUNDS``, and
    checkpointed with :meth:`state_dict`. The KL cannot grow without bound as lambda
    falls: the differences between targets with ``R > 0`` tend to ``log R_i - log R_j``
    (eq. 23 at small lambda). Where that limit stays below ``delta`` (LunarLander's
    tuned preset), the start sinks to its floor and the option amounts to the
    log-compressed target.

    **A bound on every state's KL (beyond the paper).** Eq. 13 bounds the *mean* over the
    stored states; where most of them belong to long episodes, the few states near their
    start barely weigh in, and an update may change the policy there many times more
    than on average (BipedalWalker at T = 1600: the first 50 steps' mean KL up to 4.5x
    the overall mean, the largest state's 30x ``delta``). ``max_state_kl=m`` also holds
    every valid state's KL at most ``m``: the search, the backtracking and
    ``adapt_lambda`` compare ``max(D1, delta * max_s KL(s) / m)`` with ``delta``, so a
    try is accepted only where both bounds hold. The ``kl_max`` diagnostic (the largest
    state KL of the kept parameters) is reported with or without it.

    **One pass for every lambda.** At ``theta' = theta`` the LEM gradient is linear in eq.
    26's modified rewards: ``grad = -sum_i R_hat_i(lambda) grad log Pr(xi_i)``. With
    ``epochs=1`` the per-trajectory log-probs are computed once with their graph kept and
    each try's gradient is one backward pass with the weights ``-R_hat(lambda)``
    (``shared_gradient=True``); only the KL of each try needs a forward. ``epochs > 1``
    (later steps are at ``theta' != theta``) runs the loss per step.

    Supported action distributions: ``Categorical``, ``OneHotCategorical``, ``Normal``,
    ``IndependentNormal`` and ``TanhNormal`` (those of
    :func:`~torchrl_em.functional.policy.check_supported_policy`; any other raises
    ``TypeError``).

    The batch's keys are the loss's (``loss_module.set_keys(...)``); a ``critic`` reads
    its own (``critic.set_keys(...)``).

    Args:
        loss_module: the :class:`~torchrl_em.objectives.LEMLoss` (its actor over one of
            those distributions).
        optimizer: any ``torch.optim.Optimizer`` over ``loss_module.parameters()``.
            The paper's rule (eq. 26) is ``SGD(lr=1e-3)``; Adam is the default elsewhere
            in this library (rllab's, where the paper was run).

    Keyword Args:
        delta (float): KL bound ``delta`` (> 0). Table I: 1e-3.
        epochs (int): optimizer steps per lambda try (>= 1). The loss is bounded below,
            so several steps are meaningful.
        lambda_init (float): first lambda (> 0), 1 in the paper.
        lambda_factor (float): growth factor of lambda between tries (> 1), 10 in the paper.
        max_tries (int): lambda tries per update (>= 1), 10 in the paper.
        on_failure (str): ``"backtrack"``, ``"reject"`` or ``"keep_last"`` (see above).
        lambda_scale (str): ``"absolute"`` (the paper: lambda is ``lambda_init * factor^k``)
            or ``"returns"``: lambda is that times the spread ``max R - min R`` of the
            batch's (transformed) returns, so that ``e R / lambda`` spans the same range
            whatever the reward scale and the search starts where it matters.
        stop_when_flat (bool): with ``on_failure="backtrack"``, end the search early when a
            try's KL is not below ``flat_ratio`` times the previous try's (default True;
            the other modes always run the paper's whole search).
        flat_ratio (float): see ``stop_when_flat`` (in (0, 1), default 0.9).
        backtrack_factor (float), max_backtracks (int): the line search of ``"backtrack"``
            (0.5 and 20: KL shrinks like the square of the fraction, so this handles
            overshoots up to ~1e11 x delta).
        shared_gradient (bool): one forward for every lambda's first step (see above);
            False runs the loss per try (the reference path; same numbers).
        minibatches (int): optimizer steps per epoch, each on a random ``1/minibatches``
            of the samples (>= 1; 1 is the paper's full-batch step). See above.
        max_samples (int): with ``minibatches > 1``, the samples of one epoch: at most
            this many, drawn afresh each epoch (``None``, default: all). See above.
        adapt_lr (float): the factor of the KL-adaptive learning rate (> 1), or ``None``
            (default: the optimizer's rate is left alone). See above.
        lr_bounds (tuple): ``(lowest, highest)`` learning rate ``adapt_lr`` may set.
        adapt_lambda (float): the factor by which the adaptive lambda start falls after a
            step below ``delta / 2`` (> 1), or ``None`` (default: every search starts at
            ``lambda_init``, the paper). See above.
        max_state_kl (float): the bound on every valid state's KL (> 0; e.g. ``10 *
            delta``), or ``None`` (default: the mean alone, the paper). See above.
        critic (ValueBaseline): the learned baseline of ``LEMLoss(credit="advantage")``
            (beyond the paper): each :meth:`step` writes its GAE advantages, standardised
            over the valid steps, as the loss's ``advantage`` entry, then fits ``V(s)``
            on GAE's value targets after the policy update. Required with that credit,
            refused with the others.
    """

    def __init__(
        self,
        loss_module: LEMLoss,
        optimizer: torch.optim.Optimizer,
        *,
        delta: float = 1e-3,
        epochs: int = 1,
        lambda_init: float = 1.0,
        lambda_factor: float = 10.0,
        max_tries: int = 10,
        on_failure: Literal["backtrack", "reject", "keep_last"] = "backtrack",
        lambda_scale: Literal["absolute", "returns"] = "absolute",
        stop_when_flat: bool = True,
        flat_ratio: float = 0.9,
        backtrack_factor: float = 0.5,
        max_backtracks: int = 20,
        shared_gradient: bool = True,
        minibatches: int = 1,
        max_samples: int | None = None,
        adapt_lr: float | None = None,
        lr_bounds: tuple[float, float] = (1e-5, 1e-1),
        adapt_lambda: float | None = None,
        max_state_kl: float | None = None,
        critic: ValueBaseline | None = None,
    ) -> None:
        if not (delta > 0 and math.isfinite(delta)):
            raise ValueError(f"delta must be positive and finite, got {delta}")
        warn_boundless_delta(delta, "LEM")
        if epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {epochs}")
        if not (lambda_init > 0 and math.isfinite(lambda_init)):
            raise ValueError(f"lambda_init must be positive and finite, got {lambda_init}")
        if not (lambda_factor > 1 and math.isfinite(lambda_factor)):
            raise ValueError(f"lambda_factor must be > 1 and finite, got {lambda_factor}")
        if max_tries < 1:
            raise ValueError(f"max_tries must be >= 1, got {max_tries}")
        if on_failure not in ON_FAILURE:
            raise ValueError(f"on_failure must be one of {ON_FAILURE}, got {on_failure!r}")
        if lambda_scale not in LAMBDA_SCALES:
            raise ValueError(f"lambda_scale must be one of {LAMBDA_SCALES}, got {lambda_scale!r}")
        if not 0 < flat_ratio < 1:
            raise ValueError(f"flat_ratio must lie in (0, 1), got {flat_ratio}")
        if not 0 < backtrack_factor < 1:
            raise ValueError(f"backtrack_factor must lie in (0, 1), got {backtrack_factor}")
        if max_backtracks < 1:
            raise ValueError(f"max_backtracks must be >= 1, got {max_backtracks}")
        if minibatches < 1:
            raise ValueError(f"minibatches must be >= 1, got {minibatches}")
        if max_samples is not None and (isinstance(max_samples, bool) or max_samples < 2):
            raise ValueError(f"max_samples must be >= 2 or None, got {max_samples!r}")
        if max_samples is not None and minibatches == 1:
            raise ValueError("max_samples needs minibatches > 1 (the paper's full batch has none)")
        if adapt_lr is not None and not (adapt_lr > 1 and math.isfinite(adapt_lr)):
            raise ValueError(f"adapt_lr must be a finite factor > 1 or None, got {adapt_lr}")
        if adapt_lambda is not None and not (adapt_lambda > 1 and math.isfinite(adapt_lambda)):
            raise ValueError(
                f"adapt_lambda must be a finite factor > 1 or None, got {adapt_lambda}"
            )
        if max_state_kl is not None and not (max_state_kl > 0 and math.isfinite(max_state_kl)):
            raise ValueError(
                f"max_state_kl must be positive and finite or None, got {max_state_kl}"
            )
        low, high = lr_bounds
        if not (0 < low <= high and math.isfinite(high)):
            raise ValueError(f"lr_bounds must be 0 < lowest <= highest < inf, got {lr_bounds}")
        wants_critic = getattr(loss_module, "credit", "trajectory") == "advantage"
        if wants_critic and critic is None:
            raise ValueError(
                "LEMLoss(credit='advantage') needs a learned baseline: pass "
                "critic=ValueBaseline(...) to LEM"
            )
        if critic is not None and not wants_critic:
            raise ValueError(
                "LEM got a critic but its loss does not use one: build the loss with "
                "LEMLoss(..., credit='advantage')"
            )
        self.critic = critic
        self.loss_module = loss_module
        self.optimizer = optimizer
        self.delta = delta
        self.epochs = epochs
        self.lambda_init = lambda_init
        self.lambda_factor = lambda_factor
        self.max_tries = max_tries
        self.on_failure = on_failure
        self.lambda_scale = lambda_scale
        self.stop_when_flat = stop_when_flat
        self.flat_ratio = flat_ratio
        self.backtrack_factor = backtrack_factor
        self.max_backtracks = max_backtracks
        self.shared_gradient = shared_gradient
        self.minibatches = minibatches
        self.max_samples = max_samples
        self.adapt_lr = adapt_lr
        self.lr_bounds = (float(low), float(high))
        self.adapt_lambda = adapt_lambda
        self.max_state_kl = max_state_kl
        #: (D1, largest state KL) of the last measurement: the kept parameters' once applied
        self._measured = (math.nan, math.nan)
        #: where the next search starts, relative to ``lambda_init`` (1 unless adapt_lambda)
        self.lambda_start = 1.0
        self._params = [p for group in optimizer.param_groups for p in group["params"]]

    @property
    def _entropy_bonus(self) -> bool:
        """The loss has an entropy term (beyond the paper), outside eq. 26's shared step."""
        return getattr(self.loss_module, "entropy_coeff", 0.0) != 0

    def state_dict(self) -> dict:
        """The optimizer's state, and the critic's if any (the parameters belong to the
        actor)."""
        state = {"optimizer": self.optimizer.state_dict()}
        if self.adapt_lambda is not None:
            state["lambda_start"] = self.lambda_start
        if self.critic is not None:
            state["critic"] = self.critic.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        if state.get("critic") and self.critic is None:
            raise RuntimeError("this LEM state holds a critic: build LEM with critic=")
        if self.critic is not None and state.get("critic"):
            self.critic.load_state_dict(state["critic"])  # first: it may refuse
        self.optimizer.load_state_dict(state["optimizer"])
        self.lambda_start = float(state.get("lambda_start", 1.0))

    def _policy(self, trajectories: TensorDictBase):
        loss = self.loss_module
        with loss.actor_network_params.to_module(loss.actor_network):
            return policy_distribution(
                loss.actor_network, trajectories, logits_key=loss.tensor_keys.logits
            )

    def _state_kl(self, reference, trajectories: TensorDictBase, mask) -> torch.Tensor:
        """The value compared with ``delta``: ``D1`` (eq. 13), or with ``max_state_kl``
        ``max(D1, delta * max_s KL(s) / max_state_kl)``."""
        with torch.no_grad():
            kls = state_kls(reference, self._policy(trajectories), mask)  # [N]
            mean, largest = kls.sum() / mask.sum(), kls.max()
        self._measured = (float(mean), float(largest))
        if self.max_state_kl is None:
            return mean
        return torch.maximum(mean, largest * (self.delta / self.max_state_kl))

    def _reference_log_prob_graph(self, trajectories, mask):
        """``(log Pr_theta(xi_i) [mu], leaves, pi_theta)`` (per valid step ``[N]`` with
        per-step credit): the log-probs as a function of
        detached copies of ``theta`` (in the order of the optimizer's parameters), whose
        graph stays valid while the optimizer changes the real parameters in place between
        tries, and the policy of that same forward (the reference, once detached)."""
        loss = self.loss_module
        by_id = {id(t): k for k, t in loss.actor_network_params.items(True, True)}
        keys = [by_id[id(p)] for p in self._params]
        leaves = [p.detach().clone().requires_grad_(True) for p in self._params]
        copies = TensorDict(dict(zip(keys, leaves, strict=True)), batch_size=[])
        with torch.enable_grad(), copies.to_module(loss.actor_network):
            dist = policy_distribution(
                loss.actor_network, trajectories, logits_key=loss.tensor_keys.logits
            )
            log_prob = loss.sample_log_prob(dist, trajectories.get(loss.tensor_keys.action), mask)
        return log_prob, leaves, dist

    def lambdas(self, returns: torch.Tensor) -> list[float]:
        """The lambda of each try: ``lambda_init * lambda_factor^k`` (times the spread of
        ``returns`` with ``lambda_scale="returns"``, and the adaptive start with
        ``adapt_lambda``)."""
        base = self.lambda_init * self.lambda_start
        if self.lambda_scale == "returns":
            base *= float(returns.max() - returns.min())
        return [base * self.lambda_factor**k for k in range(self.max_tries)]

    def step(self, trajectories: TensorDictBase) -> TensorDict:
        """One update of Algorithm 2 on ``[mu, T]`` trajectories; returns diagnostics.

        Diagnostics: ``kl`` (D1 of the kept parameters, 0 if unchanged), ``kl_max`` (their
        largest state KL, 0 if unchanged), ``lambda`` (of
        the last try), ``tries``, ``accepted`` (the applied update meets ``delta``),
        ``applied`` (parameters changed), ``skipped`` (equal returns: nothing done),
        ``diverged`` (a try gave non-finite parameters or KL; rolled back), ``backtracks``
        and ``step_fraction`` (of the last try's change kept; 1 without backtracking),
        ``kl_search`` (D1 of the last lambda try; with ``max_state_kl`` the value compared
        with ``delta``), ``loss`` (before the last try's step).
        """
        mask = self._validate(trajectories)  # [mu, T]
        value_target = None
        if self.critic is not None:  # credit="advantage": GAE from the learned baseline
            advantage, value_target = self.critic.advantages(trajectories, mask)
            trajectories = trajectories.copy()
            trajectories.set(self.loss_module.tensor_keys.advantage, advantage)
        # [mu] (or [N]), and the transformed zero advantage with psi="baseline"
        returns, baseline = self.loss_module.transformed_returns_and_baseline(trajectories)
        spread = (returns.max() - returns.min()).abs()
        if not spread > 1e-6 * returns.abs().max().clamp_min(1.0):
            # R_hat = W_i - mean W is 0 for every lambda: no direction (eq. 26).
            out = _diagnostics(skipped=True)
            return self._finish(out, trajectories, mask, value_target)
        lambdas = self.lambdas(returns)

        reference, trajectories, first_step = self._reference(trajectories, mask)
        samples = self._samples(trajectories, mask)
        snapshot = _Snapshot(self._params, self.optimizer)
        measure_kl = functools.partial(self._state_kl, reference, trajectories, mask)
        take_steps = functools.partial(
            self._take_steps, samples, returns, first_step=first_step, baseline=baseline
        )
        search = self._search(lambdas, take_steps, measure_kl, snapshot)
        del take_steps, first_step  # the shared first step's graph
        result = self._settle(search, snapshot, measure_kl)
        self.optimizer.zero_grad(set_to_none=True)
        self._adapt(result)  # on the value compared with delta
        if result["applied"]:  # the last measurement is of the kept parameters
            result["kl"], result["kl_max"] = self._measured
        return self._finish(_diagnostics(**result), trajectories, mask, value_target)

    def _validate(self, trajectories: TensorDictBase) -> torch.Tensor:
        """The checks of every update (``validate_update_batch``) at the loss's keys; the
        mask ``[mu, T]``."""
        keys = self.loss_module.tensor_keys
        return validate_update_batch(
            trajectories,
            who="LEM",
            actor=self.loss_module.actor_network,
            action_key=keys.action,
            mask_key=keys.mask,
            reward_key=keys.reward,
            renames={
                "action": "loss.set_keys(action=...)",
                "reward": "loss.set_keys(reward=...)",
            },
        )

    def _reference(self, trajectories: TensorDictBase, mask: torch.Tensor):
        """``(pi_theta, batch, first_step)`` at the start of the update: the reference
        policy (detached), a shallow copy of the batch holding its per-step log-probs
        ``[mu, T]`` at the loss's ``reference_log_prob`` key, and, where every lambda's
        first step shares one forward (``shared_gradient``, see the class docstring),
        ``(log Pr_theta [mu] with its graph, leaves)`` (``None`` otherwise)."""
        keys = self.loss_module.tensor_keys
        first_step = None
        if self.shared_gradient and self.minibatches == 1 and not self._entropy_bonus:
            log_prob, leaves, dist = self._reference_log_prob_graph(trajectories, mask)
            first_step = (log_prob, leaves)
        else:
            with torch.no_grad():
                dist = self._policy(trajectories)
        with torch.no_grad():
            reference = detached_distribution(dist)  # pi_theta, detached
            trajectories = trajectories.copy()
            trajectories.set(
                keys.reference_log_prob,
                step_log_prob(reference, trajectories.get(keys.action), mask),  # [mu, T]
            )
        return reference, trajectories, first_step

    def _search(self, lambdas, take_steps, measure_kl, snapshot: _Snapshot) -> _SearchResult:
        """The lambda search of Algorithm 2: from ``theta``, ``take_steps(lambda)`` for
        each lambda in turn until the measured ``D1 <= delta`` (accepted), a try
        diverges, the tries run out, or (``stop_when_flat``) growing lambda no longer
        shrinks the KL. The parameters are left at the last try's."""
        kl, kl_previous, loss = math.nan, math.inf, math.nan
        lmbda, accepted, diverged, tries = lambdas[0], False, False, 0
        for tries, lmbda in enumerate(lambdas, start=1):
            if tries > 1:
                snapshot.restore()
            loss = take_steps(lmbda)
            kl = measure_kl().item()
            diverged = not (
                math.isfinite(kl) and all(torch.isfinite(p).all() for p in self._params)
            )
            if diverged:
                break
            if kl <= self.delta:
                accepted = True
                break
            flat = kl > self.flat_ratio * kl_previous
            if flat and self.stop_when_flat and self.on_failure == "backtrack":
                break  # growing lambda no longer shrinks the step (Adam): stop searching
            kl_previous = kl
        return _SearchResult(kl, lmbda, tries, accepted, diverged, loss)

    def _settle(self, search: _SearchResult, snapshot: _Snapshot, measure_kl) -> dict:
        """What the update keeps after the search (``on_failure``), as the keyword
        arguments of the diagnostics: a diverged try is always rolled back; a search that
        met no ``delta`` is rolled back (``"reject"``), kept (``"keep_last"``) or
        backtracked (:meth:`_backtrack`)."""
        kl, accepted, fraction, backtracks = search.kl, search.accepted, 1.0, 0
        if search.diverged or (not accepted and self.on_failure == "reject"):
            snapshot.restore()  # a diverging update is never applied, whatever on_failure
        elif not accepted and self.on_failure == "backtrack":
            line = self._backtrack(snapshot, measure_kl)
            accepted, backtracks = bool(line["accepted"]), int(line["backtracks"])
            if accepted:
                kl, fraction = float(line["kl"]), float(line["step_fraction"])
        applied = not search.diverged and (accepted or self.on_failure == "keep_last")
        if not applied:
            kl, fraction = 0.0, 0.0
        return dict(
            kl=kl,
            lmbda=search.lmbda,
            tries=search.tries,
            accepted=accepted,
            applied=applied,
            diverged=search.diverged,
            backtracks=backtracks,
            step_fraction=fraction,
            kl_search=search.kl,
            loss=search.loss,
        )

    def _backtrack(self, snapshot: _Snapshot, measure_kl) -> TensorDict:
        """``on_failure="backtrack"``: the trust-region engine's line search along the last
        try's change ``theta' - theta`` from ``theta`` until ``D1 <= delta``; where a
        fraction passes, the optimizer keeps that try's moments. Returns the line
        search's diagnostics."""
        change = snapshot.change()
        tried_state = copy.deepcopy(self.optimizer.state_dict())
        snapshot.restore()
        line = backtracking_line_search(
            self._params,
            change,
            measure_kl,
            delta=self.delta,
            backtrack_factor=self.backtrack_factor,
            max_backtracks=self.max_backtracks,
        )
        if bool(line["accepted"]):  # keep the moments of the try whose change is applied
            self.optimizer.load_state_dict(tried_state)
        return line

    def _adapt(self, result: dict) -> None:
        """The rules carried over updates: ``adapt_lr`` and ``adapt_lambda``."""
        applied, kl, backtracks = result["applied"], result["kl"], result["backtracks"]
        if self.adapt_lr is not None:
            overshot = result["diverged"] or not result["accepted"] or backtracks > 0
            self._adapt_learning_rate(overshot=overshot, small=applied and kl < self.delta / 2)
        if self.adapt_lambda is not None:
            self._adapt_lambda_start(
                result["tries"],
                diverged=result["diverged"],
                small=applied and backtracks == 0 and kl < self.delta / 2,
            )

    def _finish(self, out: TensorDict, trajectories, mask, value_target) -> TensorDict:
        """Every update's end, skipped or not: log the rate (``adapt_lr``), fit the critic."""
        if self.adapt_lr is not None:
            out.set("lr", torch.tensor(self.optimizer.param_groups[0]["lr"]))
        return self._fit_critic(out, trajectories, mask, value_target)

    def _adapt_learning_rate(self, *, overshot: bool, small: bool) -> None:
        """``adapt_lr``: divide every group's rate by the factor after an overshoot,
        multiply it after a step well inside ``delta``, within ``lr_bounds``."""
        if not (overshot or small):
            return
        factor = 1 / self.adapt_lr if overshot else self.adapt_lr
        low, high = self.lr_bounds
        for group in self.optimizer.param_groups:
            group["lr"] = min(high, max(low, group["lr"] * factor))

    def _adapt_lambda_start(self, tries: int, *, diverged: bool, small: bool) -> None:
        """``adapt_lambda``: the next search starts at the last try's lambda, lowered by the
        factor after a small step, raised one ``lambda_factor`` after a diverged try."""
        start = self.lambda_start * self.lambda_factor ** (tries - 1)
        if diverged:
            start *= self.lambda_factor
        elif small:
            start /= self.adapt_lambda
        low, high = LAMBDA_START_BOUNDS
        self.lambda_start = min(high, max(low, start))

    def _fit_critic(self, out: TensorDict, trajectories, mask, value_target) -> TensorDict:
        """Fit the critic (if any) after the policy update; adds ``value_loss``."""
        if self.critic is not None:
            out.set("value_loss", self.critic.fit(trajectories, mask, value_target))
        return out

    def _samples(self, trajectories: TensorDictBase, mask: torch.Tensor) -> TensorDictBase:
        """What the loss's minibatches index: the ``[mu, T]`` trajectories, or with
        per-step credit and ``minibatches > 1`` the flat batch of valid steps ``[N]`` (in
        ``mask`` order, like the returns) holding only what the loss reads."""
        loss = self.loss_module
        if self.minibatches == 1 or loss.credit == "trajectory":
            return trajectories
        keys = loss.tensor_keys
        in_keys = list(loss.actor_network.in_keys)
        return trajectories.select(*in_keys, keys.action, keys.reference_log_prob)[mask]

    def _batches(self, n: int) -> list[torch.Tensor | None]:
        """One epoch's minibatch indices into ``n`` samples (``[None]``: the whole batch),
        over at most ``max_samples`` of them. Each minibatch holds at least 2 samples (eq.
        25 takes their mean)."""
        m = n if self.max_samples is None else min(n, self.max_samples)
        k = min(self.minibatches, m // 2)
        if k <= 1:
            if m == n:
                return [None]
            return [torch.randperm(n)[:m]]
        return list(torch.randperm(n)[:m].tensor_split(k))

    def _take_steps(self, samples, returns, lmbda: float, *, first_step, baseline) -> float:
        """``epochs`` optimizer steps (times ``minibatches``) on the LEM loss at
        ``lmbda``; returns the first step's loss."""
        losses = [
            self._step_once(samples, returns, lmbda, first_step, epoch, index, baseline)
            for epoch in range(self.epochs)
            for index in self._batches(returns.shape[0])
        ]
        return losses[0]

    def _step_once(self, samples, returns, lmbda, first_step, epoch, index, baseline) -> float:
        """One optimizer step on the loss of the samples ``index`` (``None``: all)."""
        self.optimizer.zero_grad(set_to_none=True)
        if epoch == 0 and first_step is not None:
            # eq. 26 at theta' = theta: grad of the loss = -sum_i R_hat_i grad log Pr_i
            log_prob_sum, leaves = first_step
            weights = LEMLoss.modified_rewards(returns, lmbda, baseline).to(log_prob_sum.dtype)
            grads = torch.autograd.grad(
                log_prob_sum, leaves, grad_outputs=-weights, retain_graph=True
            )
            for p, g in zip(self._params, grads, strict=True):
                p.grad = g
            loss = 0.5 * weights.pow(2).sum()  # eq. 24 halved, at theta' = theta
        else:
            if index is not None:
                samples, returns = samples[index], returns[index]
            terms = self.loss_module(samples, lmbda=lmbda, returns=returns, baseline=baseline)
            loss = terms["loss_lem"]
            if self._entropy_bonus:
                loss = loss + terms["loss_entropy"]
            loss.backward()
        self.optimizer.step()
        return loss.item()


class _Snapshot:
    """The parameters and the optimizer state at the start of an update, to roll back to."""

    def __init__(self, params: list[torch.Tensor], optimizer: torch.optim.Optimizer) -> None:
        self.params = params
        self.optimizer = optimizer
        self.saved = [p.detach().clone() for p in params]
        self.state = copy.deepcopy(optimizer.state_dict())

    def restore(self) -> None:
        with torch.no_grad():
            for p, saved in zip(self.params, self.saved, strict=True):
                p.copy_(saved)
        self.optimizer.load_state_dict(copy.deepcopy(self.state))

    def change(self) -> torch.Tensor:
        """``theta' - theta`` ``[P]``, from the start of the update to the parameters now."""
        return flat_concat([p.detach() - s for p, s in zip(self.params, self.saved, strict=True)])


class _SearchResult(NamedTuple):
    """The end of the lambda search (:meth:`LEM._search`)."""

    kl: float  # D1 of the last try
    lmbda: float  # lambda of the last try
    tries: int
    accepted: bool  # the last try met delta
    diverged: bool  # the last try gave non-finite parameters or KL
    loss: float  # the last try's first-step loss


def _diagnostics(
    *,
    kl: float = 0.0,
    lmbda: float = math.nan,
    tries: int = 0,
    accepted: bool = False,
    applied: bool = False,
    diverged: bool = False,
    skipped: bool = False,
    backtracks: int = 0,
    step_fraction: float = 0.0,
    kl_search: float = math.nan,
    loss: float = math.nan,
    kl_max: float = 0.0,
) -> TensorDict:
    return TensorDict(
        {
            "kl": torch.tensor(kl),
            "kl_max": torch.tensor(kl_max),
            "lambda": torch.tensor(lmbda),
            "tries": torch.tensor(tries),
            "accepted": torch.tensor(accepted),
            "applied": torch.tensor(applied),
            "diverged": torch.tensor(diverged),
            "skipped": torch.tensor(skipped),
            "backtracks": torch.tensor(backtracks),
            "step_fraction": torch.tensor(step_fraction),
            "kl_search": torch.tensor(kl_search),
            "loss": torch.tensor(loss),
        },
        batch_size=[],
    )
