"""Update seconds per iteration, the old code path against the new one, side by side.

For each preset: train it (the real loop, one process) and keep, at the iterations of
``--states``, a copy of the repository and of the update's state (policy, optimizer,
critic, lambda start). Then, for every kept state and ``--repeats`` times, restore the
state and time one update (``repository.sample(mu)`` + ``update.step``, what the loop's
``update_seconds`` counts) on each code path, alternating which goes first, with the same
seed: the two paths see the same episodes, the same minibatch draws and, where they are
exact, end at the same parameters (checked and printed: ``same result``).

Code paths (switches the library keeps for this comparison):

* ``old``: the ``[mu, T]`` batch as stored (``EpisodeRepository(trim=False)``), the
  trust-region KL on the padded batch (``trust_region.PACKED_STATES = False``), the
  actor evaluated through TorchRL's ``get_dist`` with the LEM loss swapping its
  parameters in on every call (``policy.LEAN_ACTORS = False``), the critic's ``V`` on
  every next state and a full-batch pass for its ``value_loss``
  (``critic.SHARED_VALUES = False``), the critic's minibatch gradients by autograd
  (``critic.DIRECT_GRADIENTS = False``) and the per-tensor Adam loop (``foreach=False``,
  in the update timings);
* ``new``: the batch cut to its longest episode (``trim=True``, the default), the KL on
  the packed valid states, the standard categorical actor's network called directly,
  ``V(s_{t+1})`` from the following step's ``V(s)`` and ``value_loss`` from the fit's
  last pass, the tanh-MLP critic's gradients written out by hand, Adam's ``foreach``
  kernels (the defaults);
* ``autograd``: the new path with the critic's gradients by autograd
  (``--reference autograd`` times it in place of ``old``, to isolate that change).

``--value-max-states K`` (and ``--max-samples M``) adds a third path, ``capped``: the new
path with the critic's ``value_max_states = K`` (and LEM's ``max_samples = M``), beyond
the paper; they change numerics once the batch holds more than K (M) valid states, so
the ``same`` column compares old and new only and the capped path's outcomes are checked
by ``bench_solve.py --variant``.

With ``--solve-seeds`` it then trains each preset to its solve threshold on those seeds
with each path (``--stop-when-solved``) and prints wall seconds, env steps to solve and
the env-limited time (env steps / the raw gymnasium rate of the same env copies,
measured in the same run by :func:`common.raw_vector_env_fps`).

    python benchmarks/bench_update_cost.py
    python benchmarks/bench_update_cost.py --runs lem:lunarlander:default --states 20,60,100
    python benchmarks/bench_update_cost.py --solve-seeds 0,1 --csv /tmp/update_cost.csv
"""

from __future__ import annotations

import argparse
import copy
import csv
import functools
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from bench_profile import provenance, resolve_preset  # noqa: E402
from common import parse_overrides, raw_vector_env_fps  # noqa: E402

import torchrl_em.functional.policy as policy_module
import torchrl_em.optimizers.critic as critic_module
import torchrl_em.optimizers.trust_region as trust_region
from torchrl_em import train
from torchrl_em.data.episodes import EpisodeRepository
from torchrl_em.optimizers.cbem import CBEM
from torchrl_em.optimizers.lem import LEM
from torchrl_em.optimizers.trpo import TRPO

DEFAULT_RUNS = "lem:lunarlander:default,cbem:lunarlander:default"
#: the switches of each code path
PATHS = {
    "old": dict(trim=False, packed=False, lean=False, shared=False, direct=False, foreach=False),
    "new": dict(trim=True, packed=True, lean=True, shared=True, direct=True, foreach=True),
    "autograd": dict(trim=True, packed=True, lean=True, shared=True, direct=False, foreach=True),
    # + the critic's value_max_states
    "capped": dict(trim=True, packed=True, lean=True, shared=True, direct=True, foreach=True),
}


def set_path(path: str, repository: EpisodeRepository | None = None) -> None:
    switches = PATHS[path]
    trust_region.PACKED_STATES = switches["packed"]
    policy_module.LEAN_ACTORS = switches["lean"]
    critic_module.SHARED_VALUES = switches["shared"]
    critic_module.DIRECT_GRADIENTS = switches["direct"]
    if repository is not None:
        repository.trim = switches["trim"]


