"""Every user-facing entry rejects bad input with a clear message (table-driven).

Two tables: API calls (``CASES``: the error type and message), and command lines
(``CLI_CASES``: ``torchrl-em`` exits with status 2 and the message, and the files under
the test's directory are exactly what they were before, byte for byte: nothing written,
and for the resume cases nothing of the earlier run changed or removed).
"""

import copy
import functools
import math
import os
import re
import shutil
import tempfile
import types
from pathlib import Path

import gymnasium as gym
import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import GymWrapper
from torchrl.modules import ProbabilisticActor

from tests.conftest import make_actor, make_trajectories
from torchrl_em.cli import main
from torchrl_em.data import EpisodeRepository
from torchrl_em.data.validate import check_actor_action_spec
from torchrl_em.functional import lambertw
from torchrl_em.models import make_categorical_actor, make_gaussian_actor
from torchrl_em.objectives import LEMLoss
from torchrl_em.optimizers import CBEM, LEM, TRPO
from torchrl_em.training import preset
from torchrl_em.training.checkpoint import CheckpointError, load_checkpoint, save_checkpoint


class _PositivePair(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.linear = torch.nn.Linear(4, 2)

    def forward(self, observation):
        out = torch.nn.functional.softplus(self.linear(observation)) + 1e-3
        return out[..., :1], out[..., 1:]


def _beta_actor():
    """An actor over a distribution no update supports (no closed-form state KL)."""
    module = TensorDictModule(
        _PositivePair(), ["observation"], ["concentration1", "concentration0"]
    )
    return ProbabilisticActor(
        module,
        in_keys=["concentration1", "concentration0"],
        distribution_class=torch.distributions.Beta,
    )


def _lem(actor=None):
    loss = LEMLoss(actor or make_actor())
    return LEM(loss, torch.optim.Adam(loss.parameters(), lr=1e-3))


def _with_reward(value):
    td = make_trajectories()
    td["next", "reward"][0, 0] = value
    return td


def _unbounded_action_env():
    from torchrl.data import Composite, Unbounded

    return types.SimpleNamespace(
        action_spec=Unbounded(shape=(1,)),
        observation_spec=Composite(observation=Unbounded(shape=(3,))),
    )


def _with_observation(value):
    td = make_trajectories()
    td["observation"][1, 0, 0] = value
    return td


def _corrupt_checkpoint(tmp_path):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(b"\x00garbage")
    return load_checkpoint(path)


CASES = {
    "delta <= 0 (LEM)": (
        lambda tmp: preset("lem", "cartpole", lem=dict(delta=0.0)),
        ValueError,
        "delta must be positive",
    ),
    "delta <= 0 (CBEM)": (lambda tmp: CBEM(make_actor(), delta=-1e-4), ValueError, "delta"),
    "delta <= 0 (TRPO)": (lambda tmp: TRPO(make_actor(), delta=0.0), ValueError, "delta"),
    "mu larger than the repository": (
        lambda tmp: preset("lem", "cartpole", mu=40, capacity=20),
        ValueError,
        "larger than the repository",
    ),
    "T <= 0 (config)": (
        lambda tmp: preset("lem", "cartpole", max_steps=0),
        ValueError,
        "max_steps (T)",
    ),
    "T <= 0 (repository)": (lambda tmp: EpisodeRepository(10, 0), ValueError, "max_steps (T)"),
    "continuous-action env": (
        lambda tmp: make_categorical_actor(GymWrapper(gym.make("Pendulum-v1"))),
        TypeError,
        "JointActionDiscretizer",
    ),
    "unsupported (Beta) actor (LEM)": (
        lambda tmp: _lem(_beta_actor()).step(_beta_batch()),
        TypeError,
        "torchrl_em algorithms",
    ),
    "unsupported (Beta) actor (CBEM)": (
        lambda tmp: CBEM(_beta_actor()).step(_beta_batch()),
        TypeError,
        "torchrl_em algorithms",
    ),
    "NaN reward (LEM)": (
        lambda tmp: _lem().step(_with_reward(float("nan"))),
        ValueError,
        "non-finite",
    ),
    "inf reward (LEM)": (
        lambda tmp: _lem().step(_with_reward(float("inf"))),
        ValueError,
        "non-finite",
    ),
    "NaN reward (CBEM)": (
        lambda tmp: CBEM(make_actor()).step(_with_reward(float("nan"))),
        ValueError,
        "non-finite",
    ),
    "inf reward (TRPO)": (
        lambda tmp: TRPO(make_actor()).step(_with_reward(float("inf"))),
        ValueError,
        "non-finite",
    ),
    "empty batch (LEM)": (lambda tmp: _lem().step(make_trajectories()[:0]), ValueError, "empty"),
    "empty batch (CBEM)": (
        lambda tmp: CBEM(make_actor()).step(make_trajectories()[:0]),
        ValueError,
        "empty",
    ),
    "empty batch (TRPO)": (
        lambda tmp: TRPO(make_actor()).step(make_trajectories()[:0]),
        ValueError,
        "empty",
    ),
    "batch without action (LEM)": (
        lambda tmp: _lem().step(make_trajectories().exclude("action")),
        ValueError,
        "LEM: the batch has no action entry 'action'; add it, or point the update at another "
        "key with loss.set_keys(action=...)",
    ),
    "batch without action (CBEM)": (
        lambda tmp: CBEM(make_actor()).step(make_trajectories().exclude("action")),
        ValueError,
        "CBEM: the batch has no action entry 'action'",
    ),
    "batch without action (TRPO)": (
        lambda tmp: TRPO(make_actor()).step(make_trajectories().exclude("action")),
        ValueError,
        "TRPO: the batch has no action entry 'action'",
    ),
    "batch without reward (LEM)": (
        lambda tmp: _lem().step(make_trajectories().exclude(("next", "reward"))),
        ValueError,
        "LEM: the batch has no reward entry ('next', 'reward')",
    ),
    "batch without reward (CBEM)": (
        lambda tmp: CBEM(make_actor()).step(make_trajectories().exclude(("next", "reward"))),
        ValueError,
        "CBEM: the batch has no reward entry ('next', 'reward')",
    ),
    "batch without reward (TRPO)": (
        lambda tmp: TRPO(make_actor()).step(make_trajectories().exclude(("next", "reward"))),
        ValueError,
        "TRPO: the batch has no reward entry ('next', 'reward')",
    ),
    "NaN observation (LEM)": (
        lambda tmp: _lem().step(_with_observation(math.nan)),
        ValueError,
        "LEM: the batch holds non-finite (NaN or inf) values in 'observation'",
    ),
    "NaN observation (CBEM)": (
        lambda tmp: CBEM(make_actor()).step(_with_observation(math.nan)),
        ValueError,
        "CBEM: the batch holds non-finite (NaN or inf) values in 'observation'",
    ),
    "inf observation (TRPO)": (
        lambda tmp: TRPO(make_actor()).step(_with_observation(math.inf)),
        ValueError,
        "TRPO: the batch holds non-finite (NaN or inf) values in 'observation'",
    ),
    "tanh_normal actor on an unbounded action spec": (
        lambda tmp: make_gaussian_actor(_unbounded_action_env(), distribution="tanh_normal"),
        ValueError,
        "distribution='tanh_normal' squashes actions onto the action bounds, but the env's "
        "action spec (UnboundedContinuous) is unbounded",
    ),
    "empty repository": (lambda tmp: EpisodeRepository(5, 10).sample(2), ValueError, "empty"),
    "corrupt checkpoint": (_corrupt_checkpoint, CheckpointError, "corrupt"),
    "checkpoint without keys": (
        lambda tmp: load_checkpoint(_edited_checkpoint(tmp)),
        CheckpointError,
        "lacks ['env_steps'",
    ),
    "LEMLoss without its action key": (
        lambda tmp: LEMLoss(make_actor())(make_trajectories().exclude("action")),
        ValueError,
        "no action entry 'action'",
    ),
    "LEMLoss without its mask key": (
        lambda tmp: LEMLoss(make_actor())(make_trajectories().exclude(("collector", "mask"))),
        ValueError,
        "no validity mask",
    ),
    "lambertw of a string": (lambda tmp: lambertw("1.0"), TypeError, "a tensor or a real number"),
    "lambertw below -1/e (Python float)": (lambda tmp: lambertw(-1.0), ValueError, "branch point"),
    "torch Categorical actor on GymEnv's one-hot spec": (
        lambda tmp: check_actor_action_spec(make_actor(4, 2), _gym_cartpole().action_spec),
        TypeError,
        "OneHotCategorical",
    ),
    "make_categorical_actor on GymEnv's one-hot spec": (
        lambda tmp: make_categorical_actor(_gym_cartpole()),
        TypeError,
        "categorical_action_encoding=True",
    ),
    "one-hot actor on an integer action spec": (
        lambda tmp: check_actor_action_spec(_one_hot_actor(), _gym_cartpole(True).action_spec),
        TypeError,
        "torch.distributions.Categorical",
    ),
    "LEMTrainer over a one-hot env with a Categorical actor": (
        lambda tmp: _lem_trainer_on_one_hot_env(),
        TypeError,
        "OneHotCategorical",
    ),
    "--num-envs 0 (API)": (
        lambda tmp: preset("lem", "cartpole", num_envs=0),
        ValueError,
        "num_envs must be >= 1",
    ),
    "cg_iterations 0 (TRPO config)": (
        lambda tmp: preset("trpo", "cartpole", trpo=dict(cg_iterations=0)),
        ValueError,
        "cg_iterations must be >= 1",
    ),
}


def _gym_cartpole(categorical: bool = False):
    from torchrl.envs import GymEnv

    if categorical:
        return GymEnv("CartPole-v1", categorical_action_encoding=True)
    return GymEnv("CartPole-v1")  # one-hot actions: TorchRL's default


def _one_hot_actor():
    from torchrl.modules import OneHotCategorical

    module = TensorDictModule(torch.nn.Linear(4, 2), ["observation"], ["logits"])
    return ProbabilisticActor(module, in_keys=["logits"], distribution_class=OneHotCategorical)


def _lem_trainer_on_one_hot_env():
    from torchrl.collectors import Collector

    from torchrl_em.trainers import LEMTrainer

    env = _gym_cartpole()
    actor = make_actor(4, 2)
    collector = Collector(
        env, actor, frames_per_batch=50, total_frames=-1, auto_register_policy_transforms=False
    )
    try:
        LEMTrainer(
            collector=collector,
            total_frames=100,
            mu=4,
            max_steps=200,
            loss_module=LEMLoss(actor),
            progress_bar=False,
        )
    finally:
        collector.shutdown()


def _edited_checkpoint(tmp):
    """A checkpoint as a user might leave it after editing it by hand: keys removed."""
    path = tmp / "edited.pt"
    config = preset("lem", "cartpole", iterations=3).to_dict()
    save_checkpoint(path, {"config": config, "iteration": 3})
    return path


def _beta_batch():
    td = make_trajectories()
    td["action"] = torch.full((*td.shape, 1), 0.5)
    return td


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_rejected_with_a_clear_message(case, tmp_path):
    build, error, message = CASES[case]
    with pytest.raises(error, match=re.escape(message)):
        build(tmp_path)


def test_the_api_table_covers_every_case():
    assert len(CASES) >= 29


# --- command lines ------------------------------------------------------------------------


def _snapshot(root):
    """Every file under ``root``: relative path -> bytes (directories as ``None``)."""
    found = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames:
            found[os.path.relpath(os.path.join(dirpath, name), root)] = None
        for name in filenames:
            path = os.path.join(dirpath, name)
            with open(path, "rb") as f:
                found[os.path.relpath(path, root)] = f.read()
    return found


def _earlier_run(tmp):
    """A directory holding an earlier run's files (and its checkpoint)."""
    run = tmp / "out"
    run.mkdir()
    for name, content in [
        ("metrics.csv", b"iteration\n1\n"),
        ("config.json", b"{}"),
        ("policy.pt", b"old weights"),
        ("checkpoint.pt", b"old checkpoint"),
    ]:
        (run / name).write_bytes(content)


def _edited_checkpoint_run(tmp):
    _earlier_run(tmp)
    (tmp / "out" / "checkpoint.pt").write_bytes(_edited_checkpoint(tmp).read_bytes())


def _damaged_checkpoint_run(tmp):
    _earlier_run(tmp)
    config = preset("lem", "cartpole", iterations=3).to_dict()
    state = {key: 0 for key in ("env_steps", "elapsed", "env", "carrier")}
    state |= {"config": config, "iteration": 2, "policy": [], "update": {}, "rows": [{}]}
    state |= {"repository": {}, "tracker": {}, "rng": torch.get_rng_state()}
    save_checkpoint(tmp / "out" / "checkpoint.pt", state, check=False)


@functools.cache
def _real_checkpoint() -> dict:
    """The checkpoint ``torchrl-em train --iterations 3`` (``TRAIN``) leaves at iteration 2."""
    from torchrl_em import train

    class _Stop(Exception):
        pass

    def stop_at_3(row):
        if row["iteration"] == 3:
            raise _Stop

    out = Path(tempfile.mkdtemp()) / "run"
    with pytest.raises(_Stop):
        train(
            preset("lem", "cartpole", iterations=3),
            out_dir=out,
            progress=False,
            checkpoint_every=2,
            callback=stop_at_3,
        )
    state = load_checkpoint(out / "checkpoint.pt")
    shutil.rmtree(out.parent)
    return state


def _checkpoint_edited(edit):
    """Setup: an earlier run whose (real) checkpoint had ``edit`` applied to it."""

    def setup(tmp):
        _earlier_run(tmp)
        state = copy.deepcopy(_real_checkpoint())
        state.pop("format_version")
        edit(state)
        save_checkpoint(tmp / "out" / "checkpoint.pt", state, check=False)

    return setup


def _nan_weights(state):
    first = next(iter(state["policy"]))
    state["policy"][first] = torch.full_like(state["policy"][first], math.nan)


def _a_file(tmp):
    (tmp / "out").write_text("not a directory")


def _no_write_permission(tmp, monkeypatch):
    # chmod cannot stop root (these tests may run as root): os.access is what is consulted.
    import torchrl_em.training.run_dir as run_dir

    (tmp / "locked").mkdir()
    real = os.access
    monkeypatch.setattr(
        run_dir.os, "access", lambda p, mode: False if "locked" in str(p) else real(p, mode)
    )


TRAIN = ["train", "--no-progress", "--iterations", "3", "--out", "{tmp}/out"]
REPRODUCE = ["reproduce", "--no-progress", "--seeds", "0", "--out", "{tmp}/out"]

#: name -> (command line, message on stderr, setup of the test directory or None)
CLI_CASES = {
    "--lambda-scale foo": ([*TRAIN, "--lambda-scale", "foo"], "lambda_scale must be one of", None),
    "--on-failure foo": ([*TRAIN, "--on-failure", "foo"], "on_failure must be one of", None),
    "--credit foo": ([*TRAIN, "--credit", "foo"], "credit must be one of", None),
    "--minibatches 0": ([*TRAIN, "--minibatches", "0"], "minibatches must be >= 1", None),
    "--adapt-lr 1": ([*TRAIN, "--adapt-lr", "1"], "adapt_lr must be > 1", None),
    "--adapt-lambda 0.5": (
        [*TRAIN, "--adapt-lambda", "0.5"],
        "adapt_lambda must be > 1",
        None,
    ),
    "--eval-every -1": ([*TRAIN, "--eval-every", "-1"], "eval_every must be >= 0", None),
    "--eval-episodes 0": (
        [*TRAIN, "--eval-every", "2", "--eval-episodes", "0"],
        "eval_episodes must be >= 1",
        None,
    ),
    "--entropy-coeff inf": (
        [*TRAIN, "--entropy-coeff", "inf"],
        "entropy_coeff must be a finite number",
        None,
    ),
    "--entropy-coeff with cbem": (
        [*TRAIN, "--algo", "cbem", "--entropy-coeff", "0.01"],
        "--entropy-coeff does not apply to --algo cbem",
        None,
    ),
    "--update-threads 0": (
        [*TRAIN, "--update-threads", "0"],
        "update_threads must be an integer >= 1",
        None,
    ),
    "--value-hidden 6x": ([*TRAIN, "--value-hidden", "6x"], "--value-hidden takes", None),
    "--psi foo": ([*TRAIN, "--psi", "foo"], "psi must be one of ('mean', 'baseline')", None),
    "--psi baseline without gae": (
        [*TRAIN, "--psi", "baseline"],
        "it needs credit='gae' (--credit gae)",
        None,
    ),
    "--credit gae without a transform": (
        [*TRAIN, "--credit", "gae"],
        "set return_transform to 'shift' or 'minmax'",
        None,
    ),
    "--return-transform shift with cbem": (
        [*TRAIN, "--algo", "cbem", "--return-transform", "shift"],
        "return_transform must be one of (None, 'rank')",
        None,
    ),
    "--credit reward_to_go with cbem": (
        [*TRAIN, "--algo", "cbem", "--credit", "reward_to_go"],
        "credit must be one of ('trajectory', 'gae')",
        None,
    ),
    "--segment-length 0": (
        [*TRAIN, "--algo", "cbem", "--credit", "gae", "--segment-length", "0"],
        "segment_length must be >= 1",
        None,
    ),
    "--gram-precision float16": (
        [*TRAIN, "--algo", "cbem", "--gram-precision", "float16"],
        "gram_precision must be one of ('float64', 'float32')",
        None,
    ),
    "--gram-precision with lem": (
        [*TRAIN, "--gram-precision", "float32"],
        "--gram-precision does not apply to --algo lem",
        None,
    ),
    "--return-transform shift with trpo": (
        [*TRAIN, "--algo", "trpo", "--return-transform", "shift"],
        "return_transform must be one of (None, 'rank')",
        None,
    ),
    "--segment-length with lem": (
        [*TRAIN, "--segment-length", "10"],
        "--segment-length does not apply to --algo lem",
        None,
    ),
    "--async-collection with trpo": (
        [*TRAIN, "--algo", "trpo", "--async-collection"],
        "async_collection would feed trpo",
        None,
    ),
    "--credit gae --gae-lambda 2": (
        [*TRAIN, "--credit", "gae", "--return-transform", "shift", "--gae-lambda", "2"],
        "gae_lambda must lie in [0, 1]",
        None,
    ),
    "--credit with trpo": (
        [*TRAIN, "--algo", "trpo", "--credit", "gae"],
        "--credit does not apply to --algo trpo",
        None,
    ),
    "--hyperparameters foo": (
        [*TRAIN, "--algo", "cbem", "--hyperparameters", "foo"],
        "hyperparameters must be one of",
        None,
    ),
    "--num-envs 0": ([*TRAIN, "--num-envs", "0"], "num_envs must be >= 1", None),
    "--seed -1": ([*TRAIN, "--seed", "-1"], "seed must lie in [0, 4294967296)", None),
    "--iterations 1e20": (
        [*TRAIN, "--iterations", "1e20"],
        "--iterations takes an integer, got '1e20'",
        None,
    ),
    "--iterations 10**20": (
        [*TRAIN, "--iterations", str(10**20)],
        "would need about",
        None,
    ),
    "--capacity 1e9 episodes": (
        [*TRAIN, "--capacity", str(10**9)],
        "would need about",
        None,
    ),
    "--batch-steps 8e9": ([*TRAIN, "--batch-steps", str(8 * 10**9)], "would need about", None),
    "--max-steps 1e9": ([*TRAIN, "--max-steps", str(10**9)], "would need about", None),
    "--delta inf": ([*TRAIN, "--delta", "inf"], "delta must be a finite number, got inf", None),
    "--lr nan": ([*TRAIN, "--lr", "nan"], "lr must be a finite number, got nan", None),
    "--gamma 0": ([*TRAIN, "--gamma", "0"], "gamma must lie in (0, 1]", None),
    "--hessian-subsample 0 (CBEM)": (
        [*TRAIN, "--algo", "cbem", "--hessian-subsample", "0"],
        "hessian_subsample must be >= 1",
        None,
    ),
    "--hessian-subsample with LEM": (
        [*TRAIN, "--hessian-subsample", "5"],
        "--hessian-subsample does not apply to --algo lem",
        None,
    ),
    "--cg-iterations 0 (CBEM)": (
        [*TRAIN, "--algo", "cbem", "--cg-iterations", "0"],
        "cg_iterations must be >= 1",
        None,
    ),
    "--cg-iterations 0 (TRPO)": (
        [*TRAIN, "--algo", "trpo", "--cg-iterations", "0"],
        "cg_iterations must be >= 1",
        None,
    ),
    "--workers 2 not dividing the batch": (
        [*TRAIN, "--workers", "2", "--batch-steps", "808"],
        "divisible by workers x num_envs",
        None,
    ),
    "--out an existing file": (TRAIN, "is an existing file", _a_file),
    "--out under a file": (
        [*TRAIN[:-1], "{tmp}/out/run"],
        "which is a file, not a directory",
        _a_file,
    ),
    "--out without write permission": (
        [*TRAIN[:-1], "{tmp}/locked/run"],
        "no permission to write",
        _no_write_permission,
    ),
    "--out holding an earlier run": (TRAIN, "is not empty", _earlier_run),
    "--resume without a checkpoint (empty --out)": (
        [*TRAIN, "--resume"],
        "holds no checkpoint.pt",
        None,
    ),
    "--resume without a checkpoint (earlier files)": (
        [*TRAIN, "--resume"],
        "give --overwrite instead",
        lambda tmp: (_earlier_run(tmp), (tmp / "out" / "checkpoint.pt").unlink()),
    ),
    "--resume and --overwrite": ([*TRAIN, "--resume", "--overwrite"], "give one", _earlier_run),
    "--resume a corrupt checkpoint": ([*TRAIN, "--resume"], "corrupt", _earlier_run),
    "--resume a hand-edited checkpoint (keys removed)": (
        [*TRAIN, "--resume"],
        "lacks ['env_steps'",
        _edited_checkpoint_run,
    ),
    "--resume a damaged checkpoint (wrong types)": (
        [*TRAIN, "--resume"],
        "policy is a list",
        _damaged_checkpoint_run,
    ),
    "--resume a checkpoint whose tracker.solved_at is a string": (
        [*TRAIN, "--resume"],
        "tracker.solved_at is a str ('soon')",
        _checkpoint_edited(lambda s: s["tracker"].update(solved_at="soon")),
    ),
    "--resume a checkpoint with NaN policy weights": (
        [*TRAIN, "--resume"],
        "holds NaN or infinite values",
        _checkpoint_edited(_nan_weights),
    ),
    "--resume a checkpoint with a string in its rows": (
        [*TRAIN, "--resume"],
        "rows[1].mean_return is a str",
        _checkpoint_edited(lambda s: s["rows"][1].update(mean_return="12.5")),
    ),
    "--resume a checkpoint with a string window entry": (
        [*TRAIN, "--resume"],
        "tracker.window[0] is 'x', not a finite return",
        _checkpoint_edited(lambda s: s["tracker"]["window"].__setitem__(0, "x")),
    ),
    "--resume a checkpoint with negative env_steps": (
        [*TRAIN, "--resume"],
        "env_steps is -5, below 0",
        _checkpoint_edited(lambda s: s.update(env_steps=-5)),
    ),
    "--resume a checkpoint with a NaN elapsed": (
        [*TRAIN, "--resume"],
        "elapsed is nan, not a finite number of seconds",
        _checkpoint_edited(lambda s: s.update(elapsed=math.nan)),
    ),
    "--resume a checkpoint whose env state was removed": (
        [*TRAIN, "--resume"],
        "it lacks the environments' state (env, carrier)",
        _checkpoint_edited(lambda s: s.update(env=None, carrier=None)),
    ),
    "--resume a checkpoint whose solve point lies after it": (
        [*TRAIN, "--resume"],
        "tracker.solved_at.iteration is 9, not an iteration in 1..2",
        _checkpoint_edited(
            lambda s: s["tracker"].update(solved_at={"iteration": 9, "env_steps": 1})
        ),
    ),
    "--out empty": ([*TRAIN[:-1], ""], "--out is empty: give a directory", None),
    "--stop-when-solved without a solve threshold": (
        [*TRAIN, "--env", "bipedalwalker-t200", "--stop-when-solved"],
        "--stop-when-solved: bipedalwalker-t200 has no solve threshold",
        None,
    ),
    "--hidden too wide for memory": (
        [*TRAIN, "--hidden", "100000,100000"],
        "most of it is the networks; lower --hidden",
        None,
    ),
    "reproduce --preset unknown": (
        [*REPRODUCE, "--preset", "nosuch"],
        "unknown preset 'nosuch' for env 'cartpole'; known: [",  # then the sorted names
        None,
    ),
    "reproduce --algos ,": ([*REPRODUCE, "--algos", ","], "give at least one algorithm", None),
    "reproduce --budget inf": ([*REPRODUCE, "--budget", "inf"], "positive finite", None),
    "reproduce --seeds -1": ([*REPRODUCE, "--seeds", "-1"], "seed must lie in", None),
    "reproduce --max-steps 1e9": (
        [*REPRODUCE, "--algos", "lem", "--max-steps", str(10**9)],
        "would need about",
        None,
    ),
    "reproduce --out a file": ([*REPRODUCE, "--algos", "lem"], "is an existing file", _a_file),
}


@pytest.mark.parametrize("case", sorted(CLI_CASES))
def test_cli_refuses_bad_input_and_writes_nothing(case, tmp_path, capsys, monkeypatch):
    argv, message, setup = CLI_CASES[case]
    if setup is _no_write_permission:
        setup(tmp_path, monkeypatch)
    elif setup is not None:
        setup(tmp_path)
    before = _snapshot(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        main([arg.format(tmp=tmp_path) for arg in argv])
    stderr = capsys.readouterr().err
    assert exit_info.value.code == 2, stderr
    assert message in stderr
    assert "Traceback" not in stderr
    assert _snapshot(tmp_path) == before  # nothing written, nothing of an earlier run lost


def test_the_cli_table_covers_every_case():
    assert len(CLI_CASES) >= 29


def test_integer_rewards_give_the_float_returns():
    """Item 5: int64 rewards were summed with gamma truncated to 0."""
    td = make_trajectories()
    float_reward = td["next", "reward"].mul(10).round()
    td_int = td.clone()
    td_int["next", "reward"] = float_reward.long()
    td["next", "reward"] = float_reward
    loss = LEMLoss(make_actor())
    expected = loss.trajectory_returns(td)
    got = loss.trajectory_returns(td_int)
    assert got.dtype == torch.float32 and expected.abs().sum() > 0
    torch.testing.assert_close(got, expected)
    out = loss(td_int)  # crashed: mean(): could not infer output dtype
    assert math.isfinite(out["loss_lem"].item())
    diagnostics = CBEM(make_actor()).step(td_int)
    assert not diagnostics["skipped"]  # every CBEM update was skipped on int rewards


def test_lambertw_takes_python_numbers_and_meta_tensors():
    assert lambertw(1.0).item() == pytest.approx(0.5671432904097838)
    assert lambertw(0).item() == 0.0
    meta = lambertw(torch.empty(3, 2, device="meta", dtype=torch.float64))
    assert meta.device.type == "meta" and meta.shape == (3, 2) and meta.dtype == torch.float64


def test_a_damaged_state_never_replaces_a_good_checkpoint(tmp_path):
    path = tmp_path / "checkpoint.pt"
    good = copy.deepcopy(_real_checkpoint())
    good.pop("format_version")
    save_checkpoint(path, good)
    before = path.read_bytes()
    bad = copy.deepcopy(good) | {"tracker": {"window": [], "solved_at": "soon"}}
    with pytest.raises(CheckpointError, match=r"not writing .*tracker.solved_at is a str"):
        save_checkpoint(path, bad)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


@pytest.mark.parametrize("failure", [OSError(28, "No space left on device"), RuntimeError("x")])
def test_a_failed_checkpoint_write_keeps_the_old_file(tmp_path, monkeypatch, failure):
    from torchrl_em.training.checkpoint import CheckpointWriteError

    path = tmp_path / "checkpoint.pt"
    state = copy.deepcopy(_real_checkpoint())
    state.pop("format_version")
    save_checkpoint(path, state)
    before = path.read_bytes()

    def failing_save(obj, target):
        Path(target).write_bytes(b"half")
        raise failure

    monkeypatch.setattr(torch, "save", failing_save)
    with pytest.raises(CheckpointWriteError, match="cannot write checkpoint .*previous .* kept"):
        save_checkpoint(path, state)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_a_checkpoint_write_error_in_train_is_one_line_exit_1(tmp_path, monkeypatch, capsys):
    import torchrl_em.training.checkpoint as checkpoint

    def failing_save(obj, target):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(checkpoint.torch, "save", failing_save)
    out = tmp_path / "out"
    argv = [a.format(tmp=tmp_path) for a in TRAIN] + ["--checkpoint-every", "1"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "cannot write checkpoint" in err and "No space left" in err
    assert "Traceback" not in err
    assert not (out / "checkpoint.pt").exists() and not (out / "checkpoint.pt.tmp").exists()


def test_a_checkpoint_without_env_state_from_several_workers_resumes_with_a_warning(
    tmp_path, capsys
):
    from torchrl_em import train

    _checkpoint_edited(lambda s: (s.update(env=None, carrier=None), s.pop("exact")))(tmp_path)
    result = train(
        preset("lem", "cartpole", iterations=3),
        out_dir=tmp_path / "out",
        progress=False,
        resume=True,
    )
    assert result.resumed_from == 2 and len(result.rows) == 3
    assert "holds no environment state" in capsys.readouterr().err


def test_reproduce_after_a_settings_mismatch_does_not_suggest_overwrite(tmp_path, capsys):
    run = tmp_path / "out" / "runs" / "lem-seed0"
    run.mkdir(parents=True)
    state = copy.deepcopy(_real_checkpoint())  # iterations=3, not what --budget 0.5 gives
    state.pop("format_version")
    save_checkpoint(run / "checkpoint.pt", state)
    before = _snapshot(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        main([a.format(tmp=tmp_path) for a in REPRODUCE] + ["--algos", "lem", "--budget", "0.5"])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2
    assert "was written by a different configuration; reproduce continues each run" in err
    assert f"remove {run} to start that run again" in err
    assert "--overwrite" not in err and "Traceback" not in err
    assert _snapshot(tmp_path) == before


def test_a_boundless_delta_warns_from_python_and_once_on_the_command_line(tmp_path, capsys):
    from torchrl_em.data.validate import BoundlessDeltaWarning

    loss = LEMLoss(make_actor())
    with pytest.warns(BoundlessDeltaWarning, match="LEM: delta=1e[+]308 bounds nothing"):
        LEM(loss, torch.optim.Adam(loss.parameters(), lr=1e-3), delta=1e308)
    with pytest.warns(BoundlessDeltaWarning, match="TRPO: delta=5 bounds nothing"):
        TRPO(make_actor(), delta=5.0)
    argv = [a.format(tmp=tmp_path) for a in TRAIN] + ["--iterations", "1", "--delta", "1e308"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert err.count("bounds nothing") == 1 and "allows any step at all" in err


def test_a_second_interrupt_exits_130_without_a_traceback(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out"
    command = [sys.executable, "-m", "torchrl_em.cli", "train", "--no-progress"]
    command += ["--iterations", "100000", "--batch-steps", "20000", "--out", str(out)]
    proc = subprocess.Popen(command, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "metrics.csv").exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    lines = []
    while not any("SIGINT received" in line for line in lines):  # the first one was handled
        lines.append(proc.stderr.readline())
        assert lines[-1], "the run ended before it handled SIGINT"
    proc.send_signal(signal.SIGINT)  # within the iteration (of 20,000 steps)
    _, err = proc.communicate(timeout=120)
    err = "".join(lines) + err
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "interrupted again: stopped at once" in err
    assert not (out / ".lock").exists()
