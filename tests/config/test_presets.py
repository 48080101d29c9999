"""The presets: data files, validated against the schema, one recommended default each."""

import pytest
import yaml

from torchrl_em.cli import main
from torchrl_em.config import presets as presets_module
from torchrl_em.config.presets import (
    PRESETS,
    load_preset_file,
    preset,
    preset_changes,
    preset_entry,
    renamed_presets,
)
from torchrl_em.envs.make import ENVS


def test_every_preset_has_a_description_a_source_and_builds():
    for (algo, env, name), entry in PRESETS.items():
        assert entry.description and entry.source, (algo, env, name)
        config = preset(algo, env, name)
        assert (config.algo, config.env) == (algo, env)
    assert len(PRESETS) > 40


def test_every_algorithm_and_task_with_presets_has_a_default():
    pairs = {(a, e) for a, e, _ in PRESETS}
    assert all((a, e, "default") in PRESETS for a, e in pairs)


def test_paper_presets_only_on_the_paper_tasks():
    paper_tasks = {name for name, spec in ENVS.items() if spec.paper}
    assert paper_tasks == {"cartpole", "lunarlander-t200", "bipedalwalker-t200"}
    assert {e for a, e, n in PRESETS if n == "paper"} == paper_tasks
    for task in paper_tasks:
        assert {a for a, e, n in PRESETS if (e, n) == (task, "paper")} >= {"lem", "cbem", "trpo"}


def test_paper_presets_match_table_1():
    cartpole = preset("lem", "cartpole", "paper")
    assert (cartpole.iterations, cartpole.batch_steps, cartpole.mu, cartpole.hidden) == (
        200,
        800,
        20,
        (32, 32),
    )
    assert (cartpole.max_steps, cartpole.gamma) == (200, 0.99)
    assert (cartpole.lem.delta, cartpole.lem.lr) == (1e-3, 1e-3)
    lunar = preset("lem", "lunarlander-t200", "paper")
    assert (lunar.iterations, lunar.batch_steps, lunar.mu, lunar.hidden, lunar.max_steps) == (
        2000,
        8000,
        160,
        (150, 150),
        200,
    )
    assert preset("cbem", "cartpole", "paper").cbem.delta == 1e-4
    assert preset("trpo", "cartpole", "paper").trpo.delta == 1e-3


def test_default_is_what_no_name_means_and_lunarlander_is_gymnasiums():
    assert preset("lem", "lunarlander") == preset("lem", "lunarlander", "default")
    lunar = preset("lem", "lunarlander")
    assert lunar.max_steps == 1000 and lunar.lem.credit == "gae"
    assert preset("cbem", "lunarlander").max_steps == 1000


def test_overrides_apply_on_top_of_preset_flat_or_in_a_section():
    config = preset("lem", "cartpole", "paper", seed=3, mu=10, lem=dict(lr=0.01))
    assert (config.seed, config.mu, config.lem.lr, config.lem.delta) == (3, 10, 0.01, 1e-3)
    assert preset("lem", "cartpole", "paper", lr=0.01) == preset(
        "lem", "cartpole", "paper", lem=dict(lr=0.01)
    )
    with pytest.raises(ValueError, match="'kernel' is not a setting of lem"):
        preset("lem", "cartpole", kernel="fisher")


def test_unknown_and_renamed_presets_say_what_to_use():
    with pytest.raises(ValueError, match=r"known: \['default', 'paper'\]"):
        preset("lem", "cartpole", "fastest")
    with pytest.raises(ValueError, match="now --env cartpole --preset default"):
        preset("cbem", "cartpole", "optuna-4seeds-mu10")
    with pytest.raises(ValueError, match="now --env lunarlander --preset default"):
        preset("cbem", "lunarlander", "gae-T1000-rank-fast")
    with pytest.raises(ValueError, match="h150 in --preset-file benchmarks/configs/lem.yaml"):
        preset("lem", "lunarlander", "gae-T1000-rank-fast")
    with pytest.raises(ValueError, match="mu5 in --preset-file benchmarks/configs/cbem.yaml"):
        preset("cbem", "cartpole", "optuna-4seeds")


def test_every_former_name_maps_to_a_preset_that_exists(tmp_path):
    table = renamed_presets()
    assert len(table) == 67
    for (algo, _, _), (env, name, where) in table.items():
        if where == "package":
            assert (algo, env, name) in PRESETS
        else:
            assert where == f"benchmarks/configs/{algo}.yaml"


