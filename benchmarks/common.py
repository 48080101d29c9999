"""Shared pieces of the benchmark scripts: raw env throughput and resumable seed sweeps."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from torchrl_em.envs.make import _make_gym_env, env_spec
from torchrl_em.training.provenance import cpu_model


def _value(text: str):
    words = {"true": True, "false": False, "none": None}
    if text.lower() in words:
        return words[text.lower()]
    for kind in (int, float):
        with contextlib.suppress(ValueError):
            return kind(text)
    parts = text.lower().split("x")
    if len(parts) > 1 and all(p.isdigit() for p in parts):  # widths: 256x256
        return tuple(int(p) for p in parts)
    return text


def parse_overrides(items) -> dict:
    """``["num_envs=100", "cbem.hessian_subsample=5"]`` -> ``preset`` overrides; a dotted
    name sets a field of that algorithm's config section. Values are true / false / none,
    int, float, widths such as ``256x256`` (a tuple of ints: ``hidden=256x256``) or str."""
    overrides: dict = {}
    for item in items:
        name, value = item.split("=")
        section, _, field = name.rpartition(".")
        (overrides.setdefault(section, {}) if section else overrides)[field] = _value(value)
    return overrides


def bare_vector_env(env: str, num_envs: int, max_steps: int) -> gym.vector.SyncVectorEnv:
    """The gymnasium vector env under :func:`torchrl_em.envs.make_env`, without TorchRL:
    the same construction (SyncVectorEnv, copies capped at ``max_steps``), with
    gymnasium's own autoreset since nothing else resets it here."""
    gym_id = env_spec(env).gym_id
    return gym.vector.SyncVectorEnv([lambda: _make_gym_env(gym_id, max_steps)] * num_envs)


def raw_vector_env_fps(
    env: str, num_envs: int, max_steps: int, steps: int = 20_000, seed: int = 0
) -> float:
    """Frames/s of the bare gymnasium vector env (no torch) stepping random actions.

    The env of :func:`bare_vector_env`.
    """
    venv = bare_vector_env(env, num_envs, max_steps)
    venv.reset(seed=seed)
    venv.action_space.seed(seed)
    actions = [venv.action_space.sample() for _ in range(64)]
    n = steps // num_envs
    start = time.perf_counter()
    for i in range(n):
        venv.step(actions[i % 64])
    elapsed = time.perf_counter() - start
    venv.close()
    return n * num_envs / elapsed


def run_seeds(name: str, seeds, run_one, results_path: Path) -> dict:
    """Run ``run_one(seed) -> dict`` for each seed, saving after each (a rerun resumes)."""
    results = json.loads(results_path.read_text()) if results_path.exists() else {}
    for seed in seeds:
        key = f"{name}/seed{seed}"
        if key in results:
            print(f"{key}: cached")
            continue
        results[key] = run_one(seed)
        results_path.parent.mkdir(parents=True, exist_ok=True)
        results_path.write_text(json.dumps(results, indent=2))
        print(f"{key}: {results[key]}")
    return {k: v for k, v in results.items() if k.startswith(name + "/")}


def checkout_commit(tree: Path | None = None) -> str:
    """The short commit of the checkout ``tree`` (default: this one), ``+changes`` when
    the package's files differ from it: the provenance of a benchmark row."""
    tree = tree or Path(__file__).resolve().parents[1]
    git = ["git", "-C", str(tree)]
    head = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(
        [*git, "status", "--porcelain", "--", "torchrl_em"], capture_output=True, text=True
    )
    return head.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")


def cpu_name() -> str:
    """The CPU model and core count, for a benchmark row."""
    return f"{cpu_model() or platform.machine()} x{os.cpu_count()}"


def median_or_none(values):
    values = [v for v in values if v is not None]
    return statistics.median(values) if values else None


def fmt(x, spec=".0f"):
    return "-" if x is None or (isinstance(x, float) and np.isnan(x)) else format(x, spec)
