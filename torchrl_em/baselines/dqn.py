"""DQN (Mnih et al. 2015) on TorchRL's ``DQNLoss``, ``HardUpdate`` and ``ReplayBuffer``.

The paper's value-based baseline. The collection policy is the greedy
``QValueActor`` followed by TorchRL's ``EGreedyModule`` with a constant ``epsilon``
(Table I: 0.1). Per iteration, :meth:`DQN.step` takes the collector's batch
``[n_envs, L]``, flattens it into ``n_envs * L`` transitions
``(s, a, r, s', terminated)`` appended to a FIFO replay buffer, then runs
``gradient_steps`` Adam steps on minibatches drawn uniformly from it:

``loss = huber(Q_phi(s, a) - (r + gamma (1 - terminated) max_a' Q_target(s', a')))``

(TD(0), ``DQNLoss``'s default estimator; a time-limit truncation still bootstraps).
The target network ``Q_target`` is copied from ``Q_phi`` every
``target_update_interval`` gradient steps (``HardUpdate``).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate

#: What a transition keeps of a collector step.
TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)


def epsilon_greedy(qvalue_actor: QValueActor, epsilon: float = 0.1) -> TensorDictSequential:
    """The collection policy: ``qvalue_actor`` then a constant-``epsilon`` ``EGreedyModule``.

    Exploration applies under ``ExplorationType.RANDOM`` (a collector's default); outside
    it the policy is greedy.
    """
    if not 0 <= epsilon <= 1:
        raise ValueError(f"epsilon must lie in [0, 1], got {epsilon}")
    explore = EGreedyModule(
        qvalue_actor.spec["action"], eps_init=epsilon, eps_end=epsilon, annealing_num_steps=1
    )
    return TensorDictSequential(qvalue_actor, explore)


class ZeroFilledStorage(LazyTensorStorage):
    """``LazyTensorStorage`` whose slots not yet written hold zeros.

    ``LazyTensorStorage`` allocates its capacity with ``torch.empty``, so until the buffer
    fills, its ``state_dict`` carries uninitialised memory, which may read as NaN and make
    a sound checkpoint look damaged.
    """

    def _init(self, data) -> None:
        super()._init(data)
        self._storage.zero_()


class DQN:
    """DQN: replay buffer, ``DQNLoss`` (TD(0) target from a target network), Adam.

    Args:
        qvalue_actor: the ``QValueActor`` being trained (shared with the collection
            policy, :func:`epsilon_greedy`).

    Keyword Args:
        lr (float): Adam learning rate. Table I: 1e-3 (1e-4 to 3e-3).
        gamma (float): discount (0.99).
        buffer_size (int): replay capacity in transitions, FIFO (1e4 to 1e6).
        batch_size (int): transitions per gradient step (32 to 256).
        gradient_steps (int): gradient steps per :meth:`step` call, i.e. per collector
            batch (with ``b = 800``, 100 is one step per 8 environment steps; 1 to ``b``).
        learning_starts (int): transitions collected before the first gradient step.
        target_update_interval (int): gradient steps between hard target-network copies
            (50 to 10,000; fewer is faster but less stable).
        loss_function (str): ``"smooth_l1"`` (Huber, the Nature DQN's clipped error) or
            ``"l2"`` (``DQNLoss``'s default).
        double_dqn (bool): pick ``a'`` with ``Q_phi`` and value it with ``Q_target``.
        max_grad_norm (float | None): gradient-norm clip (10 as in SB3; ``None``: off).
    """

    def __init__(
        self,
        qvalue_actor: QValueActor,
        *,
        lr: float = 1e-3,
        gamma: float = 0.99,
        buffer_size: int = 50_000,
        batch_size: int = 64,
        gradient_steps: int = 100,
        learning_starts: int = 1000,
        target_update_interval: int = 100,
        loss_function: str = "smooth_l1",
        double_dqn: bool = False,
        max_grad_norm: float | None = 10.0,
    ) -> None:
        if lr <= 0:
            raise ValueError(f"lr must be positive, got {lr}")
        if min(buffer_size, batch_size, target_update_interval) < 1 or gradient_steps < 0:
            raise ValueError(
                "buffer_size, batch_size and target_update_interval must be >= 1 and "
                "gradient_steps >= 0"
            )
        self.qvalue_actor = qvalue_actor
        self.loss = DQNLoss(
            qvalue_actor, loss_function=loss_function, delay_value=True, double_dqn=double_dqn
        )
        self.loss.make_value_estimator(gamma=gamma)
        # HardUpdate copies when its counter reaches the interval, then restarts from 0.
        self.target_updater = HardUpdate(
            self.loss, value_network_update_interval=target_update_interval - 1
        )
        self.optimizer = torch.optim.Adam(self.loss.parameters(), lr=lr)
        self.buffer = ReplayBuffer(
            storage=ZeroFilledStorage(buffer_size), sampler=RandomSampler(), batch_size=batch_size
        )
        self.gradient_steps = gradient_steps
        self.learning_starts = learning_starts
        self.max_grad_norm = max_grad_norm
        self.updates = 0  # gradient steps taken

    def step(self, batch: TensorDictBase) -> TensorDict:
        """Store ``batch``'s transitions, then ``gradient_steps`` DQN steps.

        Returns ``loss`` (mean over this call's gradient steps; NaN before
        ``learning_starts``), ``q_mean`` (mean chosen ``Q(s, a)`` of the last minibatch),
        ``buffer`` (transitions stored) and ``updates`` (gradient steps so far).
        """
        self.buffer.extend(batch.select(*TRANSITION_KEYS).reshape(-1))  # [n_envs * L]
        losses, q_mean = [], math.nan
        if len(self.buffer) >= self.learning_starts:
            params = self.optimizer.param_groups[0]["params"]
            for _ in range(self.gradient_steps):
                sample = self.buffer.sample()  # [batch_size]
                loss = self.loss(sample)["loss"]
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if self.max_grad_norm is not None:
                    torch.nn.utils.clip_grad_norm_(params, self.max_grad_norm)
                self.optimizer.step()
                self.target_updater.step()
                self.updates += 1
                losses.append(loss.detach())
            if losses:
                with torch.no_grad():
                    q = self.qvalue_actor(sample.select("observation")).get("action_value")
                    action = sample.get("action").unsqueeze(-1)  # [batch_size, 1]
                    q_mean = q.gather(-1, action).mean().item()
        return TensorDict(
            {
                "loss": torch.stack(losses).mean() if losses else torch.tensor(math.nan),
                "q_mean": q_mean,
                "buffer": len(self.buffer),
                "updates": self.updates,
                "waiting": not losses,  # before learning_starts: no gradient step yet
            },
            batch_size=[],
        )

    def state_dict(self) -> dict:
        """Online and target Q-network weights, Adam moments, the target-copy counter, the
        replay buffer's transitions and the step count."""
        return {
            "loss": self.loss.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "target_counter": self.target_updater.counter,
            "buffer": self.buffer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.target_updater.counter = int(state["target_counter"])
        self.buffer.load_state_dict(state["buffer"])
        self.updates = int(state["updates"])
