"""provenance.json: one entry per start and resume of a run, with versions and CPU."""

import json

import torch

from torchrl_em import preset, train
from torchrl_em.training.provenance import PROVENANCE_FILE, append_provenance


def _tiny(iterations):
    return preset("lem", "cartpole", iterations=iterations, batch_steps=200, seed=0)


def test_each_start_and_resume_appends_an_entry(tmp_path):
    train(_tiny(2), out_dir=tmp_path, progress=False, checkpoint_every=1)
    (first,) = json.loads((tmp_path / PROVENANCE_FILE).read_text())
    assert first["first_iteration"] == 1
    assert first["versions"]["torch"].split("+")[0] == torch.__version__.split("+")[0]
    assert {"torchrl", "tensordict", "gymnasium", "numpy"} <= set(first["versions"])
    assert first["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert first["torch_threads"] == torch.get_num_threads()

    # resuming (here a finished run, which has nothing left to do) appends, from iteration 3
    train(_tiny(2), out_dir=tmp_path, progress=False, checkpoint_every=1, resume=True)
    entries = json.loads((tmp_path / PROVENANCE_FILE).read_text())
    assert [e["first_iteration"] for e in entries] == [1, 3]

    train(_tiny(2), out_dir=tmp_path, progress=False, overwrite=True)
    entries = json.loads((tmp_path / PROVENANCE_FILE).read_text())
    assert [e["first_iteration"] for e in entries] == [1]  # --overwrite starts the record again


def test_a_damaged_file_is_replaced_not_fatal(tmp_path):
    (tmp_path / PROVENANCE_FILE).write_text('{"not": "a list"')
    assert [e["first_iteration"] for e in append_provenance(tmp_path, 5)] == [5]
    (tmp_path / PROVENANCE_FILE).write_text('{"not": "a list"}')
    assert [e["first_iteration"] for e in append_provenance(tmp_path, 6)] == [6]
