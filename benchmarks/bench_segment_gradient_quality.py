"""Gradient quality over segments: is CBEM's Bayesian gradient closer to the true one than
Monte Carlo at the LunarLander T = 1000 preset?

``bench_gradient_quality.py`` measures whole-trajectory estimators at T = 200. CBEM's
solving preset ``("cbem", "lunarlander", "gae-T1000-rank-fast")`` (beyond the paper)
integrates instead over 25-step segments valued by the ranks of GAE advantages
(:meth:`CBEM.quadrature_samples`), and there the Bayesian run solved first on 8 of 10
reporting seeds. This script asks whether its gradient is the better estimate:

1. train the preset for ``--iterations`` on a tuning seed (1000) and keep its policy and
   critic (from the run's checkpoint, ``benchmarks/_work/``);
2. collect whole episodes with that fixed policy (TorchRL's collector and the library's
   episode assembler, as in training) and cut them into ``--batches`` batches of the
   preset's mu = 32 episodes, plus a reference pool of ``--reference`` more episodes;
3. on every batch, with the batch's own segment values, the gradient of

   * ``mc``: Monte Carlo, ``g = U^T Y`` (``kernel="identity"``, the ablation run);
   * ``bq``: eq. 8-12 at the preset's fixed settings (damping 4.894, noise 2.764);
   * ``bq-fitted``: eq. 8-12 with the GP hyperparameters fitted per batch;

   and its cosine to the reference: Monte Carlo over the whole pool's segments (values
   ranked over the pool), which both estimators approach as the batch grows.

Prints, per policy stage, the mean cosine of each estimator (and its standard error over
batches) and its paired difference from ``mc`` with the number of batches where it is
closer, for the gradient ``g`` and for the direction CBEM steps along, ``A^-1 g`` by its
10 CG iterations with one curvature ``A`` shared by every estimator (the Hessian of the
mean state KL on ``--curvature-episodes`` pool episodes; the ``P x P`` matrix, P =
24,604, is never formed). ``U`` is float32 as in training.

    python benchmarks/bench_segment_gradient_quality.py --iterations 60,120,180
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import time
from pathlib import Path

import torch

from torchrl_em import preset, train
from torchrl_em.data.episodes import MASK_KEY, EpisodeAssembler
from torchrl_em.data.validate import validate_trajectories
from torchrl_em.envs.make import make_env
from torchrl_em.functional.policy import detached_distribution, policy_distribution
from torchrl_em.optimizers.bayesian_quadrature import bayesian_quadrature, trajectory_scores
from torchrl_em.optimizers.trust_region import PolicyStateKL, conjugate_gradient
from torchrl_em.trainers.collection import make_collector
from torchrl_em.training.algorithms import build_algorithm
from torchrl_em.training.checkpoint import load_checkpoint
from torchrl_em.training.run_dir import CHECKPOINT_FILE

WORK = Path("benchmarks/_work")
PRESET = ("cbem", "lunarlander", "gae-T1000-rank-fast")
ESTIMATORS = {
    "mc": dict(kernel="identity"),
    "bq": dict(),  # the preset's fixed fisher_damping and noise, filled in below
    "bq-fitted": dict(hyperparameters="fitted"),
}


def trained_algorithm(iterations: int, seed: int):
    """The preset's CBEM (policy and critic) after ``iterations`` on ``seed``, cached."""
    algo, env, name = PRESET
    config = preset(algo, env, name, seed=seed, iterations=iterations)
    out = WORK / f"sgq_{name}_seed{seed}_it{iterations}"
    if not (out / CHECKPOINT_FILE).exists():
        result = train(config, out_dir=out, checkpoint_every=iterations, progress=False)
        print(
            f"trained {name} seed {seed} for {iterations} iterations "
            f"({result.env_steps:,} env steps): last 100-episode mean "
            f"{result.rows[-1]['avg100']:.1f}",
            flush=True,
        )
    probe = make_env(config.env, num_envs=1, max_steps=config.max_steps)
    algorithm = build_algorithm(config, probe)
    probe.close()
    state = load_checkpoint(out / CHECKPOINT_FILE)
    algorithm.policy.load_state_dict(state["policy"])
    algorithm.update.load_state_dict(state["update"])
    return config, algorithm


