"""Soft (differentiable) rasterizers: the MapVR paper's Eq. 3 and 4, exact and sparse.

Conventions (see :mod:`geomap.render.canvas`): points are in continuous pixel units,
``x`` = column, ``y`` = row; pixel ``(i, j)`` is sampled at its centre ``(j + 0.5, i + 0.5)``.

- Line: ``R = exp(-D / tau)``.
- Polygon: ``R = sigmoid(C * D / tau)``; the ring is closed from the last point to the first,
  ``C = +1`` inside and ``-1`` outside by the even-odd rule.
- ``D`` is the distance from the pixel centre to the nearest segment: squared (px^2) when
  ``squared=True`` (the public MapVR kernel, tau 2 for lines and 4 for polygons), Euclidean
  (px) otherwise.

How it is fast: an element only reaches the pixels where ``D <= 28 * tau`` (beyond that a line
is below ``exp(-28) = 6.9e-13`` and a polygon is within ``6.9e-13`` of 0 or 1, and is written
as exactly 0 or the even-odd parity). Each segment enumerates the (row, column interval) pairs
of its region (slab and end cap, see :func:`_row_interval`), candidates ``(element, pixel, segment)`` are evaluated in one vectorized pass,
the nearest segment per ``(element, pixel)`` is found with a ``scatter_reduce`` minimum, and a
custom :class:`torch.autograd.Function` saves per band pixel only its key, its nearest segment
and three numbers; backward is a gather and two ``index_add``. Even-odd parity is computed
by scanline crossings (one scatter and a cumulative sum), which needs no gradient.
Without gradients (e.g. the Hungarian matching cost) only the minimum ``D`` per pixel is
needed: it is reduced directly into the output when the ink is dense (then mapped to values in
place), else into the compact buffer, and no nearest-segment geometry is recomputed.

Degenerate cases:

- ``lengths[k] == 0``: the element renders all zeros (line and polygon) and gets no gradient.
- one point: a line is a dot ``exp(-|p - x|^2 / tau)``; a polygon has nothing inside, a soft
  edge ``sigmoid(-D / tau)`` around the point (0.5 on it).
- repeated points / zero-length segments: defined (no NaN, no inf); a zero-length segment is a
  point and its gradient goes to its first endpoint.
- a polygon with fewer than 3 distinct points or zero signed area (shoelace, exactly 0):
  nothing is inside (``C = -1`` everywhere), still a soft edge around its segments.
- self-intersecting rings: even-odd rule (a crossing is counted when
  ``(a_y > y) != (b_y > y)`` and the crossing abscissa is left of the pixel centre).
- points far off the canvas, up to the largest finite value: a segment that leaves a box around
  the canvas (wider than the reach) is first clipped to it exactly (float64; exact rationals
  beyond ``2^32`` px), so the working dtype only sees coordinates near the canvas; its endpoints
  get the gradient of the original segment, and polygon crossings are counted on exact pieces.

Subgradients: where two segments are exactly equally near, the one with the smaller index
(segment ``k`` joins points ``k`` and ``k + 1``; the polygon's closing segment has index
``L - 1``) gets the gradient (where the tie is at a vertex the two segments share, both give
the same gradient). With ``squared=False`` the gradient at ``D = 0`` is 0.

Backends (the ``backend`` argument of every renderer): ``"auto"`` (default): the fused CPU
kernel for CPU tensors where numba imports (the Triton kernel for CUDA tensors where triton
imports) and every point lies within the canvas widened by its size and the reach, else the
torch path (which clips far-off segments exactly); ``"torch"``:
always the torch path; ``"kernel"``: the fused kernel (CPU tensors only; it does not clip, so
its float64 arithmetic rounds at coordinates far beyond the canvas); ``"triton"``: the fused
Triton kernel, the same math for CUDA tensors (CPU tensors under Triton's interpreter,
``TRITON_INTERPRET=1``), which ``"auto"`` picks for CUDA tensors where triton imports (unless
``GEOMAP_TRITON=0``; the same canvas condition as the CPU kernel). The backends agree to
rounding.
"""
from __future__ import annotations

import math
import os
from fractions import Fraction
from typing import NamedTuple

import numpy as np
import torch

from .._checks import check_lengths, check_points, check_positive, check_same_device, check_size
from ..classes import DEFAULT_CLASSES, ClassTable

__all__ = ["soft_polyline", "soft_polygon", "render_elements", "REACH"]

REACH = 28.0
"""Reach in units of ``tau``: an element is evaluated where ``D <= REACH * tau``."""

_INT64_MAX = torch.iinfo(torch.int64).max


# ----------------------------------------------------------------------------------------
# the sparse core
# ----------------------------------------------------------------------------------------
def _expand(counts: torch.Tensor):
    """For counts ``(K,)`` return ``(owner, local)`` of length ``counts.sum()``:
    ``owner[t]`` is the index it came from and ``local[t]`` its rank within that owner."""
    total = int(counts.sum())
    owner = torch.repeat_interleave(torch.arange(counts.numel(), device=counts.device), counts,
                                    output_size=total)
    start = torch.cumsum(counts, 0) - counts
    local = torch.arange(total, device=counts.device) - start.index_select(0, owner)
    return owner, local


def _segments(points, lengths, is_poly):
    """Valid segments of every element: element id, flat point ids of both endpoints."""
    n, p, _ = points.shape
    dev = points.device
    s = torch.arange(p, device=dev)
    line_count = torch.where(lengths >= 2, lengths - 1, lengths.clamp(max=1))
    count = torch.where(is_poly, lengths, line_count)
    valid = s[None, :] < count[:, None]
    b_local = torch.where(s[None, :] + 1 < lengths[:, None], s[None, :] + 1, torch.zeros_like(s)[None, :])
    seg_n, seg_s = valid.nonzero(as_tuple=True)
    a_pt = seg_n * p + seg_s
    b_pt = seg_n * p + b_local[seg_n, seg_s]
    # previous segment (cyclic within a ring) of each segment
    idx = torch.arange(seg_n.numel(), device=dev)
    prev = torch.where(seg_s > 0, idx - 1, idx + count[seg_n] - 1)
    # next segment (cyclic within a ring; -1 after a line's last segment)
    nxt = torch.where(seg_s + 1 < count[seg_n], idx + 1, torch.where(is_poly[seg_n], idx - seg_s, -1))
    first = (seg_s == 0) & ~is_poly[seg_n]  # a line's first segment
    return seg_n, a_pt, b_pt, first, prev, nxt


