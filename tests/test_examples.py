"""Every example runs top to bottom with a tiny budget (CleanRL-style subprocess smoke
tests), and its printed results say it collected what it should and learned."""

from __future__ import annotations

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.nn.utils import parameters_to_vector

from tests.conftest import make_trajectories
from torchrl_em.optimizers import CBEM

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SUMMARY = re.compile(r"first mean return ([\d.]+)  final mean return ([\d.]+)")


def run_example(name: str, *args: str, timeout: float = 120, retry_on: str | None = None) -> str:
    """Run an example, assert it exits 0, return its stdout. ``retry_on``: a text of stderr
    on which one failed run is retried (a dependency's own timeout, never our error)."""
    for _ in range(2 if retry_on else 1):
        proc = subprocess.run(
            [sys.executable, str(EXAMPLES / name), *args],
            capture_output=True,
            text=True,
            timeout=timeout,
            cwd=EXAMPLES.parent,
        )
        if proc.returncode == 0 or retry_on is None or retry_on not in proc.stderr:
            break
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def summary(stdout: str) -> tuple[float, float]:
    match = SUMMARY.search(stdout)
    assert match, stdout
    return float(match[1]), float(match[2])


@pytest.mark.parametrize("name", ["trainer_lem.py", "trainer_cbem.py", "natural_reinforce.py"])
def test_trainer_example_collects_its_budget_and_improves(name, tmp_path):
    """15 batches of 800 CartPole steps (seed 0): the final batch's mean return is higher."""
    extra = ["--log-dir", str(tmp_path)] if name != "natural_reinforce.py" else []
    out = run_example(name, "--iterations", "15", *extra)
    assert "frames 12000  batches 15" in out
    first, final = summary(out)
    assert final > first + 20, out
    if extra:  # the CSVLogger got one row per batch
        (log,) = tmp_path.glob("*/scalars/mean_return.csv")
        assert len(log.read_text().strip().splitlines()) == 15


def test_hydra_example_runs_lem_on_lunarlander(tmp_path):
    """The Hydra command of docs/torchrl.md, with a tiny budget: TorchRL's collector and CSV
    logger configs composed with ours; the logs are named after the chosen trainer and env.
    LunarLander's returns are negative, so LEM's eq. 23 needs a return transform (the
    trainer configs take the schema's defaults, which are the paper's: none)."""
    pytest.importorskip("hydra", reason='needs the extra: pip install "torchrl-em[hydra]"')
    proc = subprocess.run(
        [
            sys.executable,
            str(EXAMPLES / "hydra" / "train.py"),
            "trainer=lem",
            "env=lunarlander",
            "trainer.return_transform=shift",
            "trainer.total_frames=2400",
            "trainer.progress_bar=false",
            f"hydra.run.dir={tmp_path / 'hydra'}",
            f"logger.log_dir={tmp_path / 'logs'}",
        ],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "frames 2400" in proc.stdout, proc.stdout
    scalars = tmp_path / "logs" / "lem-lunarlander" / "scalars"
    assert (scalars / "mean_return.csv").read_text().strip()


def test_lem_cartpole_example_reaches_200():
    out = run_example("lem_cartpole.py")
    returns = [float(r) for r in re.findall(r"mean return\s+([\d.]+)", out)]
    assert len(returns) == 6 and returns[-1] >= 195, out


def test_ray_collection_example_runs_on_a_local_ray_instance():
    pytest.importorskip(
        "ray",
        reason='ray is not installed: pip install "torchrl-em[ray]" (the test extra has it; '
        "a local Ray instance started in ~10 s here and the run took ~70 s on 2 shared cores)",
    )
    # TorchRL's Ray weight sync waits a fixed 60 s (torchrl/weight_update/_ray.py,
    # _DIST_TIMEOUT) for the actors to join its Gloo group; on 2 cores loaded by other jobs
    # they can start later than that, so that one timeout is retried.
    out = run_example(
        "ray_collection.py",
        "--iterations",
        "10",
        "--actors",
        "2",
        timeout=300,
        retry_on="DistStoreError: wait timeout",
    )
    assert "frames 8000  batches 10  actors 2" in out
    first, final = summary(out)
    assert final > first + 20, out  # improving means the actors received the new weights


def test_natural_reinforce_is_cbem_with_the_identity_kernel():
    """The paper's remark under eq. 27: eq. 16 with C = I is natural-gradient REINFORCE."""
    path = EXAMPLES / "natural_reinforce.py"
    spec = importlib.util.spec_from_file_location("natural_reinforce", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # defines NaturalReinforce; the __main__ block is skipped
    td = make_trajectories(mu=8, T=6, reward_scale=5.0)
    # float64: CG (10 steps, damping 1e-3) turns float32 rounding of g into ~1e-4 of angle
    td["observation"] = td["observation"].double()
    td["next", "reward"] = td["next", "reward"].double()
    actors = []
    for _ in range(2):
        torch.manual_seed(0)
        net = nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 3)).double()
        actors.append(TensorDictModule(net, ["observation"], ["logits"]))
    start = parameters_to_vector(actors[0].parameters()).detach().clone()
    out_ours = module.NaturalReinforce(actors[0], delta=1e-2, gamma=0.99).step(td)
    out_cbem = CBEM(actors[1], delta=1e-2, gamma=0.99, kernel="identity").step(td)
    assert out_ours["applied"] and out_cbem["applied"]
    torch.testing.assert_close(out_ours["grad_norm"], out_cbem["grad_norm"])  # same g
    ours, cbem = (parameters_to_vector(a.parameters()).detach() - start for a in actors)
    # Same step up to float64 rounding inside CG.
    assert torch.nn.functional.cosine_similarity(ours, cbem, 0) > 1 - 1e-9
    assert (ours - cbem).norm() < 1e-6 * cbem.norm()
