"""benchmarks/summarize_results.py on a tiny runs.csv written here (no published file read)."""

from __future__ import annotations

import csv
import importlib.util
import math
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "summarize_results.py"
FIELDS = [
    "run_id",
    "task",
    "algo",
    "preset",
    "variant",
    "collection",
    "seed",
    "seed_role",
    "solved",
    "env_steps_to_solve",
    "seconds_to_solve",
    "best_avg100",
    "last_avg100",
    "env_steps_total",
    "max_steps",
    "machine_shared",
    "cpu",
    "started",
    "batch",
    "source_dir",
]


@pytest.fixture(scope="module")
def sr():
    spec = importlib.util.spec_from_file_location("summarize_results", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _row(run_id, algo, preset, seed, steps, seconds, batch="b1", role="reporting", best=195.0):
    return dict(
        run_id=run_id,
        task="cartpole",
        algo=algo,
        preset=preset,
        variant="",
        collection="sync",
        seed=seed,
        seed_role=role,
        solved="true" if steps else "false",
        env_steps_to_solve=steps or "",
        seconds_to_solve=seconds or "",
        best_avg100=best,
        last_avg100=best - 5,
        env_steps_total=steps or 50_000,
        max_steps=200,
        machine_shared="false",
        cpu="cpu",
        started=f"2026-01-0{1 + seed % 9}",
        batch=batch,
        source_dir=f"x/{run_id}",
    )


def _write_runs(folder: Path, rows: list[dict], fields: list[str]) -> Path:
    """``folder/runs.csv`` holding ``rows``; returns ``folder``."""
    folder.mkdir()
    with open(folder / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fields)
        w.writeheader()
        w.writerows(rows)
    return folder


@pytest.fixture
def results(tmp_path):
    rows = [
        _row(0, "lem", "default", 1, 20_000, 10.0),
        _row(1, "lem", "default", 2, 30_000, 20.0),
        _row(2, "lem", "default", 3, None, None),
        _row(3, "ppo", "default", 1, 40_000, 30.0),
        _row(4, "ppo", "default", 2, 50_000, 40.0),
        _row(5, "ppo", "default", 3, 60_000, 50.0),
        _row(6, "lem", "default", 1000, 11_000, 5.0, role="tuning"),
        # a repeat of seed 1 in a smaller batch: the headline must keep batch b1's run
        _row(7, "lem", "default", 1, 90_000, 90.0, batch="b2"),
    ]
    folder = _write_runs(tmp_path / "cartpole", rows, FIELDS)
    with open(folder / "curves.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run_id", "algo", "preset", "seed", "env_steps", "avg100"])
        for run_id in (0, 1, 3, 4):
            for k in range(1, 6):
                w.writerow([run_id, "x", "default", 0, 4000 * k, 20.0 * k + run_id])
    return tmp_path


def test_seed_ranges(sr):
    assert sr.seed_ranges([5, 0, 1, 2, 8, 7, 2]) == "0-2, 5, 7-8"
    assert sr.seed_ranges([]) == ""


def test_solve_median_counts_unsolved_as_slowest(sr):
    rows = [{"solved": True, "s": 10}, {"solved": False, "s": None}, {"solved": True, "s": 30}]
    assert sr.solve_median(rows, "s") == 30
    rows.append({"solved": False, "s": None})
    assert math.isinf(sr.solve_median(rows, "s"))
    assert sr.solve_median([{"solved": True, "s": None}], "s") is None


def test_summarize_groups_reporting_runs(sr, results):
    rows = sr.read_runs(results / "cartpole" / "runs.csv")
    report = [r for r in rows if r["seed_role"] == "reporting"]
    lem, ppo = sr.summarize(report)
    assert (lem["algo"], lem["runs"], lem["solved"], lem["seeds"]) == ("lem", 4, 3, [1, 2, 3])
    assert lem["steps"] == 60_000  # median of 20k, 30k, 90k and one unsolved
    assert ppo["steps"] == 50_000 and ppo["seconds"] == 40.0
    by_batch = sr.summarize(report, by_batch=True)
    assert [(s["algo"], s["batch"], s["runs"]) for s in by_batch] == [
        ("lem", "b1", 3),
        ("lem", "b2", 1),
        ("ppo", "b1", 3),
    ]


