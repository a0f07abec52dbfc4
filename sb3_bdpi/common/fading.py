"""Advice that fades over training: a share in [0, 1], constant or linear from start to end.

``learning_advice`` (tl) and ``advised_episodes`` take a number, a ``(start, end)`` pair (linear
in the training progress, as a zoo YAML list ``[0.5, 0.1]`` can carry it) or a callable of
SB3's ``progress_remaining`` (1 at the start of ``learn``, 0 at its end).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

Share = float | Sequence[float] | Callable[[float], float]


def fading(name: str, value: Any) -> Callable[[float], float]:
    """A schedule of ``progress_remaining`` for ``value``, checked to stay in [0, 1].

    :param name: the argument's name, for the error messages
    :param value: a number, a ``(start, end)`` pair, or a callable of ``progress_remaining``
    """
    if callable(value):
        return value
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number in [0, 1] or a (start, end) pair, got {value!r}")
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ValueError(f"{name} as a fade takes two values (start, end), got {value!r}")
        start, end = (_share(name, v) for v in value)
        return lambda progress_remaining: end + (start - end) * progress_remaining
    share = _share(name, value)
    return lambda _: share


def _share(name: str, value: Any) -> float:
    try:
        share = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in [0, 1] or a (start, end) pair, got {value!r}") from None
    if isinstance(value, bool) or not 0.0 <= share <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return share


def current(name: str, value: Any, progress_remaining: float) -> float:
    """The share ``value`` gives at ``progress_remaining``, checked to be in [0, 1]."""
    return _share(name, fading(name, value)(progress_remaining))
