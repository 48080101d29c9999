"""How a setting is declared and checked: :func:`setting` (a dataclass field carrying its
doc and range), :func:`setting_info` (what was declared), :func:`check_setting` (type,
choices, range) and :class:`Section` (a settings dataclass that checks its fields).

The declarations themselves are in :mod:`torchrl_em.config.schema`.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Section", "SettingInfo", "check_setting", "format_value", "setting", "setting_info"]


def setting(
    default: Any,
    doc: str,
    *,
    choices: tuple | None = None,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
    label: str | None = None,
    beyond_paper: bool = False,
    flag: bool = True,
) -> Any:
    """A dataclass field that declares one setting.

    Args:
        default: the default (Table I's value where the paper gives one).
        doc: one line: what it does, the paper's equation, its usual range.
        choices: the allowed values (``None`` allowed only where the default is ``None``
            or the annotation says ``| None``).
        low, high, low_open, high_open: the numeric range (open or closed ends); a
            tuple-valued setting applies it to each entry.
        label: the name used in error messages (e.g. ``"max_steps (T)"``).
        beyond_paper: the setting is an extension (its default keeps the paper's method).
        flag: whether ``torchrl-em train`` has a flag for it.
    """
    metadata = dict(
        doc=doc,
        choices=choices,
        low=low,
        high=high,
        low_open=low_open,
        high_open=high_open,
        label=label,
        beyond_paper=beyond_paper,
        flag=flag,
    )
    return field(default=default, metadata=metadata)


@dataclass(frozen=True)
class SettingInfo:
    """What :func:`setting` declared about one field, with its resolved type."""

    name: str
    default: Any
    doc: str
    kind: type  # int, float, str, bool or tuple (of ints)
    optional: bool  # None allowed
    choices: tuple | None
    low: float | None
    high: float | None
    low_open: bool
    high_open: bool
    label: str
    beyond_paper: bool
    flag: bool

    def range_text(self) -> str:
        """The range as a reader writes it: ``(0, 1)``, ``>= 1``, ``one of a, b``."""
        if self.choices is not None:
            return "one of " + ", ".join(format_value(c) for c in self.choices)
        if self.low is not None and self.high is not None:
            left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
            return f"{left}{format_value(self.low)}, {format_value(self.high)}{right}"
        if self.low is not None:
            if self.low == 0 and self.low_open:
                return "> 0"
            return f"{'>' if self.low_open else '>='} {format_value(self.low)}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {format_value(self.high)}"
        return ""


_KINDS = {int: int, float: float, str: str, bool: bool}


def _resolve(annotation) -> tuple[type, bool]:
    """``(kind, optional)`` of an annotation such as ``float | None`` or ``tuple[int, ...]``."""
    args = typing.get_args(annotation)
    optional = type(None) in args
    if optional:
        (annotation,) = [a for a in args if a is not type(None)]
    origin = typing.get_origin(annotation) or annotation
    if origin is tuple:
        return tuple, optional
    if origin not in _KINDS:
        raise TypeError(f"unsupported setting type {annotation!r}")
    return origin, optional


def setting_info(config_class) -> dict[str, SettingInfo]:
    """Every setting of ``config_class`` (a class of this module), in declaration order."""
    cached = _INFO_CACHE.get(config_class)
    if cached is not None:
        return cached
    hints = typing.get_type_hints(config_class)
    infos = {}
    for f in dataclasses.fields(config_class):
        if "doc" not in f.metadata:  # a nested section (TrainConfig.lem, ...)
            continue
        kind, optional = _resolve(hints[f.name])
        m = f.metadata
        infos[f.name] = SettingInfo(
            name=f.name,
            default=f.default,
            doc=m["doc"],
            kind=kind,
            optional=optional,
            choices=m["choices"],
            low=m["low"],
            high=m["high"],
            low_open=m["low_open"],
            high_open=m["high_open"],
            label=m["label"] or f.name,
            beyond_paper=m["beyond_paper"],
            flag=m["flag"],
        )
    _INFO_CACHE[config_class] = infos
    return infos


_INFO_CACHE: dict[type, dict[str, SettingInfo]] = {}


def format_value(value) -> str:
    """A setting's value as a flag or a table shows it: ``0.001``, ``64,64``, ``none``."""
    if value is None:
        return "none"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple | list):
        return ",".join(str(v) for v in value)
    return str(value)


def check_setting(info: SettingInfo, value: Any) -> Any:
    """``value`` checked against ``info`` (and ints widened to float where a float is
    declared, lists to tuples); ``ValueError`` naming the setting otherwise."""
    name = info.label
    if value is None:
        if info.optional:
            return None
        raise ValueError(f"{name} must be set (it has no 'none' value)")
    if info.kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{name} must be true or false, got {value!r}")
        return value
    if info.kind is tuple:
        if (
            isinstance(value, str | bytes)
            or not isinstance(value, Sequence)
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        ):
            raise ValueError(f"{name} must be a list of integers, got {value!r}")
        value = tuple(value)
        entries = value
        if not value:
            raise ValueError(f"{name} must hold at least one size, got {value!r}")
    elif info.kind is str:
        if not isinstance(value, str):
            raise ValueError(f"{name} must be a string, got {value!r}")
        entries = (value,)
    else:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{name} must be a number, got {value!r}")
        if info.kind is int and not isinstance(value, int):
            if not (math.isfinite(value) and float(value).is_integer()):
                raise ValueError(f"{name} must be an integer, got {value!r}")
            value = int(value)
        if info.kind is float:
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value}")
        entries = (value,)
    if info.choices is not None and value not in info.choices:
        raise ValueError(f"{name} must be one of {info.choices}, got {value!r}")
    for entry in entries:
        if info.kind is str:
            break
        too_low = info.low is not None and (
            entry <= info.low if info.low_open else entry < info.low
        )
        too_high = info.high is not None and (
            entry >= info.high if info.high_open else entry > info.high
        )
        if too_low or too_high:
            what = info.range_text()
            if info.low == 0 and info.low_open and info.high is None:
                raise ValueError(f"{name} must be positive, got {format_value(value)}")
            if info.high is None:
                raise ValueError(f"{name} must be {what}, got {format_value(value)}")
            raise ValueError(f"{name} must lie in {what}, got {format_value(value)}")
    return value


class Section:
    """Field-by-field checks for a settings dataclass (run in ``__post_init__``)."""

    def __post_init__(self) -> None:
        for name, info in setting_info(type(self)).items():
            object.__setattr__(self, name, check_setting(info, getattr(self, name)))
        self.check_together()

    def validate(self) -> None:
        """Check every field again (after an in-place change) and the fields together."""
        self.__post_init__()

    def check_together(self) -> None:
        """Checks that tie two or more fields together (none by default)."""
