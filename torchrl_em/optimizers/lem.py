"""LEM's update: first-order steps on the LEM loss inside a lambda search (Algorithm 2)."""

from __future__ import annotations

import copy
import math
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_em.data.validate import validate_trajectories
from torchrl_em.functional.policy import (
    detached_distribution,
    mean_state_kl,
    policy_distribution,
)
from torchrl_em.objectives.lem import LEMLoss

REFERENCE_LOG_PROB = "reference_log_prob"


class LEM:
    """Lagrangian EM policy update with the lambda search of Algorithm 2.

    One :meth:`step` on ``mu`` padded trajectories:

    1. evaluate the reference policy ``pi_theta`` (detached log-probs and logits);
    2. ``lambda = lambda_init``; take ``epochs`` optimizer steps on the LEM loss (eq. 24;
       ``epochs=1`` with ``torch.optim.SGD`` is eq. 26 literally);
    3. measure the mean state KL ``D1(theta, theta')`` (eq. 13); if it exceeds ``delta``,
       restore ``theta`` and the optimizer state, multiply lambda by ``lambda_factor`` and
       retry, at most ``max_tries`` times;
    4. if no lambda satisfied ``delta``: ``on_failure="keep_last"`` keeps the last try (the
       paper), ``"reject"`` restores ``theta``.

    With plain SGD a larger lambda shrinks the step (the target ``W(eR/lambda) - 1``
    flattens towards ``e R / lambda - 1``). With Adam, which normalises the gradient's
    scale, lambda mostly changes how trajectories are weighted (log-compressed for small
    lambda, linear for large), less the step length; the KL check still bounds the step.

    Args:
        loss_module: the :class:`~torchrl_em.objectives.LEMLoss`.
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
        on_failure (str): ``"keep_last"`` or ``"reject"`` (see above).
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
        on_failure: Literal["keep_last", "reject"] = "keep_last",
    ) -> None:
        if not (delta > 0 and math.isfinite(delta)):
            raise ValueError(f"delta must be positive and finite, got {delta}")
        if epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {epochs}")
        if not lambda_init > 0:
            raise ValueError(f"lambda_init must be positive, got {lambda_init}")
        if not lambda_factor > 1:
            raise ValueError(f"lambda_factor must be > 1, got {lambda_factor}")
        if max_tries < 1:
            raise ValueError(f"max_tries must be >= 1, got {max_tries}")
        if on_failure not in ("keep_last", "reject"):
            raise ValueError(f"on_failure must be 'keep_last' or 'reject', got {on_failure!r}")
        self.loss_module = loss_module
        self.optimizer = optimizer
        self.delta = delta
        self.epochs = epochs
        self.lambda_init = lambda_init
        self.lambda_factor = lambda_factor
        self.max_tries = max_tries
        self.on_failure = on_failure
        self._params = [p for group in optimizer.param_groups for p in group["params"]]

    def state_dict(self) -> dict:
        """The optimizer's state (the parameters belong to the actor)."""
        return {"optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])

    def _policy(self, trajectories: TensorDictBase):
        loss = self.loss_module
        with loss.actor_network_params.to_module(loss.actor_network):
            return policy_distribution(
                loss.actor_network, trajectories, logits_key=loss.tensor_keys.logits
            )

    def _state_kl(self, reference, trajectories: TensorDictBase, mask) -> float:
        with torch.no_grad():
            return mean_state_kl(reference, self._policy(trajectories), mask).item()

    def step(self, trajectories: TensorDictBase) -> TensorDict:
        """One update of Algorithm 2 on ``[mu, T]`` trajectories; returns diagnostics.

        Diagnostics: ``kl`` (D1 of the kept parameters, 0 if rejected), ``lambda`` (of
        the last try), ``tries``, ``accepted`` (a try satisfied ``delta``), ``applied``
        (parameters changed), ``diverged`` (a try gave non-finite parameters or KL; it
        was rolled back), ``loss``.
        """
        keys = self.loss_module.tensor_keys
        mask = validate_trajectories(
            trajectories, mask_key=keys.mask, reward_key=keys.reward, who="LEM"
        )
        with torch.no_grad():
            reference = detached_distribution(self._policy(trajectories))
            trajectories = trajectories.copy()
            trajectories.set(
                keys.reference_log_prob, reference.log_prob(trajectories.get(keys.action))
            )

        saved_params = [p.detach().clone() for p in self._params]
        saved_state = copy.deepcopy(self.optimizer.state_dict())

        def restore() -> None:
            with torch.no_grad():
                for p, saved in zip(self._params, saved_params, strict=True):
                    p.copy_(saved)
            self.optimizer.load_state_dict(copy.deepcopy(saved_state))

        lmbda, kl, loss_value = self.lambda_init, math.nan, math.nan
        accepted = diverged = False
        for tries in range(1, self.max_tries + 1):
            lmbda = self.lambda_init * self.lambda_factor ** (tries - 1)
            for _ in range(self.epochs):
                self.optimizer.zero_grad(set_to_none=True)
                loss = self.loss_module(trajectories, lmbda=lmbda)["loss_lem"]
                loss.backward()
                self.optimizer.step()
                loss_value = loss.item()
            kl = self._state_kl(reference, trajectories, mask)
            diverged = not (
                math.isfinite(kl) and all(torch.isfinite(p).all() for p in self._params)
            )
            if diverged:
                restore()  # a diverging update is never applied, whatever on_failure says
                break
            if kl <= self.delta:
                accepted = True
                break
            if tries < self.max_tries or self.on_failure == "reject":
                restore()
        applied = accepted or (self.on_failure == "keep_last" and not diverged)
        if not applied:
            kl = 0.0
        self.optimizer.zero_grad(set_to_none=True)
        return TensorDict(
            {
                "kl": torch.tensor(kl),
                "lambda": torch.tensor(lmbda),
                "tries": torch.tensor(tries),
                "accepted": torch.tensor(accepted),
                "applied": torch.tensor(applied),
                "diverged": torch.tensor(diverged),
                "loss": torch.tensor(loss_value),
            },
            batch_size=[],
        )