def _write(tmp_path, text, name="lem.yaml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "text, message",
    [
        ("cartpole:\n  x:\n    source: s\n", "needs a one-line 'description'"),
        ("cartpole:\n  x:\n    description: d\n    source: s\n    kernel: fisher\n",
         "'kernel' is not a setting of lem"),
        ("cartpole:\n  x:\n    description: d\n    source: s\n    delta: 1e-3\n",
         "delta must be a number"),
        ("pong:\n  x:\n    description: d\n    source: s\n", "unknown env 'pong'"),
        ("cartpole:\n  x:\n    description: d\n    source: s\n    base: y\n",
         "base 'y' is not another preset"),
        ("cartpole:\n  x:\n    description: d\n    source: s\n    mu: 1\n", "mu must be >= 2"),
        ("cartpole: [1, 2]\n", "expected a mapping preset name"),
        ("cartpole:\n  x: {description: d\n", "cannot read presets file"),
    ],
)
def test_bad_preset_files_name_the_file_and_the_problem(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(ValueError, match=message) as error:
        load_preset_file(path)
    assert str(path) in str(error.value)


def test_a_preset_file_adds_presets_with_a_base(tmp_path):
    path = _write(
        tmp_path,
        "cartpole:\n  mine:\n    description: d\n    source: s\n    base: fast\n    mu: 10\n"
        "  fast:\n    description: d\n    source: s\n    lr: 0.01\n    batch_steps: 400\n",
    )
    config = preset("lem", "cartpole", "mine", preset_file=path)
    assert (config.mu, config.lem.lr, config.batch_steps) == (10, 0.01, 400)
    assert ("lem", "cartpole", "mine") not in PRESETS  # the package's stay as they are


def test_preset_entry_round_trips(tmp_path):
    text = preset_entry(
        "cbem", "cartpole", "trial-3", {"mu": 10, "cbem": {"delta": 3e-3, "value_hidden": (8,)}},
        description="d", source="s",
    )
    path = _write(tmp_path, text, "cbem.yaml")
    config = preset("cbem", "cartpole", "trial-3", preset_file=path)
    assert (config.mu, config.cbem.delta, config.cbem.value_hidden) == (10, 3e-3, (8,))
    assert yaml.safe_load(text)["cartpole"]["trial-3"]["value_hidden"] == [8]


def test_presets_table_marks_the_default_and_describes_each(capsys):
    assert main(["presets"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    keys = set()
    for row in rows[1:]:
        task, _, algo, name = (cell.strip() for cell in row.split("|")[1:5])
        keys.add((algo, task, name.replace("**", "").replace(" (recommended)", "")))
    assert keys == set(PRESETS)
    assert main(["presets", "--algo", "lem", "--env", "lunarlander"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3 and "**default** (recommended)" in out[2] and "| 1000 |" in out[2]
    assert main(["presets", "--algo", "lem", "--env", "cartpole", "--settings"]) == 0
    out = capsys.readouterr().out
    assert "iterations=500, batch_steps=104" in out and "cbem" not in out


def test_preset_changes_are_the_differences_from_the_schema():
    changes = preset_changes("cbem", "cartpole", "default")
    assert changes["mu"] == 10 and changes["capacity"] == 10 and changes["gamma"] == 1.0
    assert "seed" not in changes
    assert preset_changes("lem", "cartpole", "paper") == {}


def test_presets_of_an_empty_selection_is_an_error(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["presets", "--algo", "dqn", "--env", "pendulum"])
    assert stop.value.code == 2
    assert "no presets for algo 'dqn' on env 'pendulum'" in capsys.readouterr().err


def test_experimental_presets_load_with_the_same_schema():
    from pathlib import Path

    root = Path(presets_module.__file__).parents[2] / "benchmarks" / "configs"
    files = sorted(root.glob("*.yaml"))
    assert files
    for path in files:
        assert load_preset_file(path)


def test_train_refuses_a_bad_preset_file_before_writing(tmp_path, capsys):
    bad = _write(tmp_path, "cartpole:\n  x:\n    description: d\n    source: s\n    mu: 1\n")
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stop:
        main(["train", "--preset-file", str(bad), "--preset", "x", "--out", str(out)])
    assert stop.value.code == 2 and not out.exists()
    assert "mu must be >= 2" in capsys.readouterr().err