@torch.no_grad()
def collect_episodes(config, actor, episodes: int, seed: int, num_envs: int):
    """``episodes`` whole episodes ``[n, T]`` of the fixed ``actor`` (every env copy's
    episodes in the order they end; unfinished ones are dropped)."""
    config = dataclasses.replace(config, num_envs=num_envs, batch_steps=num_envs * 64, seed=seed)
    torch.manual_seed(seed)  # the collector samples actions from the global generator
    env, collector = make_collector(config, actor, workers=1)
    assembler = EpisodeAssembler(config.max_steps)
    parts, count = [], 0
    try:
        for batch in collector:
            finished = assembler.add(batch)
            if finished is not None:
                parts.append(finished)
                count += finished.shape[0]
            if count >= episodes:
                break
    finally:
        collector.shutdown()
    return torch.cat(parts, 0)[:episodes]


def segment_gradients(cbem, actor, batch, estimators: dict) -> tuple[dict, int]:
    """Each estimator's gradient on one batch of episodes, and its number of segments."""
    mask = validate_trajectories(
        batch, mask_key=cbem.tensor_keys.mask, reward_key=cbem.tensor_keys.reward
    )
    samples, values, _, _ = cbem.quadrature_samples(batch, mask)
    U = trajectory_scores(actor, samples)  # [n, P] float32, as in training
    return {
        name: bayesian_quadrature(U, values, **kw).gradient.double()
        for name, kw in estimators.items()
    }, values.shape[0]


def reference_gradient(cbem, actor, pool, chunk: int = 2000) -> torch.Tensor:
    """Monte Carlo over every segment of ``pool`` (values ranked over the pool), chunked."""
    mask = validate_trajectories(
        pool, mask_key=cbem.tensor_keys.mask, reward_key=cbem.tensor_keys.reward
    )
    samples, values, _, _ = cbem.quadrature_samples(pool, mask)
    y = (values - values.mean()).double()
    g = None
    for start in range(0, samples.shape[0], chunk):
        U = trajectory_scores(actor, samples[start : start + chunk]).double()
        part = U.T @ y[start : start + chunk]
        g = part if g is None else g + part
    return g / samples.shape[0], samples.shape[0]


def cosine(a: torch.Tensor, b: torch.Tensor) -> float:
    return torch.nn.functional.cosine_similarity(a, b, dim=0).item()


def natural_direction_fn(actor, pool, episodes: int, damping: float = 1e-3):
    """``g -> x ~ (A + damping I)^-1 g`` by CBEM's 10 CG iterations, with one curvature
    ``A`` (the Hessian of eq. 13's mean state KL, Gauss-Newton products) on ``episodes``
    episodes of the reference pool, shared by every estimator: the direction CBEM steps
    along, with the batch's own curvature noise left out."""
    states = pool[:episodes]
    mask = validate_trajectories(states)
    with torch.no_grad():
        reference = detached_distribution(policy_distribution(actor, states))
    params = [p for p in actor.parameters() if p.requires_grad]
    kl = PolicyStateKL(actor, states, mask, reference, fvp="gauss_newton")
    fvp = kl.fisher_vector_product(params, damping=damping)

    def natural(g: torch.Tensor) -> torch.Tensor:
        return conjugate_gradient(fvp, g.to(params[0].dtype), iterations=10)[0].double()

    return natural


