"""The schema: each setting declared once, and every front derived from it agrees."""

import dataclasses
import math

import pytest

from torchrl_em.cli import algorithm_flags, build_parser, config_from_args
from torchrl_em.config.schema import ALGO_CONFIGS, RUN_SETTINGS, LEMConfig, TrainConfig
from torchrl_em.config.settings import check_setting, setting_info


def test_every_setting_has_a_doc_and_a_valid_default():
    checked = 0
    for cls in (TrainConfig, *ALGO_CONFIGS.values()):
        for name, info in setting_info(cls).items():
            assert info.doc and len(info.doc) > 10, (cls.__name__, name)
            assert check_setting(info, info.default) == info.default, (cls.__name__, name)
            checked += 1
    assert checked > 85


def _cli_defaults(algo: str) -> dict:
    """What `torchrl-em train --algo ALGO` resolves each flag to when it is not given:
    the parser leaves it unset (None), so the preset or the schema default applies."""
    args = build_parser().parse_args(["train", "--algo", algo])
    return vars(args)


@pytest.mark.parametrize("algo", sorted(ALGO_CONFIGS))
def test_python_cli_and_hydra_agree_on_every_default(algo):
    """Walk every field of the algorithm's schema class: the Python class, a `train` flag
    that is unset unless given (so it cannot carry a default of its own), its help naming
    the schema default, and, for the trainers' algorithms, the Hydra config's default."""
    hydra = None
    if algo in ("lem", "cbem", "trpo"):
        from torchrl_em.trainers import configs

        hydra = {
            "lem": configs.LEMTrainerConfig,
            "cbem": configs.CBEMTrainerConfig,
            "trpo": configs.TRPOTrainerConfig,
        }[algo]
        hydra_fields = {f.name: f for f in dataclasses.fields(hydra)}
    defaults = dataclasses.asdict(ALGO_CONFIGS[algo]())
    flags, cli = algorithm_flags(), _cli_defaults(algo)
    helps = {a.dest: a.help for a in build_parser()._subparsers._group_actions[0].choices["train"]._actions}
    walked = 0
    for name, default in defaults.items():
        info = setting_info(ALGO_CONFIGS[algo])[name]
        assert info.default == default
        assert algo in flags[name] and cli[name] is None, name
        assert "schema default" in helps[name] and algo.upper() in helps[name]
        if hydra is not None:
            f = hydra_fields[name]
            value = f.default_factory() if f.default is dataclasses.MISSING else f.default
            expected = list(default) if isinstance(default, tuple) else default
            assert value == expected, (algo, name, value, default)
        walked += 1
    assert walked == len(dataclasses.fields(ALGO_CONFIGS[algo]))


def test_run_settings_are_flags_with_the_schema_defaults():
    args = build_parser().parse_args(["train", "--preset", "paper"])
    assert all(getattr(args, name) is None for name in RUN_SETTINGS)
    config = config_from_args(args)  # the paper preset on CartPole is the schema default
    assert dataclasses.asdict(config) == dataclasses.asdict(TrainConfig())


def test_the_task_sets_the_episode_limit():
    assert TrainConfig(env="lunarlander").max_steps == 1000
    assert TrainConfig(env="lunarlander-t200").max_steps == 200
    assert TrainConfig(env="cartpole").max_steps == 200
    assert TrainConfig(env="lunarlander", max_steps=300).max_steps == 300


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(iterations=0), "iterations must be >= 1"),
        (dict(batch_steps=0), "batch_steps"),
        (dict(mu=1), "mu must be >= 2"),
        (dict(max_steps=0), r"max_steps \(T\)"),
        (dict(gamma=0.0), "gamma must lie in"),
        (dict(num_envs=3), "divide"),
        (dict(mu=30, capacity=20), "larger than the repository"),
        (dict(hidden=(0,)), "hidden"),
        (dict(seed=-1), "seed"),
        (dict(env="pong"), "unknown env 'pong'"),
        (dict(env="bipedalwalker"), "is now named bipedalwalker-t200"),
        (dict(iterations=2.5), "must be an integer"),
        (dict(gamma="0.9"), "must be a number"),
    ],
)
def test_bad_run_settings_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**kwargs)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(delta=0.0), "delta must be positive"),
        (dict(lr=math.inf), "finite"),
        (dict(optimizer="rmsprop"), "optimizer must be one of"),
        (dict(credit="gae"), "return_transform"),
        (dict(psi="baseline"), "credit='gae'"),
        (dict(adapt_lr=1.0), "adapt_lr"),
        (dict(value_hidden=(0, 4)), "value_hidden"),
        (dict(entropy_coeff=math.nan), "entropy_coeff"),
    ],
)
def test_bad_lem_settings_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LEMConfig(**kwargs)


def test_lists_become_tuples_and_ints_floats():
    config = LEMConfig(value_hidden=[64, 64], delta=1, credit="gae", return_transform="shift")
    assert config.value_hidden == (64, 64) and isinstance(config.delta, float)


def test_validate_rechecks_a_changed_setting():
    config = TrainConfig()
    config.lem.delta = -1.0
    with pytest.raises(ValueError, match="delta must be positive"):
        config.validate()


def test_a_flag_shared_by_algorithms_parses_the_same_for_each():
    """One flag per name: the algorithms that share a setting name declare it with the
    same type (and the same 'none'), so one parser serves them all."""
    shared = {name: per for name, per in algorithm_flags().items() if len(per) > 1}
    assert len(shared) >= 10
    for name, per in shared.items():
        assert len({(info.kind, info.optional) for info in per.values()}) == 1, name


def test_max_samples_needs_minibatches():
    with pytest.raises(ValueError, match="needs minibatches > 1"):
        LEMConfig(max_samples=4096).validate()
    LEMConfig(max_samples=4096, minibatches=16).validate()
