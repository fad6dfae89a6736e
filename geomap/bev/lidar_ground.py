"""The road's height under every BEV cell, measured from a LiDAR sweep.

:func:`ground_from_points` turns the returns of one sweep (ego frame, x right, y forward, z
up) into a ``(H, W)`` height grid on a :class:`~geomap.render.Canvas`: the lowest return of
each cell (objects stand *on* the ground: vehicles, poles, facades, trees and kerbs return
above it), then a robust smooth surface through those lows, a normalized Gaussian convolution
(each cell the weighted mean of the kept lows around it) refitted ``iterations`` times with
the lows more than ``tolerance_m`` above the surface dropped (raised sidewalks, car roofs in
cells the ground is not seen in). Cells too far from any kept low take the nearest cell's
height. It is the measured counterpart of the synthetic world's true relief: a camera
network's pixels can be lifted onto it (``model.lifting.pixel_surface='lidar'``).

>>> import torch
>>> from geomap.render import Canvas
>>> xy = torch.rand(2000, 2) * torch.tensor([30.0, 60.0]) - torch.tensor([15.0, 30.0])
>>> pts = torch.cat([xy, torch.full((2000, 1), -0.3)], 1)  # a flat road 0.3 m below the origin
>>> h = ground_from_points(pts, Canvas().resized(16, 8))
>>> h.shape, round(float(h.min()), 4), round(float(h.max()), 4)
(torch.Size([16, 8]), -0.3, -0.3)
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["ground_from_points", "cell_lows"]


def _check_points(points) -> np.ndarray:
    if not isinstance(points, (torch.Tensor, np.ndarray)):
        raise TypeError(f"points: expected a (N, >=3) tensor or array, got {type(points).__name__}")
    p = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"points: expected shape (N, >=3) (x, y, z, ...), got shape {tuple(p.shape)}")
    p = p[:, :3].astype(np.float64)
    if not np.isfinite(p).all():
        raise ValueError("points: expected finite x, y, z, got NaN or inf")
    return p


def cell_lows(points, canvas) -> np.ndarray:
    """``(H, W)`` float64: the lowest ``z`` of the points in each cell of ``canvas``, ``inf``
    where a cell holds none (points off the canvas are ignored).

    Args:
        points: ``(N, >=3)`` ``(x, y, z, ...)`` in the ego frame (metres).
        canvas: the BEV :class:`~geomap.render.Canvas` (row ``i`` at increasing ``y``,
            column ``j`` at increasing ``x``, as :meth:`~geomap.render.Canvas.pixel_centres`).

    Example:
        >>> from geomap.render import Canvas
        >>> lows = cell_lows(np.array([[0.1, 0.1, 2.0], [0.2, 0.2, 0.5], [99.0, 0.0, 0.0]]), Canvas().resized(4, 2))
        >>> lows[2, 1], bool(np.isinf(lows[0, 0]))
        (np.float64(0.5), True)
    """
    p = _check_points(points)
    H, W = canvas.size
    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    j = np.floor((p[:, 0] - x0) / (x1 - x0) * W)
    i = np.floor((p[:, 1] - y0) / (y1 - y0) * H)
    ok = (j >= 0) & (j < W) & (i >= 0) & (i < H)
    lows = np.full(H * W, np.inf)
    np.minimum.at(lows, (i[ok] * W + j[ok]).astype(np.int64), p[ok, 2])
    return lows.reshape(H, W)


def ground_from_points(points, canvas, *, sigma_cells: float = 4.0, tolerance_m: float = 0.1,
                       iterations: int = 3) -> torch.Tensor:
    """The road's height ``(H, W)`` under the cells of ``canvas``, from a LiDAR sweep.

    Args:
        points: ``(N, >=3)`` returns ``(x, y, z, ...)`` in the ego frame (metres; extra
            columns such as intensity are ignored), a tensor or an array.
        canvas: the BEV :class:`~geomap.render.Canvas` of the heights.
        sigma_cells: the Gaussian sigma (cells) of the smooth surface (> 0).
        tolerance_m: lows more than this above the surface are dropped at each refit (> 0).
        iterations: refits after the first fit (>= 0).

    Returns:
        ``(H, W)`` float32 heights (metres, ego frame). No point on the canvas: zeros (the
        flat ground of the ego frame).

    Raises:
        TypeError / ValueError: ``points`` not an ``(N, >=3)`` finite tensor / array, or an
        option out of range.

    Example:
        >>> from geomap.render import Canvas
        >>> ground_from_points(np.zeros((0, 3)), Canvas().resized(4, 2)).abs().max().item()
        0.0
    """
    from scipy import ndimage

    if not (isinstance(sigma_cells, (int, float)) and 0 < sigma_cells <= 256):
        raise ValueError(f"sigma_cells: expected a sigma in (0, 256] cells, got {sigma_cells!r}")
    if not (isinstance(tolerance_m, (int, float)) and tolerance_m > 0):
        raise ValueError(f"tolerance_m: expected a tolerance > 0 (metres), got {tolerance_m!r}")
    if not (isinstance(iterations, int) and not isinstance(iterations, bool) and 0 <= iterations <= 100):
        raise ValueError(f"iterations: expected an int in [0, 100], got {iterations!r}")
    lows = cell_lows(points, canvas)
    seen = np.isfinite(lows)
    if not seen.any():
        return torch.zeros(canvas.size)
    values = np.where(seen, lows, 0.0)

    def smooth(keep):
        w = ndimage.gaussian_filter(keep.astype(np.float64), sigma_cells, mode="nearest")
        s = ndimage.gaussian_filter(np.where(keep, values, 0.0), sigma_cells, mode="nearest")
        return s / np.where(w > 1e-9, w, 1.0), w > 1e-9

    surface, known = smooth(seen)
    for _ in range(iterations):
        keep = seen & (values <= surface + tolerance_m)
        if not keep.any():
            break
        surface, known = smooth(keep)
    if not known.all():  # beyond the kernel of every kept low: the nearest known cell's height
        _, (ii, jj) = ndimage.distance_transform_edt(~known, return_indices=True)
        surface = surface[ii, jj]
    return torch.from_numpy(surface.astype(np.float32))
