"""The reproduction harness, end to end on a tiny budget (as CI runs it)."""

import json
import subprocess
import sys

import pytest

from torchrl_em.experiments.reproduce import run_config


def test_reproduce_cli_writes_figure_and_table_with_every_algorithm(tmp_path):
    algos = ["cbem", "lem", "trpo", "dqn", "reinforce", "ppo"]
    cmd = [
        sys.executable,
        "-m",
        "torchrl_em.cli",
        "reproduce",
        "--env",
        "cartpole",
        "--algos",
        ",".join(algos),
    ]
    cmd += ["--seeds", "0", "--budget", "0.015", "--out", str(tmp_path), "--no-progress"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    table = (tmp_path / "cartpole.md").read_text()
    for algo in algos:
        assert f"| {algo} | 1 | 3 | 2,400 |" in table
        result = json.loads((tmp_path / "runs" / f"{algo}-seed0" / "result.json").read_text())
        assert result["config"]["iterations"] == 3
    assert (tmp_path / "cartpole.png").stat().st_size > 20_000

    # a second call finds every run finished and only rewrites the report
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*/metrics.csv")}
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and (tmp_path / "cartpole.md").read_text() == table
    assert stamps == {p: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*/metrics.csv")}


def test_budget_scales_iterations_and_tuned_falls_back_to_paper():
    assert run_config("lem", "cartpole", 0, budget=0.5).iterations == 100
    assert run_config("lem", "lunarlander", 0, budget=0.001).iterations == 2
    assert run_config("lem", "cartpole", 0, preset_name="tuned").batch_steps == 104
    assert run_config("dqn", "cartpole", 0, preset_name="tuned").batch_steps == 800  # no tuned DQN
    with pytest.raises(ValueError, match="budget"):
        run_config("lem", "cartpole", 0, budget=0)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--algos", "lem,sac"], "unknown algorithms"),
        (["--seeds", "a"], "comma-separated integers"),
        (["--budget", "-1"], "budget"),
    ],
)
def test_reproduce_rejects_bad_input_before_running(tmp_path, args, message):
    cmd = [sys.executable, "-m", "torchrl_em.cli", "reproduce", "--out", str(tmp_path / "r"), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr
    assert not (tmp_path / "r").exists()


def test_default_algos_are_those_with_a_preset_for_the_env():
    from torchrl_em.cli import _reproduce_algos, build_parser

    parse = build_parser().parse_args
    assert _reproduce_algos(parse(["reproduce", "--env", "cartpole"])) == [
        "cbem", "lem", "trpo", "dqn", "reinforce", "ppo"
    ]  # fmt: skip
    assert _reproduce_algos(parse(["reproduce", "--env", "pendulum"])) == [
        "cbem",
        "lem",
        "trpo",
        "reinforce",
        "ppo",
    ]  # fmt: skip  (no DQN for torques)
    assert _reproduce_algos(parse(["reproduce", "--algos", "lem, ppo"])) == ["lem", "ppo"]