def _parity(seg_n, a, b, is_poly, size, dtype, edges=None):
    """Even-odd inside mask ``(Np, H, W)`` (uint8 0/1) of the polygon elements, and their ranks.

    The signed area (zero: nothing inside) is summed over the segments ``seg_n, a, b``; the
    crossings are counted over ``edges = (edge_elem, edge_a, edge_b)`` (default: the same
    segments), which :func:`_crossing_edges` gives for far-off coordinates."""
    h, w = size
    dev = a.device
    n_el = is_poly.numel()
    poly_rank = torch.cumsum(is_poly.long(), 0) - 1
    n_poly = int(is_poly.sum())
    cross = a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]
    area2 = torch.zeros(n_el, dtype=a.dtype, device=dev).index_add_(0, seg_n, cross)
    if edges is not None:
        seg_n, a, b = edges
    use = is_poly[seg_n] & (area2[seg_n] != 0)
    ylo = torch.minimum(a[:, 1], b[:, 1])
    yhi = torch.maximum(a[:, 1], b[:, 1])
    # rows whose centre y satisfies ylo <= y < yhi (the half-open crossing rule)
    i0 = torch.ceil((ylo - 0.5).clamp(-1, h)).long().clamp(min=0)
    i1 = torch.ceil((yhi - 0.5).clamp(-1, h + 1)).long().clamp(max=h) - 1
    nrow = torch.where(use, (i1 - i0 + 1).clamp(min=0), torch.zeros_like(i0))
    owner, local = _expand(nrow)
    row = i0.index_select(0, owner) + local
    ao, bo = a.index_select(0, owner), b.index_select(0, owner)
    yc = row.to(dtype) + 0.5
    xc = ao[:, 0] + (yc - ao[:, 1]) * (bo[:, 0] - ao[:, 0]) / (bo[:, 1] - ao[:, 1])
    # pixel j counts the crossing iff j + 0.5 > xc  <=>  j >= floor(xc - 0.5) + 1
    col = (torch.floor((xc - 0.5).clamp(-2, w)).long() + 1).clamp(min=0)
    on = (col < w).nonzero().squeeze(1)
    idx = (poly_rank[seg_n[owner[on]]] * h + row[on]) * w + col[on]
    # counts modulo 256 keep the parity; uint8 keeps this buffer at 1 byte per pixel
    cdt = torch.uint8 if dev.type == "cpu" else torch.int32
    cnt = torch.zeros(n_poly * h * w, dtype=cdt, device=dev)
    cnt.index_add_(0, idx, torch.ones_like(idx, dtype=cdt))
    inside = torch.cumsum(cnt.view(n_poly, h, w), -1, dtype=cdt).bitwise_and_(1)
    return inside, poly_rank


# ----------------------------------------------------------------------------------------
# far-off coordinates: exact clipping before the working-dtype arithmetic
# ----------------------------------------------------------------------------------------
_EXACT_ABOVE = 2.0 ** 32  # px: segments with a larger coordinate are clipped in exact rationals


def _axis_range(p, q, lo, hi):
    """Parameter interval ``[s0, s1]`` (empty as ``s0 > s1``) of the points ``p + s (q - p)``,
    ``0 <= s <= 1``, whose coordinate lies in ``[lo, hi]``, and the parameter of ``lo``. Numpy
    arrays of float64 or of ``Fraction`` (exact); halves keep float64 finite for finite input,
    and an endpoint inside gets exactly 0 or 1."""
    half = q / 2 - p / 2
    flat = half == 0
    safe = np.where(flat, 1, half)
    s_lo = (lo / 2 - p / 2) / safe
    s_hi = (hi / 2 - p / 2) / safe
    inside = (p >= lo) & (p <= hi)
    s0 = np.where(flat, np.where(inside, 0, 1), np.maximum(np.minimum(s_lo, s_hi), 0))
    s1 = np.where(flat, np.where(inside, 1, 0), np.minimum(np.maximum(s_lo, s_hi), 1))
    return s0, s1, s_lo


def _lerp(ax, ay, bx, by, s):
    """``a + s (b - a)`` as ``(x, y)``: exactly ``a`` at 0 and ``b`` at 1."""
    return ax * (1 - s) + bx * s, ay * (1 - s) + by * s


def _clip_math(ax, ay, bx, by, lo, hi_x, hi_y):
    """:func:`_clip_far`'s arithmetic on numpy columns: ``t0, span, a'x, a'y, b'x, b'y, miss``."""
    x0, x1, _ = _axis_range(ax, bx, lo, hi_x)
    y0, y1, _ = _axis_range(ay, by, lo, hi_y)
    miss = np.maximum(x0, y0) > np.minimum(x1, y1)
    t0 = np.where(miss, 0, np.maximum(x0, y0))
    t1 = np.where(miss, 0, np.minimum(x1, y1))  # a dead segment becomes a point (then unused)
    cax, cay = _lerp(ax, ay, bx, by, t0)
    cbx, cby = _lerp(ax, ay, bx, by, t1)
    return t0, t1 - t0, cax, cay, cbx, cby, miss


def _crossing_math(ax, ay, bx, by, lo, hi_x, hi_y):
    """:func:`_crossing_edges`' arithmetic on numpy columns: per edge, whether its inside piece
    and its left piece exist, and their endpoints (8 columns)."""
    r0, r1, _ = _axis_range(ay, by, lo, hi_y)
    x0, x1, s_left = _axis_range(ax, bx, lo, hi_x)
    mid0, mid1 = np.maximum(r0, x0), np.minimum(r1, x1)
    a_left, b_left = ax < lo, bx < lo
    s_left = np.where(a_left == b_left, 0, np.minimum(np.maximum(s_left, 0), 1))
    left0 = np.where(a_left, r0, np.maximum(r0, s_left))
    left1 = np.where(b_left, r1, np.minimum(r1, s_left))
    ends = []
    for s0, s1, on_left in ((mid0, mid1, False), (left0, left1, True)):
        for s in (s0, s1):
            x, y = _lerp(ax, ay, bx, by, s)
            ends += [lo if on_left else np.minimum(np.maximum(x, lo), hi_x), y]
    return (mid0 <= mid1, (a_left | b_left) & (left0 <= left1), *ends)


def _far_rows(math_fn, cols):
    """Evaluate ``math_fn`` on float64 numpy columns ``(K,)``, in exact rationals for the rows
    with a coordinate beyond ``_EXACT_ABOVE`` (float64 would round there); float64 results."""
    out = [np.asarray(v, dtype=np.float64) * np.ones(cols[0].shape) for v in math_fn(*cols)]
    huge = np.maximum.reduce([np.abs(c) for c in cols[:4]]) > _EXACT_ABOVE
    if huge.any():
        exact = [np.array([Fraction(float(v)) for v in c[huge]], dtype=object) for c in cols]
        for o, v in zip(out, math_fn(*exact)):
            o[huge] = np.asarray(v, dtype=object).astype(np.float64)
    return out


def _far_box(a, b, margin, size):
    """Which segments leave the box ``[-margin, W + margin] x [-margin, H + margin]``
    (``(S,)`` margins), and the box's numbers of those as float64 numpy columns."""
    h, w = size
    lo, hi_x, hi_y = -margin, w + margin, h + margin
    far = torch.zeros_like(margin, dtype=torch.bool)
    for p in (a, b):
        far |= (p[:, 0] < lo) | (p[:, 0] > hi_x) | (p[:, 1] < lo) | (p[:, 1] > hi_y)
    return far, lambda f: [c.index_select(0, f).double().cpu().numpy() for c in
                           (a[:, 0], a[:, 1], b[:, 0], b[:, 1], lo, hi_x, hi_y)]


def _clip_far(a, b, margin, size):
    """Clip the segments ``a, b (S, 2)`` that leave the box :func:`_far_box` to it, exactly.

    The box holds every point within ``margin`` (more than the reach) of the canvas, so each
    canvas pixel within reach has its nearest point on the clipped part: values are unchanged and
    the working-dtype arithmetic sees only coordinates near the canvas. Returns the clipped
    endpoints, ``dead`` (the segment misses the box) and ``(t0, span)`` ``(S,)`` with which a
    parameter ``t`` on the clipped segment is ``t0 + t * span`` on the original one (``None``
    when no segment leaves the box; then ``a, b`` are returned as they are)."""
    far, columns = _far_box(a, b, margin, size)
    if not bool(far.any()):
        return a, b, None, None
    f = far.nonzero().squeeze(1)
    t0, span, cax, cay, cbx, cby, miss = (torch.from_numpy(v).to(a.device) for v in _far_rows(_clip_math, columns(f)))
    dead = torch.zeros_like(far).index_fill_(0, f[miss > 0], True)
    start = torch.zeros_like(margin).index_copy_(0, f, t0.to(a.dtype))
    span = torch.ones_like(margin).index_copy_(0, f, span.to(a.dtype))
    a = a.index_copy(0, f, torch.stack([cax, cay], 1).to(a.dtype))
    b = b.index_copy(0, f, torch.stack([cbx, cby], 1).to(a.dtype))
    return a, b, dead, (start, span)