def set_foreach(update, path: str) -> None:
    """Adam's (or SGD's) ``foreach`` kernels on the update's optimizers, as the path says
    (the same floats either way)."""
    critic = getattr(update, "critic", None)
    optimizers = [getattr(update, "optimizer", None), getattr(critic, "optimizer", None)]
    for optimizer in optimizers:
        for group in getattr(optimizer, "param_groups", []):
            if "foreach" in group:
                group["foreach"] = PATHS[path]["foreach"]


def caps_of(update) -> dict:
    """The update's own ``value_max_states`` / ``max_samples`` (where it has them)."""
    caps = {}
    critic = getattr(update, "critic", None)
    if critic is not None:
        caps["value_max_states"] = critic.max_states
    if isinstance(update, LEM):
        caps["max_samples"] = update.max_samples
    return caps


def set_caps(update, path: str, cap: dict, preset_caps: dict) -> None:
    """The ``capped`` path's caps (those given), the preset's own on the other paths."""
    chosen = {**preset_caps, **{k: v for k, v in cap.items() if v is not None}}
    caps = chosen if path == "capped" else preset_caps
    if "value_max_states" in caps:
        update.critic.max_states = caps["value_max_states"]
    if "max_samples" in caps:
        update.max_samples = caps["max_samples"]


def _policy(update):
    return update.loss_module if isinstance(update, LEM) else update.actor


def _snapshot(update, repository) -> dict:
    return {
        "stored": repository.buffer[:].clone(),
        "update": copy.deepcopy(update.state_dict()),
        "policy": copy.deepcopy(_policy(update).state_dict()),
    }


def _restore(update, state: dict) -> None:
    _policy(update).load_state_dict(state["policy"])
    update.load_state_dict(copy.deepcopy(state["update"]))


def _fingerprint(update) -> list[torch.Tensor]:
    modules = [_policy(update)]
    critic = getattr(update, "critic", None)
    if getattr(critic, "value_network", None) is not None:
        modules.append(critic.value_network)
    return [p.detach().clone() for m in modules for p in m.parameters()]


def _agree(a: tuple, b: tuple) -> bool:
    """Two timed updates ``(seconds, parameters, diagnostics, cpu)`` ended at the same
    parameters and KL, bit for bit."""
    same = all(torch.equal(x, y) for x, y in zip(a[1], b[1], strict=True))
    return same and torch.equal(a[2]["kl"], b[2]["kl"])


def kept_states(config, states: list[int]) -> tuple[object, int, list[dict]]:
    """Train ``config`` for ``max(states)`` iterations; the update object, the capacity
    and a snapshot at each iteration of ``states``."""
    captured: dict = {}
    undo = []

    def capture(cls, attr, key):
        original = getattr(cls, attr)

        @functools.wraps(original)
        def run(self, *args, **kwargs):
            captured[key] = self
            return original(self, *args, **kwargs)

        undo.append((cls, attr, original))
        setattr(cls, attr, run)

    capture(EpisodeRepository, "sample", "repository")
    for cls in (LEM, CBEM, TRPO):
        capture(cls, "step", "update")
    snapshots: list[dict] = []

    def callback(row: dict) -> None:
        if row["iteration"] in states and "update" in captured:
            snap = _snapshot(captured["update"], captured["repository"])
            snap["iteration"] = row["iteration"]
            snap["env_steps"] = row["env_steps"]
            snapshots.append(snap)

    set_path("new")
    try:
        train(config, progress=False, callback=callback)
    finally:
        for cls, attr, original in reversed(undo):
            setattr(cls, attr, original)
    return captured["update"], captured["repository"].capacity, snapshots


