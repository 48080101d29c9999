import pytest

from torchrl_em.cli import main
from torchrl_em.training import TrainConfig, preset
from torchrl_em.training.config import PRESETS, preset_changes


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


def test_presets_table_lists_every_preset_with_its_changes(capsys):
    """`torchrl-em presets` prints one row per named preset, and a row's changes are
    exactly the settings where it differs from that algorithm's paper preset."""
    assert main(["presets"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ")]
    listed = {tuple(cell.strip() for cell in row.split("|")[1:4]) for row in rows[1:]}
    assert listed == set(PRESETS) and len(PRESETS) > 40
    changes = preset_changes("cbem", "cartpole", "optuna-4seeds-mu10")
    assert changes["mu"] == 10 and changes["capacity"] == 10 and changes["gamma"] == 1.0
    assert "seed" not in changes and not any(k.startswith("lem.") for k in changes)
    mu5 = preset_changes("cbem", "cartpole", "optuna-4seeds")
    assert {k for k in changes if changes[k] != mu5.get(k)} == {"mu", "capacity"}
    assert preset_changes("lem", "cartpole", "paper") == {}
    assert main(["presets", "--algo", "lem", "--env", "cartpole"]) == 0
    out = capsys.readouterr().out
    assert "| lem | cartpole | tuned | iterations=500, batch_steps=104, gamma=1," in out
    assert "cbem" not in out and "lunarlander" not in out


def test_presets_of_an_empty_selection_is_an_error(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["presets", "--algo", "dqn", "--env", "pendulum"])
    assert stop.value.code == 2
    assert "no presets for algo 'dqn' on env 'pendulum'" in capsys.readouterr().err