def _crossing_edges(elem, a, b, is_poly, margin, size):
    """Edges for the even-odd crossings of the canvas rows, exact for any finite coordinates.

    A polygon edge that leaves the box :func:`_far_box` is cut to the box's rows; its part left
    of the box becomes a vertical edge on the box's left side (it crosses the same rows, left of
    every pixel), its part right of the box is dropped (its crossings are right of every pixel),
    and its part inside is kept. Pieces share their split points, so the half-open crossing rule
    counts each row once. Returns ``None`` when no polygon edge leaves the box."""
    far, columns = _far_box(a, b, margin, size)
    far &= is_poly.index_select(0, elem)
    if not bool(far.any()):
        return None
    f = far.nonzero().squeeze(1)
    res = [torch.from_numpy(v).to(a.device) for v in _far_rows(_crossing_math, columns(f))]
    near = (~far).nonzero().squeeze(1)
    owners, starts, ends = [elem.index_select(0, near)], [a.index_select(0, near)], [b.index_select(0, near)]
    for keep, cols in ((res[0], res[2:6]), (res[1], res[6:10])):
        k = (keep > 0).nonzero().squeeze(1)
        owners.append(elem.index_select(0, f.index_select(0, k)))
        starts.append(torch.stack(cols[:2], 1).index_select(0, k).to(a.dtype))
        ends.append(torch.stack(cols[2:], 1).index_select(0, k).to(a.dtype))
    return torch.cat(owners), torch.cat(starts), torch.cat(ends)


def _row_interval(wy, dx, dy, r, len2, first, enx, eny):
    """Interval ``[lo, hi]`` of ``u = x - a_x`` where the row ``y = a_y + wy`` meets a segment's
    region (see :func:`_forward`); empty as ``lo > hi``. Widened by a small margin for rounding.

    The end cap (the disk of radius ``r`` at ``b = a + d``, beyond ``b``) is cut to the side
    ``(p - b) . e <= _CAP_MARGIN`` of the next segment's unit direction ``e`` (``(enx, eny)``,
    zero when there is no next segment): a pixel ``p`` beyond that is strictly nearer to the
    next segment (it starts at ``b`` and ``p`` projects inside or past it: its distance is below
    ``|p - b|`` by at least the margin), whose slab or end cap evaluates it. So the regions of
    consecutive short segments barely overlap, and the result is unchanged."""
    big = torch.full_like(wy, 1e30)
    deg = len2 <= 0
    length = torch.sqrt(len2)
    wdy = wy * dy
    nzx, nzy = dx != 0, dy != 0
    idx = 1.0 / torch.where(nzx, dx, torch.ones_like(dx))
    idy = 1.0 / torch.where(nzy, dy, torch.ones_like(dy))
    # t(u) = (u dx + wy dy) / |d|^2: t = 0 at u = ua, t = 1 at u = ub (when dx != 0)
    ua = -wdy * idx
    ub = (len2 - wdy) * idx
    t_in = (wdy >= 0) & (wdy <= len2)  # dx == 0: t does not depend on u
    lo_t = torch.where(nzx, torch.minimum(ua, ub), torch.where(t_in, -big, big))
    hi_t = torch.where(nzx, torch.maximum(ua, ub), torch.where(t_in, big, -big))
    # |s(u)| = |u dy - wy dx| / |d| <= r
    s1 = (wy * dx - r * length) * idy
    s2 = (wy * dx + r * length) * idy
    s_in = wy.abs() <= r  # dy == 0
    lo_s = torch.where(nzy, torch.minimum(s1, s2), torch.where(s_in, -big, big))
    hi_s = torch.where(nzy, torch.maximum(s1, s2), torch.where(s_in, big, -big))
    lo = torch.where(deg, big, torch.maximum(lo_t, lo_s))
    hi = torch.where(deg, -big, torch.minimum(hi_t, hi_s))
    # end cap: the disk at b = a + d on the side t >= 1 (the whole disk when zero-length)
    hb2 = r * r - (wy - dy) ** 2
    hb = torch.sqrt(hb2.clamp(min=0))
    lo_b, hi_b = dx - hb, dx + hb
    lo_b = torch.where(deg | (dx <= 0), lo_b, torch.maximum(lo_b, ub))
    hi_b = torch.where(deg | (dx >= 0), hi_b, torch.minimum(hi_b, ub))
    # ... cut to behind the next segment: (u - dx) enx + (wy - dy) eny <= margin
    has_e = (enx != 0) | (eny != 0)
    cn = (wy - dy) * eny - _CAP_MARGIN
    nze = enx != 0
    bound = dx - cn / torch.where(nze, enx, torch.ones_like(enx))
    hi_b = torch.where(has_e & (enx > 0), torch.minimum(hi_b, bound), hi_b)
    lo_b = torch.where(has_e & (enx < 0), torch.maximum(lo_b, bound), lo_b)
    cap_b = (hb2 >= 0) & (deg | nzx | (wdy >= len2)) & ~(has_e & ~nze & (cn > 0)) & (lo_b <= hi_b)
    lo = torch.where(cap_b, torch.minimum(lo, lo_b), lo)
    hi = torch.where(cap_b, torch.maximum(hi, hi_b), hi)
    # start cap of a line's first segment: the disk at a on the side t <= 0
    ha2 = r * r - wy * wy
    ha = torch.sqrt(ha2.clamp(min=0))
    lo_a = torch.where(deg | (dx >= 0), -ha, torch.maximum(-ha, ua))
    hi_a = torch.where(deg | (dx <= 0), ha, torch.minimum(ha, ua))
    cap_a = first & (ha2 >= 0) & (deg | nzx | (wdy <= 0))
    lo = torch.where(cap_a, torch.minimum(lo, lo_a), lo)
    hi = torch.where(cap_a, torch.maximum(hi, hi_a), hi)
    eps = 1e-6 * (1.0 + r)
    return lo - eps, hi + eps


_CHUNK = 1 << 19  # candidates evaluated at once: bounds the working memory
_CAP_MARGIN = 0.1  # px: end caps are kept this far past the next segment's start (rounding safety)
_IN_PLACE_MIN_FILL = 0.25  # without gradients: candidates per output pixel from which the canvas layout is used


class _Kinds(NamedTuple):
    """Which semantics a batch holds: ``any_poly`` (some polygon), ``mixed`` (lines and polygons)."""

    any_poly: bool
    mixed: bool

    @staticmethod
    def of(is_poly):
        any_poly = bool(is_poly.any())
        return _Kinds(any_poly, any_poly and not bool(is_poly.all()))

    def tau(self, poly_mask, like, tau_line, tau_poly):
        """``tau`` per entry of ``poly_mask`` (a tensor when mixed, else one number)."""
        if self.mixed:
            return torch.where(poly_mask, torch.tensor(tau_poly, dtype=like.dtype, device=like.device),
                               torch.tensor(tau_line, dtype=like.dtype, device=like.device))
        return tau_poly if self.any_poly else tau_line


