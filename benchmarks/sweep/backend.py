"""Renderers used by the sweep, and the raster IoU on the AP_raster canvas.

- :func:`fast_renderer` returns ``geomap.render.render_elements`` (the banded, custom-autograd
  renderer: the one whose per-step cost the study reports).
- :func:`dense_render_elements` is the obviously-correct dense formula (every pixel x every
  segment, plain autograd). It is the *baseline* of the cost study and a cross-check in the
  tests; it is never reported as the cost of geomap's renderer.
- :func:`raster_iou` is the AP_raster instance IoU: toolkit pixel mapping on the 480 x 240
  canvas, OpenCV ``polylines`` (lines) / ``fillPoly`` (polygons), 5 x 5 dilation.
"""
from __future__ import annotations

import cv2
import numpy as np
import torch

from geomap.classes import DEFAULT_CLASSES
from geomap.render.canvas import Canvas

__all__ = ["dense_render_elements", "fast_renderer", "raster_iou", "hard_masks"]


def _pixel_centres(size, dtype, device):
    h, w = size
    ys = torch.arange(h, dtype=dtype, device=device) + 0.5
    xs = torch.arange(w, dtype=dtype, device=device) + 0.5
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([xx, yy], dim=-1).reshape(-1, 2)       # (HW, 2) as (u, v)


def _segment_distance(pix, a, b, squared):
    """pix (M, 2); a, b (N, S, 2) -> distance (N, S, M) to each segment."""
    d = (b - a).unsqueeze(2)                                  # (N, S, 1, 2)
    q = pix.view(1, 1, -1, 2) - a.unsqueeze(2)                # (N, S, M, 2)
    dd = (d * d).sum(-1)
    t = ((q * d).sum(-1) / dd.clamp(min=1e-30)).clamp(0, 1)
    t = torch.where(dd > 0, t, torch.zeros_like(t))
    r = q - t.unsqueeze(-1) * d
    d2 = (r * r).sum(-1)
    if squared:
        return d2
    return torch.sqrt(d2.clamp(min=1e-30))


def dense_render_elements(points: torch.Tensor, labels: torch.Tensor, size, *, classes=DEFAULT_CLASSES,
                          tau_line: float = 2.0, tau_polygon: float = 4.0, lengths=None,
                          squared: bool = True) -> torch.Tensor:
    """The dense reference of ``geomap.render.render_elements`` (same signature and formula).

    Lines ``exp(-D / tau_line)``; polygons ``sigmoid(C * D / tau_polygon)`` with the ring
    closed and ``C`` from the even-odd rule; ``D`` the squared (px^2) or Euclidean (px)
    distance to the nearest segment; pixel ``(i, j)`` sampled at ``(j + 0.5, i + 0.5)``.
    Memory is ``O(N x S x H x W)``: use it on small problems only. ``lengths`` must be
    ``None`` (the sweep never pads).

    Args:
        points: ``(N, P, 2)`` pixel coordinates ``(u, v)``.
        labels: ``(N,)`` class ids.
        size: ``(H, W)``.

    Returns:
        ``(N, H, W)``.

    Example:
        >>> m = dense_render_elements(torch.tensor([[[0., 2.5], [4., 2.5]]]), torch.tensor([0]), (5, 4))
        >>> m[0, 2].tolist()
        [1.0, 1.0, 1.0, 1.0]
    """
    if lengths is not None:
        raise ValueError("lengths: the dense stand-in supports only lengths=None")
    h, w = size
    n, p, _ = points.shape
    pix = _pixel_centres(size, points.dtype, points.device)
    poly = classes.polygon_mask(labels.to(points.device))
    a_open, b_open = points[:, :-1], points[:, 1:]
    out = points.new_zeros((n, h * w))
    if p == 1:
        a_open, b_open = points, points
    line_idx = (~poly).nonzero().flatten()
    if line_idx.numel():
        dist = _segment_distance(pix, a_open[line_idx], b_open[line_idx], squared).amin(dim=1)
        out = out.index_copy(0, line_idx, torch.exp(-dist / tau_line))
    poly_idx = poly.nonzero().flatten()
    if poly_idx.numel():
        ring = points[poly_idx]
        a = ring
        b = torch.roll(ring, -1, dims=1)                      # closing segment included
        dist = _segment_distance(pix, a, b, squared).amin(dim=1)
        with torch.no_grad():
            px, py = pix[:, 0].view(1, 1, -1), pix[:, 1].view(1, 1, -1)
            ax, ay = a[..., 0].unsqueeze(-1), a[..., 1].unsqueeze(-1)
            bx, by = b[..., 0].unsqueeze(-1), b[..., 1].unsqueeze(-1)
            straddle = (ay > py) != (by > py)
            xcross = ax + (py - ay) * (bx - ax) / torch.where(by != ay, by - ay, torch.ones_like(by))
            crossings = (straddle & (px < xcross)).sum(dim=1)
            sign = torch.where(crossings % 2 == 1, 1.0, -1.0).to(points.dtype)
        out = out.index_copy(0, poly_idx, torch.sigmoid(sign * dist / tau_polygon))
    return out.view(n, h, w)