def paired(a: list[float], b: list[float]) -> dict:
    diff = [x - y for x, y in zip(a, b, strict=True)]
    return dict(
        mean=statistics.mean(diff),
        stderr=statistics.stdev(diff) / math.sqrt(len(diff)),
        closer=sum(d > 0 for d in diff),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", default="60,120,180", help="policy stages (comma list)")
    parser.add_argument("--seed", type=int, default=1000, help="tuning seed of the policy")
    parser.add_argument("--batches", type=int, default=30)
    parser.add_argument("--reference", type=int, default=1600, help="reference episodes")
    parser.add_argument("--curvature-episodes", type=int, default=16)
    parser.add_argument(
        "--extra-noise",
        default="",
        help="more fixed-setting estimators at these relative noises (e.g. 0.1,0.01)",
    )
    parser.add_argument("--num-envs", type=int, default=64, help="copies while collecting")
    parser.add_argument("--results", default=str(WORK / "segment_gradient_quality.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for iterations in [int(x) for x in args.iterations.split(",")]:
        t0 = time.perf_counter()
        config, algorithm = trained_algorithm(iterations, args.seed)
        cbem, actor = algorithm.update, algorithm.policy
        estimators = dict(ESTIMATORS)
        estimators["bq"] = dict(
            fisher_damping=config.cbem.fisher_damping,
            noise=config.cbem.noise,
            gram_precision=config.cbem.gram_precision,
        )
        for noise in [float(x) for x in args.extra_noise.split(",") if x]:
            estimators[f"bq noise={noise:g}"] = dict(estimators["bq"], noise=noise)
        mu = config.mu
        episodes = collect_episodes(
            config, actor, mu * args.batches + args.reference, 7_000 + iterations, args.num_envs
        )
        valid = episodes.get(MASK_KEY).reshape(episodes.shape)
        reward = episodes.get(("next", "reward")).reshape(episodes.shape)
        returns = torch.where(valid, reward, torch.zeros_like(reward)).sum(-1)
        pool = episodes[mu * args.batches :]
        reference, n_ref = reference_gradient(cbem, actor, pool)
        natural = natural_direction_fn(actor, pool, args.curvature_episodes)
        reference_natural = natural(reference)
        cosines = {(name, kind): [] for name in estimators for kind in ("g", "natural")}
        segments = []
        for b in range(args.batches):
            grads, n = segment_gradients(cbem, actor, episodes[b * mu : (b + 1) * mu], estimators)
            segments.append(n)
            for name, g in grads.items():
                cosines[name, "g"].append(cosine(g, reference))
                cosines[name, "natural"].append(cosine(natural(g), reference_natural))
        row = dict(
            iterations=iterations,
            env_steps=iterations * config.batch_steps,
            mean_return=returns.mean().item(),
            mean_episode_length=valid.sum(-1).float().mean().item(),
            segments_per_batch=statistics.median(segments),
            reference_segments=n_ref,
            batches=args.batches,
            cosine={f"{k[0]} {k[1]}": statistics.mean(v) for k, v in cosines.items()},
            stderr={
                f"{k[0]} {k[1]}": statistics.stdev(v) / math.sqrt(len(v))
                for k, v in cosines.items()
            },
            minus_mc={
                f"{name} {kind}": paired(cosines[name, kind], cosines["mc", kind])
                for name in estimators
                if name != "mc"
                for kind in ("g", "natural")
            },
            seconds=time.perf_counter() - t0,
        )
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(
        "\n| policy after | mean return | episode length | segments per batch | direction "
        "| estimator | mean cosine to the reference | minus mc (paired) | batches closer than mc |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        for kind in ("g", "natural"):
            for key in [k for k in r["cosine"] if k.endswith(f" {kind}")]:
                name = key[: -len(kind) - 1]
                d = r["minus_mc"].get(key)
                vs = "" if d is None else f"{d['mean']:+.4f} +- {d['stderr']:.4f}"
                closer = "" if d is None else f"{d['closer']}/{r['batches']}"
                print(
                    f"| {r['iterations']} iterations ({r['env_steps']:,} steps) | "
                    f"{r['mean_return']:.1f} | {r['mean_episode_length']:.0f} | "
                    f"{r['segments_per_batch']:.0f} | {kind} | {name} | "
                    f"{r['cosine'][key]:.4f} +- {r['stderr'][key]:.4f} | {vs} | {closer} |"
                )
    Path(args.results).parent.mkdir(parents=True, exist_ok=True)
    Path(args.results).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
