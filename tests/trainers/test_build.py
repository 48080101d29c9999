"""make_trainer: a preset as a TorchRL trainer that learns exactly as `torchrl-em train`."""

import math

import pytest
import torch

from torchrl_em import train
from torchrl_em.cli import main
from torchrl_em.config.presets import preset
from torchrl_em.trainers import (
    BaselineTrainer,
    CBEMTrainer,
    LEMTrainer,
    RunRecorder,
    TRPOTrainer,
    make_trainer,
)
from torchrl_em.training.metrics import read_metrics


@pytest.mark.parametrize(
    "algo, name, overrides",
    [
        ("lem", "default", dict(iterations=12)),
        (
            "lem",
            "default",
            dict(iterations=6, batch_steps=208, credit="gae", return_transform="shift"),
        ),
        ("cbem", "default", dict(iterations=12)),
        ("trpo", "paper", dict(iterations=4)),
    ],
)
def test_the_trainer_and_the_command_line_learn_the_same(algo, name, overrides):
    """Same settings and seed: the same batch returns and, at the end, the same policy
    parameters bit for bit (the trainer and train() use the same builders, in the same
    order)."""
    config = preset(algo, "cartpole", name, seed=5, **overrides)
    result = train(config, progress=False)
    cli_policy = {k: v.clone() for k, v in result.actor.state_dict().items()}
    trainer = make_trainer(config, progress_bar=False)
    assert isinstance(trainer, {"lem": LEMTrainer, "cbem": CBEMTrainer, "trpo": TRPOTrainer}[algo])
    trainer.train()
    cli_returns = [r["mean_return"] for r in result.rows if not math.isnan(r["mean_return"])]
    assert len(cli_returns) >= 3 and sum(r["status"] == "accepted" for r in result.rows) >= 2
    assert trainer.returns == pytest.approx(cli_returns, rel=0, abs=0)
    state = trainer.policy.state_dict()
    assert state.keys() == cli_policy.keys()
    assert all(torch.equal(state[k], cli_policy[k]) for k in state)
    assert trainer.collected_frames == config.iterations * config.batch_steps


@pytest.mark.parametrize("algo", ["ppo", "dqn", "reinforce"])
def test_the_baselines_run_on_the_same_trainer(algo):
    """PPO, DQN and REINFORCE: a BaselineTrainer on the collector's raw batch, learning
    exactly as the command line (whose engine it is)."""
    config = preset(algo, "cartpole", seed=2, iterations=4)
    result = train(config, progress=False)
    trainer = make_trainer(config, progress_bar=False)
    assert isinstance(trainer, BaselineTrainer)
    trainer.train()
    cli_returns = [r["mean_return"] for r in result.rows if not math.isnan(r["mean_return"])]
    assert len(cli_returns) >= 2
    assert trainer.returns == cli_returns
    state = trainer.policy.state_dict()
    assert all(torch.equal(v, result.actor.state_dict()[k]) for k, v in state.items())


def _untimed(rows):
    """The rows without their timings, NaN as a string (so that equal rows compare equal)."""
    return [
        {k: "nan" if v != v else v for k, v in r.items() if not k.endswith("seconds")} for r in rows
    ]


@pytest.mark.parametrize("algo", ["lem", "cbem", "ppo"])
def test_the_command_line_and_a_python_trainer_write_the_same_metrics(tmp_path, algo):
    """`torchrl-em train` and a trainer built in Python with a RunRecorder: the same
    metrics.csv, column for column (the timings aside), greedy evaluations included."""
    args = ["--algo", algo, "--env", "cartpole", "--seed", "4", "--iterations", "6"]
    assert (
        main(
            [
                "train",
                *args,
                "--eval-every",
                "3",
                "--eval-episodes",
                "2",
                "--no-progress",
                "--out",
                str(tmp_path / "cli"),
            ]
        )
        == 0
    )
    config = preset(algo, "cartpole", seed=4, iterations=6)
    trainer = make_trainer(config, progress_bar=False)
    recorder = RunRecorder(config, out_dir=tmp_path / "py", eval_every=3, eval_episodes=2)
    recorder.register(trainer)
    trainer.train()
    recorder.close()
    cli = read_metrics(tmp_path / "cli" / "metrics.csv")
    python = read_metrics(tmp_path / "py" / "metrics.csv")
    assert len(cli) == 6 and "greedy_mean" in cli[2] and "greedy_mean" in cli[5]
    assert any(r["episodes"] for r in cli) and len(cli[0]) > 10
    assert _untimed(python) == _untimed(cli)
    assert [r["iteration"] for r in recorder.rows] == list(range(1, 7))


