"""Fused CPU kernel of the soft rasterizers (numba): the torch path's math in one pass per element.

Per element, per segment and row, the column span of the segment's region (its slab, its end cap
cut behind the next segment and, where needed, its start cap: the same intervals as the torch
path, with the same reach ``D <= REACH * tau``) is scanned once; every candidate updates the
minimum ``D`` and the nearest segment of its pixel in the element's box (strictly smaller only:
ties keep the smaller segment index). The values are then written in place (lines
``exp(-D / tau)``, polygons ``sigmoid(C * D / tau)`` with the even-odd parity from scanline
crossings). With gradients, the nearest segment and the parity of every box pixel are kept as one
``int32`` code (``2 * segment + inside``, ``-1`` outside the band); backward recomputes ``D``,
``t`` and ``e = p - q`` of each band pixel from it and adds into the two endpoints. Without
gradients no segment is tracked.

Arithmetic is float64 for float32 and float64 inputs (float32 results are rounded once), except
the shoelace area, which is summed in the input dtype so that zero-area rings are detected as
the torch path detects them. Elements are independent: the loops release the GIL (``nogil``) and
split over elements when more than one thread is asked for.
"""
from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
import torch

_BIG = 1e30
_NF = 11  # fields of the segment table (see _segment_table)


@numba.njit(cache=True, nogil=True)
def _seg_count(length, poly):
    if poly:
        return length
    if length >= 2:
        return length - 1
    return min(length, 1)


@numba.njit(cache=True, nogil=True)
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@numba.njit(cache=True, nogil=True)
def _segment_table(pts, k, length, poly, rad, h, w, tab, box):
    """Fill ``tab (S, 11)`` (``0.5 - a_x, a_y, d_x, d_y, |d|^2, 1 / |d|^2, d_x / |d|^2``, start
    cap, next unit direction ``e_x, e_y``, ``0.5 - (0.5 - a_x)``) and ``box (S, 4)`` (the rows
    ``i0, i1`` and columns ``c0, c1`` within reach, clipped); returns the segment count ``S``."""
    ns = _seg_count(length, poly)
    for s in range(ns):
        bi = s + 1 if s + 1 < length else 0
        ax, ay = np.float64(pts[k, s, 0]), np.float64(pts[k, s, 1])
        dx, dy = np.float64(pts[k, bi, 0]) - ax, np.float64(pts[k, bi, 1]) - ay
        len2 = dx * dx + dy * dy
        inv = 1.0 / len2 if len2 > 0 else 0.0
        tab[s, 0] = 0.5 - ax
        tab[s, 1] = ay
        tab[s, 2] = dx
        tab[s, 3] = dy
        tab[s, 4] = len2
        tab[s, 5] = inv
        tab[s, 6] = dx * inv
        tab[s, 10] = 0.5 - tab[s, 0]
        bx, by = ax + dx, ay + dy
        box[s, 0] = max(int(math.ceil(_clip(min(ay, by) - rad - 0.5, -1.0, h))), 0)
        box[s, 1] = min(int(math.floor(_clip(max(ay, by) + rad - 0.5, -1.0, h))), h - 1)
        box[s, 2] = max(int(math.ceil(_clip(min(ax, bx) - rad - 0.5, -1.0, w))), 0)
        box[s, 3] = min(int(math.floor(_clip(max(ax, bx) + rad - 0.5, -1.0, w))), w - 1)
    for s in range(ns):
        prev = s - 1 if s > 0 else ns - 1
        tab[s, 7] = 1.0 if ((s == 0 and not poly) or tab[prev, 4] <= 0) else 0.0
        nxt = s + 1 if s + 1 < ns else (0 if poly else -1)
        tab[s, 8] = 0.0
        tab[s, 9] = 0.0
        if nxt >= 0 and tab[s, 4] > 0 and tab[nxt, 4] > 0:
            rs = 1.0 / math.sqrt(tab[nxt, 4])
            tab[s, 8] = tab[nxt, 2] * rs
            tab[s, 9] = tab[nxt, 3] * rs
    return ns


