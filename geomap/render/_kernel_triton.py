"""Fused Triton kernel of the soft rasterizers: the fused CPU kernel's math, for CUDA tensors.

One program renders one tile of ``BLOCK_R x BLOCK_C`` canvas pixels of one element. It walks the
element's segments once; per segment it updates, for the tile's pixels inside the segment's region
(its pixel box within reach and, per row, the column interval of its slab, end cap cut behind the
next segment and, where needed, start cap: the CPU kernel's intervals, so the band is the same),
the minimum ``D`` and the nearest segment (strictly smaller only: ties keep the smaller index),
and for a polygon the even-odd parity of every tile pixel (scanline crossings, the CPU kernel's
rule). Tiles that no segment's box reaches skip the distance work. The values are then written
(lines ``exp(-D / tau)``, polygons ``sigmoid(C * D / tau)``; outside the band 0 or the parity).

Backward saves nothing but the inputs: it recomputes, per tile, the nearest segment and the parity
of every pixel, then walks the segments again and adds each one's share of
``sum(grad_out * dR/dD * dD/dp)`` (exact ``-R / tau`` or the public kernel's line gradient) into
its two endpoints (``atomic_add`` into a float64 buffer, one add per tile, segment and number).

Arithmetic is float64 for float32 and float64 inputs (float32 results are rounded once), except
the shoelace area, summed in the input dtype in segment order, as the CPU kernel does. Constants
that are not exact in float32 (``tau``, the cap margin, the interval margin) are passed as a
float64 tensor, since Triton may type a Python float literal as float32. Kernels are launched with
``enable_fp_fusion=False`` so that no multiply-add is contracted (the CPU kernel's rounding).

With ``TRITON_INTERPRET=1`` in the environment before Triton is imported, Triton's interpreter runs
the same kernels on CPU tensors (numpy; slow, for tests); :data:`INTERPRETED` says which is active.
"""
from __future__ import annotations

import math

import torch
import triton
import triton.language as tl

__all__ = ["forward", "backward", "TritonRaster", "INTERPRETED"]

BLOCK_R, BLOCK_C = 16, 32  # tile of canvas pixels per program


@triton.jit
def _clip(x, lo, hi):
    return tl.minimum(tl.maximum(x, lo), hi)


@triton.jit
def _seg(pts_ptr, base, s, length):
    """Segment ``s`` of the element whose points start at ``base``: ``a_x, a_y, d_x, d_y, |d|^2``
    (float64; the end point is ``s + 1``, or point 0 after the last)."""
    bi = tl.where(s + 1 < length, s + 1, 0)
    ax = tl.load(pts_ptr + base + 2 * s).to(tl.float64)
    ay = tl.load(pts_ptr + base + 2 * s + 1).to(tl.float64)
    dx = tl.load(pts_ptr + base + 2 * bi).to(tl.float64) - ax
    dy = tl.load(pts_ptr + base + 2 * bi + 1).to(tl.float64) - ay
    return ax, ay, dx, dy, dx * dx + dy * dy


@triton.jit
def _seg_box(ax, ay, dx, dy, rad, hf, wf):
    """Canvas rows ``r0 .. r1`` and columns ``c0 .. c1`` within ``rad`` of the segment (clipped)."""
    bx = ax + dx
    by = ay + dy
    r0 = tl.maximum(tl.ceil(_clip(tl.minimum(ay, by) - rad - 0.5, -1.0, hf)).to(tl.int32), 0)
    r1 = tl.minimum(tl.floor(_clip(tl.maximum(ay, by) + rad - 0.5, -1.0, hf)).to(tl.int32), hf.to(tl.int32) - 1)
    c0 = tl.maximum(tl.ceil(_clip(tl.minimum(ax, bx) - rad - 0.5, -1.0, wf)).to(tl.int32), 0)
    c1 = tl.minimum(tl.floor(_clip(tl.maximum(ax, bx) + rad - 0.5, -1.0, wf)).to(tl.int32), wf.to(tl.int32) - 1)
    return r0, r1, c0, c1


