"""``torchrl-em evaluate`` on a run with ``normalize_observations``: its statistics, frozen."""

from __future__ import annotations

import json

import pytest
import torch
from torchrl.envs.utils import ExplorationType

from torchrl_em.cli import main
from torchrl_em.envs import (
    NORMALIZATION_FILE,
    find_normalizer,
    make_env,
    normalization_state,
)
from torchrl_em.envs.rollout import run_episodes
from torchrl_em.experiments.evaluate import evaluate_run, load_run, read_normalization
from torchrl_em.training import preset
from torchrl_em.training.algorithms import build_algorithm


def _write_run(out, *, normalize: bool, steps: int = 300):
    """A run directory as ``torchrl-em train`` leaves it: ``config.json``, ``policy.pt``
    and, for ``normalize``, ``normalization.pt`` of ``steps`` random CartPole steps."""
    out.mkdir(parents=True, exist_ok=True)
    config = preset("lem", "cartpole", "default", normalize_observations=normalize)
    torch.manual_seed(0)
    probe = make_env("cartpole", num_envs=1)
    policy = build_algorithm(config, probe).policy
    (out / "config.json").write_text(json.dumps(config.to_dict()))
    torch.save(policy.state_dict(), out / "policy.pt")
    if normalize:
        env = make_env("cartpole", num_envs=4, seed=0, normalize_observations=True)
        env.rollout(steps, break_when_any_done=False)  # random actions
        torch.save(normalization_state(env), out / NORMALIZATION_FILE)
    return out


@pytest.fixture(scope="module")
def normalized_run(tmp_path_factory):
    return _write_run(tmp_path_factory.mktemp("normalized"), normalize=True)


def test_the_setting_is_a_flag_and_a_config_key():
    from torchrl_em.cli import build_parser

    args = build_parser().parse_args(
        ["train", "--algo", "lem", "--env", "cartpole", "--normalize-observations", "true"]
    )
    assert args.normalize_observations is True
    assert preset("lem", "cartpole", "default").normalize_observations is False


def test_a_run_without_its_statistics_is_refused(tmp_path, capsys):
    run = _write_run(tmp_path / "run", normalize=True)
    (run / NORMALIZATION_FILE).unlink()
    with pytest.raises(ValueError, match="normalize_observations but has no normalization.pt"):
        evaluate_run(run, episodes=2, progress=False)
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--run", str(run), "--episodes", "2", "--no-progress"])
    assert exit_info.value.code == 2
    assert "has no normalization.pt" in capsys.readouterr().err


def test_run_episodes_refuses_raw_observations_for_a_normalizing_run(normalized_run):
    config, policy = load_run(normalized_run)
    with pytest.raises(ValueError, match="no normalisation statistics"):
        run_episodes(config, policy, 2, ExplorationType.DETERMINISTIC, progress=False)
    plain, plain_policy = load_run(_write_run(normalized_run.parent / "plain", normalize=False))
    stats = read_normalization(normalized_run, config)
    with pytest.raises(ValueError, match="without normalize_observations"):
        run_episodes(plain, plain_policy, 2, ExplorationType.DETERMINISTIC, normalization=stats)


@pytest.mark.parametrize(
    "content, message",
    [
        (b"not a pickle", "cannot load"),
        ({"mean": torch.zeros(4)}, "does not hold observation statistics"),
        (
            {"mean": torch.zeros(8), "mean_square": torch.ones(8), "count": torch.tensor(5)},
            "shape",
        ),
    ],
)
def test_damaged_statistics_are_refused_before_any_episode(tmp_path, content, message):
    run = _write_run(tmp_path / "run", normalize=True)
    path = run / NORMALIZATION_FILE
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        torch.save(content, path)
    with pytest.raises(ValueError, match=message):
        evaluate_run(run, episodes=2, progress=False)


def test_evaluation_uses_the_saved_statistics_frozen(normalized_run, monkeypatch):
    config, policy = load_run(normalized_run)
    stats = read_normalization(normalized_run, config)
    envs = []
    original = make_env

    def recording_make_env(*args, **kwargs):
        env = original(*args, **kwargs)
        envs.append(env)
        return env

    monkeypatch.setattr("torchrl_em.envs.rollout.make_env", recording_make_env)
    result = evaluate_run(normalized_run, episodes=4, progress=False)
    assert len(result.greedy.returns) == len(result.sampling.returns) == 4
    assert envs, "evaluation built no env"
    for env in envs:
        normalizer = find_normalizer(env)
        assert normalizer is not None and normalizer.frozen
        after = normalization_state(env)
        for name in stats:  # frozen: the episodes did not move the statistics
            torch.testing.assert_close(after[name], stats[name])
    greedy = run_episodes(
        config, policy, 4, ExplorationType.DETERMINISTIC, progress=False, normalization=stats
    )
    assert greedy.returns == result.greedy.returns  # the greedy policy is deterministic
