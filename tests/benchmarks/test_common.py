"""Helpers shared by the benchmark scripts."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[2] / "benchmarks"))

from common import parse_overrides  # noqa: E402


def test_parse_overrides_reads_sections_numbers_and_widths():
    got = parse_overrides(
        ["num_envs=16", "cbem.delta=0.005", "hidden=256x256", "lem.value_hidden=64x64", "x=none"]
    )
    assert got == {
        "num_envs": 16,
        "cbem": {"delta": 0.005},
        "hidden": (256, 256),
        "lem": {"value_hidden": (64, 64)},
        "x": None,
    }
    assert parse_overrides(["credit=gae", "kernel=fisher"]) == {"credit": "gae", "kernel": "fisher"}
