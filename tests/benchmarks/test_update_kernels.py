"""bench_update_kernels.py: the benchmark-only activation is tanh, and swaps back."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import torch
from torch import nn

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


def _script(monkeypatch):
    monkeypatch.setattr(sys, "path", list(sys.path))  # the script adds benchmarks/
    spec = importlib.util.spec_from_file_location(
        "bench_update_kernels", BENCHMARKS / "bench_update_kernels.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sigmoid_tanh_matches_tanh_and_its_gradient(monkeypatch):
    script = _script(monkeypatch)
    x = torch.linspace(-8, 8, 2001, requires_grad=True)
    y = script.SigmoidTanh()(x)
    y.sum().backward()
    reference = torch.tanh(x.detach())
    assert torch.allclose(y.detach(), reference, atol=3e-7)
    assert torch.allclose(x.grad, 1 - reference**2, atol=1e-6)
    # under torch.func's transforms, as CBEM's per-trajectory scores call it
    grads = torch.func.vmap(torch.func.grad(lambda v: script.SigmoidTanh()(v).sum()))(
        torch.randn(3, 5)
    )
    assert grads.shape == (3, 5)


def test_set_activation_swaps_every_tanh_and_back(monkeypatch):
    script = _script(monkeypatch)

    class Update:
        actor = nn.Sequential(nn.Linear(2, 3), nn.Tanh(), nn.Linear(3, 3), nn.Tanh())

    update = Update()
    assert script.set_activation(update, True) == 2
    assert sum(isinstance(m, script.SigmoidTanh) for m in update.actor.modules()) == 2
    assert script.set_activation(update, False) == 2
    assert sum(isinstance(m, nn.Tanh) for m in update.actor.modules()) == 2