@pytest.mark.parametrize(
    "algo, normalize, min_new",
    [("lem", False, 0), ("lem", True, 0), ("cbem", False, 5)],
    ids=["lem", "lem-normalized", "cbem-min-new-episodes"],
)
def test_a_recorder_checkpoint_resumes_exactly(tmp_path, algo, normalize, min_new):
    """The recorder's stop, checkpoint and restore, driven from Python: a run cut after
    its checkpoint at iteration 4 and resumed ends as the uncut run does; with
    ``normalize_observations`` the normaliser's running statistics too, with
    ``min_new_episodes`` the count of episodes since the last update."""
    config = preset(
        algo,
        "cartpole",
        seed=6,
        iterations=8,
        normalize_observations=normalize,
        min_new_episodes=min_new,
        **(dict(mu=5, capacity=5) if min_new else {}),  # short of 5 new episodes at the cut
    )

    def run(out, iterations=None, restore=None):
        trainer = make_trainer(config, progress_bar=False)
        recorder = RunRecorder(config, out_dir=out, checkpoint_every=4)
        recorder.register(trainer)
        if restore is not None:
            recorder.restore(torch.load(restore, weights_only=False))
        if iterations is not None:  # cut the run: stop after this iteration
            trainer.register_op(
                "post_steps",
                lambda: recorder.iteration >= iterations and trainer.request_stop("cut"),
            )
        trainer.train()
        recorder.close()
        return recorder, trainer

    full, full_trainer = run(tmp_path / "full")
    assert sum(r["status"] == "accepted" for r in full.rows) >= 4  # updates were exercised
    cut, _ = run(tmp_path / "cut", iterations=4)
    assert cut.iteration == 4 and len(cut.rows) == 4
    counted = torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=False)["new_episodes"]
    assert (counted > 0) == (min_new > 0)  # a count mid-way was carried over
    if min_new:
        assert "waiting" in [r["status"] for r in full.rows[1:]]  # updates were held back
    resumed, resumed_trainer = run(tmp_path / "cut", restore=tmp_path / "cut" / "checkpoint.pt")
    assert resumed.iteration == full.iteration == 8
    assert _untimed(resumed.rows) == _untimed(full.rows)
    state = resumed_trainer.policy.state_dict()
    assert all(torch.equal(v, full_trainer.policy.state_dict()[k]) for k, v in state.items())
    statistics = resumed.normalization()
    if normalize:
        assert statistics["count"].item() > 8 * config.batch_steps  # steps and resets
        assert all(torch.equal(v, full.normalization()[k]) for k, v in statistics.items())
    else:
        assert statistics is None


def test_a_normalising_run_saves_its_statistics_and_evaluates_greedily_with_them(tmp_path):
    """``train`` writes normalization.pt beside policy.pt (what evaluate loads), and its
    greedy evaluations run on the statistics of the moment."""
    config = preset("lem", "cartpole", seed=1, iterations=3, normalize_observations=True)
    result = train(config, out_dir=tmp_path / "run", progress=False, eval_every=3, eval_episodes=2)
    saved = torch.load(tmp_path / "run" / "normalization.pt", weights_only=True)
    assert saved["count"].item() >= 3 * config.batch_steps
    assert math.isfinite(result.rows[-1]["greedy_mean"])
    plain = train(
        preset("lem", "cartpole", seed=1, iterations=3), out_dir=tmp_path / "plain", progress=False
    )
    assert not (tmp_path / "plain" / "normalization.pt").exists()
    assert [r["mean_return"] for r in plain.rows] != [r["mean_return"] for r in result.rows]


@pytest.mark.parametrize("algo", ["lem", "cbem", "trpo"])
def test_a_trainer_built_without_settings_has_the_schema_defaults(algo):
    """Every schema field the update keeps under its own name has the schema default when
    the trainer is given no settings (the trainers declare none of their own)."""
    import dataclasses

    from torchrl.collectors import Collector

    from torchrl_em.config.schema import ALGO_CONFIGS
    from torchrl_em.envs import make_env
    from torchrl_em.models import make_categorical_actor
    from torchrl_em.trainers.build import TRAINERS

    env = make_env("cartpole", num_envs=2, seed=0)
    actor = make_categorical_actor(env)
    collector = Collector(
        env, actor, frames_per_batch=40, total_frames=-1, auto_register_policy_transforms=False
    )
    trainer = TRAINERS[algo](
        collector=collector,
        total_frames=40,
        mu=4,
        max_steps=200,
        actor_network=actor,
        progress_bar=False,
    )
    collector.shutdown()
    defaults = dataclasses.asdict(ALGO_CONFIGS[algo]())
    kept = {k: getattr(trainer.update, k) for k in defaults if hasattr(trainer.update, k)}
    if algo == "lem":  # the built optimizer, at the schema's learning rate
        assert type(kept.pop("optimizer")).__name__ == "Adam"
        assert trainer.update.optimizer.param_groups[0]["lr"] == defaults["lr"]
    assert len(kept) >= 5, kept
    for name, value in kept.items():
        assert value == defaults[name] or (value is None and defaults[name] is None), name