@numba.njit(cache=True, nogil=True)
def _row_interval(wy, dx, dy, r, len2, first, enx, eny, margin):
    """Interval ``[lo, hi]`` of ``u = x - a_x`` where row offset ``wy`` meets the segment's region:
    slab, end cap cut behind the next segment, start cap when ``first`` (empty: ``lo > hi``)."""
    deg = len2 <= 0
    length = math.sqrt(len2)
    wdy = wy * dy
    nzx, nzy = dx != 0, dy != 0
    idx = 1.0 / dx if nzx else 1.0
    idy = 1.0 / dy if nzy else 1.0
    ua = -wdy * idx
    ub = (len2 - wdy) * idx
    t_in = wdy >= 0 and wdy <= len2
    if nzx:
        lo_t, hi_t = min(ua, ub), max(ua, ub)
    else:
        lo_t, hi_t = (-_BIG, _BIG) if t_in else (_BIG, -_BIG)
    s1 = (wy * dx - r * length) * idy
    s2 = (wy * dx + r * length) * idy
    if nzy:
        lo_s, hi_s = min(s1, s2), max(s1, s2)
    else:
        lo_s, hi_s = (-_BIG, _BIG) if abs(wy) <= r else (_BIG, -_BIG)
    lo, hi = (_BIG, -_BIG) if deg else (max(lo_t, lo_s), min(hi_t, hi_s))
    hb2 = r * r - (wy - dy) * (wy - dy)
    hb = math.sqrt(max(hb2, 0.0))
    lo_b, hi_b = dx - hb, dx + hb
    if not (deg or dx <= 0):
        lo_b = max(lo_b, ub)
    if not (deg or dx >= 0):
        hi_b = min(hi_b, ub)
    has_e = enx != 0 or eny != 0
    cn = (wy - dy) * eny - margin
    bound = dx - cn / (enx if enx != 0 else 1.0)
    if has_e and enx > 0:
        hi_b = min(hi_b, bound)
    if has_e and enx < 0:
        lo_b = max(lo_b, bound)
    if hb2 >= 0 and (deg or nzx or wdy >= len2) and not (has_e and enx == 0 and cn > 0) and lo_b <= hi_b:
        lo, hi = min(lo, lo_b), max(hi, hi_b)
    ha2 = r * r - wy * wy
    if first and ha2 >= 0 and (deg or nzx or wdy <= 0):
        ha = math.sqrt(max(ha2, 0.0))
        lo_a = -ha if (deg or dx >= 0) else max(-ha, ua)
        hi_a = ha if (deg or dx <= 0) else min(ha, ua)
        lo, hi = min(lo, lo_a), max(hi, hi_a)
    eps = 1e-6 * (1.0 + r)
    return lo - eps, hi + eps


@numba.njit(cache=True, nogil=True)
def _element_box(box, ns):
    """Union ``(r0, r1, c0, c1)`` of the live segment boxes (empty: ``r0 > r1``)."""
    r0, r1, c0, c1 = 1 << 40, -1, 1 << 40, -1
    for s in range(ns):
        if box[s, 1] >= box[s, 0] and box[s, 3] >= box[s, 2]:
            r0, r1 = min(r0, box[s, 0]), max(r1, box[s, 1])
            c0, c1 = min(c0, box[s, 2]), max(c1, box[s, 3])
    return r0, r1, c0, c1


@numba.njit(cache=True, nogil=True, inline="always")
def _seg_dist(wx, wy, beta, alpha, dx, dy, squared):
    """``D`` of the point ``(wx, wy)`` (relative to the segment start) to the segment ``(dx, dy)``:
    the projection ``t = clip(beta + wx * alpha, 0, 1)`` (``beta`` carries the row's ``wy`` term),
    squared or Euclidean."""
    t = min(max(beta + wx * alpha, 0.0), 1.0)
    ex = wx - t * dx
    ey = wy - t * dy
    dd = ex * ex + ey * ey
    if not squared:
        dd = math.sqrt(dd)
    return dd


@numba.njit(cache=True, nogil=True, inline="always")
def _span_min(drow, j0, c0x, beta, alpha, dx, dy, wy, squared):
    """``drow[j] = min(drow[j], D)`` of the columns ``j0 + j`` of one row span (no segment tracking)."""
    for j in range(drow.shape[0]):
        drow[j] = min(drow[j], _seg_dist((j0 + j) + c0x, wy, beta, alpha, dx, dy, squared))


