"""Where the time of one training iteration goes, per part of collection and of the update.

Runs the real training loop (:func:`torchrl_em.train`) with timing wrappers
monkeypatched around the library's pieces (the library itself is not instrumented) and
prints, per preset, the **median over the measured iterations** of the milliseconds per
iteration of each part (and the mean), after ``--skip`` warm-up iterations that fill the
repository with episodes of the policy being trained:

* collection: gymnasium vector-env ``step``/``reset`` (the raw env), the policy forward in
  the collector, episode assembly + repository (``EpisodeRepository.extend``), and the
  rest of TorchRL's collector (``collector overhead`` = collection - the three above);
* the update: repository ``sample``; the critic (``credit="gae"``, TRPO): its advantages
  (``V`` forward + GAE) and its fit (minibatch Adam epochs; its backward passes and
  optimizer steps are inside it); LEM: the reference policy forward, the loss epochs of
  the lambda tries (loss forward, backward, optimizer step inside them), the KL check of
  each try, the backtracking line search; CBEM / TRPO: the reference policy, the segment
  split, the scores ``U``, the eq. 8-12 Gram/``eigh`` gradient, the Fisher-vector-product
  setup (KL graph), each Fisher-vector product, CG's own vector algebra, the line search.
  ``other`` is the rest of the update (median of the per-iteration remainders).

and the sizes the update computes on: the valid steps ``N`` of the sampled ``[mu, T]``
batch, its padded fraction ``1 - N / (mu T)`` (what a pass over the padded batch wastes),
the longest stored episode ``T_max``, and the rows fed through the actor's and the
critic's first layer per valid step (``actor_rows_per_valid_step``: how many passes over
the valid steps the update makes; ``actor_padded_fraction``: the fraction of those rows
that were padding; the segments of CBEM's scores are counted as ``n L`` rows).

    python benchmarks/bench_profile.py --runs lem:cartpole:paper,cbem:lunarlander:paper
    python benchmarks/bench_profile.py --runs lem:lunarlander:gae-T1000-rank-fast \\
        --skip 20 --iterations 5 --csv benchmarks/results/profile/update_profile.csv
    python benchmarks/bench_profile.py --runs cbem:lunarlander:gae-T1000-rank:cbem.gram_precision=float32
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import functools
import os
import platform
import statistics
import subprocess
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

import torchrl_em.functional.policy as policy_module
import torchrl_em.optimizers.cbem as cbem_module
import torchrl_em.optimizers.lem as lem_module
import torchrl_em.optimizers.trpo as trpo_module
import torchrl_em.optimizers.trust_region as trust_region
import torchrl_em.trainers.recorder as recorder_module
from torchrl_em import preset, train
from torchrl_em.data.episodes import MASK_KEY, EpisodeRepository
from torchrl_em.objectives.lem import LEMLoss
from torchrl_em.optimizers.critic import ValueBaseline
from torchrl_em.optimizers.lem import LEM
from torchrl_em.optimizers.trpo import TRPO

#: the timer of every part (``--clock``); ``time.process_time`` counts only this process's
#: CPU time, which other jobs on a shared machine inflate far less than wall time.
clock = time.perf_counter

DEFAULT_RUNS = (
    "lem:cartpole:paper,lem:cartpole:tuned,cbem:cartpole:paper,cbem:cartpole:tuned,"
    "trpo:cartpole:paper,lem:lunarlander:paper,cbem:lunarlander:paper,trpo:lunarlander:paper"
)
#: the presets the update-cost work is about (``--runs recommended``)
RECOMMENDED_RUNS = (
    "lem:lunarlander:default,cbem:lunarlander:default,trpo:lunarlander:default,"
    "ppo:lunarlander:default,lem:bipedalwalker-t200:default,cbem:bipedalwalker-t200:default"
)


def resolve_preset(algo: str, env: str, name: str, **overrides):
    """:func:`preset` of the package or, failing that, of the experimental presets in
    ``benchmarks/configs/<algo>.yaml`` (LEM's LunarLander ``capped``), following a
    preset's rename (``gae-T1000-rank-fast`` on ``lunarlander`` is now ``default``) where
    the library records one."""
    try:
        return preset(algo, env, name, **overrides)
    except ValueError:
        try:
            from torchrl_em.config.presets import renamed_presets
        except ImportError:
            raise
        renamed = renamed_presets().get((algo, env, name))
        if renamed is not None:
            env, name, where = renamed
            if where == "package":
                return preset(algo, env, name, **overrides)
        experimental = Path(__file__).parent / "configs" / f"{algo}.yaml"
        return preset(algo, env, name, preset_file=experimental, **overrides)


#: parts that hold no other top-level part: their sum plus ``other`` is the update
TOP_LEVEL = (
    "update: repository sample",
    "update: critic advantages (V + GAE)",
    "update: critic fit",
    "update: reference policy",
    "update: LEM loss epochs",
    "update: LEM KL check (search)",
    "update: backtracking line search",
    "update: segments (credit=gae)",
    "update: scores U",
    "update: Gram/eigh gradient (eq. 8-12)",
    "update: FVP setup (KL graph)",
    "update: CG (incl. its FVPs)",
    "update: TRPO policy forward (reference, surrogate gradient)",
)


class Timers:
    """Seconds and call counts per named part, snapshotted at every iteration boundary.

    ``active`` holds the parts running now: a part named in ``skip_inside`` of another is
    not timed while that one runs (so that ``backward`` inside the critic's fit is the
    fit's, not the policy loss's)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.sizes: dict[str, float] = defaultdict(float)
        self.snapshots: list[tuple[dict, dict, dict]] = []
        self.in_update = False
        self.active: dict[str, int] = defaultdict(int)

    def wrap(self, name: str, fn, *, unless: tuple[str, ...] = (), in_update: bool = False):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if name.startswith("collect") and self.in_update:
                return fn(*args, **kwargs)  # e.g. the policy evaluated by an update
            if in_update and not self.in_update:
                return fn(*args, **kwargs)  # e.g. a backward pass outside the update
            if any(self.active[u] for u in unless) or self.active[name]:
                return fn(*args, **kwargs)  # counted by the enclosing part
            self.active[name] += 1
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] += clock() - t0
                self.calls[name] += 1
                self.active[name] -= 1

        return timed

    def snapshot(self) -> None:
        self.snapshots.append((dict(self.seconds), dict(self.calls), dict(self.sizes)))


