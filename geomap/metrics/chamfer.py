"""AP_Chamfer: MapTR's / VectorMapNet's Chamfer-distance metric, exact and fast.

The numbers equal MapTR's evaluation code: shapely's arc-length resampling to 100 points
(reproduced bit for bit by :func:`resample_polylines`), the 2 m flat/mitre buffer pre-filter,
``-(mean min + mean min) / 2`` scores, best-ground-truth-only matching, NumPy's quicksort
accumulation and VOC "area" AP in float32, as MapTR computes it.

Speed comes from never computing what cannot change a match: a pair whose lower bound on the
Chamfer distance (bounding boxes, then 5-point chunks) exceeds the largest threshold can only
be a false positive's pair, so only the remaining pairs get the exact 100 x 100 distances,
and their pre-filter is decided by a conservative geometric test (a point of one line inside
the other's buffer core) before falling back to shapely buffers.

>>> from geomap.data import MapElement, MapFrame
>>> f = MapFrame(gt=[MapElement(0, [[0.0, 0.0], [0.0, 10.0]])],
...              dt=[MapElement(0, [[0.2, 0.0], [0.2, 10.0]], score=0.8)])
>>> r = ap_chamfer([f])
>>> r["divider"], r["divider@0.5"], r["ped_crossing"], r["mAP"]
(1.0, 1.0, 0.0, 0.3333333333333333)
"""
from __future__ import annotations

import copy

import numpy as np
import shapely

from ._pool import worker_pool
from ._frames import PackedFrame, begin_evaluation, chunked, flat_side, frame_count, load_kernels, pack_frame
from .config import ChamferConfig, config_or_default

__all__ = ["ap_chamfer", "ChamferEvaluator", "resample_polylines", "chamfer_scores", "voc_ap"]

_CHUNK = 5
_MARGIN = 1e-6
# Loading the compiled loops (numba, from its cache) costs about half a second of CPU, which a
# run over fewer frames than this does not win back; the NumPy functions below compute the same
# numbers (bit for bit) and serve those runs, and any run when numba cannot be imported.
KERNEL_MIN_FRAMES = 800


def _load_kernels():
    """The compiled loops (:mod:`geomap.metrics._chamfer_kernels`), or ``None`` without numba."""
    return load_kernels("_chamfer_kernels")


