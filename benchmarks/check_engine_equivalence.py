"""Does this checkout train exactly as an earlier commit? Every package preset named
``default`` or ``paper`` (or the ones given), a few iterations each, run by the
``torchrl-em train`` of both, metrics compared row for row (the timing columns aside).

The earlier commit is checked out with ``git worktree`` into a temporary directory and
run with its own code (same virtual environment). A row per preset goes to
``benchmarks/results/engine-equivalence/rows.csv``::

    python benchmarks/check_engine_equivalence.py --old ed4f97c --iterations 4
    python benchmarks/check_engine_equivalence.py --old ed4f97c --only lem:lunarlander:default
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))
from common import checkout_commit, cpu_name  # noqa: E402

OUT = ROOT / "benchmarks" / "results" / "engine-equivalence" / "rows.csv"
FIELDS = [
    "algo",
    "task",
    "preset",
    "seed",
    "iterations",
    "identical",
    "rows",
    "first_difference",
    "old_commit",
    "new_commit",
    "cpu",
    "load",
    "seconds",
]


def _presets() -> list[tuple[str, str, str]]:
    sys.path.insert(0, str(ROOT))
    from torchrl_em.config.presets import presets_for

    keys = sorted(presets_for())
    return [key for key in keys if key[2] in ("default", "paper")]


def _train(tree: Path, out: Path, algo: str, task: str, name: str, seed: int, iterations: int):
    env = dict(os.environ, PYTHONPATH=str(tree))
    command = [
        sys.executable,
        "-m",
        "torchrl_em.cli",
        "train",
        "--algo",
        algo,
        "--env",
        task,
        "--preset",
        name,
        "--seed",
        str(seed),
        "--iterations",
        str(iterations),
        "--no-progress",
        "--out",
        str(out),
    ]
    done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{tree}: {' '.join(command[3:])} failed:\n{done.stderr[-2000:]}")
    with (out / "metrics.csv").open() as f:
        return [
            {k: v for k, v in r.items() if not k.endswith("seconds")} for r in csv.DictReader(f)
        ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", required=True, help="the earlier commit")
    parser.add_argument("--iterations", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="*", help="algo:task:preset entries (default: all)")
    args = parser.parse_args()
    presets = [tuple(item.split(":")) for item in args.only] if args.only else _presets()
    new_commit = checkout_commit(ROOT)
    with tempfile.TemporaryDirectory() as tmp:
        old_tree = Path(tmp) / "old"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(old_tree), args.old],
            check=True,
        )
        try:
            old_commit = checkout_commit(old_tree)
            OUT.parent.mkdir(parents=True, exist_ok=True)
            new_file = not OUT.exists()
            with OUT.open("a", newline="") as f:
                writer = csv.DictWriter(f, FIELDS)
                if new_file:
                    writer.writeheader()
                for algo, task, name in presets:
                    t0 = time.perf_counter()
                    old = _train(
                        old_tree,
                        Path(tmp) / f"{algo}-{task}-{name}-old",
                        algo,
                        task,
                        name,
                        args.seed,
                        args.iterations,
                    )
                    new = _train(
                        ROOT,
                        Path(tmp) / f"{algo}-{task}-{name}-new",
                        algo,
                        task,
                        name,
                        args.seed,
                        args.iterations,
                    )
                    difference = next(
                        (
                            {
                                k: (a.get(k), b.get(k))
                                for k in a.keys() | b.keys()
                                if a.get(k) != b.get(k)
                            }
                            for a, b in zip(old, new, strict=False)
                            if a != b
                        ),
                        "",
                    )
                    row = dict(
                        algo=algo,
                        task=task,
                        preset=name,
                        seed=args.seed,
                        iterations=args.iterations,
                        identical=old == new,
                        rows=len(new),
                        first_difference=str(difference)[:300],
                        old_commit=old_commit,
                        new_commit=new_commit,
                        cpu=cpu_name(),
                        load=round(os.getloadavg()[0], 1),
                        seconds=round(time.perf_counter() - t0, 1),
                    )
                    writer.writerow(row)
                    f.flush()
                    print(
                        f"{algo:9s} {task:26s} {name:8s} identical={old == new} ({len(new)} rows)"
                    )
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old_tree)])


if __name__ == "__main__":
    main()
