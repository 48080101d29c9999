"""Every setting of torchrl-em, declared once: name, default, one-line doc, range.

One dataclass per algorithm (:class:`LEMConfig`, :class:`CBEMConfig`, :class:`TRPOConfig`
and the baselines') and one for the run (:class:`TrainConfig`: task, budget, batch,
repository, networks). Each field is a :func:`setting`, whose metadata is what every front
derives from:

- ``torchrl-em train``'s flags and their help (:mod:`torchrl_em.cli`),
- the Hydra trainer configs (:mod:`torchrl_em.trainers.configs`, the same fields and
  defaults in TorchRL's ``ConfigStore``),
- the trainers' keyword arguments and the update builders (:mod:`torchrl_em.trainers`),
- the presets (data files validated against these classes, :mod:`torchrl_em.config.presets`)
  and the tuner's search spaces (keyed by these field names).

A field's checks (type, choices, range) run in
:func:`~torchrl_em.config.settings.check_setting`; the few checks that tie two fields
together live in each class's ``check_together()``. Defaults are the paper's Table I where
it has a value; a preset (``paper``, ``default``) sets the rest per task.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from torchrl_em.config.settings import Section, setting, setting_info
from torchrl_em.objectives.lem import PSI_MODES, RETURN_TRANSFORMS
from torchrl_em.optimizers.bayesian_quadrature import GRAM_PRECISIONS, HYPERPARAMETERS, KERNELS
from torchrl_em.optimizers.cbem import CBEM_CREDITS, CBEM_RETURN_TRANSFORMS, ENTROPY_GATES
from torchrl_em.optimizers.lem import LAMBDA_SCALES, ON_FAILURE
from torchrl_em.optimizers.trpo import TRPO_RETURN_TRANSFORMS

__all__ = [
    "ALGO_CONFIGS",
    "CBEMConfig",
    "DQNConfig",
    "LEMConfig",
    "PPOConfig",
    "ReinforceConfig",
    "RUN_SETTINGS",
    "TRPOConfig",
    "TrainConfig",
    "setting_info",
]


def _gae_critic(name: str):
    """A setting of the learned ``V(s)`` behind the beyond-the-paper ``credit="gae"`` of
    LEM and CBEM (the same declaration for both)."""
    declared = {
        "gae_lambda": (0.95, "GAE lambda of credit gae's critic, 0.9 to 1", dict(low=0, high=1)),
        "value_lr": (
            1e-3,
            "Adam learning rate of credit gae's V(s), 1e-4 to 1e-2",
            dict(low=0, low_open=True),
        ),
        "value_epochs": (5, "passes of credit gae's V(s) fit per update, 0 to ~20", dict(low=0)),
        "value_minibatches": (
            16,
            "Adam steps per V(s) pass, each on 1/n of the states, 1 to ~64",
            dict(low=1),
        ),
        "value_max_states": (
            None,
            "states per V(s) pass, drawn afresh (e.g. 4096: a fit's cost then stops growing "
            "with the repository); none: all",
            dict(low=1),
        ),
        "value_hidden": (
            None,
            "widths of credit gae's V(s), e.g. 64,64; none: the policy's hidden",
            dict(low=1),
        ),
        "normalize_values": (
            False,
            "fit credit gae's V(s) to standardised targets, its output layer rescaled as "
            "their mean and std move (PopArt)",
            {},
        ),
    }
    default, doc, bounds = declared[name]
    return setting(default, doc, beyond_paper=True, **bounds)


# --------------------------------------------------------------------------------------
# LEM (Algorithm 2)
# --------------------------------------------------------------------------------------

#: ``LEMConfig.credit`` values (``"gae"`` is ``LEMLoss(credit="advantage")`` + a critic).
LEM_CREDITS = ("trajectory", "reward_to_go", "gae")
OPTIMIZERS = ("adam", "sgd")


@dataclass
class LEMConfig(Section):
    """Settings of the LEM update (Algorithm 2, :class:`torchrl_em.optimizers.LEM`, over
    :class:`torchrl_em.objectives.LEMLoss`). Categorical, Gaussian and TanhNormal actors."""

    delta: float = setting(
        1e-3,
        "bound on the mean state KL per update (eq. 13); Table I 1e-3; worth tuning, 1e-4 to 1e-1",
        low=0,
        low_open=True,
    )
    lr: float = setting(
        1e-3,
        "learning rate alpha of eq. 26; Table I 1e-3; the main knob with Adam, 1e-3 to 3e-2",
        low=0,
        low_open=True,
    )
    optimizer: str = setting(
        "adam",
        "adam (rllab's first-order default) or sgd (eq. 26 literally: learns very slowly)",
        choices=OPTIMIZERS,
    )
    epochs: int = setting(1, "optimizer steps on the LEM loss per lambda try, 1 to ~20", low=1)
    minibatches: int = setting(
        1,
        "optimizer steps per epoch, each on a random 1/n of the samples (1: the paper's full "
        "batch), 1 to ~32",
        low=1,
        beyond_paper=True,
    )
    max_samples: int | None = setting(
        None,
        "with minibatches > 1: samples per epoch, drawn afresh (e.g. 8192: an epoch's cost "
        "then stops growing with the repository); none: all",
        low=2,
        beyond_paper=True,
    )
    adapt_lr: float | None = setting(
        None,
        "factor (e.g. 1.5) of a KL-adaptive learning rate: lr / F after a step over delta, "
        "x F after one below delta/2; none: lr fixed",
        low=1,
        low_open=True,
        beyond_paper=True,
    )
    adapt_lambda: float | None = setting(
        None,
        "carry the lambda search over updates: its start / F after a step below delta/2 "
        "(e.g. 3); none: every search starts at lambda_init (the paper)",
        low=1,
        low_open=True,
        beyond_paper=True,
    )
    max_state_kl: float | None = setting(
        None,
        "also bound every stored state's KL by this (e.g. 10 x delta), not only eq. 13's "
        "mean; none: the mean alone (the paper)",
        low=0,
        low_open=True,
        beyond_paper=True,
    )
    lambda_init: float = setting(
        1.0,
        "first Lagrange multiplier of the search (Algorithm 2), 0.01 to 100",
        low=0,
        low_open=True,
    )
    lambda_factor: float = setting(
        10.0, "growth of lambda between tries (Algorithm 2: x10)", low=1, low_open=True
    )
    max_tries: int = setting(10, "lambda tries per update (Algorithm 2: 10)", low=1)
    on_failure: str = setting(
        "backtrack",
        "when no lambda fits delta: backtrack (shrink the step until the KL meets delta), "
        "reject, or keep_last (the paper; over delta under Adam)",
        choices=ON_FAILURE,
    )
    lambda_scale: str = setting(
        "absolute",
        "absolute (lambda = 1, 10, ..., the paper) or returns (relative to the spread of the "
        "batch's returns)",
        choices=LAMBDA_SCALES,
    )
    return_transform: str | None = setting(
        None,
        "none, shift or minmax (needed for negative returns, eq. 23), or rank (beyond the "
        "paper: ranks in the batch, in [0, 1])",
        choices=(None, *RETURN_TRANSFORMS),
    )
    credit: str = setting(
        "trajectory",
        "trajectory (the paper: each step weighted by its trajectory's return, eq. 24) or, "
        "beyond it, reward_to_go or gae (per-step GAE advantages of a learned V(s))",
        choices=LEM_CREDITS,
    )
    gae_lambda: float = _gae_critic("gae_lambda")
    value_lr: float = _gae_critic("value_lr")
    value_epochs: int = _gae_critic("value_epochs")
    value_minibatches: int = _gae_critic("value_minibatches")
    value_max_states: int | None = _gae_critic("value_max_states")
    value_hidden: tuple[int, ...] | None = _gae_critic("value_hidden")
    normalize_values: bool = _gae_critic("normalize_values")
    entropy_coeff: float = setting(
        0.0,
        "entropy bonus per valid step against eq. 26's modified rewards (0: the paper; e.g. "
        "0.01; negative: a penalty that sharpens the policy)",
        beyond_paper=True,
    )
    psi: str = setting(
        "mean",
        "eq. 25's normaliser: mean (the paper) or, with credit gae, baseline (anchored at the "
        "target of a zero advantage)",
        choices=PSI_MODES,
    )

    def check_together(self) -> None:
        if self.max_samples is not None and self.minibatches == 1:
            raise ValueError(
                "max_samples caps the samples of an epoch's minibatches: it needs "
                "minibatches > 1 (--minibatches 16)"
            )
        if self.psi == "baseline" and self.credit != "gae":
            raise ValueError(
                "psi='baseline' anchors LEM's targets at a zero advantage of the learned "
                f"baseline: it needs credit='gae' (--credit gae), got credit={self.credit!r}"
            )
        if self.credit == "gae" and self.return_transform is None:
            raise ValueError(
                "credit='gae' weights steps by standardised advantages, which are negative "
                "below the mean: set return_transform to 'shift' or 'minmax' "
                "(--return-transform shift)"
            )


# --------------------------------------------------------------------------------------
# The trust-region methods: CBEM (Algorithm 1) and TRPO
# --------------------------------------------------------------------------------------


def _cg_iterations():
    return setting(10, "conjugate-gradient steps for Delta (eq. 16); the paper 10", low=1)


def _cg_damping():
    return setting(1e-3, "damping added to the KL Hessian A in CG, 1e-5 to 1e-1", low=0)


def _backtrack_factor():
    return setting(
        0.8,
        "line-search shrink factor (Algorithm 1: 0.8)",
        low=0,
        high=1,
        low_open=True,
        high_open=True,
    )


def _max_backtracks():
    return setting(15, "line-search tries (Algorithm 1: 15)", low=1)


def _hessian_subsample():
    return setting(
        1,
        "build CG's KL Hessian from every k-th trajectory (1: all, the paper; the bound is "
        "still checked on the whole batch)",
        low=1,
    )


@dataclass
class CBEMConfig(Section):
    """Settings of CBEM (Algorithm 1, :class:`torchrl_em.optimizers.CBEM`): the
    Bayesian-quadrature gradient (eq. 8-12) and the trust-region step (eq. 14-16).
    Categorical, Gaussian and TanhNormal actors."""

    delta: float = setting(
        1e-4,
        "trust-region size on the mean state KL (eq. 15); Table I 1e-4; the main knob, 1e-4 "
        "to 1e-2",
        low=0,
        low_open=True,
    )
    kernel: str = setting(
        "fisher",
        "fisher (eq. 9-12), identity (C = I, the ablation) or fisher+initial_state (plus an "
        "RBF kernel over the first observation)",
        choices=KERNELS,
    )
    hyperparameters: str = setting(
        "fixed",
        "fixed (fisher_damping and noise, the paper) or fitted (by the GP's marginal "
        "likelihood per update)",
        choices=HYPERPARAMETERS,
    )
    fisher_damping: float = setting(
        1.0,
        "damping eps of the sampled Fisher U U^T / mu + eps I (eq. 9-12), relative to "
        "trace(M)/(mu P), 1e-3 to 1e2",
        low=0,
        low_open=True,
    )
    noise: float = setting(
        1.0,
        "sigma of eq. 12 relative to mu, 1e-2 to 1e2 (large: the Monte-Carlo gradient)",
        low=0,
        low_open=True,
    )
    cg_iterations: int = _cg_iterations()
    cg_damping: float = _cg_damping()
    backtrack_factor: float = _backtrack_factor()
    max_backtracks: int = _max_backtracks()
    hessian_subsample: int = _hessian_subsample()
    credit: str = setting(
        "trajectory",
        "trajectory (the paper: the quadrature over whole trajectories) or, beyond it, gae "
        "(over segments valued by GAE advantages of a learned V(s))",
        choices=CBEM_CREDITS,
    )
    segment_length: int = setting(
        50, "steps per segment with credit gae, >= 1", low=1, beyond_paper=True
    )
    return_transform: str | None = setting(
        None,
        "none (the paper) or rank (beyond it: the samples' values replaced by their ranks "
        "in the batch, in [0, 1])",
        choices=CBEM_RETURN_TRANSFORMS,
    )
    gae_lambda: float = _gae_critic("gae_lambda")
    value_lr: float = _gae_critic("value_lr")
    value_epochs: int = _gae_critic("value_epochs")
    value_minibatches: int = _gae_critic("value_minibatches")
    value_max_states: int | None = _gae_critic("value_max_states")
    value_hidden: tuple[int, ...] | None = _gae_critic("value_hidden")
    normalize_values: bool = _gae_critic("normalize_values")
    gram_precision: str = setting(
        "float64",
        "dtype of eq. 9-12's Gram matrix: float64 or float32 (faster with many segments)",
        choices=GRAM_PRECISIONS,
    )
    entropy_bonus: float = setting(
        0.0,
        "weight w of the entropy ascent added to eq. 8's direction (g + w |g|/|h| h); 0: the "
        "paper; under study against entropy collapse, 0 to ~1",
        low=0,
        beyond_paper=True,
    )
    entropy_floor: float | None = setting(
        None,
        "with entropy_bonus: apply it only while the mean policy entropy is below this many "
        "nats; none: always",
        low=0,
        low_open=True,
        beyond_paper=True,
    )
    entropy_gate: str | None = setting(
        None,
        "with entropy_bonus: below_best keeps it off while half the batch shares its best "
        "return; none: no gate",
        choices=ENTROPY_GATES,
        beyond_paper=True,
    )
    entropy_patience: int | None = setting(
        None,
        "with entropy_bonus: apply it only after this many updates without a new best running "
        "mean return; none: always",
        low=1,
        beyond_paper=True,
    )
    max_reuse: int | None = setting(
        None,
        "a trajectory enters at most this many updates (fewer than 2 fresh: the update is "
        "skipped as stale); none: the paper",
        low=1,
        beyond_paper=True,
    )


@dataclass
class TRPOConfig(Section):
    """Settings of the TRPO+GAE baseline (:class:`torchrl_em.optimizers.TRPO`, the same
    trust-region engine as CBEM). On-policy: its presets set ``capacity = mu``."""

    delta: float = setting(
        1e-3,
        "trust-region size on the mean state KL; Table I 1e-3, 1e-3 to 5e-2",
        low=0,
        low_open=True,
    )
    gae_lambda: float = setting(0.97, "GAE lambda (rllab's 0.97), 0.9 to 1", low=0, high=1)
    value_lr: float = setting(
        1e-3, "Adam learning rate of V(s), 1e-4 to 1e-2", low=0, low_open=True
    )
    value_epochs: int = setting(5, "passes of the V(s) fit per iteration, 0 to ~20", low=0)
    value_minibatches: int = setting(
        16, "Adam steps per V(s) pass, each on 1/n of the states, 1 to ~64", low=1
    )
    value_hidden: tuple[int, ...] | None = setting(
        None, "widths of V(s), e.g. 64,64; none: the policy's hidden", low=1
    )
    cg_iterations: int = _cg_iterations()
    cg_damping: float = _cg_damping()
    backtrack_factor: float = _backtrack_factor()
    max_backtracks: int = _max_backtracks()
    hessian_subsample: int = _hessian_subsample()
    return_transform: str | None = setting(
        None,
        "none (standardised advantages) or, beyond standard TRPO, rank (centred ranks)",
        choices=TRPO_RETURN_TRANSFORMS,
    )


# --------------------------------------------------------------------------------------
# Baselines (TorchRL's own losses)
# --------------------------------------------------------------------------------------


@dataclass
class ReinforceConfig(Section):
    """Settings of the REINFORCE baseline (:class:`torchrl_em.baselines.Reinforce`):
    TorchRL's ``ReinforceLoss`` with a value baseline and Monte-Carlo returns."""

    lr: float = setting(
        1e-3,
        "Adam learning rate of the policy; Table I 1e-3, 1e-4 to 1e-2",
        low=0,
        low_open=True,
    )
    value_lr: float = setting(
        1e-3, "Adam learning rate of the baseline V(s), 1e-4 to 1e-2", low=0, low_open=True
    )
    value_steps: int = setting(
        1, "Adam steps on the baseline per iteration (the first shared with the policy's)", low=1
    )
    normalize_advantage: bool = setting(
        True, "standardise G_t - V(s_t) over the batch (rllab VPG's center_adv)"
    )
    max_grad_norm: float | None = setting(
        None, "clip of the policy's gradient norm; none: off", low=0, low_open=True
    )
    value_hidden: tuple[int, ...] | None = setting(
        None, "baseline widths; none: the policy's hidden", low=1
    )


