"""Compiled loops of the polyline-quality figures (numba), one pass per element.

The same definitions as the NumPy functions of :mod:`geomap.metrics.quality` (which stay as the
fallback without numba and as the tests' reference): the resampling does the same arithmetic in
the same order (bit-equal); the turning angles use the same ``atan2`` formula, so the jagged
counts agree, and the spacing CV agrees to rounding (NumPy sums pairwise, these loops in order).
Instance ``k`` owns ``pts[start[k]:start[k] + length[k]]``.

>>> pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.2, 0.1], [1.2, 0.1]])
>>> turns, jagged, cv = element_stats(pts, np.array([0]), np.array([4]), 90.0)
>>> int(turns[0]), int(jagged[0]), round(float(cv[0]), 3)
(2, 2, 0.098)
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["element_stats", "resample_many"]

_TO_DEGREES = 180.0 / math.pi  # NumPy's np.degrees: x * (180 / pi)


@numba.njit(cache=True, nogil=True)
def element_stats(pts, start, length, max_turn):
    """Per element: interior points (between non-zero segments), jagged interior points (turning
    by more than ``max_turn`` degrees) and the spacing CV (``nan`` without a non-zero segment).

    Returns:
        ``(turns, jagged, cv)``: ``(E,)`` int64, int64, float64.
    """
    n = len(start)
    turns = np.zeros(n, np.int64)
    jagged = np.zeros(n, np.int64)
    cv = np.full(n, np.nan)
    for k in range(n):
        s0, L = start[k], length[k]
        cnt = 0
        total = 0.0
        ax = ay = 0.0
        for j in range(L - 1):
            dx = pts[s0 + j + 1, 0] - pts[s0 + j, 0]
            dy = pts[s0 + j + 1, 1] - pts[s0 + j, 1]
            seg = math.hypot(dx, dy)
            if not seg > 0:
                continue
            if cnt > 0:
                ang = abs(math.atan2(ax * dy - ay * dx, ax * dx + ay * dy)) * _TO_DEGREES
                if ang > max_turn:
                    jagged[k] += 1
            ax, ay = dx, dy
            cnt += 1
            total += seg
        if cnt == 0:
            continue
        turns[k] = cnt - 1
        mean = total / cnt
        var = 0.0
        for j in range(L - 1):
            seg = math.hypot(pts[s0 + j + 1, 0] - pts[s0 + j, 0], pts[s0 + j + 1, 1] - pts[s0 + j, 1])
            if seg > 0:
                var += (seg - mean) ** 2
        cv[k] = math.sqrt(var / cnt) / mean
    return turns, jagged, cv


@numba.njit(cache=True, nogil=True)
def resample_many(pts, start, length, t01):
    """``(E, len(t01), 2)``: each element (at least 2 points) resampled at the arc-length fractions
    ``t01`` (``np.linspace(0, 1, n)``), ends kept; an element of zero length gives copies of its
    first point. ``quality._resample_many``'s arithmetic, element by element."""
    n = len(t01)
    out = np.empty((len(start), n, 2))
    width = 2
    for k in range(len(start)):
        width = max(width, length[k])
    cum = np.empty(width)
    for k in range(len(start)):
        s0, P = start[k], length[k]
        cum[0] = 0.0
        for j in range(P - 1):
            cum[j + 1] = cum[j] + math.hypot(pts[s0 + j + 1, 0] - pts[s0 + j, 0], pts[s0 + j + 1, 1] - pts[s0 + j, 1])
        tot = cum[P - 1]
        if tot <= 0:
            for i in range(n):
                out[k, i, 0], out[k, i, 1] = pts[s0, 0], pts[s0, 1]
            continue
        j = 0
        for i in range(n - 1):
            t = tot * t01[i]
            while j < P - 1 and cum[j + 1] <= t:  # the last cum <= t (t non-decreasing in i)
                j += 1
            jj = min(j, P - 2)
            c0, c1 = cum[jj], cum[jj + 1]
            frac = (t - c0) / (c1 - c0) if c1 > c0 else 0.0
            for c in range(2):
                a = pts[s0 + jj, c]
                out[k, i, c] = a + frac * (pts[s0 + jj + 1, c] - a)
        out[k, n - 1, 0], out[k, n - 1, 1] = pts[s0 + P - 1, 0], pts[s0 + P - 1, 1]
    return out
