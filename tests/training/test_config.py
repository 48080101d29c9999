import pytest

from torchrl_em.training import TrainConfig, preset


def test_paper_presets_match_table_1():
    cartpole = preset("lem", "cartpole")
    assert (cartpole.iterations, cartpole.batch_steps, cartpole.mu, cartpole.hidden) == (
        200,
        800,
        20,
        (32, 32),
    )
    assert (cartpole.max_steps, cartpole.gamma) == (200, 0.99)
    assert (cartpole.lem.delta, cartpole.lem.lr) == (1e-3, 1e-3)
    lunar = preset("lem", "lunarlander")
    assert (lunar.iterations, lunar.batch_steps, lunar.mu, lunar.hidden) == (
        2000,
        8000,
        160,
        (150, 150),
    )
    assert preset("cbem", "cartpole").cbem.delta == 1e-4
    assert preset("trpo", "cartpole").trpo.delta == 1e-3


def test_overrides_apply_on_top_of_preset():
    config = preset("lem", "cartpole", seed=3, mu=10, lem=dict(lr=0.01))
    assert (config.seed, config.mu, config.lem.lr, config.lem.delta) == (3, 10, 0.01, 1e-3)


def test_unknown_preset_lists_known_ones():
    with pytest.raises(ValueError, match="paper"):
        preset("lem", "cartpole", "fastest")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(iterations=0), "iterations"),
        (dict(batch_steps=0), "batch_steps"),
        (dict(mu=1), "mu"),
        (dict(max_steps=0), "max_steps"),
        (dict(gamma=0.0), "gamma"),
        (dict(num_envs=3), "divide"),
        (dict(mu=30, capacity=20), "larger than the repository"),
        (dict(hidden=(0,)), "hidden"),
    ],
)
def test_bad_settings_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**kwargs)


def test_bad_algo_settings_raise():
    with pytest.raises(ValueError, match="delta"):
        preset("lem", "cartpole", lem=dict(delta=0.0))
    with pytest.raises(ValueError, match="optimizer"):
        preset("lem", "cartpole", lem=dict(optimizer="rmsprop"))
