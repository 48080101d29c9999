"""``normalize_observations``: TorchRL's running observation normaliser in ``make_env``."""

from __future__ import annotations

import pickle

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_em.envs import (
    env_factory,
    find_normalizer,
    load_normalization_state,
    make_env,
    normalization_state,
)
from torchrl_em.envs.make import RunningObservationNorm


def _random_actions(env, steps: int, seed: int = 0) -> torch.Tensor:
    torch.manual_seed(seed)
    return torch.stack([env.action_spec.rand() for _ in range(steps)])


def _play(env, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``actions`` from a reset, copies that finish reset by TorchRL (partial resets, as in
    collection): the observations the policy sees ``[steps + 1, n, obs_dim]`` and every
    observation the normaliser counts ``[m, obs_dim]`` (each step's next observations,
    the last ones of finished episodes included, and each reset's output, in which the
    copies that did not finish show their current observation again)."""
    td = env.reset()
    observations = [td["observation"].clone()]
    counted = [td["observation"].clone()]
    for action in actions:
        td["action"] = action
        step, td = env.step_and_maybe_reset(td)
        observations.append(td["observation"].clone())
        counted.append(step["next", "observation"].clone())
        if step["next", "done"].any():
            counted.append(td["observation"].clone())
    return torch.stack(observations), torch.cat(counted)


def _standardise(raw: torch.Tensor, state: dict) -> torch.Tensor:
    mean = state["mean"]
    var = (state["mean_square"] - mean**2).clamp_min(0)
    return (raw - mean) / var.sqrt().clamp_min(1e-4)


def test_the_normaliser_is_there_only_when_asked():
    plain = make_env("cartpole", num_envs=2, seed=0)
    assert find_normalizer(plain) is None
    assert normalization_state(plain) is None
    normed = make_env("cartpole", num_envs=2, seed=0, normalize_observations=True)
    assert isinstance(find_normalizer(normed), RunningObservationNorm)
    assert normed.transform.in_keys == ["observation"] == normed.transform.out_keys
    check_env_specs(normed)
    lander = make_env("lunarlander", num_envs=2, seed=0, normalize_observations=True)
    assert isinstance(find_normalizer(lander), RunningObservationNorm)
    assert list(lander.observation_spec.keys()) == ["observation"]


def test_observations_are_standardised_by_their_running_statistics():
    env = make_env("cartpole", num_envs=8, max_steps=200, seed=0, normalize_observations=True)
    raw_env = make_env("cartpole", num_envs=8, max_steps=200, seed=0)
    actions = _random_actions(env, 400)
    normed, _ = _play(env, actions)
    raw, counted = _play(raw_env, actions)
    state = normalization_state(env)
    # the statistics are the plain mean and mean square of what was counted (decay 1)
    assert state["count"].item() == counted.shape[0] > raw.shape[0] * raw.shape[1]
    torch.testing.assert_close(state["mean"], counted.mean(0), atol=1e-4, rtol=1e-3)
    torch.testing.assert_close(state["mean_square"], counted.pow(2).mean(0), atol=1e-4, rtol=1e-3)
    # raw CartPole observations are far from standard: std 0.1 to 0.9 across dimensions
    flat = raw.reshape(-1, raw.shape[-1])
    assert flat.std(0).max() > 0.5 and flat.std(0).min() < 0.2
    # what the policy saw once the statistics had settled: about standard (the cart's
    # position drifts slowly, so its sample mean over 1,600 steps is the noisiest)
    late = normed[200:].reshape(-1, normed.shape[-1])
    assert late.mean(0).abs().max() < 0.25
    assert ((late.std(0) - 1).abs() < 0.15).all()
    standardised = _standardise(counted, state)  # all counted, by the final statistics
    torch.testing.assert_close(standardised.mean(0), torch.zeros(4), atol=1e-3, rtol=0)
    torch.testing.assert_close(standardised.std(0), torch.ones(4), atol=1e-3, rtol=0)
    assert torch.isfinite(normed).all()


def test_frozen_statistics_standardise_every_observation_exactly():
    """Step for step, through partial resets: the env's observation is the raw one
    standardised by the loaded statistics (never standardised twice, never stale)."""
    trained = make_env("cartpole", num_envs=4, seed=1, normalize_observations=True)
    _play(trained, _random_actions(trained, 300, seed=1))
    state = normalization_state(trained)
    env = make_env("cartpole", num_envs=4, max_steps=50, seed=7, normalize_observations=True)
    load_normalization_state(env, state)
    raw_env = make_env("cartpole", num_envs=4, max_steps=50, seed=7)
    actions = _random_actions(env, 120, seed=2)
    raw, _ = _play(raw_env, actions)
    normed, _ = _play(env, actions)
    # 120 steps at T = 50: every copy was reset by TorchRL at least twice on the way
    torch.testing.assert_close(normed, _standardise(raw, state), atol=1e-5, rtol=1e-5)
    assert torch.equal(normalization_state(env)["count"], state["count"])  # frozen


def test_state_round_trips_into_a_fresh_env(tmp_path):
    source = make_env("cartpole", num_envs=3, seed=0, normalize_observations=True)
    _play(source, _random_actions(source, 100))
    path = tmp_path / "normalization.pt"
    torch.save(normalization_state(source), path)
    state = torch.load(path, weights_only=True)
    assert set(state) == {"mean", "mean_square", "count"}
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    find_normalizer(source).freeze()
    fresh = make_env("cartpole", num_envs=3, seed=0, normalize_observations=True)
    before = fresh.reset(seed=5)["observation"]  # fresh statistics: a different result
    load_normalization_state(fresh, state)
    a = source.reset(seed=5)["observation"]
    b = fresh.reset(seed=5)["observation"]
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, before)
    # the state is a copy: stepping the source further does not change what was saved
    find_normalizer(source).unfreeze()
    _play(source, _random_actions(source, 10))
    assert not torch.equal(normalization_state(source)["count"], state["count"])


def test_unfrozen_load_keeps_counting():
    env = make_env("cartpole", num_envs=2, seed=0, normalize_observations=True)
    _play(env, _random_actions(env, 20))
    state = normalization_state(env)
    other = make_env("cartpole", num_envs=2, seed=3, normalize_observations=True)
    load_normalization_state(other, state, frozen=False)
    _play(other, _random_actions(other, 5))
    assert normalization_state(other)["count"] > state["count"]


@pytest.mark.parametrize(
    "make, state, message",
    [
        (lambda: make_env("cartpole", num_envs=1), None, "no observation normaliser"),
        (
            lambda: make_env("cartpole", num_envs=1, normalize_observations=True),
            {"mean": torch.zeros(4)},
            "must hold",
        ),
        (
            lambda: make_env("cartpole", num_envs=1, normalize_observations=True),
            {"mean": torch.zeros(8), "mean_square": torch.zeros(8), "count": torch.tensor(3)},
            "shape",
        ),
        (
            lambda: make_env("cartpole", num_envs=1, normalize_observations=True),
            {
                "mean": torch.full((4,), float("nan")),
                "mean_square": torch.zeros(4),
                "count": torch.tensor(3),
            },
            "NaN",
        ),
    ],
)
def test_loading_refuses_what_does_not_fit(make, state, message):
    env = make()
    good = {"mean": torch.zeros(4), "mean_square": torch.ones(4), "count": torch.tensor(1)}
    before = normalization_state(env)
    with pytest.raises(ValueError, match=message):
        load_normalization_state(env, good if state is None else state)
    if before is not None:  # nothing was changed
        torch.testing.assert_close(normalization_state(env), before)


def test_a_constant_dimension_gives_no_nan():
    """TorchRL's VecNormV2 alone turns BipedalWalker's first observations NaN (a lidar
    value identical in every copy: E[s^2] - E[s]^2 < 0 in float32)."""
    pytest.importorskip("Box2D")
    from torchrl.envs.transforms import VecNormV2

    plain = make_env("bipedalwalker-continuous", num_envs=8, seed=0)
    plain = plain.append_transform(
        VecNormV2(in_keys=["observation"], decay=1.0, reduce_batch_dims=True)
    )
    assert torch.isnan(plain.reset()["observation"]).any()  # the failure this guards against
    env = make_env("bipedalwalker-continuous", num_envs=8, seed=0, normalize_observations=True)
    rollout = env.rollout(50, break_when_any_done=False)
    assert torch.isfinite(rollout["observation"]).all()
    assert torch.isfinite(find_normalizer(env).scale["observation"]).all()


def test_a_factory_shares_one_set_of_statistics():
    factory = env_factory("cartpole", num_envs=2, normalize_observations=True)
    assert normalization_state(factory)["count"].item() == 0  # the probe's steps forgotten
    a, b = factory(), factory()
    a.set_seed(0)
    b.set_seed(1)
    _play(a, _random_actions(a, 10))
    counted = normalization_state(factory)["count"].item()
    assert counted >= 22  # 11 observations x 2 copies
    _play(b, _random_actions(b, 10))
    assert normalization_state(factory)["count"].item() >= 2 * counted
    torch.testing.assert_close(normalization_state(a), normalization_state(factory))
    torch.testing.assert_close(normalization_state(b), normalization_state(factory))
    saved = normalization_state(factory)
    with pytest.raises(ValueError, match="frozen=False"):
        load_normalization_state(factory, saved)
    fresh = env_factory("cartpole", num_envs=2, normalize_observations=True)
    load_normalization_state(fresh, saved, frozen=False)  # a resumed run with workers
    torch.testing.assert_close(normalization_state(fresh()), saved)
    plain = pickle.loads(pickle.dumps(env_factory("cartpole", num_envs=2)))
    assert normalization_state(plain) is None and find_normalizer(plain()) is None


class _Prepared:
    """A worker-preparing factory, as the training loop wraps its env factory in."""

    def __init__(self, factory):
        self.factory = factory

    def __call__(self):
        return self.factory()


def test_shared_statistics_reach_spawned_workers():
    from torchrl.collectors import Collector
    from torchrl.envs import EnvCreator

    from tests.conftest import make_actor

    factory = env_factory("cartpole", num_envs=2, normalize_observations=True, wrapper=_Prepared)
    assert isinstance(factory, EnvCreator)  # what a collector shares statistics through
    assert isinstance(env_factory("cartpole", wrapper=_Prepared), _Prepared)
    actor = make_actor(obs_dim=4, n_actions=2)
    collector = Collector(
        [factory, factory],
        actor,
        num_collectors=2,
        sync=True,
        frames_per_batch=40,
        total_frames=80,
        auto_register_policy_transforms=False,
    )
    try:
        for _ in collector:
            pass
    finally:
        collector.shutdown()
    state = normalization_state(factory)
    assert state["count"].item() >= 80  # both workers' steps, seen from this process
    assert (state["mean_square"] > state["mean"] ** 2).all()


def test_a_snapshot_replays_to_the_raw_observations_and_checks_them():
    from torchrl_em.envs import restore_env, snapshot_env

    env = make_env("lunarlander", num_envs=2, seed=0, normalize_observations=True)
    raw_env = make_env("lunarlander", num_envs=2, seed=0)
    actions = _random_actions(env, 30)
    _play(env, actions)
    raw, _ = _play(raw_env, actions)
    snapshots = snapshot_env(env)
    fresh = make_env("lunarlander", num_envs=2, normalize_observations=True)
    torch.testing.assert_close(restore_env(fresh, snapshots), raw[-1], rtol=0, atol=0)
    snapshots[1]["observation"] = snapshots[1]["observation"] + 1
    with pytest.raises(RuntimeError, match="did not reproduce"):
        restore_env(make_env("lunarlander", num_envs=2), snapshots)
