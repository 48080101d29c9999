"""TorchRL's key convention for TensorDict consumers that are not ``LossModule`` s.

TorchRL's losses declare the entries they read once, in a nested ``_AcceptedKeys``
dataclass with documented defaults, expose them as ``tensor_keys`` and rename them with
``set_keys(...)`` (constructor ``*_key=`` arguments are what TorchRL deprecates).
:class:`~torchrl_em.objectives.LEMLoss` is a ``LossModule`` and has that from TorchRL;
:class:`TensorKeysMixin` gives the same to the update engines
(:class:`~torchrl_em.optimizers.CBEM`, :class:`~torchrl_em.optimizers.TRPO`) and the
critic (:class:`~torchrl_em.optimizers.ValueBaseline`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from tensordict import NestedKey


def _is_nested_key(key: Any) -> bool:
    if isinstance(key, str):
        return True
    return isinstance(key, tuple) and len(key) > 0 and all(isinstance(k, str) for k in key)


class TensorKeysMixin:
    """``_AcceptedKeys``, ``tensor_keys`` and ``set_keys``, as TorchRL's ``LossModule``.

    A subclass declares the entries it reads in a nested ``@dataclass class
    _AcceptedKeys`` (one field per key, its default the usual TorchRL entry), sets
    ``default_keys = _AcceptedKeys``, and reads every key through ``self.tensor_keys``.
    A subclass that owns another consumer (an update and its critic) forwards renamed
    keys to it in :meth:`_forward_keys`.

    Examples:
        >>> from dataclasses import dataclass
        >>> class Reader(TensorKeysMixin):
        ...     @dataclass
        ...     class _AcceptedKeys:
        ...         action: NestedKey = "action"
        ...     default_keys = _AcceptedKeys
        >>> reader = Reader().set_keys(action=("agent", "action"))
        >>> reader.tensor_keys.action
        ('agent', 'action')
        >>> reader.set_keys(action=None).tensor_keys.action  # None: back to the default
        'action'
        >>> reader.set_keys(actions="a")
        Traceback (most recent call last):
        ...
        ValueError: Reader.set_keys: unknown key name 'actions'; accepted names: ['action']
    """

    default_keys: type

    @property
    def tensor_keys(self):
        """The keys read from the input, an instance of ``_AcceptedKeys``."""
        keys = self.__dict__.get("_tensor_keys")
        if keys is None:
            keys = self.__dict__["_tensor_keys"] = self.default_keys()
        return keys

    def set_keys(self, **keys: NestedKey | None):
        """Rename the entries this object reads (``None``: back to the default); returns
        ``self``. Raises ``ValueError`` on a name that is not a field of
        ``_AcceptedKeys`` and ``TypeError`` on a value that is not a ``NestedKey``."""
        accepted = [field.name for field in dataclasses.fields(self.default_keys)]
        for name, key in keys.items():
            if name not in accepted:
                raise ValueError(
                    f"{type(self).__name__}.set_keys: unknown key name {name!r}; "
                    f"accepted names: {accepted}"
                )
            if key is not None and not _is_nested_key(key):
                raise TypeError(
                    f"{type(self).__name__}.set_keys({name}=...): a key is a string or a "
                    f"tuple of strings, got {key!r}"
                )
        defaults = self.default_keys()
        for name, key in keys.items():
            setattr(self.tensor_keys, name, getattr(defaults, name) if key is None else key)
        self._forward_keys({name: getattr(self.tensor_keys, name) for name in keys})
        return self

    def _forward_keys(self, keys: dict[str, NestedKey]) -> None:
        """Pass renamed keys on to the consumers this one owns (none by default)."""


def forward_shared_keys(target: TensorKeysMixin | None, keys: dict[str, NestedKey]) -> None:
    """``target.set_keys`` with those of ``keys`` that ``target`` accepts too (nothing for
    ``target=None``)."""
    if target is None:
        return
    accepted = {field.name for field in dataclasses.fields(target.default_keys)}
    shared = {name: key for name, key in keys.items() if name in accepted}
    if shared:
        target.set_keys(**shared)
