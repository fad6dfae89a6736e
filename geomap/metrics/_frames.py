"""Frames in, compact arrays out: the one place where metric input is validated.

A :class:`PackedFrame` holds a frame's ground truths and predictions as flat numpy arrays
(class ids, scores, point offsets, concatenated points), cheap to send to worker processes.
Errors name the frame (index and sample token), the instance and the field.
"""
from __future__ import annotations

import functools
import importlib
import itertools
import math
from dataclasses import dataclass, field
from itertools import chain
from typing import Iterable, Iterator

import numpy as np

from ..classes import ClassTable
from ..data.elements import MAX_COORD_M, MapElement, MapFrame

__all__ = ["PackedFrame", "FlatSide", "flat_side", "pack_frame", "pack_toolkit", "pack_toolkit_many", "iter_packed",
           "chunked"]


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
    # set by the packers: (the class table's ids, gt_cls, dt_cls) when those arrays were checked
    # against that table, so that a metric given the same table does not check them again
    checked: tuple | None = field(default=None, compare=False, repr=False)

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
            if not 0.0 <= e.score <= 1.0:  # MapElement checks at creation; a score may be mutated
                raise ValueError(f"{where}, {key}[{k}], field 'score': expected a confidence in [0, 1], got "
                                 f"{e.score!r} (a raw logit? apply a sigmoid first)")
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
    return PackedFrame(index, frame.sample_token, gc, go, gp, dc, ds, do, dp, (table.ids, gc, dc))


class _Doubt(Exception):
    """The fast packer cannot vouch for a frame: the slow path decides (and words any error)."""




@functools.lru_cache(maxsize=16)
def _known(ids: tuple) -> np.ndarray:
    """``known[c]``: whether ``c`` is one of ``ids`` (non-negative ints), for ``0 <= c < len(known)``."""
    known = np.zeros(max(ids, default=-1) + 1, bool)
    known[list(ids)] = True
    known.flags.writeable = False  # shared by every caller (cached)
    return known


def _all_known(cls: np.ndarray, known: np.ndarray) -> bool:
    """Whether every id of the int64 array ``cls`` is known (``known``: :func:`_known`'s table)."""
    return not cls.size or (cls.min() >= 0 and cls.max() < known.size and bool(known[cls].all()))


def _fast_side(items, ids: np.ndarray, need_score: bool):
    """Class ids, scores, offsets and points of one side (``gt`` or ``dt``) of a toolkit dict,
    or :class:`_Doubt` wherever the result might differ from :class:`MapElement`'s checks
    (``ids``: :func:`_known`'s table)."""
    if type(items) is not list:
        raise _Doubt
    n = len(items)
    if n == 0:
        return np.empty(0, np.int64), np.zeros(0, np.float64), np.zeros(1, np.int64), np.zeros((0, 2), np.float64)
    cls = np.array([it["class"] for it in items])
    if cls.dtype != np.int64 or cls.shape != (n,) or not _all_known(cls, ids):
        raise _Doubt
    if need_score:
        score = np.array([it["score"] for it in items])
        if score.dtype.kind not in "if" or score.shape != (n,):
            raise _Doubt
        score = score.astype(np.float64)
        if not (np.isfinite(score).all() and (score >= 0.0).all() and (score <= 1.0).all()):
            raise _Doubt  # MapElement words the error
    else:
        score = np.zeros(n, np.float64)
    pts = [it["pts"] for it in items]
    rows = list(chain.from_iterable(pts))
    if set(map(type, pts)) != {list} or (rows and (set(map(type, rows)) != {list} or set(map(len, rows)) != {2})):
        raise _Doubt  # every element a list of [x, y] rows
    off = np.zeros(n + 1, np.int64)
    np.cumsum(np.fromiter(map(len, pts), np.int64, n), out=off[1:])
    flat = np.array(list(chain.from_iterable(rows))) if rows else np.zeros(0, np.float64)
    if flat.dtype.kind not in "if" or flat.shape != (2 * len(rows),):
        raise _Doubt
    arr = flat.astype(np.float64, copy=False).reshape(-1, 2)
    if arr.size and not (np.isfinite(arr).all() and np.abs(arr).max() <= MAX_COORD_M):
        raise _Doubt
    return cls, score, off, arr


