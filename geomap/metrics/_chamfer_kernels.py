"""Compiled loops of AP_Chamfer (numba): resampling, boxes, pair bounds and exact pair minima.

Each kernel does exactly the arithmetic of its NumPy counterpart in :mod:`geomap.metrics.chamfer`
(the same operations in the same order, no fused multiply-add), so the results are bit-equal;
the NumPy functions stay as the fallback when numba cannot be imported, and as the tests'
reference. Instances are rows of a flat point array: instance ``k`` owns
``pts[start[k]:start[k] + length[k]]``.

>>> pts = np.array([[0.0, 0.0], [3.0, 0.0]])
>>> resample_rows(pts, np.array([0]), np.array([2]), np.array([0]), 4)[0].tolist()
[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["resample_rows", "raw_boxes", "chunks", "pair_lower_bounds", "pair_minima", "prefilter_sure",
           "match_groups"]

_CHUNK = 5


@numba.njit(cache=True, nogil=True, error_model="numpy")  # x / 0 is inf or nan, as in NumPy
def resample_rows(pts, start, length, rows, num):
    """``(len(rows), num, 2)``: instances ``rows`` resampled to ``num`` points by arc length.

    GEOS's ``LengthIndexedLine.extractPoint`` walk at NumPy's ``linspace`` distances, as
    ``chamfer.resample_polylines`` computes it (each instance has at least 2 points)."""
    out = np.empty((len(rows), num, 2))
    width = 1
    for r in range(len(rows)):
        width = max(width, length[rows[r]])
    seg = np.empty(width)
    cum = np.empty(width)
    for r in range(len(rows)):
        k = rows[r]
        s0, L = start[k], length[k]
        nseg = L - 1
        acc = 0.0
        for j in range(nseg):
            dx = pts[s0 + j + 1, 0] - pts[s0 + j, 0]
            dy = pts[s0 + j + 1, 1] - pts[s0 + j, 1]
            seg[j] = math.sqrt(dx * dx + dy * dy)
            acc += seg[j]
            cum[j] = acc
        total = cum[nseg - 1]
        step = total / (num - 1)
        kk = 0  # segments whose cumulative length is <= the distance (distances increase)
        for i in range(num):
            dist = np.float64(i) * step if i < num - 1 else total
            while kk < nseg and cum[kk] <= dist:
                kk += 1
            kc = min(kk, nseg - 1)
            before = cum[kc - 1] if kc > 0 else 0.0
            frac = (dist - before) / seg[kc]
            idx = kc
            if frac >= 1:
                idx += 1
                frac = 0.0
            if kk >= nseg:
                idx, frac = nseg, 0.0
            if not dist > 0:
                idx, frac = 0, 0.0
            if not frac > 0:
                frac = 0.0
            nxt = min(idx + 1, nseg)
            for c in range(2):
                p0 = pts[s0 + idx, c]
                out[r, i, c] = (pts[s0 + nxt, c] - p0) * frac + p0
    return out


@numba.njit(cache=True, nogil=True)
def raw_boxes(pts, start, length):
    """``(N, 4)`` boxes ``(xmin, ymin, xmax, ymax)`` of the instances' points."""
    n = len(start)
    out = np.empty((n, 4))
    for k in range(n):
        s0 = start[k]
        x0 = x1 = pts[s0, 0]
        y0 = y1 = pts[s0, 1]
        for j in range(s0 + 1, s0 + length[k]):
            x, y = pts[j, 0], pts[j, 1]
            x0, x1 = min(x0, x), max(x1, x)
            y0, y1 = min(y0, y), max(y1, y)
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = x0, y0, x1, y1
    return out


@numba.njit(cache=True, nogil=True)
def pair_lower_bounds(Pc, Pr, Gc, Gr, ii, jj):
    """``(K,)`` lower bounds of the Chamfer distance of pairs ``(ii, jj)`` from their chunk
    centres ``(N, c, 2)`` and radii ``(N, c)`` (float32, as ``chamfer._chunks`` gives them):
    ``(mean_a min_b d_ab + mean_b min_a d_ab) / 2`` with ``d_ab = max(|c_a - c_b| - r_a - r_b, 0)``."""
    K = len(ii)
    c = Pc.shape[1]
    out = np.empty(K)
    colmin = np.empty(c)
    for q in range(K):
        p, g = ii[q], jj[q]
        rows = 0.0
        for b in range(c):
            colmin[b] = np.inf
        for a in range(c):
            rmin = np.inf
            for b in range(c):
                dx = np.float64(Pc[p, a, 0]) - np.float64(Gc[g, b, 0])
                dy = np.float64(Pc[p, a, 1]) - np.float64(Gc[g, b, 1])
                d = math.sqrt(dx * dx + dy * dy) - np.float64(Pr[p, a]) - np.float64(Gr[g, b])
                if d < 0.0:
                    d = 0.0
                rmin = min(rmin, d)
                colmin[b] = min(colmin[b], d)
            rows += rmin
        cols = 0.0
        for b in range(c):
            cols += colmin[b]
        out[q] = (rows / c + cols / c) / 2
    return out


