"""Checkpoints: a run killed mid-training resumes and ends with the same metrics."""

import csv
import signal
import subprocess
import sys
import time

import pytest
import torch

import torchrl_em.trainers.run as run_module
from tests.conftest import learning_columns as _learning_columns
from torchrl_em import preset, train
from torchrl_em.training.checkpoint import CheckpointError, load_checkpoint


def _read(path):
    with open(path) as f:
        return _learning_columns(list(csv.DictReader(f)))


ARGS = ["--algo", "lem", "--iterations", "24", "--seed", "2", "--no-progress"]
BASE = [sys.executable, "-m", "torchrl_em.cli", "train", *ARGS]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """The uninterrupted run every interrupted one must reproduce."""
    full = tmp_path_factory.mktemp("full") / "run"
    subprocess.run([*BASE, "--out", str(full)], check=True, capture_output=True, timeout=300)
    return full


def _wait_for_rows(run, rows, proc, *, checkpoint=False):
    deadline = time.time() + 180
    while time.time() < deadline and proc.poll() is None:
        metrics = run / "metrics.csv"
        if (
            (not checkpoint or (run / "checkpoint.pt").exists())
            and metrics.exists()
            and len(metrics.read_text().splitlines()) > rows
        ):
            return
        time.sleep(0.02)
    raise AssertionError(f"the run did not reach {rows} rows in time (exit {proc.poll()})")


