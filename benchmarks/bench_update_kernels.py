"""What bounds a large update: its kernels, and what the cheap levers buy.

For each preset: train it (the real loop, one process, one thread) and keep the state at
the iterations of ``--states`` (as ``bench_update_cost.py`` does). For every kept state:

1. one update under ``torch.profiler`` (``record_shapes``, ``with_flops``): self CPU
   milliseconds per kernel class (matrix products ``mm`` / ``addmm`` / ``bmm``, ``tanh``
   and its backward, the optimizers' steps, the rest) and the matrix products' GFLOP/s,
   i.e. how close the update runs to the core's arithmetic limit;
2. ``--repeats`` timed updates of each lever, alternating which goes first, with the same
   seed, against the same update on one thread:

   * ``threads2``: two torch threads in the update (``--update-threads 2``); the check
     ``same`` says whether it ends at the same parameters and KL, bit for bit;
   * ``sigmoid_tanh``: every ``nn.Tanh`` of the actor and the critic replaced, for this
     benchmark only, by ``2 sigmoid(2x) - 1`` (``tanh``'s backward from the output, as
     ``nn.Tanh``'s): the same function to ~2e-7, not the same floats (``same`` is
     False; ``kl_difference`` is the accepted step's KL, new minus old).

    python benchmarks/bench_update_kernels.py
    python benchmarks/bench_update_kernels.py --runs lem:lunarlander:default --states 20,60 \\
        --csv benchmarks/results/profile/kernels.csv --note "idle machine"
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).parent))
from bench_profile import provenance, resolve_preset  # noqa: E402
from bench_update_cost import _agree, _fingerprint, _restore, kept_states  # noqa: E402
from common import parse_overrides  # noqa: E402

from torchrl_em.data.episodes import EpisodeRepository

DEFAULT_RUNS = "lem:lunarlander:default,cbem:lunarlander:default"
#: profiler kernel name -> the class it is counted in
KERNEL_CLASSES = {
    "aten::mm": "matrix products",
    "aten::addmm": "matrix products",
    "aten::bmm": "matrix products",
    "aten::tanh": "tanh",
    "aten::tanh_backward": "tanh backward",
}
CSV_FIELDS = [
    "run",
    "iteration",
    "env_steps",
    "valid_steps",
    "kind",
    "name",
    "ms",
    "share",
    "gflops_per_s",
    "baseline_over_lever",
    "same_result",
    "kl_difference",
    "commit",
    "cpu",
    "cores",
    "torch",
    "note",
]


class _SigmoidTanh(torch.autograd.Function):
    generate_vmap_rule = True  # CBEM's scores run it under torch.func's vmap and grad

    @staticmethod
    def forward(x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(x * 2).mul_(2).sub_(1)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


class SigmoidTanh(nn.Module):
    """``tanh(x) = 2 sigmoid(2x) - 1``, a faster kernel than ``torch.tanh`` on CPU here."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _SigmoidTanh.apply(x)


def _networks(update) -> list[nn.Module]:
    critic = getattr(update, "critic", None)
    candidates = [
        getattr(update, "loss_module", None),
        getattr(update, "actor", None),
        getattr(critic, "value_network", None),
    ]
    return [m for m in candidates if m is not None]


def set_activation(update, fast: bool) -> int:
    """Swap every ``nn.Tanh`` of the update's networks for :class:`SigmoidTanh` (or back);
    the number of activations swapped."""
    swapped = 0
    for root in _networks(update):
        for module in list(root.modules()):
            for name, child in list(module.named_children()):
                if isinstance(child, nn.Tanh | SigmoidTanh):
                    setattr(module, name, SigmoidTanh() if fast else nn.Tanh())
                    swapped += 1
    return swapped


def kernel_shares(update, repository, mu: int) -> tuple[dict[str, float], float, float]:
    """Self CPU ms per kernel class in one update, its total, and the GFLOP/s of its
    matrix products."""
    torch.manual_seed(1000)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True, with_flops=True) as p:
        update.step(repository.sample(mu))
    ms: dict[str, float] = {}
    flops = matmul_us = 0.0
    for event in p.key_averages():
        if event.key.startswith(("Optimizer.step", "Optimizer.zero_grad")):
            kind = "optimizer step (Adam, own time)"
        elif event.key.startswith("aten::") or event.key.startswith("_"):
            kind = KERNEL_CLASSES.get(event.key, "other kernels")
        else:
            kind = "other kernels"
        us = event.self_cpu_time_total
        ms[kind] = ms.get(kind, 0.0) + us / 1e3
        if KERNEL_CLASSES.get(event.key) == "matrix products":
            flops += event.flops or 0
            matmul_us += us
    total = sum(ms.values())
    return ms, total, (flops / (matmul_us * 1e-6) / 1e9 if matmul_us else float("nan"))