def pack_toolkit(d, index: int, table: ClassTable, *, bools_absent: bool = False) -> PackedFrame:
    """Validate and pack one toolkit frame dict, without building elements on the way.

    The same result as ``pack_frame(MapFrame.from_toolkit(d, index), index, table)``, array
    for array and dtype for dtype; whatever this packer cannot vouch for (any error, an
    unexpected type or shape) goes through that slow path, so errors are worded as it words them.

    Args:
        d: ``{"gt": [{"class", "pts"}], "dt": [{"class", "pts", "score"}], ...}`` as parsed from JSON.
        index: position of the frame in the input (for error messages).
        table: the class table; unknown class ids are an error.
        bools_absent: the caller guarantees that ``d`` holds no ``True``/``False`` anywhere (e.g. the
            raw JSON has no ``true``/``false`` token): numpy would read a boolean mixed into
            numbers as a number, while an all-boolean element is an error. Without this
            guarantee the slow path packs the frame.

    Returns:
        The :class:`PackedFrame`.

    Example:
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> d = {"gt": [{"class": 1, "pts": [[0, 0], [1.5, 1]]}], "dt": [], "sample_token": "t"}
        >>> f = pack_toolkit(d, 3, DEFAULT_CLASSES, bools_absent=True)
        >>> f.where, f.gt_pts.tolist(), f.gt_off.tolist(), f.dt_cls.dtype
        ('frame 3 (t)', [[0.0, 0.0], [1.5, 1.0]], [0, 2], dtype('int64'))
    """
    f = pack_toolkit_fast(d, index, table, bools_absent)
    return f if f is not None else pack_frame(MapFrame.from_toolkit(d, index), index, table)


def pack_toolkit_fast(d, index: int, table: ClassTable, bools_absent: bool) -> PackedFrame | None:
    """:func:`pack_toolkit`'s fast path alone: ``None`` where it cannot vouch for the frame."""
    if not bools_absent or type(d) is not dict:
        return None
    try:
        ids = _known(table.ids)
        gc, _, go, gp = _fast_side(d.get("gt", []), ids, False)
        dc, ds, do, dp = _fast_side(d.get("dt", []), ids, True)
        token = d.get("sample_token")
        MapFrame(gt=[], dt=[], sample_token=token, ego_pose=d.get("ego_pose"), meta=d.get("meta", {}))
    except Exception:  # noqa: BLE001 - any doubt: the slow path decides and words the error
        return None
    return PackedFrame(index, token, gc, go, gp, dc, ds, do, dp, (table.ids, gc, dc))


def pack_toolkit_many(ds, table: ClassTable, bools_absent: bool) -> list[PackedFrame] | None:
    """Every frame of a parsed toolkit file packed at once, or ``None`` where
    :func:`pack_toolkit_fast` could not vouch for one of them (the caller then packs frame by frame).

    The same arrays as :func:`pack_toolkit_fast` frame by frame: each side of all frames is
    checked and converted as one list (one ``np.array`` over all points instead of one per
    frame), then cut into frames; a frame's arrays are views into the whole file's.

    Args:
        ds: the file's frame dicts, as parsed from JSON.
        table: the class table; unknown class ids are a doubt (the caller's slow path words them).
        bools_absent: as :func:`pack_toolkit`'s.

    Returns:
        One :class:`PackedFrame` per frame, or ``None``.

    Example:
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> ds = [{"gt": [{"class": 1, "pts": [[0, 0], [1.5, 1]]}], "dt": []}, {"gt": [], "dt": []}]
        >>> a, b = pack_toolkit_many(ds, DEFAULT_CLASSES, True)
        >>> a.gt_pts.tolist(), a.gt_off.tolist(), b.gt_off.tolist(), b.gt_pts.shape
        ([[0.0, 0.0], [1.5, 1.0]], [0, 2], [0], (0, 2))
    """
    if not bools_absent or type(ds) is not list or not ds or set(map(type, ds)) != {dict}:
        return None
    try:
        ids = _known(table.ids)
        sides = []
        for key, need_score in (("gt", False), ("dt", True)):
            per = [d[key] for d in ds]
            if set(map(type, per)) != {list}:
                return None
            bounds = np.zeros(len(ds) + 1, np.int64)
            np.cumsum(np.fromiter(map(len, per), np.int64, len(per)), out=bounds[1:])
            sides.append((bounds, *_fast_side(list(chain.from_iterable(per)), ids, need_score)))
        tokens = [d.get("sample_token") for d in ds]
        for d, token in zip(ds, tokens):
            MapFrame(gt=[], dt=[], sample_token=token, ego_pose=d.get("ego_pose"), meta=d.get("meta", {}))
    except Exception:  # noqa: BLE001 - any doubt: the caller packs frame by frame
        return None
    (gb, gc, _, go, gp), (db, dc, ds_, do, dp) = sides
    out = []
    for i, token in enumerate(tokens):
        g0, g1, d0, d1 = gb[i], gb[i + 1], db[i], db[i + 1]
        goff, doff = go[g0:g1 + 1] - go[g0], do[d0:d1 + 1] - do[d0]
        fg, fd = gc[g0:g1], dc[d0:d1]
        out.append(PackedFrame(i, token, fg, goff, gp[go[g0]:go[g1]], fd, ds_[d0:d1], doff, dp[do[d0]:do[d1]],
                               (table.ids, fg, fd)))
    return out


