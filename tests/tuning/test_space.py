"""Every draw of every search space is a valid configuration."""

import dataclasses
import json
from pathlib import Path

import optuna
import pytest

from torchrl_em.training.config import preset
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
        config = preset(algo, env, "paper", **overrides)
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
        algo="lem", env="lunarlander", trials=1, budget=10_000, progress=False, beyond_paper=True
    )
    credits = []
    for _ in range(30):
        overrides = trial_overrides(study.ask(), settings)
        config = preset("lem", "lunarlander", "paper", **overrides)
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
        algo="cbem", env="lunarlander", trials=1, budget=10_000, progress=False, beyond_paper=True
    )
    seen = set()
    for _ in range(40):
        config = preset("cbem", "lunarlander", "paper", **trial_overrides(study.ask(), settings))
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
        algo="trpo", env="lunarlander", trials=1, budget=10_000, progress=False, beyond_paper=True
    )
    seen = [
        preset("trpo", "lunarlander", **trial_overrides(study.ask(), beyond)).trpo.return_transform
        for _ in range(20)
    ]
    assert set(seen) == {None, "rank"}
    plain = TuneSettings(algo="trpo", env="lunarlander", trials=1, budget=10_000)
    assert "return_transform" not in trial_overrides(study.ask(), plain)["trpo"]


def test_unknown_algo_or_env_is_refused():
    trial = optuna.create_study().ask()
    with pytest.raises(ValueError, match="no search space for algo"):
        suggest(trial, "dqn", "cartpole")
    with pytest.raises(ValueError, match="no search space for env"):
        suggest(trial, "lem", "pong")


@pytest.mark.parametrize("algo", ["lem", "cbem"])
def test_optuna_presets_are_their_studies_best_trials(algo):
    """Each ``optuna`` preset is exactly what its committed study's best.json says."""
    import json
    from pathlib import Path

    best_file = Path(__file__).parents[2] / f"benchmarks/results/tuning/cartpole-{algo}/best.json"
    best = json.loads(best_file.read_text())
    assert best["tuning_seeds"] == [1000, 1001] and best["algo"] == algo
    from_study = preset(algo, "cartpole", "paper", seed=0, **best["preset_overrides"])
    assert preset(algo, "cartpole", "optuna", seed=0) == from_study


def test_lunarlander_optuna_gae_preset_is_its_studys_best_trial():
    """Beyond the paper: LEM's per-step GAE preset is exactly its study's best.json."""
    import json
    from pathlib import Path

    folder = Path(__file__).parents[2] / "benchmarks/results/tuning/lunarlander200-lem-beyond"
    best = json.loads((folder / "best.json").read_text())
    assert best["tuning_seeds"] == [1000] and best["algo"] == "lem"
    from_study = preset("lem", "lunarlander", "paper", seed=0, **best["preset_overrides"])
    assert preset("lem", "lunarlander", "optuna-gae", seed=0) == from_study
    assert preset("lem", "lunarlander", "paper").lem.credit == "trajectory"  # off in paper


def test_cartpole_gae_presets_are_their_studys_trials():
    """The two beyond-the-paper CartPole presets are exactly trials 14 (the study's best,
    best.json) and 12 of the committed study, rebuilt through the search space."""
    import json
    from pathlib import Path

    folder = Path(__file__).parents[2] / "benchmarks/results/tuning/cartpole-lem-beyond"
    best = json.loads((folder / "best.json").read_text())
    assert best["best_trial"] == 14 and best["tuning_seeds"] == [1000, 1001]
    from_best = preset("lem", "cartpole", "paper", seed=0, **best["preset_overrides"])
    assert preset("lem", "cartpole", "optuna-gae", seed=0) == from_best
    study = optuna.load_study(study_name="lem-cartpole", storage=f"sqlite:///{folder / 'study.db'}")
    trial = study.trials[12]
    assert trial.state == optuna.trial.TrialState.COMPLETE
    settings = TuneSettings(
        algo="lem", env="cartpole", trials=1, budget=50_000, beyond_paper=True, progress=False
    )
    overrides = trial_overrides(optuna.trial.FixedTrial(trial.params), settings)
    assert preset("lem", "cartpole", "optuna-gae-steps", seed=0) == preset(
        "lem", "cartpole", "paper", seed=0, **overrides
    )
    solves = [trial.user_attrs.get(f"solve_steps_seed{s}") for s in (1000, 1001)]
    assert solves == [21312, 21504]  # it solved both tuning seeds (the rule that chose it)


def test_pendulum_optuna_gae_preset_is_its_studys_best_trial():
    import json
    from pathlib import Path

    folder = Path(__file__).parents[2] / "benchmarks/results/tuning/pendulum-lem-beyond"
    best = json.loads((folder / "best.json").read_text())
    assert best["tuning_seeds"] == [1000, 1001] and best["best_trial"] == 11
    from_study = preset("lem", "pendulum", "paper", seed=0, **best["preset_overrides"])
    assert preset("lem", "pendulum", "optuna-gae", seed=0) == from_study
    assert from_study.lem.minibatches == 16  # the new option is what it tuned


