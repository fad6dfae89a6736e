"""Dense reference of the soft rasterizers: every pixel centre against every segment.

:func:`soft_polyline`, :func:`soft_polygon` and :func:`render_elements` take the same inputs and
give the same outputs as the fast ones of :mod:`geomap.render` (values to rounding, gradients
through plain autograd), by the obviously-correct formula: ``D`` is the minimum over all
segments of the distance from each pixel centre ``(j + 0.5, i + 0.5)``, with no reach cut-off,
and polygons take ``C`` from the even-odd crossing rule over all edges. Memory and time are
``O(N * P * H * W)``: for tests, small problems and as the baseline of the benchmarks, never
for training. :func:`batched_polylines` and :func:`batched_polygons` are the naive vectorized
forms (one ``(N, H * W, S)`` tensor, every point valid), the baselines of the speed benchmarks.

The public kernel's line backward (``line_grad="public"``) is the formula
``dR/dD = s * R * (1 - R) / tau`` (``s = +1`` where ``R >= 0.5``, else ``-1``) applied through
autograd of ``D``; the forward values are the exact ones.

Example:
    >>> import torch
    >>> from geomap.render import reference, soft_polyline
    >>> pts = torch.tensor([[1.0, 1.5], [6.0, 1.5]], dtype=torch.float64)
    >>> bool(torch.allclose(reference.soft_polyline(pts, (3, 8)), soft_polyline(pts, (3, 8)), atol=1e-12))
    True
"""
from __future__ import annotations

import torch

from ..classes import DEFAULT_CLASSES, ClassTable
from .canvas import Canvas
from .soft import _check_elements, _check_line_grad, _prepare

__all__ = ["soft_polyline", "soft_polygon", "render_elements", "dense_render", "pixel_centres", "segments_of",
           "segment_distances", "inside_even_odd", "batched_polylines", "batched_polygons"]


def pixel_centres(size, dtype=torch.float64, device=None) -> torch.Tensor:
    """Pixel-unit centres of an ``(H, W)`` canvas, row-major, as ``(H * W, 2)`` ``(x, y)``.

    Example:
        >>> pixel_centres((2, 3))[:4].tolist()
        [[0.5, 0.5], [1.5, 0.5], [2.5, 0.5], [0.5, 1.5]]
    """
    h, w = size
    in_pixels = Canvas(x_range=(0.0, float(w)), y_range=(0.0, float(h)), height=h, width=w)  # 1 unit per pixel
    return in_pixels.pixel_centres(dtype, device).reshape(-1, 2)


def segments_of(points: torch.Tensor, length: int, polygon: bool):
    """Endpoints ``(S, 2), (S, 2)`` of one element's segments from its first ``length`` points.

    A line of ``L >= 2`` points has ``L - 1`` segments, of 1 point a zero-length one (a dot);
    a ring has ``L``, the last closing it back to the first point.

    Example:
        >>> a, b = segments_of(torch.tensor([[0., 0.], [1., 0.], [1., 1.]]), 3, polygon=True)
        >>> b.tolist()
        [[1.0, 0.0], [1.0, 1.0], [0.0, 0.0]]
    """
    pts = points[:length]
    if length == 0:
        return pts[:0], pts[:0]
    if polygon:
        return pts, torch.roll(pts, -1, 0)
    if length == 1:
        return pts, pts
    return pts[:-1], pts[1:]


def segment_distances(pix: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared distance ``(M, S)`` from every point ``pix (M, 2)`` to every segment ``a, b (S, 2)``.

    Example:
        >>> segment_distances(torch.tensor([[0., 1.], [3., 0.]]), torch.tensor([[0., 0.]]),
        ...                   torch.tensor([[2., 0.]])).tolist()
        [[1.0], [1.0]]
    """
    d = b - a
    w = pix[:, None, :] - a[None, :, :]
    len2 = (d * d).sum(-1)
    safe = torch.where(len2 > 0, len2, torch.ones_like(len2))
    t = torch.where(len2 > 0, (w * d[None]).sum(-1) / safe, torch.zeros_like(len2)).clamp(0, 1)
    e = w - t[..., None] * d[None]
    return (e * e).sum(-1)


def inside_even_odd(pix: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Even-odd inside test ``(M,)`` bool of points ``pix (M, 2)`` for a ring's edges ``a, b``.

    An edge counts where ``(a_y > y) != (b_y > y)`` and it crosses the row left of ``x``; a ring
    of zero signed area (or no edge) has nothing inside. No gradient.

    Example:
        >>> sq = torch.tensor([[0., 0.], [4., 0.], [4., 4.], [0., 4.]])
        >>> inside_even_odd(torch.tensor([[2., 2.], [5., 2.]]), sq, torch.roll(sq, -1, 0)).tolist()
        [True, False]
    """
    with torch.no_grad():
        area2 = (a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]).sum()
        if a.shape[0] == 0 or area2 == 0:
            return torch.zeros(pix.shape[0], dtype=torch.bool, device=pix.device)
        x, y = pix[:, 0:1], pix[:, 1:2]
        ay, by, ax, bx = a[None, :, 1], b[None, :, 1], a[None, :, 0], b[None, :, 0]
        crosses = (ay > y) != (by > y)
        dy = torch.where(by != ay, by - ay, torch.ones_like(by))
        xc = ax + (y - ay) * (bx - ax) / dy
        return (crosses & (x > xc)).sum(1) % 2 == 1


