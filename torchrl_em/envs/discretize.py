"""The 81-action BipedalWalker of the paper (section V): a joint discretization.

TorchRL's ``ActionDiscretizer`` only factorises (one categorical per action dimension,
a ``MultiCategorical``); the paper's policies pick one of ``3^4 = 81`` joint actions
``{-1, 0, +1}^4``, so this transform (written here, TorchRL lacks it) offers a
``Categorical(n=81)`` action and looks the continuous action up in a table.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from tensordict import NestedKey
from torchrl.data import Bounded, Categorical
from torchrl.envs.transforms import Transform


class JointActionDiscretizer(Transform):
    """Replace a ``Bounded`` continuous action by one index over the Cartesian product of
    ``levels`` in every dimension: index ``i`` means ``table[i]``, with ``table`` the rows
    of ``itertools.product(levels, repeat=action_dim)`` (the last dimension varies
    fastest).

    Args:
        levels: values each action dimension may take. Default ``(-1, 0, 1)``.

    Keyword Args:
        action_key: the action entry. Default ``"action"``.

    >>> import torch
    >>> from torchrl_em.envs import JointActionDiscretizer
    >>> t = JointActionDiscretizer()
    >>> t.build_table(4).shape
    torch.Size([81, 4])
    """

    def __init__(
        self, levels: Sequence[float] = (-1.0, 0.0, 1.0), *, action_key: NestedKey = "action"
    ):
        if len(levels) < 2:
            raise ValueError(f"JointActionDiscretizer needs at least 2 levels, got {list(levels)}")
        super().__init__(in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.levels = tuple(float(v) for v in levels)
        self.register_buffer("table", torch.empty(0))

    def build_table(self, action_dim: int) -> torch.Tensor:
        """The ``[len(levels) ** action_dim, action_dim]`` table of joint actions."""
        return torch.tensor(
            list(itertools.product(self.levels, repeat=action_dim)), dtype=torch.float32
        )

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        if action.dtype.is_floating_point:
            raise TypeError("JointActionDiscretizer expects integer action indices")
        if self.table.numel() == 0:  # specs are built lazily: read the wrapped env's
            self._set_table(self.parent.full_action_spec[self.in_keys_inv[0]])
        return self.table[action]

    def _set_table(self, action_spec) -> None:
        if not isinstance(action_spec, Bounded):
            raise TypeError(
                f"JointActionDiscretizer needs a Bounded action spec, got {type(action_spec).__name__}"
            )
        action_dim = action_spec.shape[-1]
        table = self.build_table(action_dim).to(action_spec.dtype)
        low = action_spec.space.low.reshape(-1, action_dim)[0]
        high = action_spec.space.high.reshape(-1, action_dim)[0]
        if (table < low).any() or (table > high).any():
            raise ValueError(
                f"levels {self.levels} fall outside the action bounds [{low.tolist()}, {high.tolist()}]"
            )
        self.table = table.to(action_spec.device)

    def transform_input_spec(self, input_spec):
        key = self.in_keys_inv[0]
        action_spec = input_spec["full_action_spec", key]
        if not isinstance(action_spec, Bounded):
            raise TypeError(
                f"JointActionDiscretizer needs a Bounded action spec, got {type(action_spec).__name__}"
            )
        action_dim = action_spec.shape[-1]
        table = self.build_table(action_dim).to(action_spec.dtype)
        low, high = (
            action_spec.space.low.reshape(-1, action_dim)[0],
            action_spec.space.high.reshape(-1, action_dim)[0],
        )
        if (table < low).any() or (table > high).any():
            raise ValueError(
                f"levels {self.levels} fall outside the action bounds [{low.tolist()}, {high.tolist()}]"
            )
        self.table = table.to(action_spec.device)
        input_spec["full_action_spec", key] = Categorical(
            n=table.shape[0],
            shape=action_spec.shape[:-1],
            dtype=torch.int64,
            device=action_spec.device,
        )
        return input_spec
