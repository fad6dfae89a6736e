"""The BEV canvas: the one place where metres meet pixels.

Frames: the ego BEV frame, ``x`` lateral (right positive), ``y`` longitudinal (forward
positive), metres. A canvas covers ``x_range x y_range`` with ``height`` rows along ``y`` and
``width`` columns along ``x``.

Pixel convention of geomap's renderers: continuous pixel coordinates ``(u, v)`` with
``u = (x - x_min) / (x_max - x_min) * width`` (column axis) and
``v = (y - y_min) / (y_max - y_min) * height`` (row axis). Pixel ``(i, j)`` is the unit square
``[j, j + 1) x [i, i + 1)`` and is sampled at its centre ``(j + 0.5, i + 0.5)``. Row 0 is the
``y_min`` (rear) edge: there is no flip, as in the AP_raster toolkit; plot with
``origin="lower"`` and :attr:`Canvas.extent`.

The AP_raster toolkit's mapping (:meth:`Canvas.toolkit_pixels`) uses the same scale but
rounds with ``numpy.around`` (half to even) and treats integer coordinates as pixel centres
(OpenCV's convention), i.e. it has no ``+0.5`` centre offset.

>>> import torch
>>> c = Canvas()
>>> c.size, c.metres_per_pixel
((256, 128), (0.234375, 0.234375))
>>> c.to_pixels(torch.tensor([[0.0, 0.0], [15.0, 30.0]])).tolist()
[[64.0, 128.0], [128.0, 256.0]]
"""
from __future__ import annotations

from dataclasses import dataclass

from typing import TYPE_CHECKING

import numpy as np

from .._checks import check_size, is_tensor

if TYPE_CHECKING:  # imported for tensor inputs only: metres <-> pixels of numpy arrays need no torch
    import torch

__all__ = ["Canvas", "AP_RASTER_CANVAS", "MAX_SIDE", "MAX_PIXELS", "MAX_SPAN_M"]

MAX_SIDE = 16384
"""The largest height or width of a canvas (pixels)."""
MAX_PIXELS = 2 ** 26
"""The largest ``height * width`` of a canvas (a float32 raster of it is 256 MiB)."""
MAX_SPAN_M = 2e6
"""The largest extent of ``x_range`` or ``y_range`` (metres; element coordinates stop at 1e6 m)."""


