"""RunRecorder's restart_on_stall: a stalled run starts its policy again."""

import warnings

import torch

import torchrl_em.trainers.run as run_module
from torchrl_em import preset, train
from torchrl_em.training.checkpoint import load_checkpoint
from torchrl_em.training.health import UpdateMonitorWarning


def _flat(module):
    return torch.cat([p.detach().reshape(-1).clone() for p in module.parameters()])


def test_a_stall_restarts_the_policy_update_and_repository(monkeypatch):
    # lr ~0: the policy cannot learn, so the 100-episode mean stalls within 2 iterations
    config = preset(
        "lem",
        "cartpole",
        seed=1,
        iterations=7,
        batch_steps=400,
        stall_patience=2,
        restart_on_stall=True,
        lem=dict(lr=1e-9),
    )
    seen = []

    def look(row):  # called after the row's restart, before the next collection
        trainer = run_trainer[0]
        seen.append(
            dict(
                row=row,
                policy=_flat(trainer.policy),
                stored=len(trainer.repository_hook.repository),
                moments=bool(trainer.update.optimizer.state),
            )
        )

    build, run_trainer = run_module.make_trainer, []

    def keep(*args, **kwargs):
        run_trainer.append(build(*args, **kwargs))
        return run_trainer[0]

    monkeypatch.setattr(run_module, "make_trainer", keep)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = train(config, progress=False, callback=look)
    restarted = [s for s in seen if s["row"].get("restarted")]
    assert restarted, "no stall restarted the run"  # the property was exercised
    for before, now in zip(seen, seen[1:], strict=False):
        if now["row"].get("restarted"):
            assert not torch.allclose(before["policy"], now["policy"])  # fresh weights
            assert now["stored"] == 0 and not now["moments"]
        elif before["row"].get("restarted") is None:
            # lr ~0: without a restart the weights barely move
            torch.testing.assert_close(before["policy"], now["policy"], rtol=0, atol=1e-6)
    messages = [str(w.message) for w in caught if issubclass(w.category, UpdateMonitorWarning)]
    assert sum("restart_on_stall" in m for m in messages) == len(restarted)
    assert result.rows[-1]["env_steps"] == 7 * 400  # the budget is the same


def test_without_the_option_a_stall_only_warns():
    config = preset(
        "lem",
        "cartpole",
        seed=1,
        iterations=5,
        batch_steps=400,
        stall_patience=2,
        lem=dict(lr=1e-9),
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = train(config, progress=False)
    messages = [str(w.message) for w in caught]
    assert any(m.startswith("stall:") for m in messages)
    assert not any("restart_on_stall" in m for m in messages)
    assert not any(r.get("restarted") for r in result.rows)


class _Interrupt(Exception):
    pass


def test_a_run_with_restarts_resumes_identically(tmp_path, monkeypatch):
    config = preset(
        "cbem", "cartpole", seed=2, iterations=10, stall_patience=2, restart_on_stall=True
    )
    full = train(config, out_dir=tmp_path / "full", progress=False)
    restarts = [r["iteration"] for r in full.rows if r.get("restarted")]
    assert any(i <= 4 for i in restarts) and any(i > 4 for i in restarts), restarts
    build = run_module.make_trainer

    def build_and_break(*args, **kwargs):
        trainer = build(*args, **kwargs)
        step, calls = trainer.update.step, [0]

        def step_until_interrupted(data):
            calls[0] += 1
            if calls[0] == 5:
                raise _Interrupt
            return step(data)

        trainer.update.step = step_until_interrupted
        return trainer

    monkeypatch.setattr(run_module, "make_trainer", build_and_break)
    try:
        train(config, out_dir=tmp_path / "cut", progress=False, checkpoint_every=2)
    except _Interrupt:
        pass
    monkeypatch.setattr(run_module, "make_trainer", build)
    assert load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["iteration"] == 4
    resumed = train(
        config, out_dir=tmp_path / "cut", progress=False, checkpoint_every=2, resume=True
    )
    keys = ("env_steps", "mean_return", "avg100", "status", "restarted")
    assert [[r.get(k) for k in keys] for r in resumed.rows] == [
        [r.get(k) for k in keys] for r in full.rows
    ]
    for p, q in zip(resumed.actor.parameters(), full.actor.parameters(), strict=True):
        assert torch.equal(p, q)