@triton.jit
def _cap_b(wy, dx, dy, r, len2, enx, eny, margin, deg, nzx, wdy, ub):
    """End cap of a row offset ``wy``: its interval ``lo_b, hi_b`` and whether it is there."""
    hb2 = r * r - (wy - dy) * (wy - dy)
    hb = tl.sqrt(tl.maximum(hb2, 0.0))
    lo_b = dx - hb
    hi_b = dx + hb
    lo_b = tl.where(deg | (dx <= 0), lo_b, tl.maximum(lo_b, ub))
    hi_b = tl.where(deg | (dx >= 0), hi_b, tl.minimum(hi_b, ub))
    has_e = (enx != 0) | (eny != 0)
    cn = (wy - dy) * eny - margin
    bound = dx - cn / tl.where(enx != 0, enx, 1.0)
    hi_b = tl.where(has_e & (enx > 0), tl.minimum(hi_b, bound), hi_b)
    lo_b = tl.where(has_e & (enx < 0), tl.maximum(lo_b, bound), lo_b)
    # (a scalar condition is combined with a tensor one by tl.where: Triton's interpreter cannot
    # broadcast a scalar comparison into an `&`)
    on = (hb2 >= 0) & tl.where(deg | nzx, True, wdy >= len2) & (lo_b <= hi_b)
    return lo_b, hi_b, tl.where(has_e & (enx == 0), on & (cn <= 0), on)


@triton.jit
def _row_interval(wy, dx, dy, r, len2, first, enx, eny, margin, eps_unit, big):
    """Interval ``[lo, hi]`` of ``u = x - a_x`` where the row offsets ``wy`` meet the segment's
    region: slab, end cap cut behind the next segment, start cap when ``first`` (empty: lo > hi)."""
    deg = len2 <= 0
    length = tl.sqrt(len2)
    wdy = wy * dy
    nzx = dx != 0
    nzy = dy != 0
    idx = 1.0 / tl.where(nzx, dx, 1.0)
    idy = 1.0 / tl.where(nzy, dy, 1.0)
    ua = -wdy * idx
    ub = (len2 - wdy) * idx
    t_in = (wdy >= 0) & (wdy <= len2)
    lo_t = tl.where(nzx, tl.minimum(ua, ub), tl.where(t_in, -big, big))
    hi_t = tl.where(nzx, tl.maximum(ua, ub), tl.where(t_in, big, -big))
    s1 = (wy * dx - r * length) * idy
    s2 = (wy * dx + r * length) * idy
    s_in = tl.abs(wy) <= r
    lo_s = tl.where(nzy, tl.minimum(s1, s2), tl.where(s_in, -big, big))
    hi_s = tl.where(nzy, tl.maximum(s1, s2), tl.where(s_in, big, -big))
    lo = tl.where(deg, big, tl.maximum(lo_t, lo_s))
    hi = tl.where(deg, -big, tl.minimum(hi_t, hi_s))
    lo_b, hi_b, on_b = _cap_b(wy, dx, dy, r, len2, enx, eny, margin, deg, nzx, wdy, ub)
    lo = tl.where(on_b, tl.minimum(lo, lo_b), lo)
    hi = tl.where(on_b, tl.maximum(hi, hi_b), hi)
    ha2 = r * r - wy * wy
    on_a = tl.where(first, (ha2 >= 0) & tl.where(deg | nzx, True, wdy <= 0), False)
    ha = tl.sqrt(tl.maximum(ha2, 0.0))
    lo_a = tl.where(deg | (dx >= 0), -ha, tl.maximum(-ha, ua))
    hi_a = tl.where(deg | (dx <= 0), ha, tl.minimum(ha, ua))
    lo = tl.where(on_a, tl.minimum(lo, lo_a), lo)
    hi = tl.where(on_a, tl.maximum(hi, hi_a), hi)
    eps = eps_unit * (1.0 + r)
    return lo - eps, hi + eps


@triton.jit
def _next_dir(pts_ptr, base, s, ns, length, poly, len2):
    """Unit direction of the segment after ``s`` (0, 0 where there is none or either is zero-length)."""
    nxt = tl.where(s + 1 < ns, s + 1, tl.where(poly != 0, 0, -1))
    _, _, ndx, ndy, nlen2 = _seg(pts_ptr, base, tl.maximum(nxt, 0), length)
    use = (nxt >= 0) & (len2 > 0) & (nlen2 > 0)
    rs = 1.0 / tl.sqrt(tl.where(use, nlen2, 1.0))
    return tl.where(use, ndx * rs, 0.0), tl.where(use, ndy * rs, 0.0)


