import pytest
import torch
from tensordict import TensorDict

from torchrl_em.data import MASK_KEY, EpisodeAssembler, EpisodeRepository


def _batch(done_rows, start_id):
    """A collector-like batch [n_envs, L] whose "step_id" numbers every step uniquely."""
    done = torch.tensor(done_rows, dtype=torch.bool)[..., None]
    n, length = done.shape[:2]
    ids = torch.arange(start_id, start_id + n * length).reshape(n, length)
    return TensorDict(
        {
            "step_id": ids,
            "observation": torch.randn(n, length, 3),
            ("next", "done"): done,
            ("next", "reward"): torch.ones(n, length, 1),
        },
        batch_size=[n, length],
    )


def test_episodes_continue_across_batch_edges():
    assembler = EpisodeAssembler(max_steps=10)
    # env 0: episode of 5 ending in batch 2, then one of 3; env 1: 2, then 6 spanning both
    b1 = _batch([[0, 0, 0, 0], [0, 1, 0, 0]], 0)
    b2 = _batch([[0, 1, 0, 1], [0, 0, 1, 0]], 100)
    e1 = assembler.add(b1)
    assert e1.shape == torch.Size([1, 10])
    assert e1[MASK_KEY].sum().item() == 2
    assert assembler.pending_steps == 4 + 2
    e2 = assembler.add(b2)
    lengths = e2[MASK_KEY].sum(-1).tolist()
    # ordered by the batch step at which they ended: env0@1, env1@2, env0@3
    assert lengths == [6, 5, 2]
    torch.testing.assert_close(e2["step_id"][0][:6], torch.tensor([0, 1, 2, 3, 100, 101]))
    torch.testing.assert_close(e2["step_id"][1][:5], torch.tensor([6, 7, 104, 105, 106]))
    assert assembler.pending_steps == 1


def test_every_step_is_stored_once_or_pending():
    torch.manual_seed(0)
    assembler = EpisodeAssembler(max_steps=200)
    seen, total, start = [], 0, 0
    for _ in range(20):
        done = (torch.rand(5, 7) < 0.15).tolist()
        batch = _batch(done, start)
        start += batch.numel()
        total += batch.numel()
        episodes = assembler.add(batch)
        if episodes is not None:
            seen.append(episodes["step_id"][episodes[MASK_KEY]])
            # every episode ends with done, and only its last step is done
            done_flags = episodes["next", "done"].squeeze(-1)
            assert (done_flags.sum(-1) == 1).all()
            last = episodes[MASK_KEY].sum(-1) - 1
            assert done_flags[torch.arange(len(last)), last].all()
    seen = torch.cat(seen)
    assert seen.numel() + assembler.pending_steps == total
    assert seen.unique().numel() == seen.numel()


def test_padding_is_zero_and_masked():
    assembler = EpisodeAssembler(max_steps=6)
    episodes = assembler.add(_batch([[0, 1, 0, 0, 1]], 0))
    mask = episodes[MASK_KEY]
    assert (episodes["observation"][~mask] == 0).all()
    assert (episodes["next", "reward"][~mask] == 0).all()


def test_too_long_episode_raises():
    assembler = EpisodeAssembler(max_steps=3)
    with pytest.raises(ValueError, match="exceeds max_steps"):
        assembler.add(_batch([[0, 0, 0, 1]], 0))


def test_env_count_change_raises():
    assembler = EpisodeAssembler(max_steps=5)
    assembler.add(_batch([[0, 0], [0, 0]], 0))
    with pytest.raises(ValueError, match="environments"):
        assembler.add(_batch([[0, 0]], 10))


@pytest.mark.parametrize("bad", [0, -3])
def test_bad_sizes_raise(bad):
    with pytest.raises(ValueError, match="max_steps"):
        EpisodeAssembler(bad)
    with pytest.raises(ValueError, match="capacity"):
        EpisodeRepository(bad, 5)


def test_repository_is_fifo_by_episode_and_samples_without_replacement():
    repo = EpisodeRepository(capacity=4, max_steps=5)
    with pytest.raises(ValueError, match="empty"):
        repo.sample(2)
    repo.extend(_batch([[1, 1, 1], [1, 1, 1]], 0))  # 6 one-step episodes, ids 0..5
    assert len(repo) == 4
    sample = repo.sample(4)
    ids = sample["step_id"][:, 0]
    assert sorted(ids.tolist()) == [1, 2, 4, 5]  # the two oldest (0 and 3) were evicted
    for _ in range(5):  # each draw holds distinct episodes
        ids = repo.sample(3)["step_id"][:, 0]
        assert ids.unique().numel() == 3
    assert repo.sample(10).shape[0] == 4  # fewer than mu stored: all of them
    with pytest.raises(ValueError, match="mu"):
        repo.sample(0)


def test_real_collector_on_vector_env_loses_no_step():
    from torchrl.collectors import Collector

    from torchrl_em.envs import make_env
    from torchrl_em.models import make_categorical_actor

    torch.manual_seed(0)
    env = make_env("cartpole", num_envs=4, max_steps=50, seed=0)
    actor = make_categorical_actor(env, (8,))
    collector = Collector(
        env, actor, frames_per_batch=120, total_frames=1200, auto_register_policy_transforms=False
    )
    repo = EpisodeRepository(capacity=1000, max_steps=50)
    stored = 0
    for batch in collector:
        episodes = repo.extend(batch)
        if episodes is not None:
            stored += int(episodes[MASK_KEY].sum())
            # within an episode, each next observation is the following observation
            m = episodes[MASK_KEY]
            follow = m[:, 1:]
            torch.testing.assert_close(
                episodes["next", "observation"][:, :-1][follow],
                episodes["observation"][:, 1:][follow],
            )
            assert (episodes["observation"][:, 0].abs() <= 0.05 + 1e-6).all()  # a reset state
    collector.shutdown()
    assert stored + repo.assembler.pending_steps == 1200
    assert len(repo) > 10
