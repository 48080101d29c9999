"""``torchrl-em train`` runs: --overwrite, and the warnings of runs that cannot learn."""

import csv
import json

import pytest
import torch

from torchrl_em.cli import main
from torchrl_em.training.checkpoint import load_checkpoint
from torchrl_em.training.health import UpdateMonitor, UpdateMonitorWarning


def _statuses(run):
    with (run / "metrics.csv").open() as f:
        return [row["status"] for row in csv.DictReader(f)]


def test_overwrite_starts_again_and_removes_the_old_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    base = ["train", "--no-progress", "--out", str(run)]
    assert main([*base, "--iterations", "2", "--checkpoint-every", "1"]) == 0
    assert load_checkpoint(run / "checkpoint.pt")["iteration"] == 2
    (run / "notes.txt").write_text("mine")  # not a run file: left alone
    with pytest.raises(SystemExit):  # without --overwrite: refused
        main([*base, "--iterations", "3", "--checkpoint-every", "0"])
    assert "is not empty" in capsys.readouterr().err
    assert main([*base, "--iterations", "3", "--checkpoint-every", "0", "--overwrite"]) == 0
    assert not (run / "checkpoint.pt").exists()  # the old run's checkpoint is gone
    assert json.loads((run / "config.json").read_text())["iterations"] == 3
    assert len(_statuses(run)) == 3
    assert (run / "notes.txt").read_text() == "mine"
    assert "updates: accepted 3" in capsys.readouterr().out


def test_a_run_whose_updates_are_all_rejected_says_so(tmp_path, capsys):
    """Items 4 and 9: --delta 1e308 makes CBEM reject every step (non-finite KL). The
    console warns up front, once at 10 rejections in a row, and at the end; the summary
    counts the statuses."""
    run = tmp_path / "run"
    argv = ["train", "--algo", "cbem", "--delta", "1e308", "--iterations", "11"]
    argv += ["--batch-steps", "200", "--no-progress", "--out", str(run)]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert _statuses(run) == ["rejected"] * 11
    lines = [line for line in captured.err.splitlines() if line.startswith("warning: ")]
    assert len(lines) == 3, captured.err
    assert lines[0].startswith("warning: --delta 1e+308 bounds nothing")
    assert lines[1].startswith("warning: 10 constrained updates in a row were not accepted")
    assert "(iterations 1-10; so far rejected 10)" in lines[1]
    assert lines[2].startswith("warning: no update of this run was accepted (rejected 11)")
    assert "updates: rejected 11 (WARNING: no update was accepted)" in captured.out


def test_update_monitor_counts_and_warns_once_per_streak():
    monitor = UpdateMonitor(streak=3)
    statuses = ["waiting", "rejected", "diverged", "accepted", "rejected", "kept_over_delta"]
    statuses += ["rejected", "rejected", "skipped_degenerate", "rejected"]
    with pytest.warns(UpdateMonitorWarning, match="3 constrained updates in a row") as caught:
        fired = [monitor.add(i, s) for i, s in enumerate(statuses, 1)]
    assert [i for i, f in enumerate(fired, 1) if f] == [7]  # once, at the third in a row
    assert len(caught) == 1 and "iterations 5-7" in str(caught[0].message)
    assert monitor.counts["rejected"] == 5 and monitor.counts["accepted"] == 1
    assert monitor.finish() is None  # one update was accepted

    never = UpdateMonitor()
    never.load(["waiting", "rejected", "diverged"])  # restored rows: counted, no warning
    with pytest.warns(UpdateMonitorWarning, match="diverged 1, rejected 1, waiting 1"):
        assert never.finish() is not None
    assert UpdateMonitor().finish() is None  # nothing ran: nothing to say
    with pytest.raises(ValueError, match="streak"):
        UpdateMonitor(streak=0)


def test_a_finished_one_worker_run_resumes_without_building_a_collector(tmp_path, monkeypatch):
    import torchrl_em.trainers.build as build_module
    import torchrl_em.trainers.collection as collection_module

    run = tmp_path / "run"
    base = ["train", "--no-progress", "--out", str(run), "--iterations", "2"]
    assert main([*base, "--checkpoint-every", "2"]) == 0
    before = (run / "metrics.csv").read_text()
    policy = torch.load(run / "policy.pt", weights_only=True)

    def no_collector(*args, **kwargs):
        raise AssertionError("a finished run must not start a collector")

    monkeypatch.setattr(collection_module, "make_collector", no_collector)
    monkeypatch.setattr(build_module, "make_collector", no_collector)
    assert main([*base, "--checkpoint-every", "2", "--resume"]) == 0
    assert (run / "metrics.csv").read_text() == before
    again = torch.load(run / "policy.pt", weights_only=True)
    assert all(torch.equal(again[k], v) for k, v in policy.items())