@numba.njit(cache=True, nogil=True, inline="always")
def _span_track(drow, srow, j0, c0x, beta, alpha, dx, dy, wy, squared, s):
    """As :func:`_span_min`, and ``srow[j] = s`` where ``D`` is strictly smaller."""
    for j in range(drow.shape[0]):
        dd = _seg_dist((j0 + j) + c0x, wy, beta, alpha, dx, dy, squared)
        better = dd < drow[j]
        drow[j] = dd if better else drow[j]
        srow[j] = s if better else srow[j]


@numba.njit(cache=True, nogil=True)
def _min_distance(tab, box, ns, rad, squared, margin, w, r0, c0, dmin, smin, track):
    """Scan every segment's (row, column span) once: ``dmin`` (box-shaped) gets the nearest ``D``,
    ``smin`` its segment when ``track`` (strict ``<``: ties keep the smaller index)."""
    for s in range(ns):
        if box[s, 1] < box[s, 0] or box[s, 3] < box[s, 2]:
            continue
        c0x, ay, dx, dy, len2 = tab[s, 0], tab[s, 1], tab[s, 2], tab[s, 3], tab[s, 4]
        inv, alpha, first, enx, eny, axr = tab[s, 5], tab[s, 6], tab[s, 7] > 0, tab[s, 8], tab[s, 9], tab[s, 10]
        for i in range(box[s, 0], box[s, 1] + 1):
            wy = (i + 0.5) - ay
            lo, hi = _row_interval(wy, dx, dy, rad, len2, first, enx, eny, margin)
            # (clipped to the segment's box: beyond it a pixel is out of reach)
            j0 = max(int(math.ceil(_clip(axr + lo - 0.5, -1.0, w))), box[s, 2])
            j1 = min(int(math.floor(_clip(axr + hi - 0.5, -1.0, w))), box[s, 3])
            if j1 < j0:
                continue
            beta = wy * dy * inv
            drow = dmin[i - r0, j0 - c0:j1 + 1 - c0]
            if track:
                _span_track(drow, smin[i - r0, j0 - c0:j1 + 1 - c0], j0, c0x, beta, alpha, dx, dy, wy, squared, s)
            else:
                _span_min(drow, j0, c0x, beta, alpha, dx, dy, wy, squared)


@numba.njit(cache=True, nogil=True)
def _parity(pts, k, length, ns, h, w, inside):
    """Even-odd inside mask of ring ``k`` into ``inside (H, W)`` (0/1); False when its shoelace
    area (summed in the input dtype) is exactly 0 (then nothing is inside, ``inside`` untouched)."""
    area2 = pts[k, 0, 0] - pts[k, 0, 0]
    for s in range(ns):
        bi = s + 1 if s + 1 < length else 0
        area2 += pts[k, s, 0] * pts[k, bi, 1] - pts[k, bi, 0] * pts[k, s, 1]
    if not area2 != 0:
        return False
    inside[:, :] = 0
    for s in range(ns):
        bi = s + 1 if s + 1 < length else 0
        ax, ay = np.float64(pts[k, s, 0]), np.float64(pts[k, s, 1])
        bx, by = np.float64(pts[k, bi, 0]), np.float64(pts[k, bi, 1])
        i0 = max(int(math.ceil(_clip(min(ay, by) - 0.5, -1.0, h))), 0)
        i1 = min(int(math.ceil(_clip(max(ay, by) - 0.5, -1.0, h + 1.0))), h) - 1
        for i in range(i0, i1 + 1):
            xc = ax + ((i + 0.5) - ay) * (bx - ax) / (by - ay)
            col = max(int(math.floor(_clip(xc - 0.5, -2.0, w))) + 1, 0)
            if col < w:
                inside[i, col] ^= 1
    for i in range(h):
        acc = 0
        for j in range(w):
            acc ^= inside[i, j]
            inside[i, j] = acc
    return True