@numba.njit(cache=True, nogil=True)
def pair_minima(P, G, Pc, Pr, Gc, Gr, ii, jj):
    """Row and column minima ``(K, n)`` of the squared distances ``(px - gx)^2 + (py - gy)^2``
    of pairs ``(P[ii], G[jj])`` (``(N, n, 2)`` resampled lines), exact.

    Only the 5 x 5 blocks that can hold a row (column) minimum are visited: block ``(a, b)``
    is skipped for the rows of chunk ``a`` when ``|c_a - c_b| - r_a - r_b`` exceeds
    ``min_b' |c_a - c_b'| + r_a`` (chunk centres are points of the line), likewise for columns;
    the radii are padded for float32 rounding (``chamfer._chunks``)."""
    K = len(ii)
    n = P.shape[1]
    c = Pc.shape[1]
    rows = np.empty((K, n))
    cols = np.empty((K, n))
    D = np.empty((c, c), np.float32)
    ubr = np.empty(c, np.float32)
    ubc = np.empty(c, np.float32)
    for q in range(K):
        p, g = ii[q], jj[q]
        for a in range(c):
            ubr[a] = np.inf
        for b in range(c):
            ubc[b] = np.inf
        for a in range(c):
            for b in range(c):
                dx = Pc[p, a, 0] - Gc[g, b, 0]
                dy = Pc[p, a, 1] - Gc[g, b, 1]
                D[a, b] = np.float32(math.sqrt(dx * dx + dy * dy))
                ubr[a] = min(ubr[a], D[a, b])
                ubc[b] = min(ubc[b], D[a, b])
        for i in range(n):
            rows[q, i] = np.inf
            cols[q, i] = np.inf
        for a in range(c):
            for b in range(c):
                lb = D[a, b] - Pr[p, a] - Gr[g, b]
                need_r = lb <= ubr[a] + Pr[p, a]
                need_c = lb <= ubc[b] + Gr[g, b]
                if not (need_r or need_c):
                    continue
                for i in range(a * _CHUNK, min(a * _CHUNK + _CHUNK, n)):
                    px, py = P[p, i, 0], P[p, i, 1]
                    for j in range(b * _CHUNK, min(b * _CHUNK + _CHUNK, n)):
                        ex = px - G[g, j, 0]
                        ex = ex * ex
                        ey = py - G[g, j, 1]
                        ey = ey * ey
                        d = ex + ey
                        if need_r and d < rows[q, i]:
                            rows[q, i] = d
                        if need_c and d < cols[q, j]:
                            cols[q, j] = d
    return rows, cols


