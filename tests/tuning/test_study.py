"""``torchrl-em tune`` end to end on CartPole: outputs, resuming, failed and pruned trials."""

import csv
import json
import logging
import math
import sqlite3

import optuna
import pytest

import torchrl_em.tuning.study as study_module
from torchrl_em.cli import build_parser, config_from_args, main
from torchrl_em.experiments.reproduce import REPORTING_SEEDS
from torchrl_em.trainers.run import TrainResult
from torchrl_em.training.config import preset
from torchrl_em.tuning.seeds import DEFAULT_TUNING_SEEDS, TUNING_SEED_MIN, check_tuning_seeds
from torchrl_em.tuning.study import TuneSettings, open_study, tune


def read_trials(out):
    with (out / "trials.csv").open() as f:
        return list(csv.DictReader(f))


def tune_args(out, *extra, trials=2, budget=800):
    return ["tune", "--algo", "lem", "--trials", str(trials), "--budget", str(budget)] + [
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]


def test_tune_writes_outputs_and_a_rerun_resumes_the_study(tmp_path, capsys):
    out = tmp_path / "study"
    assert main(tune_args(out, "--seeds", "1000")) == 0
    first = read_trials(out)
    assert [r["state"] for r in first] == ["COMPLETE", "COMPLETE"]
    assert all(0 <= float(r["value"]) <= 1 for r in first)
    assert (out / "study.png").stat().st_size > 10_000
    best = json.loads((out / "best.json").read_text())
    assert best["tuning_seeds"] == [1000] and best["completed"] == 2
    assert best["value"] == max(float(r["value"]) for r in first)
    assert best["tune_command"].startswith("torchrl-em tune --algo lem --trials 2")
    # the best trial's train command rebuilds exactly the configuration it ran
    args = build_parser().parse_args(best["train_command"].replace("SEED", "1000").split()[1:])
    ran = preset("lem", "cartpole", "paper", seed=1000, **best["preset_overrides"])
    assert config_from_args(args) == ran and best["not_expressible_as_train_flags"] == []

    # the same study continues: two trials kept as they were, one more run
    assert main(tune_args(out, "--seeds", "1000", trials=3)) == 0
    again = read_trials(out)
    assert len(again) == 3 and again[:2] == first
    # at its target a rerun runs nothing
    assert main(tune_args(out, "--seeds", "1000", trials=3)) == 0
    assert len(read_trials(out)) == 3
    # a different study in the same storage is refused, not silently mixed
    with pytest.raises(SystemExit):
        main(tune_args(out, "--seeds", "1000", trials=4, budget=1600))
    assert "was started with" in capsys.readouterr().err


def fake_train(curve):
    """A stand-in for ``train``: feeds ``curve(config)``'s rows to the callback."""

    def train(config, *, progress, stop_when_solved, callback):
        rows = []
        for i, avg in enumerate(curve(config), start=1):
            row = {"iteration": i, "env_steps": i * config.batch_steps, "episodes": 2}
            row.update(mean_return=avg, avg100=avg)
            rows.append(row)
            callback(row)
        return TrainResult(rows=rows, solved_at=None, seconds=0.0, actor=None)

    return train


def settings(tmp_path, **kw):
    values = dict(algo="lem", env="cartpole", trials=3, budget=800, out=tmp_path, progress=False)
    return TuneSettings(**{**values, **kw})


def test_crashing_and_non_finite_runs_are_failed_trials_with_their_error(tmp_path, monkeypatch):
    def crash(config, **kw):
        raise RuntimeError("collector exploded")

    monkeypatch.setattr(study_module, "train", crash)
    records = []  # a real failure is still logged by Optuna, with its traceback
    handler = logging.Handler()
    handler.emit = records.append
    logging.getLogger("optuna").addHandler(handler)
    try:
        study = tune(settings(tmp_path / "crash", trials=2))
    finally:
        logging.getLogger("optuna").removeHandler(handler)
    failed = [r for r in records if "collector exploded" in r.getMessage()]
    assert len(failed) == 2 and all(r.exc_info for r in failed), records
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.FAIL] * 2
    rows = read_trials(tmp_path / "crash")
    assert [r["error"] for r in rows] == ["RuntimeError: collector exploded"] * 2
    assert not (tmp_path / "crash" / "best.json").exists()
    assert (tmp_path / "crash" / "study.png").exists()

    monkeypatch.setattr(study_module, "train", fake_train(lambda c: [10.0, math.nan, 20.0]))
    tune(settings(tmp_path / "nan", trials=1))
    (row,) = read_trials(tmp_path / "nan")
    assert row["state"] == "FAIL" and "non-finite mean return nan" in row["error"]


