"""The Hydra example refuses counts no run can use before it builds anything."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "hydra" / "train.py"


@pytest.mark.parametrize(
    "override, message",
    [
        ("collector.frames_per_batch=-800", "collector.frames_per_batch=-800 must be a positive"),
        ("trainer.mu=0", "trainer.mu=0 must be a positive integer"),
    ],
)
def test_hydra_example_refuses_non_positive_counts(tmp_path, override, message):
    pytest.importorskip("hydra", reason='needs the extra: pip install "torchrl-em[hydra]"')
    proc = subprocess.run(
        [
            sys.executable,
            str(EXAMPLE),
            override,
            f"hydra.run.dir={tmp_path / 'hydra'}",
            f"logger.log_dir={tmp_path / 'logs'}",
        ],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr and "overflow" not in proc.stderr
    assert not (tmp_path / "logs").exists()  # nothing built, nothing logged
