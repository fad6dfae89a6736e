"""The raster IoU of the sweep on the AP_raster canvas.

The study renders with ``geomap.render.render_elements``; its cost baseline is the dense
reference ``geomap.render.reference.render_elements`` (never reported as geomap's cost).
:func:`raster_iou` is the AP_raster instance IoU: toolkit pixel mapping on the 480 x 240
canvas, OpenCV ``polylines`` (lines) / ``fillPoly`` (polygons), 5 x 5 dilation.
"""
from __future__ import annotations

import numpy as np
import torch

from geomap.render import dilate_square, hard_polygon, hard_polyline
from geomap.render.canvas import Canvas

__all__ = ["raster_iou", "hard_masks"]


_AP = Canvas.ap_raster()


def hard_masks(points_m: np.ndarray, polygon: np.ndarray, canvas: Canvas = _AP, dilation: int = 5) -> np.ndarray:
    """AP_raster instance masks: toolkit pixel mapping, OpenCV lines / filled polygons, square
    dilation.

    Uses ``geomap.render.hard_polyline`` / ``hard_polygon`` / ``dilate_square`` (OpenCV
    ``polylines(..., isClosed=False, thickness=1)`` 8-connected, ``fillPoly``, a ``k x k``
    square dilation).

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
    out = np.zeros((len(pix), h, w), np.uint8)
    for k, (pts, is_poly) in enumerate(zip(pix, polygon)):
        m = hard_polygon(pts, (h, w)) if is_poly else hard_polyline(pts, (h, w), thickness=1)
        out[k] = dilate_square(np.ascontiguousarray(m, dtype=np.uint8), dilation)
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