def test_lunarlander_gae_t1000_preset_is_optuna_gae_with_its_three_changes():
    """The T = 1000 preset is what its comment says: "optuna-gae" at T = 1000 and 1M
    steps with 16 minibatches, 4 epochs and the adaptive lambda start, nothing else."""
    changed = preset(
        "lem",
        "lunarlander",
        "optuna-gae",
        seed=0,
        iterations=489,
        max_steps=1000,
        lem=dict(
            **{
                k: v
                for k, v in vars(preset("lem", "lunarlander", "optuna-gae").lem).items()
                if k not in ("epochs", "minibatches", "adapt_lambda")
            },
            epochs=4,
            minibatches=16,
            adapt_lambda=3.0,
        ),
    )
    assert preset("lem", "lunarlander", "gae-T1000", seed=0) == changed


@pytest.mark.parametrize(
    "folder, algo, env, name, best_trial, seeds",
    [
        ("cartpole-cbem-4seeds", "cbem", "cartpole", "optuna-4seeds", 26, [1000, 1001, 1002, 1003]),
        ("lunarlander200-cbem", "cbem", "lunarlander", "optuna", 14, [1000]),
        ("lunarlander200-trpo", "trpo", "lunarlander", "optuna", 2, [1000]),
    ],
)
def test_session8_presets_are_their_studys_best_trials(folder, algo, env, name, best_trial, seeds):
    """The CBEM and TRPO presets of session 8 are exactly their committed studies' best
    trials, tuned on seeds >= 1000 only."""
    import json
    from pathlib import Path

    path = Path(__file__).parents[2] / "benchmarks/results/tuning" / folder
    best = json.loads((path / "best.json").read_text())
    assert best["best_trial"] == best_trial and best["tuning_seeds"] == seeds
    assert best["algo"] == algo and best["env"] == env
    from_best = preset(algo, env, "paper", seed=0, **best["preset_overrides"])
    assert preset(algo, env, name, seed=0) == from_best


@pytest.mark.parametrize(
    "folder, searched_subsample", [("lunarlander200-cbem", True), ("lunarlander200-trpo", False)]
)
def test_session8_presets_are_expressible_as_train_flags(folder, searched_subsample):
    """``--hessian-subsample`` (added with these studies) completes the CBEM and TRPO
    flags: the best trial's ``torchrl-em train`` command rebuilds its preset exactly."""
    import json
    import shlex
    from pathlib import Path

    from torchrl_em.cli import build_parser, config_from_args
    from torchrl_em.tuning.outputs import train_command

    path = Path(__file__).parents[2] / "benchmarks/results/tuning" / folder
    best = json.loads((path / "best.json").read_text())
    overrides = best["preset_overrides"]
    command, missing = train_command(best["algo"], best["env"], "paper", overrides, seed="0")
    assert missing == []
    assert ("--hessian-subsample 1" in command) == searched_subsample  # CBEM's space has it
    args = build_parser().parse_args(shlex.split(command)[1:])
    assert config_from_args(args) == preset(best["algo"], best["env"], "optuna", seed=0)


def test_cbem_gae_t1000_rank_preset_is_what_solved_its_tuning_seeds():
    """Beyond the paper: CBEM's T = 1000 preset is exactly the flags of the runs that
    chose it (their committed config.json, tuning seeds 1000-1002)."""
    folder = Path(__file__).parents[2] / "benchmarks/results/lunarlander-beyond"
    folder = folder / "T1000-cbem-segments/runs"
    chosen = preset("cbem", "lunarlander", "gae-T1000-rank", seed=0)
    expected = {k: v for k, v in dataclasses.asdict(chosen).items() if k != "seed"}
    expected["hidden"] = list(expected["hidden"])
    checked = 0
    for seed in (1000, 1001, 1002):
        run = json.loads((folder / f"cbem-L25-seed{seed}-tuning/config.json").read_text())
        assert run["seed"] == seed
        for key in ("iterations", "batch_steps", "mu", "capacity", "max_steps"):
            assert run[key] == expected[key], key
        for key in ("gamma", "hidden", "num_envs"):
            assert run[key] == expected[key], key
        # fields added since those runs (speed options) must sit at their defaults
        newer = {k: v for k, v in expected["cbem"].items() if k not in run["cbem"]}
        assert newer == {"gram_precision": "float64"}
        assert run["cbem"] == {k: v for k, v in expected["cbem"].items() if k in run["cbem"]}
        checked += 1
    assert checked == 3
    assert chosen.cbem.credit == "gae" and preset("cbem", "lunarlander").cbem.credit == "trajectory"