def _first_linear(module) -> torch.nn.Module | None:
    if module is None:
        return None
    for sub in module.modules():
        if isinstance(sub, torch.nn.Linear):
            return sub
    return None


@contextlib.contextmanager
def patched(timers: Timers):
    """Install the timing wrappers; undo them on exit."""
    undo = []
    hooked: set[int] = set()

    def patch(owner, attr, name, wrapper=None, **kwargs):
        original = getattr(owner, attr, None)
        if original is None:  # a name this version of the library does not have
            return
        undo.append((owner, attr, original))
        setattr(owner, attr, (wrapper or functools.partial(timers.wrap, **kwargs))(name, original))

    # collection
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

    # the critic
    fit = "update: critic fit"
    patch(ValueBaseline, "advantages", "update: critic advantages (V + GAE)")
    patch(GAE, "forward", "update: GAE (inside advantages)")
    patch(ValueBaseline, "fit", fit)
    patch(TRPO, "_fit_value", fit)  # older versions

    # LEM (read-only here: the wrappers time lem.py's pieces, they change nothing)
    epochs = "update: LEM loss epochs"
    search_kl = "update: LEM KL check (search)"
    line_search = "update: backtracking line search"
    patch(LEM, "_take_steps", epochs)
    patch(LEM, "_reference_log_prob_graph", "update: reference policy")
    patch(LEM, "_policy", "update: reference policy", unless=(epochs, line_search, search_kl))
    patch(LEM, "_state_kl", search_kl, unless=(line_search,))
    patch(LEMLoss, "forward", "update: loss forward (inside epochs)")
    inside = dict(unless=(fit,), in_update=True)
    patch(torch.Tensor, "backward", "update: policy loss backward (inside epochs)", **inside)
    for opt in (torch.optim.Adam, torch.optim.SGD):
        patch(opt, "step", "update: policy optimizer step (inside epochs)", **inside)
    patch(lem_module, "backtracking_line_search", line_search)

    # CBEM / TRPO
    patch(cbem_module, "policy_distribution", "update: reference policy")
    patch(
        trpo_module,
        "policy_distribution",
        "update: TRPO policy forward (reference, surrogate gradient)",
        unless=(line_search,),
    )
    patch(cbem_module, "trajectory_scores", "update: scores U")
    patch(cbem_module, "split_into_segments", "update: segments (credit=gae)")
    for attr in ("bayesian_quadrature_gradient", "bayesian_quadrature"):  # old / new name
        patch(cbem_module, attr, "update: Gram/eigh gradient (eq. 8-12)")
    for attr in ("conjugate_gradient", "_conjugate_gradient"):  # the engine calls the latter
        patch(trust_region, attr, "update: CG (incl. its FVPs)")
    patch(trust_region, "backtracking_line_search", line_search)

    def record_segments(name, split):
        @functools.wraps(split)
        def run(*args, **kwargs):
            segments, trajectory, start = split(*args, **kwargs)
            if timers.in_update:
                timers.sizes["segment_rows"] += segments.numel()
                timers.sizes["segment_valid"] += float(segments.get(kwargs["mask_key"]).sum())
            return segments, trajectory, start

        return run

    patch(cbem_module, "split_into_segments", "", record_segments)

    def count_rows(counter):
        def hook(module, args):
            if timers.in_update and not timers.active["update: scores U"]:
                timers.sizes[counter] += args[0].shape[:-1].numel()

        return hook

    def install_hooks(update) -> None:
        if id(update) in hooked:
            return
        hooked.add(id(update))
        actor = getattr(update, "actor", None)
        if actor is None and hasattr(update, "loss_module"):
            actor = update.loss_module.actor_network
        critic = getattr(update, "critic", None)
        value_network = getattr(critic, "value_network", None)
        for module, counter in ((actor, "actor_rows"), (value_network, "critic_rows")):
            layer = _first_linear(module)
            if layer is not None:
                layer.register_forward_pre_hook(count_rows(counter))

    def update_step(name, step):
        @functools.wraps(step)
        def run(self, batch, *args, **kwargs):
            install_hooks(self)
            mask = batch.get(MASK_KEY, None)
            if mask is not None and batch.batch_dims == 2:
                timers.sizes["batch_slots"] += mask.numel()
                timers.sizes["batch_valid"] += float(mask.sum())
                lengths = mask.sum(-1)
                timers.sizes["t_max"] += float(lengths.max())
                timers.sizes["t"] += mask.shape[-1]
                timers.sizes["episodes"] += mask.shape[0]
            timers.in_update = True
            try:
                return step(self, batch, *args, **kwargs)
            finally:
                timers.in_update = False
                timers.sizes["updates"] += 1

        return run

    for cls in (LEM, cbem_module.CBEM, TRPO):
        patch(cls, "step", "", update_step)
    try:
        from torchrl_em.baselines.ppo import PPO
    except ImportError:
        PPO = None
    if PPO is not None:
        patch(PPO, "step", "", update_step)

    def fvp_factory(name, factory):
        @functools.wraps(factory)
        def build(*args, **kwargs):
            t0 = clock()
            fvp = factory(*args, **kwargs)
            timers.seconds["update: FVP setup (KL graph)"] += clock() - t0
            timers.calls["update: FVP setup (KL graph)"] += 1
            return timers.wrap("update: FVP product (inside CG)", fvp)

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


