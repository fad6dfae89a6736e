"""Polyline quality: how jagged predicted map elements are, against the ground truth as the floor.

Two figures per polyline (its points as given, consecutive duplicates dropped):

- **jaggedness**: the share of interior points where the polyline turns by more than
  ``max_turn`` degrees (default 90: the direction reverses more than it continues), pooled
  over all interior points of the elements;
- **spacing CV**: the coefficient of variation (population std / mean) of the segment lengths
  of an element, averaged over the elements (0 for equally spaced points).

:func:`polyline_quality` computes both for the predictions scoring at least
``score_threshold`` (0.3 by default) and for the ground truth resampled to the predictions'
point count (the fixed-N targets a network is trained on), so the ground truth's value is the
floor to compare with.

>>> zigzag = np.array([[0.0, 0.0], [1.0, 0.0], [0.2, 0.1], [1.2, 0.1]])
>>> jaggedness(zigzag), round(spacing_cv(zigzag), 3)
(1.0, 0.098)
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np

from ..classes import DEFAULT_CLASSES, ClassTable
from ._frames import flat_side, iter_packed, load_kernels

__all__ = ["turning_angles", "jaggedness", "spacing_cv", "polyline_quality", "format_quality"]

# From this many elements (predictions and ground truths together) the compiled loops of
# :mod:`geomap.metrics._quality_kernels` measure them: loading them from numba's cache costs more
# than the NumPy functions below take on fewer.
KERNEL_MIN_ELEMENTS = 20_000


def _segments(points) -> np.ndarray:
    """``(S, 2)`` non-zero segment vectors of a ``(P, 2)`` polyline."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[-1] != 2:
        raise ValueError(f"points: expected an array of shape (P, 2), got shape {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("points: expected finite coordinates, got NaN or inf")
    d = np.diff(p, axis=0)
    return d[np.hypot(d[:, 0], d[:, 1]) > 0]


def turning_angles(points) -> np.ndarray:
    """Turning angle in degrees at each interior point (0: straight on, 180: straight back).

    Args:
        points: ``(P, 2)`` polyline; repeated consecutive points are dropped first.

    Returns:
        ``(max(S - 1, 0),)`` float64 for the ``S`` non-zero segments.

    Example:
        >>> turning_angles([[0, 0], [1, 0], [1, 1], [1, 1], [0, 1]]).round(6).tolist()
        [90.0, 90.0]
    """
    d = _segments(points)
    if d.shape[0] < 2:
        return np.zeros(0)
    a, b = d[:-1], d[1:]
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = (a * b).sum(-1)
    return np.degrees(np.abs(np.arctan2(cross, dot)))


def jaggedness(points, max_turn: float = 90.0) -> float:
    """Share of interior points turning by more than ``max_turn`` degrees (``nan`` without any).

    Example:
        >>> jaggedness([[0, 0], [1, 0], [2, 0]]), jaggedness([[0, 0], [1, 0], [0, 0.5]])
        (0.0, 1.0)
    """
    t = turning_angles(points)
    return float((t > max_turn).mean()) if t.size else math.nan


def spacing_cv(points) -> float:
    """Coefficient of variation (population std / mean) of the non-zero segment lengths
    (``nan`` for a polyline without any).

    Example:
        >>> spacing_cv([[0, 0], [1, 0], [2, 0]]), spacing_cv([[0, 0], [1, 0], [4, 0]])
        (0.0, 0.5)
    """
    d = _segments(points)
    if d.shape[0] == 0:
        return math.nan
    s = np.hypot(d[:, 0], d[:, 1])
    return float(s.std() / s.mean())


def _gather(pts: np.ndarray, start: np.ndarray, size: int) -> np.ndarray:
    """``(e, size, 2)``: the ``size`` points from each of ``start`` in the flat ``pts``."""
    return pts[start[:, None] + np.arange(size)[None, :]]


def _resample_many(pts: np.ndarray, start: np.ndarray, length: np.ndarray, n: int) -> np.ndarray:
    """``(E, n, 2)``: each polyline ``pts[start[k]:start[k] + length[k]]`` (at least 2 points)
    resampled to ``n`` points equally spaced by arc length (ends kept; a polyline of zero length
    gives ``n`` copies of its first point), all those of one point count at once: the last point
    at or before each target arc length by comparison, chunked to bound memory."""
    out = np.empty((len(start), n, 2))
    t01 = np.linspace(0.0, 1.0, n)
    for P in np.unique(length):
        idx = np.flatnonzero(length == P)
        chunk = max(1, 4_000_000 // (n * int(P)))
        for lo in range(0, idx.size, chunk):
            rows = idx[lo:lo + chunk]
            p = _gather(pts, start[rows], int(P))  # (e, P, 2)
            seg = np.hypot(*np.moveaxis(np.diff(p, axis=1), -1, 0))
            cum = np.concatenate([np.zeros((len(rows), 1)), np.cumsum(seg, axis=1)], axis=1)
            t = cum[:, -1:] * t01[None]  # (e, n)
            j = np.clip((t[:, :, None] >= cum[:, None, :]).sum(-1) - 1, 0, P - 2)
            c0, c1 = np.take_along_axis(cum, j, 1), np.take_along_axis(cum, j + 1, 1)
            with np.errstate(invalid="ignore", divide="ignore"):
                frac = np.where(c1 > c0, (t - c0) / (c1 - c0), 0.0)
            a, b = np.take_along_axis(p, j[..., None], 1), np.take_along_axis(p, j[..., None] + 1, 1)
            res = a + frac[..., None] * (b - a)
            res[:, -1] = p[:, -1]  # ends kept
            flat = cum[:, -1] <= 0
            res[flat] = p[flat, :1]
            out[rows] = res
    return out


def _element_stats(pts: np.ndarray, start: np.ndarray, length: np.ndarray, max_turn: float):
    """Per element ``pts[start[k]:start[k] + length[k]]``: interior points, jagged interior
    points and spacing CV, as :func:`turning_angles` and :func:`spacing_cv` give them, computed
    for all elements of one point count at once.

    Returns:
        ``(turns, jagged, cv)``, each ``(E,)`` in the order of the elements (``cv`` nan without
        a non-zero segment).
    """
    E = len(start)
    turns, jagged, cv = np.zeros(E, dtype=np.int64), np.zeros(E, dtype=np.int64), np.full(E, math.nan)
    for P in np.unique(length):
        idx = np.flatnonzero(length == P)
        if P < 2:
            continue
        arr = _gather(pts, start[idx], int(P))  # (e, P, 2)
        if not np.isfinite(arr).all():
            raise ValueError("points: expected finite coordinates, got NaN or inf")
        d = np.diff(arr, axis=1)
        length_ = np.hypot(d[..., 0], d[..., 1])
        nz = length_ > 0
        cnt = nz.sum(1)
        # non-zero segments first, in order (the scalar functions drop the zero ones)
        dc = np.take_along_axis(d, np.argsort(~nz, axis=1, kind="stable")[..., None], axis=1)
        a, b = dc[:, :-1], dc[:, 1:]
        ang = np.degrees(np.abs(np.arctan2(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0], (a * b).sum(-1))))
        valid = np.arange(P - 2)[None] < (cnt - 1)[:, None]
        turns[idx] = np.maximum(cnt - 1, 0)
        jagged[idx] = ((ang > max_turn) & valid).sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(nz, length_, 0.0).sum(1) / cnt
            std = np.sqrt(np.where(nz, (length_ - mean[:, None]) ** 2, 0.0).sum(1) / cnt)
            cv[idx] = np.where(cnt > 0, std / mean, math.nan)
    return turns, jagged, cv


def _summary(stats, mask: np.ndarray) -> dict:
    turns, jagged, cv = (x[mask] for x in stats)
    n_turns, cvs = int(turns.sum()), cv[~np.isnan(cv)]
    return {"jaggedness": float(jagged.sum() / n_turns) if n_turns else math.nan,
            "spacing_cv": float(cvs.mean()) if cvs.size else math.nan,
            "elements": int(mask.sum())}


def polyline_quality(frames: Iterable, *, score_threshold: float = 0.3, classes: ClassTable = DEFAULT_CLASSES,
                     max_turn: float = 90.0, gt_points: int | None = None) -> dict:
    """Jaggedness and spacing CV of the predictions and of the ground truth (the floor).

    Args:
        frames: :class:`~geomap.data.MapFrame` or toolkit dicts with ``gt`` and ``dt``, or frames
            packed beforehand (``read_packed``: not packed again, their class ids checked).
        score_threshold: predictions scoring at least this are measured.
        classes: the class table of the frames.
        max_turn: turning angle (degrees) above which an interior point counts as jagged.
        gt_points: resample each ground truth to this many points before measuring; default
            the predictions' most common point count (20 for MapTR-style models), or 20 when
            there are none; ``0`` measures the ground truth as given.

    Returns:
        ``{"pred": {"jaggedness", "spacing_cv", "elements", "per_class"}, "gt": {...},
        "score_threshold"}``, ``per_class`` mapping each class name to the same three figures
        (``nan`` where there is nothing to measure).

    Example:
        >>> f = {"gt": [{"class": 0, "pts": [[0, 0], [0, 9]]}],
        ...      "dt": [{"class": 0, "pts": [[0, 0], [0.5, 1], [0, 2], [0.5, 3]], "score": 0.9}]}
        >>> q = polyline_quality([f])
        >>> q["pred"]["jaggedness"], q["gt"]["jaggedness"], q["gt"]["elements"]
        (0.0, 0.0, 1)
        >>> q["pred"]["per_class"]["divider"]["elements"], q["pred"]["per_class"]["boundary"]["elements"]
        (1, 0)
    """
    if isinstance(score_threshold, bool) or not isinstance(score_threshold, (int, float)):
        raise TypeError(f"score_threshold: expected a number, got {type(score_threshold).__name__}")
    if not 0.0 < float(max_turn) < 180.0:
        raise ValueError(f"max_turn: expected degrees in (0, 180), got {max_turn!r}")
    packed = list(iter_packed(frames, classes))
    dt, gt = flat_side(packed, "dt"), flat_side(packed, "gt")
    keep = dt.score >= score_threshold
    preds = (dt.pts, dt.start[keep], dt.length[keep], dt.cls[keep])
    pts, start, length, cls = gt.pts, gt.start, gt.length, gt.cls
    if gt_points is None:
        counts = preds[2].tolist()
        gt_points = max(set(counts), key=counts.count) if counts else 20
    kernels = load_kernels("_quality_kernels") if len(preds[1]) + len(start) >= KERNEL_MIN_ELEMENTS else None
    if gt_points and len(start):
        keep = length >= 2
        n = int(gt_points)
        res = (_resample_many(pts, start[keep], length[keep], n) if kernels is None
               else kernels.resample_many(pts, start[keep], length[keep], np.linspace(0.0, 1.0, n)))
        gts = (res.reshape(-1, 2), np.arange(len(res), dtype=np.int64) * n, np.full(len(res), n, np.int64), cls[keep])
    else:
        gts = (pts, start, length, cls)
    out = {}
    for key, (p, st, ln, c) in (("pred", preds), ("gt", gts)):
        stats = (_element_stats(p, st, ln, max_turn) if kernels is None
                 else kernels.element_stats(p, st, ln, float(max_turn)))
        out[key] = _summary(stats, np.ones(len(st), dtype=bool))
        out[key]["per_class"] = {classes.name(cid): _summary(stats, c == cid) for cid in classes.ids}
    return {**out, "score_threshold": float(score_threshold)}


def quality_value(v: float, elements: int, none: str = "no predictions") -> str:
    """One polyline-quality figure for a log line: ``f"{v:.3f}"``, or ``-`` where it cannot be
    measured (``- (no predictions)`` when no element scored above the threshold).

    Example:
        >>> quality_value(0.12345, 8), quality_value(float("nan"), 0), quality_value(float("nan"), 3)
        ('0.123', '- (no predictions)', '-')
    """
    return f"- ({none})" if elements == 0 else ("-" if math.isnan(v) else f"{v:.3f}")


def format_quality(q: dict) -> str:
    """One line for logs: ``jaggedness pred / gt, spacing CV pred / gt``, then per class the
    predictions' jaggedness (when ``q`` has ``per_class``). Where nothing can be measured the
    value is ``-``: ``- (no predictions)`` for a class without predictions above the score.

    Example:
        >>> f = {"gt": [{"class": 0, "pts": [[0, 0], [0, 9]]}],
        ...      "dt": [{"class": 0, "pts": [[0, 0], [1, 0], [0, 0.5]], "score": 0.9}]}
        >>> format_quality(polyline_quality([f])).split("; per class: ")[1]
        'divider 1.000, ped_crossing - (no predictions), boundary - (no predictions)'
    """
    pred, gt = q["pred"], q["gt"]
    line = (f"polyline quality (score >= {q['score_threshold']:g}; ground truth as the floor): "
            f"jaggedness {quality_value(pred['jaggedness'], pred['elements'])} / "
            f"{quality_value(gt['jaggedness'], gt['elements'], 'no ground truth')}, "
            f"spacing CV {quality_value(pred['spacing_cv'], pred['elements'])} / "
            f"{quality_value(gt['spacing_cv'], gt['elements'], 'no ground truth')} "
            f"({pred['elements']} / {gt['elements']} elements)")
    per = pred.get("per_class")
    if per:
        line += "; per class: " + ", ".join(f"{name} {quality_value(v['jaggedness'], v['elements'])}"
                                            for name, v in per.items())
    return line