def test_trpo_t1000_preset_is_what_ran_on_its_tuning_seeds():
    """TRPO's T = 1000 preset is exactly the flags of its tuning runs (committed
    config.json, tuning seeds 1000-1002), and differs from them only in the seed."""
    folder = Path(__file__).parents[2] / "benchmarks/results/lunarlander-beyond/T1000-trpo/runs"
    expected = dataclasses.asdict(preset("trpo", "lunarlander", "T1000", seed=0))
    expected["hidden"] = list(expected["hidden"])
    checked = 0
    for seed in (1000, 1001, 1002):
        run = json.loads(
            (folder / f"trpo-b8192-mu16-norank-d1e-2-seed{seed}-tuning/config.json").read_text()
        )
        assert run["seed"] == seed
        differing = {k for k in expected if k != "seed" and run.get(k) != expected[k]}
        assert differing == set(), differing
        checked += 1
    assert checked == 3
    assert preset("trpo", "lunarlander", "T1000").trpo.return_transform is None


def test_cbem_t1000_fast_preset_is_what_ran_on_its_tuning_seeds():
    """CBEM's cheaper T = 1000 preset is exactly the flags of its tuning runs (committed
    config.json, tuning seeds 1000-1005): "gae-T1000-rank" with a 64x64 critic and the
    float32 Gram matrix."""
    folder = Path(__file__).parents[2] / "benchmarks/results/lunarlander-beyond"
    folder = folder / "T1000-cbem-segments/runs"
    expected = dataclasses.asdict(preset("cbem", "lunarlander", "gae-T1000-rank-fast", seed=0))
    expected["hidden"] = list(expected["hidden"])
    expected["cbem"]["value_hidden"] = list(expected["cbem"]["value_hidden"])
    checked = 0
    for seed in range(1000, 1006):
        tail = "-tuning-s12" if seed == 1000 else "-tuning"
        name = f"cbem-gae-T1000-rank-vh64-f32-seed{seed}{tail}/config.json"
        run = json.loads((folder / name).read_text())
        assert run["seed"] == seed
        differing = {k for k in expected if k != "seed" and run.get(k) != expected[k]}
        assert differing == set(), differing
        checked += 1
    assert checked == 6
    base = preset("cbem", "lunarlander", "gae-T1000-rank").cbem
    assert (base.value_hidden, base.gram_precision) == (None, "float64")


@pytest.mark.parametrize(
    ("algo", "run_name"),
    [
        ("lem", "probe-session10/runs/lem-gae-rank-seed1000-tuning"),
        ("cbem", "probe-session12/runs/cbem-seg-d3e-3-seed1000-tuning"),
    ],
)
def test_bipedalwalker_recipe_presets_are_what_ran_on_the_tuning_seed(algo, run_name):
    """The BipedalWalker "gae-rank" presets are exactly the flags of the in-sample probes
    they came from (committed config.json, tuning seed 1000), but for the seed (other
    algorithms' sections, which those runs never read, are not compared)."""
    folder = Path(__file__).parents[2] / "benchmarks/results/bipedalwalker-2M"
    run = json.loads((folder / run_name / "config.json").read_text())
    expected = dataclasses.asdict(preset(algo, "bipedalwalker", "gae-rank", seed=0))
    expected["hidden"] = list(expected["hidden"])
    assert run["seed"] == 1000
    shared = {k for k, v in expected.items() if k != "seed" and not isinstance(v, dict)}
    assert {k for k in shared if run.get(k) != expected[k]} == set()
    # fields added since those runs (speed options) must sit at their defaults
    newer = {k: v for k, v in expected[algo].items() if k not in run[algo]}
    assert newer in ({}, {"gram_precision": "float64"})
    assert run[algo] == {k: v for k, v in expected[algo].items() if k in run[algo]}
    assert getattr(preset(algo, "bipedalwalker"), algo).credit == "trajectory"  # paper


def test_cbem_cartpole_mu10_preset_is_what_ran_on_its_tuning_seeds():
    """CBEM's CartPole "optuna-4seeds-mu10" is exactly the flags of its tuning runs
    (committed config.json, tuning seeds 1000-1011): "optuna-4seeds" with mu = capacity
    = 10, and nothing else changed."""
    folder = Path(__file__).parents[2] / "benchmarks/results/cartpole-cbem-mu10/tuning/runs"
    expected = dataclasses.asdict(preset("cbem", "cartpole", "optuna-4seeds-mu10", seed=0))
    expected["hidden"] = list(expected["hidden"])
    checked = 0
    for seed in range(1000, 1012):
        run = json.loads((folder / f"mu10-s{seed}/config.json").read_text())
        assert run["seed"] == seed
        differing = {k for k in expected if k != "seed" and run.get(k) != expected[k]}
        assert differing == set(), differing
        checked += 1
    assert checked == 12
    base = dataclasses.asdict(preset("cbem", "cartpole", "optuna-4seeds", seed=0))
    base["hidden"] = list(base["hidden"])
    assert {k for k in base if base[k] != expected[k]} == {"mu", "capacity"}
