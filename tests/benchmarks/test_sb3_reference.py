"""bench_sb3_ppo_reference.py --append-csv: finished seeds become rows and curves."""

from __future__ import annotations

import csv
import importlib.util
import json
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def _script():
    spec = importlib.util.spec_from_file_location(
        "bench_sb3_ppo_reference", BENCHMARKS / "bench_sb3_ppo_reference.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_finished_seeds_are_appended_as_rows_and_curves(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "path", list(sys.path))  # the script adds benchmarks/
    out = tmp_path / "sb3"
    out.mkdir()
    for seed, last in ((0, 900.5), (1, 1200.0)):
        result = {
            "seed": seed,
            "solved": False,
            "env_steps_to_solve": None,
            "wall_seconds_to_solve": None,
            "best_100_episode_mean": last + 100,
            "last_100_episode_mean": last,
            "env_steps": 1000448,
            "wall_seconds": 3600.0,
            "torch_threads": 1,
            "versions": {"stable_baselines3": "2.9.2", "torch": "2.13.0+cpu"},
            "curve": [[512 * (i + 1), float(i)] for i in range(300)],
        }
        (out / f"seed{seed}.json").write_text(json.dumps(result))
    runs_csv = tmp_path / "hopper" / "runs.csv"
    _script().main(
        ["--task", "hopper", "--seeds", "0,1", "--out", str(out), "--append-csv", str(runs_csv),
         "--commit", "abc1234", "--machine-note", "shared"]
    )  # fmt: skip
    with runs_csv.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["algo"], r["seed"], r["last_avg100"]) for r in rows] == [
        ("sb3-ppo", "0", "900.5"),
        ("sb3-ppo", "1", "1200.0"),
    ]
    assert rows[0]["commit"] == "abc1234" and rows[0]["machine_shared"] == "true"
    assert rows[0]["best_avg100"] == "1000.5" and rows[0]["solved"] == "false"
    with (runs_csv.parent / "curves.csv").open(newline="") as f:
        points = list(csv.DictReader(f))
    per_run = {r["run_id"]: sum(p["run_id"] == r["run_id"] for p in points) for r in rows}
    assert all(0 < n <= 120 for n in per_run.values()), per_run  # thinned, both runs drawn
    assert points[-1]["env_steps"] == str(512 * 300)  # the last point kept