@dataclass
class DQNConfig(Section):
    """Settings of the DQN baseline (:class:`torchrl_em.baselines.DQN`): TorchRL's
    ``DQNLoss``, a hard-updated target network, epsilon-greedy collection."""

    lr: float = setting(
        1e-3, "Adam learning rate; Table I 1e-3, 1e-4 to 3e-3", low=0, low_open=True
    )
    epsilon: float = setting(
        0.1, "exploration rate of the collecting policy; Table I 0.1", low=0, high=1
    )
    buffer_size: int = setting(50_000, "replay capacity in transitions, 1e4 to 1e6", low=1)
    batch_size: int = setting(64, "transitions per gradient step, 32 to 256", low=1)
    gradient_steps: int = setting(
        100, "gradient steps per iteration (100 at b = 800: one per 8 env steps)", low=0
    )
    learning_starts: int = setting(1000, "transitions stored before the first gradient step", low=0)
    target_update_interval: int = setting(
        100, "gradient steps between target-network copies, 50 to 1e4", low=1
    )
    loss_function: str = setting(
        "smooth_l1",
        "smooth_l1 (Huber, the Nature DQN's), l2 or l1",
        choices=("smooth_l1", "l2", "l1"),
    )
    double_dqn: bool = setting(False, "Double DQN's target (off in the paper's baseline)")
    max_grad_norm: float | None = setting(
        10.0, "gradient-norm clip; none: off", low=0, low_open=True
    )