@triton.jit
def _crossings(inside, pts_ptr, base, s, length, hf, wf, ii, jj):
    """Flip ``inside`` at the tile pixels right of segment ``s``'s crossing of their row (the CPU
    kernel's scanline rule: rows with ``min(a_y, b_y) <= y < max(a_y, b_y)``)."""
    bi = tl.where(s + 1 < length, s + 1, 0)
    ax = tl.load(pts_ptr + base + 2 * s).to(tl.float64)
    ay = tl.load(pts_ptr + base + 2 * s + 1).to(tl.float64)
    bx = tl.load(pts_ptr + base + 2 * bi).to(tl.float64)
    by = tl.load(pts_ptr + base + 2 * bi + 1).to(tl.float64)
    i0 = tl.maximum(tl.ceil(_clip(tl.minimum(ay, by) - 0.5, -1.0, hf)).to(tl.int32), 0)
    i1 = tl.minimum(tl.ceil(_clip(tl.maximum(ay, by) - 0.5, -1.0, hf + 1.0)).to(tl.int32), hf.to(tl.int32)) - 1
    yc = ii.to(tl.float64) + 0.5
    xc = ax + (yc - ay) * (bx - ax) / tl.where(by != ay, by - ay, 1.0)
    col = tl.maximum(tl.floor(_clip(xc - 0.5, -2.0, wf)).to(tl.int32) + 1, 0)
    hit = (ii >= i0) & (ii <= i1) & (jj >= col)
    return inside ^ hit.to(tl.int32)


@triton.jit
def _seg_dist(ii, jj, ax, ay, dx, dy, len2, SQUARED: tl.constexpr):
    """``D``, ``t``, ``e = p - q`` of the tile pixels to the segment (the CPU kernel's arithmetic)."""
    inv = tl.where(len2 > 0, 1.0 / tl.where(len2 > 0, len2, 1.0), 0.0)
    wy = (ii.to(tl.float64) + 0.5) - ay
    wx = jj.to(tl.float64) + (0.5 - ax)
    t = tl.minimum(tl.maximum(wy * dy * inv + wx * (dx * inv), 0.0), 1.0)
    ex = wx - t * dx
    ey = wy - t * dy
    dd = ex * ex + ey * ey
    if not SQUARED:
        dd = tl.sqrt(dd)
    return dd, t, ex, ey


@triton.jit
def _shoelace_term(pts_ptr, base, s, length):
    """Segment ``s``'s term of twice the signed area, in the input dtype (as the CPU kernel sums it)."""
    bi = tl.where(s + 1 < length, s + 1, 0)
    ax = tl.load(pts_ptr + base + 2 * s)
    ay = tl.load(pts_ptr + base + 2 * s + 1)
    return ax * tl.load(pts_ptr + base + 2 * bi + 1) - tl.load(pts_ptr + base + 2 * bi) * ay