def test_invalid_configuration_from_the_space_is_a_failed_trial(tmp_path, monkeypatch):
    real = study_module.suggest

    def bad_space(trial, algo, env, **kw):
        return {**real(trial, algo, env, **kw), "mu": 50, "capacity": 10}

    monkeypatch.setattr(study_module, "suggest", bad_space)
    tune(settings(tmp_path, trials=1))
    (row,) = read_trials(tmp_path)
    assert row["state"] == "FAIL" and "larger than the repository capacity" in row["error"]


def test_median_pruner_stops_trials_behind_the_median(tmp_path, monkeypatch):
    # good trials (lr > 1e-3) are solved from the start, the others never learn
    def curve(config):
        return [195.0 if config.lem.lr > 1e-3 else 0.0] * config.iterations

    real = study_module.suggest
    one_batch = lambda trial, algo, env, **kw: {**real(trial, algo, env, **kw), "batch_steps": 96}  # noqa: E731
    monkeypatch.setattr(study_module, "suggest", one_batch)
    monkeypatch.setattr(study_module, "train", fake_train(curve))
    study = tune(settings(tmp_path, trials=16, startup_trials=2, sampler_seed=3, storage="memory"))
    states = {t.number: t.state for t in study.trials}
    pruned = [t for t in study.trials if t.state == optuna.trial.TrialState.PRUNED]
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(states) == 16 and len(pruned) >= 3, states
    assert all(t.params["lr"] <= 1e-3 for t in pruned)  # only the poor ones
    assert max(t.value for t in complete) == pytest.approx(1 - 96 / 800)  # solved at once
    assert sum(r["state"] == "PRUNED" for r in read_trials(tmp_path)) == len(pruned)


def test_a_trial_left_running_by_a_killed_process_is_failed_on_resume(tmp_path, monkeypatch):
    monkeypatch.setattr(study_module, "train", fake_train(lambda c: [50.0] * c.iterations))
    tuned = settings(tmp_path, trials=2)
    open_study(tuned).ask()  # starts a trial, then "the process dies"
    study = tune(tuned)
    first = study.trials[0]
    assert first.state == optuna.trial.TrialState.FAIL
    assert first.user_attrs["error"].startswith("interrupted")
    # the interrupted trial does not count toward trials=2
    states = [t.state for t in study.trials[1:]]
    assert states == [optuna.trial.TrialState.COMPLETE] * 2, states


def test_ctrl_c_in_tune_stops_cleanly_and_the_interrupted_point_runs_again(
    tmp_path, monkeypatch, capsys
):
    from torchrl_em.training.interrupts import TrainingInterrupted

    calls = []

    def interrupted_once(config, **kw):
        calls.append(config.lem.lr)
        if len(calls) == 1:  # what train() raises after SIGINT
            raise TrainingInterrupted(2, 3, [])
        return fake_train(lambda c: [50.0] * c.iterations)(config, **kw)

    monkeypatch.setattr(study_module, "train", interrupted_once)
    records = []  # Optuna's own log (its handler is not captured by capsys)
    handler = logging.Handler()
    handler.emit = records.append
    optuna_log = logging.getLogger("optuna")
    optuna_log.addHandler(handler)
    out = tmp_path / "study"
    point = '{"batch_steps": 96, "num_envs": 8, "gamma": 1.0, "hidden": "32x32", "mu": 5, '
    point += '"capacity_factor": 1, "delta": 0.01, "lr": 0.0123, "epochs": 2}'
    args = tune_args(out, "--seeds", "1000", "--enqueue", point, trials=2)
    assert main(args) == 130  # no traceback: a message, the outputs written
    err = capsys.readouterr().err
    assert "interrupted" in err and "rerun" in err and "Traceback" not in err
    assert not [r for r in records if "failed" in r.getMessage()], records
    (row,) = read_trials(out)
    assert row["state"] == "FAIL" and row["error"].startswith("interrupted")

    assert main(args) == 0  # the rerun: the enqueued point first, then one more trial
    rows = read_trials(out)
    assert [r["state"] for r in rows] == ["FAIL", "COMPLETE", "COMPLETE"]
    assert calls[:2] == [0.0123, 0.0123] and len(calls) == 3
    assert main(args) == 0 and len(read_trials(out)) == 3  # requeued once, not per rerun
    optuna_log.removeHandler(handler)


