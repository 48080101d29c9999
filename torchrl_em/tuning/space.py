"""Search spaces of ``torchrl-em tune``: one per algorithm, scaled per environment.

A space turns an Optuna trial into overrides of :func:`torchrl_em.config.presets.preset`,
keyed by the field names of :mod:`torchrl_em.config.schema`, so the best trial becomes a
presets-file entry (``best.json``'s ``preset_entry``). By default only the paper's
settings are searched; ``beyond_paper=True`` (``torchrl-em tune --beyond-paper``) adds
the named extensions (LEM's per-step ``credit``, its critic, ``lambda_scale``; CBEM's
segments valued by GAE and its rank transform; TRPO's rank transform), so a preset that
uses them says so.

Shared by every algorithm: the batch ``b`` (``batch_steps``), the environment copies
(``num_envs``, dividing ``b``), the discount ``gamma`` and the hidden widths. LEM and
CBEM add the repository (``mu`` trajectories per update, ``capacity`` as a multiple of
``mu``) and their KL bound ``delta`` (eq. 13 / 15); LEM its Adam step ``lr`` (eq. 26) and
``epochs``; CBEM the Fisher damping ``eps`` (eq. 9-12), the noise ``sigma`` (eq. 12) and
the Hessian subsample of CG (eq. 16). TRPO and PPO are searched the same way, so the
baselines get the same tuning effort.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

#: Discounts searched unless an environment's :class:`Scale` says otherwise.
GAMMAS = (0.95, 0.98, 0.99, 0.995, 0.999, 1.0)


#: Per-environment choices of the shared settings (multiples of every ``num_envs``).
@dataclass(frozen=True)
class Scale:
    """Ranges of the shared settings for one environment."""

    batch_steps: tuple[int, ...]
    num_envs: tuple[int, ...]
    mu: tuple[int, ...]
    hidden: tuple[str, ...]
    #: ``mu`` for LEM's per-step credits (``--beyond-paper``): every state of every
    #: trajectory is a sample there, so fewer, recent episodes suffice.
    mu_per_step: tuple[int, ...] = (10, 20, 40)
    #: discounts searched
    gammas: tuple[float, ...] = GAMMAS


SCALES: dict[str, Scale] = {
    "cartpole": Scale(
        batch_steps=(96, 192, 384, 800),
        num_envs=(4, 8, 16),
        mu=(5, 10, 20, 40),
        hidden=("32x32", "64x64"),
    ),
    "lunarlander": Scale(
        batch_steps=(2048, 4096, 8192, 16384),
        num_envs=(16, 32, 64),
        mu=(40, 80, 160, 320),
        hidden=("64x64", "150x150"),
        mu_per_step=(16, 32, 64),
    ),
}
# LunarLander's scale for its T = 200 version, BipedalWalker and the continuous twins;
# Pendulum's 200-step episodes like CartPole's; MuJoCo's 1000-step episodes, few per batch.
for _task in (
    "lunarlander-t200",
    "bipedalwalker-t200",
    "lunarlander-continuous",
    "lunarlander-continuous-t200",
    "bipedalwalker-continuous",
    "bipedalwalker-continuous-t200",
):
    SCALES[_task] = SCALES["lunarlander"]
# Pendulum's reward is dense and a swing-up pays off within ~20 steps: short horizons
# (rl-baselines3-zoo's tuned PPO and SAC use gamma 0.9 to 0.98).
SCALES["pendulum"] = Scale(
    batch_steps=(800, 2000, 4000),
    num_envs=(4, 10, 20),
    mu=(10, 20, 40),
    hidden=("32x32", "64x64"),
    gammas=(0.9, 0.95, 0.98, 0.99),
)
SCALES["hopper"] = SCALES["halfcheetah"] = Scale(
    batch_steps=(2048, 4096, 8192),
    num_envs=(4, 8, 16),
    mu=(4, 8, 16),
    hidden=("64x64", "150x150"),
    mu_per_step=(4, 8, 16),
)


def hidden_sizes(text: str) -> tuple[int, ...]:
    """``"64x64"`` -> ``(64, 64)`` (Optuna's categorical values must be plain scalars)."""
    return tuple(int(h) for h in text.split("x"))


def _shared(trial, env: str, *, repository: bool, per_step: bool = False) -> dict:
    scale = SCALES[env]
    settings = dict(
        batch_steps=trial.suggest_categorical("batch_steps", scale.batch_steps),
        num_envs=trial.suggest_categorical("num_envs", scale.num_envs),
        gamma=trial.suggest_categorical("gamma", scale.gammas),
        hidden=hidden_sizes(trial.suggest_categorical("hidden", scale.hidden)),
    )
    if repository:
        mu = trial.suggest_categorical("mu", scale.mu_per_step if per_step else scale.mu)
        factor = trial.suggest_categorical("capacity_factor", (1, 2, 4))
        settings.update(mu=mu, capacity=mu * factor)
    return settings


def lem_space(trial, env: str, beyond_paper: bool = False) -> dict:
    """LEM (Algorithm 2): ``delta`` (eq. 13), Adam's ``lr`` on eq. 24-26, ``epochs``.
    Beyond the paper: per-step ``credit`` (reward-to-go, or GAE with its critic's
    ``gae_lambda``, ``value_lr``, ``value_epochs``), ``lambda_scale``, ``lambda_init`` (the
    M-step's target, eq. 23, grows as lambda shrinks), ``minibatches`` per epoch and up to
    30 epochs."""
    settings = _shared(trial, env, repository=True, per_step=beyond_paper)
    lem = dict(
        delta=trial.suggest_float("delta", 1e-4, 1e-1, log=True),
        lr=trial.suggest_float("lr", 1e-4, 3e-2, log=True),
        epochs=trial.suggest_int("epochs", 1, 30 if beyond_paper else 10),
    )
    if beyond_paper:
        credit = trial.suggest_categorical("credit", ("trajectory", "reward_to_go", "gae"))
        lem.update(
            credit=credit,
            lambda_scale=trial.suggest_categorical("lambda_scale", ("absolute", "returns")),
            lambda_init=trial.suggest_float("lambda_init", 1e-3, 1e2, log=True),
        )
        # Trials of studies from before this parameter lack it (= 1, the full batch).
        lem["minibatches"] = trial.suggest_categorical("minibatches", (1, 4, 16))
        if credit != "trajectory":  # per-step credits (advantages) are signed
            lem["return_transform"] = "shift"
        if credit == "gae":
            lem.update(
                gae_lambda=trial.suggest_categorical("gae_lambda", (0.9, 0.95, 0.98, 0.99)),
                value_lr=trial.suggest_float("value_lr", 1e-4, 1e-2, log=True),
                value_epochs=trial.suggest_int("value_epochs", 1, 10),
            )
    settings["lem"] = lem
    return settings


def cbem_space(trial, env: str, beyond_paper: bool = False) -> dict:
    """CBEM (Algorithm 1): ``delta`` (eq. 15), damping ``eps`` and noise ``sigma`` of the
    Bayesian gradient (eq. 9-12), the KL-Hessian subsample of CG (eq. 16). Beyond the
    paper: ``credit="gae"`` (the quadrature over segments valued by GAE advantages, with
    ``segment_length`` and the critic's ``gae_lambda``, ``value_lr``, ``value_epochs``)
    and the rank ``return_transform``."""
    settings = _shared(trial, env, repository=True, per_step=beyond_paper)
    cbem = dict(
        delta=trial.suggest_float("delta", 1e-4, 3e-2, log=True),
        fisher_damping=trial.suggest_float("fisher_damping", 1e-3, 1e2, log=True),
        noise=trial.suggest_float("noise", 1e-2, 1e2, log=True),
        hessian_subsample=trial.suggest_categorical("hessian_subsample", (1, 2, 5)),
    )
    if beyond_paper:
        credit = trial.suggest_categorical("credit", ("trajectory", "gae"))
        cbem.update(
            credit=credit,
            return_transform=trial.suggest_categorical("return_transform", (None, "rank")),
        )
        if credit == "gae":
            cbem.update(
                segment_length=trial.suggest_categorical("segment_length", (10, 25, 50, 100)),
                gae_lambda=trial.suggest_categorical("gae_lambda", (0.9, 0.95, 0.98, 0.99)),
                value_lr=trial.suggest_float("value_lr", 1e-4, 1e-2, log=True),
                value_epochs=trial.suggest_int("value_epochs", 1, 10),
            )
    settings["cbem"] = cbem
    return settings


def trpo_space(trial, env: str, beyond_paper: bool = False) -> dict:
    """TRPO+GAE: ``delta``, GAE's lambda and the value network's fit. On-policy, so the
    repository holds exactly the ``mu`` episodes of an update (capacity = mu).
    ``beyond_paper`` adds ``return_transform`` (``None`` or ``"rank"``, centred ranks of
    the advantages)."""
    settings = _shared(trial, env, repository=False)
    mu = trial.suggest_categorical("mu", SCALES[env].mu)
    settings.update(mu=mu, capacity=mu)
    settings["trpo"] = dict(
        delta=trial.suggest_float("delta", 1e-3, 5e-2, log=True),
        gae_lambda=trial.suggest_categorical("gae_lambda", (0.9, 0.95, 0.97, 0.99, 1.0)),
        value_lr=trial.suggest_float("value_lr", 1e-4, 1e-2, log=True),
        value_epochs=trial.suggest_int("value_epochs", 1, 20),
    )
    if beyond_paper:
        settings["trpo"]["return_transform"] = trial.suggest_categorical(
            "return_transform", (None, "rank")
        )
    return settings


def ppo_space(trial, env: str, beyond_paper: bool = False) -> dict:
    """PPO (TorchRL's ``ClipPPOLoss`` + GAE), rl-baselines3-zoo's ranges."""
    settings = _shared(trial, env, repository=False)
    settings["ppo"] = dict(
        lr=trial.suggest_float("lr", 1e-4, 3e-3, log=True),
        anneal_lr=trial.suggest_categorical("anneal_lr", (False, True)),
        gae_lambda=trial.suggest_categorical("gae_lambda", (0.8, 0.9, 0.95, 0.98, 1.0)),
        clip_epsilon=trial.suggest_categorical("clip_epsilon", (0.1, 0.2, 0.3)),
        epochs=trial.suggest_int("epochs", 3, 20),
        minibatch_size=trial.suggest_categorical("minibatch_size", (64, 128, 256)),
        entropy_coeff=trial.suggest_categorical("entropy_coeff", (0.0, 1e-3, 1e-2)),
    )
    return settings


#: ``algo -> space(trial, env) -> preset overrides``.
SPACES: dict[str, Callable] = {
    "lem": lem_space,
    "cbem": cbem_space,
    "trpo": trpo_space,
    "ppo": ppo_space,
}


def suggest(trial, algo: str, env: str, *, beyond_paper: bool = False) -> dict:
    """Preset overrides for ``algo`` on ``env`` drawn from its space (with the named
    extensions beyond the paper when ``beyond_paper``; PPO has none)."""
    if algo not in SPACES:
        raise ValueError(f"no search space for algo {algo!r}; choose one of {sorted(SPACES)}")
    if env not in SCALES:
        raise ValueError(f"no search space for env {env!r}; choose one of {sorted(SCALES)}")
    return SPACES[algo](trial, env, beyond_paper)