@dataclass
class PPOConfig(Section):
    """Settings of the PPO baseline (:class:`torchrl_em.baselines.PPO`): TorchRL's
    ``ClipPPOLoss`` + ``GAE``, l2 value loss, normalised advantages, explicit entropy
    coefficient (``ClipPPOLoss``'s own defaults differ: smooth-L1 value loss, 0.01 entropy)."""

    lr: float = setting(
        3e-4, "Adam learning rate, 1e-4 to 3e-3; worth tuning", low=0, low_open=True
    )
    anneal_lr: bool = setting(False, "decay lr linearly to 0 over the run (SB3 zoo's lin_)")
    gae_lambda: float = setting(0.95, "GAE lambda, 0.8 to 1; worth tuning", low=0, high=1)
    clip_epsilon: float = setting(
        0.2,
        "clip range of the probability ratio, 0.1 to 0.3",
        low=0,
        high=1,
        low_open=True,
        high_open=True,
    )
    epochs: int = setting(10, "passes over each batch, 3 to 30", low=1)
    minibatch_size: int = setting(64, "steps per Adam step, 32 to batch_steps", low=1)
    critic_coeff: float = setting(0.5, "weight of the value loss", low=0)
    entropy_coeff: float = setting(0.0, "weight of the entropy bonus, 0 to 0.01", low=0)
    max_grad_norm: float | None = setting(
        0.5, "gradient-norm clip; none: off", low=0, low_open=True
    )
    value_hidden: tuple[int, ...] | None = setting(
        None, "value-network widths; none: the policy's hidden", low=1
    )


