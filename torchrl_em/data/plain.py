"""TensorDicts as plain nested dicts of tensors, for ``torch.load(weights_only=True)``."""

from __future__ import annotations

from tensordict import TensorDict, TensorDictBase


def td_to_plain(td: TensorDictBase | None) -> dict | None:
    """A TensorDict as ``{"batch_size": [...], "data": nested dict of tensors}``."""
    if td is None:
        return None
    return {"batch_size": list(td.batch_size), "data": td.to_dict()}


def td_from_plain(plain: dict | None) -> TensorDict | None:
    if plain is None:
        return None
    return TensorDict(plain["data"], batch_size=plain["batch_size"])