# ---------------------------------------------------------------------------------------------
# resampling: GEOS LengthIndexedLine.extractPoint, vectorized and bit-exact
# ---------------------------------------------------------------------------------------------
def _searchsorted_rows(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Row-wise ``np.searchsorted(a[r], v[r], side="right")`` for rows ``a`` (N, M) and ``v``
    (N, K), each sorted (non-decreasing): one stable sort per row of ``[a[r], v[r]]``, where an
    entry of ``a`` equal to one of ``v`` sorts first, so ``v[r, j]`` lands at ``j`` + the count
    of ``a[r] <= v[r, j]``.

    Example:
        >>> _searchsorted_rows(np.array([[0.0, 1.0, 1.0, 3.0]]), np.array([[-1.0, 1.0, 2.0, 5.0]])).tolist()
        [[0, 3, 3, 4]]
    """
    n, m = a.shape
    order = np.argsort(np.concatenate([a, v], axis=1), axis=1, kind="stable")
    pos = np.empty_like(order)
    np.put_along_axis(pos, order, np.broadcast_to(np.arange(order.shape[1]), order.shape), axis=1)
    return pos[:, m:] - np.arange(v.shape[1])


def resample_polylines(points, lengths=None, num: int = 100) -> np.ndarray:
    """Resample polylines to ``num`` points evenly spaced by arc length, as shapely does.

    Bit-for-bit equal to ``[LineString(p).interpolate(d) for d in np.linspace(0, length, num)]``
    (GEOS's segment walk, fractions and NumPy's ``linspace``), for a whole batch at once.

    Args:
        points: ``(N, P, 2)`` float array (padded) or a list of ``(P_k, 2)`` arrays, each with
            at least 2 points.
        lengths: ``(N,)`` valid points per row for padded input (default: all ``P``).
        num: number of output points.

    Returns:
        ``(N, num, 2)`` float64.

    Example:
        >>> resample_polylines([np.array([[0.0, 0.0], [3.0, 0.0]])], num=4)[0].tolist()
        [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]
    """
    if isinstance(points, (list, tuple)):
        lens = np.array([len(p) for p in points], np.int64)
        n = len(points)
        width = int(lens.max()) if n else 2
        arr = np.zeros((n, width, 2), np.float64)
        for k, p in enumerate(points):
            arr[k, :len(p)] = p
        points, lengths = arr, lens
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 3 or points.shape[-1] != 2:
        raise ValueError(f"points: expected shape (N, P, 2), got shape {points.shape}")
    n, p = points.shape[:2]
    lengths = np.full(n, p, np.int64) if lengths is None else np.asarray(lengths, np.int64)
    if lengths.shape != (n,):
        raise ValueError(f"lengths: expected shape ({n},), got shape {lengths.shape}")
    if n == 0:
        return np.zeros((0, num, 2))
    if lengths.min() < 2 or lengths.max() > p:
        raise ValueError(f"lengths: expected values in [2, {p}], got values in [{lengths.min()}, {lengths.max()}]")
    d = points[:, 1:] - points[:, :-1]
    seg = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])  # GEOS Coordinate::distance
    valid = np.arange(p - 1)[None, :] < (lengths - 1)[:, None]
    seg = np.where(valid, seg, 0.0)
    cum = np.cumsum(seg, axis=1)  # sequential, as GEOS's running totalLength
    total = cum[np.arange(n), lengths - 2]
    # np.linspace(0, total, num) per row (scalar semantics, zero-length lines included)
    step = total / (num - 1)
    dist = np.arange(num, dtype=np.float64)[None, :] * step[:, None]
    dist[:, -1] = total
    # first segment whose cumulative length exceeds the distance (strict, as GEOS)
    k = _searchsorted_rows(cum, dist)
    rows = np.arange(n)[:, None]
    nseg = (lengths - 1)[:, None]
    kc = np.minimum(k, nseg - 1)
    sbase = rows * (p - 1)
    cum_f, seg_f = cum.ravel(), seg.ravel()
    before = np.take(cum_f, sbase + np.maximum(kc - 1, 0))
    before[kc == 0] = 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = (dist - before) / np.take(seg_f, sbase + kc)
    # GEOS: frac <= 0 -> segment start, frac >= 1 -> segment end, past the end -> last point,
    # distance <= 0 -> first point. Express all as (index, fraction 0) so one gather serves.
    idx = kc
    hi = frac >= 1
    idx[hi] += 1
    past = k >= nseg
    idx = np.where(past, nseg, idx)
    start = ~(dist > 0)
    idx[start] = 0
    frac[hi | past | start | ~(frac > 0)] = 0.0
    base = rows * p + idx
    nxt = np.minimum(base + 1, rows * p + p - 1)
    out = np.empty((n, num, 2))
    for c in (0, 1):
        flat = np.ascontiguousarray(points[..., c]).ravel()
        p0 = np.take(flat, base)
        out[..., c] = (np.take(flat, nxt) - p0) * frac + p0
    return out


# ---------------------------------------------------------------------------------------------
# pair scores
# ---------------------------------------------------------------------------------------------
def _chamfer_exact(P, G, out_score, out_mins=None):
    """Exact ``-(mean_j min_i + mean_i min_j) / 2`` for pairs ``(K, n, 2)``, as scipy cdist + NumPy."""
    K, n = P.shape[:2]
    B = 8
    dx = np.empty((B, n, G.shape[1]))
    dy = np.empty_like(dx)
    for s in range(0, K, B):
        e = min(s + B, K)
        a, b = dx[:e - s], dy[:e - s]
        np.subtract(P[s:e, :, None, 0], G[s:e, None, :, 0], out=a)
        np.multiply(a, a, out=a)
        np.subtract(P[s:e, :, None, 1], G[s:e, None, :, 1], out=b)
        np.multiply(b, b, out=b)
        np.add(a, b, out=a)
        ab = np.sqrt(a.min(-1))  # (k, n): each pred point to the gt
        ba = np.sqrt(a.min(-2))  # (k, m): each gt point to the pred
        out_score[s:e] = -(ba.mean(-1) + ab.mean(-1)) / 2
        if out_mins is not None:
            out_mins[s:e] = ab


def _buffers(lines, width):
    return shapely.buffer(shapely.linestrings(lines), width, cap_style="flat", join_style="mitre")


def chamfer_scores(pred, gt, buffer: float = 2.0) -> np.ndarray:
    """MapTR's full score matrix: ``-chamfer`` for pairs whose buffered lines intersect, else -100.

    Slow and exact (shapely buffers for every instance); the metric itself avoids it.

    Args:
        pred: ``(D, n, 2)`` resampled predictions (metres).
        gt: ``(G, n, 2)`` resampled ground truths.
        buffer: buffer half width (2.0 m).

    Returns:
        ``(D, G)`` float64 scores.

    Example:
        >>> line = resample_polylines([np.array([[0.0, 0.0], [0.0, 5.0]])])
        >>> chamfer_scores(line + [0.5, 0.0], line).round(6).tolist()
        [[-0.5]]
    """
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    out = np.full((len(pred), len(gt)), -100.0)
    if len(pred) == 0 or len(gt) == 0:
        return out
    pb, gb = _buffers(pred, buffer), _buffers(gt, buffer)
    inter = shapely.intersects(pb[:, None], gb[None, :])
    ii, jj = np.nonzero(inter)
    sc = np.empty(len(ii))
    _chamfer_exact(pred[ii], gt[jj], sc)
    out[ii, jj] = sc
    return out


def _chunks(R, kern=None):
    """Chunk centres ``(N, c, 2)`` (float32) and radii ``(N, c)`` of resampled lines ``(N, n, 2)``
    (``kern``: the compiled loops, or ``None`` for NumPy)."""
    if kern is not None:
        return kern.chunks(np.ascontiguousarray(R, np.float64))
    N, n = R.shape[:2]
    c = -(-n // _CHUNK)
    pad = c * _CHUNK - n
    Rp = np.concatenate([R, np.repeat(R[:, -1:], pad, axis=1)], axis=1) if pad else R
    Rc = Rp.reshape(N, c, _CHUNK, 2)
    centre = Rc[:, :, _CHUNK // 2]
    dx = Rc[..., 0] - centre[:, :, None, 0]
    dy = Rc[..., 1] - centre[:, :, None, 1]
    rad = np.sqrt((dx * dx + dy * dy).max(-1))
    # bounds are computed in float32: pad the radii by far more than float32 rounding
    scale = np.abs(R).max(axis=(1, 2)) if N else np.zeros(0)
    return centre.astype(np.float32), (rad + 1e-5 * (1.0 + scale)[:, None] + 1e-6).astype(np.float32)


def _lower_bounds(Pc, Pr, Gc, Gr):
    """Lower bound of the Chamfer distance from chunk centres/radii, pairs ``(K, c, 2)``."""
    dx = Pc[:, :, None, 0] - Gc[:, None, :, 0]
    dy = Pc[:, :, None, 1] - Gc[:, None, :, 1]
    dx *= dx
    dy *= dy
    dx += dy
    d = np.sqrt(dx, out=dx)
    d -= Pr[:, :, None]
    d -= Gr[:, None, :]
    np.maximum(d, 0, out=d)
    return (d.min(-1).mean(-1, dtype=np.float64) + d.min(-2).mean(-1, dtype=np.float64)) / 2


def _chamfer_blocked(P, G, Pc, Pr, Gc, Gr, out_score, out_mins):
    """Exact scores of pairs ``(K, n, 2)`` (``n`` a multiple of the chunk size), computing only
    the 5 x 5 blocks of the distance matrix that can hold a row or column minimum.

    Block (a, b) can be skipped for the rows of chunk a when its lower bound
    ``|c_a - c_b| - r_a - r_b`` exceeds the upper bound ``min_b' |c_a - c_b'| + r_a`` of every row
    minimum of chunk a (centres are actual points); likewise for columns. The kept distances are
    computed exactly as :func:`_chamfer_exact` does, so the minima (and the scores) are bit-equal."""
    K, n = P.shape[:2]
    c = n // _CHUNK
    need = _needed_blocks(Pc, Pr, Gc, Gr)
    k, a, b = np.nonzero(need)  # blocks in (k, a, b) order
    rmin, cmin = _block_minima(P.reshape(K * c, _CHUNK, 2), G.reshape(K * c, _CHUNK, 2), k * c + a, k * c + b)
    # rows: every (k, a) has a block (its nearest chunk), and the blocks come sorted by (k, a)
    grp = k * c + a
    starts = np.flatnonzero(np.r_[True, grp[1:] != grp[:-1]])
    rows = np.minimum.reduceat(rmin, starts, axis=1).T.reshape(K, n)
    # columns: the same blocks in (k, b, a) order (every (k, b) has a block too)
    index = np.empty(need.shape, np.int64)
    index[k, a, b] = np.arange(len(k))
    order = index.transpose(0, 2, 1)[need.transpose(0, 2, 1)]
    grp2 = (k * c + b)[order]
    starts2 = np.flatnonzero(np.r_[True, grp2[1:] != grp2[:-1]])
    cols = np.minimum.reduceat(cmin[:, order], starts2, axis=1).T.reshape(K, n)
    ab = np.sqrt(rows)
    ba = np.sqrt(cols)
    out_score[:] = -(ba.mean(-1) + ab.mean(-1)) / 2
    out_mins[:] = ab


def _needed_blocks(Pc, Pr, Gc, Gr):
    """``(K, c, c)`` bool: the blocks that can hold a row or a column minimum (see above)."""
    dx = Pc[:, :, None, 0] - Gc[:, None, :, 0]
    dy = Pc[:, :, None, 1] - Gc[:, None, :, 1]
    D = np.sqrt(dx * dx + dy * dy)  # (K, c, c) float32
    lb = D - Pr[:, :, None] - Gr[:, None, :]
    ub_rows = D.min(2) + Pr  # (K, c)
    ub_cols = D.min(1) + Gr  # (K, c)
    return (lb <= ub_rows[:, :, None]) | (lb <= ub_cols[:, None, :])


def _block_minima(Pch, Gch, pi, gj):
    """Row and column minima ``(5, nb)`` of the squared distances of blocks ``(Pch[pi], Gch[gj])``.

    The 25 point pairs of a block are 25 operations over all blocks at once (long loops for
    NumPy), each the dense kernel's arithmetic ``(px - gx)^2 + (py - gy)^2``."""
    px, py = Pch[pi, :, 0].T.copy(), Pch[pi, :, 1].T.copy()  # (5, nb)
    gx, gy = Gch[gj, :, 0].T.copy(), Gch[gj, :, 1].T.copy()
    rmin = np.empty_like(px)
    cmin = np.empty_like(px)
    e, f = np.empty(px.shape[1]), np.empty(px.shape[1])
    for i in range(_CHUNK):
        for j in range(_CHUNK):
            np.subtract(px[i], gx[j], out=e)
            np.multiply(e, e, out=e)
            np.subtract(py[i], gy[j], out=f)
            np.multiply(f, f, out=f)
            np.add(e, f, out=e)
            if j == 0:
                rmin[i] = e
            else:
                np.minimum(rmin[i], e, out=rmin[i])
            if i == 0:
                cmin[j] = e
            else:
                np.minimum(cmin[j], e, out=cmin[j])
    return rmin, cmin


def _line_lengths(L):
    """``(N,)`` polyline lengths of lines ``(N, n, 2)``."""
    dx = L[:, 1:, 0] - L[:, :-1, 0]
    dy = L[:, 1:, 1] - L[:, :-1, 1]
    return np.sqrt(dx * dx + dy * dy).sum(-1)


def _prefilter_sure(P, G, ii, jj, mins, width, min_len=5.0, margin=0.5, kern=None):
    """Conservative test that the width-buffers of ``P[ii]`` and ``G[jj]`` intersect (True = surely).

    A point ``p_i`` (interior vertex of P, away from its ends) lies within ``m_i`` of a vertex of
    G whose distance to G's endpoints exceeds ``2 m_i + margin``: its nearest point on G is not
    an endpoint, so with ``m_i <= width - 0.1`` it is inside G's flat-capped buffer; it is on P,
    so inside P's buffer. ``mins`` ``(K, n)``: each point of ``P[ii]``'s distance to ``G[jj]``."""
    n = P.shape[1]
    if kern is not None:
        return kern.prefilter_sure(P, G, ii, jj, mins, float(width), float(min_len), float(margin))
    pu, pinv = np.unique(ii, return_inverse=True)
    gu, ginv = np.unique(jj, return_inverse=True)
    long_enough = (_line_lengths(P[pu]) >= min_len)[pinv] & (_line_lengths(G[gu]) >= min_len)[ginv]

    def dist(a, b):
        dx = a[..., 0] - b[..., 0]
        dy = a[..., 1] - b[..., 1]
        return np.sqrt(dx * dx + dy * dy)

    P, G = P[ii], G[jj]
    Pi = P[:, 1:n - 1]
    m = mins[:, 1:n - 1]
    ok = m <= width - 0.1
    ok &= dist(Pi, G[:, :1]) > 3 * m + margin
    ok &= dist(Pi, G[:, -1:]) > 3 * m + margin
    ok &= dist(Pi, P[:, :1]) > margin
    ok &= dist(Pi, P[:, -1:]) > margin
    return ok.any(-1) & long_enough


# ---------------------------------------------------------------------------------------------
# per frame
# ---------------------------------------------------------------------------------------------
class _Compiled:
    def __init__(self, cfg: ChamferConfig):
        self.cfg = cfg
        self.class_ids = cfg.classes.ids
        self.tmax = max(cfg.thresholds)
        self.dense = self.tmax >= 100  # pruning needs unscored pairs (-100) to lose
        self.use_kernels = None  # compiled loops: None = decided by the run's size (ap_chamfer)
        ids = np.asarray(self.class_ids, np.int64)
        self._sorted = np.argsort(ids, kind="stable")
        self._ids_sorted = ids[self._sorted]

    def position(self, cls: np.ndarray) -> np.ndarray:
        """The positions in the class table of class ids ``cls`` (all of them in the table)."""
        return self._sorted[np.searchsorted(self._ids_sorted, cls)]


class _Instances:
    """The instances of one side (ground truth or predictions) of a chunk of frames: instance
    ``k`` (frame ``frame[k]``, class position ``cls[k]`` in the class table) owns the points
    ``pts[start[k]:start[k] + length[k]]``."""

    def __init__(self, pts, cls, start, length, frame, score, resample, kern):
        self.pts, self.cls, self.start, self.length = pts, cls, start, length
        self.frame, self.score, self.resample, self.kern = frame, score, resample, kern

    def __len__(self):
        return len(self.start)

    def boxes(self) -> np.ndarray:
        """``(N, 4)`` boxes ``(xmin, ymin, xmax, ymax)`` of the raw points (the resampled points
        lie on the polyline, so inside these boxes)."""
        if self.kern is not None:
            return self.kern.raw_boxes(self.pts, self.start, self.length)
        if not len(self):
            return np.zeros((0, 4))
        # reduce over [start, end) and discard the gaps [end, next start); one sentinel row keeps
        # the last end a valid index
        idx = np.stack([self.start, self.start + self.length], 1).ravel()
        x = np.concatenate([self.pts, self.pts[:1]])
        return np.concatenate([np.minimum.reduceat(x, idx, axis=0)[::2], np.maximum.reduceat(x, idx, axis=0)[::2]], 1)

    def resampled(self, needed, n: int) -> np.ndarray:
        """``(N, n, 2)`` resampled points of the instances ``needed`` (other rows stay zero);
        instances with ``resample`` False keep their ``n`` raw points."""
        out = np.zeros((len(self), n, 2))
        needed = np.asarray(needed, np.int64)
        todo, raw = needed[self.resample[needed]], needed[~self.resample[needed]]
        if len(todo):
            if self.kern is not None:
                out[todo] = self.kern.resample_rows(self.pts, self.start, self.length, todo, n)
            else:
                out[todo] = resample_polylines([self.points(k) for k in todo.tolist()], num=n)
        for k in raw.tolist():
            out[k] = self.points(k)
        return out

    def points(self, k: int) -> np.ndarray:
        return self.pts[self.start[k]:self.start[k] + self.length[k]]


def _short_gt_error(f, k):
    return ValueError(f"{f.where}, gt[{k}], field 'pts': a ground truth needs at least 2 points for AP_Chamfer, "
                      f"got {int(f.gt_off[k + 1] - f.gt_off[k])} (MapTR's evaluator crashes on it; "
                      f"ChamferConfig(skip_short_gt=True) skips such instances)")


def _collect_chunk(frames, comp, kern=None):
    """The chunk's ground truths and predictions as two :class:`_Instances`. Predictions with
    fewer than 2 points are dropped (MapTR's evaluator skips them); so are such ground truths
    with ``skip_short_gt`` (otherwise they are an error)."""
    cfg = comp.cfg
    sides = []
    for key in ("gt", "dt"):
        side = flat_side(frames, key)
        keep = side.length >= 2
        if key == "gt" and not keep.all() and not cfg.skip_short_gt:
            first = int(np.flatnonzero(~keep)[0])
            fi = int(side.frame[first])
            raise _short_gt_error(frames[fi], first - int(np.searchsorted(side.frame, fi)))
        length = side.length[keep]
        resample = np.ones(len(length), bool)
        if key == "dt" and cfg.resample_exact_length:
            resample = length != cfg.num_samples
        sides.append(_Instances(np.ascontiguousarray(side.pts, np.float64), comp.position(side.cls[keep]),
                                side.start[keep], length, side.frame[keep],
                                side.score[keep] if side.score is not None else None, resample, kern))
    return sides


def _pair_scores(P, G, Pc, Pr, Gc, Gr, ii, jj, kern=None):
    """Exact scores ``(K,)`` and each prediction point's distance to the ground truth ``(K, n)``
    of pairs ``(P[ii], G[jj])``, from the blocks that can hold a minimum."""
    K, n = len(ii), P.shape[1]
    if kern is not None:
        rows, cols = kern.pair_minima(P, G, Pc, Pr, Gc, Gr, ii, jj)
        ab, ba = np.sqrt(rows), np.sqrt(cols)
        return -(ba.mean(-1) + ab.mean(-1)) / 2, ab
    sc, mins = np.empty(K), np.empty((K, n))
    if n % _CHUNK:
        _chamfer_exact(P[ii], G[jj], sc, mins)
        return sc, mins
    for s in range(0, K, 256):
        e = s + 256
        _chamfer_blocked(P[ii[s:e]], G[jj[s:e]], Pc[ii[s:e]], Pr[ii[s:e]], Gc[jj[s:e]], Gr[jj[s:e]], sc[s:e], mins[s:e])
    return sc, mins


def _best_matches(P, Gt, ii, jj, comp, kern=None):
    """For candidate pairs (ii, jj) of same-frame same-class instances (already pruned by their
    bounding boxes): the best score and its ground truth per prediction (``-inf`` / -1 where no
    pair can match at the largest threshold)."""
    cfg = comp.cfg
    best = np.full(len(P), -np.inf)
    arg = np.full(len(P), -1, np.int64)
    if len(ii) == 0:
        return best, arg
    # 1) (bounding boxes: done by the caller on the raw points)
    # 2) chunk bounds (instances involved only)
    pu, pinv = np.unique(ii, return_inverse=True)
    gu, ginv = np.unique(jj, return_inverse=True)
    Pu, Gu = P[pu], Gt[gu]
    Pc, Pr = _chunks(Pu, kern)
    Gc, Gr = _chunks(Gu, kern)
    if kern is not None:
        lb = kern.pair_lower_bounds(Pc, Pr, Gc, Gr, pinv, ginv)
    else:
        lb = np.empty(len(ii))
        for s in range(0, len(ii), 512):
            e = s + 512
            lb[s:e] = _lower_bounds(Pc[pinv[s:e]], Pr[pinv[s:e]], Gc[ginv[s:e]], Gr[ginv[s:e]])
    keep = lb <= comp.tmax + 1e-4
    ii, jj, pinv, ginv = ii[keep], jj[keep], pinv[keep], ginv[keep]
    if len(ii) == 0:
        return best, arg
    # 3) exact scores of the remaining pairs (only the blocks that can hold a minimum)
    sc, mins = _pair_scores(Pu, Gu, Pc, Pr, Gc, Gr, pinv, ginv, kern)
    cand = sc >= -comp.tmax
    ii, jj, sc, mins = ii[cand], jj[cand], sc[cand], mins[cand]
    if len(ii) == 0:
        return best, arg
    # 4) the buffer pre-filter: a surely-true test, shapely buffers for the rest
    sure = _prefilter_sure(P, Gt, ii, jj, mins, cfg.buffer, kern=kern)
    if not sure.all():
        rest = np.flatnonzero(~sure)
        pu, gu = np.unique(ii[rest]), np.unique(jj[rest])
        pb = dict(zip(pu.tolist(), _buffers(P[pu], cfg.buffer)))
        gb = dict(zip(gu.tolist(), _buffers(Gt[gu], cfg.buffer)))
        sure[rest] = shapely.intersects(np.array([pb[i] for i in ii[rest].tolist()]),
                                        np.array([gb[j] for j in jj[rest].tolist()]))
    ii, jj, sc = ii[sure], jj[sure], sc[sure]
    # best ground truth per prediction: highest score, first ground truth on ties (numpy argmax)
    order = np.lexsort((jj, -sc, ii))
    ii, jj, sc = ii[order], jj[order], sc[order]
    first = np.ones(len(ii), bool)
    first[1:] = ii[1:] != ii[:-1]
    best[ii[first]] = sc[first]
    arg[ii[first]] = jj[first]
    return best, arg


def _match_group(scores, best, arg, n_gt, thresholds):
    """MapTR's custom_tpfp_gen for one frame and class, from the best pair of each prediction."""
    T, D = len(thresholds), len(scores)
    tp = np.zeros((T, D), np.float32)
    fp = np.zeros((T, D), np.float32)
    if n_gt == 0:
        fp[...] = 1
        return tp, fp
    if D == 0:
        return tp, fp
    sort_inds = np.argsort(-scores).tolist()  # MapTR's default (quicksort) sort
    best_l, arg_l = best.tolist(), arg.tolist()
    for t_i, thr in enumerate(thresholds):
        covered = [False] * n_gt
        lim = -thr
        tpr, fpr = tp[t_i], fp[t_i]
        for i in sort_inds:
            if best_l[i] >= lim and not covered[arg_l[i]]:
                covered[arg_l[i]] = True
                tpr[i] = 1
            else:
                fpr[i] = 1
    return tp, fp


def _match_chunk(kern, n_frames, cids, d_by_key, d_count, g_count, d_score, best, arg, g_local, cfg):
    """The per-frame results of :func:`_evaluate_chunk` from the compiled matching of all its
    (frame, class) groups at once (the same numbers as :func:`_match_group` per group)."""
    C = len(cids)
    scores = d_score[d_by_key]
    ai = arg[d_by_key]
    local = np.zeros(len(ai), np.int64)  # unmatched: 0 (its best score is -inf)
    local[ai >= 0] = g_local[ai[ai >= 0]]
    start = np.zeros(len(d_count) + 1, np.int64)
    np.cumsum(d_count, out=start[1:])
    order = np.arange(len(scores))
    for key in np.flatnonzero(d_count > 1).tolist():  # MapTR's sort of each group (quicksort)
        s, e = start[key], start[key + 1]
        order[s:e] = s + np.argsort(-scores[s:e])
    tp, fp = kern.match_groups(best[d_by_key], local, order, start, g_count,
                               np.asarray(cfg.thresholds, np.float64))
    starts, ng = start.tolist(), g_count.tolist()
    out = []
    for fi in range(n_frames):
        res = {}
        for ci, cid in enumerate(cids):
            key = fi * C + ci
            s, e = starts[key], starts[key + 1]
            res[cid] = (ng[key], scores[s:e], tp[:, s:e], fp[:, s:e])
        out.append(res)
    return out


def _evaluate_chunk(args):
    frames, comp = args
    cfg = comp.cfg
    cids = comp.class_ids
    C = len(cids)
    kern = _load_kernels() if comp.use_kernels is not False else None
    gts, dts = _collect_chunk(frames, comp, kern)
    n = cfg.num_samples
    d_key = dts.frame * C + dts.cls
    g_key = gts.frame * C + gts.cls
    nkeys = len(frames) * C
    d_score = dts.score
    # all same-frame same-class pairs
    g_order = np.argsort(g_key, kind="stable")
    g_count = np.bincount(g_key, minlength=nkeys)
    g_start = np.concatenate([[0], np.cumsum(g_count)[:-1]])
    g_local = np.empty(len(g_key), np.int64)
    g_local[g_order] = np.arange(len(g_key)) - g_start[g_key[g_order]]
    if comp.dense:
        P = dts.resampled(np.arange(len(dts)), n)
        Gt = gts.resampled(np.arange(len(gts)), n)
        best = np.full(len(P), -np.inf)
        arg = np.full(len(P), -1, np.int64)
    else:
        cnt = g_count[d_key] if len(d_key) else np.zeros(0, np.int64)
        ii = np.repeat(np.arange(len(d_key)), cnt)
        within = np.arange(len(ii)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        jj = g_order[g_start[d_key[ii]] + within] if len(ii) else np.zeros(0, np.int64)
        if len(ii):
            # chamfer >= distance between the boxes of the raw points: most pairs end here,
            # before anything is resampled
            db, gb = dts.boxes(), gts.boxes()
            gap = np.maximum(np.maximum(gb[jj, :2] - db[ii, 2:], db[ii, :2] - gb[jj, 2:]), 0.0)
            keep = np.sqrt(gap[:, 0] * gap[:, 0] + gap[:, 1] * gap[:, 1]) <= comp.tmax + _MARGIN
            ii, jj = ii[keep], jj[keep]
        P = dts.resampled(np.unique(ii), n)
        Gt = gts.resampled(np.unique(jj), n)
        best, arg = _best_matches(P, Gt, ii, jj, comp, kern)
    d_by_key = np.argsort(d_key, kind="stable")
    d_count = np.bincount(d_key, minlength=nkeys)
    if kern is not None and not comp.dense:
        return _match_chunk(kern, len(frames), cids, d_by_key, d_count, g_count, d_score, best, arg, g_local, cfg)
    d_start = np.concatenate([[0], np.cumsum(d_count)[:-1]])
    out = []
    for fi in range(len(frames)):
        res = {}
        for ci, cid in enumerate(cids):
            key = fi * C + ci
            di = d_by_key[d_start[key]:d_start[key] + d_count[key]]
            ng = int(g_count[key])
            scores = d_score[di]
            if comp.dense and len(di) and ng:
                gi = g_order[g_start[key]:g_start[key] + ng]
                mat = chamfer_scores(P[di], Gt[gi], cfg.buffer)
                b, a = mat.max(1), mat.argmax(1)
            else:
                b, ai = best[di], arg[di]
                a = np.zeros(len(di), np.int64)  # unmatched: 0 (no ground truth in the chunk is valid)
                a[ai >= 0] = g_local[ai[ai >= 0]]
            tp, fp = _match_group(scores, b, a, ng, cfg.thresholds)
            res[cid] = (ng, scores, tp, fp)
        out.append(res)
    return out


def voc_ap(recalls: np.ndarray, precisions: np.ndarray) -> np.float32:
    """VOC "area" AP as MapTR computes it (float32 arithmetic, float32 result).

    Args:
        recalls: ``(N,)`` float32 recall values (non-decreasing).
        precisions: ``(N,)`` float32 precision values.

    Returns:
        The AP as ``numpy.float32``.

    Example:
        >>> float(voc_ap(np.array([0.5, 1.0], np.float32), np.array([1.0, 0.5], np.float32)))
        0.75
    """
    recalls = recalls[None]
    precisions = precisions[None]
    zeros = np.zeros((1, 1), dtype=recalls.dtype)
    ones = np.ones((1, 1), dtype=recalls.dtype)
    mrec = np.hstack((zeros, recalls, ones))
    mpre = np.hstack((zeros, precisions, zeros))
    mpre = np.maximum.accumulate(mpre[:, ::-1], axis=1)[:, ::-1]
    ap = np.zeros(1, dtype=np.float32)
    ind = np.where(mrec[0, 1:] != mrec[0, :-1])[0]
    ap[0] = np.sum((mrec[0, ind + 1] - mrec[0, ind]) * mpre[0, ind + 1])
    return ap[0]


class ChamferEvaluator:
    """Streaming AP_Chamfer: :meth:`add_chunk` of packed frames, then :meth:`result`.

    Args:
        config: the :class:`ChamferConfig`.
        kernels: use the compiled loops (numba); ``None`` (default): :func:`ap_chamfer` decides
            by the number of frames (``KERNEL_MIN_FRAMES``), :meth:`add_frames` uses them. The
            numbers are the same either way.

    Example:
        >>> ev = ChamferEvaluator()
        >>> ev.add_frames([{"gt": [{"class": 2, "pts": [[0, 0], [0, 9]]}], "dt": []}])
        >>> ev.result()["boundary"]
        0.0
    """

    def __init__(self, config: ChamferConfig | None = None, kernels: bool | None = None):
        self.config = config = config_or_default(config, ChamferConfig)
        if kernels is not None and not isinstance(kernels, bool):
            raise TypeError(f"kernels: expected None, True or False, got {kernels!r}")
        self._comp = _Compiled(config)
        self._comp.use_kernels = kernels
        self._parts = {cid: [] for cid in config.classes.ids}
        self._count = 0

    def add_frames(self, frames) -> None:
        """Evaluate and add frames in this process.

        Args:
            frames: a list of ``MapFrame``, toolkit dicts or ``PackedFrame`` (in order).
        """
        packed = [f if isinstance(f, PackedFrame) else pack_frame(f, self._count + i, self.config.classes)
                  for i, f in enumerate(frames)]
        self.add_results(_evaluate_chunk((packed, self._comp)))

    def add_results(self, results) -> None:
        """Add per-frame results (the output of the chunk workers), in frame order.

        Args:
            results: list of ``{class_id: (n_gt, scores, tp, fp)}``, one per frame.
        """
        for res in results:
            for cid, part in res.items():
                self._parts[cid].append(part)
            self._count += 1

    def _class_ap(self, cid):
        parts = self._parts[cid]
        T = len(self.config.thresholds)
        num_gts = sum(p[0] for p in parts)
        scores = np.hstack([p[1] for p in parts]) if parts else np.zeros(0)
        sort_inds = np.argsort(-scores)  # MapTR: default (quicksort), ties not stable
        aps, curves = [], []
        eps = np.finfo(np.float32).eps
        for t in range(T):
            tp = np.hstack([p[2][t] for p in parts])[sort_inds] if parts else np.zeros(0, np.float32)
            fp = np.hstack([p[3][t] for p in parts])[sort_inds] if parts else np.zeros(0, np.float32)
            tp = np.cumsum(tp, axis=0)
            fp = np.cumsum(fp, axis=0)
            recalls = tp / np.maximum(num_gts, eps)
            precisions = tp / np.maximum((tp + fp), eps)
            aps.append(voc_ap(recalls, precisions))
            curves.append((recalls, precisions))
        return aps, curves, num_gts

    def curves(self) -> dict:
        """Precision-recall curves of the accumulated frames.

        Returns:
            ``{class_name: [(recall (N,), precision (N,), threshold), ...]}``, one entry per
            threshold, for classes with ground truth.
        """
        out = {}
        for cid in self.config.classes.ids:
            _, cv, n = self._class_ap(cid)
            if n:
                out[self.config.classes.name(cid)] = [(r, p, t) for (r, p), t in zip(cv, self.config.thresholds)]
        return out

    def result(self) -> dict:
        """Accumulate the added frames with MapTR's arithmetic.

        Returns:
            ``{"divider": ap, ..., "divider@0.5": ap, ..., "mAP": m}`` (see :func:`ap_chamfer`).
        """
        ids = self.config.classes.ids
        thr = self.config.thresholds
        cls_aps = np.zeros((len(thr), len(ids)))
        for j, cid in enumerate(ids):
            aps, _, _ = self._class_ap(cid)
            for i in range(len(thr)):
                cls_aps[i, j] = aps[i]
        res = {}
        mean = cls_aps.mean(0)
        for j, cid in enumerate(ids):
            res[self.config.classes.name(cid)] = float(mean[j])
        for j, cid in enumerate(ids):
            for i, t in enumerate(thr):
                res[f"{self.config.classes.name(cid)}@{t}"] = float(cls_aps[i, j])
        res["mAP"] = float(mean.mean())
        return res


def ap_chamfer(frames, config: ChamferConfig | None = None, *, progress: bool = False, workers: int = 1,
               evaluator: ChamferEvaluator | None = None) -> dict:
    """AP_Chamfer over an iterable of frames (MapTR's protocol and numbers).

    Args:
        frames: iterable of :class:`~geomap.data.MapFrame` or toolkit dicts, streamed.
        config: :class:`ChamferConfig` (default: MapTR's nuScenes settings).
        progress: show a tqdm progress bar.
        workers: processes over frames (1 = in this process).
        evaluator: optional :class:`ChamferEvaluator` to fill (e.g. for PR curves).

    Returns:
        ``{"divider": ap, "ped_crossing": ap, "boundary": ap, "divider@0.5": ap, ..., "mAP": m}``:
        per-class AP averaged over the thresholds, per-threshold APs, and their mean over all
        classes (a class without ground truth counts as 0, as in MapTR).

    Raises:
        ValueError: no frames (as :func:`~geomap.metrics.ap_raster`), or a malformed frame.

    Example:
        >>> ap_chamfer([{"gt": [], "dt": []}])["mAP"]
        0.0
    """
    ev = evaluator if evaluator is not None else ChamferEvaluator(config)
    comp = ev._comp
    if comp.use_kernels is None:  # small runs: NumPy (loading the compiled loops would cost more)
        n = frame_count(frames)
        comp = copy.copy(comp)
        comp.use_kernels = n is None or n >= KERNEL_MIN_FRAMES
    packed, bar = begin_evaluation(frames, ev.config.classes, workers, progress, "AP_Chamfer")
    n = 0
    try:
        jobs = ((chunk, comp) for chunk in chunked(packed, 32))
        if workers == 1:
            for job in jobs:
                r = _evaluate_chunk(job)
                ev.add_results(r)
                bar.update(len(r))
                n += len(r)
        else:
            with worker_pool(workers, preload=("geomap.metrics.chamfer",)) as pool:
                for r in pool.imap(_evaluate_chunk, jobs):
                    ev.add_results(r)
                    bar.update(len(r))
                    n += len(r)
    finally:
        bar.close()
    if n == 0:
        raise ValueError("frames: expected at least one frame, got none (AP of no frames is undefined)")
    return ev.result()
