"""Checks of command-line values where they enter (one message style for every command)."""
from __future__ import annotations

import argparse

__all__ = ["check_index", "int_range"]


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


def int_range(lo: int, hi: int | None = None):
    """An argparse ``type``: an integer in ``[lo, hi]`` (no upper bound when ``hi`` is None).

    Example:
        >>> int_range(1)("2")
        2
        >>> int_range(1)("0")
        Traceback (most recent call last):
        ...
        argparse.ArgumentTypeError: expected an integer >= 1, got 0
    """
    want = f"an integer >= {lo}" if hi is None else f"an integer in [{lo}, {hi}]"

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"expected {want}, got {value}")
        return value

    parse.__name__ = "integer"  # argparse's "invalid <name> value" wording
    return parse
