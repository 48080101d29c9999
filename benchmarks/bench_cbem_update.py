"""Cost of one CBEM update against one TRPO+GAE update at the paper's LunarLander size.

Benchmarks (a)-(c) of the update's cost, on synthetic data of the paper's LunarLander shape: a
policy with 8 inputs, 150x150 tanh hidden units and 4 actions (P = 24,604), mu = 160
whole trajectories of T = 200 steps (32,000 states). Prints

(a) milliseconds per update for CBEM and TRPO (median of ``--repeats``, same process,
    same data) and the ratio CBEM / TRPO, with a breakdown of where the time goes;
(b) ``trajectory_scores`` (one batched torch.func pass) vs a Python loop of mu
    backward passes, as a ratio, and their largest difference;
(c) the peak memory a CBEM update adds, measured in a fresh subprocess from the
    process's high-water RSS, next to the size of a P x P float32 matrix;
(d) one Fisher-vector product per method (``--fvp-only``); (e) hessian_subsample's
    sample efficiency (``--sample-efficiency``); (f) eq. 8-12 on n segment scores, the
    plain path (``U @ U.T``, ``eigh``) against the library's (upper-block Gram, Cholesky),
    Gram matrix in float64 and float32 (``--gram-only 256,512,1024``).

Run: ``python benchmarks/bench_cbem_update.py`` (about a minute on one CPU thread).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor

from torchrl_em.functional.policy import (
    detached_distribution,
    policy_distribution,
    trajectory_log_prob,
)
from torchrl_em.optimizers import (
    CBEM,
    TRPO,
    bayesian_quadrature,
    bayesian_quadrature_gradient,
    trajectory_scores,
)
from torchrl_em.optimizers.bayesian_quadrature import fisher_kernel_eigenvalues
from torchrl_em.optimizers.trust_region import FVP_METHODS, policy_kl_functions

OBS_DIM, N_ACTIONS, HIDDEN = 8, 4, (150, 150)


def make_actor(seed: int = 0) -> ProbabilisticActor:
    torch.manual_seed(seed)
    net = MLP(
        in_features=OBS_DIM,
        out_features=N_ACTIONS,
        num_cells=list(HIDDEN),
        activation_class=nn.Tanh,
    )
    module = TensorDictModule(net, in_keys=["observation"], out_keys=["logits"])
    return ProbabilisticActor(
        module, in_keys=["logits"], distribution_class=torch.distributions.Categorical
    )


def make_batch(mu: int, T: int, seed: int = 0) -> TensorDict:
    """``mu`` full-length trajectories with LunarLander-like shapes and distinct returns."""
    g = torch.Generator().manual_seed(seed)
    done = torch.zeros(mu, T, 1, dtype=torch.bool)
    done[:, -1] = True
    return TensorDict(
        {
            "observation": torch.randn(mu, T, OBS_DIM, generator=g),
            "action": torch.randint(N_ACTIONS, (mu, T), generator=g),
            ("collector", "mask"): torch.ones(mu, T, dtype=torch.bool),
            ("next", "observation"): torch.randn(mu, T, OBS_DIM, generator=g),
            ("next", "reward"): torch.randn(mu, T, 1, generator=g),
            ("next", "done"): done,
            ("next", "terminated"): torch.zeros(mu, T, 1, dtype=torch.bool),
            ("next", "truncated"): done.clone(),
        },
        batch_size=[mu, T],
    )


#: the timer of :func:`timed` (``--clock``): this process's CPU time by default, which a
#: machine shared with other jobs inflates far less than wall time.
clock = time.process_time


def timed(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = clock()
        out = fn()
        times.append(clock() - t0)
    return statistics.median(times) * 1e3, out


def loop_scores(actor, batch) -> torch.Tensor:
    """Reference for (b): one backward pass per trajectory, in Python."""
    params = [p for p in actor.parameters() if p.requires_grad]
    rows = []
    for i in range(batch.shape[0]):
        traj = batch[i : i + 1]
        dist = policy_distribution(actor, traj)
        log_pr = trajectory_log_prob(dist, traj["action"], traj["collector", "mask"]).sum()
        rows.append(torch.cat([g.reshape(-1) for g in torch.autograd.grad(log_pr, params)]))
    return torch.stack(rows)  # [mu, P]


def fvp_costs(actor, batch, repeats: int) -> None:
    """(d): ms per Fisher-vector product (and per setup) for each ``fvp`` method, measured
    alternately so that a shared machine's load hits both alike; wall and CPU time."""
    mask = batch["collector", "mask"]
    params = [p for p in actor.parameters() if p.requires_grad]
    with torch.no_grad():
        reference = detached_distribution(policy_distribution(actor, batch))
    kl, _ = policy_kl_functions(actor, batch, mask, reference)
    v = torch.randn(sum(p.numel() for p in params), generator=torch.Generator().manual_seed(0))
    wall = {m: [] for m in FVP_METHODS}
    cpu = {m: [] for m in FVP_METHODS}
    setup = {m: [] for m in FVP_METHODS}
    products = {}
    for _ in range(repeats):
        for method in FVP_METHODS:
            t0 = time.perf_counter()
            fvp = kl.fisher_vector_product(params, damping=1e-3, method=method)
            setup[method].append(time.perf_counter() - t0)
            fvp(v)
            for _ in range(3):
                t0, c0 = time.perf_counter(), time.process_time()
                products[method] = fvp(v)
                wall[method].append(time.perf_counter() - t0)
                cpu[method].append(time.process_time() - c0)
            del fvp
    a, b = (products[m] for m in FVP_METHODS)
    print("\n(d) one Fisher-vector product (median; wall and CPU of this process)")
    for m in FVP_METHODS:
        print(
            f"  {m:16s} product {statistics.median(wall[m]) * 1e3:7.1f} ms wall, "
            f"{statistics.median(cpu[m]) * 1e3:7.1f} ms CPU; setup "
            f"{statistics.median(setup[m]) * 1e3:6.1f} ms"
        )
    ratio = statistics.median(cpu[FVP_METHODS[0]]) / statistics.median(cpu[FVP_METHODS[1]])
    print(
        f"  speed-up (CPU) {ratio:.2f}x; relative difference of the products "
        f"{((a - b).norm() / a.norm()).item():.1e}"
    )


