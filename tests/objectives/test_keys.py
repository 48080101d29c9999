"""TensorKeysMixin: TorchRL's ``_AcceptedKeys`` / ``set_keys`` / ``tensor_keys`` for the
TensorDict consumers that are not ``LossModule`` s."""

from dataclasses import dataclass

import pytest
from tensordict import NestedKey

from torchrl_em.objectives.keys import TensorKeysMixin, forward_shared_keys


class _Inner(TensorKeysMixin):
    @dataclass
    class _AcceptedKeys:
        reward: NestedKey = ("next", "reward")
        value: NestedKey = "state_value"

    default_keys = _AcceptedKeys


class _Outer(TensorKeysMixin):
    @dataclass
    class _AcceptedKeys:
        action: NestedKey = "action"
        reward: NestedKey = ("next", "reward")

    default_keys = _AcceptedKeys

    def __init__(self):
        self.inner = _Inner()

    def _forward_keys(self, keys):
        forward_shared_keys(self.inner, keys)


def test_defaults_rename_reset_and_chaining():
    outer = _Outer()
    assert outer.tensor_keys == _Outer._AcceptedKeys()
    assert outer.set_keys(action=("agent", "action")) is outer
    assert outer.tensor_keys.action == ("agent", "action")
    assert outer.tensor_keys.reward == ("next", "reward")  # the others stay
    outer.set_keys(action=None)
    assert outer.tensor_keys.action == "action"


def test_keys_are_per_instance():
    a, b = _Outer(), _Outer()
    a.set_keys(action="a")
    assert b.tensor_keys.action == "action"
    assert _Outer._AcceptedKeys().action == "action"  # the defaults are untouched


def test_unknown_name_raises_value_error_and_changes_nothing():
    outer = _Outer()
    with pytest.raises(ValueError, match=r"_Outer.set_keys: unknown key name 'observation'.*"):
        outer.set_keys(action="a", observation="obs")
    assert outer.tensor_keys.action == "action"  # checked before any rename


@pytest.mark.parametrize("bad", [1, ("next", 2), (), ["next", "reward"]])
def test_a_key_that_is_not_a_nested_key_raises_type_error(bad):
    with pytest.raises(TypeError, match="a string or a tuple of strings"):
        _Outer().set_keys(reward=bad)


def test_shared_names_are_forwarded_to_the_owned_consumer():
    outer = _Outer()
    outer.set_keys(action="act", reward=("next", "r"))
    assert outer.inner.tensor_keys.reward == ("next", "r")  # shared name: forwarded
    assert outer.inner.tensor_keys.value == "state_value"  # not renamed
    outer.set_keys(reward=None)
    assert outer.inner.tensor_keys.reward == ("next", "reward")  # the reset too
    forward_shared_keys(None, {"reward": "r"})  # no consumer: nothing to do