@numba.njit(cache=True, nogil=True)
def chunks(R):
    """Chunk centres ``(N, c, 2)`` (float32) and radii ``(N, c)`` (float32, padded for float32
    rounding) of resampled lines ``(N, n, 2)``: ``chamfer._chunks``'s numbers."""
    N, n = R.shape[0], R.shape[1]
    c = -(-n // _CHUNK)
    centre = np.empty((N, c, 2), np.float32)
    rad = np.empty((N, c), np.float32)
    for k in range(N):
        scale = 0.0
        for i in range(n):
            scale = max(scale, abs(R[k, i, 0]), abs(R[k, i, 1]))
        pad = 1e-5 * (1.0 + scale)
        for a in range(c):
            m = min(a * _CHUNK + _CHUNK // 2, n - 1)  # padded chunks repeat the last point
            cx, cy = R[k, m, 0], R[k, m, 1]
            r2 = 0.0
            for i in range(a * _CHUNK, min(a * _CHUNK + _CHUNK, n)):
                dx = R[k, i, 0] - cx
                dy = R[k, i, 1] - cy
                r2 = max(r2, dx * dx + dy * dy)
            if a * _CHUNK + _CHUNK > n:  # the padding points (copies of the last one)
                dx = R[k, n - 1, 0] - cx
                dy = R[k, n - 1, 1] - cy
                r2 = max(r2, dx * dx + dy * dy)
            centre[k, a, 0], centre[k, a, 1] = cx, cy
            rad[k, a] = math.sqrt(r2) + pad + 1e-6
    return centre, rad


@numba.njit(cache=True, nogil=True)
def _line_length(L, k):
    acc = 0.0
    for i in range(L.shape[1] - 1):
        dx = L[k, i + 1, 0] - L[k, i, 0]
        dy = L[k, i + 1, 1] - L[k, i, 1]
        acc += math.sqrt(dx * dx + dy * dy)
    return acc


@numba.njit(cache=True, nogil=True)
def prefilter_sure(P, G, ii, jj, mins, width, min_len, margin):
    """``chamfer._prefilter_sure`` for pairs ``(P[ii], G[jj])``: True where both lines are longer
    than ``min_len`` and an interior point of the prediction (away from its ends) is within
    ``m_i <= width - 0.1`` of the ground truth and more than ``3 m_i + margin`` from its
    endpoints. The lengths are summed in order, not pairwise as NumPy sums: a length within
    ``1e-9`` of ``min_len`` counts as too short (the test only ever says "surely")."""
    K, n = len(ii), P.shape[1]
    out = np.zeros(K, np.bool_)
    plen = np.full(P.shape[0], -1.0)
    glen = np.full(G.shape[0], -1.0)
    for q in range(K):
        p, g = ii[q], jj[q]
        if plen[p] < 0:
            plen[p] = _line_length(P, p)
        if glen[g] < 0:
            glen[g] = _line_length(G, g)
        if not (plen[p] >= min_len + 1e-9 and glen[g] >= min_len + 1e-9):
            continue
        for i in range(1, n - 1):
            m = mins[q, i]
            if not m <= width - 0.1:
                continue
            px, py = P[p, i, 0], P[p, i, 1]
            lim = 3 * m + margin
            ok = True
            for (x, y, bound) in ((G[g, 0, 0], G[g, 0, 1], lim), (G[g, n - 1, 0], G[g, n - 1, 1], lim),
                                  (P[p, 0, 0], P[p, 0, 1], margin), (P[p, n - 1, 0], P[p, n - 1, 1], margin)):
                dx = px - x
                dy = py - y
                if not math.sqrt(dx * dx + dy * dy) > bound:
                    ok = False
                    break
            if ok:
                out[q] = True
                break
    return out


@numba.njit(cache=True, nogil=True)
def match_groups(best, arg, order, group_start, n_gt, thresholds):
    """MapTR's greedy matching (``custom_tpfp_gen``) of every (frame, class) group of a chunk.

    Group ``g`` holds the predictions ``group_start[g]:group_start[g + 1]``; ``order`` lists
    each group's positions by descending score (NumPy's sort, computed by the caller);
    ``best``/``arg`` are each prediction's best score and ground truth (local index in its
    group, any value where ``best`` is ``-inf``). Returns ``tp, fp`` ``(T, D)`` float32."""
    T, D = len(thresholds), len(best)
    tp = np.zeros((T, D), np.float32)
    fp = np.zeros((T, D), np.float32)
    for g in range(len(n_gt)):
        s, e = group_start[g], group_start[g + 1]
        if e == s:
            continue
        if n_gt[g] == 0:
            fp[:, s:e] = 1
            continue
        covered = np.zeros(n_gt[g], np.bool_)
        for t in range(T):
            covered[:] = False
            lim = -thresholds[t]
            for q in range(s, e):
                i = order[q]
                if best[i] >= lim and not covered[arg[i]]:
                    covered[arg[i]] = True
                    tp[t, i] = 1
                else:
                    fp[t, i] = 1
    return tp, fp


def warm() -> None:
    """Compile (or load from numba's cache) every loop now, on tiny inputs: a benchmark calls it
    so that its timed runs measure the metric, not the one-time compilation.

    Example:
        >>> warm()
    """
    pts = np.array([[0.0, 0.0], [3.0, 0.0]])
    one = np.zeros(1, np.int64)
    two = np.full(1, 2, np.int64)
    R = resample_rows(pts, one, two, one, 100)
    raw_boxes(pts, one, two)
    c, r = chunks(R)
    pair_lower_bounds(c, r, c, r, one, one)
    pair_minima(R, R, c, r, c, r, one, one)
    prefilter_sure(R, R, one, one, np.zeros((1, 100)), 2.0, 5.0, 0.5)
    match_groups(np.zeros(1), one, one, np.array([0, 1]), np.ones(1, np.int64), np.array([0.5]))