class _SegmentTable(NamedTuple):
    """The valid segments of a batch (``S`` of them) and their pixel boxes.

    ``geom`` ``(S, 11)`` holds, per segment, the numbers every later stage reads (one gather
    moves them together): ``0.5 - a_x``, ``a_y``, ``d_x``, ``d_y`` (``d = b - a``), the reach
    radius in px, ``1 / |d|^2`` (0 for a zero-length segment), ``d_x / |d|^2``, ``|d|^2``,
    whether it has a start cap (1 or 0) and the next segment's unit direction (2 numbers).
    """

    elem: torch.Tensor  # (S,) element of each segment
    a_pt: torch.Tensor  # (S,) flat point index of the start point
    b_pt: torch.Tensor  # (S,) flat point index of the end point
    a: torch.Tensor  # (S, 2) start points
    b: torch.Tensor  # (S, 2) end points
    geom: torch.Tensor  # (S, 11), see above
    row_lo: torch.Tensor  # (S,) first canvas row within reach
    row_hi: torch.Tensor  # (S,) last canvas row within reach
    col_lo: torch.Tensor  # (S,) first canvas column within reach
    col_hi: torch.Tensor  # (S,) last canvas column within reach
    live: torch.Tensor  # (S,) bool: the box holds at least one pixel
    crossing: tuple | None  # polygon edges for the crossings when some leave the far box, else None
    t_map: tuple | None  # (start, span) (S,): t on the clipped segment -> t0 + t * span; None: unclipped


_OFFSET_X, _A_Y, _D_X, _D_Y, _RADIUS, _INV_LEN2, _ALPHA, _LEN2, _START_CAP, _NEXT_X, _NEXT_Y = range(11)


def _segment_table(points, lengths, is_poly, size, tau_line, tau_poly, squared, kinds):
    """Stage 1: endpoints, reach radius, the numbers of ``_SegmentTable.geom`` and pixel boxes."""
    h, w = size
    dtype = points.dtype
    elem, a_pt, b_pt, first, prev, nxt = _segments(points, lengths, is_poly)
    flat = points.reshape(-1, 2)
    a, b = flat[a_pt], flat[b_pt]
    tau = kinds.tau(is_poly[elem], a, tau_line, tau_poly)
    if not kinds.mixed:
        tau = torch.full_like(a[:, 0], tau)
    cutoff = REACH * tau  # in D units
    radius = torch.sqrt(cutoff) if squared else cutoff  # in px
    # far-off segments: clipped (exactly, in float64) to a box around the canvas beyond the reach
    margin = radius + max(h, w)
    a_near, b_near, dead, t_map = _clip_far(a, b, margin, size)
    crossing = _crossing_edges(elem, a, b, is_poly, margin, size) if kinds.any_poly else None
    d = b_near - a_near
    len2 = (d * d).sum(-1)
    inv_len2 = torch.where(len2 > 0, 1.0 / torch.where(len2 > 0, len2, torch.ones_like(len2)),
                           torch.zeros_like(len2))
    # pixel box within reach of each segment (clipped to the canvas)
    lo = torch.minimum(a_near, b_near) - radius[:, None]
    hi = torch.maximum(a_near, b_near) + radius[:, None]
    col_lo = torch.ceil((lo[:, 0] - 0.5).clamp(-1, w)).long().clamp(min=0)
    col_hi = torch.floor((hi[:, 0] - 0.5).clamp(-1, w)).long().clamp(max=w - 1)
    row_lo = torch.ceil((lo[:, 1] - 0.5).clamp(-1, h)).long().clamp(min=0)
    row_hi = torch.floor((hi[:, 1] - 0.5).clamp(-1, h)).long().clamp(max=h - 1)
    live = (col_hi >= col_lo) & (row_hi >= row_lo)
    if dead is not None:
        live &= ~dead
    # the start cap belongs to a line's first segment and to a segment after a zero-length one
    # (so that exact ties at repeated points go to the smaller segment index, as documented)
    start_cap = first | (len2 <= 0).index_select(0, prev)
    # unit direction of the next segment (0 where there is none, or either is zero-length): the
    # end cap is only needed behind it (see _row_interval)
    nxt_safe = nxt.clamp(min=0)
    use_next = (nxt >= 0) & (len2 > 0) & (len2.index_select(0, nxt_safe) > 0)
    inv_next = torch.rsqrt(len2.index_select(0, nxt_safe).clamp(min=1e-300))
    next_dir = d.index_select(0, nxt_safe) * torch.where(use_next, inv_next, torch.zeros_like(len2))[:, None]
    geom = torch.stack([0.5 - a_near[:, 0], a_near[:, 1], d[:, 0], d[:, 1], radius, inv_len2, d[:, 0] * inv_len2,
                        len2, start_cap.to(dtype), next_dir[:, 0], next_dir[:, 1]], 1)
    return _SegmentTable(elem, a_pt, b_pt, a, b, geom, row_lo, row_hi, col_lo, col_hi, live, crossing, t_map)


class _Pairs(NamedTuple):
    """(segment, row) pairs: each is one run of candidate pixels ``col_lo .. col_lo + ncol - 1``.

    ``geom`` ``(M, 6)`` holds what the distance needs per pair: ``0.5 - a_x``, ``d_x``, ``d_y``,
    ``w_y = row + 0.5 - a_y``, ``d_x / |d|^2`` and ``w_y d_y / |d|^2`` (see :func:`_distance`).
    """

    seg: torch.Tensor  # (M,) segment
    row: torch.Tensor  # (M,) canvas row
    col_lo: torch.Tensor  # (M,) first column of the run
    ncol: torch.Tensor  # (M,) length of the run (0 when the row misses the region)
    geom: torch.Tensor  # (M, 6), see above


def _row_pairs(table, size, dtype):
    """Stage 2: the (segment, row) pairs of every live segment and, on each row, the column
    interval of the segment's region.

    The region is the slab (projection inside the segment, within the radius of it) and the end
    cap (within the radius of the end point, beyond it), plus the start cap where needed (see
    :func:`_segment_table`). Every pixel within reach is in the region of (one of) its nearest
    segment(s): where the start point is nearest, the previous segment's end cap holds it. A
    zero-length segment is a disk.
    """
    h, w = size
    nrow = torch.where(table.live, table.row_hi - table.row_lo + 1, torch.zeros_like(table.row_lo))
    seg, local = _expand(nrow)
    row = table.row_lo.index_select(0, seg) + local
    (offset_x, a_y, dx, dy, radius, inv_len2, alpha, len2, start_cap,
     next_x, next_y) = table.geom.index_select(0, seg).unbind(1)
    wy = row.to(dtype) + 0.5 - a_y
    lo_u, hi_u = _row_interval(wy, dx, dy, radius, len2, start_cap > 0, next_x, next_y)
    a_x = 0.5 - offset_x
    col_lo = torch.ceil((a_x + lo_u - 0.5).clamp(-1, w)).long().clamp(min=0)
    col_hi = torch.floor((a_x + hi_u - 0.5).clamp(-1, w)).long().clamp(max=w - 1)
    ncol = (col_hi - col_lo + 1).clamp(min=0)
    geom = torch.stack([offset_x, dx, dy, wy, alpha, wy * dy * inv_len2], 1)
    return _Pairs(seg, row, col_lo, ncol, geom)


class _Layout(NamedTuple):
    """Where the candidates of each element are reduced (see :func:`_pixel_layout`)."""

    in_place: bool  # the output's own layout (element * H * W + row * W + col)
    size: int  # length of the reduction buffer
    seg_base_stride: torch.Tensor  # (S, 2): index = base + row * stride + col
    elem_offset: torch.Tensor | None  # compact only, (N,): first buffer index of each element
    elem_base: torch.Tensor | None  # (N,): elem_offset - first row * stride
    elem_shift: torch.Tensor | None  # (N,): log2 of the element's row stride
    elem_col0: torch.Tensor | None  # (N,): first column of the element's box