def time_paths(
    config, update, capacity: int, snapshots, repeats: int, paths=("old", "new"), cap=None
) -> list[dict]:
    """One row per (state, repeat, path): update seconds and whether old and new agree."""
    rows = []
    cap = cap or {}
    preset_caps = caps_of(update)
    for snap in snapshots:
        repository = EpisodeRepository(capacity, config.max_steps)
        repository.buffer.extend(snap["stored"])
        mask = snap["stored"].get(("collector", "mask"))
        for r in range(repeats):
            order = paths[r % len(paths) :] + paths[: r % len(paths)]  # each goes first in turn
            results = {}
            for path in order:
                _restore(update, snap)
                set_path(path, repository)
                set_foreach(update, path)
                set_caps(update, path, cap, preset_caps)
                torch.manual_seed(1000 + r)
                t0, c0 = time.perf_counter(), time.process_time()
                out = update.step(repository.sample(config.mu))
                seconds = time.perf_counter() - t0
                cpu = time.process_time() - c0
                results[path] = (seconds, _fingerprint(update), out, cpu)

            same = _agree(results[paths[0]], results["new"])
            # the caps bind only beyond their sizes: below them the capped path is the new one
            capped_same = _agree(results["new"], results["capped"]) if "capped" in results else None
            for path in paths:
                rows.append(
                    {
                        "iteration": snap["iteration"],
                        "env_steps": snap["env_steps"],
                        "episodes": int(mask.shape[0]),
                        "valid_steps": int(mask.sum()),
                        "t_max": int(mask.sum(-1).max()),
                        "repeat": r,
                        "path": path,
                        "update_seconds": results[path][0],
                        "update_cpu_seconds": results[path][3],
                        "same_result": same,
                        "capped_same_as_new": capped_same,
                    }
                )
    set_path("new")
    set_foreach(update, "new")
    set_caps(update, "new", cap, preset_caps)
    return rows


def solve_times(config_of, seeds: list[int], paths=tuple(PATHS)) -> list[dict]:
    """Train ``config_of(seed)`` to the solve threshold on each seed with each path; wall
    seconds, env steps, update and collection seconds, and the env-limited time."""
    config = config_of(seeds[0])
    fps = raw_vector_env_fps(config.env, config.num_envs, config.max_steps)
    rows = []
    for seed in seeds:
        for path in paths:
            original = EpisodeRepository.sample

            @functools.wraps(original)
            def sample(self, mu, _path=path, _original=original):
                set_path(_path, self)
                return _original(self, mu)

            EpisodeRepository.sample = sample
            try:
                set_path(path)
                t0, c0 = time.perf_counter(), time.process_time()
                result = train(config_of(seed), progress=False, stop_when_solved=True)
                wall = time.perf_counter() - t0
                cpu = time.process_time() - c0
            finally:
                EpisodeRepository.sample = original
                set_path("new")
            last = result.rows[-1]
            solved = any(r.get("solved") for r in result.rows)
            steps = last["env_steps"]
            rows.append(
                {
                    "seed": seed,
                    "path": path,
                    "solved": solved,
                    "env_steps": steps,
                    "wall_seconds": wall,
                    "cpu_seconds": cpu,
                    "update_seconds": sum(r["update_seconds"] for r in result.rows),
                    "collect_seconds": sum(r["collect_seconds"] for r in result.rows),
                    "raw_env_fps": fps,
                    "env_limited_seconds": steps / fps,
                }
            )
    return rows