@triton.jit
def _tile(pts_ptr, base, length, poly, ns, rad, hf, wf, ii, jj, prm_ptr, SQUARED: tl.constexpr,
          BLOCK_R: tl.constexpr, BLOCK_C: tl.constexpr):
    """Nearest ``D`` (``inf`` outside the band), nearest segment and parity (0/1; 0 for lines and
    zero-area rings) of the tile pixels ``ii (BLOCK_R, 1)``, ``jj (1, BLOCK_C)``."""
    margin = tl.load(prm_ptr + 4)
    eps_unit = tl.load(prm_ptr + 5)
    big = tl.load(prm_ptr + 6)
    r_lo = tl.min(ii)
    r_hi = tl.max(ii)
    c_lo = tl.min(jj)
    c_hi = tl.max(jj)
    dmin = tl.full([BLOCK_R, BLOCK_C], float("inf"), tl.float64)
    smin = tl.zeros([BLOCK_R, BLOCK_C], tl.int32)
    inside = tl.zeros([BLOCK_R, BLOCK_C], tl.int32)
    area = tl.load(pts_ptr + base) * 0
    for s in range(0, ns):
        ax, ay, dx, dy, len2 = _seg(pts_ptr, base, s, length)
        if poly != 0:
            area += _shoelace_term(pts_ptr, base, s, length)
            inside = _crossings(inside, pts_ptr, base, s, length, hf, wf, ii, jj)
        r0, r1, c0, c1 = _seg_box(ax, ay, dx, dy, rad, hf, wf)
        if (r0 <= r_hi) & (r1 >= r_lo) & (c0 <= c_hi) & (c1 >= c_lo):
            _, _, _, _, plen2 = _seg(pts_ptr, base, tl.where(s > 0, s - 1, ns - 1), length)
            first = ((s == 0) & (poly == 0)) | (plen2 <= 0)
            enx, eny = _next_dir(pts_ptr, base, s, ns, length, poly, len2)
            wy = (ii.to(tl.float64) + 0.5) - ay
            lo, hi = _row_interval(wy, dx, dy, rad, len2, first, enx, eny, margin, eps_unit, big)
            axr = 0.5 - (0.5 - ax)
            j0 = tl.maximum(tl.ceil(_clip(axr + lo - 0.5, -1.0, wf)).to(tl.int32), c0)
            j1 = tl.minimum(tl.floor(_clip(axr + hi - 0.5, -1.0, wf)).to(tl.int32), c1)
            dd, _, _, _ = _seg_dist(ii, jj, ax, ay, dx, dy, len2, SQUARED)
            better = (ii >= r0) & (ii <= r1) & (jj >= j0) & (jj <= j1) & (dd < dmin)
            dmin = tl.where(better, dd, dmin)
            smin = tl.where(better, s, smin)
    par = tl.where(area != 0, inside, 0)
    return dmin, smin, par


