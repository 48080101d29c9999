"""Where the time of one training iteration goes, per part of collection and of the update.

Runs the real training loop (:func:`torchrl_em.training.train`) with timing wrappers
monkeypatched around the library's pieces (the library itself is not instrumented) and
prints, per preset, the mean milliseconds per iteration of

* collection: gymnasium vector-env ``step``/``reset`` (the raw env), the policy forward in
  the collector, episode assembly + repository (``EpisodeRepository.extend``), and the
  rest of TorchRL's collector (``collector overhead`` = collection - the three above);
* the update: repository ``sample``; LEM: loss forward, ``backward``, optimizer step and
  KL check per lambda try (plus tries per update); CBEM / TRPO: scores ``U``, the
  eq. 8-12 Gram/``eigh`` gradient, the Fisher-vector-product setup (KL graph), each
  Fisher-vector product (count and ms each), CG's own vector algebra, the line search;
  TRPO (and CBEM / LEM with ``credit="gae"``): GAE and the value fit; CBEM's segment
  split. ``other`` is the rest of the update.

The first ``--skip`` iterations (warm-up, repository filling) are left out.

    python benchmarks/bench_profile.py --runs lem:cartpole:paper,cbem:lunarlander:paper
    python benchmarks/bench_profile.py --fvp gauss_newton   # engine option, if supported
    python benchmarks/bench_profile.py --runs cbem:lunarlander:gae-T1000-rank:cbem.gram_precision=float32
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import sys
import time
import types
from collections import defaultdict
from pathlib import Path

import gymnasium as gym
import torch
from torchrl.collectors import Collector
from torchrl.modules import ProbabilisticActor
from torchrl.objectives.value import GAE

sys.path.insert(0, str(Path(__file__).parent))
from common import parse_overrides  # noqa: E402

import torchrl_em.optimizers.cbem as cbem_module
import torchrl_em.optimizers.trust_region as trust_region
import torchrl_em.training.loop as loop_module
from torchrl_em.data.episodes import EpisodeRepository
from torchrl_em.objectives.lem import LEMLoss
from torchrl_em.optimizers.critic import ValueBaseline
from torchrl_em.optimizers.lem import LEM
from torchrl_em.optimizers.trpo import TRPO
from torchrl_em.training import preset, train

#: the timer of every part (``--clock``); ``time.process_time`` counts only this process's
#: CPU time, which other jobs on a shared machine inflate far less than wall time.
clock = time.perf_counter

DEFAULT_RUNS = (
    "lem:cartpole:paper,lem:cartpole:tuned,cbem:cartpole:paper,cbem:cartpole:tuned,"
    "trpo:cartpole:paper,lem:lunarlander:paper,cbem:lunarlander:paper,trpo:lunarlander:paper"
)


class Timers:
    """Accumulated seconds and call counts per named part; nested parts are not subtracted."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.snapshots: list[tuple[dict, dict]] = []
        self.in_update = False

    def wrap(self, name: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if name.startswith("collect") and self.in_update:
                return fn(*args, **kwargs)  # e.g. the policy evaluated by an update
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += clock() - t0
                self.calls[name] += 1

        return timed

    def snapshot(self) -> None:
        self.snapshots.append((dict(self.seconds), dict(self.calls)))


@contextlib.contextmanager
def patched(timers: Timers):
    """Install the timing wrappers; undo them on exit."""
    undo = []

    def patch(owner, attr, name, wrapper=None):
        original = getattr(owner, attr, None)
        if original is None:  # a name this version of the library does not have
            return
        undo.append((owner, attr, original))
        setattr(owner, attr, (wrapper or timers.wrap)(name, original))

    patch(gym.vector.SyncVectorEnv, "step", "collect: env step (gymnasium)")
    patch(gym.vector.SyncVectorEnv, "reset", "collect: env step (gymnasium)")
    patch(ProbabilisticActor, "forward", "collect: policy forward")
    try:  # the lean collection policy, where the library has it
        from torchrl_em.envs.collection import CategoricalSampler
    except ImportError:
        CategoricalSampler = None
    if CategoricalSampler is not None:
        patch(CategoricalSampler, "forward", "collect: policy forward")
    patch(EpisodeRepository, "extend", "collect: episode assembly + repository")
    patch(EpisodeRepository, "sample", "update: repository sample")
    # LEM (read-only here: the wrappers time lem.py's pieces, they change nothing)
    patch(LEMLoss, "forward", "update: LEM loss forward")
    patch(LEM, "_state_kl", "update: LEM KL check")
    patch(torch.Tensor, "backward", "update: backward")
    patch(torch.optim.Adam, "step", "update: optimizer step")
    patch(torch.optim.SGD, "step", "update: optimizer step")
    # CBEM / TRPO
    patch(cbem_module, "trajectory_scores", "update: scores U")
    patch(cbem_module, "split_into_segments", "update: segments (credit=gae)")
    for attr in ("bayesian_quadrature_gradient", "bayesian_quadrature"):  # old / new name
        patch(cbem_module, attr, "update: Gram/eigh gradient (eq. 8-12)")
    for attr in ("conjugate_gradient", "_conjugate_gradient"):  # the engine calls the latter
        patch(trust_region, attr, "update: CG (incl. its FVPs)")
    patch(trust_region, "backtracking_line_search", "update: line search")
    patch(GAE, "forward", "update: GAE")
    patch(TRPO, "_fit_value", "update: value fit")  # older versions
    patch(ValueBaseline, "fit", "update: value fit")

    def update_step(name, step):
        @functools.wraps(step)
        def run(*args, **kwargs):
            timers.in_update = True
            try:
                return step(*args, **kwargs)
            finally:
                timers.in_update = False

        return run

    for cls in (LEM, cbem_module.CBEM, TRPO):
        patch(cls, "step", "", update_step)

    def fvp_factory(name, factory):
        @functools.wraps(factory)
        def build(*args, **kwargs):
            t0 = clock()
            fvp = factory(*args, **kwargs)
            timers.seconds["update: FVP setup (KL graph)"] += clock() - t0
            timers.calls["update: FVP setup (KL graph)"] += 1
            return timers.wrap("update: FVP product", fvp)

        return build

    for attr in ("fisher_vector_product", "gauss_newton_fisher_vector_product"):
        if hasattr(trust_region, attr):
            patch(trust_region, attr, attr, fvp_factory)

    original_iter = Collector.__iter__

    def iterate(self):
        inner = original_iter(self)
        while True:
            timers.snapshot()  # iteration boundary: before collecting the next batch
            yield next(inner)

    undo.append((Collector, "__iter__", original_iter))
    Collector.__iter__ = iterate
    try:
        yield
    finally:
        for owner, attr, original in reversed(undo):
            setattr(owner, attr, original)


def profile(
    algo: str, env: str, name: str, iterations: int, skip: int, engine: dict, **overrides
) -> dict:
    """Mean ms per measured iteration of each part, plus loop totals from the loop's rows."""
    if engine and algo in ("cbem", "trpo"):
        overrides[algo] = {**overrides.get(algo, {}), **engine}
    config = preset(algo, env, name, iterations=iterations + skip, **overrides)
    timers = Timers()
    with patched(timers):
        result = train(config, progress=False)
        timers.snapshot()
    (s0, c0), (s1, c1) = timers.snapshots[skip], timers.snapshots[-1]
    n = len(timers.snapshots) - 1 - skip
    parts = {k: (s1.get(k, 0.0) - s0.get(k, 0.0)) * 1e3 / n for k in s1}
    calls = {k: (c1.get(k, 0) - c0.get(k, 0)) / n for k in c1}
    rows = result.rows[skip:]
    collect = sum(r["collect_seconds"] for r in rows) * 1e3 / len(rows)
    update = sum(r["update_seconds"] for r in rows) * 1e3 / len(rows)
    inner = ("collect: env step (gymnasium)", "collect: policy forward")
    inner += ("collect: episode assembly + repository",)
    parts["collect: collector overhead (rest)"] = collect - sum(parts.get(k, 0.0) for k in inner)
    # disjoint top-level parts of the update; nested ones (CG contains FVP products,
    # the value fit contains backward passes) are shown but not subtracted twice
    top = ["update: repository sample", "update: scores U", "update: Gram/eigh gradient (eq. 8-12)"]
    top += ["update: FVP setup (KL graph)", "update: FVP product", "update: line search"]
    top += ["update: GAE", "update: value fit"]
    if algo == "lem":
        top += ["update: LEM loss forward", "update: backward", "update: optimizer step"]
        top += ["update: LEM KL check"]
    parts["update: other"] = update - sum(parts.get(k, 0.0) for k in top)
    extra = {
        "collect_ms": collect,
        "update_ms": update,
        "iteration_ms": collect + update,
        "steps_per_iteration": config.batch_steps,
        "num_envs": config.num_envs,
        "calls": calls,
    }
    if algo == "lem":
        extra["tries"] = sum(r.get("tries", 0) for r in rows) / len(rows)
    return {"parts": parts, **extra}


def print_profile(label: str, prof: dict) -> None:
    parts, calls = prof["parts"], prof["calls"]
    total = prof["iteration_ms"]
    print(
        f"\n### {label}  (b = {prof['steps_per_iteration']}, {prof['num_envs']} env copies; "
        f"iteration {total:.0f} ms = collection {prof['collect_ms']:.0f} + update "
        f"{prof['update_ms']:.0f}"
        + (f"; {prof['tries']:.1f} lambda tries" if "tries" in prof else "")
        + ")"
    )
    print("| part | ms / iteration | share | calls / iteration | ms / call |")
    print("|---|---|---|---|---|")
    for key in sorted(parts, key=lambda k: (not k.startswith("collect"), -parts[k])):
        ms = parts[key]
        if abs(ms) < 0.05 and key not in ("update: other",):
            continue
        n = calls.get(key)
        per = f"{ms / n:.2f}" if n else ""
        print(
            f"| {key} | {ms:.1f} | {100 * ms / total:.0f}% | {'' if n is None else f'{n:.1f}'} | {per} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", default=DEFAULT_RUNS, help="algo:env:preset,...")
    parser.add_argument("--iterations", type=int, default=0, help="measured (0: 20 / 4)")
    parser.add_argument("--skip", type=int, default=0, help="warm-up iterations (0: 3 / 2)")
    parser.add_argument(
        "--fvp", default=None, help="Fisher-vector product of the CBEM/TRPO engine, if supported"
    )
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    parser.add_argument("--max-steps", type=int, default=None, help="T (default the preset's)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.clock == "cpu":
        global clock
        clock = time.process_time
        loop_module.time = types.SimpleNamespace(perf_counter=time.process_time)
    print(f"clock: {args.clock}")
    engine = {"fvp": args.fvp} if args.fvp else {}
    for run in args.runs.split(","):
        algo, env, name, *extra = run.split(":")  # e.g. cbem:lunarlander:paper:cbem.delta=1e-3
        small = env == "cartpole"
        iterations = args.iterations or (20 if small else 4)
        skip = args.skip or (3 if small else 2)
        overrides = parse_overrides(extra)
        if args.max_steps is not None:
            overrides["max_steps"] = args.max_steps
        prof = profile(algo, env, name, iterations, skip, engine, **overrides)
        print_profile(f"{algo} {env} {name}{''.join(' ' + e for e in extra)}", prof)


if __name__ == "__main__":
    main()
