"""Typed run configuration and named presets (the paper's Table I, and tuned ones)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field


@dataclass
class LEMConfig:
    """Settings of the LEM update (Algorithm 2, :class:`torchrl_em.optimizers.LEM`).

    Attributes:
        delta: bound on the mean state KL (eq. 13) per update. Table I: 1e-3. Worth
            tuning (1e-4 to 1e-1): with Adam it caps the step, with SGD it picks lambda.
        lr: learning rate ``alpha`` of eq. 26. Table I: 1e-3. The main knob with Adam
            (1e-3 to 3e-2).
        optimizer: ``"adam"`` (default, rllab's first-order default) or ``"sgd"`` (eq. 26
            literally: one plain gradient step; learns very slowly, see ALGORITHMS.md).
        epochs: optimizer steps on the LEM loss per lambda try (1 to ~20).
        minibatches: beyond the paper, optimizer steps per epoch, each on a random 1/n
            of the samples (1, the paper's full batch, to ~32); see
            :class:`torchrl_em.optimizers.LEM`.
        adapt_lr: beyond the paper, the factor (e.g. 1.5) of a KL-adaptive learning rate
            that makes ``delta`` set the step length under Adam; ``None`` (default) keeps
            ``lr`` fixed. See :class:`torchrl_em.optimizers.LEM`.
        adapt_lambda: beyond the paper, the factor (e.g. 3) by which the next lambda
            search starts lower after a step below ``delta / 2`` (where the KL stays below
            ``delta`` lambda sinks to its floor, the log-compressed target of eq. 23);
            ``None`` (default): every search starts at ``lambda_init`` (the paper).
        lambda_init, lambda_factor, max_tries: the lambda search (1, x10, 10 tries).
        on_failure: when no lambda fits delta: ``"backtrack"`` (default: shrink the last
            try's change until the KL meets delta, so every applied step obeys the bound
            under any optimizer), ``"reject"``, or ``"keep_last"`` (the paper literally;
            with Adam it applies steps over delta, see :class:`torchrl_em.optimizers.LEM`).
        lambda_scale: ``"absolute"`` (the paper's lambda = 1, 10, 100, ...) or
            ``"returns"`` (lambda relative to the spread of the batch's returns).
        return_transform: ``None``, ``"shift"`` or ``"minmax"`` (needed where returns
            can be negative, e.g. LunarLander), or beyond the paper ``"rank"`` (ranks in
            the batch, in [0, 1]).
        credit: ``"trajectory"`` (the paper: every step weighted by its trajectory's
            return). Beyond the paper, one sample per step: ``"reward_to_go"`` (``G_t``)
            or ``"gae"`` (GAE advantages of a learned ``V(s)``; the ``gae_lambda`` and
            ``value_*`` settings below apply only to it). See :class:`LEMLoss`.
        gae_lambda, value_lr, value_epochs, value_minibatches, value_hidden: the critic of
            ``credit="gae"``, as for TRPO.
        entropy_coeff: beyond the paper, an entropy bonus per valid step, measured against
            eq. 26's modified rewards (0, the paper, by default; e.g. 0.01; negative: a
            penalty that sharpens the policy). See :class:`LEMLoss`.
        psi: eq. 25's normaliser: ``"mean"`` (the paper) or, beyond the paper with
            ``credit="gae"``, ``"baseline"`` (anchored at the target of a zero advantage,
            so that steps the critic predicts exactly carry no weight). See :class:`LEMLoss`.
    """

    delta: float = 1e-3
    lr: float = 1e-3
    optimizer: str = "adam"
    epochs: int = 1
    minibatches: int = 1
    adapt_lr: float | None = None
    adapt_lambda: float | None = None
    lambda_init: float = 1.0
    lambda_factor: float = 10.0
    max_tries: int = 10
    on_failure: str = "backtrack"
    lambda_scale: str = "absolute"
    return_transform: str | None = None
    credit: str = "trajectory"
    gae_lambda: float = 0.95
    value_lr: float = 1e-3
    value_epochs: int = 5
    value_minibatches: int = 16
    value_hidden: tuple[int, ...] | None = None
    entropy_coeff: float = 0.0
    psi: str = "mean"

    def validate(self) -> None:
        if not math.isfinite(self.entropy_coeff):
            raise ValueError(f"entropy_coeff must be a finite number, got {self.entropy_coeff}")
        if self.psi not in ("mean", "baseline"):  # LEMLoss.PSI_MODES (no torch import here)
            raise ValueError(f"psi must be 'mean' or 'baseline', got {self.psi!r}")
        if self.psi == "baseline" and self.credit != "gae":
            raise ValueError(
                "psi='baseline' anchors LEM's targets at a zero advantage of the learned "
                f"baseline: it needs credit='gae' (--credit gae), got credit={self.credit!r}"
            )
        if self.credit not in LEM_CREDITS:
            raise ValueError(f"credit must be one of {LEM_CREDITS}, got {self.credit!r}")
        if self.credit == "gae":
            _check_critic(self)
            if self.return_transform is None:
                raise ValueError(
                    "credit='gae' weights steps by standardised advantages, which are negative "
                    "below the mean: set return_transform to 'shift' or 'minmax' "
                    "(--return-transform shift)"
                )


@dataclass
class CBEMConfig:
    """Settings of CBEM (Algorithm 1, :class:`torchrl_em.optimizers.CBEM`).

    Attributes:
        delta: trust-region size on the mean state KL (eq. 15). Table I: 1e-4. The main
            knob: 1e-4 to 1e-2; larger steps learn faster until they overshoot.
        kernel: ``"fisher"`` (eq. 9-12), ``"identity"`` (``C = I``, the ablation) or
            ``"fisher+initial_state"`` (extension, off in every preset: plus an RBF
            kernel over the first observation, a fitted control variate).
        hyperparameters: ``"fixed"`` (``fisher_damping`` and ``noise`` below, the
            paper) or ``"fitted"`` (kernel scale, noise and damping per update by the
            GP's marginal likelihood). ``"fixed"`` stays the default: the fitted one did
            not measure better (benchmarks/README.md, gradient quality and ablation).
        fisher_damping: ``eps`` of the damped sampled Fisher ``U U^T / mu + eps I``,
            relative to ``trace(M) / (mu P)`` (scale-free; 1e-3 to 1e2, default 1).
        noise: ``sigma`` of eq. 12, relative to ``mu`` (scale-free; 1e-2 to 1e2,
            default 1). Large values turn the Bayesian gradient into the Monte-Carlo one.
        cg_iterations: conjugate-gradient steps for ``Delta`` (eq. 16); 10 in the paper.
        cg_damping: damping added to the KL Hessian ``A`` in CG (1e-5 to 1e-1).
        backtrack_factor: line-search shrink factor in (0, 1); 0.8 in the paper.
        max_backtracks: line-search tries; 15 in the paper.
        hessian_subsample: build the KL Hessian of CG from every k-th trajectory (1 =
            all, the paper; 5 cuts the update's cost ~3x, the constraint is still
            checked on the whole batch).
        credit: ``"trajectory"`` (the paper: the quadrature over whole trajectories and
            their returns) or, beyond the paper, ``"gae"`` (over segments of
            ``segment_length`` steps, each valued by the GAE advantage of a learned
            ``V(s)`` at its first step; ``gae_lambda`` and the ``value_*`` settings
            below apply only to it). See :class:`torchrl_em.optimizers.CBEM`.
        segment_length: steps per segment with ``credit="gae"`` (>= 1).
        return_transform: ``None`` (the paper) or, beyond it, ``"rank"`` (the samples'
            returns or advantages replaced by their ranks in the batch, in [0, 1]).
        gae_lambda, value_lr, value_epochs, value_minibatches, value_hidden: the critic of
            ``credit="gae"``, as for TRPO.
        gram_precision: ``"float64"`` (default) or ``"float32"``, the dtype of eq. 9-12's
            Gram matrix (a speed option; see :func:`torchrl_em.optimizers.bayesian_quadrature`).
    """

    delta: float = 1e-4
    kernel: str = "fisher"
    hyperparameters: str = "fixed"
    fisher_damping: float = 1.0
    noise: float = 1.0
    cg_iterations: int = 10
    cg_damping: float = 1e-3
    backtrack_factor: float = 0.8
    max_backtracks: int = 15
    hessian_subsample: int = 1
    credit: str = "trajectory"
    segment_length: int = 50
    return_transform: str | None = None
    gae_lambda: float = 0.95
    value_lr: float = 1e-3
    value_epochs: int = 5
    value_minibatches: int = 16
    value_hidden: tuple[int, ...] | None = None
    gram_precision: str = "float64"

    def validate(self) -> None:
        _check_trust_region(self)
        if self.gram_precision not in ("float64", "float32"):
            raise ValueError(
                f"gram_precision must be float64 or float32, got {self.gram_precision!r}"
            )
        if self.credit not in CBEM_CREDITS:  # CBEM's own tuples (no torch import here)
            raise ValueError(f"credit must be one of {CBEM_CREDITS}, got {self.credit!r}")
        if self.return_transform not in (None, "rank"):
            raise ValueError(
                f"CBEM's return_transform must be none or 'rank', got {self.return_transform!r}"
            )
        if not (isinstance(self.segment_length, int) and self.segment_length >= 1):
            raise ValueError(f"segment_length must be an integer >= 1, got {self.segment_length!r}")
        if self.credit == "gae":
            _check_critic(self)


@dataclass
class TRPOConfig:
    """Settings of the TRPO+GAE baseline (same trust-region engine as CBEM).

    TRPO is on-policy: its presets set the repository capacity equal to ``mu`` so each
    update uses the latest ``mu`` finished episodes (about the latest batch).

    Attributes:
        delta: trust-region size on the mean state KL. Table I: 1e-3 (1e-3 to 5e-2).
        gae_lambda: GAE's lambda (0.97, rllab's default with GAE; 0.9 to 1).
        value_lr: Adam learning rate of the value network (1e-4 to 1e-2).
        value_epochs: passes over the batch's states per iteration (1 to ~20).
        value_minibatches: Adam steps per pass, each on 1/n of the states (1 to ~64).
        value_hidden: value network widths; ``None`` means the policy's ``hidden``.
        cg_iterations, cg_damping, backtrack_factor, max_backtracks, hessian_subsample:
            as for CBEM.
        return_transform: ``None`` (standardised advantages) or, beyond standard TRPO,
            ``"rank"`` (each step's advantage replaced by its centred rank in the batch).
    """

    delta: float = 1e-3
    gae_lambda: float = 0.97
    value_lr: float = 1e-3
    value_epochs: int = 5
    value_minibatches: int = 16
    value_hidden: tuple[int, ...] | None = None
    cg_iterations: int = 10
    cg_damping: float = 1e-3
    backtrack_factor: float = 0.8
    max_backtracks: int = 15
    hessian_subsample: int = 1
    return_transform: str | None = None

    def validate(self) -> None:
        _check_trust_region(self)
        _check_critic(self)
        if self.return_transform not in (None, "rank"):
            raise ValueError(
                f"TRPO's return_transform must be none or 'rank', got {self.return_transform!r}"
            )


#: ``LEMConfig.credit`` values (``"gae"`` is ``LEMLoss(credit="advantage")`` + a critic).
LEM_CREDITS = ("trajectory", "reward_to_go", "gae")
#: ``CBEMConfig.credit`` values (:data:`torchrl_em.optimizers.cbem.CBEM_CREDITS`).
CBEM_CREDITS = ("trajectory", "gae")


def _check_critic(section) -> None:
    """The value-baseline settings TRPO and LEM's ``credit="gae"`` share."""
    if not 0 <= section.gae_lambda <= 1:
        raise ValueError(f"gae_lambda must lie in [0, 1], got {section.gae_lambda}")
    if not section.value_lr > 0:
        raise ValueError(f"value_lr must be positive, got {section.value_lr}")
    if section.value_epochs < 0 or section.value_minibatches < 1:
        raise ValueError("value_epochs must be >= 0 and value_minibatches >= 1")


def _check_trust_region(section) -> None:
    """The settings CBEM and TRPO share (eq. 15-16, the line search): checked up front."""
    checks = [
        (section.cg_iterations >= 1, f"cg_iterations must be >= 1, got {section.cg_iterations}"),
        (section.cg_damping >= 0, f"cg_damping must be >= 0, got {section.cg_damping}"),
        (
            0 < section.backtrack_factor < 1,
            f"backtrack_factor must lie in (0, 1), got {section.backtrack_factor}",
        ),
        (
            section.max_backtracks >= 1,
            f"max_backtracks must be >= 1, got {section.max_backtracks}",
        ),
        (
            section.hessian_subsample >= 1,
            f"hessian_subsample must be >= 1, got {section.hessian_subsample}",
        ),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(message)


@dataclass
class ReinforceConfig:
    """Settings of the REINFORCE baseline (:class:`torchrl_em.baselines.Reinforce`):
    TorchRL's ``ReinforceLoss`` with a value baseline and TD(1) (Monte-Carlo) returns, one
    Adam step per collector batch.

    Attributes:
        lr: Adam learning rate of the policy. Table I: 1e-3. The main knob (1e-4 to 1e-2).
        value_lr: Adam learning rate of the baseline ``V(s)`` (1e-4 to 1e-2).
        value_steps: Adam steps on the baseline per iteration, the first shared with the
            policy step (1 = plain ``ReinforceLoss``; up to ~20 fits the baseline closer).
        normalize_advantage: standardise ``G_t - V(s_t)`` over the batch (rllab VPG's
            default ``center_adv``).
        max_grad_norm: clip of the policy's gradient norm; ``None`` turns it off.
        value_hidden: baseline widths; ``None`` means the policy's ``hidden``.
    """

    lr: float = 1e-3
    value_lr: float = 1e-3
    value_steps: int = 1
    normalize_advantage: bool = True
    max_grad_norm: float | None = None
    value_hidden: tuple[int, ...] | None = None

    def validate(self) -> None:
        if not (self.lr > 0 and self.value_lr > 0):
            raise ValueError(f"lr and value_lr must be positive, got {self.lr}, {self.value_lr}")
        if self.value_steps < 1:
            raise ValueError(f"value_steps must be >= 1, got {self.value_steps}")


@dataclass
class DQNConfig:
    """Settings of the DQN baseline (:class:`torchrl_em.baselines.DQN`): TorchRL's
    ``DQNLoss``, a hard-updated target network, a replay buffer of transitions and
    epsilon-greedy collection. The Q-network has the policy's ``hidden`` widths.

    Attributes:
        lr: Adam learning rate. Table I: 1e-3 (1e-4 to 3e-3).
        epsilon: exploration rate of the collecting policy, constant. Table I: 0.1.
        buffer_size: replay capacity in transitions, FIFO (1e4 to 1e6).
        batch_size: transitions per gradient step (32 to 256).
        gradient_steps: gradient steps per iteration (per ``batch_steps`` env steps);
            100 at ``b = 800`` is one per 8 env steps. Worth tuning (b/32 to b).
        learning_starts: transitions stored before the first gradient step.
        target_update_interval: gradient steps between target-network copies (50 to 1e4).
        loss_function: ``"smooth_l1"`` (Huber, the Nature DQN's) or ``"l2"``.
        double_dqn: Double DQN's target (van Hasselt et al.); off in the paper's baseline.
        max_grad_norm: gradient-norm clip (10); ``None`` turns it off.
    """

    lr: float = 1e-3
    epsilon: float = 0.1
    buffer_size: int = 50_000
    batch_size: int = 64
    gradient_steps: int = 100
    learning_starts: int = 1000
    target_update_interval: int = 100
    loss_function: str = "smooth_l1"
    double_dqn: bool = False
    max_grad_norm: float | None = 10.0

    def validate(self) -> None:
        if self.lr <= 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if not 0 <= self.epsilon <= 1:
            raise ValueError(f"epsilon must lie in [0, 1], got {self.epsilon}")
        if min(self.buffer_size, self.batch_size, self.target_update_interval) < 1:
            raise ValueError("buffer_size, batch_size and target_update_interval must be >= 1")
        if self.loss_function not in ("smooth_l1", "l2", "l1"):
            raise ValueError(
                f"loss_function must be smooth_l1, l2 or l1, got {self.loss_function!r}"
            )


@dataclass
class PPOConfig:
    """Settings of the PPO baseline (:class:`torchrl_em.baselines.PPO`): TorchRL's
    ``ClipPPOLoss`` + ``GAE`` with l2 value loss, advantage normalisation and an explicit
    entropy coefficient (not ``ClipPPOLoss``'s defaults, see ``shared/TORCHRL_NOTES.md``).

    Attributes:
        lr: Adam learning rate (3e-4 usual; 1e-4 to 3e-3). Worth tuning.
        anneal_lr: decay ``lr`` linearly to 0 over the run's ``iterations`` (SB3 zoo's
            ``lin_`` schedule).
        gae_lambda: GAE's lambda (0.95; 0.8 to 1). Worth tuning.
        clip_epsilon: clip range of the probability ratio (0.2; 0.1 to 0.3).
        epochs: passes over each batch (10; 3 to 30).
        minibatch_size: steps per Adam step (64; 32 to ``batch_steps``).
        critic_coeff: weight of the value loss (0.5).
        entropy_coeff: weight of the entropy bonus (0 to 0.01; 0 turns it off).
        max_grad_norm: gradient-norm clip (0.5); ``None`` turns it off.
        value_hidden: value-network widths; ``None`` means the policy's ``hidden``.
    """

    lr: float = 3e-4
    anneal_lr: bool = False
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    epochs: int = 10
    minibatch_size: int = 64
    critic_coeff: float = 0.5
    entropy_coeff: float = 0.0
    max_grad_norm: float | None = 0.5
    value_hidden: tuple[int, ...] | None = None

    def validate(self) -> None:
        if self.lr <= 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.epochs < 1 or self.minibatch_size < 1:
            raise ValueError("epochs and minibatch_size must be >= 1")
        if not 0 <= self.gae_lambda <= 1:
            raise ValueError(f"gae_lambda must lie in [0, 1], got {self.gae_lambda}")
        if not 0 < self.clip_epsilon < 1:
            raise ValueError(f"clip_epsilon must lie in (0, 1), got {self.clip_epsilon}")


@dataclass
class TrainConfig:
    """One training run (paper section V, Table I).

    Attributes:
        env: task name (``torchrl_em.envs.ENVS``).
        algo: algorithm name.
        seed: seeds torch and the environments.
        iterations: training iterations (Table I: 200 CartPole, 2000 otherwise).
        batch_steps: ``b``, environment steps collected per iteration (800 / 8000).
        mu: trajectories per update, drawn without replacement from the repository
            (20 / 160). While it holds fewer, all of them are used.
        capacity: repository size in episodes (FIFO); ``None`` means ``mu``.
        max_steps: ``T``, the episode cap (200).
        gamma: discount of the returns (0.99).
        hidden: tanh hidden layer widths (32x32 CartPole, 150x150 otherwise).
        num_envs: environment copies stepped together; must divide ``batch_steps``.
        lem, cbem, trpo, reinforce, dqn, ppo: per-algorithm settings (only ``algo``'s
            are used).
    """

    env: str = "cartpole"
    algo: str = "lem"
    seed: int = 0
    iterations: int = 200
    batch_steps: int = 800
    mu: int = 20
    capacity: int | None = None
    max_steps: int = 200
    gamma: float = 0.99
    hidden: tuple[int, ...] = (32, 32)
    num_envs: int = 8
    lem: LEMConfig = field(default_factory=LEMConfig)
    cbem: CBEMConfig = field(default_factory=CBEMConfig)
    trpo: TRPOConfig = field(default_factory=TRPOConfig)
    reinforce: ReinforceConfig = field(default_factory=ReinforceConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)

    def __post_init__(self) -> None:
        self.hidden = tuple(self.hidden)
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad setting."""
        checks = [
            (
                0 <= self.seed < 2**32,
                f"seed must lie in [0, 2**32) (numpy and gymnasium seeds), got {self.seed}",
            ),
            (self.iterations >= 1, f"iterations must be >= 1, got {self.iterations}"),
            (self.batch_steps >= 1, f"batch_steps (b) must be >= 1, got {self.batch_steps}"),
            (self.mu >= 2, f"mu must be >= 2 (the update uses batch means), got {self.mu}"),
            (self.max_steps >= 1, f"max_steps (T) must be >= 1, got {self.max_steps}"),
            (0 < self.gamma <= 1, f"gamma must lie in (0, 1], got {self.gamma}"),
            (self.num_envs >= 1, f"num_envs must be >= 1, got {self.num_envs}"),
            (
                self.num_envs >= 1 and self.batch_steps % self.num_envs == 0,
                f"num_envs ({self.num_envs}) must divide batch_steps ({self.batch_steps})",
            ),
            (all(h >= 1 for h in self.hidden), f"hidden sizes must be >= 1, got {self.hidden}"),
            (
                self.capacity is None or self.capacity >= self.mu,
                f"mu ({self.mu}) is larger than the repository capacity ({self.capacity})",
            ),
            (
                getattr(self.algo_config, "delta", 1.0) > 0,
                f"delta must be positive, got {getattr(self.algo_config, 'delta', None)}",
            ),
            (self.lem.lr > 0, f"lr must be positive, got {self.lem.lr}"),
            (self.lem.epochs >= 1, f"epochs must be >= 1, got {self.lem.epochs}"),
            (
                self.lem.minibatches >= 1,
                f"minibatches must be >= 1, got {self.lem.minibatches}",
            ),
            (
                self.lem.adapt_lr is None or self.lem.adapt_lr > 1,
                f"adapt_lr must be a factor > 1 (or unset), got {self.lem.adapt_lr}",
            ),
            (
                self.lem.adapt_lambda is None or self.lem.adapt_lambda > 1,
                f"adapt_lambda must be a factor > 1 (or unset), got {self.lem.adapt_lambda}",
            ),
            (
                self.lem.optimizer in OPTIMIZERS,
                f"optimizer must be one of {sorted(OPTIMIZERS)}, got {self.lem.optimizer!r}",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)
        section_check = getattr(self.algo_config, "validate", None)
        if section_check is not None:
            section_check()

    @property
    def algo_config(self):
        """The settings section of ``algo`` (``lem``, ``cbem``, ``trpo``, ``ppo``, ...)."""
        return getattr(self, self.algo, self.lem)

    @property
    def repository_capacity(self) -> int:
        return self.mu if self.capacity is None else self.capacity

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


OPTIMIZERS = {"adam", "sgd"}

#: ``TrainConfig`` fields common to every algorithm, each a ``torchrl-em train`` flag of
#: the same name (``--batch-steps`` for ``batch_steps``).
RUN_SETTINGS = (
    "iterations",
    "batch_steps",
    "mu",
    "capacity",
    "max_steps",
    "gamma",
    "hidden",
    "num_envs",
)

#: Table I of the paper, per environment (settings common to every algorithm).
PAPER_SETTINGS: dict[str, dict] = {
    "cartpole": dict(iterations=200, batch_steps=800, mu=20, hidden=(32, 32)),
    # num_envs is not in Table I: 64 copies collect 3x faster than 8 here (benchmarks/).
    "lunarlander": dict(iterations=2000, batch_steps=8000, mu=160, hidden=(150, 150), num_envs=64),
    "bipedalwalker": dict(
        iterations=2000, batch_steps=8000, mu=160, hidden=(150, 150), num_envs=64
    ),
    # Continuous actions (beyond the paper; Gaussian policies). Pendulum-v1: every episode
    # lasts its 200 steps, so b = 4000 gives mu = 20 fresh episodes per iteration, the
    # CartPole row's mu and hidden sizes (3 observations, 1 torque).
    "pendulum": dict(iterations=200, batch_steps=4000, mu=20, hidden=(32, 32), num_envs=20),
    # The paper's LunarLander and BipedalWalker rows, with native continuous actions.
    "lunarlander-continuous": dict(
        iterations=2000, batch_steps=8000, mu=160, hidden=(150, 150), num_envs=64
    ),
    "bipedalwalker-continuous": dict(
        iterations=2000, batch_steps=8000, mu=160, hidden=(150, 150), num_envs=64
    ),
    # MuJoCo (torchrl-em[mujoco]): gymnasium's 1000-step episodes, 64x64 tanh networks
    # (DBQPG's and rllab's MuJoCo policy), b = 8000 as in Table I; 125 iterations = 1M steps.
    "hopper": dict(
        iterations=125, batch_steps=8000, mu=8, max_steps=1000, hidden=(64, 64), num_envs=8
    ),
    "halfcheetah": dict(
        iterations=125, batch_steps=8000, mu=8, max_steps=1000, hidden=(64, 64), num_envs=8
    ),
}

#: Named presets: ``(algo, env, name) -> overrides``. "paper" reproduces Table I.
PRESETS: dict[tuple[str, str, str], dict] = {
    ("lem", "cartpole", "paper"): dict(lem=dict(delta=1e-3, lr=1e-3)),
    # Tuned on CartPole seeds 0-4 (benchmarks/README.md): smaller batches (more updates
    # per env step), a 10x larger step (lr and delta 1e-2), undiscounted returns.
    ("lem", "cartpole", "tuned"): dict(
        iterations=500, batch_steps=104, gamma=1.0, lem=dict(lr=1e-2, delta=1e-2, lambda_init=100.0)
    ),
    ("lem", "lunarlander", "paper"): dict(lem=dict(delta=1e-3, lr=1e-3, return_transform="shift")),
    ("cbem", "cartpole", "paper"): dict(cbem=dict(delta=1e-4)),
    ("cbem", "lunarlander", "paper"): dict(cbem=dict(delta=1e-4)),
    # Tuned on CartPole seeds 0-4 (benchmarks/README.md): 4x smaller batches and a 30x
    # larger trust region than Table I.
    ("cbem", "cartpole", "tuned"): dict(iterations=400, batch_steps=200, cbem=dict(delta=3e-3)),
    # Found by `torchrl-em tune` (benchmarks/results/tuning/, tuning seeds 1000,1001, 50k
    # env-step budget, at commit 8477225 + worktree fixes 8b06be5): best of 15 LEM trials
    # (12 complete, 2 pruned, 1 interrupted) of `torchrl-em tune --algo lem --env cartpole
    # --trials 24 --budget 50000 --seeds 1000,1001 --out benchmarks/results/tuning/cartpole-lem`;
    # the best trial (9) is the in-space point nearest the "tuned" preset, enqueued by hand.
    ("lem", "cartpole", "optuna"): dict(
        iterations=521,
        batch_steps=96,
        num_envs=8,
        gamma=1.0,
        hidden=(32, 32),
        mu=20,
        capacity=20,
        lem=dict(delta=1e-2, lr=1e-2, epochs=1),
    ),
    # Same study setup for CBEM, `--algo cbem --trials 20 ... --out
    # benchmarks/results/tuning/cartpole-cbem`, stopped after 5 trials (4 complete, 1
    # interrupted); best trial (3) is the in-space point nearest the "tuned" preset.
    ("cbem", "cartpole", "optuna"): dict(
        iterations=261,
        batch_steps=192,
        num_envs=8,
        gamma=0.99,
        hidden=(32, 32),
        mu=20,
        capacity=20,
        cbem=dict(delta=3e-3, fisher_damping=1.0, noise=1.0, hessian_subsample=1),
    ),
    # Session 8: best trial (26) of 30 (7 complete, 23 pruned) of `torchrl-em tune --algo
    # cbem --env cartpole --trials 30 --budget 50000 --seeds 1000,1001,1002,1003 --out
    # benchmarks/results/tuning/cartpole-cbem-4seeds` (four tuning seeds because the best
    # trial of a two-seed study solved 1 of 5 further tuning seeds); it solved 3 of 5
    # further tuning seeds 1004-1008 before any reporting seed ran.
    ("cbem", "cartpole", "optuna-4seeds"): dict(
        iterations=521,
        batch_steps=96,
        num_envs=4,
        gamma=1.0,
        hidden=(32, 32),
        mu=5,
        capacity=5,
        cbem=dict(
            delta=0.0035246790509054736,
            fisher_damping=3.19345059410383,
            noise=7.4065655697871176,
            hessian_subsample=1,
        ),
    ),
    # Session 8: best trial (14) of 16 (7 complete, 9 pruned) of `torchrl-em tune --algo
    # cbem --env lunarlander --trials 16 --budget 500000 --seeds 1000 --startup-trials 4
    # --reports-per-seed 8 --out benchmarks/results/tuning/lunarlander200-cbem` (T = 200,
    # the paper's settings only; trial 0 = the paper preset, 0.25 against 0.63).
    ("cbem", "lunarlander", "optuna"): dict(
        iterations=245,
        batch_steps=2048,
        num_envs=32,
        gamma=0.995,
        hidden=(150, 150),
        mu=40,
        capacity=80,
        cbem=dict(
            delta=0.0004092415931299571,
            fisher_damping=4.894011343514495,
            noise=2.7635622528784283,
            hessian_subsample=1,
        ),
    ),
    # Beyond the paper: LEM with per-step GAE credit (LEMConfig.credit; its critic is
    # TRPO's ValueBaseline). Best trial (10) of `torchrl-em tune --algo lem --env
    # lunarlander --beyond-paper --trials 30 --budget 500000 --seeds 1000 --startup-trials 4
    # --reports-per-seed 8 --out benchmarks/results/tuning/lunarlander200-lem-beyond`
    # (stopped at 14 trials: 7 complete, 6 pruned, 1 interrupted), T = 200, tuning seed
    # 1000 only; 245 iterations = 501,760 env steps. Exactly its best.json.
    ("lem", "lunarlander", "optuna-gae"): dict(
        iterations=245,
        batch_steps=2048,
        num_envs=16,
        gamma=1.0,
        hidden=(150, 150),
        mu=64,
        capacity=64,
        lem=dict(
            delta=0.003415523241485134,
            lr=0.0008715336856386281,
            epochs=19,
            credit="gae",
            lambda_scale="returns",
            lambda_init=0.04778381441994374,
            return_transform="shift",
            gae_lambda=0.9,
            value_lr=0.007712360106768204,
            value_epochs=10,
        ),
    ),
    # Beyond the paper, CartPole: LEM with per-step GAE credit. Study `torchrl-em tune
    # --algo lem --env cartpole --beyond-paper --trials 40 --budget 50000 --seeds 1000,1001
    # --out benchmarks/results/tuning/cartpole-lem-beyond` (stopped at 24 trials: 10
    # complete, 12 pruned, 2 interrupted; 3 points enqueued by hand). "optuna-gae" is its
    # best trial (14) by the study's objective (the curve area; it solved tuning seed 1000
    # at 22,752 steps, not 1001 within 50k); "optuna-gae-steps" is trial 12, the one with
    # the fewest env steps to solve over the trials that solved both tuning seeds (21,312
    # / 21,504). Both were fixed before any reporting seed ran.
    ("lem", "cartpole", "optuna-gae"): dict(
        iterations=521,
        batch_steps=96,
        num_envs=8,
        gamma=1.0,
        hidden=(32, 32),
        mu=20,
        capacity=20,
        lem=dict(
            delta=0.031506492306694237,
            lr=0.013076674141322187,
            epochs=16,
            credit="gae",
            lambda_scale="returns",
            lambda_init=0.06432925791815897,
            minibatches=1,
            return_transform="shift",
            gae_lambda=0.95,
            value_lr=0.0007930210140535553,
            value_epochs=4,
        ),
    ),
    ("lem", "cartpole", "optuna-gae-steps"): dict(
        iterations=261,
        batch_steps=192,
        num_envs=8,
        gamma=1.0,
        hidden=(32, 32),
        mu=20,
        capacity=20,
        lem=dict(
            delta=0.01252695782363055,
            lr=0.0009870237929809204,
            epochs=17,
            credit="gae",
            lambda_scale="returns",
            lambda_init=0.4077548404970297,
            minibatches=1,
            return_transform="shift",
            gae_lambda=0.95,
            value_lr=0.0002499154960287323,
            value_epochs=2,
        ),
    ),
    # TRPO is on-policy: capacity = mu, so each update uses the latest mu finished
    # episodes. CartPole (b = 800): 20 episodes is the latest batch while episodes last
    # <= 40 steps, and the last ~5 batches once they last 200. LunarLander (b = 8000,
    # episodes of ~100-200 steps): 60 episodes is about the latest one or two batches.
    ("trpo", "cartpole", "paper"): dict(mu=20, capacity=20, trpo=dict(delta=1e-3)),
    ("trpo", "lunarlander", "paper"): dict(mu=60, capacity=60, trpo=dict(delta=1e-3)),
    # Session 8: best trial (2) of `torchrl-em tune --algo trpo --env lunarlander --trials
    # 12 --budget 500000 --seeds 1000 --startup-trials 4 --reports-per-seed 8 --out
    # benchmarks/results/tuning/lunarlander200-trpo` (T = 200), stopped after 5 trials (4
    # complete, 1 interrupted after 28 min); trial 0 = the paper preset at mu = 80: 0.49
    # against 0.77.
    ("trpo", "lunarlander", "optuna"): dict(
        iterations=245,
        batch_steps=2048,
        num_envs=16,
        gamma=0.999,
        hidden=(150, 150),
        mu=40,
        capacity=40,
        trpo=dict(
            delta=0.0022773703426773417,
            gae_lambda=0.99,
            value_lr=0.009478675948634677,
            value_epochs=3,
        ),
    ),
    # Baselines from TorchRL's losses (torchrl_em.baselines). "paper": Table I's b, hidden
    # sizes and learning rate 1e-3; the other settings are the algorithms' usual ones.
    ("reinforce", "cartpole", "paper"): dict(reinforce=dict(lr=1e-3)),
    ("reinforce", "lunarlander", "paper"): dict(reinforce=dict(lr=1e-3)),
    ("dqn", "cartpole", "paper"): dict(dqn=dict(lr=1e-3, epsilon=0.1)),
    ("dqn", "lunarlander", "paper"): dict(
        dqn=dict(lr=1e-3, epsilon=0.1, buffer_size=200_000, gradient_steps=1000)
    ),
    ("ppo", "cartpole", "paper"): dict(ppo=dict(lr=1e-3, epochs=10, minibatch_size=200)),
    ("ppo", "lunarlander", "paper"): dict(ppo=dict(lr=1e-3, epochs=10, minibatch_size=500)),
    # rl-baselines3-zoo's PPO hyperparameters (hyperparams/ppo.yml): CartPole-v1 is
    # 8 envs x 32 steps, 20 epochs of one 256-step minibatch, lambda 0.8, gamma 0.98, lr
    # and clip 1e-3 / 0.2 linearly annealed over 1e5 steps (only lr is annealed here);
    # LunarLander-v3 is 16 envs x 1024 steps, 4 epochs of 64, lambda 0.98, gamma 0.999,
    # entropy 0.01, 1e6 steps. SB3's default 64x64 tanh networks.
    ("ppo", "cartpole", "tuned"): dict(
        iterations=390,
        batch_steps=256,
        num_envs=8,
        gamma=0.98,
        hidden=(64, 64),
        ppo=dict(lr=1e-3, anneal_lr=True, gae_lambda=0.8, epochs=20, minibatch_size=256),
    ),
    ("ppo", "lunarlander", "tuned"): dict(
        iterations=61,
        batch_steps=16384,
        num_envs=16,
        gamma=0.999,
        hidden=(64, 64),
        ppo=dict(lr=3e-4, gae_lambda=0.98, epochs=4, minibatch_size=64, entropy_coeff=0.01),
    ),
}


# Session 16: "optuna-4seeds" with 10 trajectories per update instead of 5 (its
# stalled runs take steps at the KL bound without gaining return: a noisy direction).
# Chosen by hand on tuning seeds 1000-1011 from seven variants of "optuna-4seeds"
# (`torchrl-em train --algo cbem --env cartpole --preset optuna-4seeds
# --stop-when-solved --seed S` plus one or two changes): solved 10/12, median 30,384 env
# steps of all 12 (an unsolved seed the slowest), where the preset solved 8/12 (36,912);
# --return-transform rank 9/12 (median 28,128), mu 10 with rank 9/12, --delta 0.007
# 8/12, mu 20 5/12, mu 10 with delta 0.007 4/12, --hyperparameters fitted 4/12
# (benchmarks/results/cartpole-cbem-mu10/tuning; most seeds solved first, then the
# median). The same point was trial 0 of session 13's study
# (benchmarks/results/tuning/cartpole-cbem-beyond: 3 of seeds 1000-1003, identical
# runs). Fixed before any reporting seed ran. Out of sample (seeds 330-359) it is no
# better than "optuna-4seeds": 28/30 against 27/30, first on 16 seeds against 14.
PRESETS[("cbem", "cartpole", "optuna-4seeds-mu10")] = {
    **PRESETS[("cbem", "cartpole", "optuna-4seeds")],
    "mu": 10,
    "capacity": 10,
}
# Table I gives BipedalWalker (81 joint actions) the settings of LunarLander.
PRESETS.update(
    {
        (algo, "bipedalwalker", name): settings
        for (algo, env, name), settings in list(PRESETS.items())
        if (env, name) == ("lunarlander", "paper")
    }
)
# Continuous-action tasks (beyond the paper): each algorithm's LunarLander "paper"
# settings (Table I's delta and lr; LEM shifts the returns, which are negative here too),
# over the env rows of PAPER_SETTINGS above. Not tuned.
PRESETS.update(
    {
        (algo, continuous_env, "paper"): settings
        for continuous_env in (
            "pendulum",
            "lunarlander-continuous",
            "bipedalwalker-continuous",
            "hopper",
            "halfcheetah",
        )
        for (algo, env, name), settings in list(PRESETS.items())
        if (env, name) == ("lunarlander", "paper") and algo != "dqn"  # DQN needs discrete
    }
)
# Beyond the paper, LunarLander at its own T = 1000: "optuna-gae" with PPO-like
# minibatches (16 per epoch, 4 epochs: 64 Adam steps per try at a fifth of the passes)
# and the adaptive lambda start (`adapt_lambda`: lambda sinks to its floor here, i.e. the
# log-compressed target of eq. 23). Chosen by hand (session 6) on tuning seed 1000 from three variants of
# "optuna-gae" at 600k env steps (`--max-steps 1000 --iterations 293 --seed 1000`):
# best 100-episode mean 85 with `--minibatches 16 --epochs 4`, 144 adding
# `--adapt-lambda 3`, 53 (stopped at 446k) adding `--adapt-lr 1.5` as well. Fixed
# before any reporting seed ran. Reporting seeds 0-2 (benchmarks/README.md): 3/3 solved on
# the session-6 machine, 1/3 on the session-7 one, where it solved 2/3 without adapt_lambda.
PRESETS[("lem", "lunarlander", "gae-T1000")] = {
    **PRESETS[("lem", "lunarlander", "optuna-gae")],
    "iterations": 489,
    "max_steps": 1000,
    "lem": {
        **PRESETS[("lem", "lunarlander", "optuna-gae")]["lem"],
        "epochs": 4,
        "minibatches": 16,
        "adapt_lambda": 3.0,
    },
}
# Beyond the paper, LunarLander at T = 1000: "gae-T1000" with gamma 0.999 (session 9's
# best discount) and the rank transform of the per-step advantages (LEMLoss
# return_transform="rank"). Chosen by hand (session 10) on tuning seeds 1000 and 1001 from
# gamma-0.999 variants of "gae-T1000" (`torchrl-em train --algo lem --env lunarlander
# --preset gae-T1000 --gamma 0.999 --return-transform rank --stop-when-solved --seed S`):
# solved both at 210,944 / 215,040 env steps, where the shift transform stalls at 165-198
# and psi="baseline" or lambda_init 1 / 10 (no adapt_lambda) learned more slowly
# (benchmarks/results/lunarlander-beyond/T1000-rank). Fixed before any reporting seed ran.
PRESETS[("lem", "lunarlander", "gae-T1000-rank")] = {
    **PRESETS[("lem", "lunarlander", "gae-T1000")],
    "gamma": 0.999,
    "lem": {**PRESETS[("lem", "lunarlander", "gae-T1000")]["lem"], "return_transform": "rank"},
}
# The same with a repository of 32 episodes (mu = capacity = 32), for wall time: the update
# (critic fit and policy epochs over every stored step) is ~88% of an iteration, and it
# halves. Chosen by hand (session 10) on tuning seeds 1000-1002 (`--preset gae-T1000-rank
# --mu 32 --capacity 32`): solved at 167,936 / 489,472 / 239,616 env steps in 72 / 250 /
# 98 s, two jobs on the 2 cores (seeds 1000/1001 with 64 episodes: 210,944 / 215,040 in
# 200 / 209 s). Other wall-time variants there (--value-epochs 3 or 2, --value-hidden
# 64,64, --batch-steps 4096) did not beat it. Fixed before any reporting seed ran.
PRESETS[("lem", "lunarlander", "gae-T1000-rank-fast")] = {
    **PRESETS[("lem", "lunarlander", "gae-T1000-rank")],
    "mu": 32,
    "capacity": 32,
}
# Beyond the paper, LunarLander at T = 1000: CBEM with the quadrature over 25-step
# segments valued by ranked GAE advantages (CBEMConfig.credit="gae", return_transform
# "rank"), on "optuna"'s Bayesian-quadrature settings and LEM "gae-T1000-rank-fast"'s data
# settings (16 copies, gamma 0.999, a 32-episode repository, its critic's lr and epochs).
# Chosen by hand (session 11) on tuning seeds 1000-1002 (`torchrl-em train --algo cbem
# --env lunarlander --preset optuna --max-steps 1000 --iterations 489 --num-envs 16
# --gamma 0.999 --mu 32 --capacity 32 --credit gae --return-transform rank --gae-lambda
# 0.95 --value-lr 0.0077 --value-epochs 10 --hessian-subsample 4 --delta 1e-3
# --segment-length 25 --stop-when-solved --seed S`): solved at 262,144 / 258,048 /
# 362,496 env steps in 86 / 90 / 150 s, two jobs on the 2 cores. With 50-step segments
# seed 1001 stalled (best mean 64 in 1M steps); delta 3e-3, --value-epochs 5 and
# --gae-lambda 0.98 learned more slowly on seed 1000 or 1001
# (benchmarks/results/lunarlander-beyond/T1000-cbem-segments). Fixed before any
# reporting seed ran.
PRESETS[("cbem", "lunarlander", "gae-T1000-rank")] = {
    **PRESETS[("cbem", "lunarlander", "optuna")],
    "iterations": 489,
    "max_steps": 1000,
    "num_envs": 16,
    "gamma": 0.999,
    "mu": 32,
    "capacity": 32,
    "cbem": {
        **PRESETS[("cbem", "lunarlander", "optuna")]["cbem"],
        "delta": 1e-3,
        "hessian_subsample": 4,
        "credit": "gae",
        "segment_length": 25,
        "return_transform": "rank",
        "gae_lambda": 0.95,
        "value_lr": 0.0077,
        "value_epochs": 10,
    },
}
# The same with a 64x64 critic (instead of the policy's 150x150) and the Gram matrix of
# eq. 9-12 in float32, for wall time: the critic's fit was 38-41% of an iteration. Chosen
# by hand (session 13, AMD EPYC machine) on tuning seeds 1000-1005 (`--preset
# gae-T1000-rank --value-hidden 64,64 --gram-precision float32 --stop-when-solved --seed
# S`, two jobs on the 2 cores): solved all six at 198,656 / 380,928 / 219,136 / 288,768 /
# 714,752 / 317,440 env steps in 153 / 300 / 98 / 120 / 530 / 175 s. "gae-T1000-rank"
# solved all six on session 11's machine, in fewer env steps on four, but its rerun of
# seed 1000 here did not solve, and its update is 1.75x dearer
# (benchmarks/results/lunarlander-beyond/T1000-cbem-segments). Fixed before any reporting
# seed ran, while tuning seed 1006 was still running (unsolved by both, best 193 / 132).
PRESETS[("cbem", "lunarlander", "gae-T1000-rank-fast")] = {
    **PRESETS[("cbem", "lunarlander", "gae-T1000-rank")],
    "cbem": {
        **PRESETS[("cbem", "lunarlander", "gae-T1000-rank")]["cbem"],
        "value_hidden": (64, 64),
        "gram_precision": "float32",
    },
}
# Beyond the paper's settings, LunarLander at T = 1000: TRPO "optuna" (tuned at T = 200)
# with a batch of 8192 steps and mu = capacity = 16 episodes, about one batch of episodes
# of this length (optuna's 40 episodes per 2048-step batch made it train on episodes up to
# ~20 updates old at T = 1000, where it stayed unsolved: best means 79 / 66 / 17 on
# seeds 0-2), and delta 1e-2 (the usual TRPO value). Chosen by hand (session 12) on tuning
# seeds 1000-1002 (`torchrl-em train --algo trpo --env lunarlander --preset optuna
# --max-steps 1000 --iterations 123 --batch-steps 8192 --mu 16 --capacity 16 --delta 0.01
# --stop-when-solved --seed S`): solved seed 1000 at 401,408 env steps, 100-episode means
# of 122 / 188 at 1M on 1001 / 1002. The centred-rank advantages (`--return-transform
# rank`) did worse (663,552 on 1000, 49 best on 1001; with delta 0.0023: 197 / 135 at 1M)
# (benchmarks/results/lunarlander-beyond/T1000-trpo). Fixed before any reporting seed ran.
PRESETS[("trpo", "lunarlander", "T1000")] = {
    **PRESETS[("trpo", "lunarlander", "optuna")],
    "iterations": 123,
    "max_steps": 1000,
    "batch_steps": 8192,
    "mu": 16,
    "capacity": 16,
    "trpo": {**PRESETS[("trpo", "lunarlander", "optuna")]["trpo"], "delta": 0.01},
}
# Beyond the paper, BipedalWalker (81 joint actions, the paper's T = 200): LEM's and CBEM's
# LunarLander recipes (per-step GAE credit with centred ranks, a 32-episode repository,
# b = 2048 on 16 copies, gamma 0.99, 977 iterations = 2M env steps). Chosen by hand on
# tuning seed 1000 only, an in-sample probe, not a study:
# benchmarks/results/bipedalwalker-2M/probe-session10 (LEM, `torchrl-em train --algo lem
# --env bipedalwalker --preset paper --iterations 977 --batch-steps 2048 --num-envs 16
# --mu 32 --capacity 32 --gamma 0.99 --lr 8.7e-4 --delta 0.0034 --epochs 4 --minibatches
# 16 --adapt-lambda 3 --lambda-scale returns --lambda-init 0.048 --credit gae --gae-lambda
# 0.9 --value-lr 7.7e-3 --value-epochs 10 --return-transform rank --seed 1000`: 52.6 at
# 2M) and probe-session12 (CBEM over 25-step segments on "optuna"'s quadrature settings,
# `--delta 3e-3` of 1e-3 / 3e-3 / 1e-2: 40.8 at 2M). Fixed before any reporting seed ran.
_BIPEDAL_RECIPE = dict(
    iterations=977, batch_steps=2048, num_envs=16, mu=32, capacity=32, gamma=0.99
)
PRESETS[("lem", "bipedalwalker", "gae-rank")] = {
    **_BIPEDAL_RECIPE,
    "lem": dict(
        delta=0.0034,
        lr=8.7e-4,
        epochs=4,
        minibatches=16,
        adapt_lambda=3.0,
        lambda_scale="returns",
        lambda_init=0.048,
        return_transform="rank",
        credit="gae",
        gae_lambda=0.9,
        value_lr=0.0077,
        value_epochs=10,
    ),
}
PRESETS[("cbem", "bipedalwalker", "gae-rank")] = {
    **_BIPEDAL_RECIPE,
    "cbem": {
        **PRESETS[("cbem", "lunarlander", "optuna")]["cbem"],
        "delta": 3e-3,
        "hessian_subsample": 4,
        "credit": "gae",
        "segment_length": 25,
        "return_transform": "rank",
        "gae_lambda": 0.9,
        "value_lr": 0.0077,
        "value_epochs": 10,
    },
}
# TRPO is on-policy (capacity = mu, see above): on Pendulum mu is one batch of episodes.
PRESETS[("trpo", "pendulum", "paper")] = dict(mu=20, capacity=20, trpo=dict(delta=1e-3))
for _mujoco in ("hopper", "halfcheetah"):  # b = 8000 holds 8 whole 1000-step episodes
    PRESETS[("trpo", _mujoco, "paper")] = dict(mu=8, capacity=8, trpo=dict(delta=1e-3))
# Beyond the paper, Pendulum-v1: LEM with per-step GAE credit and minibatches. Best trial
# (11) of `torchrl-em tune --algo lem --env pendulum --beyond-paper --trials 30 --budget
# 100000 --seeds 1000,1001 --startup-trials 6 --out
# benchmarks/results/tuning/pendulum-lem-beyond` (stopped at 20 trials: 11 complete, 7
# pruned, 1 interrupted; trials 1, 2, 11 and 16-19 were enqueued by hand: 11 is trial 2
# with b = 800 on 4 copies). It solved both tuning seeds (-200 over 100 episodes) at
# 50,400 / 44,000 env steps. Exactly its best.json.
PRESETS[("lem", "pendulum", "optuna-gae")] = dict(
    iterations=125,
    batch_steps=800,
    num_envs=4,
    gamma=0.9,
    hidden=(64, 64),
    mu=10,
    capacity=10,
    lem=dict(
        delta=0.02,
        lr=0.003,
        epochs=10,
        credit="gae",
        lambda_scale="returns",
        lambda_init=0.048,
        minibatches=16,
        return_transform="shift",
        gae_lambda=0.95,
        value_lr=0.001,
        value_epochs=10,
    ),
)
# rl-baselines3-zoo's PPO hyperparameters (hyperparams/ppo.yml) for the continuous tasks.
# Pendulum-v1 ("Tuned" there): 4 envs x 1024 steps, 10 epochs of 64, lambda 0.95, gamma
# 0.9, lr 1e-3, 1e5 steps; the zoo's gSDE exploration is not available here (plain
# TanhNormal). LunarLanderContinuous: the zoo's LunarLander settings (as above).
PRESETS[("ppo", "pendulum", "tuned")] = dict(
    iterations=49,
    batch_steps=4096,
    num_envs=4,
    gamma=0.9,
    hidden=(64, 64),
    ppo=dict(lr=1e-3, gae_lambda=0.95, epochs=10, minibatch_size=64),
)
PRESETS[("ppo", "lunarlander-continuous", "tuned")] = PRESETS[("ppo", "lunarlander", "tuned")]


def with_section_defaults(stored: dict) -> dict:
    """A stored :meth:`TrainConfig.to_dict` with the algorithm-section fields added since it
    was written filled with their defaults (e.g. ``lem.credit``), so that checkpoints and
    finished runs of earlier versions still compare equal to the same settings today."""
    stored = dict(stored)
    for section, cls in ALGO_CONFIGS.items():
        if isinstance(stored.get(section), dict):
            defaults = dataclasses.asdict(cls())
            stored[section] = {**defaults, **stored[section]}
    return stored


def preset(algo: str, env: str, name: str = "paper", **overrides) -> TrainConfig:
    """The :class:`TrainConfig` of a named preset, with ``overrides`` applied on top.

    ``overrides`` may hold :class:`TrainConfig` fields and, under ``lem=`` / ``cbem=`` /
    ``trpo=`` / ``reinforce=`` / ``dqn=`` / ``ppo=``, dicts of that algorithm's config fields.
    """
    key = (algo, env, name)
    if key not in PRESETS:
        names = sorted(n for a, e, n in PRESETS if (a, e) == (algo, env))
        raise ValueError(f"no preset {name!r} for algo {algo!r} on env {env!r}; known: {names}")
    settings = {**PAPER_SETTINGS[env], **PRESETS[key]}
    for section, cls in ALGO_CONFIGS.items():
        fields = {**settings.pop(section, {}), **overrides.pop(section, {})}
        settings[section] = cls(**fields)
    settings.update(overrides)
    return TrainConfig(env=env, algo=algo, **settings)


#: Per-algorithm config sections of :class:`TrainConfig`.
ALGO_CONFIGS = {
    "lem": LEMConfig,
    "cbem": CBEMConfig,
    "trpo": TRPOConfig,
    "reinforce": ReinforceConfig,
    "dqn": DQNConfig,
    "ppo": PPOConfig,
}


def _setting_text(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, tuple | list):
        return ",".join(str(v) for v in value)
    return str(value)


def preset_changes(algo: str, env: str, name: str) -> dict[str, object]:
    """The settings of preset ``(algo, env, name)`` that differ from ``(algo, env,
    "paper")``; an algorithm setting is named ``algo.field``. Other algorithms' sections
    and the seed are left out."""
    chosen = dataclasses.asdict(preset(algo, env, name))
    base = dataclasses.asdict(preset(algo, env, "paper"))
    changes: dict[str, object] = {}
    for key, value in chosen.items():
        if key in ALGO_CONFIGS:
            if key == algo:
                changes.update(
                    (f"{algo}.{field}", v) for field, v in value.items() if base[algo][field] != v
                )
        elif key not in ("seed", "env", "algo") and base[key] != value:
            changes[key] = value
    return changes


def presets_table(algo: str | None = None, env: str | None = None) -> str:
    """A markdown table of the named presets (optionally of one algorithm and/or env),
    each with the settings it changes from that algorithm's "paper" preset (Table I).
    The study or runs behind each preset are named in its comment in this module."""
    lines = [
        "| algo | env | preset | settings changed from `paper` |",
        "|---|---|---|---|",
    ]
    keys = sorted(
        k for k in PRESETS if (algo is None or k[0] == algo) and (env is None or k[1] == env)
    )
    if not keys:
        raise ValueError(f"no presets for algo {algo!r} on env {env!r}")
    for key in keys:
        changes = preset_changes(*key)
        text = ", ".join(f"{k}={_setting_text(v)}" for k, v in changes.items())
        lines.append(f"| {key[0]} | {key[1]} | {key[2]} | {text or '(Table I)'} |")
    return "\n".join(lines)
