import itertools

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_em.envs import JointActionDiscretizer, make_env
from torchrl_em.envs.make import _sub_envs


def test_table_is_the_cartesian_product_in_order():
    table = JointActionDiscretizer().build_table(4)
    assert table.shape == (81, 4)
    for index, joint in enumerate(itertools.product((-1, 0, 1), repeat=4)):
        assert table[index].tolist() == list(joint)
        # and back: the index is the base-3 number of the joint action's digits
        assert sum((v + 1) * 3 ** (3 - d) for d, v in enumerate(joint)) == index
    assert torch.unique(table, dim=0).shape[0] == 81


def test_bipedalwalker_has_81_joint_actions_and_passes_check_env_specs():
    env = make_env("bipedalwalker-t200", num_envs=2, max_steps=30, seed=0)
    assert env.action_spec.space.n == 81 and env.action_spec.dtype == torch.int64
    check_env_specs(env)
    env.close()


def test_every_index_reaches_the_env_as_its_joint_action():
    env = make_env("bipedalwalker-t200", num_envs=1, max_steps=200, seed=0)
    td = env.reset()
    table = JointActionDiscretizer().build_table(4)
    for index in range(81):
        td["action"] = torch.tensor([index])
        td = env.step(td)["next"]
        recorded = _sub_envs(env)[0]._actions[-1]
        assert recorded.tolist() == table[index].tolist()
        if td["done"].any():
            td = env.reset()
    env.close()


def test_rejects_bad_levels_and_float_actions():
    with pytest.raises(ValueError, match="at least 2"):
        JointActionDiscretizer(levels=(0.0,))
    with pytest.raises(TypeError, match="integer"):
        JointActionDiscretizer()._inv_apply_transform(torch.zeros(2))