def _pixel_layout(table, n, size, in_place):
    """Stage 3a: the buffer layout of the candidates' pixel index, one of two:

    - "canvas", the output's own (``element * H * W + row * W + col``), when there are no
      gradients to save and the candidates are dense: the nearest ``D`` is reduced straight into
      the output and mapped to values in place;
    - "compact" otherwise: each element's box of live segments, concatenated, rows padded to a
      power-of-two stride ``2^shift``; only the band (the pixels some segment reaches) is decoded
      (shifts) and written, so the work follows the ink, not the canvas.
    """
    h, w = size
    if in_place:
        seg_base_stride = torch.stack([table.elem * (h * w), torch.full_like(table.elem, w)], 1)
        return _Layout(True, n * h * w, seg_base_stride, None, None, None, None)
    big = max(h, w)
    live = table.live
    seg_box = torch.stack([torch.where(live, table.row_lo, big), torch.where(live, -table.row_hi, 1),
                           torch.where(live, table.col_lo, big), torch.where(live, -table.col_hi, 1)], 1)
    box = torch.full((n, 4), big, dtype=torch.long, device=table.elem.device).scatter_reduce_(
        0, table.elem[:, None].expand(-1, 4), seg_box, "amin")
    row0, row1, col0, col1 = box[:, 0], -box[:, 1], box[:, 2], -box[:, 3]
    width = (col1 - col0 + 1).clamp(min=1)
    shift = torch.where(width > 1, torch.floor(torch.log2((width - 1).double())).long() + 1, torch.zeros_like(width))
    elem_size = (row1 - row0 + 1).clamp(min=0) << shift
    elem_offset = torch.cumsum(elem_size, 0) - elem_size
    elem_base = elem_offset - (row0 << shift)
    seg_base_stride = torch.stack([elem_base - col0, 1 << shift], 1).index_select(0, table.elem)
    return _Layout(False, int(elem_size.sum()), seg_base_stride, elem_offset, elem_base, shift, col0)


def _candidate_chunks(pairs, layout):
    """Stage 3b: the pairs in chunks of at most ``_CHUNK`` candidates (a pair has at most ``W``),
    as a function returning a fresh iterator of ``(ncol, col_base, index_base, seg, geom)``:
    candidate ``k`` of a chunk (counted over its pairs) is column ``col_base + k`` and buffer
    index ``index_base + k`` of its pair."""
    ncol = pairs.ncol
    run_end = torch.cumsum(ncol, 0)
    total = int(run_end[-1]) if run_end.numel() else 0
    base_stride = layout.seg_base_stride.index_select(0, pairs.seg)
    run_start = run_end - ncol
    col_base = pairs.col_lo - run_start
    index_base = base_stride[:, 0] + pairs.row * base_stride[:, 1] + col_base
    bounds = [0]
    if total > _CHUNK:
        cuts = torch.searchsorted(run_end, torch.arange(_CHUNK, total, _CHUNK, device=ncol.device), right=True)
        bounds += sorted(set(cuts.tolist()))
    bounds.append(ncol.numel())

    def chunks():
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            if hi > lo:
                first = run_start[lo]
                yield (ncol[lo:hi], col_base[lo:hi] + first, index_base[lo:hi] + first, pairs.seg[lo:hi],
                       pairs.geom[lo:hi])

    return chunks, total


def _candidates(chunk, dtype, squared, with_seg=True):
    """Evaluate the candidates of a chunk of (segment, row) pairs: their buffer index, segment
    (``None`` unless ``with_seg``) and ``D``. Candidates a little beyond the reach are kept:
    their values are exact too."""
    ncol, col_base, index_base, pair_seg, pair_geom = chunk
    dev = ncol.device
    total = int(ncol.sum())
    pair = torch.repeat_interleave(torch.arange(ncol.numel(), device=dev), ncol, output_size=total)
    rank = torch.arange(total, device=dev)
    ints = torch.stack([col_base, index_base, pair_seg] if with_seg else [col_base, index_base], 1)
    ints = ints.index_select(0, pair)
    col = ints[:, 0] + rank
    index = ints[:, 1] + rank
    seg = ints[:, 2] if with_seg else None
    del ints, rank
    g = pair_geom.index_select(0, pair)
    del pair
    dist = _distance(col, g[:, 0], g[:, 1], g[:, 2], g[:, 3], g[:, 4], g[:, 5], dtype, squared)[0]
    return index, seg, dist


def _distance(col, offset_x, dx, dy, wy, alpha, beta, dtype, squared):
    """``D``, ``t`` and ``e = p - q`` for pixel columns ``col`` (the same arithmetic everywhere):
    ``w_x = col + (0.5 - a_x)``, ``t = clamp(w_x * d_x / |d|^2 + w_y * d_y / |d|^2, 0, 1)``."""
    wx = col.to(dtype) + offset_x
    t = torch.addcmul(beta, wx, alpha).clamp_(0, 1)
    ex = torch.addcmul(wx, t, dx, value=-1)
    ey = torch.addcmul(wy, t, dy, value=-1)
    dist = torch.addcmul(ex * ex, ey, ey)
    if not squared:
        dist = torch.sqrt(dist)
    return dist, t, ex, ey


def _min_distance(chunks, size, dtype, squared, dev):
    """Stage 4, values only: the minimum ``D`` per buffer index (``inf`` where none reaches)."""
    buf = torch.full((size,), math.inf, dtype=dtype, device=dev)
    for chunk in chunks():
        index, _, dist = _candidates(chunk, dtype, squared, with_seg=False)
        buf.scatter_reduce_(0, index, dist, "amin")
        del index, dist
    return buf


def _nearest_segment(chunks, size, dtype, squared, dev):
    """Stage 4, with gradients: the band (buffer indices some segment reaches) and the nearest
    segment of each; exact ties go to the smaller segment index.

    float32: one pass, the bits of ``D >= 0`` order like ``D``, so ``(bits << 32) | segment``
    reduced with a minimum gives both. float64: a pass for the minimum ``D``, then one for the
    smallest segment attaining it.
    """
    if dtype == torch.float32:
        packed_min = torch.full((size,), _INT64_MAX, dtype=torch.int64, device=dev)
        for chunk in chunks():
            index, seg, dist = _candidates(chunk, dtype, squared)
            packed = (dist.view(torch.int32).long() << 32) | seg
            packed_min.scatter_reduce_(0, index, packed, "amin")
            del index, seg, dist, packed
        band = (packed_min != _INT64_MAX).nonzero().squeeze(1)
        return band, packed_min.index_select(0, band) & 0xFFFFFFFF
    dist_min = _min_distance(chunks, size, dtype, squared, dev)
    seg_min = torch.full((size,), _INT64_MAX, dtype=torch.int64, device=dev)
    for chunk in chunks():
        index, seg, dist = _candidates(chunk, dtype, squared)
        hit = (dist == dist_min.index_select(0, index)).nonzero().squeeze(1)
        seg_min.scatter_reduce_(0, index.index_select(0, hit), seg.index_select(0, hit), "amin")
        del index, seg, dist, hit
    del dist_min
    band = (seg_min != _INT64_MAX).nonzero().squeeze(1)
    return band, seg_min.index_select(0, band)


def _band_pixels(band, elem, layout):
    """Row and column of the band's buffer indices ``band`` of elements ``elem`` (compact layout)."""
    local = band - layout.elem_base.index_select(0, elem)
    shift = layout.elem_shift.index_select(0, elem)
    row = local >> shift
    col = (local & ((1 << shift) - 1)) + layout.elem_col0.index_select(0, elem)
    return row, col