def _deltas(snapshots, index: int) -> list[dict]:
    """Per-iteration increments of snapshot component ``index`` (seconds, calls, sizes)."""
    out = []
    for before, after in zip(snapshots, snapshots[1:], strict=False):
        a, b = before[index], after[index]
        out.append({k: b.get(k, 0.0) - a.get(k, 0.0) for k in b})
    return out


def profile(
    algo: str, env: str, name: str, iterations: int, skip: int, engine: dict, **overrides
) -> dict:
    """Median (and mean) ms per measured iteration of each part, sizes, loop totals."""
    if engine and algo in ("cbem", "trpo"):
        overrides[algo] = {**overrides.get(algo, {}), **engine}
    config = resolve_preset(algo, env, name, iterations=iterations + skip, **overrides)
    timers = Timers()
    with patched(timers):
        result = train(config, progress=False)
        timers.snapshot()
    # snapshot k is taken before iteration k + 1 collects; the last one after the loop
    snaps = timers.snapshots[skip:]
    seconds = _deltas(snaps, 0)[:iterations]
    calls = _deltas(snaps, 1)[:iterations]
    sizes = _deltas(snaps, 2)[:iterations]
    rows = result.rows[skip : skip + iterations]
    n = len(rows)
    collect = [r["collect_seconds"] * 1e3 for r in rows]
    update = [r["update_seconds"] * 1e3 for r in rows]
    per_iter: dict[str, list[float]] = defaultdict(list)
    inner = ("collect: env step (gymnasium)", "collect: policy forward")
    inner += ("collect: episode assembly + repository",)
    for i in range(n):
        ms = {k: v * 1e3 for k, v in seconds[i].items()}
        ms["collect: collector overhead (rest)"] = collect[i] - sum(ms.get(k, 0.0) for k in inner)
        ms["update: other"] = update[i] - sum(ms.get(k, 0.0) for k in TOP_LEVEL)
        for k, v in ms.items():
            per_iter[k].append(v)
    parts = {k: (statistics.median(v), statistics.fmean(v)) for k, v in per_iter.items()}
    call_counts = {k: statistics.fmean(c.get(k, 0.0) for c in calls) for k in per_iter}
    total = {k: sum(s.get(k, 0.0) for s in sizes) for k in set().union(*sizes)}
    updates = max(total.get("updates", 0.0), 1.0)
    valid = total.get("batch_valid", 0.0)
    size = {
        "episodes_per_update": total.get("episodes", 0.0) / updates,
        "T": total.get("t", 0.0) / updates,
        "T_max_mean": total.get("t_max", 0.0) / updates,
        "valid_steps_per_update": valid / updates,
        "batch_padded_fraction": 1 - valid / total["batch_slots"] if valid else float("nan"),
    }
    if valid:
        size["actor_rows_per_valid_step"] = (
            total.get("actor_rows", 0.0) + total.get("segment_rows", 0.0)
        ) / valid
        size["critic_rows_per_valid_step"] = total.get("critic_rows", 0.0) / valid
        # rows fed to the actor that were padding: only the segments of the scores are
        # padded (every other actor pass is on the valid steps: checked against N)
        actor_rows = total.get("actor_rows", 0.0) + total.get("segment_rows", 0.0)
        padded = total.get("segment_rows", 0.0) - total.get("segment_valid", 0.0)
        size["actor_padded_fraction"] = padded / actor_rows if actor_rows else float("nan")
        size["critic_padded_fraction"] = 0.0 if total.get("critic_rows") else float("nan")
    return {
        "parts": parts,
        "calls": call_counts,
        "sizes": size,
        "collect_ms": statistics.median(collect),
        "update_ms": statistics.median(update),
        "update_ms_values": update,
        "steps_per_iteration": config.batch_steps,
        "num_envs": config.num_envs,
        "tries": statistics.fmean(r.get("tries", 0) or 0 for r in rows) if algo == "lem" else None,
        "iterations": n,
        "skip": skip,
    }


