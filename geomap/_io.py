"""Reading JSON files with errors that name the file (one place for that message style)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["read_json"]


def read_json(path, what: str = "JSON file") -> Any:
    """Parse the JSON file at ``path``.

    Args:
        path: file path.
        what: what the file is, for the error message (e.g. ``"frames file"``).

    Returns:
        The parsed JSON value.

    Raises:
        FileNotFoundError: ``"<what> not found: <path>"`` when there is no such file.
        ValueError: ``"<path>: not valid JSON (...)"`` for undecodable or malformed content.

    Example:
        >>> read_json("/no/such/file.json", "frames file")
        Traceback (most recent call last):
        ...
        FileNotFoundError: frames file not found: /no/such/file.json
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