@numba.njit(cache=True, nogil=True)
def _write_values(out, k, poly, tau, inside, has_inside, dmin, smin, r0, c0, track, code, code_box):
    """Values of element ``k`` over the canvas: outside the band 0 (line) or the parity (polygon);
    in it ``exp(-D / tau)`` or ``sigmoid(C * D / tau)``. With ``track`` the box's codes too."""
    h, w = out.shape[1], out.shape[2]
    bh, bw = dmin.shape[0], dmin.shape[1]
    par_map = poly and has_inside
    for i in range(h):
        orow = out[k, i]
        if par_map:
            orow[:] = inside[i]
        else:
            orow[:] = 0
        if i < r0 or i >= r0 + bh:
            continue
        drow = dmin[i - r0]
        base = code_box + (i - r0) * bw
        for jj in range(bw):
            dd = drow[jj]
            par = inside[i, c0 + jj] if par_map else 0
            if dd < math.inf:
                if poly:
                    orow[c0 + jj] = 1.0 / (1.0 + math.exp(-(((2.0 * par - 1.0) * dd) / tau)))
                else:
                    orow[c0 + jj] = math.exp(-dd / tau)
                if track:
                    code[base + jj] = 2 * smin[i - r0, jj] + par
            elif track:
                code[base + jj] = -1


@numba.njit(cache=True, nogil=True)
def _forward_range(pts, lengths, is_poly, tau_line, tau_poly, squared, reach, margin, track,
                   out, code, code_off, bbox, k0, k1):
    """Render elements ``k0 .. k1 - 1`` into ``out (N, H, W)``; with ``track`` their box codes go
    to ``code`` (flat, row-major: element ``k``'s box starts at ``code_off[k]``) and boxes to ``bbox``."""
    n, p = pts.shape[0], pts.shape[1]
    h, w = out.shape[1], out.shape[2]
    tab = np.empty((max(p, 1), _NF))
    box = np.empty((max(p, 1), 4), np.int64)
    inside = np.zeros((h, w), np.uint8)
    dbuf = np.empty(h * w)  # scratch of the element boxes (reused)
    sbuf = np.empty(h * w if track else 1, np.int32)
    for k in range(k0, k1):
        length, poly = lengths[k], is_poly[k]
        tau = tau_poly if poly else tau_line
        rad = math.sqrt(reach * tau) if squared else reach * tau
        ns = _segment_table(pts, k, length, poly, rad, h, w, tab, box)
        r0, r1, c0, c1 = _element_box(box, ns)
        bh, bw = max(r1 - r0 + 1, 0), max(c1 - c0 + 1, 0)
        dmin = dbuf[:bh * bw].reshape((bh, bw))
        dmin[:, :] = math.inf
        smin = sbuf[:bh * bw].reshape((bh, bw)) if track else sbuf[:1].reshape((1, 1))
        _min_distance(tab, box, ns, rad, squared, margin, w, r0, c0, dmin, smin, track)
        has_inside = _parity(pts, k, length, ns, h, w, inside) if poly else False
        cb = 0
        if track:
            bbox[k, 0], bbox[k, 1], bbox[k, 2], bbox[k, 3] = r0, r1, c0, c1
            cb = code_off[k]
        _write_values(out, k, poly, tau, inside, has_inside, dmin, smin, r0, c0, track, code, cb)


@numba.njit(cache=True, nogil=True)
def _box_sizes(pts, lengths, is_poly, tau_line, tau_poly, squared, reach, h, w, sizes):
    """Pixel count ``(N,)`` of every element's box (0 when empty)."""
    p = pts.shape[1]
    tab = np.empty((max(p, 1), _NF))
    box = np.empty((max(p, 1), 4), np.int64)
    for k in range(pts.shape[0]):
        tau = tau_poly if is_poly[k] else tau_line
        rad = math.sqrt(reach * tau) if squared else reach * tau
        ns = _segment_table(pts, k, lengths[k], is_poly[k], rad, h, w, tab, box)
        r0, r1, c0, c1 = _element_box(box, ns)
        sizes[k] = max(r1 - r0 + 1, 0) * max(c1 - c0 + 1, 0)