def test_tuning_seeds_never_overlap_the_reporting_seeds(capsys):
    assert min(DEFAULT_TUNING_SEEDS) >= TUNING_SEED_MIN > max(REPORTING_SEEDS)
    reproduce = build_parser().parse_args(["reproduce"])
    assert max(int(s) for s in reproduce.seeds.split(",")) < TUNING_SEED_MIN
    with pytest.raises(ValueError, match=r"seeds \[0, 4\] are reporting seeds"):
        check_tuning_seeds([0, 1000, 4])
    with pytest.raises(ValueError, match="repeat"):
        check_tuning_seeds([1000, 1000])
    with pytest.raises(SystemExit):
        main(
            [
                "tune",
                "--algo",
                "cbem",
                "--trials",
                "1",
                "--budget",
                "100",
                "--out",
                "x",
                "--seeds",
                "3",
            ]
        )
    assert "reporting seeds" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args, message",
    [
        (["--trials", "0"], "trials must be >= 1"),
        (["--budget", "0"], "budget must be >= 1"),
        (["--seeds", "a,b"], "comma-separated integers"),
        (["--base-preset", "nope"], "no preset 'nope'"),
        (["--enqueue", "{lr: 1}"], "takes a JSON object"),
        (["--enqueue", "[1, 2]"], "takes a JSON object"),
        (["--enqueue", '{"learning_rate": 0.01}'], "'learning_rate' is not a parameter"),
        (["--enqueue", '{"batch_steps": 100}'], "'100' not in (96, 192, 384, 800)"),
        (["--enqueue", '{"lr": 1.0}'], "lr=1.0 is outside the lem space"),
        (["--enqueue", '{"credit": "gae"}'], "'credit' is not a parameter"),  # --beyond-paper
    ],
)
def test_bad_input_is_refused_before_any_trial(tmp_path, capsys, args, message):
    argv = ["tune", "--algo", "lem", "--trials", "1", "--budget", "100", "--out", str(tmp_path)]
    with pytest.raises(SystemExit):
        main([*argv, *args])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "study.db").exists()


def test_every_tune_option_has_a_help_line():
    parser = build_parser()
    (commands,) = [a for a in parser._actions if a.dest == "command"]
    tune_parser = commands.choices["tune"]
    options = [a for a in tune_parser._actions if a.option_strings and a.dest != "help"]
    expected = {
        "--algo", "--env", "--trials", "--budget", "--seeds", "--out", "--storage",
        "--study-name", "--base-preset", "--max-steps", "--sampler-seed",
        "--reports-per-seed", "--startup-trials", "--no-prune", "--no-progress",
        "--beyond-paper", "--enqueue",
    }  # fmt: skip
    assert {a.option_strings[0] for a in options} == expected
    assert all(a.help and len(a.help) > 10 for a in options)
    text = tune_parser.format_help()
    assert all(flag in text for flag in expected)


def test_trials_csv_is_written_after_every_trial(tmp_path, monkeypatch):
    seen = []
    inner = fake_train(lambda c: [50.0] * c.iterations)

    def train(config, **kw):
        path = tmp_path / "trials.csv"
        seen.append(len(read_trials(tmp_path)) if path.exists() else None)
        return inner(config, **kw)

    monkeypatch.setattr(study_module, "train", train)
    tune(settings(tmp_path, trials=3, seeds=(1000,)))
    assert seen == [None, 1, 2]  # a study killed mid-trial still leaves its table


