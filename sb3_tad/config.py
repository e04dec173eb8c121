"""Grouped settings: the ``*_kwargs`` dicts of :class:`sb3_tad.TAD` as small frozen dataclasses.

Each group is validated once, by the unit that reads it: :class:`sb3_tad.world_model.WorldModelLossConfig`
(``world_model_kwargs``), :class:`sb3_tad.task_losses.TaskLossConfig` (``task_loss_kwargs``) and
:class:`sb3_tad.behavior.BehaviorConfig` (``behavior_kwargs``). A group is given as a dict (YAML, rl_zoo3) or as
its dataclass; an unknown key raises ``ValueError`` naming it and listing the valid ones.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Mapping
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")


def build_config(cls: type[T], value: T | Mapping[str, Any] | None, name: str) -> T:
    """``cls`` from ``value``: None gives the defaults, an instance is returned as is, a mapping is checked key by key.

    :param name: the argument's name in error messages (``"behavior_kwargs"``)
    :raises ValueError: for a key that is not a field of ``cls`` (the message names it and lists the valid keys)
    :raises TypeError: for a value that is neither
    """
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if not isinstance(value, Mapping):
        raise TypeError(f"{name} must be a dict or a {cls.__name__}, got {type(value).__name__}: {value!r}")
    valid = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    for key in value:
        if key not in valid:
            close = difflib.get_close_matches(str(key), valid, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"unknown key {key!r} in {name}{hint}; valid keys: {', '.join(valid)}")
    return cls(**value)


def config_dict(config: Any) -> dict[str, Any]:
    """A config dataclass as a plain dict (what checkpoints and ``_get_constructor_parameters`` store)."""
    return dataclasses.asdict(config)


def check_positive_int(name: str, value: Any) -> int:
    """``value`` as an int; ``ValueError`` naming ``name`` unless it is an int ``>= 1`` (bools refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive int, got {value!r}")
    return int(value)


def check_choice(name: str, value: Any, choices: tuple[Any, ...]) -> None:
    """``ValueError`` naming ``name`` and the choices unless ``value`` is one of them."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")


def check_number(name: str, value: Any, low: float | None = None, high: float | None = None, open_low: bool = False) -> float:
    """``value`` as a float; ``ValueError`` naming ``name`` unless it is a real number in the given range."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
    if ok and low is not None:
        ok = value > low if open_low else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        bound = "" if low is None else (f" > {low}" if open_low else f" >= {low}")
        bound += "" if high is None else f" and <= {high}"
        raise ValueError(f"{name} must be a number{bound}, got {value!r}")
    return float(value)
