"""Frame files: the AP_raster toolkit JSON layout (a list of frame dicts).

The one reader and writer live in :mod:`geomap._io` (shared with ``geomap.metrics``, which
names them ``load_frames`` / ``save_frames``); writes are atomic.

>>> import tempfile, os
>>> from geomap.data import synthetic_frame
>>> path = os.path.join(tempfile.mkdtemp(), "frames.json")
>>> write_frames([synthetic_frame(0)], path)
1
>>> read_frames(path)[0].sample_token
'synthetic_0'
"""
from __future__ import annotations

from .._io import read_frames, write_frames

__all__ = ["write_frames", "read_frames"]