@triton.jit
def _setup(len_ptr, poly_ptr, prm_ptr, P, h, w, n_tr, n_tc, BLOCK_R: tl.constexpr, BLOCK_C: tl.constexpr):
    """This program's element ``k``, its tile ``ii, jj``, and the element's numbers."""
    pid = tl.program_id(0)
    tiles = n_tr * n_tc
    k = pid // tiles
    tile = pid % tiles
    ii = (tile // n_tc) * BLOCK_R + tl.arange(0, BLOCK_R)[:, None]
    jj = (tile % n_tc) * BLOCK_C + tl.arange(0, BLOCK_C)[None, :]
    length = tl.load(len_ptr + k)
    poly = tl.load(poly_ptr + k)
    tau = tl.where(poly != 0, tl.load(prm_ptr + 1), tl.load(prm_ptr + 0))
    rad = tl.where(poly != 0, tl.load(prm_ptr + 3), tl.load(prm_ptr + 2))
    ns = tl.where(poly != 0, length, tl.where(length >= 2, length - 1, tl.minimum(length, 1)))
    k64 = k.to(tl.int64)
    base = k64 * (2 * P)
    pix = k64 * h * w + ii * w + jj
    return ii, jj, length, poly, tau, rad, ns, base, pix


@triton.jit
def _forward_kernel(pts_ptr, len_ptr, poly_ptr, prm_ptr, out_ptr, P, h, w, n_tr, n_tc, SQUARED: tl.constexpr,
                    BLOCK_R: tl.constexpr, BLOCK_C: tl.constexpr):
    ii, jj, length, poly, tau, rad, ns, base, pix = _setup(len_ptr, poly_ptr, prm_ptr, P, h, w, n_tr, n_tc,
                                                           BLOCK_R, BLOCK_C)
    hf = h.to(tl.float64)
    wf = w.to(tl.float64)
    dmin, smin, par = _tile(pts_ptr, base, length, poly, ns, rad, hf, wf, ii, jj, prm_ptr, SQUARED, BLOCK_R, BLOCK_C)
    band = dmin < float("inf")
    dd = tl.where(band, dmin, 0.0)
    parf = par.to(tl.float64)
    val_poly = 1.0 / (1.0 + tl.exp(-(((2.0 * parf - 1.0) * dd) / tau)))
    val_line = tl.exp(-dd / tau)
    val = tl.where(band, tl.where(poly != 0, val_poly, val_line), parf)
    tl.store(out_ptr + pix, val, mask=(ii < h) & (jj < w))


@triton.jit
def _grad_weight(dd, par, poly, tau, SQUARED: tl.constexpr, PUBLIC: tl.constexpr):
    """``dR/dD`` times ``dD/d|e|^2 * 2``: the factor of ``e`` in the gradient of a pixel's value."""
    cs = 2.0 * par.to(tl.float64) - 1.0
    rp = 1.0 / (1.0 + tl.exp(-((cs * dd) / tau)))
    coef_poly = cs * rp * (1.0 - rp) / tau
    rl = tl.exp(-dd / tau)
    if PUBLIC:
        coef_line = tl.where(rl >= 0.5, 1.0, -1.0) * rl * (1.0 - rl) / tau
    else:
        coef_line = -rl / tau
    coef = tl.where(poly != 0, coef_poly, coef_line)
    if SQUARED:
        wgt = 2.0 * coef
    else:
        wgt = tl.where(dd > 0, coef / tl.where(dd > 0, dd, 1.0), 0.0)
    return wgt


@triton.jit
def _backward_kernel(pts_ptr, len_ptr, poly_ptr, prm_ptr, gout_ptr, grad_ptr, P, h, w, n_tr, n_tc,
                     SQUARED: tl.constexpr, PUBLIC: tl.constexpr, BLOCK_R: tl.constexpr, BLOCK_C: tl.constexpr):
    ii, jj, length, poly, tau, rad, ns, base, pix = _setup(len_ptr, poly_ptr, prm_ptr, P, h, w, n_tr, n_tc,
                                                           BLOCK_R, BLOCK_C)
    hf = h.to(tl.float64)
    wf = w.to(tl.float64)
    inb = (ii < h) & (jj < w)
    dmin, smin, par = _tile(pts_ptr, base, length, poly, ns, rad, hf, wf, ii, jj, prm_ptr, SQUARED, BLOCK_R, BLOCK_C)
    band = (dmin < float("inf")) & inb
    g = tl.load(gout_ptr + pix, mask=band, other=0.0).to(tl.float64)
    r_lo = tl.min(ii)
    r_hi = tl.max(ii)
    c_lo = tl.min(jj)
    c_hi = tl.max(jj)
    for s in range(0, ns):
        ax, ay, dx, dy, len2 = _seg(pts_ptr, base, s, length)
        r0, r1, c0, c1 = _seg_box(ax, ay, dx, dy, rad, hf, wf)
        if (r0 <= r_hi) & (r1 >= r_lo) & (c0 <= c_hi) & (c1 >= c_lo):
            dd, t, ex, ey = _seg_dist(ii, jj, ax, ay, dx, dy, len2, SQUARED)
            wgt = _grad_weight(dd, par, poly, tau, SQUARED, PUBLIC)
            sel = band & (smin == s)
            fx = tl.where(sel, g * (wgt * ex), 0.0)
            fy = tl.where(sel, g * (wgt * ey), 0.0)
            bi = tl.where(s + 1 < length, s + 1, 0)
            tl.atomic_add(grad_ptr + base + 2 * s, tl.sum(fx * (t - 1.0)))
            tl.atomic_add(grad_ptr + base + 2 * s + 1, tl.sum(fy * (t - 1.0)))
            tl.atomic_add(grad_ptr + base + 2 * bi, tl.sum(fx * -t))
            tl.atomic_add(grad_ptr + base + 2 * bi + 1, tl.sum(fy * -t))


def _is_interpreted(fn) -> bool:
    return type(fn).__name__ == "InterpretedFunction"


INTERPRETED = _is_interpreted(_forward_kernel)
"""Whether Triton's interpreter runs the kernels (``TRITON_INTERPRET=1`` when Triton was imported):
then they take CPU tensors, else CUDA tensors."""


def _launch(kernel, points, lengths, is_poly, size, taus, squared, reach, margin, tensors, **flags):
    """Run ``kernel`` over every (element, tile) of ``points (N, P, 2)``; ``tensors`` are the
    kernel's output / gradient pointers."""
    h, w = size
    n, p, _ = points.shape
    dev = points.device
    rad = [math.sqrt(reach * t) if squared else reach * t for t in taus]
    prm = torch.tensor([*taus, *rad, margin, 1e-6, 1e30], dtype=torch.float64, device=dev)
    ln = lengths.to(device=dev, dtype=torch.int32).contiguous()
    pl = is_poly.to(device=dev, dtype=torch.int32).contiguous()
    n_tr, n_tc = triton.cdiv(h, BLOCK_R), triton.cdiv(w, BLOCK_C)
    kernel[(n * n_tr * n_tc,)](points.detach().contiguous(), ln, pl, prm, *tensors, p, h, w, n_tr, n_tc,
                               SQUARED=bool(squared), BLOCK_R=BLOCK_R, BLOCK_C=BLOCK_C, enable_fp_fusion=False,
                               **flags)


def forward(points, lengths, is_poly, size, tau_line, tau_poly, squared, reach, margin):
    """Render ``points (N, P, 2)`` (float32/float64; CUDA, or CPU under the interpreter) with
    ``lengths (N,)`` valid points and ``is_poly (N,)`` bool; ``reach`` in units of tau, ``margin``
    the end-cap margin in px.

    Returns:
        ``(N, H, W)`` values, the dtype and device of ``points``.

    Example:
        >>> pts = torch.tensor([[[1.0, 1.5], [6.0, 1.5]]], device="cpu" if INTERPRETED else "cuda")
        >>> out = forward(pts, torch.tensor([2]), torch.tensor([False]), (3, 8), 2.0, 4.0, True, 28.0, 0.1)
        >>> round(float(out[0, 1, 3]), 4), round(float(out[0, 0, 3]), 4)
        (1.0, 0.6065)
    """
    h, w = size
    out = torch.empty((points.shape[0], h, w), dtype=points.dtype, device=points.device)
    _launch(_forward_kernel, points, lengths, is_poly, size, (tau_line, tau_poly), squared, reach, margin, (out,))
    return out


def backward(points, lengths, is_poly, size, tau_line, tau_poly, squared, line_grad, reach, margin, grad_out):
    """Gradient ``(N, P, 2)`` (dtype of ``points``) of ``sum(grad_out * out)`` w.r.t. ``points``,
    with ``grad_out (N, H, W)``; ``line_grad`` is ``"exact"`` or ``"public"``.

    Example:
        >>> pts = torch.tensor([[[1.0, 1.5], [6.0, 1.5]]], device="cpu" if INTERPRETED else "cuda")
        >>> args = (pts, torch.tensor([2]), torch.tensor([False]), (3, 8), 2.0, 4.0, True)
        >>> g = backward(*args, "exact", 28.0, 0.1, torch.ones(1, 3, 8, device=pts.device))
        >>> g.shape, abs(float(g[0, :, 1].sum())) < 1e-6  # the canvas is symmetric about y = 1.5
        (torch.Size([1, 2, 2]), True)
    """
    grad = torch.zeros(points.shape, dtype=torch.float64, device=points.device)
    g = grad_out.detach().to(points.dtype).contiguous()
    _launch(_backward_kernel, points, lengths, is_poly, size, (tau_line, tau_poly), squared, reach, margin,
            (g, grad), PUBLIC=line_grad == "public")
    return grad.to(points.dtype)


class TritonRaster(torch.autograd.Function):
    """The Triton kernels as an autograd function (once differentiable; backward recomputes)."""

    @staticmethod
    def forward(ctx, points, lengths, is_poly, size, tau_line, tau_poly, squared, line_grad, reach, margin):
        ctx.save_for_backward(points, lengths, is_poly)
        ctx.params = (size, tau_line, tau_poly, squared, line_grad, reach, margin)
        return forward(points, lengths, is_poly, size, tau_line, tau_poly, squared, reach, margin)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out):
        points, lengths, is_poly = ctx.saved_tensors
        grad = backward(points, lengths, is_poly, *ctx.params, grad_out)
        return grad, None, None, None, None, None, None, None, None, None
