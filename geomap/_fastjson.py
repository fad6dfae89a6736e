"""Fast JSON for large frame files: orjson, with Python's garbage collector paused.

Parsing a frame file creates millions of small lists and floats. Python's cyclic garbage
collector runs a full pass every so often while they are created, which costs several times
the parse itself, although none of them can be garbage (they are all reachable from the
result). :func:`gc_paused` suspends the collector for such a block (and restores its previous
state); :func:`loads` parses with orjson under it. orjson decodes strict JSON to the same values
as the standard library (numbers as ``int`` / ``float`` with the same rounding, objects as
``dict``); what it refuses (``NaN`` / ``Infinity`` as Python's ``json`` writes them, integers
beyond 64 bits, lone surrogates) goes to the standard library, so every document decodes as
``json.loads`` decodes it, and malformed JSON raises ``json.JSONDecodeError``.

>>> loads(b'[{"gt": [], "dt": [{"class": 0, "pts": [[0.5, 1e2]], "score": 0.25}]}]')[0]["dt"][0]
{'class': 0, 'pts': [[0.5, 100.0]], 'score': 0.25}
"""
from __future__ import annotations

import gc
import json
from contextlib import contextmanager

import orjson

__all__ = ["gc_paused", "loads"]


@contextmanager
def gc_paused():
    """Suspend the cyclic garbage collector inside the block (re-enabled only if it was on).

    Example:
        >>> with gc_paused():
        ...     gc.isenabled()
        False
    """
    was_on = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_on:
            gc.enable()


def loads(data: bytes | str):
    """Parse JSON text (``bytes`` or ``str``) with orjson, the collector paused.

    Args:
        data: the document.

    Returns:
        The decoded value, as ``json.loads`` gives it. Malformed JSON raises
        ``json.JSONDecodeError`` (a ``ValueError``).

    Example:
        >>> loads(b'[NaN, 1]')
        [nan, 1]
    """
    with gc_paused():
        try:
            return orjson.loads(data)
        except orjson.JSONDecodeError:  # not strict JSON: the standard library's reading (or error)
            return json.loads(data)
