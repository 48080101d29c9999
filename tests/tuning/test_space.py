"""Every draw of every search space is a valid configuration."""

import copy

import optuna
import pytest

from torchrl_em.config.presets import preset, tuning_base
from torchrl_em.tuning.space import SCALES, SPACES, suggest
from torchrl_em.tuning.study import TuneSettings, trial_overrides


@pytest.mark.parametrize("algo", sorted(SPACES))
@pytest.mark.parametrize("env", sorted(SCALES))
def test_random_draws_build_valid_configs(algo, env):
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    settings = TuneSettings(algo=algo, env=env, trials=1, budget=10_000, progress=False)
    built, gammas = 0, set()
    for _ in range(25):
        trial = study.ask()
        overrides = trial_overrides(trial, settings)
        config = preset(algo, env, tuning_base(algo, env), **overrides)
        gammas.add(config.gamma)
        assert config.batch_steps % config.num_envs == 0
        assert config.iterations * config.batch_steps >= settings.budget
        assert config.repository_capacity >= config.mu
        built += 1
    assert built == 25
    assert gammas <= set(SCALES[env].gammas) and len(gammas) >= 3  # per-env discounts


def test_beyond_paper_space_draws_each_credit_and_builds_valid_configs():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    settings = TuneSettings(
        algo="lem", env="lunarlander-t200", trials=1, budget=10_000, progress=False, beyond_paper=True
    )
    credits = []
    for _ in range(30):
        overrides = trial_overrides(study.ask(), settings)
        config = preset("lem", "lunarlander-t200", "paper", **overrides)
        credits.append(config.lem.credit)
        if config.lem.credit != "trajectory":
            assert config.lem.return_transform == "shift"
    assert set(credits) == {"trajectory", "reward_to_go", "gae"}
    plain = trial_overrides(
        optuna.create_study().ask(), TuneSettings(algo="lem", env="cartpole", trials=1, budget=800)
    )
    assert "credit" not in plain["lem"]  # the paper's space switches nothing on


def test_cbem_beyond_paper_space_draws_segments_and_ranks():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=2))
    settings = TuneSettings(
        algo="cbem", env="lunarlander-t200", trials=1, budget=10_000, progress=False, beyond_paper=True
    )
    seen = set()
    for _ in range(40):
        config = preset("cbem", "lunarlander-t200", "paper", **trial_overrides(study.ask(), settings))
        seen.add((config.cbem.credit, config.cbem.return_transform))
        if config.cbem.credit == "gae":
            assert config.cbem.segment_length in (10, 25, 50, 100)
            assert config.mu in SCALES["lunarlander"].mu_per_step
    assert seen == {(c, t) for c in ("trajectory", "gae") for t in (None, "rank")}
    plain = trial_overrides(
        optuna.create_study().ask(), TuneSettings(algo="cbem", env="cartpole", trials=1, budget=800)
    )
    assert "credit" not in plain["cbem"]  # the paper's space switches nothing on


def test_trpo_beyond_paper_space_draws_the_rank_transform():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3))
    beyond = TuneSettings(
        algo="trpo", env="lunarlander-t200", trials=1, budget=10_000, progress=False, beyond_paper=True
    )
    seen = [
        preset("trpo", "lunarlander-t200", "paper", **trial_overrides(study.ask(), beyond))
        .trpo.return_transform
        for _ in range(20)
    ]
    assert set(seen) == {None, "rank"}
    plain = TuneSettings(algo="trpo", env="lunarlander-t200", trials=1, budget=10_000)
    assert "return_transform" not in trial_overrides(study.ask(), plain)["trpo"]


def test_unknown_algo_or_env_is_refused():
    trial = optuna.create_study().ask()
    with pytest.raises(ValueError, match="no search space for algo"):
        suggest(trial, "dqn", "cartpole")
    with pytest.raises(ValueError, match="no search space for env"):
        suggest(trial, "lem", "pong")


@pytest.mark.parametrize("algo", sorted(SPACES))
@pytest.mark.parametrize("env", ["cartpole", "lunarlander"])
def test_every_draw_is_a_train_command_that_rebuilds_it(algo, env):
    """Keyed by the schema's field names, every drawn setting is a `torchrl-em train`
    flag: the best trial's command rebuilds its configuration exactly."""
    import shlex

    from torchrl_em.cli import build_parser, config_from_args
    from torchrl_em.tuning.outputs import train_command

    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=4))
    settings = TuneSettings(
        algo=algo, env=env, trials=1, budget=10_000, progress=False, beyond_paper=True
    )
    for _ in range(5):
        overrides = trial_overrides(study.ask(), settings)
        command, missing = train_command(algo, env, settings.base_preset, overrides, seed="0")
        assert missing == []
        args = build_parser().parse_args(shlex.split(command)[1:])
        assert config_from_args(args) == preset(
            algo, env, settings.base_preset, seed=0, **copy.deepcopy(overrides)
        )