def print_profile(label: str, prof: dict) -> None:
    parts, calls, sizes = prof["parts"], prof["calls"], prof["sizes"]
    total = prof["collect_ms"] + prof["update_ms"]
    print(
        f"\n### {label}  (b = {prof['steps_per_iteration']}, {prof['num_envs']} env copies; "
        f"median iteration: collection {prof['collect_ms']:.0f} ms + update "
        f"{prof['update_ms']:.0f} ms over {prof['iterations']} iterations after "
        f"{prof['skip']}" + (f"; {prof['tries']:.1f} lambda tries" if prof["tries"] else "") + ")"
    )
    print("sizes: " + ", ".join(f"{k} {v:.3g}" for k, v in sizes.items()))
    print("| part | median ms / iteration | mean | share | calls / iteration | ms / call |")
    print("|---|---|---|---|---|---|")
    for key in sorted(parts, key=lambda k: (not k.startswith("collect"), -parts[k][0])):
        med, mean = parts[key]
        if abs(mean) < 0.05 and key != "update: other":
            continue
        n = calls.get(key)
        per = f"{mean / n:.2f}" if n else ""
        print(
            f"| {key} | {med:.1f} | {mean:.1f} | {100 * med / total:.0f}% | "
            f"{'' if not n else f'{n:.1f}'} | {per} |"
        )


