"""Frame files: the AP_raster toolkit JSON layout (a list of frame dicts).

>>> import tempfile, os
>>> from geomap.data import synthetic_frame
>>> path = os.path.join(tempfile.mkdtemp(), "frames.json")
>>> write_frames([synthetic_frame(0)], path)
1
>>> read_frames(path)[0].sample_token
'synthetic_0'
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

from .._io import read_json
from .elements import MapFrame

__all__ = ["write_frames", "read_frames"]


def write_frames(frames: Iterable[MapFrame], path) -> int:
    """Write frames as a JSON list in the toolkit layout (``gt``, empty ``dt`` for ground truth,
    ``sample_token``, ``ego_pose``, ``meta``); returns the number of frames written."""
    rows = []
    for k, f in enumerate(frames):
        if not isinstance(f, MapFrame):
            raise TypeError(f"frames[{k}]: expected a MapFrame, got {type(f).__name__}")
        rows.append(f.to_toolkit())
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rows))
    return len(rows)


def read_frames(path) -> list[MapFrame]:
    """Read a toolkit-layout JSON file (a list of frames, or ``{"frames": [...]}``).

    Raises:
        FileNotFoundError: no such file.
        ValueError: invalid JSON or a malformed frame (the message names the file and frame).
    """
    path = Path(path)
    data = read_json(path, "frames file")
    if isinstance(data, dict) and "frames" in data:
        data = data["frames"]
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a JSON list of frames, got {type(data).__name__}")
    try:
        return [MapFrame.from_toolkit(d, index=k) for k, d in enumerate(data)]
    except (TypeError, ValueError) as e:
        raise type(e)(f"{path}: {e}") from None