@numba.njit(cache=True, nogil=True)
def _backward_range(pts, lengths, is_poly, tau_line, tau_poly, squared, public, code, code_off, bbox,
                    grad_out, grad, k0, k1):
    """Add the gradient of ``sum(grad_out * out)`` w.r.t. the points of elements ``k0 .. k1 - 1``
    into ``grad (N, P, 2)``, recomputing ``D``, ``t`` and ``e`` of each band pixel from its code."""
    p = pts.shape[1]
    tab = np.empty((max(p, 1), _NF))
    box = np.empty((max(p, 1), 4), np.int64)
    acc = np.empty((max(p, 1), 2))
    for k in range(k0, k1):
        length, poly = lengths[k], is_poly[k]
        tau = tau_poly if poly else tau_line
        ns = _segment_table(pts, k, length, poly, 0.0, 1, 1, tab, box)
        acc[:, :] = 0.0
        r0, r1, c0, c1 = bbox[k, 0], bbox[k, 1], bbox[k, 2], bbox[k, 3]
        bw = c1 - c0 + 1
        for i in range(r0, r1 + 1):
            base = code_off[k] + (i - r0) * bw - c0
            for j in range(c0, c1 + 1):
                cd = code[base + j]
                if cd < 0:
                    continue
                s = cd >> 1
                c0x, ay, dx, dy = tab[s, 0], tab[s, 1], tab[s, 2], tab[s, 3]
                wy = (i + 0.5) - ay
                wx = j + c0x
                t = min(max(wy * dy * tab[s, 5] + wx * tab[s, 6], 0.0), 1.0)
                ex = wx - t * dx
                ey = wy - t * dy
                dd = ex * ex + ey * ey
                if not squared:
                    dd = math.sqrt(dd)
                if poly:
                    cs = 2.0 * (cd & 1) - 1.0
                    r = 1.0 / (1.0 + math.exp(-((cs * dd) / tau)))
                    coef = cs * r * (1.0 - r) / tau
                elif public:
                    r = math.exp(-dd / tau)
                    coef = (1.0 if r >= 0.5 else -1.0) * r * (1.0 - r) / tau
                else:
                    coef = -math.exp(-dd / tau) / tau
                if squared:
                    wgt = 2.0 * coef
                else:
                    wgt = coef / dd if dd > 0 else 0.0
                g = np.float64(grad_out[k, i, j])
                fx, fy = g * (wgt * ex), g * (wgt * ey)
                bi = s + 1 if s + 1 < length else 0
                acc[s, 0] += fx * (t - 1.0)
                acc[s, 1] += fy * (t - 1.0)
                acc[bi, 0] += fx * (-t)
                acc[bi, 1] += fy * (-t)
        for q in range(p):
            grad[k, q, 0] = acc[q, 0]
            grad[k, q, 1] = acc[q, 1]


# ----------------------------------------------------------------------------------------
# torch glue
# ----------------------------------------------------------------------------------------
_THREADS = 1
"""Elements are split over this many threads (default 1: see :func:`set_threads`)."""


def set_threads(n: int) -> int:
    """Set the number of threads the kernel splits the elements over.

    Args:
        n: a positive thread count.

    Returns:
        The previous count.

    Example:
        >>> old = set_threads(2)
        >>> set_threads(old)
        2
    """
    global _THREADS
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"n: expected a positive int, got {n!r}")
    old, _THREADS = _THREADS, n
    return old


def _ranges(n):
    """Element ranges for the threads (contiguous, about equal)."""
    t = max(1, min(_THREADS, n))
    cuts = [round(i * n / t) for i in range(t + 1)]
    return list(zip(cuts[:-1], cuts[1:]))


def _run(fn, ranges, *args):
    if len(ranges) == 1:
        fn(*args, *ranges[0])
        return
    with ThreadPoolExecutor(len(ranges)) as ex:
        for f in [ex.submit(fn, *args, k0, k1) for k0, k1 in ranges]:
            f.result()


