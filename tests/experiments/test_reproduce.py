"""The reproduction harness, end to end on a tiny budget (as CI runs it)."""

import json
import math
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


def _partial_preset():
    """A (preset, env, algorithm with it, algorithm without it) of the preset table."""
    from torchrl_em.experiments.reproduce import ALL_ALGOS
    from torchrl_em.training.config import PRESETS

    for algo, env, name in sorted(PRESETS):
        lacking = [a for a in ALL_ALGOS if (a, env, name) not in PRESETS]
        if lacking:
            return name, env, algo, lacking[0]
    pytest.skip("every preset exists for every algorithm")


def test_budget_scales_iterations_and_a_missing_preset_is_an_error():
    assert run_config("lem", "cartpole", 0, budget=0.5).iterations == 100
    full = run_config("lem", "lunarlander-t200", 0).iterations
    assert run_config("lem", "lunarlander-t200", 0, budget=0.001).iterations == math.ceil(
        full * 0.001
    )
    name, env, having, lacking = _partial_preset()
    assert run_config(having, env, 0, preset_name=name).algo == having
    with pytest.raises(
        ValueError, match=f"preset '{name}' does not exist on '{env}' for {lacking}"
    ):
        run_config(lacking, env, 0, preset_name=name)  # no silent fallback to paper
    with pytest.raises(ValueError, match="budget"):
        run_config("lem", "cartpole", 0, budget=0)


def test_reproduce_names_every_algorithm_without_the_preset(tmp_path, capsys):
    from torchrl_em.cli import main

    name, env, having, lacking = _partial_preset()
    argv = ["reproduce", "--env", env, "--preset", name, "--algos", f"{having},{lacking}"]
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--seeds", "0", "--out", str(tmp_path / "r"), "--no-progress"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2
    assert f"does not exist on '{env}' for {lacking}" in err and f"--algos {having} " in err
    assert not (tmp_path / "r").exists()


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
    assert _reproduce_algos(parse(["reproduce", "--env", "pendulum", "--preset", "default"])) == [
        "cbem",
        "lem",
        "trpo",
        "reinforce",
        "ppo",
    ]  # fmt: skip  (no DQN for torques)
    assert _reproduce_algos(parse(["reproduce", "--algos", "lem, ppo"])) == ["lem", "ppo"]
