"""Frame files: the AP_raster toolkit JSON layout (a list of frame dicts).

The one reader and writer live in :mod:`geomap._io` (shared with ``geomap.metrics``, which
names them ``load_frames`` / ``save_frames``); writes are atomic.

>>> import geomap._io, geomap.metrics
>>> read_frames is geomap._io.read_frames is geomap.metrics.load_frames
True
"""
from __future__ import annotations

from .._io import read_frames, write_frames

__all__ = ["write_frames", "read_frames"]
