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
- points far off the canvas are fine (their band is clipped to the canvas).

Subgradients: where two segments are exactly equally near, the one with the smaller index
(segment ``k`` joins points ``k`` and ``k + 1``; the polygon's closing segment has index
``L - 1``) gets the gradient (where the tie is at a vertex the two segments share, both give
the same gradient). With ``squared=False`` the gradient at ``D = 0`` is 0.
"""
from __future__ import annotations

import math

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


def _parity(seg_n, a, b, is_poly, size, dtype):
    """Even-odd inside mask ``(Np, H, W)`` (uint8 0/1) of the polygon elements, and their ranks."""
    h, w = size
    dev = a.device
    n_el = is_poly.numel()
    poly_rank = torch.cumsum(is_poly.long(), 0) - 1
    n_poly = int(is_poly.sum())
    cross = a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]
    area2 = torch.zeros(n_el, dtype=a.dtype, device=dev).index_add_(0, seg_n, cross)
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


def _candidates(pairs, dtype, squared, with_seg=True):
    """Evaluate the candidates of a chunk of (segment, row) pairs: their pixel index, segment
    (``None`` unless ``with_seg``) and ``D``. Candidates a little beyond the reach are kept:
    their values are exact too."""
    ncol, base, comp_base, pseg, pf = pairs
    dev = ncol.device
    total = int(ncol.sum())
    cpair = torch.repeat_interleave(torch.arange(ncol.numel(), device=dev), ncol, output_size=total)
    ar = torch.arange(total, device=dev)
    ci = torch.stack([base, comp_base, pseg] if with_seg else [base, comp_base], 1).index_select(0, cpair)
    col = ci[:, 0] + ar
    comp = ci[:, 1] + ar
    cseg = ci[:, 2] if with_seg else None
    del ci, ar
    cf = pf.index_select(0, cpair)
    del cpair
    dd = _distance(col, cf[:, 0], cf[:, 1], cf[:, 2], cf[:, 3], cf[:, 4], cf[:, 5], dtype, squared)[0]
    return comp, cseg, dd


def _distance(col, c0, dx, dy, wy, alpha, beta, dtype, squared):
    """``D``, ``t`` and ``e = p - q`` for pixel columns ``col`` (the same arithmetic everywhere):
    ``w_x = col + (0.5 - a_x)``, ``t = clamp(w_x * d_x / |d|^2 + w_y * d_y / |d|^2, 0, 1)``."""
    wx = col.to(dtype) + c0
    t = torch.addcmul(beta, wx, alpha).clamp_(0, 1)
    ex = torch.addcmul(wx, t, dx, value=-1)
    ey = torch.addcmul(wy, t, dy, value=-1)
    dd = torch.addcmul(ex * ex, ey, ey)
    if not squared:
        dd = torch.sqrt(dd)
    return dd, t, ex, ey


def _values_in_place(out, n, seg_n, a, b, is_poly, size, tau_line, tau_poly):
    """Map ``out (N * H * W,)``, the nearest ``D`` of every pixel (``inf`` where no segment
    reaches), in place to the values: ``exp(-D / tau)`` for lines (``exp(-inf) = 0``),
    ``sigmoid(C * D / tau)`` for polygons (``sigmoid(+-inf)`` is exactly the even-odd parity).
    The distances are those of the band path bit for bit; the values may differ from it in the
    last bit (torch's vectorized and scalar exp/sigmoid kernels)."""
    h, w = size
    hw = h * w
    out = out.view(n, hw)
    if not bool(is_poly.any()):
        return out.div_(-tau_line).exp_().view(n, h, w)
    inside, _ = _parity(seg_n, a, b, is_poly, size, out.dtype)
    sign = inside.view(-1, hw).to(out.dtype).mul_(2).sub_(1)
    if bool(is_poly.all()):
        return out.mul_(sign).div_(tau_poly).sigmoid_().view(n, h, w)
    poly_el = is_poly.nonzero().squeeze(1)
    line_el = (~is_poly).nonzero().squeeze(1)
    poly = out.index_select(0, poly_el).mul_(sign).div_(tau_poly).sigmoid_()
    line = out.index_select(0, line_el).div_(-tau_line).exp_()
    out.index_copy_(0, poly_el, poly).index_copy_(0, line_el, line)
    return out.view(n, h, w)


def _forward(points, lengths, is_poly, size, tau_line, tau_poly, squared, need_grad, line_grad="exact"):
    """Render ``points (N, P, 2)``; returns ``out (N, H, W)`` and what backward needs.

    ``line_grad`` chooses the line coefficient ``dR/dD`` saved for backward: ``"exact"``
    ``-R / tau``; ``"public"`` the public MapVR kernel's ``s * R * (1 - R) / tau`` with
    ``s = +1`` where ``R >= 0.5`` and ``-1`` elsewhere (forward values are the same).
    """
    n, p, _ = points.shape
    h, w = size
    hw = h * w
    dev, dtype = points.device, points.dtype
    seg_n, a_pt, b_pt, first, prev, nxt = _segments(points, lengths, is_poly)
    flat = points.reshape(-1, 2)
    a, b = flat[a_pt], flat[b_pt]
    any_poly = bool(is_poly.any())
    mixed = any_poly and not bool(is_poly.all())

    # per-segment reach: cutoff in D units and radius in px
    if mixed:
        tau_s = torch.where(is_poly[seg_n], torch.tensor(tau_poly, dtype=dtype, device=dev),
                            torch.tensor(tau_line, dtype=dtype, device=dev))
    else:
        tau_s = torch.full_like(a[:, 0], tau_poly if any_poly else tau_line)
    cut_s = REACH * tau_s
    rad_s = torch.sqrt(cut_s) if squared else cut_s
    d = b - a
    len2 = (d * d).sum(-1)
    inv_len2 = torch.where(len2 > 0, 1.0 / torch.where(len2 > 0, len2, torch.ones_like(len2)),
                           torch.zeros_like(len2))

    # pixel box within reach of each segment (clipped to the canvas)
    lo = torch.minimum(a, b) - rad_s[:, None]
    hi = torch.maximum(a, b) + rad_s[:, None]
    c0 = torch.ceil((lo[:, 0] - 0.5).clamp(-1, w)).long().clamp(min=0)
    c1 = torch.floor((hi[:, 0] - 0.5).clamp(-1, w)).long().clamp(max=w - 1)
    i0 = torch.ceil((lo[:, 1] - 0.5).clamp(-1, h)).long().clamp(min=0)
    i1 = torch.floor((hi[:, 1] - 0.5).clamp(-1, h)).long().clamp(max=h - 1)
    live = (c1 >= c0) & (i1 >= i0)
    nrow = torch.where(live, i1 - i0 + 1, torch.zeros_like(i0))

    # the start cap belongs to a line's first segment and to a segment after a zero-length one
    # (so that exact ties at repeated points go to the smaller segment index, as documented)
    start_cap = first | (len2 <= 0).index_select(0, prev)
    # unit direction of the next segment (0 where there is none, or either is zero-length): the
    # end cap is only needed behind it (see _row_interval)
    nx = nxt.clamp(min=0)
    use_next = (nxt >= 0) & (len2 > 0) & (len2.index_select(0, nx) > 0)
    e_next = d.index_select(0, nx) * torch.where(use_next, torch.rsqrt(len2.index_select(0, nx).clamp(min=1e-300)),
                                                 torch.zeros_like(len2))[:, None]
    seg_flt = torch.stack([0.5 - a[:, 0], a[:, 1], d[:, 0], d[:, 1], rad_s, inv_len2, d[:, 0] * inv_len2,
                           len2, start_cap.to(dtype), e_next[:, 0], e_next[:, 1]], 1)

    # (segment, row) pairs and the column interval, on that row, of the segment's region: its
    # slab (projection inside the segment, within `rad` of it) and its end cap (within `rad` of
    # the end point, beyond it), plus the start cap where needed (see above). Every pixel
    # within reach is in the region of (one of) its nearest segment(s): where the start point
    # is nearest, the previous segment's end cap holds it. A zero-length segment is a disk.
    pseg, local = _expand(nrow)
    row = i0.index_select(0, pseg) + local
    c0x, ay, dx, dy, rad, pinv, alpha, plen2, pfirst, enx, eny = seg_flt.index_select(0, pseg).unbind(1)
    wy = row.to(dtype) + 0.5 - ay
    lo_x, hi_x = _row_interval(wy, dx, dy, rad, plen2, pfirst > 0, enx, eny)
    ax = 0.5 - c0x
    j0 = torch.ceil((ax + lo_x - 0.5).clamp(-1, w)).long().clamp(min=0)
    j1 = torch.floor((ax + hi_x - 0.5).clamp(-1, w)).long().clamp(max=w - 1)
    ncol = (j1 - j0 + 1).clamp(min=0)
    del lo_x, hi_x, ax, plen2, pfirst, rad, local, enx, eny
    cend = torch.cumsum(ncol, 0)
    total = int(cend[-1]) if cend.numel() else 0

    # pixel index of the candidates, index = base[segment] + row * stride[segment] + col, in one
    # of two layouts:
    # - "canvas", the output's own (element * H * W + row * W + col), when there are no
    #   gradients to save and the candidates are dense (_IN_PLACE_MIN_FILL per output pixel): the
    #   nearest D is reduced straight into the output and mapped to values in place;
    # - "compact" otherwise: each element's box of live segments, concatenated, rows padded to
    #   a power-of-two stride 2^esh; only the band (the pixels some segment reaches) is decoded
    #   (shifts) and written, so the work follows the ink, not the canvas.
    in_place = not need_grad and total >= _IN_PLACE_MIN_FILL * n * hw
    if in_place:
        seg_int = torch.stack([seg_n * hw, torch.full_like(seg_n, w)], 1)
        n_comp = n * hw
    else:
        big = max(h, w)
        el_box = torch.stack([torch.where(live, i0, big), torch.where(live, -i1, 1),
                              torch.where(live, c0, big), torch.where(live, -c1, 1)], 1)
        box = torch.full((n, 4), big, dtype=torch.long, device=dev).scatter_reduce_(
            0, seg_n[:, None].expand(-1, 4), el_box, "amin")
        er0, er1, ec0, ec1 = box[:, 0], -box[:, 1], box[:, 2], -box[:, 3]
        ew = (ec1 - ec0 + 1).clamp(min=1)
        esh = torch.where(ew > 1, torch.floor(torch.log2((ew - 1).double())).long() + 1, torch.zeros_like(ew))
        esz = (er1 - er0 + 1).clamp(min=0) << esh
        eoff = torch.cumsum(esz, 0) - esz
        n_comp = int(esz.sum())
        ebase = eoff - (er0 << esh)
        seg_int = torch.stack([ebase - ec0, 1 << esh], 1).index_select(0, seg_n)
    pi = seg_int.index_select(0, pseg)
    cstart = cend - ncol
    base = j0 - cstart
    comp_base = pi[:, 0] + row * pi[:, 1] + base
    pf = torch.stack([c0x, dx, dy, wy, alpha, wy * dy * pinv], 1)
    del pi

    # chunks of pairs with at most _CHUNK candidates each (a pair has at most W)
    bounds = [0]
    if total > _CHUNK:
        cuts = torch.searchsorted(cend, torch.arange(_CHUNK, total, _CHUNK, device=dev), right=True)
        bounds += sorted(set(cuts.tolist()))
    bounds.append(ncol.numel())

    def chunks():
        for lo_, hi_ in zip(bounds[:-1], bounds[1:]):
            if hi_ > lo_:
                cs = cstart[lo_]
                yield (ncol[lo_:hi_], base[lo_:hi_] + cs, comp_base[lo_:hi_] + cs, pseg[lo_:hi_], pf[lo_:hi_])

    if not need_grad:
        # values only: the minimum D per pixel is all that is needed (no segment, no recompute)
        buf = torch.full((n_comp,), math.inf, dtype=dtype, device=dev)
        for ch in chunks():
            comp, _, dd = _candidates(ch, dtype, squared, with_seg=False)
            buf.scatter_reduce_(0, comp, dd, "amin")
            del comp, dd
        if in_place:
            return _values_in_place(buf, n, seg_n, a, b, is_poly, size, tau_line, tau_poly), None
        band = (buf != math.inf).nonzero().squeeze(1)
        dd = buf.index_select(0, band)
        del buf
        el = torch.searchsorted(eoff, band, right=True) - 1
    else:
        # nearest segment per (element, pixel); ties -> the smaller segment index
        if dtype == torch.float32:
            # one pass: the float32 bits of D >= 0 order like D; the low 32 bits hold the segment
            buf = torch.full((n_comp,), _INT64_MAX, dtype=torch.int64, device=dev)
            for ch in chunks():
                comp, cseg, dd = _candidates(ch, dtype, squared)
                packed = (dd.view(torch.int32).long() << 32) | cseg
                buf.scatter_reduce_(0, comp, packed, "amin")
                del comp, cseg, dd, packed
            band = (buf != _INT64_MAX).nonzero().squeeze(1)
            seg = buf.index_select(0, band) & 0xFFFFFFFF
            del buf
        else:
            bufd = torch.full((n_comp,), math.inf, dtype=dtype, device=dev)
            for ch in chunks():
                comp, cseg, dd = _candidates(ch, dtype, squared)
                bufd.scatter_reduce_(0, comp, dd, "amin")
            bufs = torch.full((n_comp,), _INT64_MAX, dtype=torch.int64, device=dev)
            for ch in chunks():
                comp, cseg, dd = _candidates(ch, dtype, squared)
                w1 = (dd == bufd.index_select(0, comp)).nonzero().squeeze(1)
                bufs.scatter_reduce_(0, comp.index_select(0, w1), cseg.index_select(0, w1), "amin")
                del comp, cseg, dd, w1
            del bufd
            band = (bufs != _INT64_MAX).nonzero().squeeze(1)
            seg = bufs.index_select(0, band)
            del bufs
        el = seg_n.index_select(0, seg)
    del pf, base, comp_base, ncol, cstart, pseg, row

    # the band pixels: element, row, column (and, for gradients, their nearest segment's geometry)
    loc = band - ebase.index_select(0, el)
    sh = esh.index_select(0, el)
    prow = loc >> sh
    pcol = (loc & ((1 << sh) - 1)) + ec0.index_select(0, el)
    del loc, band
    if need_grad:
        # the six numbers of the nearest segment, gathered as contiguous rows (same arithmetic as
        # the candidates: c0x, a_y, d_x, d_y, alpha, 1 / |d|^2)
        sf = seg_flt[:, [0, 1, 2, 3, 6, 5]].t().contiguous().index_select(1, seg)
        wyb = prow.to(dtype) + 0.5 - sf[1]
        dd, t, ex, ey = _distance(pcol, sf[0], sf[2], sf[3], wyb, sf[4], wyb * sf[3] * sf[5], dtype, squared)
        del sf, wyb
    key = el * hw + prow * w + pcol
    if mixed:
        tau_b = torch.where(is_poly.index_select(0, el), torch.tensor(tau_poly, dtype=dtype, device=dev),
                            torch.tensor(tau_line, dtype=dtype, device=dev))
    else:
        tau_b = tau_poly if any_poly else tau_line

    out = torch.empty(n * hw, dtype=dtype, device=dev) if any_poly and not mixed else \
        torch.zeros(n * hw, dtype=dtype, device=dev)
    if any_poly:
        inside, poly_rank = _parity(seg_n, a, b, is_poly, size, dtype)
        if mixed:
            poly_el = is_poly.nonzero().squeeze(1)
            out.view(n, hw).index_copy_(0, poly_el, inside.view(-1, hw).to(dtype))
        else:
            out.view(n, h, w).copy_(inside)
        c_in = inside.view(-1).index_select(0, poly_rank.index_select(0, el).clamp(min=0) * hw + prow * w + pcol)
        del inside
        csign = (c_in.to(dtype) * 2 - 1)
        r_poly = torch.sigmoid(csign * dd / tau_b)
        if mixed:
            pb = is_poly.index_select(0, el)
            r_line = torch.exp(-dd / tau_b)
            val = torch.where(pb, r_poly, r_line)
            coef = torch.where(pb, csign * r_poly * (1 - r_poly), _line_coef(r_line, line_grad)) / tau_b \
                if need_grad else None
        else:
            val = r_poly
            coef = csign * r_poly * (1 - r_poly) / tau_b if need_grad else None
    else:
        val = torch.exp(-dd / tau_b)
        coef = _line_coef(val, line_grad) / tau_b if need_grad else None
    out.index_copy_(0, key, val)
    out = out.view(n, h, w)
    if not need_grad:
        return out, None
    # dD/dd2 folded in: squared: 2; Euclidean: 1 / D (0 at D = 0)
    if squared:
        wgt = 2.0 * coef
    else:
        wgt = torch.where(dd > 0, coef / torch.where(dd > 0, dd, torch.ones_like(dd)), torch.zeros_like(dd))
    saved = (key, seg, a_pt, b_pt, t, wgt * ex, wgt * ey)
    return out, saved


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


def _render(points, lengths, is_poly, size, tau_line, tau_poly, squared, line_grad="exact"):
    n, p, _ = points.shape
    h, w = size
    if n == 0 or p == 0:
        return points.new_zeros((n, h, w))
    if lengths is None:
        lengths = torch.full((n,), p, dtype=torch.long, device=points.device)
    orig = points.dtype
    if orig not in (torch.float32, torch.float64):
        points = points.float()
    if torch.is_grad_enabled() and points.requires_grad:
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


# ----------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------
def soft_polyline(points: torch.Tensor, size, tau: float = 2.0, *, lengths: torch.Tensor | None = None,
                  squared: bool = True, line_grad: str = "exact") -> torch.Tensor:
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
    out = _render(flat, lengths, is_poly, size, tau, tau, squared, line_grad)
    return out.reshape(*batch, *size)


def soft_polygon(points: torch.Tensor, size, tau: float = 4.0, *, lengths: torch.Tensor | None = None,
                 squared: bool = True) -> torch.Tensor:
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
    out = _render(flat, lengths, is_poly, size, tau, tau, squared)
    return out.reshape(*batch, *size)


def render_elements(points: torch.Tensor, labels: torch.Tensor, size, *, classes: ClassTable = DEFAULT_CLASSES,
                    tau_line: float = 2.0, tau_polygon: float = 4.0, lengths: torch.Tensor | None = None,
                    squared: bool = True, line_grad: str = "exact") -> torch.Tensor:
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

    Returns:
        ``(N, H, W)`` soft masks.

    Example:
        >>> pts = torch.tensor([[[1.0, 1.0], [5.0, 1.0], [5.0, 5.0], [1.0, 5.0]]] * 2)
        >>> m = render_elements(pts, torch.tensor([0, 1]), (6, 6))
        >>> round(float(m[0, 3, 3]), 4), round(float(m[1, 3, 3]), 4)
        (0.3247, 0.637)
    """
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
    tau_line = check_positive(tau_line, "tau_line")
    tau_polygon = check_positive(tau_polygon, "tau_polygon")
    lengths = check_lengths(lengths, (points.shape[0],), points.shape[1], points.device, "lengths")
    line_grad = _check_line_grad(line_grad)
    is_poly = classes.polygon_mask(labels)
    return _render(points, lengths, is_poly, (h, w), tau_line, tau_polygon, squared, line_grad)

