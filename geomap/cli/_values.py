"""Checks of command-line values where they enter (one message style for every command)."""
from __future__ import annotations

__all__ = ["check_index"]


def check_index(value: int, n: int, option: str, source) -> int:
    """``value`` as an index into the ``n`` items of ``source`` (no negative indices).

    Example:
        >>> check_index(2, 2, "--frame", "f.json")
        Traceback (most recent call last):
        ...
        ValueError: --frame: expected an index in [0, 2) (f.json has 2 frames), got 2
    """
    if not 0 <= value < n:
        raise ValueError(f"{option}: expected an index in [0, {n}) ({source} has {n} frames), got {value}")
    return value