def test_a_study_from_before_beyond_paper_resumes_and_a_mismatch_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(study_module, "train", fake_train(lambda c: [10.0, 20.0]))
    tune(settings(tmp_path, trials=1))
    with sqlite3.connect(tmp_path / "study.db") as db:  # as a study from before the key
        db.execute("DELETE FROM study_user_attributes WHERE key = 'beyond_paper'")
    probe = optuna.load_study(study_name="lem-cartpole", storage=f"sqlite:///{tmp_path}/study.db")
    assert "beyond_paper" not in probe.user_attrs
    tune(settings(tmp_path, trials=2))  # resumes: a missing key means False
    assert len(read_trials(tmp_path)) == 2
    with pytest.raises(ValueError, match="was started with"):
        tune(settings(tmp_path, trials=3, beyond_paper=True))


def test_beyond_paper_study_on_a_continuous_env_round_trips_its_best_command(tmp_path):
    out = tmp_path / "pendulum"
    extra = ("--env", "pendulum", "--seeds", "1000", "--beyond-paper", "--sampler-seed", "2")
    assert main(tune_args(out, *extra, trials=2)) == 0
    assert [r["state"] for r in read_trials(out)] == ["COMPLETE", "COMPLETE"]
    best = json.loads((out / "best.json").read_text())
    assert "credit" in best["preset_overrides"]["lem"]  # the extension was searched
    args = build_parser().parse_args(best["train_command"].replace("SEED", "1000").split()[1:])
    ran = preset("lem", "pendulum", "schema", seed=1000, **best["preset_overrides"])
    assert config_from_args(args) == ran and best["not_expressible_as_train_flags"] == []


def test_enqueued_points_run_first_and_are_not_enqueued_twice(tmp_path):
    point = {"batch_steps": 192, "num_envs": 8, "gamma": 1.0, "lr": 0.01, "epochs": 2}
    extra = ("--seeds", "1000", "--enqueue", json.dumps(point))
    assert main(tune_args(tmp_path, *extra, trials=2, budget=400)) == 0
    trials = read_trials(tmp_path)
    assert len(trials) == 2
    first = trials[0]
    for key, value in point.items():
        assert float(first[f"params_{key}"]) == float(value), key
    assert any(trials[1][f"params_{k}"] != trials[0][f"params_{k}"] for k in point)  # drawn
    assert main(tune_args(tmp_path, *extra, trials=3, budget=400)) == 0  # resume, same point
    trials = read_trials(tmp_path)
    assert len(trials) == 3
    same = [t for t in trials if all(float(t[f"params_{k}"]) == float(v) for k, v in point.items())]
    assert len(same) == 1  # skip_if_exists: the resumed study did not run it again


@pytest.mark.parametrize(
    "storage, out_is_file, message",
    [
        ("sqlite:///{tmp}/folder", False, "is a directory, not a database file"),
        ("sqlite:///{tmp}/missing/study.db", False, "the folder"),
        ("redis://localhost/0", False, "is not an Optuna storage URL"),
        ("{tmp}/folder", False, "is not an Optuna storage URL"),
        (None, True, "is an existing file, not a directory"),
    ],
)
def test_tune_refuses_a_bad_storage_or_out_and_leaves_nothing(
    tmp_path, capsys, storage, out_is_file, message
):
    (tmp_path / "folder").mkdir()
    out = tmp_path / "study"
    if out_is_file:
        out.write_text("a file")
    extra = [] if storage is None else ["--storage", storage.format(tmp=tmp_path)]
    before = sorted(tmp_path.rglob("*"))
    with pytest.raises(SystemExit) as exit_info:
        main(tune_args(out, "--seeds", "1000", *extra))
    err = capsys.readouterr().err
    assert exit_info.value.code == 2
    assert message in err and "Traceback" not in err
    assert sorted(tmp_path.rglob("*")) == before  # no empty --out left behind


def test_a_storage_that_cannot_be_opened_leaves_no_empty_out(tmp_path, monkeypatch):
    def refuse(url):
        raise RuntimeError("(sqlite3.OperationalError) unable to open database file\nmore")

    monkeypatch.setattr(optuna.storages, "get_storage", refuse)
    settings = TuneSettings(
        algo="lem", env="cartpole", trials=1, budget=800, seeds=(1000,), out=tmp_path / "s"
    )
    with pytest.raises(ValueError, match="cannot open --storage .*unable to open database file"):
        open_study(settings)
    assert not (tmp_path / "s").exists()