def _nearest_geometry(table, seg, row, col, dtype, squared):
    """``D``, ``t`` and ``e`` of band pixels ``(row, col)`` to their nearest segment ``seg``, by
    the candidates' arithmetic (so ``D`` is the reduced minimum bit for bit)."""
    g = table.geom[:, [_OFFSET_X, _A_Y, _D_X, _D_Y, _ALPHA, _INV_LEN2]].t().contiguous().index_select(1, seg)
    offset_x, a_y, dx, dy, alpha, inv_len2 = g
    wy = row.to(dtype) + 0.5 - a_y
    return _distance(col, offset_x, dx, dy, wy, alpha, wy * dy * inv_len2, dtype, squared)


def _band_values(dist, elem, key, row, col, table, is_poly, size, taus, kinds, need_grad, line_grad):
    """Stage 5: the output ``(N * H * W,)`` (band values written over zeros, or over the even-odd
    parity for polygons) and, with gradients, ``dR/dD`` of each band pixel."""
    n = is_poly.numel()
    h, w = size
    hw = h * w
    dtype, dev = dist.dtype, dist.device
    tau = kinds.tau(is_poly.index_select(0, elem), dist, *taus)
    if not kinds.any_poly:
        val = torch.exp(-dist / tau)
        out = torch.zeros(n * hw, dtype=dtype, device=dev).index_copy_(0, key, val)
        return out, (_line_coef(val, line_grad) / tau if need_grad else None)
    out = torch.zeros(n * hw, dtype=dtype, device=dev) if kinds.mixed else torch.empty(n * hw, dtype=dtype, device=dev)
    inside, poly_rank = _parity(table.elem, table.a, table.b, is_poly, size, dtype, table.crossing)
    if kinds.mixed:
        out.view(n, hw).index_copy_(0, is_poly.nonzero().squeeze(1), inside.view(-1, hw).to(dtype))
    else:
        out.view(n, h, w).copy_(inside)
    c_in = inside.view(-1).index_select(0, poly_rank.index_select(0, elem).clamp(min=0) * hw + row * w + col)
    del inside
    sign = (c_in.to(dtype) * 2 - 1)
    r_poly = torch.sigmoid(sign * dist / tau)
    coef = None
    if kinds.mixed:
        band_poly = is_poly.index_select(0, elem)
        r_line = torch.exp(-dist / tau)
        val = torch.where(band_poly, r_poly, r_line)
        if need_grad:
            coef = torch.where(band_poly, sign * r_poly * (1 - r_poly), _line_coef(r_line, line_grad)) / tau
    else:
        val = r_poly
        if need_grad:
            coef = sign * r_poly * (1 - r_poly) / tau
    return out.index_copy_(0, key, val), coef


def _values_in_place(out, table, is_poly, size, tau_line, tau_poly):
    """Map ``out (N * H * W,)``, the nearest ``D`` of every pixel (``inf`` where no segment
    reaches), in place to the values: ``exp(-D / tau)`` for lines (``exp(-inf) = 0``),
    ``sigmoid(C * D / tau)`` for polygons (``sigmoid(+-inf)`` is exactly the even-odd parity).
    The distances are those of the band path bit for bit; the values may differ from it in the
    last bit (torch's vectorized and scalar exp/sigmoid kernels)."""
    h, w = size
    hw = h * w
    out = out.view(-1, hw)
    if not bool(is_poly.any()):
        return out.div_(-tau_line).exp_().view(-1, h, w)
    inside, _ = _parity(table.elem, table.a, table.b, is_poly, size, out.dtype, table.crossing)
    sign = inside.view(-1, hw).to(out.dtype).mul_(2).sub_(1)
    if bool(is_poly.all()):
        return out.mul_(sign).div_(tau_poly).sigmoid_().view(-1, h, w)
    poly_el = is_poly.nonzero().squeeze(1)
    line_el = (~is_poly).nonzero().squeeze(1)
    poly = out.index_select(0, poly_el).mul_(sign).div_(tau_poly).sigmoid_()
    line = out.index_select(0, line_el).div_(-tau_line).exp_()
    out.index_copy_(0, poly_el, poly).index_copy_(0, line_el, line)
    return out.view(-1, h, w)


def _forward(points, lengths, is_poly, size, tau_line, tau_poly, squared, need_grad, line_grad="exact"):
    """Render ``points (N, P, 2)``; returns ``out (N, H, W)`` and what backward needs.

    The stages: the segment table, the (segment, row) pairs with their column intervals, the
    candidates' buffer layout and chunks, the nearest-segment reduction (minimum ``D`` only
    without gradients, else also the nearest segment), and the band values.

    ``line_grad`` chooses the line coefficient ``dR/dD`` saved for backward: ``"exact"``
    ``-R / tau``; ``"public"`` the public MapVR kernel's ``s * R * (1 - R) / tau`` with
    ``s = +1`` where ``R >= 0.5`` and ``-1`` elsewhere (forward values are the same).
    """
    n = points.shape[0]
    h, w = size
    dev, dtype = points.device, points.dtype
    kinds = _Kinds.of(is_poly)
    table = _segment_table(points, lengths, is_poly, size, tau_line, tau_poly, squared, kinds)
    pairs = _row_pairs(table, size, dtype)
    in_place = not need_grad and int(pairs.ncol.sum()) >= _IN_PLACE_MIN_FILL * n * h * w
    layout = _pixel_layout(table, n, size, in_place)
    chunks, _ = _candidate_chunks(pairs, layout)
    del pairs
    if not need_grad:
        buf = _min_distance(chunks, layout.size, dtype, squared, dev)
        del chunks
        if in_place:
            return _values_in_place(buf, table, is_poly, size, tau_line, tau_poly), None
        band = (buf != math.inf).nonzero().squeeze(1)
        dist = buf.index_select(0, band)
        del buf
        elem = torch.searchsorted(layout.elem_offset, band, right=True) - 1
        row, col = _band_pixels(band, elem, layout)
    else:
        band, seg = _nearest_segment(chunks, layout.size, dtype, squared, dev)
        del chunks
        elem = table.elem.index_select(0, seg)
        row, col = _band_pixels(band, elem, layout)
        dist, t, ex, ey = _nearest_geometry(table, seg, row, col, dtype, squared)
        if table.t_map is not None:  # t on the original segment, for the endpoints' gradients
            t = table.t_map[0].index_select(0, seg) + t * table.t_map[1].index_select(0, seg)
    del band
    key = elem * (h * w) + row * w + col
    out, coef = _band_values(dist, elem, key, row, col, table, is_poly, size, (tau_line, tau_poly), kinds,
                             need_grad, line_grad)
    out = out.view(n, h, w)
    if not need_grad:
        return out, None
    # dD/dd2 folded in: squared: 2; Euclidean: 1 / D (0 at D = 0)
    if squared:
        wgt = 2.0 * coef
    else:
        wgt = torch.where(dist > 0, coef / torch.where(dist > 0, dist, torch.ones_like(dist)), torch.zeros_like(dist))
    return out, (key, seg, table.a_pt, table.b_pt, t, wgt * ex, wgt * ey)


def _line_coef(r, line_grad):
    """``tau * dR/dD`` of a line pixel of value ``r``: exact, or the public kernel's formula."""
    if line_grad == "public":
        return torch.where(r >= 0.5, 1.0, -1.0).to(r.dtype) * r * (1 - r)
    return -r