def test_pick_per_seed_prefers_the_larger_batch(sr, results):
    rows = sr.read_runs(results / "cartpole" / "runs.csv")
    lem = [r for r in rows if r["algo"] == "lem" and r["seed_role"] == "reporting"]
    assert sr.pick_per_seed(lem)[1]["run_id"] == 0


def test_headline_table_against_ppo(sr, results):
    table = sr.headline_table(results)
    lem_line = next(line for line in table.splitlines() if "| LEM |" in line)
    # LEM seeds 1-3: 20k, 30k, unsolved -> median 30k; PPO 50k -> 0.60x
    assert "| 2/3 | 30,000 | 20 |" in lem_line
    assert "0.60x (1-3)" in lem_line
    assert "1000" not in lem_line  # the tuning seed stays out
    assert "reference" in next(line for line in table.splitlines() if "| PPO |" in line)


def test_write_all(sr, results, tmp_path):
    docs = tmp_path / "docs"
    written = sr.write_all(results, docs)
    readme = (results / "cartpole" / "README.md").read_text()
    assert "Tuning seeds" in readme and "| 1000 |" in readme
    assert (results / "cartpole" / "curves.png").stat().st_size > 0
    assert (results / "cartpole" / "solve.png").stat().st_size > 0
    text = (docs / "results.md").read_text()
    assert text.splitlines()[2].startswith("Generated by")
    assert docs / "results.md" in written


def test_budget_table_against_the_tuned_ppo(sr, tmp_path):
    """A task without a solve threshold: last 100-episode means per seed, their mean, and
    the mean over the seeds shared with the reference (the tuned PPO) against its."""
    fields = FIELDS + ["budget_env_steps"]
    rows = []
    for run_id, (algo, preset, variant, seed, last) in enumerate(
        [
            ("lem", "default", "", 0, 4000.0),
            ("lem", "default", "", 1, 5000.0),
            ("lem", "default", "", 2, 6000.0),
            ("lem", "default", "", 1000, 9999.0),  # a tuning seed: left out
            ("sb3-ppo", "", "rl-baselines3-zoo settings", 0, 5000.0),
            ("sb3-ppo", "", "rl-baselines3-zoo settings", 1, 5000.0),
        ]
    ):
        row = _row(run_id, algo, preset, seed, None, None, best=last + 5)
        row.update(
            task="halfcheetah",
            variant=variant,
            seed_role="tuning" if seed >= 1000 else "reporting",
            budget_env_steps=1_000_000,
            env_steps_total=1_001_472,
        )
        rows.append(row)
    _write_runs(tmp_path / "halfcheetah", rows, fields)
    table = sr.budget_table(tmp_path)
    lem_line = next(line for line in table.splitlines() if "| LEM |" in line)
    # seeds 0-1 shared: LEM 4,500 against 5,000 -> -10%; the mean over all three 5,000
    assert "| 1M | LEM | `default` | 0-2 | 4,000 / 5,000 / 6,000 | 5,000 | -10% (0-1) |" in lem_line
    assert "9,999" not in table
    ppo_line = next(line for line in table.splitlines() if "stable-baselines3" in line)
    assert ppo_line.endswith("| reference |")
    assert "halfcheetah" not in sr.headline_table(tmp_path)  # budget tasks: this table only


def test_vs_reference_is_a_difference_where_the_reference_is_not_positive(sr):
    row = dict(is_reference=False, paired=[0, 1], mean_paired=-5.0, reference_paired=-20.0)
    assert sr.vs_reference_text(row) == "+15.0 (0-1)"
    assert sr.vs_reference_text(dict(row, reference_paired=10.0)) == "-150% (0-1)"
    assert sr.vs_reference_text(dict(row, paired=[])) == "-"