#: Per-algorithm settings sections of :class:`TrainConfig`, by algorithm name.
ALGO_CONFIGS: dict[str, type] = {
    "lem": LEMConfig,
    "cbem": CBEMConfig,
    "trpo": TRPOConfig,
    "reinforce": ReinforceConfig,
    "dqn": DQNConfig,
    "ppo": PPOConfig,
}


# --------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------


@dataclass
class TrainConfig(Section):
    """One training run: the task, the budget, the batch, the repository, the networks,
    and the chosen algorithm's section (paper section V, Table I).

    ``max_steps=None`` takes the task's episode limit (:data:`torchrl_em.envs.ENVS`).
    Only ``algo``'s section is used; the others keep their defaults.
    """

    env: str = setting("cartpole", "task name (torchrl-em presets lists them)", flag=False)
    algo: str = setting("lem", "algorithm name", choices=tuple(ALGO_CONFIGS), flag=False)
    seed: int = setting(
        0, "seed of torch and the environments", low=0, high=2**32, high_open=True, flag=False
    )
    iterations: int = setting(
        200, "training iterations (Table I: 200 CartPole, 2000 otherwise)", low=1
    )
    batch_steps: int = setting(
        800,
        "b: environment steps collected per iteration (Table I: 800 / 8000)",
        low=1,
        label="batch_steps (b)",
    )
    mu: int = setting(
        20,
        "trajectories per update drawn from the repository (Table I: 20 / 160)",
        low=2,
        label="mu",
    )
    capacity: int | None = setting(None, "repository size in episodes, FIFO; none: mu", low=2)
    min_new_episodes: int = setting(
        0,
        "update only once this many episodes have ended since the last update; 0: after "
        "every batch (Algorithm 1)",
        low=0,
        beyond_paper=True,
    )
    stall_patience: int = setting(
        100,
        "iterations without a gain of 5 in the 100-episode mean, before the run is solved, "
        "after which the run warns of a stall with its measured cause",
        low=2,
    )
    max_steps: int | None = setting(
        None, "T: the episode cap; none: the task's limit", low=1, label="max_steps (T)"
    )
    gamma: float = setting(0.99, "discount of the returns", low=0, high=1, low_open=True)
    hidden: tuple[int, ...] = setting(
        (32, 32),
        "tanh hidden widths of the policy (Table I: 32x32 CartPole, 150x150)",
        low=1,
        label="hidden sizes",
    )
    log_std: str = setting(
        "state_independent",
        "continuous actions: the Gaussian's log-std, state_independent (one learned vector, "
        "rllab's) or state_dependent (a second output of the policy network)",
        choices=("state_independent", "state_dependent"),
        beyond_paper=True,
    )
    init_log_std: float = setting(
        0.0,
        "continuous actions: the initial state-independent log-std (0: sigma 1; SB3 zoo's "
        "MuJoCo PPO -2)",
        low=-20,
        high=2,
        beyond_paper=True,
    )
    action_epsilon: float = setting(
        0.0,
        "discrete actions: the policy mixed with the uniform one, (1 - eps) softmax(z) + "
        "eps / A, so that no action's probability falls below eps / A",
        low=0,
        high=1,
        high_open=True,
        beyond_paper=True,
    )
    action_epsilon_until: float | None = setting(
        None,
        "with action_epsilon: the mixture is lifted for good (eps 0) once the 100-episode "
        "mean return reaches this value; none: never lifted",
        beyond_paper=True,
    )
    num_envs: int = setting(
        8, "environment copies stepped together; must divide batch_steps", low=1
    )
    normalize_observations: bool = setting(
        False,
        "standardise observations by their running mean and std (VecNormalize)",
        beyond_paper=True,
    )
    lem: LEMConfig = field(default_factory=LEMConfig)
    cbem: CBEMConfig = field(default_factory=CBEMConfig)
    trpo: TRPOConfig = field(default_factory=TRPOConfig)
    reinforce: ReinforceConfig = field(default_factory=ReinforceConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)

    def __post_init__(self) -> None:
        for section, cls in ALGO_CONFIGS.items():
            value = getattr(self, section)
            if isinstance(value, dict):
                setattr(self, section, cls(**value))
        if self.max_steps is None:
            from torchrl_em.envs.make import env_spec

            self.max_steps = env_spec(self.env).max_steps
        super().__post_init__()

    @property
    def policy_settings(self) -> dict:
        """The keyword arguments of :func:`torchrl_em.models.make_actor` beyond ``hidden``
        (``action_epsilon`` for discrete actions, the log-std for continuous ones)."""
        return dict(
            log_std=self.log_std,
            init_log_std=self.init_log_std,
            action_epsilon=self.action_epsilon,
        )

    def check_together(self) -> None:
        if self.action_epsilon and self.algo == "dqn":
            raise ValueError(
                "action_epsilon mixes a softmax policy with the uniform one; DQN acts by its "
                "Q-network's argmax with its own epsilon-greedy exploration (dqn.* settings)"
            )
        if self.action_epsilon_until is not None and not self.action_epsilon:
            raise ValueError(
                "action_epsilon_until lifts the uniform mixture of action_epsilon, which is "
                "0: set action_epsilon > 0, or leave action_epsilon_until unset"
            )
        if self.batch_steps % self.num_envs:
            raise ValueError(
                f"num_envs ({self.num_envs}) must divide batch_steps ({self.batch_steps})"
            )
        if self.capacity is not None and self.capacity < self.mu:
            raise ValueError(
                f"mu ({self.mu}) is larger than the repository capacity ({self.capacity})"
            )
        if self.min_new_episodes > self.repository_capacity:
            raise ValueError(
                f"min_new_episodes ({self.min_new_episodes}) is larger than the repository "
                f"capacity ({self.repository_capacity}): no update would ever run"
            )

    def validate(self) -> None:
        super().validate()
        self.algo_config.validate()

    @property
    def algo_config(self):
        """The settings section of ``algo`` (``lem``, ``cbem``, ``trpo``, ``ppo``, ...)."""
        return getattr(self, self.algo)

    @property
    def repository_capacity(self) -> int:
        return self.mu if self.capacity is None else self.capacity

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


#: :class:`TrainConfig` fields common to every algorithm that are ``torchrl-em train``
#: flags of the same name (``--batch-steps`` for ``batch_steps``).
RUN_SETTINGS = tuple(name for name, info in setting_info(TrainConfig).items() if info.flag)