def _per_element(value, k):
    if isinstance(value, (list, tuple)):
        return value[k]
    if isinstance(value, torch.Tensor) and value.dim() > 0:
        return value[k].item()
    return value


def _line_values(dist, tau, line_grad):
    r = torch.exp(-dist / tau)
    if line_grad != "public":
        return r
    r0 = r.detach()
    coef = torch.where(r0 >= 0.5, 1.0, -1.0).to(r0.dtype) * r0 * (1 - r0) / tau
    return r0 + coef * (dist - dist.detach())  # the value r; the gradient coef * dD


def dense_render(points, size, tau, polygon, lengths=None, squared=True, line_grad="exact") -> torch.Tensor:
    """The dense formula for ``points (N, P, 2)`` in pixel units, no argument checks.

    Args:
        points: ``(N, P, 2)`` float tensor.
        size: ``(H, W)``.
        tau: one softness, or one per element (sequence or ``(N,)`` tensor).
        polygon: one bool, or one per element.
        lengths: optional ``(N,)`` valid point counts.
        squared: squared (px^2) or Euclidean (px) distance.
        line_grad: ``"exact"`` or ``"public"`` (lines only).

    Returns:
        ``(N, H, W)``.

    Example:
        >>> m = dense_render(torch.tensor([[[0., 1.5], [4., 1.5]]]), (3, 4), 2.0, False)
        >>> [round(v, 4) for v in m[0, :, 0].tolist()]
        [0.6065, 1.0, 0.6065]
    """
    n, p, _ = points.shape
    h, w = size
    pix = pixel_centres(size, points.dtype, points.device)
    outs = []
    for k in range(n):
        poly, tk = bool(_per_element(polygon, k)), float(_per_element(tau, k))
        a, b = segments_of(points[k], p if lengths is None else int(lengths[k]), poly)
        if a.shape[0] == 0:
            outs.append(points.new_zeros(h * w) + 0 * points[k].sum())
            continue
        d2 = segment_distances(pix, a, b).min(1).values
        dist = d2 if squared else torch.sqrt(d2)
        if poly:
            c = torch.where(inside_even_odd(pix, a, b), 1.0, -1.0).to(points.dtype)
            outs.append(torch.sigmoid(c * dist / tk))
        else:
            outs.append(_line_values(dist, tk, line_grad))
    return torch.stack(outs).reshape(n, h, w) if outs else points.new_zeros(0, h, w)


def _as_float(points):
    return points if points.dtype in (torch.float32, torch.float64) else points.float()


def soft_polyline(points: torch.Tensor, size, tau: float = 2.0, *, lengths: torch.Tensor | None = None,
                  squared: bool = True, line_grad: str = "exact") -> torch.Tensor:
    """Dense reference of :func:`geomap.render.soft_polyline` (same arguments and result).

    Args:
        points: ``(..., P, 2)`` vertices in pixel units.
        size: ``(H, W)``.
        tau: softness, > 0.
        lengths: optional ``(...)`` valid point counts.
        squared: squared or Euclidean distance.
        line_grad: ``"exact"`` or ``"public"``.

    Returns:
        ``(..., H, W)`` in the dtype of ``points``.

    Example:
        >>> m = soft_polyline(torch.tensor([[1.0, 1.5], [6.0, 1.5]]), (3, 8))
        >>> round(float(m[1, 3]), 4), round(float(m[0, 3]), 4)
        (1.0, 0.6065)
    """
    flat, lengths, size, tau, batch = _prepare(points, size, lengths, "tau", tau)
    out = dense_render(_as_float(flat), size, tau, False, lengths, bool(squared), _check_line_grad(line_grad))
    return out.to(points.dtype).reshape(*batch, *size)


def soft_polygon(points: torch.Tensor, size, tau: float = 4.0, *, lengths: torch.Tensor | None = None,
                 squared: bool = True) -> torch.Tensor:
    """Dense reference of :func:`geomap.render.soft_polygon` (same arguments and result).

    Args:
        points: ``(..., P, 2)`` ring vertices in pixel units.
        size: ``(H, W)``.
        tau: softness, > 0.
        lengths: optional ``(...)`` valid point counts.
        squared: squared or Euclidean distance.

    Returns:
        ``(..., H, W)`` in the dtype of ``points``.

    Example:
        >>> sq = torch.tensor([[2.0, 2.0], [8.0, 2.0], [8.0, 8.0], [2.0, 8.0]])
        >>> m = soft_polygon(sq, (10, 10))
        >>> round(float(m[5, 5]), 4), round(float(m[0, 0]), 4)
        (0.8267, 0.2451)
    """
    flat, lengths, size, tau, batch = _prepare(points, size, lengths, "tau", tau)
    out = dense_render(_as_float(flat), size, tau, True, lengths, bool(squared))
    return out.to(points.dtype).reshape(*batch, *size)


