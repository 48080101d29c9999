import pytest
from torchrl.envs.utils import check_env_specs

from torchrl_em.envs import env_factory, env_spec, make_env


@pytest.mark.parametrize("name", ["cartpole", "lunarlander"])
def test_env_specs_pass_and_actions_are_indices(name):
    env = make_env(name, num_envs=3, max_steps=20, seed=0)
    check_env_specs(env)
    assert env.batch_size == (3,)
    assert env.action_spec.space.n == {"cartpole": 2, "lunarlander": 4}[name]
    env.close()


def test_episodes_are_capped_at_max_steps():
    env = make_env("cartpole", num_envs=2, max_steps=5, seed=0)
    rollout = env.rollout(5, break_when_any_done=False)
    assert rollout["next", "truncated"][:, 4].all()
    env.close()


def test_seeding_is_reproducible():
    a = make_env("cartpole", num_envs=2, seed=3).reset()["observation"]
    b = make_env("cartpole", num_envs=2, seed=3).reset()["observation"]
    assert (a == b).all()


def test_factory_is_picklable():
    import pickle

    factory = pickle.loads(pickle.dumps(env_factory("cartpole", num_envs=2)))
    assert factory().batch_size == (2,)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(name="pong"), "unknown env"),
        (dict(num_envs=0), "num_envs"),
        (dict(max_steps=0), "max_steps"),
    ],
)
def test_bad_arguments_raise(kwargs, message):
    name = kwargs.pop("name", "cartpole")
    with pytest.raises(ValueError, match=message):
        make_env(name, **kwargs)


def test_solve_thresholds():
    assert env_spec("cartpole").solve_threshold == 195
    assert env_spec("lunarlander").solve_threshold == 200