def provenance() -> dict:
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
        ).stdout.strip()
    except OSError:
        commit = ""
    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return {"commit": commit, "cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__}


CSV_FIELDS = (
    "run",
    "kind",
    "name",
    "median",
    "mean",
    "share_of_iteration",
    "calls_per_iteration",
    "warmup_iterations",
    "measured_iterations",
    "clock",
    "commit",
    "cpu",
    "cores",
    "torch",
    "note",
)


def csv_rows(label: str, prof: dict, clock_name: str, note: str) -> list[dict]:
    common = dict(
        run=label,
        warmup_iterations=prof["skip"],
        measured_iterations=prof["iterations"],
        clock=clock_name,
        note=note,
        **provenance(),
    )
    total = prof["collect_ms"] + prof["update_ms"]
    rows = [
        dict(common, kind="ms", name="iteration: collection", median=prof["collect_ms"]),
        dict(common, kind="ms", name="iteration: update", median=prof["update_ms"]),
    ]
    for key, (med, mean) in sorted(prof["parts"].items()):
        if abs(mean) < 0.05 and key != "update: other":
            continue
        rows.append(
            dict(
                common,
                kind="ms",
                name=key,
                median=round(med, 2),
                mean=round(mean, 2),
                share_of_iteration=round(med / total, 4),
                calls_per_iteration=round(prof["calls"].get(key, 0.0), 2),
            )
        )
    for key, value in prof["sizes"].items():
        rows.append(dict(common, kind="size", name=key, median=round(value, 4)))
    if prof["tries"]:
        rows.append(dict(common, kind="size", name="lambda_tries", median=prof["tries"]))
    return rows


def _path_of(run: str) -> tuple[str, str]:
    """``"lem lunarlander default [old path]"`` -> ``("lem lunarlander default", "old")``."""
    if run.endswith(" path]") and " [" in run:
        label, _, path = run.rpartition(" [")
        return label, path.split()[0]
    return run, "new"


def render_readme(csv_path: Path, readme: Path, commands: list[str]) -> None:
    """A README of ``csv_path``: per preset and warm-up, the median milliseconds per
    iteration of each part on the old and the new code path, and the batch sizes."""
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    groups: dict[tuple[str, str], dict] = {}
    for row in rows:
        label, path = _path_of(row["run"])
        group = groups.setdefault((label, row["warmup_iterations"]), {"ms": {}, "size": {}})
        group[row["kind"]].setdefault(row["name"], {})[path] = float(row["median"])
    first = rows[0] if rows else {}
    lines = [
        "# Where an iteration's time goes (generated by `benchmarks/bench_profile.py`)",
        "",
        "Median milliseconds per iteration of each part of collection and of the update "
        "(medians over the measured iterations after the warm-up; the `mean` column of "
        "`update_profile.csv` has the means), on the *old* code path (the stored `[mu, T]` "
        "batch, the trust-region KL on the padded batch, the actor through TorchRL's "
        "`get_dist` with the LEM loss swapping its parameters in on every call) and the "
        "*new* one (the batch cut to its longest episode, the KL on the packed valid "
        "states, the categorical actor's network called directly). Both paths compute the "
        "same floats, so a preset trains identically on either and the two columns time "
        "the same iterations. Parts marked *inside* are contained in the part above them; "
        "`other` is what the named update parts leave out. A shared machine makes single "
        "numbers noisy (tens of percent); the old and new columns ran at the same time.",
        "",
        f"Machine: {first.get('cpu', '?')}, {first.get('cores', '?')} cores, torch "
        f"{first.get('torch', '?')}, commit {first.get('commit', '?')}, clock "
        f"{first.get('clock', '?')}; {first.get('note', '')}.",
        "",
        "Commands:",
        "",
        *[f"    {c}" for c in commands],
        "",
        "Sizes: `valid_steps_per_update` N; `T` the time axis the update got (the stored "
        "T on the old path, the longest episode of the batch on the new); `T_max_mean` the "
        "longest episode of the batch; `batch_padded_fraction` = 1 - N / (mu T), what a "
        "pass over the `[mu, T]` batch (GAE, the KL terms, the scatter of the policy's "
        "outputs) spends on padding; "
        "`actor_rows_per_valid_step` / `critic_rows_per_valid_step`: rows fed through the "
        "first layer of the actor / critic per valid step (passes over the valid steps; "
        "`actor_padded_fraction` of them padding: only the last segment of each episode in "
        "CBEM's scores is padded, every other actor and critic pass runs on the valid "
        "steps only).",
    ]
    for (label, warmup), group in groups.items():
        ms, size = group["ms"], group["size"]
        paths = [p for p in ("old", "new") if any(p in v for v in ms.values())]
        lines += ["", f"## {label}, after {warmup} warm-up iterations", ""]
        lines += ["| part | " + " | ".join(f"{p} ms" for p in paths) + " |"]
        lines += ["|---" * (len(paths) + 1) + "|"]

        def order(name: str, ms=ms) -> tuple:
            head = name.startswith("iteration")
            return (not head, not name.startswith("collect"), -max(ms[name].values()))

        for name in sorted(ms, key=order):
            cells = [f"{ms[name][p]:.1f}" if p in ms[name] else "" for p in paths]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        if size and any(v for v in size.get("valid_steps_per_update", {}).values()):
            lines += ["", "| size | " + " | ".join(paths) + " |", "|---" * (len(paths) + 1) + "|"]
            for name in size:
                cells = [f"{size[name][p]:.3g}" if p in size[name] else "" for p in paths]
                lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += _update_cost_section(csv_path.parent / "update_cost.csv")
    lines += _kernels_section(csv_path.parent / "kernels.csv")
    readme.write_text("\n".join(lines) + "\n")


def _update_cost_section(path: Path) -> list[str]:
    """The old/new table of ``benchmarks/bench_update_cost.py``'s CSV, if there is one."""
    if not path.exists():
        return []
    with path.open() as f:
        rows = list(csv.DictReader(f))
    lines = [
        "",
        "## Update seconds per iteration, old path against new (`bench_update_cost.py`)",
        "",
        "Each kept training state restored and updated on each path with the same seed, "
        "alternating which path goes first; medians over the repeats. CPU seconds are "
        "this process's (wall seconds on a shared machine wait for a core). `same` says "
        "whether both paths ended at the same parameters and KL, bit for bit. Where a "
        "run has the `capped` path (`--value-max-states`, `--max-samples`: the new path "
        "with the critic's `value_max_states` and LEM's `max_samples`, beyond the paper, "
        "which change numerics once the batch outgrows them), its CPU seconds and the "
        "ratio to the old path follow.",
        "",
        "| run | commit | iteration | valid steps N | T_max | old CPU s | new CPU s | old / new "
        "| old wall s | new wall s | same | capped CPU s | old / capped |",
        "|---" * 13 + "|",
    ]
    updates = [r for r in rows if r["kind"] == "update"]
    keys = sorted({(r["run"], r["commit"], int(r["iteration"])) for r in updates})
    for run, commit, iteration in keys:
        here = [
            r
            for r in updates
            if (r["run"], r["commit"], int(r["iteration"])) == (run, commit, iteration)
        ]

        def med(path, key, here=here):
            values = [float(r[key]) for r in here if r["path"] == path]
            return statistics.median(values) if values else None

        old, new = med("old", "update_cpu_seconds"), med("new", "update_cpu_seconds")
        capped = med("capped", "update_cpu_seconds")
        same = all(r["same_result"] == "True" for r in here)
        tail = f"{capped:.3f} | {old / capped:.2f} |" if capped is not None else " | |"
        lines.append(
            f"| {run} | {commit} | {iteration} | {here[0]['valid_steps']} | {here[0]['t_max']} | "
            f"{old:.3f} | {new:.3f} | {old / new:.2f} | {med('old', 'update_seconds'):.3f} | "
            f"{med('new', 'update_seconds'):.3f} | {same} | " + tail
        )
    solves = [r for r in rows if r["kind"] == "solve"]
    if solves:
        lines += [
            "",
            "| run | seed | path | solved | env steps | wall s | CPU s | update s | collect s "
            "| env-limited s | wall / env-limited |",
            "|---" * 11 + "|",
        ]
        for r in solves:
            wall, limit = float(r["wall_seconds"]), float(r["env_limited_seconds"])
            lines.append(
                f"| {r['run']} | {r['seed']} | {r['path']} | {r['solved']} | {r['env_steps']} "
                f"| {wall:.0f} | {float(r['cpu_seconds']):.0f} | "
                f"{float(r['update_seconds']):.0f} | {float(r['collect_seconds']):.0f} | "
                f"{limit:.1f} | {wall / limit:.1f} |"
            )
    return lines


def _kernels_section(path: Path) -> list[str]:
    """The kernel classes and levers of ``benchmarks/bench_update_kernels.py``'s CSV."""
    if not path.exists():
        return []
    with path.open() as f:
        rows = list(csv.DictReader(f))
    first = rows[0] if rows else {}
    lines = [
        "",
        "## What bounds a large update (`bench_update_kernels.py`)",
        "",
        "One update of each kept state under `torch.profiler` (self CPU milliseconds per "
        "kernel class; the profiler itself slows kernels down, so the shares, not the "
        "milliseconds, are the measurement) and the matrix products' GFLOP/s; then the "
        "update timed on one thread against two levers, alternating which goes first, "
        "medians of the repeats: `threads2`, two torch threads (`--update-threads 2`), "
        "and `sigmoid_tanh`, every `nn.Tanh` replaced by `2 sigmoid(2x) - 1` (benchmark "
        "only: the same function to ~2e-7, not the same floats). `same`: the lever ends at "
        "the baseline's parameters and KL, bit for bit.",
        "",
        f"Commit {first.get('commit', '?')}, {first.get('cpu', '?')}, "
        f"{first.get('cores', '?')} cores, torch {first.get('torch', '?')}; "
        f"{first.get('note', '')}.",
        "",
        "| run | iteration | valid steps N | matrix products | tanh + its backward "
        "| optimizer steps | other kernels | matrix GFLOP/s | one thread s "
        "| threads2: x faster, same | sigmoid_tanh: x faster |",
        "|---" * 11 + "|",
    ]
    keys = list(dict.fromkeys((r["run"], r["commit"], r["iteration"]) for r in rows))
    for key in keys:
        here = [r for r in rows if (r["run"], r["commit"], r["iteration"]) == key]
        share = {r["name"]: float(r["share"]) for r in here if r["kind"] == "kernel"}
        lever = {r["name"]: r for r in here if r["kind"] == "lever"}
        gflops = next(float(r["gflops_per_s"]) for r in here if r["gflops_per_s"])
        tanh = share.get("tanh", 0.0) + share.get("tanh backward", 0.0)
        lines.append(
            f"| {key[0]} | {key[2]} | {here[0]['valid_steps']} "
            f"| {share.get('matrix products', 0.0):.0%} | {tanh:.0%} "
            f"| {share.get('optimizer step (Adam, own time)', 0.0):.0%} "
            f"| {share.get('other kernels', 0.0):.0%} | {gflops:.0f} "
            f"| {float(lever['baseline']['ms']) / 1e3:.2f} "
            f"| {float(lever['threads2']['baseline_over_lever']):.2f}, "
            f"{lever['threads2']['same_result']} "
            f"| {float(lever['sigmoid_tanh']['baseline_over_lever']):.2f} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--runs", default=DEFAULT_RUNS, help="algo:env:preset[:overrides],... or 'recommended'"
    )
    parser.add_argument("--iterations", type=int, default=0, help="measured (0: 20 / 4)")
    parser.add_argument("--skip", type=int, default=0, help="warm-up iterations (0: 3 / 2)")
    parser.add_argument(
        "--fvp", default=None, help="Fisher-vector product of the CBEM/TRPO engine, if supported"
    )
    parser.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    parser.add_argument("--max-steps", type=int, default=None, help="T (default the preset's)")
    parser.add_argument("--seed", type=int, default=None, help="the preset's seed if not given")
    parser.add_argument("--csv", type=Path, default=None, help="append the rows to this CSV")
    parser.add_argument("--note", default="", help="a provenance note for the CSV rows")
    parser.add_argument(
        "--render",
        type=Path,
        default=None,
        help="write README.md next to this profile CSV (no profiling); --command lines",
    )
    parser.add_argument("--command", action="append", default=[], help="for --render")
    parser.add_argument(
        "--path",
        choices=("new", "old"),
        default="new",
        help="old: the padded [mu, T] batch, the padded trust-region KL, TorchRL's get_dist "
        "(the code path bench_update_cost.py compares against)",
    )
    args = parser.parse_args()
    if args.render is not None:
        render_readme(args.render, args.render.parent / "README.md", args.command)
        return
    if args.path == "old":
        trust_region.PACKED_STATES = False
        policy_module.LEAN_ACTORS = False
        original_sample = EpisodeRepository.sample

        def untrimmed(self, mu):
            self.trim = False
            return original_sample(self, mu)

        EpisodeRepository.sample = untrimmed
    torch.set_num_threads(1)
    if args.clock == "cpu":
        global clock
        clock = time.process_time
        recorder_module.time = types.SimpleNamespace(perf_counter=time.process_time)
    print(f"clock: {args.clock}")
    engine = {"fvp": args.fvp} if args.fvp else {}
    runs = RECOMMENDED_RUNS if args.runs == "recommended" else args.runs
    for run in runs.split(","):
        algo, env, name, *extra = run.split(":")  # e.g. cbem:lunarlander:paper:cbem.delta=1e-3
        small = env == "cartpole"
        iterations = args.iterations or (20 if small else 4)
        skip = args.skip or (3 if small else 2)
        overrides = parse_overrides(extra)
        if args.max_steps is not None:
            overrides["max_steps"] = args.max_steps
        if args.seed is not None:
            overrides["seed"] = args.seed
        prof = profile(algo, env, name, iterations, skip, engine, **overrides)
        label = f"{algo} {env} {name}{''.join(' ' + e for e in extra)} [{args.path} path]"
        print_profile(label, prof)
        sys.stdout.flush()
        if args.csv is not None:
            args.csv.parent.mkdir(parents=True, exist_ok=True)
            new = not args.csv.exists()
            with args.csv.open("a", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=CSV_FIELDS)
                if new:
                    writer.writeheader()
                writer.writerows(csv_rows(label, prof, args.clock, args.note))


if __name__ == "__main__":
    main()