def test_sigkill_mid_training_then_resume_matches_uninterrupted(tmp_path, full_run):
    base = [*BASE, "--checkpoint-every", "3"]
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [*base, "--out", str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 120
    while time.time() < deadline:
        metrics = killed / "metrics.csv"
        if (
            (killed / "checkpoint.pt").exists()
            and metrics.exists()
            and len(metrics.read_text().splitlines()) >= 12
        ):
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    interrupted_rows = len((killed / "metrics.csv").read_text().splitlines()) - 1
    assert 0 < interrupted_rows < 24, "the run was not interrupted mid-way"

    resumed = subprocess.run(
        [*base, "--out", str(killed), "--resume"], capture_output=True, text=True, timeout=180
    )
    assert resumed.returncode == 0, resumed.stderr
    assert _read(killed / "metrics.csv") == _read(full_run / "metrics.csv")


@pytest.mark.parametrize("signal_number, exit_code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_sigint_and_sigterm_save_policy_and_checkpoint_then_resume(
    tmp_path, full_run, signal_number, exit_code
):
    """Item 8: the signal finishes the iteration, writes policy.pt and a checkpoint (with
    --checkpoint-every 0 too), exits with 128 + the signal and one line; --resume then
    ends exactly as the uninterrupted run."""
    run = tmp_path / "run"
    command = [*BASE, "--checkpoint-every", "0", "--out", str(run)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _wait_for_rows(run, 5, proc)
    proc.send_signal(signal_number)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == exit_code, stderr
    assert "Traceback" not in stderr
    assert "stopping after this iteration and saving" in stderr
    last_line = stderr.strip().splitlines()[-1]
    name = signal.Signals(signal_number).name
    assert last_line.startswith(f"interrupted by {name} after iteration "), stderr
    assert "policy.pt" in last_line and "checkpoint.pt" in last_line and "--resume" in last_line
    state = load_checkpoint(run / "checkpoint.pt")
    rows = len((run / "metrics.csv").read_text().splitlines()) - 1
    assert 5 <= state["iteration"] == rows < 24
    assert f"after iteration {rows}:" in last_line
    policy = torch.load(run / "policy.pt", weights_only=True)
    assert all(torch.equal(policy[k], v) for k, v in state["policy"].items())

    resumed = subprocess.run([*command, "--resume"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert _read(run / "metrics.csv") == _read(full_run / "metrics.csv")
    final = torch.load(run / "policy.pt", weights_only=True)
    expected = torch.load(full_run / "policy.pt", weights_only=True)
    assert all(torch.equal(final[k], v) for k, v in expected.items())


def test_the_signal_message_promises_saving_only_where_a_run_saves(capsys):
    """A run without an output directory (e.g. a tuning trial) says it stops, not that it
    saves; the flag is set either way."""
    import os

    from torchrl_em.training.interrupts import deferred_interrupts

    for saving in (True, False):
        with deferred_interrupts(saving=saving) as flag:
            os.kill(os.getpid(), signal.SIGINT)
            assert flag.signal_number == signal.SIGINT
        err = capsys.readouterr().err
        assert "SIGINT received: stopping after this iteration" in err
        assert ("and saving" in err) == saving, err


class _Interrupt(Exception):
    pass


@pytest.mark.parametrize(
    "algo, env, overrides",
    [
        ("trpo", "cartpole", dict(batch_steps=400)),
        ("cbem", "lunarlander", dict(batch_steps=400, num_envs=8, mu=8, hidden=(16, 16))),
        ("lem", "lunarlander", dict(batch_steps=400, num_envs=8, mu=8, hidden=(16, 16))),
        # beyond the paper: the critic of LEM's per-step GAE credit is restored too
        (
            "lem",
            "lunarlander",
            dict(
                batch_steps=400,
                num_envs=8,
                mu=8,
                hidden=(16, 16),
                lem=dict(credit="gae", return_transform="shift", epochs=3),
            ),
        ),
        # and the critic of CBEM's segments valued by GAE
        (
            "cbem",
            "lunarlander",
            dict(
                batch_steps=400,
                num_envs=8,
                mu=8,
                hidden=(16, 16),
                cbem=dict(credit="gae", segment_length=20, return_transform="rank"),
            ),
        ),
        # beyond the paper: the KL-adaptive learning rate lives in the optimizer's state
        ("lem", "cartpole", dict(batch_steps=400, lem=dict(adapt_lr=2.0))),
        # and the adaptive lambda start in LEM's own state
        ("lem", "cartpole", dict(batch_steps=400, lem=dict(adapt_lambda=3.0))),
        # and a uniform mixture lifted before the cut (its eps a buffer of the policy)
        ("cbem", "cartpole", dict(action_epsilon=0.05, action_epsilon_until=15.0)),
    ],
)
def test_interrupted_run_resumes_identically(tmp_path, monkeypatch, algo, env, overrides):
    config = preset(algo, env, seed=1, iterations=8, **overrides)
    full = train(config, out_dir=tmp_path / "full", progress=False)
    if "action_epsilon_until" in overrides:  # lifted before the checkpoint at iteration 6
        epsilons = [row["action_epsilon"] for row in full.rows]
        assert epsilons[0] > 0 and epsilons[5] == 0, epsilons

    build = run_module.make_trainer

    def build_and_break(*args, **kwargs):
        trainer = build(*args, **kwargs)
        step, calls = trainer.update.step, [0]

        def step_until_interrupted(data):
            calls[0] += 1
            if calls[0] == 7:
                raise _Interrupt
            return step(data)

        trainer.update.step = step_until_interrupted
        return trainer

    monkeypatch.setattr(run_module, "make_trainer", build_and_break)
    with pytest.raises(_Interrupt):
        train(config, out_dir=tmp_path / "cut", progress=False, checkpoint_every=2)
    monkeypatch.setattr(run_module, "make_trainer", build)
    assert load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["iteration"] == 6
    resumed = train(
        config, out_dir=tmp_path / "cut", progress=False, checkpoint_every=2, resume=True
    )
    assert resumed.resumed_from == 6
    assert _learning_columns(resumed.rows) == _learning_columns(full.rows)
    assert [r.get("action_epsilon") for r in resumed.rows] == [
        r.get("action_epsilon") for r in full.rows
    ]
    for p, q in zip(
        resumed.actor.state_dict().values(), full.actor.state_dict().values(), strict=True
    ):
        assert torch.equal(p, q)


def test_corrupt_checkpoint_is_a_clear_error(tmp_path):
    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        train(
            preset("lem", "cartpole", iterations=2), out_dir=tmp_path, progress=False, resume=True
        )
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torchrl_em.cli",
            "train",
            "--iterations",
            "2",
            "--out",
            str(tmp_path),
            "--resume",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "corrupt" in proc.stderr


def test_checkpoint_from_other_settings_is_refused(tmp_path):
    train(
        preset("lem", "cartpole", iterations=2),
        out_dir=tmp_path,
        progress=False,
        checkpoint_every=1,
    )
    with pytest.raises(CheckpointError, match="different configuration"):
        train(
            preset("lem", "cartpole", iterations=3), out_dir=tmp_path, progress=False, resume=True
        )


def test_checkpoint_written_before_a_new_setting_existed_still_resumes(tmp_path):
    """A checkpoint whose config lacks a field added later (``lem.credit``, ...) means that
    field's default: it resumes, and a finished run stays finished."""
    config = preset("lem", "cartpole", iterations=2)
    train(config, out_dir=tmp_path, progress=False, checkpoint_every=1)
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    for key in ("credit", "gae_lambda", "value_lr", "value_epochs", "value_minibatches"):
        del state["config"]["lem"][key]
    torch.save(state, tmp_path / "checkpoint.pt")
    resumed = train(config, out_dir=tmp_path, progress=False, checkpoint_every=1, resume=True)
    assert resumed.resumed_from == 2 and len(resumed.rows) == 2


def test_checkpoints_need_an_output_directory():
    with pytest.raises(ValueError, match="output directory"):
        train(preset("lem", "cartpole", iterations=2), progress=False, checkpoint_every=1)
