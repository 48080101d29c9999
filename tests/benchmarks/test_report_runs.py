"""benchmarks/report_runs.py: one runs.csv row per run folder, on a folder written here."""

from __future__ import annotations

import csv
import importlib.util
import json
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
HEAD = "iteration,env_steps,mean_return,max_return,episodes,avg100,solved,seconds\n"


@pytest.fixture(scope="module")
def rr():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec = importlib.util.spec_from_file_location("report_runs", BENCHMARKS / "report_runs.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(BENCHMARKS))
    return module


def _run(folder: Path, seed: int, avg: list[float], solved_at: int | None) -> Path:
    folder.mkdir(parents=True)
    lines = [
        f"{i + 1},{100 * (i + 1)},0,0,1,{a},{int(solved_at is not None and i >= solved_at)},"
        f"{0.5 * (i + 1)}\n"
        for i, a in enumerate(avg)
    ]
    (folder / "metrics.csv").write_text(HEAD + "".join(lines))
    config = dict(
        env="cartpole", algo="lem", seed=seed, iterations=10, batch_steps=100, max_steps=200
    )
    (folder / "config.json").write_text(json.dumps(config))
    prov = [
        dict(
            started="2026-01-01T00:00:00+00:00",
            cpu="AMD EPYC",
            cpu_capability="AVX2",
            torch_threads=1,
            git_commit="abc",
        )
    ]
    (folder / "provenance.json").write_text(json.dumps(prov))
    return folder


def test_run_row(rr, tmp_path):
    row = rr.run_row(_run(tmp_path / "a", 3, [10.0, 199.0, 150.0, 120.0], solved_at=1))
    assert row["solved"] == "true" and row["env_steps_to_solve"] == 200
    assert row["seconds_to_solve"] == 1.0
    assert (row["best_avg100"], row["last_avg100"]) == (199.0, 120.0)
    assert row["budget_env_steps"] == 1000 and row["seed_role"] == "reporting"
    assert (row["cpu"], row["commit"], row["torch_threads"]) == ("AMD EPYC (AVX2)", "abc", "1")
    unsolved = rr.run_row(_run(tmp_path / "b", 1000, [10.0, 20.0], solved_at=None))
    assert unsolved["solved"] == "false" and unsolved["env_steps_to_solve"] == ""
    assert unsolved["seed_role"] == "tuning"


def test_task_name(rr):
    assert rr.task_name("cartpole", 200) == "cartpole"
    assert rr.task_name("lunarlander", 200) == "lunarlander-t200"
    assert rr.task_name("lunarlander-t200", 1000) == "lunarlander"
    assert rr.task_name("lunarlander", 1000) == "lunarlander"
    assert rr.task_name("pendulum", 200) == "pendulum"


def test_curve_points_thins_and_keeps_the_last(rr, tmp_path):
    run = _run(tmp_path / "c", 0, [float(i) for i in range(500)], solved_at=None)
    points = rr.curve_points(run, max_points=50)
    assert len(points) == 50 and points[0] == (100, 0.0) and points[-1] == (50_000, 499.0)


def test_append_rows(rr, tmp_path):
    task = tmp_path / "cartpole"
    task.mkdir()
    with open(task / "runs.csv", "w", newline="") as f:
        csv.DictWriter(f, rr.RUN_FIELDS).writeheader()
    runs = [_run(tmp_path / "r0", 5, [50.0, 196.0], 1), _run(tmp_path / "r1", 1001, [9.0], None)]
    rr.append_rows(task / "runs.csv", runs, {"preset": "default", "machine_shared": "false"})
    rows = list(csv.DictReader(open(task / "runs.csv")))
    assert [(r["run_id"], r["seed"], r["preset"]) for r in rows] == [
        ("0", "5", "default"),
        ("1", "1001", "default"),
    ]
    curves = list(csv.DictReader(open(task / "curves.csv")))
    assert {r["run_id"] for r in curves} == {"0"}  # the tuning-seed run draws no curve
    with pytest.raises(SystemExit, match="already a row"):
        rr.append_rows(task / "runs.csv", runs[:1], {})
    with pytest.raises(SystemExit, match="unknown columns"):
        rr.append_rows(task / "runs.csv", [], {"presett": "x"})


@pytest.mark.parametrize("ending", ["\n", "\r\n"])
def test_write_rows_numbers_after_the_last_run_and_keeps_the_line_endings(rr, tmp_path, ending):
    path = tmp_path / "runs.csv"
    path.write_bytes((",".join(rr.RUN_FIELDS) + ending + "7" + "," * 29 + ending).encode())
    rr.write_rows(path, [{"algo": "lem", "seed": 3}, {"algo": "ppo", "seed": 4}])
    text = path.read_bytes().decode()
    assert text.count(ending) == 4 and (ending == "\r\n" or "\r" not in text)
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["run_id"], r["algo"], r["seed"]) for r in rows[1:]] == [("8", "lem", "3"), ("9", "ppo", "4")]
    assert rows[1]["preset"] == ""


