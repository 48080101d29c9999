"""``train(update_threads=N)``: the update runs on N torch threads, collection on one."""

import json

import pytest
import torch

from torchrl_em import preset, train
from torchrl_em.optimizers import LEM
from torchrl_em.trainers.collection import torch_threads


def test_torch_threads_sets_and_restores_the_count_also_on_errors():
    before = torch.get_num_threads()
    with torch_threads(before + 1):
        assert torch.get_num_threads() == before + 1
    assert torch.get_num_threads() == before
    with pytest.raises(RuntimeError, match="boom"), torch_threads(before + 1):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == before


def test_update_runs_on_the_requested_threads_and_collection_on_one(monkeypatch, tmp_path):
    seen_update, seen_after = [], []
    step = LEM.step

    def recording_step(self, trajectories):
        seen_update.append(torch.get_num_threads())
        return step(self, trajectories)

    monkeypatch.setattr(LEM, "step", recording_step)
    config = preset("lem", "cartpole", "default", seed=3, iterations=5)
    callback = lambda row: seen_after.append(torch.get_num_threads())  # noqa: E731
    result = train(config, out_dir=tmp_path, progress=False, update_threads=2, callback=callback)
    assert len(seen_update) >= 4 and set(seen_update) == {2}  # the updates ran, on 2
    assert seen_after == [1] * 5  # back on one thread for collection
    assert sum(r["status"] == "accepted" for r in result.rows) >= 4
    (entry,) = json.loads((tmp_path / "provenance.json").read_text())
    assert entry["update_threads"] == 2 and entry["torch_threads"] == 1  # both recorded


@pytest.mark.parametrize("bad", [0, -1, 1.5])
def test_bad_update_threads_raise(bad):
    config = preset("lem", "cartpole", "default", seed=3, iterations=2)
    with pytest.raises(ValueError, match="update_threads must be an integer >= 1"):
        train(config, progress=False, update_threads=bad)