def render_elements(points: torch.Tensor, labels: torch.Tensor, size, *, classes: ClassTable = DEFAULT_CLASSES,
                    tau_line: float = 2.0, tau_polygon: float = 4.0, lengths: torch.Tensor | None = None,
                    squared: bool = True, line_grad: str = "exact") -> torch.Tensor:
    """Dense reference of :func:`geomap.render.render_elements` (same arguments and result).

    Args:
        points: ``(N, P, 2)`` vertices in pixel units.
        labels: ``(N,)`` integer class ids of ``classes``.
        size: ``(H, W)``.
        classes: the class table: line or polygon per class.
        tau_line: softness of line classes, > 0.
        tau_polygon: softness of polygon classes, > 0.
        lengths: optional ``(N,)`` valid point counts.
        squared: squared or Euclidean distance.
        line_grad: ``"exact"`` or ``"public"`` (line classes only).

    Returns:
        ``(N, H, W)``.

    Example:
        >>> from geomap.render import render_elements as fast
        >>> ring = torch.tensor([[[1.0, 1.0], [5.0, 1.0], [5.0, 5.0], [1.0, 5.0]]] * 2, dtype=torch.float64)
        >>> labels = torch.tensor([0, 1])  # the same ring as a divider line and as a crossing
        >>> bool(torch.allclose(render_elements(ring, labels, (6, 6)), fast(ring, labels, (6, 6)), atol=1e-12))
        True
    """
    points, is_poly, size, taus, lengths, line_grad = _check_elements(points, labels, size, classes, tau_line,
                                                                      tau_polygon, lengths, line_grad)
    poly = is_poly.tolist()
    tau = [taus[1] if q else taus[0] for q in poly]
    out = dense_render(_as_float(points), size, tau, poly, lengths, bool(squared), line_grad)
    return out.to(points.dtype)


def _batched_distances(pix, a, b):
    """Squared distance ``(N, M)`` from ``pix (M, 2)`` to the nearest of each element's segments
    ``a, b (N, S, 2)``: the naive ``(N, M, S)`` tensor."""
    d = b - a
    w = pix[None, :, None, :] - a[:, None]
    len2 = (d * d).sum(-1)[:, None]
    safe = torch.where(len2 > 0, len2, torch.ones_like(len2))
    t = ((w * d[:, None]).sum(-1) / safe).clamp(0, 1)
    e = w - t[..., None] * d[:, None]
    return (e * e).sum(-1).min(-1).values


def batched_polylines(points: torch.Tensor, size, tau: float = 2.0) -> torch.Tensor:
    """Naive vectorized baseline: ``(N, P, 2)`` lines, every point valid, squared distance.

    Materializes the ``(N, H * W, P - 1)`` distance tensor (the naive implementation).

    Example:
        >>> m = batched_polylines(torch.tensor([[[0., 1.5], [4., 1.5]]]), (3, 4))
        >>> [round(v, 4) for v in m[0, :, 0].tolist()]
        [0.6065, 1.0, 0.6065]
    """
    pix = pixel_centres(size, points.dtype, points.device)
    d2 = _batched_distances(pix, points[:, :-1], points[:, 1:])
    return torch.exp(-d2 / tau).reshape(points.shape[0], *size)


def batched_polygons(points: torch.Tensor, size, tau: float = 4.0) -> torch.Tensor:
    """Naive vectorized baseline: ``(N, P, 2)`` closed rings, every point valid, squared distance.

    Example:
        >>> sq = torch.tensor([[[2.0, 2.0], [8.0, 2.0], [8.0, 8.0], [2.0, 8.0]]])
        >>> round(float(batched_polygons(sq, (10, 10))[0, 5, 5]), 4)
        0.8267
    """
    pix = pixel_centres(size, points.dtype, points.device)
    a, b = points, torch.roll(points, -1, 1)
    d2 = _batched_distances(pix, a, b)
    with torch.no_grad():
        x, y = pix[None, :, None, 0], pix[None, :, None, 1]
        ay, by = a[:, None, :, 1], b[:, None, :, 1]
        crosses = (ay > y) != (by > y)
        dy = torch.where(by != ay, by - ay, torch.ones_like(by))
        xc = a[:, None, :, 0] + (y - ay) * (b[:, None, :, 0] - a[:, None, :, 0]) / dy
        inside = ((crosses & (x > xc)).sum(-1) % 2) == 1
    c = torch.where(inside, 1.0, -1.0).to(points.dtype)
    return torch.sigmoid(c * d2 / tau).reshape(points.shape[0], *size)