def fast_renderer():
    """``geomap.render.render_elements``, or ``None`` when it is not available."""
    try:
        from geomap.render import render_elements
    except ImportError:
        try:
            from geomap.render.soft import render_elements
        except ImportError:
            return None
    return render_elements


_AP = Canvas.ap_raster()


def hard_masks(points_m: np.ndarray, polygon: np.ndarray, canvas: Canvas = _AP, dilation: int = 5) -> np.ndarray:
    """AP_raster instance masks: toolkit pixel mapping, OpenCV lines / filled polygons, square
    dilation.

    Uses ``geomap.render.hard_polyline`` / ``hard_polygon`` / ``dilate_square`` when they
    exist, else the same OpenCV calls directly (``polylines(..., isClosed=False, thickness=1)``
    8-connected, ``fillPoly``, ``dilate`` with a ``k x k`` square).

    Args:
        points_m: ``(N, P, 2)`` metres.
        polygon: ``(N,)`` bool.
        canvas: the metric canvas (default 480 x 240).
        dilation: square structuring element size.

    Returns:
        ``(N, H, W)`` uint8 0/1.
    """
    pix = canvas.toolkit_pixels(points_m).astype(np.int32)
    h, w = canvas.size
    try:
        from geomap.render import dilate_square, hard_polygon, hard_polyline
    except ImportError:
        hard_polyline = hard_polygon = dilate_square = None
    kernel = np.ones((dilation, dilation), np.uint8)
    out = np.zeros((len(pix), h, w), np.uint8)
    for k, (pts, is_poly) in enumerate(zip(pix, polygon)):
        if hard_polyline is not None:
            m = hard_polygon(pts, (h, w)) if is_poly else hard_polyline(pts, (h, w), thickness=1)
            out[k] = dilate_square(np.ascontiguousarray(m, dtype=np.uint8), dilation)
        else:
            m = np.zeros((h, w), np.uint8)
            if is_poly:
                cv2.fillPoly(m, [pts.reshape(-1, 1, 2)], 1)
            else:
                cv2.polylines(m, [pts.reshape(-1, 1, 2)], False, 1, thickness=1)
            out[k] = cv2.dilate(m, kernel)
    return out


def raster_iou(pred_m, gt_m, polygon, canvas: Canvas = _AP) -> np.ndarray:
    """Per-element IoU of the AP_raster masks of prediction and ground truth.

    Args:
        pred_m: ``(N, P, 2)`` metres (tensor or array).
        gt_m: ``(N, Q, 2)`` metres.
        polygon: ``(N,)`` bool (fillPoly for True, polylines for False).

    Returns:
        ``(N,)`` float64.

    Example:
        >>> g = np.array([[[0., -10.], [0., 10.]]])
        >>> raster_iou(g, g, np.array([False])).tolist(), raster_iou(g + [0.625, 0], g, np.array([False])).round(3).tolist()
        ([1.0], [0.0])
    """
    as_np = lambda t: t.detach().cpu().double().numpy() if isinstance(t, torch.Tensor) else np.asarray(t, np.float64)
    polygon = as_np(polygon).astype(bool) if not isinstance(polygon, np.ndarray) else polygon.astype(bool)
    a = hard_masks(as_np(pred_m), polygon, canvas).reshape(len(polygon), -1).astype(bool)
    b = hard_masks(as_np(gt_m), polygon, canvas).reshape(len(polygon), -1).astype(bool)
    inter = (a & b).sum(-1)
    union = (a | b).sum(-1)
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)