def _check_classes(f: PackedFrame, table: ClassTable) -> PackedFrame:
    """A frame packed beforehand, checked against this table (it may have been packed with another)."""
    if f.checked is not None and f.checked[0] == table.ids and f.checked[1] is f.gt_cls and f.checked[2] is f.dt_cls:
        return f
    known = _known(table.ids)
    for key, cls in (("gt", f.gt_cls), ("dt", f.dt_cls)):
        if not _all_known(cls, known):
            k = int(np.flatnonzero(~np.isin(cls, table.ids))[0])
            raise ValueError(f"{f.where}, {key}[{k}], field 'class': unknown class id {int(cls[k])} "
                             f"(the class table has {list(table.ids)})")
    return f


@dataclass
class FlatSide:
    """One side (``"gt"`` or ``"dt"``) of a list of packed frames as flat arrays: instance ``k``
    (of frame ``frame[k]``, class id ``cls[k]``, ``score[k]`` for predictions) owns the points
    ``pts[start[k]:start[k] + length[k]]``."""

    pts: np.ndarray     # (P, 2) float64
    cls: np.ndarray     # (N,) int64
    start: np.ndarray   # (N,) int64
    length: np.ndarray  # (N,) int64
    frame: np.ndarray   # (N,) int64, non-decreasing
    score: np.ndarray | None  # (N,) float64 for "dt", None for "gt"


def flat_side(frames: list, key: str) -> FlatSide:
    """Concatenate side ``key`` (``"gt"`` or ``"dt"``) of packed frames (one concatenation per array).

    Example:
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> fs = [pack_frame({"gt": [{"class": 0, "pts": [[0, 0], [1, 1]]}], "dt": []}, i, DEFAULT_CLASSES)
        ...       for i in range(2)]
        >>> s = flat_side(fs, "gt")
        >>> s.start.tolist(), s.length.tolist(), s.frame.tolist(), s.score
        ([0, 2], [2, 2], [0, 1], None)
    """
    def cat(parts, empty):
        return np.concatenate(parts) if parts else empty

    i64 = np.zeros(0, np.int64)
    offs = [getattr(f, f"{key}_off") for f in frames]
    counts = np.array([len(o) - 1 for o in offs], np.int64)
    npts = np.array([o[-1] for o in offs], np.int64)
    begin = cat([o[:-1] for o in offs], i64)
    return FlatSide(pts=cat([getattr(f, f"{key}_pts") for f in frames], np.zeros((0, 2))),
                    cls=cat([getattr(f, f"{key}_cls") for f in frames], i64),
                    start=begin + np.repeat(np.cumsum(npts) - npts, counts),
                    length=cat([o[1:] for o in offs], i64) - begin,
                    frame=np.repeat(np.arange(len(frames)), counts),
                    score=cat([f.dt_score for f in frames], np.zeros(0)) if key == "dt" else None)


def iter_packed(frames: Iterable, table: ClassTable) -> Iterator[PackedFrame]:
    """Pack frames lazily (streaming: nothing is kept); :class:`PackedFrame` s pass through, their
    class ids checked against ``table``."""
    if isinstance(frames, (dict, MapFrame, PackedFrame)):
        raise TypeError("frames: expected an iterable of frames, got a single frame")
    for i, f in enumerate(frames):
        yield _check_classes(f, table) if isinstance(f, PackedFrame) else pack_frame(f, i, table)


def load_kernels(module: str):
    """A module of compiled loops of this package (``"_chamfer_kernels"``, ``"_quality_kernels"``),
    or ``None`` where numba cannot be imported (the NumPy functions then compute the same)."""
    try:
        return importlib.import_module(f"{__package__}.{module}")
    except ImportError:  # pragma: no cover - numba is a dependency
        return None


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
