"""Frames in, compact arrays out: the one place where metric input is validated.

A :class:`PackedFrame` holds a frame's ground truths and predictions as flat numpy arrays
(class ids, scores, point offsets, concatenated points), cheap to send to worker processes.
Errors name the frame (index and sample token), the instance and the field.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Iterable, Iterator

import numpy as np

from ..classes import ClassTable
from ..data.elements import MapElement, MapFrame

__all__ = ["PackedFrame", "pack_frame", "iter_packed", "chunked"]


@dataclass
class PackedFrame:
    """One frame as flat arrays. ``*_off`` has one more entry than instances: instance ``k``
    owns points ``*_pts[off[k]:off[k + 1]]``."""

    index: int
    token: str | None
    gt_cls: np.ndarray
    gt_off: np.ndarray
    gt_pts: np.ndarray
    dt_cls: np.ndarray
    dt_score: np.ndarray
    dt_off: np.ndarray
    dt_pts: np.ndarray

    @property
    def where(self) -> str:
        return f"frame {self.index}" + (f" ({self.token})" if self.token is not None else "")

    def gt_points(self, k: int) -> np.ndarray:
        return self.gt_pts[self.gt_off[k]:self.gt_off[k + 1]]

    def dt_points(self, k: int) -> np.ndarray:
        return self.dt_pts[self.dt_off[k]:self.dt_off[k + 1]]


def _pack(elems, where, key, table, need_score):
    n = len(elems)
    ids = table.ids
    cls = np.empty(n, np.int64)
    score = np.zeros(n, np.float64)
    lens = np.empty(n, np.int64)
    pts = []
    for k, e in enumerate(elems):
        if type(e) is not MapElement and not isinstance(e, MapElement):
            raise TypeError(f"{where}, {key}[{k}]: expected a MapElement, got {type(e).__name__}")
        c = e.class_id
        if c not in ids:
            raise ValueError(f"{where}, {key}[{k}], field 'class': unknown class id {c} "
                             f"(the class table has {list(ids)})")
        if need_score:
            if e.score is None:
                raise ValueError(f"{where}, {key}[{k}], field 'score': a prediction needs a score, got None")
            score[k] = e.score
        cls[k] = c
        p = e.points
        lens[k] = len(p)
        pts.append(p)
    off = np.zeros(n + 1, np.int64)
    np.cumsum(lens, out=off[1:])
    arr = np.concatenate(pts, axis=0) if pts else np.zeros((0, 2), np.float64)
    if arr.size and not np.isfinite(arr).all():  # MapElement checks at creation; points may be mutated
        k = int(np.searchsorted(off, np.flatnonzero(~np.isfinite(arr).all(1))[0], side="right") - 1)
        raise ValueError(f"{where}, {key}[{k}], field 'pts': expected finite values, got NaN or inf")
    return cls, score, off, np.ascontiguousarray(arr, dtype=np.float64)


def pack_frame(frame, index: int, table: ClassTable) -> PackedFrame:
    """Validate one frame (a :class:`~geomap.data.MapFrame` or a toolkit dict) and pack it.

    Args:
        frame: ``MapFrame`` or ``{"gt": [...], "dt": [...]}`` (toolkit layout).
        index: position of the frame in the input (for error messages).
        table: the class table; unknown class ids are an error.

    Returns:
        The :class:`PackedFrame`.

    Example:
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> f = pack_frame({"gt": [{"class": 0, "pts": [[0, 0], [1, 1]]}], "dt": []}, 0, DEFAULT_CLASSES)
        >>> f.gt_cls.tolist(), f.gt_off.tolist()
        ([0], [0, 2])
    """
    if isinstance(frame, dict):
        frame = MapFrame.from_toolkit(frame, index)
    elif not isinstance(frame, MapFrame):
        raise TypeError(f"frame {index}: expected a MapFrame or a toolkit dict, got {type(frame).__name__}")
    where = f"frame {index}" + (f" ({frame.sample_token})" if frame.sample_token is not None else "")
    gc, _, go, gp = _pack(frame.gt, where, "gt", table, False)
    dc, ds, do, dp = _pack(frame.dt, where, "dt", table, True)
    return PackedFrame(index, frame.sample_token, gc, go, gp, dc, ds, do, dp)


def iter_packed(frames: Iterable, table: ClassTable) -> Iterator[PackedFrame]:
    """Pack frames lazily (streaming: nothing is kept)."""
    if isinstance(frames, (dict, MapFrame)):
        raise TypeError("frames: expected an iterable of frames, got a single frame")
    for i, f in enumerate(frames):
        yield pack_frame(f, i, table)


def chunked(it: Iterable, n: int) -> Iterator[list]:
    it = iter(it)
    while True:
        block = list(itertools.islice(it, n))
        if not block:
            return
        yield block


def begin_evaluation(frames, table: ClassTable, workers, progress: bool, desc: str):
    """The checked ``workers`` count, the packed frames and a progress bar of one evaluation run.

    Raises:
        ValueError: ``workers`` is not an integer >= 1.
    """
    from tqdm import tqdm  # tqdm.auto would import asyncio; the same bar in a terminal

    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    bar = tqdm(total=frame_count(frames), disable=not progress, desc=desc, unit="frame")
    return iter_packed(frames, table), bar


def frame_count(frames) -> int | None:
    try:
        return len(frames)
    except TypeError:
        return None


def finite_or_error(value, what: str) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{what}: expected a finite number, got {value!r}")
    return v