class _SoftRaster(torch.autograd.Function):
    """Sparse soft rasterization with a backward that scatters into the two endpoints."""

    @staticmethod
    def forward(ctx, points, lengths, is_poly, size, tau_line, tau_poly, squared, line_grad):
        out, saved = _forward(points, lengths, is_poly, size, tau_line, tau_poly, squared, True, line_grad)
        ctx.save_for_backward(*saved)
        ctx.points_shape = points.shape
        return out

    @staticmethod
    def backward(ctx, grad_out):
        key, seg, a_pt, b_pt, t, fx, fy = ctx.saved_tensors
        a_idx, b_idx = a_pt.index_select(0, seg), b_pt.index_select(0, seg)
        n, p, _ = ctx.points_shape
        if grad_out.is_contiguous():
            g = grad_out.view(-1).index_select(0, key)
        else:  # e.g. the expanded gradient of out.sum(): gather without materializing it
            hw = grad_out.shape[1] * grad_out.shape[2]
            g = grad_out[key // hw, (key % hw) // grad_out.shape[2], key % grad_out.shape[2]]
        f = torch.stack([g * fx, g * fy], 1)
        grad = torch.zeros(n * p, 2, dtype=grad_out.dtype, device=grad_out.device)
        grad.index_add_(0, a_idx, f * (t - 1).unsqueeze(1))
        grad.index_add_(0, b_idx, f * (-t).unsqueeze(1))
        return grad.view(n, p, 2), None, None, None, None, None, None, None


_LINE_GRADS = ("exact", "public")


def _check_line_grad(line_grad):
    if line_grad not in _LINE_GRADS:
        raise ValueError(f"line_grad: expected one of {_LINE_GRADS}, got {line_grad!r}")
    return line_grad


_BACKENDS = ("auto", "torch", "kernel", "triton")
_KERNEL = None  # the fused CPU kernel module once imported, False where numba is unavailable
_TRITON = None  # the Triton kernel module once imported, False where triton is unavailable


def _kernel_module():
    """The fused CPU kernel (:mod:`geomap.render._kernel_cpu`), or ``None`` without numba."""
    global _KERNEL
    if _KERNEL is None:
        try:
            from . import _kernel_cpu
            _KERNEL = _kernel_cpu
        except ImportError:
            _KERNEL = False
    return _KERNEL or None


def _triton_module():
    """The Triton kernel (:mod:`geomap.render._kernel_triton`), or ``None`` without triton."""
    global _TRITON
    if _TRITON is None:
        try:
            from . import _kernel_triton
            _TRITON = _kernel_triton
        except ImportError:
            _TRITON = False
    return _TRITON or None


def _check_triton(backend, device):
    """Whether the Triton kernel renders: ``"triton"`` (an error where it cannot), or ``"auto"``
    for CUDA tensors where triton imports (and its interpreter is off)."""
    on_cuda = device.type == "cuda"
    if backend == "auto":  # GEOMAP_TRITON=0 keeps CUDA tensors on the torch path
        usable = on_cuda and os.environ.get("GEOMAP_TRITON", "1") != "0" and _triton_module() is not None
        return usable and not _triton_module().INTERPRETED
    mod = _triton_module()
    if mod is None:
        raise RuntimeError("backend: 'triton' needs triton (pip install triton), which could not be imported")
    if mod.INTERPRETED and on_cuda:
        raise ValueError("backend: 'triton' under Triton's interpreter (TRITON_INTERPRET=1) renders CPU tensors, "
                         f"got a tensor on {device}")
    if not mod.INTERPRETED and not on_cuda:
        raise ValueError(f"backend: 'triton' renders CUDA tensors (CPU tensors only under Triton's interpreter, "
                         f"TRITON_INTERPRET=1 set before triton is imported), got a tensor on {device}")
    return True


def _check_backend(backend, device):
    """Which fused kernel renders: ``"kernel"`` (the CPU kernel: ``"auto"`` on CPU when numba
    imports, or ``"kernel"``, CPU only), ``"triton"`` (``"triton"``, or ``"auto"`` on CUDA when
    triton imports), else ``False`` (the torch path; always for ``"torch"``)."""
    if backend not in _BACKENDS:
        raise ValueError(f"backend: expected one of {_BACKENDS}, got {backend!r}")
    if backend == "torch":
        return False
    if backend in ("auto", "triton") and _check_triton(backend, device):
        return "triton"
    on_cpu = device.type == "cpu"
    if backend == "kernel":
        if not on_cpu:
            raise ValueError(f"backend: 'kernel' renders CPU tensors only, got a tensor on {device}")
        if _kernel_module() is None:
            raise RuntimeError("backend: 'kernel' needs numba, which could not be imported")
        return "kernel"
    return "kernel" if on_cpu and _kernel_module() is not None else False


def _near_canvas(points, size, tau_line, tau_poly, squared):
    """Whether every point lies in the box that :func:`_clip_far` leaves alone (the canvas widened
    by its size and the reach); the kernel does not clip, so ``"auto"`` leaves the other inputs to
    the torch path, which clips far-off segments exactly."""
    h, w = size
    cutoff = REACH * min(tau_line, tau_poly)
    margin = (math.sqrt(cutoff) if squared else cutoff) + max(h, w)
    x, y = points[..., 0], points[..., 1]
    return bool(((x >= -margin) & (x <= w + margin) & (y >= -margin) & (y <= h + margin)).all())


def _render(points, lengths, is_poly, size, tau_line, tau_poly, squared, line_grad="exact", backend="auto"):
    if not isinstance(squared, bool):  # "no" would be truthy
        raise TypeError(f"squared: expected True or False, got {type(squared).__name__} {squared!r}")
    n, p, _ = points.shape
    h, w = size
    use_kernel = _check_backend(backend, points.device)
    if n == 0 or p == 0:
        return points.new_zeros((n, h, w))
    if lengths is None:
        lengths = torch.full((n,), p, dtype=torch.long, device=points.device)
    orig = points.dtype
    if orig not in (torch.float32, torch.float64):
        points = points.float()
    if use_kernel and backend == "auto":
        use_kernel = use_kernel if _near_canvas(points, (h, w), tau_line, tau_poly, squared) else False
    if use_kernel == "triton":
        tri = _triton_module()
        args = (points, lengths, is_poly, (h, w), tau_line, tau_poly, bool(squared))
        if torch.is_grad_enabled() and points.requires_grad:
            out = tri.TritonRaster.apply(*args, line_grad, REACH, _CAP_MARGIN)
        else:
            out = tri.forward(*args, REACH, _CAP_MARGIN)
    elif use_kernel:
        kern = _kernel_module()
        if torch.is_grad_enabled() and points.requires_grad:
            out = kern.KernelRaster.apply(points, lengths, is_poly, (h, w), tau_line, tau_poly, bool(squared),
                                          line_grad, REACH, _CAP_MARGIN)
        else:
            out, _ = kern.forward(points, lengths, is_poly, (h, w), tau_line, tau_poly, bool(squared), False,
                                  REACH, _CAP_MARGIN)
    elif torch.is_grad_enabled() and points.requires_grad:
        out = _SoftRaster.apply(points, lengths, is_poly, (h, w), tau_line, tau_poly, bool(squared), line_grad)
    else:
        with torch.no_grad():
            out, _ = _forward(points.detach(), lengths, is_poly, (h, w), tau_line, tau_poly, bool(squared), False)
    return out.to(orig)


def _prepare(points, size, lengths, name_tau, tau):
    points = check_points(points, "points", min_points=0)
    h, w = check_size(size, "size")
    tau = check_positive(tau, name_tau)
    batch = tuple(points.shape[:-2])
    p = points.shape[-2]
    lengths = check_lengths(lengths, batch, p, points.device, "lengths")
    flat = points.reshape(math.prod(batch), p, 2)
    flat_len = None if lengths is None else lengths.reshape(-1)
    return flat, flat_len, (h, w), tau, batch


def _check_elements(points, labels, size, classes, tau_line, tau_polygon, lengths, line_grad):
    """The arguments of :func:`render_elements`, checked: ``points, is_poly, (H, W),
    (tau_line, tau_polygon), lengths, line_grad``."""
    points = check_points(points, "points", min_points=0)
    if points.dim() != 3:
        raise ValueError(f"points: expected shape (N, P, 2), got shape {tuple(points.shape)}")
    if not isinstance(labels, torch.Tensor):
        raise TypeError(f"labels: expected an integer torch.Tensor of shape ({points.shape[0]},), "
                        f"got {type(labels).__name__}")
    if labels.dtype.is_floating_point or labels.dtype.is_complex or labels.dtype == torch.bool:
        raise TypeError(f"labels: expected an integer tensor of shape ({points.shape[0]},), got dtype {labels.dtype}")
    if tuple(labels.shape) != (points.shape[0],):
        raise ValueError(f"labels: expected shape ({points.shape[0]},) (one per element of points), "
                         f"got shape {tuple(labels.shape)}")
    check_same_device(points=points, labels=labels)
    if not isinstance(classes, ClassTable):
        raise TypeError(f"classes: expected a ClassTable, got {type(classes).__name__}")
    h, w = check_size(size, "size")
    taus = (check_positive(tau_line, "tau_line"), check_positive(tau_polygon, "tau_polygon"))
    lengths = check_lengths(lengths, (points.shape[0],), points.shape[1], points.device, "lengths")
    return points, classes.polygon_mask(labels), (h, w), taus, lengths, _check_line_grad(line_grad)


# ----------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------
def soft_polyline(points: torch.Tensor, size, tau: float = 2.0, *, lengths: torch.Tensor | None = None,
                  squared: bool = True, line_grad: str = "exact", backend: str = "auto") -> torch.Tensor:
    """Soft mask of open polylines: ``exp(-D / tau)`` (MapVR Eq. 3).

    Args:
        points: ``(..., P, 2)`` float32 or float64 vertices in pixel units (``x`` = column,
            ``y`` = row), CPU or CUDA. Pixel ``(i, j)`` is sampled at ``(j + 0.5, i + 0.5)``.
        size: ``(H, W)`` canvas size.
        tau: softness, > 0; px^2 when ``squared`` (default 2.0, a ridge of sigma 1 px), px
            otherwise.
        lengths: optional integer tensor of shape ``(...)``: element ``k`` uses its first
            ``lengths[k]`` points (the rest is padding and gets exactly zero gradient); 0 gives an
            all-zero mask, 1 a dot.
        squared: ``D`` is the squared distance to the nearest segment (default, as the public
            MapVR kernel) or the Euclidean distance.
        line_grad: ``"exact"`` (default): the true gradient ``dR/dD = -R / tau``;
            ``"public"``: the public MapVR CUDA kernel's backward ``s * R * (1 - R) / tau``
            (``s = +1`` where ``R >= 0.5``, else ``-1``), which is weaker and points the wrong way
            on the ridge. The forward values are the same.
        backend: ``"auto"`` (default), ``"torch"``, ``"kernel"`` or ``"triton"``: see Backends in the
            module documentation.

    Returns:
        ``(..., H, W)`` values in ``[0, 1]``, the dtype and device of ``points``.

    Example:
        >>> pts = torch.tensor([[1.0, 1.5], [6.0, 1.5]])
        >>> m = soft_polyline(pts, (3, 8))
        >>> m.shape, round(float(m[1, 3]), 4), round(float(m[0, 3]), 4)
        (torch.Size([3, 8]), 1.0, 0.6065)
    """
    flat, lengths, size, tau, batch = _prepare(points, size, lengths, "tau", tau)
    line_grad = _check_line_grad(line_grad)
    is_poly = torch.zeros(flat.shape[0], dtype=torch.bool, device=flat.device)
    out = _render(flat, lengths, is_poly, size, tau, tau, squared, line_grad, backend)
    return out.reshape(*batch, *size)


def soft_polygon(points: torch.Tensor, size, tau: float = 4.0, *, lengths: torch.Tensor | None = None,
                 squared: bool = True, backend: str = "auto") -> torch.Tensor:
    """Soft mask of closed rings: ``sigmoid(C * D / tau)`` (MapVR Eq. 4).

    The ring is closed from the last (valid) point to the first; ``C = +1`` inside and ``-1``
    outside by the even-odd rule. Fewer than 3 distinct points or zero area: nothing is inside.

    Args:
        points: ``(..., P, 2)`` float32 or float64 ring vertices in pixel units (``x`` =
            column, ``y`` = row), CPU or CUDA.
        size: ``(H, W)`` canvas size.
        tau: softness, > 0 (px^2 when ``squared``, default 4.0).
        lengths: optional integer tensor of shape ``(...)``: element ``k`` uses its first
            ``lengths[k]`` points; 0 gives an all-zero mask.
        squared: squared (default) or Euclidean distance to the nearest boundary segment.
        backend: ``"auto"`` (default), ``"torch"``, ``"kernel"`` or ``"triton"``: see Backends in the
            module documentation.

    Returns:
        ``(..., H, W)`` values in ``[0, 1]``, the dtype and device of ``points``.

    Example:
        >>> sq = torch.tensor([[2.0, 2.0], [8.0, 2.0], [8.0, 8.0], [2.0, 8.0]])
        >>> m = soft_polygon(sq, (10, 10))
        >>> round(float(m[5, 5]), 4), round(float(m[0, 0]), 4), round(float(m[5, 2]), 4)
        (0.8267, 0.2451, 0.5156)
    """
    flat, lengths, size, tau, batch = _prepare(points, size, lengths, "tau", tau)
    is_poly = torch.ones(flat.shape[0], dtype=torch.bool, device=flat.device)
    out = _render(flat, lengths, is_poly, size, tau, tau, squared, backend=backend)
    return out.reshape(*batch, *size)


def render_elements(points: torch.Tensor, labels: torch.Tensor, size, *, classes: ClassTable = DEFAULT_CLASSES,
                    tau_line: float = 2.0, tau_polygon: float = 4.0, lengths: torch.Tensor | None = None,
                    squared: bool = True, line_grad: str = "exact", backend: str = "auto") -> torch.Tensor:
    """Render a batch of mixed-class elements, each as a line or a polygon by its class.

    One sparse pass over the whole batch: ``classes.geometry(label)`` chooses
    :func:`soft_polyline` (``tau_line``) or :func:`soft_polygon` (``tau_polygon``) semantics.

    Args:
        points: ``(N, P, 2)`` float vertices in pixel units.
        labels: ``(N,)`` integer class ids of ``classes``; an unknown id is a ``ValueError``.
        size: ``(H, W)`` canvas size.
        classes: the class table (default: 0 divider line, 1 ped_crossing polygon, 2 boundary line).
        tau_line: softness of line classes, > 0.
        tau_polygon: softness of polygon classes, > 0.
        lengths: optional ``(N,)`` integer valid point counts.
        squared: squared (default) or Euclidean distance.
        line_grad: gradient of the line classes, ``"exact"`` (default) or ``"public"`` (the
            public MapVR kernel's formula, see :func:`soft_polyline`); polygons are exact.
        backend: ``"auto"`` (default), ``"torch"``, ``"kernel"`` or ``"triton"``: see Backends in the
            module documentation.

    Returns:
        ``(N, H, W)`` soft masks.

    Example:
        >>> pts = torch.tensor([[[1.0, 1.0], [5.0, 1.0], [5.0, 5.0], [1.0, 5.0]]] * 2)
        >>> m = render_elements(pts, torch.tensor([0, 1]), (6, 6))
        >>> round(float(m[0, 3, 3]), 4), round(float(m[1, 3, 3]), 4)
        (0.3247, 0.637)
    """
    points, is_poly, size, taus, lengths, line_grad = _check_elements(points, labels, size, classes, tau_line,
                                                                      tau_polygon, lengths, line_grad)
    return _render(points, lengths, is_poly, size, *taus, squared, line_grad, backend)