def update_table(run, algo, env, name, overrides, states, args, prov) -> list[dict]:
    """Train, keep the states, time both paths on each; print the table; the CSV rows."""
    out_rows = []
    config = resolve_preset(
        algo, env, name, **{**overrides, "iterations": max(states), "seed": args.seed}
    )
    update, capacity, snapshots = kept_states(config, states)
    cap = dict(value_max_states=args.value_max_states, max_samples=args.max_samples)
    capped = any(v is not None for v in cap.values())
    ref = args.reference
    paths = (ref, "new", "capped") if capped else (ref, "new")
    rows = time_paths(config, update, capacity, snapshots, args.repeats, paths, cap)
    print(f"\n### {run} (seed {args.seed}; {args.repeats} timed updates per state and path)")
    label = ", ".join(f"{k} {v}" for k, v in cap.items() if v is not None)
    print(
        f"| iteration | env steps | valid steps N | T_max | {ref} s | new s | {ref} / new "
        f"| {ref} CPU s | new CPU s | {ref} / new (CPU) | same result |"
        + (f" capped ({label}) CPU s | {ref} / capped (CPU) | capped = new |" if capped else "")
    )
    print("|---" * (14 if capped else 11) + "|")
    for it in states:
        here = [r for r in rows if r["iteration"] == it]
        if not here:
            continue
        old = statistics.median(r["update_seconds"] for r in here if r["path"] == ref)
        new = statistics.median(r["update_seconds"] for r in here if r["path"] == "new")
        old_cpu = statistics.median(r["update_cpu_seconds"] for r in here if r["path"] == ref)
        new_cpu = statistics.median(r["update_cpu_seconds"] for r in here if r["path"] == "new")
        same = all(r["same_result"] for r in here)
        h = here[0]
        extra = ""
        if capped:
            capped_cpu = statistics.median(
                r["update_cpu_seconds"] for r in here if r["path"] == "capped"
            )
            capped_same = all(r["capped_same_as_new"] for r in here)
            extra = f" {capped_cpu:.3f} | {old_cpu / capped_cpu:.2f} | {capped_same} |"
        print(
            f"| {it} | {h['env_steps']} | {h['valid_steps']} | {h['t_max']} | {old:.3f} | "
            f"{new:.3f} | {old / new:.2f} | {old_cpu:.3f} | {new_cpu:.3f} | "
            f"{old_cpu / new_cpu:.2f} | {same} |" + extra
        )
    for key in ("update_seconds", "update_cpu_seconds"):
        old = statistics.median(r[key] for r in rows if r["path"] == ref)
        new = statistics.median(r[key] for r in rows if r["path"] == "new")
        print(
            f"median {key} over states: {ref} {old:.3f}, new {new:.3f}, {ref} / new {old / new:.2f}"
        )
    for r in rows:
        out_rows.append({"run": run, "kind": "update", "seed": args.seed, **r, **prov})
    return out_rows


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--runs", default=DEFAULT_RUNS, help="algo:env:preset[:overrides],...")
    parser.add_argument(
        "--states", default="20,50,80", help="iterations at which the state is kept"
    )
    parser.add_argument("--repeats", type=int, default=3, help="timed updates per state/path")
    parser.add_argument("--seed", type=int, default=0, help="seed of the training run")
    parser.add_argument(
        "--value-max-states",
        type=int,
        default=None,
        help="add the path 'capped': the new one with the critic's value_max_states",
    )
    parser.add_argument(
        "--max-samples", type=int, default=None, help="LEM's max_samples on the path 'capped'"
    )
    parser.add_argument(
        "--reference",
        default="old",
        choices=("old", "autograd"),
        help="the path timed against 'new': 'old' (every earlier code path) or 'autograd' "
        "(only the critic's gradients by autograd)",
    )
    parser.add_argument("--solve-seeds", default="", help="seeds to train to the solve (slow)")
    parser.add_argument(
        "--solve-paths",
        default="old,new",
        help="paths of the solve runs (run one per process to time them side by side)",
    )
    parser.add_argument(
        "--no-update-timing", action="store_true", help="only the solve runs (--solve-seeds)"
    )
    parser.add_argument("--csv", type=Path, default=None, help="write the rows to this CSV")
    parser.add_argument("--note", default="", help="provenance note for the CSV")
    args = parser.parse_args()
    torch.set_num_threads(1)
    states = sorted(int(s) for s in args.states.split(","))
    out_rows = []
    prov = provenance()
    for run in args.runs.split(","):
        algo, env, name, *extra = run.split(":")
        overrides = parse_overrides(extra)
        if not args.no_update_timing:
            out_rows += update_table(run, algo, env, name, overrides, states, args, prov)
        sys.stdout.flush()
        if args.solve_seeds:
            seeds = [int(s) for s in args.solve_seeds.split(",")]
            config_of = functools.partial(resolve_preset, algo, env, name, **overrides)
            solves = solve_times(
                lambda seed, of=config_of: of(seed=seed), seeds, args.solve_paths.split(",")
            )
            print(f"\n#### {run}: to the solve threshold")
            print(
                "| seed | path | solved | env steps | wall s | CPU s | update s | collect s "
                "| env-limited s | wall / env-limited |"
            )
            print("|---" * 10 + "|")
            for s in solves:
                print(
                    f"| {s['seed']} | {s['path']} | {s['solved']} | {s['env_steps']} | "
                    f"{s['wall_seconds']:.0f} | {s['cpu_seconds']:.0f} | {s['update_seconds']:.0f} | "
                    f"{s['collect_seconds']:.0f} | {s['env_limited_seconds']:.1f} | "
                    f"{s['wall_seconds'] / s['env_limited_seconds']:.1f} |"
                )
            for s in solves:
                out_rows.append({"run": run, "kind": "solve", **s, **prov})
            sys.stdout.flush()
    if args.csv is not None:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        fields: list[str] = []
        for row in out_rows:
            fields += [k for k in row if k not in fields]
        with args.csv.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=[*fields, "note"])
            writer.writeheader()
            for row in out_rows:
                writer.writerow({**row, "note": args.note})


if __name__ == "__main__":
    main()
