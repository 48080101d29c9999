"""The LEM trajectory loss (paper section IV, eq. 23-26)."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.objectives import LossModule

from torchrl_em.data.validate import validate_trajectories
from torchrl_em.functional import policy as policy_module
from torchrl_em.functional.lambertw import lambertw
from torchrl_em.functional.policy import (
    check_supported_policy,
    policy_distribution,
    step_log_prob,
    trajectory_log_prob,
)
from torchrl_em.functional.returns import (
    ReturnFn,
    discounted_returns,
    rewards_to_go,
    scaled_ranks,
)

#: Return transforms for batches with negative returns (``W`` needs ``e R / lambda >= -1/e``).
RETURN_TRANSFORMS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    # Shift so the worst trajectory of the batch has return 0.
    "shift": lambda r: r - r.min(),
    # Shift, then rescale to [0, 1]: lambda then acts on a unit scale whatever the task.
    "minmax": lambda r: (r - r.min()) / (r.max() - r.min()).clamp_min(1e-8),
    # Beyond the paper: each value's rank in the batch, scaled to [0, 1] (ties share their
    # mean rank): the fitness shaping of evolution strategies. Magnitudes are dropped;
    # where samples crowd (LunarLander's landed steps) small differences get large ones.
    "rank": lambda r: scaled_ranks(r),
}


#: What one LEM sample is, and the return it is weighted by (``LEMLoss(credit=...)``):
#: ``"trajectory"`` (the paper: a whole trajectory and ``R(xi)``), and, beyond the paper,
#: ``"reward_to_go"`` (a step and its discounted reward-to-go ``G_t``) or ``"advantage"``
#: (a step and the ``advantage`` entry of the input, e.g. GAE from a learned baseline).
CREDITS = ("trajectory", "reward_to_go", "advantage")
#: How eq. 25's normaliser ``Psi`` is set (``LEMLoss(psi=...)``): ``"mean"`` (the paper:
#: the mean residual over the batch) or, beyond the paper with ``credit="advantage"``,
#: ``"baseline"`` (``Psi = -c(0)``: the target of a zero advantage).
PSI_MODES = ("mean", "baseline")


def lem_target(returns: torch.Tensor, lmbda: float) -> torch.Tensor:
    """``c(xi, lambda) = log(R / W(e R / lambda)) - log(lambda)`` (eq. 23-24).

    Computed as the identical ``W(e R / lambda) - 1`` (since ``W(x) e^W(x) = x``), which
    has no log of ``R``, is finite at ``R = 0`` and holds for every
    ``R >= -lambda / e^2``. Raises ``ValueError`` below that, naming the minimum.
    """
    if not lmbda > 0 or not math.isfinite(lmbda):
        raise ValueError(f"the Lagrange multiplier lambda must be positive and finite, got {lmbda}")
    if not torch.isfinite(returns).all():
        raise ValueError("LEM: the batch holds non-finite (NaN or inf) trajectory returns")
    floor = -lmbda / math.e**2
    r_min = returns.min()
    if r_min < floor:
        raise ValueError(
            f"LEM target W(e R / lambda) - 1 is undefined for R < -lambda/e^2 = {floor:.4g}; "
            f"this batch has a minimum return of {r_min.item():.4g}. Pass "
            f"return_transform='shift' (or 'minmax', or a callable) to LEMLoss."
        )
    x = (math.e / lmbda) * returns
    return lambertw(x.clamp_min(-1.0 / math.e)) - 1.0


def _require(tensordict: TensorDictBase, key: NestedKey, name: str) -> torch.Tensor:
    """``tensordict[key]``, or a ``ValueError`` naming the missing key and ``set_keys``."""
    value = tensordict.get(key, None)
    if value is None:
        raise ValueError(
            f"LEMLoss: the input has no {name} entry {key!r}; add it, or point the loss at "
            f"another key with loss.set_keys({name}=...)"
        )
    return value


class LEMLoss(LossModule):
    """Lagrangian EM trajectory loss (paper eq. 24 with the normalisation of eq. 25).

    For ``mu`` trajectories with ``d_i = log Pr_theta'(xi_i) - log Pr_theta(xi_i)`` and the
    target ``c_i = W(e R_i / lambda) - 1``::

        Psi  = mean_i (d_i - c_i)                      # eq. 25
        loss = 1/2 sum_i (d_i - c_i - Psi)^2           # eq. 24, halved

    At ``theta' = theta`` its negative gradient is exactly eq. 26's
    ``sum_i grad log Pr(xi_i) R_hat(xi_i, lambda)`` with the modified reward
    ``R_hat = c_i - mean_j c_j = W_i - mean_j W_j`` (:meth:`modified_rewards`), so one
    ``torch.optim.SGD(lr=alpha)`` step is eq. 26 with its ``alpha`` literally (the 1/2 is
    what makes the scale exact). A small ``lambda`` compresses returns logarithmically; a
    large one makes ``W(x) ~ x``: REINFORCE with a mean baseline scaled by ``e / lambda``.

    ``log Pr_theta`` are the *reference* log-probs at the start of the update, read from
    ``reference_log_prob`` (per step, ``[mu, T]``); when absent the current policy's
    log-probs, detached, stand in (the loss is then evaluated at ``theta' = theta``).

    Supported action distributions: ``Categorical``, ``OneHotCategorical``, ``Normal``,
    ``IndependentNormal`` and ``TanhNormal`` (those of
    :func:`~torchrl_em.functional.policy.check_supported_policy`; any other raises
    ``TypeError``).

    Args:
        actor_network: a TensorDict actor over one of those distributions: a TorchRL
            ``ProbabilisticActor``, or a plain ``TensorDictModule`` that writes logits
            (``tensor_keys.logits``).

    Keyword Args:
        lmbda (float): the Lagrange multiplier ``lambda`` (> 0); the lambda search of
            :class:`torchrl_em.optimizers.LEM` sets it per try. Default 1.
        gamma (float): discount of the return ``R(xi)`` (eq. 1). Default 0.99.
        return_fn (callable): ``(reward [mu, T], mask [mu, T]) -> R [mu]``, replacing the
            discounted sum (the paper's arbitrary ``F``). Ignored when the input carries
            ``trajectory_return``.
        return_transform (str or callable): applied to the batch's returns before the
            target: ``None`` (returns must be ``>= -lambda/e^2``, else ``ValueError``),
            ``"shift"`` (``R - min R``) or ``"minmax"`` (shift, then scale to [0, 1]), or
            beyond the paper ``"rank"`` (each value's rank in the batch, in [0, 1]).
        credit (str): ``"trajectory"`` (default, the paper: ``d_i``, ``c_i`` per
            trajectory, every step weighted by the whole return). Beyond the paper, per-step
            credit: the same eq. 24-26 with one sample per valid step ``(i, t)``,
            ``d_it = log pi_theta'(a_t|s_t) - log pi_theta(a_t|s_t)`` and ``c_it`` from
            ``"reward_to_go"`` ``G_t`` (computed here) or ``"advantage"`` (read from
            ``tensor_keys.advantage``, e.g. GAE of :class:`~torchrl_em.optimizers.LEM`'s
            critic). Eq. 26 becomes ``sum_it R_hat_it grad log pi(a_t|s_t)``: a step is no
            longer credited with rewards that came before it.
        entropy_coeff (float): beyond the paper (0, the paper, by default): an entropy
            bonus ``loss_entropy = -entropy_coeff * sum_t H(pi_theta'(.|s_t))`` over the
            valid steps of the batch, as TorchRL's ``ClipPPOLoss`` has. It is a sum, on
            the scale of eq. 24's sum, whose gradient weights each step's score by its
            ``R_hat`` (eq. 26): per step, ``entropy_coeff`` is measured against
            ``R_hat``. A positive one keeps every action in play; a negative one is a
            penalty that sharpens the sampling policy towards its most likely action
            (LunarLander's landed lander must "do nothing" for ~25 frames in a row to
            come to rest and end the episode). The KL bound covers it like the rest of
            the step.
        psi (str): how eq. 25's normaliser is set. ``"mean"`` (default, the paper):
            ``Psi = mean_i (d_i - c_i)``, one constant for the whole batch. Beyond the
            paper, with ``credit="advantage"`` only, ``"baseline"``: ``Psi = -c(0)``,
            minus the target of a step whose advantage is 0 (the critic's own value),
            after the same ``return_transform``. Per step, the M-step target
            ``pi'(a|s) = pi(a|s) exp(c(s, a)) / Z(s)`` needs a normaliser per *state*;
            ``-c(0)`` is ``log Z(s)`` to first order, since the advantages average 0 at
            each state. With the batch mean instead, every step whose advantage is 0
            still gets the weight ``c(0) - mean c`` (positive: the log-compressed target
            is concave), which pulls the policy towards the actions stored in the
            repository, i.e. towards the older policies that took them.

    Attributes:
        tensor_keys: the input keys, renamed with ``set_keys``:

            - action (NestedKey): the action taken. Default ``"action"``.
            - mask (NestedKey): validity of each padded step. Default ``("collector", "mask")``.
            - reward (NestedKey): per-step reward. Default ``("next", "reward")``.
            - reference_log_prob (NestedKey): ``log pi_theta(a_t|s_t)`` at the start of the
              update. Default ``"reference_log_prob"``.
            - trajectory_return (NestedKey): optional precomputed ``R(xi)``, stored at
              every step of its trajectory (``[mu, T]`` or ``[mu, T, 1]``; the first
              step's value is read). Default ``"trajectory_return"``.
            - logits (NestedKey): logits written by a plain ``TensorDictModule`` actor.
              Default ``"logits"``.
            - advantage (NestedKey): per-step credit ``[mu, T]`` (or ``[mu, T, 1]``) read
              with ``credit="advantage"``. Default ``"advantage"``.

    Returns (``forward``): a ``TensorDict(batch_size=[])`` with ``loss_lem`` and the
    detached diagnostics ``psi``, ``target_mean``, ``return_mean``, ``lambda``; with
    ``entropy_coeff != 0`` also ``loss_entropy`` and ``entropy`` (the mean over the
    valid steps, detached). The loss to minimise is the sum of the ``loss_*`` entries.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_em.objectives import LEMLoss
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> actor = TensorDictModule(torch.nn.Linear(4, 2), ["observation"], ["logits"])
        >>> td = TensorDict(
        ...     {
        ...         "observation": torch.randn(3, 5, 4),
        ...         "action": torch.randint(2, (3, 5)),
        ...         ("collector", "mask"): torch.ones(3, 5, dtype=torch.bool),
        ...         ("next", "reward"): torch.ones(3, 5, 1),
        ...     },
        ...     batch_size=[3, 5],
        ... )
        >>> out = LEMLoss(actor)(td)
        >>> sorted(out.keys())
        ['lambda', 'loss_lem', 'psi', 'return_mean', 'target_mean']
    """

    @dataclass
    class _AcceptedKeys:
        """Input keys of :class:`LEMLoss` (see the class docstring)."""

        action: NestedKey = "action"
        mask: NestedKey = ("collector", "mask")
        reward: NestedKey = ("next", "reward")
        reference_log_prob: NestedKey = "reference_log_prob"
        trajectory_return: NestedKey = "trajectory_return"
        logits: NestedKey = "logits"
        advantage: NestedKey = "advantage"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    actor_network: TensorDictModule
    actor_network_params: TensorDict
    target_actor_network_params: TensorDict

    def __init__(
        self,
        actor_network: TensorDictModule,
        *,
        lmbda: float = 1.0,
        gamma: float = 0.99,
        return_fn: ReturnFn | None = None,
        return_transform: str | Callable[[torch.Tensor], torch.Tensor] | None = None,
        credit: str = "trajectory",
        entropy_coeff: float = 0.0,
        psi: str = "mean",
    ) -> None:
        super().__init__()
        if psi not in PSI_MODES:
            raise ValueError(f"psi must be one of {PSI_MODES}, got {psi!r}")
        if psi == "baseline" and credit != "advantage":
            raise ValueError(
                "psi='baseline' anchors the targets at a zero advantage; it needs "
                f"credit='advantage' (a learned baseline), got credit={credit!r}"
            )
        self.psi = psi
        if not math.isfinite(entropy_coeff):
            raise ValueError(
                f"entropy_coeff must be a finite number (0: none), got {entropy_coeff}"
            )
        self.entropy_coeff = float(entropy_coeff)
        if credit not in CREDITS:
            raise ValueError(f"credit must be one of {CREDITS}, got {credit!r}")
        if return_fn is not None and credit != "trajectory":
            raise ValueError(
                f"return_fn maps a trajectory to one return; credit={credit!r} weights each "
                "step by its own value instead (pass return_fn only with credit='trajectory')"
            )
        self.credit = credit
        if isinstance(return_transform, str):
            if return_transform not in RETURN_TRANSFORMS:
                raise ValueError(
                    f"unknown return_transform {return_transform!r}; choose one of "
                    f"{sorted(RETURN_TRANSFORMS)}, None, or a callable"
                )
            return_transform = RETURN_TRANSFORMS[return_transform]
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
        self.convert_to_functional(actor_network, "actor_network", create_target_params=False)
        self.lmbda = lmbda
        self.gamma = gamma
        self.return_fn = return_fn
        self.return_transform = return_transform

    @property
    def lmbda(self) -> float:
        return self._lmbda

    @lmbda.setter
    def lmbda(self, value: float) -> None:
        value = float(value)
        if not value > 0 or not math.isfinite(value):
            raise ValueError(
                f"the Lagrange multiplier lambda must be positive and finite, got {value}"
            )
        self._lmbda = value

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator: LEM learns from whole-trajectory returns

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        extra = [keys.advantage] if self.credit == "advantage" else []
        return [keys.action, keys.mask, keys.reward, *extra, *self.actor_network.in_keys]

    @property
    def out_keys(self) -> list[str]:
        keys = ["loss_lem", "psi", "target_mean", "return_mean", "lambda"]
        return keys + (["loss_entropy", "entropy"] if self.entropy_coeff != 0 else [])

    def trajectory_returns(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The return of each sample: ``R(xi)`` per trajectory ``[mu]`` (precomputed, or
        ``return_fn`` of the rewards), or with per-step ``credit`` ``G_t`` or the
        advantage at each valid step ``[N]`` (in the order of ``mask``)."""
        keys = self.tensor_keys
        if self.credit != "trajectory":
            return self._step_returns(tensordict)
        returns = tensordict.get(keys.trajectory_return, None)
        if returns is not None:
            returns = returns.reshape(*tensordict.shape[:2], -1)[:, 0, 0]
            if not returns.is_floating_point():  # integer returns: the policy's float dtype
                returns = returns.to(self._float_dtype())
        else:
            mask = _require(tensordict, keys.mask, "mask")
            reward = _require(tensordict, keys.reward, "reward")
            if not reward.is_floating_point():  # integer rewards: gamma must not truncate
                reward = reward.to(self._float_dtype())
            if reward.dim() == mask.dim() + 1:
                reward = reward.squeeze(-1)
            if self.return_fn is not None:
                returns = self.return_fn(reward, mask)
            else:
                returns = discounted_returns(reward, mask, self.gamma)
        return returns.detach()

    def _step_returns(self, tensordict: TensorDictBase) -> torch.Tensor:
        keys = self.tensor_keys
        mask = _require(tensordict, keys.mask, "mask")
        if mask.dim() == 3:
            mask = mask.squeeze(-1)
        mask = mask.bool()
        if self.credit == "advantage":
            values = _require(tensordict, keys.advantage, "advantage")
            if values.shape not in (mask.shape, (*mask.shape, 1)):
                raise ValueError(
                    f"LEMLoss: the advantage entry has shape {tuple(values.shape)}; expected "
                    f"{tuple(mask.shape)} or {(*mask.shape, 1)} (one value per step)"
                )
            values = values.reshape(mask.shape)
        else:
            reward = _require(tensordict, keys.reward, "reward")
            if not reward.is_floating_point():
                reward = reward.to(self._float_dtype())
            values = rewards_to_go(reward.reshape(mask.shape), mask, self.gamma)
        return values[mask].detach()

    def sample_log_prob(self, dist, action: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``log Pr_theta(xi_i)`` per trajectory ``[mu]``, or with per-step ``credit``
        ``log pi_theta(a_t|s_t)`` at each valid step ``[N]``."""
        if self.credit == "trajectory":
            return trajectory_log_prob(dist, action, mask)
        return step_log_prob(dist, action, mask)[mask]

    def _float_dtype(self) -> torch.dtype:
        """The policy's floating dtype (torch's default when it has no float parameter)."""
        for value in self.actor_network_params.values(True, True):
            if value.is_floating_point():
                return value.dtype
        return torch.get_default_dtype()

    def transformed_returns(self, tensordict: TensorDictBase) -> torch.Tensor:
        """:meth:`trajectory_returns` after ``return_transform`` ``[mu]``; raises on
        non-finite returns (never a NaN target)."""
        return self.transformed_returns_and_baseline(tensordict)[0]

    def transformed_returns_and_baseline(
        self, tensordict: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """:meth:`transformed_returns`, and with ``psi="baseline"`` the transformed value
        of a zero advantage (a 0-dim tensor; ``None`` otherwise). The zero joins the
        batch for the transform (``"shift"``: ``A - min(A, 0)``), so it is a point of the
        same map."""
        returns = self.trajectory_returns(tensordict)
        if not torch.isfinite(returns).all():
            raise ValueError("LEM: the batch holds non-finite (NaN or inf) trajectory returns")
        if self.psi != "baseline":
            if self.return_transform is not None:
                returns = self.return_transform(returns)
            return returns, None
        with_zero = torch.cat([returns, returns.new_zeros(1)])
        if self.return_transform is not None:
            with_zero = self.return_transform(with_zero)
        return with_zero[:-1], with_zero[-1]

    @staticmethod
    def modified_rewards(
        returns: torch.Tensor, lmbda: float, baseline: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Eq. 26's ``R_hat(xi_i, lambda) = c_i - mean_j c_j = W(e R_i / lambda) - mean_j
        W(e R_j / lambda)`` ``[mu]``: the weights of the trajectory scores in the LEM step
        (``Psi`` of eq. 25 at ``theta' = theta`` is ``-mean_j c_j``). With ``baseline``
        (``psi="baseline"``: the transformed zero advantage) ``R_hat_i = c_i - c(0)``."""
        target = lem_target(returns, lmbda)
        if baseline is None:
            return target - target.mean()
        return target - lem_target(baseline.reshape(1), lmbda).to(target.dtype)

    def forward(
        self,
        tensordict: TensorDictBase,
        *,
        lmbda: float | None = None,
        returns: torch.Tensor | None = None,
        baseline: torch.Tensor | None = None,
    ) -> TensorDict:
        """Eq. 24-25 on a ``[mu, T]`` batch; ``lmbda`` overrides :attr:`lmbda` for this call,
        and ``returns`` (:meth:`transformed_returns` of this batch) saves recomputing them
        (the update's epochs and lambda tries reuse one); with ``psi="baseline"``, pass
        ``baseline`` with them (:meth:`transformed_returns_and_baseline`).

        With per-step ``credit`` the input may also be a flat batch ``[n]`` of steps (the
        valid steps of a ``[mu, T]`` batch, or a minibatch of them, as
        :class:`~torchrl_em.optimizers.LEM` ``minibatches`` uses): each entry is one
        sample, and ``returns`` (its transformed credit values ``[n]``) is required,
        since rewards-to-go and the batch's return transform need whole episodes."""
        keys = self.tensor_keys
        lmbda = self.lmbda if lmbda is None else lmbda
        if tensordict.batch_dims == 1 and self.credit != "trajectory":
            return self._flat_forward(tensordict, lmbda, returns, baseline)
        mask = validate_trajectories(
            tensordict, mask_key=keys.mask, reward_key=keys.reward, who="LEMLoss"
        )

        with self._actor_params():
            dist = policy_distribution(self.actor_network, tensordict, logits_key=keys.logits)
        check_supported_policy(dist)  # categorical (the paper) or Gaussian
        action = _require(tensordict, keys.action, "action")
        log_prob_new = self.sample_log_prob(dist, action, mask)  # [mu] or [N]
        reference = tensordict.get(keys.reference_log_prob, None)
        if reference is None:
            log_prob_ref = log_prob_new.detach()
        else:
            reference = reference.reshape(mask.shape)
            reference = torch.where(mask, reference, torch.zeros_like(reference))
            log_prob_ref = reference.sum(-1) if self.credit == "trajectory" else reference[mask]

        if returns is None:
            returns, baseline = self.transformed_returns_and_baseline(tensordict)
        self._check_baseline(baseline)
        out = self._loss(log_prob_new, log_prob_ref, returns, lmbda, baseline)
        return self._add_entropy(out, dist, mask)

    def _actor_params(self):
        """``actor_network_params.to_module(actor_network)``, or nothing to do when the
        actor already holds exactly those parameter tensors (the usual case: the loss
        shares the actor's parameters), which leaves the computation unchanged and saves
        the swap in and out on every minibatch."""
        params = self.actor_network_params
        slots = self.__dict__.get("_param_slots")
        if slots is None:
            slots = self.__dict__["_param_slots"] = self._find_param_slots()
        if (
            policy_module.LEAN_ACTORS
            and slots
            and all(owner._parameters.get(attr) is params.get(key) for owner, attr, key in slots)
        ):
            return contextlib.nullcontext()
        return params.to_module(self.actor_network)

    def _find_param_slots(self) -> list | bool:
        """``(module, attribute, key)`` of every parameter of ``actor_network_params`` in
        the actor; ``False`` (always swap) when the actor holds buffers or parameters the
        loss does not list."""
        keys = list(self.actor_network_params.keys(True, True))
        if list(self.actor_network.buffers()):
            return False
        if len(keys) != len(list(self.actor_network.parameters())):
            return False
        slots = []
        for key in keys:
            key = key if isinstance(key, tuple) else (key,)
            owner = self.actor_network
            try:
                for name in key[:-1]:
                    owner = getattr(owner, name)
            except AttributeError:
                return False
            if not isinstance(owner, torch.nn.Module):
                return False
            slots.append((owner, key[-1], key))
        return slots

    def _check_baseline(self, baseline: torch.Tensor | None) -> None:
        if self.psi == "baseline" and baseline is None:
            raise ValueError(
                "LEMLoss(psi='baseline'): returns= given without baseline= (the transformed "
                "zero advantage of the same batch, from transformed_returns_and_baseline)"
            )
        if self.psi == "mean" and baseline is not None:
            raise ValueError("LEMLoss: baseline= is read only with psi='baseline'")

    def _flat_forward(self, steps: TensorDictBase, lmbda: float, returns, baseline) -> TensorDict:
        """:meth:`forward` on a flat batch of steps ``[n]`` (per-step credit)."""
        keys = self.tensor_keys
        if returns is None or returns.shape != steps.shape:
            raise ValueError(
                f"LEMLoss: a flat batch of {steps.shape[0]} steps needs returns= of shape "
                f"{tuple(steps.shape)} (the transformed credit of each step), got "
                f"{None if returns is None else tuple(returns.shape)}"
            )
        self._check_baseline(baseline)
        if steps.shape[0] < 2:
            raise ValueError("LEMLoss: a flat batch needs at least 2 steps (eq. 25's mean)")
        with self._actor_params():
            dist = policy_distribution(self.actor_network, steps, logits_key=keys.logits)
        check_supported_policy(dist)
        action = _require(steps, keys.action, "action")
        valid = torch.ones(steps.shape, dtype=torch.bool, device=action.device)
        log_prob_new = step_log_prob(dist, action, valid)  # [n]
        reference = steps.get(keys.reference_log_prob, None)
        log_prob_ref = log_prob_new.detach() if reference is None else reference.reshape(-1)
        out = self._loss(log_prob_new, log_prob_ref, returns, lmbda, baseline)
        return self._add_entropy(out, dist, valid)

    def _add_entropy(self, out: TensorDict, dist, mask: torch.Tensor) -> TensorDict:
        """``entropy_coeff != 0``: add ``loss_entropy`` (minus the coefficient times the
        summed entropy of the valid steps) and the mean ``entropy``."""
        if self.entropy_coeff == 0:
            return out
        try:
            entropy = dist.entropy()
        except NotImplementedError as error:
            raise ValueError(
                f"LEMLoss(entropy_coeff={self.entropy_coeff}): the policy's distribution "
                f"{type(dist).__name__} has no closed-form entropy; use entropy_coeff=0"
            ) from error
        if entropy.dim() > mask.dim():  # per-dimension entropies of a diagonal Gaussian
            entropy = entropy.sum(-1)
        entropy = entropy[mask]
        out.set("loss_entropy", -self.entropy_coeff * entropy.sum())
        out.set("entropy", entropy.mean().detach())
        return out

    def _loss(self, log_prob_new, log_prob_ref, returns, lmbda: float, baseline) -> TensorDict:
        """Eq. 24-25 from the samples' log-probs and (transformed) returns."""
        target = lem_target(returns, lmbda).to(log_prob_new.dtype)  # [mu] or [N]

        residual = log_prob_new - log_prob_ref.detach() - target  # d_i - c_i
        if baseline is None:
            psi = residual.mean()  # eq. 25
        else:  # psi="baseline": -c(0), the target of a zero advantage
            psi = -lem_target(baseline.reshape(1), lmbda).to(target.dtype)[0]
        loss = 0.5 * (residual - psi).pow(2).sum()  # eq. 24, halved (gradient = eq. 26)
        return TensorDict(
            {
                "loss_lem": loss,
                "psi": psi.detach(),
                "target_mean": target.mean().detach(),
                "return_mean": returns.mean(),
                "lambda": torch.tensor(lmbda),
            },
            batch_size=[],
        )
