"""The road's height under every BEV cell, measured from a LiDAR sweep.

:func:`ground_from_points` turns the returns of one sweep (ego frame, x right, y forward, z
up) into a ``(H, W)`` height grid on a :class:`~geomap.render.Canvas`: the lowest return of
each cell (objects stand *on* the ground: vehicles, poles, facades, trees and kerbs return
above it), then a robust smooth surface through those lows, a Gaussian-weighted local plane (each
cell the value at it of the plane fitted, least squares, to the kept lows around it: a
sloped road stays sloped up to the canvas's edges) refitted ``iterations`` times with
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

import math

import numpy as np
import torch

from .._checks import check_point_cloud

__all__ = ["ground_from_points", "cell_lows"]

RIDGE = 1e-3
"""Ridge of the local plane's slopes, relative to the kernel's weight x sigma^2 (cells, per axis)."""
MIN_WEIGHT = math.exp(-2.0)
"""A cell's plane is fitted where the kept lows' kernel weight exceeds this x one cell's own
weight (one low 2 sigma away); cells beyond take the nearest fitted cell's height."""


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
    p = check_point_cloud(points)
    H, W = canvas.size
    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    j = np.floor((p[:, 0] - x0) / (x1 - x0) * W)
    i = np.floor((p[:, 1] - y0) / (y1 - y0) * H)
    ok = (j >= 0) & (j < W) & (i >= 0) & (i < H)
    lows = np.full(H * W, np.inf)
    np.minimum.at(lows, (i[ok] * W + j[ok]).astype(np.int64), p[ok, 2])
    return lows.reshape(H, W)


def ground_from_points(points, canvas, *, sigma_m: float = 2.8125, tolerance_m: float = 0.05,
                       iterations: int = 3) -> torch.Tensor:
    """The road's height ``(H, W)`` under the cells of ``canvas``, from a LiDAR sweep.

    Args:
        points: ``(N, >=3)`` returns ``(x, y, z, ...)`` in the ego frame (metres; extra
            columns such as intensity are ignored), a tensor or an array.
        canvas: the BEV :class:`~geomap.render.Canvas` of the heights.
        sigma_m: the Gaussian sigma (metres) of the local planes (> 0; in cells along each
            axis of the canvas). The default 2.8125 m (6 of the camera configs' 0.47 m cells) and
            ``tolerance_m`` 0.05 gave the smallest error against the rich synthetic world's
            relief among sigma 1-5 m and 0.03-0.1 m (0.135 m mean absolute error over 6
            frames, the flat guess 0.467 m).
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

    if not (isinstance(sigma_m, (int, float)) and 0 < sigma_m <= 1000):
        raise ValueError(f"sigma_m: expected a sigma in (0, 1000] metres, got {sigma_m!r}")
    if not (isinstance(tolerance_m, (int, float)) and tolerance_m > 0):
        raise ValueError(f"tolerance_m: expected a tolerance > 0 (metres), got {tolerance_m!r}")
    if not (isinstance(iterations, int) and not isinstance(iterations, bool) and 0 <= iterations <= 100):
        raise ValueError(f"iterations: expected an int in [0, 100], got {iterations!r}")
    H, W = canvas.size
    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    sigma = (sigma_m * H / (y1 - y0), sigma_m * W / (x1 - x0))  # cells along rows (y) and columns (x)
    if min(sigma) < 0.05 or max(sigma) > 256:
        raise ValueError(f"sigma_m: {sigma_m} m is {sigma[0]:.3g} x {sigma[1]:.3g} cells of the canvas; "
                         f"expected 0.05-256 cells")
    lows = cell_lows(points, canvas)
    seen = np.isfinite(lows)
    if not seen.any():
        return torch.zeros(canvas.size)
    values = np.where(seen, lows, 0.0)
    surface, known = _local_planes(values, seen, sigma)
    for _ in range(iterations):
        keep = seen & (values <= surface + tolerance_m)
        if not keep.any():
            break
        surface, known = _local_planes(values, keep, sigma)
    if not known.all():  # beyond the kernel of every kept low: the nearest known cell's height
        _, (fi, fj) = ndimage.distance_transform_edt(~known, return_indices=True)
        surface = surface[fi, fj]
    return torch.from_numpy(surface.astype(np.float32))


def _local_planes(values: np.ndarray, keep: np.ndarray, sigma) -> tuple[np.ndarray, np.ndarray]:
    """Per cell the value at it of the Gaussian-weighted least-squares plane through the kept
    cells around it (``sigma``: (rows, columns) in cells; no data outside the grid), and where
    that fit is made (``known``: the kept weight exceeds :data:`MIN_WEIGHT` x one cell's own)."""
    from scipy import ndimage

    H, W = values.shape
    ii, jj = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    centre = 1.0  # one cell's own weight in the kernel (scipy's: truncated at 4 sigma)
    for sg in sigma:
        r = int(4.0 * sg + 0.5)
        centre /= np.exp(-0.5 * (np.arange(-r, r + 1) / sg) ** 2).sum()
    w = keep.astype(np.float64)
    g = lambda a: ndimage.gaussian_filter(a, sigma, mode="constant")  # noqa: E731  (no data outside)
    s0, si, sj, sz = g(w), g(w * ii), g(w * jj), g(w * values)
    sii, sij, sjj, siz, sjz = g(w * ii * ii), g(w * ii * jj), g(w * jj * jj), g(w * ii * values), g(w * jj * values)
    # the moments about the cell itself (relative coordinates di = i' - i, dj = j' - j)
    mi, mj = si - ii * s0, sj - jj * s0
    mii = sii - 2 * ii * si + ii * ii * s0
    mjj = sjj - 2 * jj * sj + jj * jj * s0
    mij = sij - ii * sj - jj * si + ii * jj * s0
    mz, miz, mjz = sz, siz - ii * sz, sjz - jj * sz
    # the slopes' ridge: a level fit where the lows do not span a plane
    a = np.stack([np.stack([s0, mi, mj], -1), np.stack([mi, mii + RIDGE * s0 * sigma[0] ** 2, mij], -1),
                  np.stack([mj, mij, mjj + RIDGE * s0 * sigma[1] ** 2], -1)], -2)
    known = s0 > MIN_WEIGHT * centre  # within about 2 sigma of a kept low
    a[~known] = np.eye(3)
    rhs = np.stack([mz, miz, mjz], -1)
    rhs[~known] = 0.0
    return np.linalg.solve(a, rhs[..., None])[..., 0, 0], known