def _plain_fixed_bq(U, R, fisher_damping, noise, precision):
    """Eq. 8-12 at fixed settings as :func:`bayesian_quadrature` first computed it:
    the full product ``U @ U.T`` and ``eigh(M)`` (the reference of (f))."""
    mu, P = U.shape
    U_gram = U.to(getattr(torch, precision))
    M = (U_gram @ U_gram.T).double()
    R = R.double()
    m, V = torch.linalg.eigh(M)
    k = fisher_kernel_eigenvalues(m.clamp_min(0), fisher_damping * torch.trace(M) / (mu * P))
    a = k + noise * mu
    return U.T @ (V @ ((V.T @ (R - R.mean())) / a)).to(U.dtype)


def gram_precision_costs(actor, sizes: list[int], repeats: int) -> None:
    """(f): ms of eq. 8-12 at the fixed settings of the LunarLander presets on ``n`` real
    segment scores: the plain path (``U @ U.T`` then ``eigh``) against
    :func:`bayesian_quadrature` (upper-block Gram, Cholesky solve), each with the Gram
    matrix in float64 and float32, measured alternately; relative gradient differences."""
    print("\n(f) eq. 8-12 on n segments of 25 steps: plain path (U U^T, eigh) vs library")
    print(
        "| n segments | plain f64 ms | library f64 ms | plain f32 ms | library f32 ms "
        "| f32 speed-up | library vs plain | f32 vs f64 |"
    )
    print("|---|---|---|---|---|---|---|---|")
    kw = dict(fisher_damping=4.894, noise=2.764)
    paths = [(impl, p) for p in ("float64", "float32") for impl in ("plain", "library")]

    def gradient(impl, precision, U, R):
        if impl == "plain":
            return _plain_fixed_bq(U, R, precision=precision, **kw)
        return bayesian_quadrature(U, R, gram_precision=precision, **kw).gradient

    def diff(grads, a, b):
        return ((grads[a] - grads[b]).norm() / grads[b].norm()).item()

    for n in sizes:
        U = trajectory_scores(actor, make_batch(n, 25, seed=n))  # [n, P] float32
        R = torch.randn(n, generator=torch.Generator().manual_seed(n))
        grads, times = {}, {path: [] for path in paths}
        for _ in range(repeats):
            for path in paths:
                t0 = clock()
                grads[path] = gradient(*path, U, R)
                times[path].append(clock() - t0)
        ms = {path: statistics.median(v) * 1e3 for path, v in times.items()}
        print(
            f"| {n} | {ms['plain', 'float64']:.0f} | {ms['library', 'float64']:.0f} | "
            f"{ms['plain', 'float32']:.0f} | {ms['library', 'float32']:.0f} | "
            f"{ms['plain', 'float32'] / ms['library', 'float32']:.2f}x | "
            f"{diff(grads, ('library', 'float64'), ('plain', 'float64')):.1e} | "
            f"{diff(grads, ('library', 'float32'), ('library', 'float64')):.1e} |",
            flush=True,
        )


