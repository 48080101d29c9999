"""``evaluate`` on a saved run: greedy and sampling statistics, and a non-empty video."""

from __future__ import annotations

import json

import pytest
import torch

from torchrl_em import preset, train
from torchrl_em.cli import main
from torchrl_em.experiments.evaluate import (
    ReturnStats,
    config_from_dict,
    evaluate_run,
    first_episode_returns,
    load_run,
)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A short LEM CartPole run (60 iterations of 104 steps, ~3 s)."""
    out = tmp_path_factory.mktemp("run")
    train(preset("lem", "cartpole", "default", iterations=60), out_dir=out, progress=False)
    return out


def test_config_json_round_trips(run_dir):
    config, policy = load_run(run_dir)
    assert json.loads(json.dumps(config.to_dict())) == json.loads(
        (run_dir / "config.json").read_text()
    )
    saved = torch.load(run_dir / "policy.pt", weights_only=True)
    for name, value in policy.state_dict().items():
        torch.testing.assert_close(value, saved[name])


def test_evaluate_prints_statistics_and_writes_a_gif(run_dir, tmp_path, capsys):
    pytest.importorskip("imageio", reason='video needs the extra: pip install "torchrl-em[video]"')
    video = tmp_path / "episode.gif"
    code = main(
        [
            "evaluate",
            "--run",
            str(run_dir),
            "--episodes",
            "12",
            "--video",
            str(video),
            "--no-progress",
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    for name in ("greedy", "sampling"):
        line = next(line for line in out.splitlines() if line.startswith(name))
        assert "12 episodes" in line
        for stat in ("mean", "std", "min", "max"):
            assert stat in line
    assert video.stat().st_size > 10_000  # a real animation, not an empty file
    import imageio.v3 as iio

    frames = iio.imread(video, index=None)
    assert frames.ndim == 4 and frames.shape[0] >= 4 and frames.shape[-1] in (3, 4)
    assert frames.std() > 0  # not a blank frame


def test_returns_are_those_of_cartpole_episodes(run_dir):
    result = evaluate_run(run_dir, episodes=20, progress=False)
    for stats in (result.greedy, result.sampling):
        assert len(stats.returns) == 20
        assert all(8 <= r <= 200 and r == int(r) for r in stats.returns)  # +1 per step, T=200
        assert stats.min <= stats.mean <= stats.max
    # 60 tuned iterations learn: both policies beat a random one (~22) by far.
    assert result.greedy.mean > 60 and result.sampling.mean > 60, result.report()


def test_first_episode_returns_stop_at_the_first_done():
    from tensordict import TensorDict

    done = torch.tensor([[0, 1, 0, 1], [0, 0, 0, 1]], dtype=torch.bool).unsqueeze(-1)
    reward = torch.ones(2, 4, 1)
    rollout = TensorDict({"next": {"done": done, "reward": reward}}, batch_size=[2, 4])
    assert first_episode_returns(rollout).tolist() == [2.0, 4.0]


def test_return_stats():
    stats = ReturnStats([1.0, 3.0])
    assert (stats.mean, stats.std, stats.min, stats.max) == (2.0, 1.0, 1.0, 3.0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(episodes=0), "episodes must be >= 1"),
        (dict(video="out.avi"), "must end in one of"),
    ],
)
def test_evaluate_rejects_bad_input(run_dir, kwargs, message):
    with pytest.raises(ValueError, match=message):
        evaluate_run(run_dir, progress=False, **kwargs)


def test_evaluate_names_a_directory_that_is_not_a_run(tmp_path):
    with pytest.raises(ValueError, match="has no config.json"):
        load_run(tmp_path)


def test_unknown_config_keys_are_refused():
    with pytest.raises(ValueError, match="unknown settings"):
        config_from_dict({"algo": "lem", "typo": 1})


class _Malicious:
    """A pickle that would run a command when loaded without ``weights_only``."""

    def __reduce__(self):
        import os

        return (os.system, ("echo pwned > pwned.txt",))


def _damage(name, content):
    def setup(run):
        path = run / name
        path.write_bytes(content(path) if callable(content) else content)

    return setup


def _malicious(path):
    import io

    buffer = io.BytesIO()
    torch.save({"weight": _Malicious()}, buffer)
    return buffer.getvalue()


def _other_env(path):
    import io

    state = torch.load(path, weights_only=True)
    state = {k: torch.cat([v, v[:1]]) for k, v in state.items()}  # other observation sizes
    buffer = io.BytesIO()
    torch.save(state, buffer)
    return buffer.getvalue()


@pytest.mark.parametrize(
    "setup, argv, message",
    [
        (_damage("policy.pt", _malicious), [], "policy.pt: not the plain weights of a"),
        (_damage("policy.pt", _other_env), [], "policy.pt does not fit the policy of"),
        (
            _damage("policy.pt", lambda p: p.read_bytes()[: len(p.read_bytes()) // 2]),
            [],
            "policy.pt: not the plain weights of a torchrl-em policy (truncated",
        ),
        (_damage("config.json", b'{"algo": "lem", '), [], "config.json is not valid JSON"),
        (_damage("config.json", b"[1, 2]"), [], "config.json holds a list, not a torchrl"),
        (
            _damage("config.json", b'{"algo": "lem", "mu": "many"}'),
            [],
            "config.json is not a usable configuration",
        ),
        (None, ["--video", "{tmp}/film"], "must end in one of"),
        (None, ["--video", "{tmp}/folder.gif"], "is a directory: give a file name"),
        (None, ["--video", "{run}/policy.pt/x.gif"], "which is a file, not a directory"),
        (None, ["--video", "{tmp}/locked/x.gif"], "no permission to write in"),
    ],
)
def test_evaluate_refuses_bad_files_before_any_episode(
    run_dir, tmp_path, monkeypatch, capsys, setup, argv, message
):
    import shutil

    import torchrl_em.experiments.evaluate as evaluate

    run = tmp_path / "run"
    shutil.copytree(run_dir, run)
    (tmp_path / "folder.gif").mkdir()
    (tmp_path / "locked").mkdir()
    real_access = evaluate.os.access
    monkeypatch.setattr(  # chmod cannot stop root: os.access is what is consulted
        evaluate.os, "access", lambda p, m: "locked" not in str(p) and real_access(p, m)
    )
    if setup is not None:
        setup(run)

    def no_episodes(*args, **kwargs):
        raise AssertionError("an episode ran before the input was checked")

    monkeypatch.setattr(evaluate, "run_episodes", no_episodes)
    monkeypatch.chdir(tmp_path)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    with pytest.raises(SystemExit) as exit_info:
        main(
            ["evaluate", "--run", str(run), "--no-progress", "--episodes", "2"]
            + [a.format(tmp=tmp_path, run=run) for a in argv]
        )
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    assert message in err and "Traceback" not in err
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    assert not (tmp_path / "pwned.txt").exists()