def test_write_rows_starts_a_new_table_and_curves_keep_the_files_columns(rr, tmp_path):
    path = tmp_path / "halfcheetah" / "runs.csv"
    rows = [
        {"algo": "lem", "preset": "gae", "seed": 0, "seed_role": "reporting"},
        {"algo": "lem", "preset": "gae", "seed": 1000, "seed_role": "tuning"},
    ]
    rr.write_rows(path, rows)
    with path.open(newline="") as f:
        assert f.readline().endswith("\r\n")  # a new table: header, CRLF
        f.seek(0)
        assert [r["run_id"] for r in csv.DictReader(f)] == ["0", "1"]
    curves = path.parent / "curves.csv"
    curves.write_bytes(b"run_id,algo,seed,env_steps,avg100\r\n")  # an older file's columns
    rr.write_curves(path, rows, [[(100, 1.5), (200, 2.5)], [(100, 9.0)]])
    text = curves.read_bytes().decode()
    assert text.count("\r\n") == 3 and "\n" not in text.replace("\r\n", "")
    with curves.open(newline="") as f:
        points = list(csv.DictReader(f))
    assert [(p["run_id"], p["env_steps"], p["avg100"]) for p in points] == [
        ("0", "100", "1.5"),
        ("0", "200", "2.5"),
    ]  # the tuning run draws no curve
    assert rr.thin_points(list(range(10)), 4) == [0, 3, 6, 9]
    curves.unlink()  # a new curves file: the published files' header and CRLF
    rr.write_curves(path, rows[:1], [[(100, 1.5)]])
    with curves.open(newline="") as f:
        header = f.readline()
    assert header == ",".join(rr.CURVE_FIELDS) + "\r\n"


def test_budget_lines_read_each_budget_reached_and_name_the_highest(rr, tmp_path):
    a = rr.load_run(_run(tmp_path / "a", 0, [1.0, 2.0, 3.0, 4.0], None))  # 100..400 steps
    b = rr.load_run(_run(tmp_path / "b", 0, [5.0, 1.0], None))  # 100..200 steps
    assert rr.mean_at(a["rows"], 250) == 2.0  # the last iteration within the budget
    assert rr.mean_at(a["rows"], 400) == 4.0
    assert rr.mean_at(b["rows"], 300) != rr.mean_at(b["rows"], 300)  # NaN: not reached
    lines = rr.budget_lines({"A": [a], "B": [b]}, [100, 200, 400])
    assert lines[2] == "| 100 | 1 | 5 | B |"
    assert lines[3] == "| 200 | 2 | 1 | A |"
    assert lines[4] == "| 400 | 4 | - | - (not every label reached it) |"


@pytest.mark.parametrize("budgets", ["1e6,abc", "-1", "inf"])
def test_bad_budgets_are_refused_with_a_message(rr, tmp_path, monkeypatch, budgets):
    _run(tmp_path / "a", 0, [1.0, 2.0], None)
    argv = ["report_runs.py", "--env", "cartpole", "--out", str(tmp_path / "out")]
    argv += ["--runs", f"a={tmp_path / 'a'}", "--budgets", budgets]
    monkeypatch.setattr(sys, "argv", argv)
    with pytest.raises(SystemExit, match="--budgets"):
        rr.main()
