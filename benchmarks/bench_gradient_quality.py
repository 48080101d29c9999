"""How close is each trajectory-level policy-gradient estimate to the true gradient?

For each (environment, policy) row: draw ``batches`` independent batches of ``mu`` whole
trajectories (T = 200; Table I's mu, 20 and 160, or ``--mu-lunarlander``: the published
table used 40 there, see benchmarks/README.md) and a reference set of ``reference`` more
trajectories (>= 100x a batch), all with the same fixed policy. The reference gradient is
the Monte-Carlo gradient of the expected discounted return (gamma = 0.99, eq. 1) with a
mean baseline over the whole reference set. Each estimator's gradient on each batch is
compared to it by cosine; the table prints the mean cosine (and its standard error) over
the batches:

* ``mc``: Monte Carlo with a mean baseline, ``g = U^T Y`` (``C = I``, eq. 27's gradient);
* ``bq-fixed``: eq. 8-12 at the old fixed settings (``eps = trace(M)/(mu P)``,
  ``sigma = mu``);
* ``bq-fitted``: eq. 8-12 with ``c``, ``sigma`` and ``eps`` fitted per batch by the GP's
  marginal likelihood (:func:`torchrl_em.optimizers.fit_bq_hyperparameters`);
* ``bq-fitted-cs``: the same with ``eps`` held at its fixed value (only ``c``, ``sigma``);
* ``bq-s0``: the extension, ``bq-fitted`` plus an RBF kernel over the initial observation
  (a control variate: its quadrature weight against the score is 0).
* ``mc-rtg`` (not a trajectory-level estimator, for scale): per-step Monte Carlo with
  rewards-to-go, ``sum_{i,t} grad log pi(a_t|s_t) (G_t - b_t)`` with ``G_t =
  sum_{t' >= t} gamma^t' r_t'`` and ``b_t`` the batch mean of ``G_t``: what exploiting
  causality (which a GP over whole-trajectory returns cannot) is worth.

``natural`` rows (CartPole only, ``P`` = 1282) compare the natural directions
``(A + 1e-3 I)^-1 g`` instead, ``A`` the Hessian of the mean state KL (eq. 13-14) on
20,000 reference states and 1e-3 CBEM's CG damping, because CBEM steps along
``A^-1 g``, not ``g``.

Policies: ``random`` (a freshly initialised Table I network) and ``trained`` (a few
iterations of a preset, saved to ``benchmarks/_work/``).

    python benchmarks/bench_gradient_quality.py --mu-lunarlander 40
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from torchrl_em import preset, train
from torchrl_em.data.episodes import MASK_KEY
from torchrl_em.envs.make import env_spec, make_env
from torchrl_em.functional.policy import policy_distribution
from torchrl_em.functional.returns import discounted_returns
from torchrl_em.models import make_categorical_actor
from torchrl_em.optimizers.bayesian_quadrature import bayesian_quadrature, trajectory_scores

WORK = Path("benchmarks/_work")
GAMMA = 0.99
T = 200
#: (env, stage) -> (algo, preset, overrides) used to make a partly trained policy.
TRAINING = {
    ("cartpole", "early"): ("cbem", "tuned", dict(iterations=12)),
    ("cartpole", "mid"): ("cbem", "tuned", dict(iterations=24)),
    ("lunarlander", "trained"): ("trpo", "paper", dict(iterations=15)),
}
MU = {"cartpole": 20, "lunarlander": 160}
HIDDEN = {"cartpole": (32, 32), "lunarlander": (150, 150)}


def make_policy(env: str, stage: str, seed: int = 0):
    """A Table I actor: fresh (``random``) or trained a little (``trained``), cached."""
    probe = make_env(env, num_envs=1)
    torch.manual_seed(seed)
    actor = make_categorical_actor(probe, HIDDEN[env])
    probe.close()
    if stage == "random":
        return actor
    path = WORK / f"gq_{env}_{stage}.pt"
    if not path.exists():
        algo, name, overrides = TRAINING[(env, stage)]
        result = train(preset(algo, env, name, seed=seed, **overrides), progress=False)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(result.actor.state_dict(), path)
        print(f"trained {env}/{stage} with {algo}-{name}: last mean return "
              f"{result.rows[-1]['mean_return']:.1f}", flush=True)
    actor.load_state_dict(torch.load(path))
    return actor


@torch.no_grad()
def rollouts(env: str, actor, n: int, seed: int, chunk: int = 500) -> TensorDict:
    """``n`` whole trajectories ``[n, T]`` (each vector-env copy runs exactly one episode,
    so no length bias), with ``observation``, ``action``, reward and mask."""
    gym_id = env_spec(env).gym_id
    parts = []
    for start in range(0, n, chunk):
        k = min(chunk, n - start)
        venv = gym.vector.SyncVectorEnv(
            [lambda: gym.make(gym_id, max_episode_steps=T)] * k,
            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
        )
        obs, _ = venv.reset(seed=seed + start)
        obs_dim = obs.shape[-1]
        observation = torch.zeros(k, T, obs_dim)
        action = torch.zeros(k, T, dtype=torch.long)
        reward = torch.zeros(k, T)
        mask = torch.zeros(k, T, dtype=torch.bool)
        alive = np.ones(k, dtype=bool)
        for t in range(T):
            o = torch.as_tensor(obs, dtype=torch.float32)
            dist = policy_distribution(actor, TensorDict({"observation": o}, batch_size=[k]))
            a = dist.sample()
            obs, r, term, trunc, _ = venv.step(a.numpy())
            live = torch.as_tensor(alive)
            observation[:, t] = o
            action[:, t] = a
            reward[:, t] = torch.as_tensor(r, dtype=torch.float32) * live
            mask[:, t] = live
            alive &= ~(term | trunc)
            if not alive.any():
                break
        venv.close()
        parts.append(
            TensorDict(
                {"observation": observation, "action": action, ("next", "reward"): reward,
                 MASK_KEY: mask},
                batch_size=[k, T],
            )
        )
    return torch.cat(parts, 0)


def _to_double(td: TensorDict) -> TensorDict:
    return td.apply(lambda x: x.double() if x.is_floating_point() else x)


def returns_of(td: TensorDict) -> torch.Tensor:
    return discounted_returns(td["next", "reward"], td[MASK_KEY], GAMMA)


def reference_gradient(actor, td: TensorDict, chunk: int) -> torch.Tensor:
    """MC gradient with the mean baseline of all of ``td``: ``sum_i u_i (R_i - mean R)``."""
    R = returns_of(td).double()
    R = R - R.mean()
    g = None
    for start in range(0, td.shape[0], chunk):
        U = trajectory_scores(actor, td[start : start + chunk]).double()
        part = U.T @ R[start : start + chunk]
        g = part if g is None else g + part
    return g / td.shape[0]


def reward_to_go_gradient(actor, td: TensorDict) -> torch.Tensor:
    """``mc-rtg``: one backward pass of ``sum_{i,t} log pi(a_t|s_t) (G_t - b_t)``."""
    mask = td[MASK_KEY]
    reward = td["next", "reward"] * mask
    T_ = reward.shape[1]
    discount = GAMMA ** torch.arange(T_, dtype=reward.dtype)
    G = (reward * discount).flip(-1).cumsum(-1).flip(-1)  # [mu, T], discounted from 0
    alive = mask.double()
    b = (G * alive).sum(0) / alive.sum(0).clamp_min(1)  # [T]
    weight = ((G - b) * alive).detach()
    params = [p for p in actor.parameters() if p.requires_grad]
    log_prob = policy_distribution(actor, td).log_prob(td["action"])  # [mu, T]
    loss = (torch.where(mask, log_prob, torch.zeros_like(log_prob)) * weight).sum()
    return torch.cat([g.reshape(-1) for g in torch.autograd.grad(loss, params)])


def state_kl_hessian(actor, td: TensorDict, states: int = 20_000, seed: int = 0):
    """``A = mean_s J_s^T (diag p - p p^T) J_s`` (the Hessian of eq. 13's mean state KL at
    ``theta' = theta``) over up to ``states`` valid states of ``td``, ``[P, P]``."""
    obs = td["observation"][td[MASK_KEY]]
    g = torch.Generator().manual_seed(seed)
    obs = obs[torch.randperm(obs.shape[0], generator=g)[:states]]
    named = [(n, p) for n, p in actor.named_parameters() if p.requires_grad]
    params = {n: p.detach() for n, p in named}

    def logits(p, o):
        td_o = TensorDict({"observation": o[None]}, batch_size=[1])
        return torch.func.functional_call(actor, p, (td_o,))["logits"][0]

    P = sum(p.numel() for _, p in named)
    A = torch.zeros(P, P, dtype=torch.float64)
    for start in range(0, obs.shape[0], 500):
        o = obs[start : start + 500]
        jac = torch.func.vmap(torch.func.jacrev(logits), in_dims=(None, 0))(params, o)
        J = torch.cat([jac[n].reshape(o.shape[0], -1, p.numel()) for n, p in named], -1)
        with torch.no_grad():
            probs = torch.softmax(
                actor(TensorDict({"observation": o}, batch_size=[o.shape[0]]))["logits"], -1
            )
        W = torch.diag_embed(probs) - probs[:, :, None] * probs[:, None, :]  # [n, a, a]
        A += torch.einsum("nap,nab,nbq->pq", J, W, J)
    return A / obs.shape[0]


def fitted_noise_only(U: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    """``bq-fitted-cs``: fit ``c`` and ``sigma`` with ``eps`` at its fixed value (1 unit)."""
    from torchrl_em.optimizers.bayesian_quadrature import (
        fisher_kernel_eigenvalues,
        fit_bq_hyperparameters,
    )

    mu, P = U.shape
    R = R.double()
    M = U @ U.T
    unit = torch.trace(M) / (mu * P)
    m, V = torch.linalg.eigh(M)
    m = m.clamp_min(0)
    fit = fit_bq_hyperparameters(m, V, R, unit_damping=unit, fit_damping=False)
    k = fisher_kernel_eigenvalues(m, unit)
    Y = R - R.mean()
    return U.T @ (V @ ((V.T @ Y) / (k + fit["relative_noise"] * mu)))


ESTIMATORS = ("mc", "bq-fixed", "bq-fitted-cs", "bq-fitted", "bq-s0", "mc-rtg")


def estimates(U: torch.Tensor, R: torch.Tensor, s0: torch.Tensor) -> tuple[dict, dict]:
    """Each estimator's gradient on one batch, and the fitted hyperparameters."""
    Y = R.double() - R.double().mean()
    fitted = bayesian_quadrature(U, R, hyperparameters="fitted")
    ext = bayesian_quadrature(
        U, R, hyperparameters="fitted", kernel="fisher+initial_state", initial_observation=s0
    )
    grads = {
        "mc": U.T @ Y,
        "bq-fixed": bayesian_quadrature(U, R).gradient,
        "bq-fitted-cs": fitted_noise_only(U, R),
        "bq-fitted": fitted.gradient,
        "bq-s0": ext.gradient,
    }
    info = {
        "relative_noise": fitted.relative_noise.item(),
        "fisher_damping": fitted.fisher_damping.item(),
        "weight_spread": fitted.weight_spread.item(),
        "fixed_weight_spread": bayesian_quadrature(U, R).weight_spread.item(),
        "state_scale": ext.state_scale.item(),
    }
    return grads, info


def run_row(
    env: str, stage: str, batches: int, reference: int, seed: int, natural_directions: bool
) -> dict:
    mu = MU[env]
    actor = make_policy(env, stage)
    t0 = time.perf_counter()
    ref_td = _to_double(rollouts(env, actor, reference, seed=10_000_000 + seed))
    batch_td = _to_double(rollouts(env, actor, batches * mu, seed=seed))
    actor = actor.double()
    t1 = time.perf_counter()
    g_ref = reference_gradient(actor, ref_td, chunk=mu)
    t2 = time.perf_counter()
    natural = None
    if natural_directions:
        A = state_kl_hessian(actor, ref_td)
        A += 1e-3 * torch.eye(A.shape[0], dtype=A.dtype)  # CBEM's CG damping
        chol = torch.linalg.cholesky(A)

        def natural(g):
            return torch.cholesky_solve(g[:, None], chol)[:, 0]

        n_ref = natural(g_ref)
        cos_nat = {name: [] for name in ESTIMATORS}
    t3 = time.perf_counter()
    cos = {name: [] for name in ESTIMATORS}
    infos = []
    for b in range(batches):
        td = batch_td[b * mu : (b + 1) * mu]
        U = trajectory_scores(actor, td).double()  # [mu, P]
        grads, info = estimates(U, returns_of(td).double(), td["observation"][:, 0])
        grads["mc-rtg"] = reward_to_go_gradient(actor, td)
        infos.append(info)
        for name, g in grads.items():
            cos[name].append(torch.nn.functional.cosine_similarity(g, g_ref, dim=0).item())
            if natural is not None:
                cos_nat[name].append(
                    torch.nn.functional.cosine_similarity(natural(g), n_ref, dim=0).item()
                )
    t4 = time.perf_counter()
    ref_R = returns_of(ref_td)
    lengths = ref_td[MASK_KEY].sum(-1).double()
    row = {
        "env": env,
        "stage": stage,
        "mu": mu,
        "batches": batches,
        "reference": reference,
        "P": sum(p.numel() for p in actor.parameters()),
        "mean_return": ref_R.mean().item(),
        "mean_length": lengths.mean().item(),
        "cos": {k: float(np.mean(v)) for k, v in cos.items()},
        "cos_se": {k: float(np.std(v) / math.sqrt(len(v))) for k, v in cos.items()},
        "diff_vs_mc": {
            k: float(np.mean(np.array(v) - np.array(cos["mc"]))) for k, v in cos.items()
        },
        "diff_vs_mc_se": {
            k: float(np.std(np.array(v) - np.array(cos["mc"])) / math.sqrt(len(v)))
            for k, v in cos.items()
        },
        "fit_median": {k: float(np.median([i[k] for i in infos])) for k in infos[0]},
        "seconds": {"rollouts": t1 - t0, "reference": t2 - t1, "natural": t3 - t2,
                    "batches": t4 - t3},
    }
    if natural is not None:
        row["cos_natural"] = {k: float(np.mean(v)) for k, v in cos_nat.items()}
        row["cos_natural_se"] = {
            k: float(np.std(v) / math.sqrt(len(v))) for k, v in cos_nat.items()
        }
    return row


def print_table(rows: list[dict]) -> None:
    head = "| env | policy | mean R (disc.) | mu | batches | ref. traj. | " + " | ".join(ESTIMATORS)
    print(head + " | fitted - mc | s0 - mc | fitted sigma/(c mu) | fitted eps "
          "| C spread fixed / fitted |")
    print("|" + "---|" * (len(ESTIMATORS) + 11))
    for r in rows:
        cells = [f"{r['cos'][k]:.3f} ± {r['cos_se'][k]:.3f}" for k in ESTIMATORS]
        f = r["fit_median"]
        print(
            f"| {r['env']} | {r['stage']} | {r['mean_return']:.1f} | {r['mu']} | {r['batches']} "
            f"| {r['reference']} | " + " | ".join(cells)
            + f" | {r['diff_vs_mc']['bq-fitted']:+.3f} ± {r['diff_vs_mc_se']['bq-fitted']:.3f}"
            + f" | {r['diff_vs_mc']['bq-s0']:+.3f} ± {r['diff_vs_mc_se']['bq-s0']:.3f}"
            + f" | {f['relative_noise']:.3g} | {f['fisher_damping']:.3g}"
            + f" | {f['fixed_weight_spread']:.2f} / {f['weight_spread']:.3g} |"
        )
    natural = [r for r in rows if "cos_natural" in r]
    if natural:
        print("\nNatural directions (A + 1e-3 I)^-1 g, A the state-KL Hessian of 20,000 "
              "reference states:")
        print("| env | policy | " + " | ".join(ESTIMATORS) + " |")
        print("|" + "---|" * (len(ESTIMATORS) + 2))
        for r in natural:
            cells = [f"{r['cos_natural'][k]:.3f} ± {r['cos_natural_se'][k]:.3f}"
                     for k in ESTIMATORS]
            print(f"| {r['env']} | {r['stage']} | " + " | ".join(cells) + " |")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rows", default="cartpole:random,cartpole:early,cartpole:mid,"
                        "lunarlander:random,lunarlander:trained")
    parser.add_argument("--batches", type=int, default=50)
    parser.add_argument("--reference-factor", type=int, default=100,
                        help="reference trajectories = factor x mu (>= 100)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--mu-lunarlander", type=int, default=MU["lunarlander"],
                        help="LunarLander batch size (Table I: 160; smaller is cheaper)")
    parser.add_argument("--results", default=str(WORK / "gradient_quality.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    MU["lunarlander"] = args.mu_lunarlander
    path = Path(args.results)
    done = json.loads(path.read_text()) if path.exists() else {}
    rows = []
    for item in args.rows.split(","):
        env, stage = item.split(":")
        key = f"v2:{env}:{stage}:{MU[env]}:{args.batches}:{args.reference_factor}:{args.seed}"
        if key not in done:
            done[key] = run_row(env, stage, args.batches, args.reference_factor * MU[env],
                                args.seed, natural_directions=env == "cartpole")
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(done, indent=2))
            print(json.dumps(done[key]), flush=True)
        rows.append(done[key])
    print_table(rows)


if __name__ == "__main__":
    main()
