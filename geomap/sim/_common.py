"""Helpers shared by the simulator's modules: argument checks, OpenCV fixed-point pixels,
value noise and polyline offsets and dashes (the painter's and the LiDAR's paint), the pixel
window of a projected object.

>>> from geomap.render.canvas import Canvas
>>> cv_pts(Canvas(), [[0.0, 0.0]]).tolist()  # the canvas centre, in 1/16 pixels
[[1016, 2040]]
"""
from __future__ import annotations

import math
import numbers

import cv2
import numpy as np
import torch

from ..classes import ClassTable
from ..data.elements import MapFrame
from ..render.canvas import Canvas

__all__ = ["SHIFT", "check_seed", "check_frame_args", "check_range", "meta_list", "smooth_noise", "cv_pts",
           "offset", "dashes", "box_window", "ground_at"]

SHIFT = 4  # OpenCV sub-pixel bits


def check_seed(seed) -> int:
    """``seed`` as an int, or TypeError unless it is a non-negative integer.

    Example:
        >>> check_seed(3)
        3
        >>> check_seed(-1)
        Traceback (most recent call last):
        ...
        TypeError: seed: expected a non-negative int, got -1
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TypeError(f"seed: expected a non-negative int, got {seed!r}")
    return int(seed)


def check_range(name: str, value, lo: float, hi: float, *, zero: bool = False, integer: bool = False) -> float:
    """``value`` as a float (an int when ``integer``), or ValueError naming ``name``, the range and the value.

    Args:
        name: the argument's name in the message.
        value: the value to check (a real number, not a bool).
        lo, hi: the closed range ``[lo, hi]``.
        zero: also accept 0 (``"0 (none) or [lo, hi]"``).
        integer: require an integer.

    Example:
        >>> check_range("poles", 20.0, 1.0, 500.0, zero=True)
        20.0
        >>> check_range("poles", 1e-9, 1.0, 500.0, zero=True)
        Traceback (most recent call last):
        ...
        ValueError: poles: expected 0 (none) or a value in [1.0, 500.0], got 1e-09
    """
    kind = "an int" if integer else "a value"
    want = f"0 (none) or {kind} in [{lo}, {hi}]" if zero else f"{kind} in [{lo}, {hi}]"
    ok_type = isinstance(value, numbers.Integral if integer else numbers.Real) and not isinstance(value, bool)
    if not ok_type or not math.isfinite(value) or not ((zero and value == 0) or lo <= value <= hi):
        raise ValueError(f"{name}: expected {want}, got {value!r}")
    return int(value) if integer else float(value)


def check_frame_args(frame, canvas, classes) -> None:
    """TypeError / ValueError naming the argument unless ``frame`` is a MapFrame, ``canvas`` a
    Canvas, ``classes`` a ClassTable and every ``frame.gt`` class id is in ``classes``.

    Example:
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> check_frame_args(MapFrame(), Canvas(), DEFAULT_CLASSES)
        >>> check_frame_args(MapFrame(), None, DEFAULT_CLASSES)
        Traceback (most recent call last):
        ...
        TypeError: canvas: expected a Canvas, got NoneType
    """
    if not isinstance(frame, MapFrame):
        raise TypeError(f"frame: expected a MapFrame, got {type(frame).__name__}")
    if not isinstance(canvas, Canvas):
        raise TypeError(f"canvas: expected a Canvas, got {type(canvas).__name__}")
    if not isinstance(classes, ClassTable):
        raise TypeError(f"classes: expected a ClassTable, got {type(classes).__name__}")
    for k, e in enumerate(frame.gt):
        if e.class_id not in classes:
            raise ValueError(f"frame.gt[{k}]: class id {e.class_id} is not in the class table {list(classes.ids)}")


def meta_list(frame: MapFrame, key: str):
    """``frame.meta[key]`` when it is a list with one entry per ``gt`` element, else None.

    Example:
        >>> meta_list(MapFrame(meta={"divider_style": []}), "divider_style")
        []
        >>> meta_list(MapFrame(meta={"divider_style": ["solid"]}), "divider_style") is None
        True
    """
    v = frame.meta.get(key) if isinstance(frame.meta, dict) else None
    return v if isinstance(v, list) and len(v) == len(frame.gt) else None


def smooth_noise(rng: np.random.Generator, h: int, w: int, cell: float, amplitude: float) -> np.ndarray:
    """Value noise ``(h, w)`` float32: a coarse normal grid of ``cell`` pixel spacing, bicubic upsampled.

    Example:
        >>> smooth_noise(np.random.default_rng(0), 8, 4, 2.0, 1.0).shape
        (8, 4)
    """
    gh, gw = max(2, int(math.ceil(h / cell)) + 2), max(2, int(math.ceil(w / cell)) + 2)
    grid = rng.normal(0.0, 1.0, (gh, gw)).astype(np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC) * amplitude


def cv_pts(canvas: Canvas, pts) -> np.ndarray:
    """Metres ``(P, 2)`` -> OpenCV fixed-point pixel coordinates ``(P, 2)`` int32 (integer pixel
    centres, :data:`SHIFT` fractional bits).

    Example:
        >>> cv_pts(Canvas(height=4, width=2), [[-7.5, -22.5]]).tolist()  # the centre of pixel (0, 0)
        [[0, 0]]
    """
    pix = canvas.to_pixels(np.asarray(pts, dtype=np.float64)) - 0.5
    return np.round(pix * (1 << SHIFT)).astype(np.int32)


def offset(pts, d: float) -> np.ndarray:
    """A polyline ``(P, 2)`` shifted sideways by ``d`` metres (left of the direction of travel for d > 0).

    Example:
        >>> offset([[0.0, 0.0], [0.0, 1.0]], 0.5).tolist()
        [[-0.5, 0.0], [-0.5, 1.0]]
    """
    p = np.asarray(pts, dtype=np.float64)
    if len(p) < 2:
        return p
    t = np.gradient(p, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return p + d * n


def dashes(pts, dash: float, gap: float, phase: float) -> list:
    """A polyline's dash pieces: the arc-length intervals ``[k (dash + gap) - phase, + dash]``.

    Example:
        >>> [p[:, 1].tolist() for p in dashes([[0.0, 0.0], [0.0, 10.0]], 3.0, 2.0, 0.0)]
        [[0.0, 3.0], [5.0, 8.0]]
    """
    p = np.asarray(pts, dtype=np.float64)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    out = []
    start = -phase
    while start < total:
        a, b = max(start, 0.0), min(start + dash, total)
        if b > a:
            ts = np.concatenate([[a], s[(s > a) & (s < b)], [b]])
            out.append(np.stack([np.interp(ts, s, p[:, 0]), np.interp(ts, s, p[:, 1])], axis=1))
        start += dash + gap
    return out


def box_window(uv, cdepth, h: int, w: int):
    """Pixel window ``(v0, v1, u0, u1)`` of an object's bounding corners in one camera (``uv``
    ``(8, 2)`` pixels, ``cdepth`` ``(8,)`` camera depths): the whole image when some corner is
    behind it; None when all are or the window is empty.

    Example:
        >>> import torch
        >>> box_window(torch.tensor([[2.5, 1.0], [5.2, 3.0]]), torch.tensor([4.0, 5.0]), 10, 10)
        (1, 4, 2, 7)
    """
    if bool((cdepth <= 1e-3).all()):
        return None
    if bool((cdepth <= 1e-3).any()):
        u0, u1, v0, v1 = 0, w, 0, h
    else:
        u0 = max(0, int(math.floor(float(uv[:, 0].min()))))
        u1 = min(w, int(math.ceil(float(uv[:, 0].max()))) + 1)
        v0 = max(0, int(math.floor(float(uv[:, 1].min()))))
        v1 = min(h, int(math.ceil(float(uv[:, 1].max()))) + 1)
    if u0 >= u1 or v0 >= v1:
        return None
    return v0, v1, u0, u1


def ground_at(surface, x: float, y: float) -> float:
    """The height of ``surface`` (anything with ``height(xy)`` on torch tensors) at one point
    ``(x, y)``: where an object there stands.

    Example:
        >>> from geomap.sim.relief import GroundRelief
        >>> ground_at(GroundRelief(grade=(0.1, 0.0)), 2.0, 5.0)
        0.2
    """
    return float(surface.height(torch.tensor([x, y], dtype=torch.float64)))