def forward(points, lengths, is_poly, size, tau_line, tau_poly, squared, track, reach, margin):
    """Render ``points (N, P, 2)`` (CPU, float32/float64) with ``lengths (N,)`` valid points and
    ``is_poly (N,)`` bool (ring or line); ``reach`` in units of tau, ``margin`` the end-cap margin.

    Returns:
        ``out (N, H, W)`` and, with ``track``, ``(code, code_off, bbox)`` for :func:`backward`
        (``None`` otherwise).

    Example:
        >>> pts = torch.tensor([[[1.0, 1.5], [6.0, 1.5]]])
        >>> out, _ = forward(pts, torch.tensor([2]), torch.tensor([False]), (3, 8), 2.0, 4.0, True, False, 28.0, 0.1)
        >>> round(float(out[0, 1, 3]), 4), round(float(out[0, 0, 3]), 4)
        (1.0, 0.6065)
    """
    h, w = size
    pts = points.detach().contiguous().numpy()
    ln = lengths.detach().to(torch.int64).contiguous().numpy()
    pl = is_poly.detach().contiguous().numpy()
    n = pts.shape[0]
    out = torch.empty((n, h, w), dtype=points.dtype)
    args = (pts, ln, pl, float(tau_line), float(tau_poly), bool(squared), float(reach))
    if track:
        sizes = np.zeros(n, np.int64)
        _box_sizes(*args, h, w, sizes)
        code_off = np.cumsum(sizes) - sizes
        code = np.empty(max(int(sizes.sum()), 1), np.int32)
        bbox = np.zeros((n, 4), np.int64)
    else:
        code, code_off, bbox = np.empty(1, np.int32), np.zeros(1, np.int64), np.zeros((1, 4), np.int64)
    _run(_forward_range, _ranges(n), *args, float(margin), bool(track), out.numpy(), code, code_off, bbox)
    return out, ((code, code_off, bbox) if track else None)


def backward(points, lengths, is_poly, tau_line, tau_poly, squared, line_grad, saved, grad_out):
    """Gradient ``(N, P, 2)`` of ``sum(grad_out * out)`` w.r.t. ``points``; ``saved`` is what
    :func:`forward` returned with ``track``, ``grad_out`` is ``(N, H, W)``.

    Example:
        >>> pts = torch.tensor([[[1.0, 1.5], [6.0, 1.5]]])
        >>> args = (pts, torch.tensor([2]), torch.tensor([False]))
        >>> out, saved = forward(*args, (3, 8), 2.0, 4.0, True, True, 28.0, 0.1)
        >>> g = backward(*args, 2.0, 4.0, True, "exact", saved, torch.ones_like(out))
        >>> g.shape, abs(float(g[0, :, 1].sum())) < 1e-6  # the canvas is symmetric about y = 1.5
        (torch.Size([1, 2, 2]), True)
    """
    code, code_off, bbox = saved
    pts = points.detach().contiguous().numpy()
    ln = lengths.detach().to(torch.int64).contiguous().numpy()
    pl = is_poly.detach().contiguous().numpy()
    g = grad_out.detach().to(points.dtype).contiguous().numpy()
    grad = torch.empty(points.shape, dtype=points.dtype)
    _run(_backward_range, _ranges(pts.shape[0]), pts, ln, pl, float(tau_line), float(tau_poly), bool(squared),
         line_grad == "public", code, code_off, bbox, g, grad.numpy())
    return grad


class KernelRaster(torch.autograd.Function):
    """The kernel as an autograd function (once differentiable)."""

    @staticmethod
    def forward(ctx, points, lengths, is_poly, size, tau_line, tau_poly, squared, line_grad, reach, margin):
        out, saved = forward(points, lengths, is_poly, size, tau_line, tau_poly, squared, True, reach, margin)
        ctx.save_for_backward(points, lengths, is_poly)
        ctx.saved = saved
        ctx.params = (tau_line, tau_poly, squared, line_grad)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        points, lengths, is_poly = ctx.saved_tensors
        grad = backward(points, lengths, is_poly, *ctx.params, ctx.saved, grad_out)
        return grad, None, None, None, None, None, None, None, None, None


def default_threads() -> int:
    """Threads from the environment variable ``GEOMAP_KERNEL_THREADS`` (default 1).

    Example:
        >>> default_threads() >= 1
        True
    """
    try:
        return max(1, int(os.environ.get("GEOMAP_KERNEL_THREADS", "1")))
    except ValueError:
        return 1


_THREADS = default_threads()
