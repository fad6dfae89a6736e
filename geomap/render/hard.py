"""Hard (binary) rasterizers: OpenCV scanline rendering of polylines and polygons.

These are what the AP_raster metric builds on. Coordinates are OpenCV's: ``points`` is
``(P, 2)`` as ``(col, row)`` pixels and an *integer* coordinate is a pixel centre (unlike the
soft renderers, whose pixel ``(i, j)`` is sampled at ``(j + 0.5, i + 0.5)``). Floating point
input is scaled by ``2**shift`` and rounded half to even (``numpy.around``), then handed to
OpenCV as fixed-point ``int32`` with ``shift`` fractional bits; integer input is taken as
already fixed-point. Output masks are ``uint8`` with values 0/1.

OpenCV semantics are kept exactly (the metric must match the reference toolkit, which calls
OpenCV): a polyline of a single point draws *nothing*, a polygon of a single point draws one
pixel, a polygon ring is closed implicitly and filled by OpenCV's scanline rule.

>>> m = hard_polyline([[0, 0], [3, 0]], (2, 5))
>>> m.tolist()
[[1, 1, 1, 1, 0], [0, 0, 0, 0, 0]]
>>> int(dilate_square(m, 3).sum())
10
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np
import torch

from .._checks import check_size

__all__ = [
    "hard_polyline",
    "hard_polygon",
    "dilate_square",
    "hard_render",
    "hard_render_local",
    "to_cv_points",
]

_INT32_MAX = 2**31 - 1
_LINE_TYPES = (cv2.LINE_4, cv2.LINE_8, cv2.LINE_AA)


def _check_line_type(line_type):
    if line_type not in _LINE_TYPES:
        raise ValueError(f"line_type: expected cv2.LINE_4, cv2.LINE_8 or cv2.LINE_AA, got {line_type!r}")
    return int(line_type)


def _check_shift(shift):
    if isinstance(shift, bool) or not isinstance(shift, (int, np.integer)) or not 0 <= shift <= 16:
        raise ValueError(f"shift: expected an integer in [0, 16] (fractional bits), got {shift!r}")
    return int(shift)


def to_cv_points(points, shift: int = 0, name: str = "points") -> np.ndarray:
    """Convert ``(P, 2)`` pixel coordinates to OpenCV's contiguous ``int32`` fixed-point array.

    Args:
        points: ``(P, 2)`` numpy array, torch tensor or nested list of ``(col, row)``.
            Floats are scaled by ``2**shift`` and rounded half to even; integers are used as is.
        shift: number of fractional bits (OpenCV's ``shift``).
        name: argument name for error messages.

    Returns:
        ``(P, 2)`` ``int32`` C-contiguous array.

    Example:
        >>> to_cv_points([[0.5, 1.5], [2.25, 0.0]]).tolist()
        [[0, 2], [2, 0]]
    """
    if isinstance(points, torch.Tensor):
        points = points.detach().cpu().numpy()
    arr = np.asarray(points)
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise TypeError(f"{name}: expected a real (P, 2) array of pixel coordinates, got dtype {arr.dtype}")
    if arr.size == 0:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (P, 2), got shape {arr.shape}")
    if arr.dtype.kind == "f":
        if not np.isfinite(arr).all():
            raise ValueError(f"{name}: expected finite values, got NaN or inf")
        arr = np.around(arr.astype(np.float64) * float(2**shift))
    lim = _INT32_MAX >> 1
    if arr.size and (arr.max() > lim or arr.min() < -lim):
        raise ValueError(f"{name}: coordinates must fit OpenCV's int32 range (|v| <= {lim} after the shift), "
                         f"got values in [{arr.min()}, {arr.max()}]")
    return np.ascontiguousarray(arr, dtype=np.int32)


def hard_polyline(points, size, *, thickness: int = 1, line_type: int = cv2.LINE_8, shift: int = 0,
                  closed: bool = False) -> np.ndarray:
    """Rasterize one polyline with OpenCV ``polylines``.

    Args:
        points: ``(P, 2)`` pixel coordinates ``(col, row)``, numpy or torch (see module doc).
        size: ``(H, W)`` of the mask.
        thickness: line thickness in pixels (OpenCV semantics), >= 1.
        line_type: ``cv2.LINE_8`` (default, as the toolkit), ``cv2.LINE_4`` or ``cv2.LINE_AA``
            (anti-aliased values are thresholded at > 0).
        shift: fractional bits of the fixed-point coordinates.
        closed: draw the closing segment from the last point to the first.

    Returns:
        ``(H, W)`` ``uint8`` mask with values 0/1. A single point draws nothing (OpenCV).

    Example:
        >>> hard_polyline([[0, 0], [2, 2]], (3, 3)).tolist()
        [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    """
    h, w = check_size(size)
    if isinstance(thickness, bool) or not isinstance(thickness, (int, np.integer)) or thickness < 1:
        raise ValueError(f"thickness: expected an integer >= 1, got {thickness!r}")
    line_type = _check_line_type(line_type)
    shift = _check_shift(shift)
    pts = to_cv_points(points, shift)
    mask = np.zeros((h, w), np.uint8)
    if len(pts):
        cv2.polylines(mask, [pts], bool(closed), 1 if line_type != cv2.LINE_AA else 255, int(thickness),
                      line_type, shift)
    if line_type == cv2.LINE_AA:
        mask = (mask > 0).astype(np.uint8)
    return mask


def hard_polygon(points, size, *, line_type: int = cv2.LINE_8, shift: int = 0) -> np.ndarray:
    """Fill one polygon ring with OpenCV ``fillPoly`` (closed implicitly, either orientation).

    Args:
        points: ``(P, 2)`` pixel coordinates ``(col, row)`` of the ring, numpy or torch.
        size: ``(H, W)`` of the mask.
        line_type: ``cv2.LINE_8`` (default, as the toolkit), ``cv2.LINE_4`` or ``cv2.LINE_AA``.
        shift: fractional bits of the fixed-point coordinates.

    Returns:
        ``(H, W)`` ``uint8`` mask with values 0/1 (0 points: empty mask).

    Example:
        >>> int(hard_polygon([[0, 0], [3, 0], [3, 2], [0, 2]], (4, 5)).sum())
        12
    """
    h, w = check_size(size)
    line_type = _check_line_type(line_type)
    shift = _check_shift(shift)
    pts = to_cv_points(points, shift)
    mask = np.zeros((h, w), np.uint8)
    if len(pts):
        cv2.fillPoly(mask, [pts], 1 if line_type != cv2.LINE_AA else 255, line_type, shift)
    if line_type == cv2.LINE_AA:
        mask = (mask > 0).astype(np.uint8)
    return mask


def _kernel(k):
    return np.ones((k, k), np.uint8)


def dilate_square(mask, k: int) -> np.ndarray:
    """Dilate a 0/1 mask with a ``k x k`` square (equals scikit-image's grey dilation).

    For even ``k`` the square extends ``k // 2`` pixels before and ``(k - 1) // 2`` after the
    pixel, as scikit-image's ``dilation(mask, footprint_rectangle((k, k)))``.

    Args:
        mask: ``(H, W)`` array (numpy or torch), nonzero = set.
        k: side of the square, >= 1 (1 = identity).

    Returns:
        ``(H, W)`` ``uint8`` mask with values 0/1.

    Example:
        >>> int(dilate_square(np.eye(3, dtype=np.uint8), 3).sum())
        9
    """
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ValueError(f"k: expected an integer >= 1, got {k!r}")
    if isinstance(mask, torch.Tensor):
        mask = mask.detach().cpu().numpy()
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask: expected shape (H, W), got shape {m.shape}")
    m = (m != 0).astype(np.uint8)
    if k == 1 or m.size == 0:
        return m
    return cv2.dilate(m, _kernel(int(k)), anchor=((k - 1) // 2, (k - 1) // 2))


def hard_render_local(points, size, geometry: str, *, dilation: int = 1, thickness: int = 1,
                      line_type: int = cv2.LINE_8, shift: int = 0):
    """Render one element only inside its (dilated) bounding box.

    Gives exactly the pixels of ``dilate_square(hard_polyline(...) or hard_polygon(...), dilation)``
    on the full ``(H, W)`` canvas, cropped to the smallest box that holds them: OpenCV clips
    against the canvas only on the sides where the element leaves it, so rendering inside
    ``canvas ∩ (bbox + margin)`` reproduces the full-canvas clipping to the pixel.

    Args:
        points: ``(P, 2)`` pixel coordinates ``(col, row)`` (see module doc).
        size: ``(H, W)`` of the full canvas.
        geometry: ``"line"`` or ``"polygon"``.
        dilation: side of the square dilation (1 = none).
        thickness: polyline thickness (lines only).
        line_type: OpenCV line type.
        shift: fractional bits.

    Returns:
        ``(crop, (row0, col0))``: ``crop`` is a ``uint8`` 0/1 array whose pixel ``(0, 0)`` is
        canvas pixel ``(row0, col0)``; an element that misses the canvas gives a ``(0, 0)`` crop.

    Example:
        >>> crop, (r0, c0) = hard_render_local([[10, 5], [12, 5]], (20, 30), "line", dilation=3)
        >>> crop.shape, (r0, c0), int(crop.sum())
        ((3, 5), (4, 9), 15)
    """
    h, w = check_size(size)
    if geometry not in ("line", "polygon"):
        raise ValueError(f"geometry: expected 'line' or 'polygon', got {geometry!r}")
    if isinstance(dilation, bool) or not isinstance(dilation, (int, np.integer)) or dilation < 1:
        raise ValueError(f"dilation: expected an integer >= 1, got {dilation!r}")
    shift = _check_shift(shift)
    line_type = _check_line_type(line_type)
    pts = to_cv_points(points, shift)
    return _render_local(pts, h, w, geometry == "polygon", int(dilation), int(thickness), line_type, shift)


_EMPTY = np.zeros((0, 0), np.uint8)


def _render_local(pts, h, w, is_polygon, dilation, thickness, line_type, shift, tight=True):
    """Core of :func:`hard_render_local` on validated int32 points (no checks: hot path).

    With ``tight=False`` the crop is the render box itself (a superset of the set pixels)."""
    n = len(pts)
    if n == 0 or (n == 1 and not is_polygon):
        return _EMPTY, (0, 0)
    # integer pixel bounds of the points (conservative for fixed-point input)
    x0 = int(pts[:, 0].min()) >> shift
    x1 = -((-int(pts[:, 0].max())) >> shift)
    y0 = int(pts[:, 1].min()) >> shift
    y1 = -((-int(pts[:, 1].max())) >> shift)
    m = dilation // 2 + (thickness + 1) // 2 + 1
    c0 = max(0, x0 - m)
    c1 = min(w - 1, x1 + m)
    r0 = max(0, y0 - m)
    r1 = min(h - 1, y1 + m)
    if c0 > c1 or r0 > r1:
        return _EMPTY, (0, 0)
    buf = np.zeros((r1 - r0 + 1, c1 - c0 + 1), np.uint8)
    local = pts - np.array([c0 << shift, r0 << shift], np.int32)
    val = 255 if line_type == cv2.LINE_AA else 1
    if is_polygon:
        cv2.fillPoly(buf, [local], val, line_type, shift)
    else:
        cv2.polylines(buf, [local], False, val, thickness, line_type, shift)
    if line_type == cv2.LINE_AA:
        buf = (buf > 0).astype(np.uint8)
    if dilation > 1:
        # the margin m >= dilation // 2 holds the dilation's reach; canvas edges cut it as on the canvas
        buf = cv2.dilate(buf, _kernel(dilation), anchor=((dilation - 1) // 2, (dilation - 1) // 2),
                         borderType=cv2.BORDER_CONSTANT, borderValue=0)
    if not tight:
        return buf, (r0, c0)
    rows = np.flatnonzero(buf.any(axis=1))
    if rows.size == 0:
        return _EMPTY, (0, 0)
    cols = np.flatnonzero(buf.any(axis=0))
    ra, rb, ca, cb = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    return buf[ra:rb, ca:cb], (r0 + int(ra), c0 + int(ca))


def hard_render(points, size, geometries, *, lengths=None, thickness: int = 1, line_type: int = cv2.LINE_8,
                shift: int = 0, dilation: int = 1) -> np.ndarray:
    """Render a batch of elements, each as a line or a polygon, to full masks.

    Args:
        points: a list of ``(P_k, 2)`` arrays, or a padded ``(N, P, 2)`` array/tensor with
            ``lengths`` ``(N,)`` giving the valid points of each element.
        size: ``(H, W)``.
        geometries: one of ``"line"``/``"polygon"`` for all elements, or a sequence of ``N`` of them.
        lengths: optional ``(N,)`` integer array/tensor for padded input.
        thickness, line_type, shift: as :func:`hard_polyline`.
        dilation: side of a square dilation applied to each mask (1 = none).

    Returns:
        ``(N, H, W)`` ``uint8`` masks with values 0/1 (``N = 0`` gives ``(0, H, W)``).

    Example:
        >>> hard_render([[[0, 0], [2, 0]], [[0, 0], [2, 0], [2, 2]]], (3, 3), ["line", "polygon"]).sum((1, 2)).tolist()
        [3, 6]
    """
    h, w = check_size(size)
    if isinstance(points, torch.Tensor):
        points = points.detach().cpu().numpy()
    if isinstance(lengths, torch.Tensor):
        lengths = lengths.detach().cpu().numpy()
    if isinstance(points, np.ndarray) and points.ndim == 3:
        if points.shape[-1] != 2:
            raise ValueError(f"points: expected shape (N, P, 2), got shape {points.shape}")
        if lengths is None:
            elems = list(points)
        else:
            lengths = np.asarray(lengths)
            if lengths.shape != (points.shape[0],) or lengths.dtype.kind not in "iu":
                raise ValueError(f"lengths: expected an integer array of shape ({points.shape[0]},), "
                                 f"got {lengths.dtype} shape {lengths.shape}")
            if lengths.size and (lengths.min() < 0 or lengths.max() > points.shape[1]):
                raise ValueError(f"lengths: expected values in [0, {points.shape[1]}], "
                                 f"got values in [{lengths.min()}, {lengths.max()}]")
            elems = [points[k, : int(lengths[k])] for k in range(points.shape[0])]
    elif isinstance(points, Sequence):
        if lengths is not None:
            raise ValueError("lengths: only valid with a padded (N, P, 2) points array")
        elems = list(points)
    else:
        raise TypeError(f"points: expected a list of (P, 2) arrays or an (N, P, 2) array, got {type(points).__name__}")
    n = len(elems)
    if isinstance(geometries, str):
        geoms = [geometries] * n
    else:
        geoms = list(geometries)
        if len(geoms) != n:
            raise ValueError(f"geometries: expected {n} entries (one per element), got {len(geoms)}")
    out = np.zeros((n, h, w), np.uint8)
    for k, (e, g) in enumerate(zip(elems, geoms)):
        if g == "line":
            m = hard_polyline(e, (h, w), thickness=thickness, line_type=line_type, shift=shift)
        elif g == "polygon":
            m = hard_polygon(e, (h, w), line_type=line_type, shift=shift)
        else:
            raise ValueError(f"geometries[{k}]: expected 'line' or 'polygon', got {g!r}")
        out[k] = dilate_square(m, dilation) if dilation > 1 else m
    return out