def sample_efficiency(seeds: list[int]) -> None:
    """(e): does ``hessian_subsample`` cost sample efficiency? Env steps to solve CartPole
    (CBEM tuned, TRPO paper presets) with the Hessian of CG from every trajectory (1) or
    from every 5th (5), same seeds."""
    from torchrl_em import preset, train

    print(f"\n(e) env steps to solve CartPole, hessian_subsample 1 vs 5 (seeds {seeds})")
    print("| algorithm | preset | k | solved | median env steps | per seed |")
    print("|---|---|---|---|---|---|")
    for algo, name in (("cbem", "tuned"), ("trpo", "paper")):
        for k in (1, 5):
            steps = []
            for seed in seeds:
                config = preset(
                    algo, "cartpole", name, seed=seed, **{algo: dict(hessian_subsample=k)}
                )
                solved_at = train(config, progress=False, stop_when_solved=True).solved_at
                steps.append(None if solved_at is None else solved_at["env_steps"])
            solved = [x for x in steps if x is not None]
            median = statistics.median(solved) if solved else None
            print(
                f"| {algo} | {name} | {k} | {len(solved)}/{len(seeds)} | "
                f"{'-' if median is None else f'{median:,.0f}'} | "
                f"{' / '.join('-' if x is None else f'{x:,}' for x in steps)} |",
                flush=True,
            )


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def memory_probe(mu: int, T: int) -> None:
    """Subprocess body for (c): RSS before, high-water RSS after one CBEM update."""
    torch.set_num_threads(1)
    actor, batch = make_actor(), make_batch(mu, T)
    cbem = CBEM(actor, delta=1e-4)
    cbem.step(batch)  # warm-up: allocator pools, lazy init
    before = rss_bytes()
    peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    cbem.step(make_batch(mu, T, seed=1))
    peak_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps({"rss_before": before, "peak_before": peak_before, "peak_after": peak_after}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mu", type=int, default=160)
    parser.add_argument("--T", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--memory-probe", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--fvp-only", action="store_true", help="only (d), the FVP costs")
    parser.add_argument("--update-only", action="store_true", help="only (a), the update costs")
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    parser.add_argument(
        "--gram-only",
        default="",
        help="only (f): segment counts (e.g. 256,512,1024), Gram matrix float64 vs float32",
    )
    parser.add_argument(
        "--sample-efficiency",
        default="",
        help="only (e): seeds (e.g. 0,1,2,3,4) of CartPole runs, hessian_subsample 1 vs 5",
    )
    args = parser.parse_args()
    if args.memory_probe:
        memory_probe(args.mu, args.T)
        return
    torch.set_num_threads(args.threads)
    batch = make_batch(args.mu, args.T)
    actor = make_actor()
    P = sum(p.numel() for p in actor.parameters())
    print(
        f"LunarLander size: {OBS_DIM} inputs, {HIDDEN} tanh, {N_ACTIONS} actions, P = {P}; "
        f"mu = {args.mu} x T = {args.T}; torch {torch.__version__}, {args.threads} thread(s)"
    )

    if args.clock == "wall":
        global clock
        clock = time.perf_counter
    if args.sample_efficiency:
        torch.set_num_threads(1)
        sample_efficiency([int(x) for x in args.sample_efficiency.split(",")])
        return
    if args.fvp_only:
        fvp_costs(actor, batch, args.repeats)
        return
    if args.gram_only:
        gram_precision_costs(actor, [int(x) for x in args.gram_only.split(",")], args.repeats)
        return

    # (a) one update each, same data, same process.
    cbem = CBEM(actor, delta=1e-4)
    cbem.step(batch)  # warm-up
    cbem_ms, cbem_out = timed(lambda: cbem.step(batch), args.repeats)
    trpo_actor = make_actor()
    trpo = TRPO(trpo_actor, delta=1e-3, value_hidden=HIDDEN)
    trpo.step(batch)  # warm-up (builds the value network)
    trpo_ms, trpo_out = timed(lambda: trpo.step(batch), args.repeats)
    scores_ms = cbem_out["scores_seconds"].item() * 1e3
    U = trajectory_scores(actor, batch)
    returns = cbem.returns(batch, batch["collector", "mask"])
    bq_ms, _ = timed(lambda: bayesian_quadrature_gradient(U, returns), args.repeats)
    value_fit = TRPO(make_actor(), delta=1e-3, value_hidden=HIDDEN, value_epochs=0)
    value_fit.step(batch)
    trpo_policy_ms, _ = timed(lambda: value_fit.step(batch), args.repeats)
    print(f"\n(a) update time per iteration (median of {args.repeats})")
    print(
        f"  CBEM.step  {cbem_ms:8.1f} ms   (scores U {scores_ms:.1f} ms, eq. 8-12 gradient "
        f"{bq_ms:.1f} ms, CG + line search the rest; backtracks {int(cbem_out['backtracks'])})"
    )
    print(
        f"  TRPO.step  {trpo_ms:8.1f} ms   (policy step without the value fit "
        f"{trpo_policy_ms:.1f} ms; backtracks {int(trpo_out['backtracks'])})"
    )
    print(f"  ratio CBEM / TRPO = {cbem_ms / trpo_ms:.2f}   (target <= 1.5)")
    print(f"  ratio CBEM / TRPO policy step only = {cbem_ms / trpo_policy_ms:.2f}")
    cbem5 = CBEM(make_actor(), delta=1e-4, hessian_subsample=5)
    cbem5.step(batch)
    cbem5_ms, _ = timed(lambda: cbem5.step(batch), args.repeats)
    trpo5 = TRPO(make_actor(), delta=1e-3, value_hidden=HIDDEN, hessian_subsample=5)
    trpo5.step(batch)
    trpo5_ms, _ = timed(lambda: trpo5.step(batch), args.repeats)
    print(
        f"  with hessian_subsample=5 (A from every 5th trajectory): CBEM {cbem5_ms:.1f} ms, "
        f"TRPO {trpo5_ms:.1f} ms, ratio {cbem5_ms / trpo5_ms:.2f}"
    )

    if args.update_only:
        return
    # (d) cost of one Fisher-vector product, old vs new, interleaved in the same process.
    fvp_costs(actor, batch, args.repeats)

    # (b) batched torch.func scores vs a Python loop of mu backward passes.
    batched_ms, U = timed(lambda: trajectory_scores(actor, batch), args.repeats)
    loop_ms, U_loop = timed(lambda: loop_scores(actor, batch), max(1, args.repeats // 2))
    err = ((U - U_loop).abs().max() / U_loop.abs().max()).item()
    print("\n(b) trajectory_scores: batched vmap vs Python loop of mu backward passes")
    print(
        f"  batched {batched_ms:.1f} ms, loop {loop_ms:.1f} ms, speed-up {loop_ms / batched_ms:.1f}x "
        f"(max rel. difference {err:.1e})"
    )

    # (c) peak memory of one CBEM update, in a fresh process.
    probe = subprocess.run(
        [sys.executable, __file__, "--memory-probe", "--mu", str(args.mu), "--T", str(args.T)],
        capture_output=True,
        text=True,
        check=True,
    )
    mem = json.loads(probe.stdout.strip().splitlines()[-1])
    added = max(0, mem["peak_after"] - max(mem["rss_before"], 0))
    pxp = P * P * 4
    print("\n(c) peak memory of a CBEM update (fresh process, high-water RSS)")
    print(
        f"  process peak {mem['peak_after'] / 2**20:.0f} MiB, added by the update "
        f"{added / 2**20:.0f} MiB (U alone: {args.mu * P * 4 / 2**20:.1f} MiB)"
    )
    print(
        f"  a P x P float32 matrix would take {pxp / 2**30:.2f} GiB: "
        f"{pxp / max(added, 1):.0f}x the update's added peak"
    )


if __name__ == "__main__":
    main()