def time_levers(update, snap, repository, mu: int, repeats: int) -> dict[str, dict]:
    """Median seconds of one update per lever, and whether each ends where the baseline
    does."""
    levers = ("baseline", "threads2", "sigmoid_tanh")
    seconds: dict[str, list[float]] = {lever: [] for lever in levers}
    ends: dict[str, tuple] = {}
    for r in range(repeats):
        order = levers[r % len(levers) :] + levers[: r % len(levers)]
        for lever in order:
            _restore(update, snap)
            set_activation(update, lever == "sigmoid_tanh")
            torch.set_num_threads(2 if lever == "threads2" else 1)
            torch.manual_seed(1000 + r)
            t0 = time.perf_counter()
            out = update.step(repository.sample(mu))
            seconds[lever].append(time.perf_counter() - t0)
            ends[lever] = (0.0, _fingerprint(update), out, 0.0)
            torch.set_num_threads(1)
            set_activation(update, False)
    result = {}
    for lever in levers:
        kl = float(ends[lever][2]["kl"]) - float(ends["baseline"][2]["kl"])
        result[lever] = {
            "seconds": statistics.median(seconds[lever]),
            "same": None if lever == "baseline" else _agree(ends["baseline"], ends[lever]),
            "kl_difference": kl,
        }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", default=DEFAULT_RUNS, help="algo:env:preset[:overrides],...")
    parser.add_argument("--states", default="20,60", help="iterations at which state is kept")
    parser.add_argument("--repeats", type=int, default=3, help="timed updates per lever")
    parser.add_argument("--seed", type=int, default=0, help="seed of the training run")
    parser.add_argument("--csv", type=Path, default=None, help="append the rows to this CSV")
    parser.add_argument("--note", default="", help="provenance note for the CSV rows")
    args = parser.parse_args()
    states = sorted({int(s) for s in args.states.split(",")})
    prov = provenance()
    prov = {k: prov[k] for k in ("commit", "cpu", "cores", "torch")}
    rows: list[dict] = []
    torch.set_num_threads(1)
    for run in args.runs.split(","):
        algo, env, name, *extra = run.split(":")
        overrides = parse_overrides(extra)
        config = resolve_preset(
            algo, env, name, **{**overrides, "iterations": max(states), "seed": args.seed}
        )
        update, capacity, snapshots = kept_states(config, states)
        for snap in snapshots:
            repository = EpisodeRepository(capacity, config.max_steps)
            repository.buffer.extend(snap["stored"])
            valid = int(snap["stored"].get(("collector", "mask")).sum())
            _restore(update, snap)
            update.step(repository.sample(config.mu))  # warm-up
            _restore(update, snap)
            ms, total, gflops = kernel_shares(update, repository, config.mu)
            levers = time_levers(update, snap, repository, config.mu, args.repeats)
            head = dict(
                run=run, iteration=snap["iteration"], env_steps=snap["env_steps"], valid_steps=valid
            )
            print(f"\n### {run}, iteration {snap['iteration']} (valid steps N = {valid})")
            print("| kernel class | self CPU ms | share |\n|---|---|---|")
            for kind, value in sorted(ms.items(), key=lambda kv: -kv[1]):
                print(f"| {kind} | {value:.1f} | {value / total:.0%} |")
                rows.append(
                    {**head, "kind": "kernel", "name": kind, "ms": value,
                     "share": value / total, **prov, "note": args.note}
                )  # fmt: skip
            print(f"matrix products: {gflops:.1f} GFLOP/s")
            for row in rows[-len(ms) :]:
                if row["name"] == "matrix products":
                    row["gflops_per_s"] = gflops
            base = levers["baseline"]["seconds"]
            print("| lever | update s | baseline / lever | same result | KL difference |")
            print("|---|---|---|---|---|")
            for lever, value in levers.items():
                print(
                    f"| {lever} | {value['seconds']:.3f} | {base / value['seconds']:.2f} | "
                    f"{'' if value['same'] is None else value['same']} | {value['kl_difference']:.2e} |"
                )
                rows.append(
                    {**head, "kind": "lever", "name": lever, "ms": value["seconds"] * 1e3,
                     "baseline_over_lever": base / value["seconds"], "same_result": value["same"],
                     "kl_difference": value["kl_difference"], **prov, "note": args.note}
                )  # fmt: skip
            sys.stdout.flush()
    if args.csv is not None:
        new = not args.csv.exists()
        with args.csv.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
            if new:
                writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