def _check_range(value, name):
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a pair (min, max) of numbers, got {value!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        raise ValueError(f"{name}: expected finite (min, max) with min < max, got {value!r}")
    if hi - lo > MAX_SPAN_M:
        raise ValueError(f"{name}: expected an extent max - min <= {MAX_SPAN_M:g} m, got {value!r}")
    return lo, hi


def _as_points(points, name="points"):
    """Return (array_module_tensor, is_torch); accepts torch tensors, numpy arrays, lists."""
    if is_tensor(points):
        if not points.dtype.is_floating_point:
            import torch

            points = points.to(torch.get_default_dtype())
        return points, True
    arr = np.asarray(points, dtype=np.float64)
    return arr, False


def _check_last_dim(points, name):
    if points.ndim < 1 or points.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (..., 2), got shape {tuple(points.shape)}")
    finite = bool(points.isfinite().all()) if hasattr(points, "isfinite") else bool(np.isfinite(points).all())
    if not finite:
        raise ValueError(f"{name}: expected finite values, got NaN or inf (shape {tuple(points.shape)})")


@dataclass(frozen=True)
class Canvas:
    """A BEV raster: range in metres and size in pixels.

    Args:
        x_range: ``(x_min, x_max)`` lateral range in metres, default ``(-15, 15)``.
        y_range: ``(y_min, y_max)`` longitudinal range in metres, default ``(-30, 30)``.
        height: rows (along ``y``), default 256; in ``[1, MAX_SIDE]``.
        width: columns (along ``x``), default 128; in ``[1, MAX_SIDE]``, ``height * width <=
            MAX_PIXELS``.

    Raises:
        ValueError: a range not finite, empty or wider than :data:`MAX_SPAN_M`; a size out of range.

    Example:
        >>> Canvas(height=480, width=240).metres_per_pixel
        (0.125, 0.125)
    """

    x_range: tuple[float, float] = (-15.0, 15.0)
    y_range: tuple[float, float] = (-30.0, 30.0)
    height: int = 256
    width: int = 128

    def __post_init__(self):
        object.__setattr__(self, "x_range", _check_range(self.x_range, "x_range"))
        object.__setattr__(self, "y_range", _check_range(self.y_range, "y_range"))
        h, w = check_size((self.height, self.width), "(height, width)")
        if max(h, w) > MAX_SIDE or h * w > MAX_PIXELS:
            raise ValueError(f"(height, width): expected each side <= {MAX_SIDE} and height * width <= {MAX_PIXELS} "
                             f"(2^26) pixels, got {(h, w)}")
        object.__setattr__(self, "height", h)
        object.__setattr__(self, "width", w)

    # -- constructors -------------------------------------------------------------------
    @classmethod
    def ap_raster(cls) -> "Canvas":
        """The AP_raster toolkit's canvas: 480 x 240 over the default range (0.125 m/px)."""
        return cls(height=480, width=240)

    def resized(self, height: int, width: int) -> "Canvas":
        """The same range at another size.

        Example:
            >>> Canvas().resized(64, 32).size
            (64, 32)
        """
        return Canvas(self.x_range, self.y_range, height, width)

    # -- properties ---------------------------------------------------------------------
    @property
    def size(self) -> tuple[int, int]:
        """``(H, W)``."""
        return (self.height, self.width)

    @property
    def pc_range(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)``."""
        return (self.x_range[0], self.y_range[0], self.x_range[1], self.y_range[1])

    @property
    def metres_per_pixel(self) -> tuple[float, float]:
        """``(along x, along y)`` pixel size in metres."""
        return ((self.x_range[1] - self.x_range[0]) / self.width,
                (self.y_range[1] - self.y_range[0]) / self.height)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` for ``matplotlib.imshow(..., origin="lower")``."""
        return (self.x_range[0], self.x_range[1], self.y_range[0], self.y_range[1])

    # -- conversions (torch in -> torch out, anything else -> numpy float64) ----------------
    def _scale_offset(self, like, is_torch):
        off = (self.x_range[0], self.y_range[0])
        span = (self.x_range[1] - self.x_range[0], self.y_range[1] - self.y_range[0])
        if is_torch:
            import torch

            return (torch.tensor(off, dtype=like.dtype, device=like.device),
                    torch.tensor(span, dtype=like.dtype, device=like.device))
        return np.array(off), np.array(span)

    def _size_wh(self, like, is_torch):
        if is_torch:
            import torch

            return torch.tensor([self.width, self.height], dtype=like.dtype, device=like.device)
        return np.array([self.width, self.height], dtype=np.float64)

    def normalize(self, points):
        """Metres ``(..., 2)`` -> normalized ``[0, 1]`` coordinates (what a model predicts).

        Example:
            >>> Canvas().normalize([[0.0, 0.0]]).tolist()
            [[0.5, 0.5]]
        """
        p, t = _as_points(points)
        _check_last_dim(p, "points")
        off, span = self._scale_offset(p, t)
        return (p - off) / span

    def denormalize(self, points):
        """Normalized ``[0, 1]`` -> metres; inverse of :meth:`normalize`."""
        p, t = _as_points(points)
        _check_last_dim(p, "points")
        off, span = self._scale_offset(p, t)
        return p * span + off

    def normalized_to_pixels(self, points):
        """Normalized ``[0, 1]`` -> continuous pixel coordinates ``(u, v)`` of this canvas."""
        p, t = _as_points(points)
        _check_last_dim(p, "points")
        return p * self._size_wh(p, t)

    def pixels_to_normalized(self, pixels):
        """Continuous pixel coordinates -> normalized ``[0, 1]``."""
        p, t = _as_points(pixels)
        _check_last_dim(p, "pixels")
        return p / self._size_wh(p, t)

    def to_pixels(self, points):
        """Metres ``(..., 2)`` -> continuous pixel coordinates ``(u, v)`` (see module doc)."""
        return self.normalized_to_pixels(self.normalize(points))

    def from_pixels(self, pixels):
        """Continuous pixel coordinates ``(u, v)`` -> metres; inverse of :meth:`to_pixels`.

        Example:
            >>> Canvas().from_pixels([[64.0, 128.0]]).tolist()
            [[0.0, 0.0]]
        """
        return self.denormalize(self.pixels_to_normalized(pixels))

    def toolkit_pixels(self, points) -> np.ndarray:
        """The AP_raster toolkit's mapping: metres -> int pixel ``(col, row)``, ``numpy.around``
        (round half to even), no centre offset, no y flip.

        Example:
            >>> Canvas.ap_raster().toolkit_pixels([[0.0625, 0.0], [0.1875, 0.0]]).tolist()
            [[120, 240], [122, 240]]
        """
        if is_tensor(points):
            points = points.detach().cpu().double().numpy()
        p = np.asarray(points, dtype=np.float64)
        _check_last_dim(p, "points")
        x = (p[..., 0] - self.x_range[0]) / (self.x_range[1] - self.x_range[0]) * self.width
        y = (p[..., 1] - self.y_range[0]) / (self.y_range[1] - self.y_range[0]) * self.height
        return np.stack([np.around(x), np.around(y)], axis=-1).astype(np.int64)

    def pixel_centres(self, dtype=None, device=None) -> torch.Tensor:
        """Metre coordinates of every pixel centre, shape ``(H, W, 2)`` as ``(x, y)``
        (``dtype`` default ``torch.float32``).

        Example:
            >>> Canvas(height=2, width=2).pixel_centres()[0, 0].tolist()
            [-7.5, -15.0]
        """
        import torch

        dtype = torch.float32 if dtype is None else dtype
        sx, sy = self.metres_per_pixel
        xs = self.x_range[0] + (torch.arange(self.width, dtype=dtype, device=device) + 0.5) * sx
        ys = self.y_range[0] + (torch.arange(self.height, dtype=dtype, device=device) + 0.5) * sy
        yy, xx = torch.meshgrid(ys, xs, indexing="ij")
        return torch.stack([xx, yy], dim=-1)

    def contains(self, points):
        """Boolean mask ``(...)``: the point in metres lies inside the range (edges included)."""
        p, t = _as_points(points)
        if p.ndim < 1 or p.shape[-1] != 2:  # NaN is simply not contained
            raise ValueError(f"points: expected shape (..., 2), got shape {tuple(p.shape)}")
        x, y = p[..., 0], p[..., 1]
        return (x >= self.x_range[0]) & (x <= self.x_range[1]) & (y >= self.y_range[0]) & (y <= self.y_range[1])


AP_RASTER_CANVAS = Canvas.ap_raster()
