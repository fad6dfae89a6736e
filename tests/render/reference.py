"""The slow, obviously-correct dense reference of the soft rasterizers (a test helper).

Every pixel centre against every segment, plain autograd, no reach cut-off. Used by the tests
(values and gradients of the fast renderers) and loaded by path by benchmarks/render_speed.py
as the baseline.
"""
from __future__ import annotations

import torch


def segments_of(points: torch.Tensor, length: int, polygon: bool):
    """Endpoints ``(S, 2), (S, 2)`` of one element's segments from its first ``length`` points."""
    pts = points[:length]
    if length == 0:
        return pts[:0], pts[:0]
    if polygon:
        return pts, torch.roll(pts, -1, 0)  # (k, k+1) and the closing segment (L-1, 0)
    if length == 1:
        return pts, pts  # a dot
    return pts[:-1], pts[1:]


def pixel_centres(size, dtype, device):
    h, w = size
    ys = torch.arange(h, dtype=dtype, device=device) + 0.5
    xs = torch.arange(w, dtype=dtype, device=device) + 0.5
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([xx, yy], -1).reshape(-1, 2)  # (H*W, 2) as (x, y)


def distances(pix: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared distance ``(M, S)`` from every pixel to every segment."""
    d = b - a  # (S, 2)
    w = pix[:, None, :] - a[None, :, :]  # (M, S, 2)
    len2 = (d * d).sum(-1)
    safe = torch.where(len2 > 0, len2, torch.ones_like(len2))
    t = torch.where(len2 > 0, (w * d[None]).sum(-1) / safe, torch.zeros_like(len2)).clamp(0, 1)
    e = w - t[..., None] * d[None]
    return (e * e).sum(-1)


def inside_even_odd(pix: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Even-odd test ``(M,)``: count edges with (a_y > y) != (b_y > y) crossing left of x."""
    with torch.no_grad():
        area2 = (a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]).sum()
        if a.shape[0] == 0 or area2 == 0:
            return torch.zeros(pix.shape[0], dtype=torch.bool, device=pix.device)
        x, y = pix[:, 0:1], pix[:, 1:2]
        ay, by, ax, bx = a[None, :, 1], b[None, :, 1], a[None, :, 0], b[None, :, 0]
        crosses = (ay > y) != (by > y)
        dy = torch.where(by != ay, by - ay, torch.ones_like(by))
        xc = ax + (y - ay) * (bx - ax) / dy
        count = (crosses & (x > xc)).sum(1)
        return count % 2 == 1


def dense_render(points, size, tau, polygon, lengths=None, squared=True):
    """Dense reference for ``points (N, P, 2)``; ``polygon`` is a bool or an ``(N,)`` list."""
    n, p, _ = points.shape
    h, w = size
    pix = pixel_centres(size, points.dtype, points.device)
    outs = []
    for k in range(n):
        poly = bool(polygon[k]) if isinstance(polygon, (list, tuple, torch.Tensor)) else bool(polygon)
        tk = float(tau[k]) if isinstance(tau, (list, tuple)) else float(tau)
        length = p if lengths is None else int(lengths[k])
        a, b = segments_of(points[k], length, poly)
        if a.shape[0] == 0:
            outs.append(points.new_zeros(h * w) + 0 * points[k].sum())
            continue
        d2 = distances(pix, a, b).min(1).values
        dist = d2 if squared else torch.sqrt(d2)
        if poly:
            c = torch.where(inside_even_odd(pix, a, b), 1.0, -1.0).to(points.dtype)
            outs.append(torch.sigmoid(c * dist / tk))
        else:
            outs.append(torch.exp(-dist / tk))
    return torch.stack(outs).reshape(n, h, w) if outs else points.new_zeros(0, h, w)


def dense_batched_polylines(points, size, tau=2.0):
    """Vectorized dense baseline for benchmarks: ``(N, P, 2)`` lines, all ``P`` points valid.

    Materializes the ``(N, H*W, P-1)`` squared distance tensor (the naive implementation)."""
    pix = pixel_centres(size, points.dtype, points.device)
    a, b = points[:, :-1], points[:, 1:]  # (N, S, 2)
    d = b - a
    w = pix[None, :, None, :] - a[:, None]  # (N, M, S, 2)
    len2 = (d * d).sum(-1)[:, None]
    safe = torch.where(len2 > 0, len2, torch.ones_like(len2))
    t = ((w * d[:, None]).sum(-1) / safe).clamp(0, 1)
    e = w - t[..., None] * d[:, None]
    d2 = (e * e).sum(-1).min(-1).values
    return torch.exp(-d2 / tau).reshape(points.shape[0], *size)


def dense_batched_polygons(points, size, tau=4.0):
    """Vectorized dense baseline for benchmarks: ``(N, P, 2)`` closed rings, all points valid."""
    pix = pixel_centres(size, points.dtype, points.device)
    a, b = points, torch.roll(points, -1, 1)
    d = b - a
    w = pix[None, :, None, :] - a[:, None]
    len2 = (d * d).sum(-1)[:, None]
    safe = torch.where(len2 > 0, len2, torch.ones_like(len2))
    t = ((w * d[:, None]).sum(-1) / safe).clamp(0, 1)
    e = w - t[..., None] * d[:, None]
    d2 = (e * e).sum(-1).min(-1).values
    with torch.no_grad():
        x, y = pix[None, :, None, 0], pix[None, :, None, 1]
        ay, by = a[:, None, :, 1], b[:, None, :, 1]
        crosses = (ay > y) != (by > y)
        dy = torch.where(by != ay, by - ay, torch.ones_like(by))
        xc = a[:, None, :, 0] + (y - ay) * (b[:, None, :, 0] - a[:, None, :, 0]) / dy
        inside = ((crosses & (x > xc)).sum(-1) % 2) == 1
    c = torch.where(inside, 1.0, -1.0).to(points.dtype)
    return torch.sigmoid(c * d2 / tau).reshape(points.shape[0], *size)
