"""Where the objects of a synthetic world stand: vehicles, poles, facades, sidewalks, vegetation.

Pure numpy functions of the map frame and the seed (each object kind draws from its own random
stream), called once per sample by :func:`~geomap.sim.make_scene`; the
:class:`~geomap.sim.Scene` holds their results for every sensor.

>>> from geomap.data import MapElement, MapFrame
>>> f = MapFrame(gt=[MapElement(2, [[8.0, -30.0], [8.0, 30.0]]), MapElement(0, [[0.0, -30.0], [0.0, 30.0]])])
>>> p = scene_poles(f, seed=0, spacing=20.0)
>>> p.shape[1], bool((p[:, 0] > 8.0).all())  # beside the curb, on the side away from the lanes
(3, True)
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..classes import DEFAULT_CLASSES, ClassTable
from ..data.elements import MapFrame
from ..render.canvas import Canvas
from ._common import check_frame_args, check_range, check_seed

__all__ = ["place_occluders", "place_poles", "scene_poles", "place_facades", "place_sidewalks", "place_vegetation",
           "outward_side", "crown_height", "SIDEWALK_HEIGHT"]

POLE_SEED = 32452843  # seed offset of the pole stream
_WORLD_SEED = 49979687
SIDEWALK_HEIGHT = 0.15  # m: the sidewalks stand this high above the road (the LiDAR's default curb height)
MAX_OCCLUDERS = 50  # the most vehicle boxes a scene asks for


def _lines(frame, classes, name):
    return [np.asarray(e.points, np.float64) for e in frame.gt
            if classes.name(e.class_id) == name and len(e.points) >= 2]


def _dividers(frame, classes):
    div = [np.asarray(e.points, np.float64) for e in frame.gt if classes.name(e.class_id) == "divider" and len(e.points)]
    return np.concatenate(div) if div else np.zeros((0, 2))


def place_poles(frame: MapFrame, classes: ClassTable, rng: np.random.Generator, spacing: float,
                dividers: np.ndarray) -> list:
    """Pole positions beside boundary lines, 0.8 m off them on the side away from the lane markings.

    Args:
        frame: the frame (its ``boundary`` elements carry the poles).
        classes: the class table.
        rng: the random stream (start, spacing jitter).
        spacing: mean distance between poles along a boundary (m); ``<= 0``: none.
        dividers: ``(M, 2)`` divider points (the side away from them is chosen; the ego
            origin when empty).

    Returns:
        A list of ``(2,)`` positions (metres).

    Example:
        >>> from geomap.data import MapElement
        >>> f = MapFrame(gt=[MapElement(2, [[5.0, -10.0], [5.0, 10.0]])])
        >>> pts = place_poles(f, DEFAULT_CLASSES, np.random.default_rng(0), 15.0, np.zeros((0, 2)))
        >>> sorted({round(float(p[0]), 2) for p in pts})  # 0.8 m beyond x = 5, away from the origin
        [5.8]
    """
    out = []
    for e in frame.gt:
        if classes.name(e.class_id) != "boundary" or len(e.points) < 2 or spacing <= 0:
            continue
        p = np.asarray(e.points, np.float64)
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        for t in np.arange(rng.uniform(0, spacing), s[-1], spacing * rng.uniform(0.7, 1.3)):
            i = min(int(np.searchsorted(s, t, side="right")) - 1, len(seg) - 1)
            if seg[i] < 1e-6:
                continue
            d = (p[i + 1] - p[i]) / seg[i]
            c = p[i] + (t - s[i]) * d
            nrm = np.array([-d[1], d[0]])
            cand = [c + 0.8 * nrm, c - 0.8 * nrm]
            ref = dividers if len(dividers) else np.zeros((1, 2))
            far = max(cand, key=lambda q: float(np.min(np.linalg.norm(ref - q, axis=1))))
            out.append(far)
    return out


def scene_poles(frame: MapFrame, *, classes: ClassTable = DEFAULT_CLASSES, seed: int = 0,
                spacing: float = 20.0) -> np.ndarray:
    """The poles of a sample: positions and heights.

    Args:
        frame: the frame.
        classes: the class table.
        seed: the sample seed.
        spacing: mean spacing along the boundaries (m): 0 (none) or in ``[1, 500]``.

    Returns:
        ``(N, 3)`` float64 ``(x, y, height)``, heights 4 to 7 m.

    Example:
        >>> scene_poles(MapFrame(), seed=0).shape
        (0, 3)
    """
    spacing = check_range("spacing", spacing, 1.0, 500.0, zero=True)
    rng = np.random.default_rng(int(seed) + POLE_SEED)
    pos = place_poles(frame, classes, rng, float(spacing), _dividers(frame, classes))
    return np.array([(c[0], c[1], rng.uniform(4.0, 7.0)) for c in pos], np.float64).reshape(-1, 3)


def outward_side(points: np.ndarray, dividers: np.ndarray) -> float:
    """``+1`` when the left of a polyline (its direction of travel) is away from the lanes, else ``-1``.

    The side is judged at the polyline's middle vertex: the offset point farther from the
    nearest divider point (from the ego origin when there are none) is outside.

    Example:
        >>> outward_side(np.array([[5.0, -10.0], [5.0, 10.0]]), np.zeros((0, 2)))  # left of +y is -x
        -1.0
    """
    p = np.asarray(points, np.float64)
    i = len(p) // 2
    d = p[min(i + 1, len(p) - 1)] - p[max(i - 1, 0)]
    d = d / max(float(np.hypot(*d)), 1e-9)
    n = np.array([-d[1], d[0]])
    ref = dividers if len(dividers) else np.zeros((1, 2))
    far = [float(np.min(np.linalg.norm(ref - (p[i] + s * 1.0 * n), axis=1))) for s in (1.0, -1.0)]
    return 1.0 if far[0] >= far[1] else -1.0


def _walk(points, start, step_fn):
    """Points every ``step_fn()`` metres along a polyline from arc length ``start``: ``(pos, tangent)``."""
    p = np.asarray(points, np.float64)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = start
    while t < s[-1]:
        i = min(int(np.searchsorted(s, t, side="right")) - 1, len(seg) - 1)
        if seg[i] > 1e-6:
            d = (p[i + 1] - p[i]) / seg[i]
            yield p[i] + (t - s[i]) * d, d
        t += step_fn()


def _facade_layout(frame, classes, seed):
    """Per boundary ``(points, side, gap, pieces)``: the outward side, sidewalk width and the
    facade rows of :func:`place_facades` (one random stream, drawn boundary by boundary)."""
    rng = np.random.default_rng(int(seed) + _WORLD_SEED)
    div = _dividers(frame, classes)
    for p in _lines(frame, classes, "boundary"):
        side = outward_side(p, div)
        gap = rng.uniform(3.0, 6.0)
        pts = list(_walk(p, 0.0, lambda: rng.uniform(6.0, 20.0)))
        ends = pts[1:] + [(p[-1], pts[-1][1])] if pts else []
        rows = []
        for (a, da), (b, db) in zip(pts, ends):
            na, nb = side * np.array([-da[1], da[0]]), side * np.array([-db[1], db[0]])
            qa, qb = a + gap * na, b + gap * nb
            if np.hypot(*(qb - qa)) < 0.5:
                continue
            rows.append((qa[0], qa[1], qb[0], qb[1], rng.uniform(4.0, 14.0), rng.uniform(0.3, 0.85), rng.random()))
        yield p, side, gap, rows


def place_facades(frame: MapFrame, *, classes: ClassTable = DEFAULT_CLASSES, seed: int = 0) -> np.ndarray:
    """Building facades beyond each boundary: vertical wall pieces 6 to 20 m long, 4 to 14 m high.

    Each boundary gets a sidewalk 3 to 6 m wide (by seed) on its outer side
    (:func:`outward_side`, :func:`place_sidewalks`); the facade pieces follow the boundary at that
    distance.

    Returns:
        ``(K, 7)`` float64 ``(x0, y0, x1, y1, height, grey, hue)``: the piece's base segment
        (metres), height (m) and two colour parameters in ``[0, 1]``.

    Example:
        >>> from geomap.data import MapElement
        >>> f = place_facades(MapFrame(gt=[MapElement(2, [[5.0, -30.0], [5.0, 30.0]])]), seed=0)
        >>> bool((f[:, [0, 2]] > 7.9).all() and (f[:, [0, 2]] < 11.1).all())  # 3-6 m beyond x = 5
        True
    """
    out = [r for _, _, _, rows in _facade_layout(frame, classes, seed) for r in rows]
    return np.array(out, np.float64).reshape(-1, 7)


def place_sidewalks(frame: MapFrame, *, classes: ClassTable = DEFAULT_CLASSES, seed: int = 0) -> list:
    """The sidewalks between the boundaries and their facades (:func:`place_facades`, same seed).

    Each boundary segment ``a -> b`` gives the rectangle from it to its copy shifted ``gap``
    metres to the outer side; each inner vertex adds the triangle that closes the outer corner
    (the fan between its two segments' offsets). Their union is the sidewalk.

    Returns:
        A list of convex polygons, ``(4, 2)`` or ``(3, 2)`` float64 (metres, counter-clockwise
        or clockwise); empty without boundaries.

    Example:
        >>> from geomap.data import MapElement
        >>> f = MapFrame(gt=[MapElement(2, [[5.0, -30.0], [5.0, 30.0]])])
        >>> (poly,) = place_sidewalks(f, seed=0)
        >>> gap = float(poly[2, 0] - 5.0)  # the seed's sidewalk width, the facades' distance
        >>> poly[:, 1].tolist(), 3.0 <= gap <= 6.0, bool(np.allclose(place_facades(f, seed=0)[:, 0], 5.0 + gap))
        ([-30.0, 30.0, 30.0, -30.0], True, True)
    """
    out = []
    for p, side, gap, _ in _facade_layout(frame, classes, seed):
        d = np.diff(p, axis=0)
        length = np.linalg.norm(d, axis=1)
        keep = length > 1e-6
        a, b, d = p[:-1][keep], p[1:][keep], d[keep] / length[keep, None]
        n = side * gap * np.stack([-d[:, 1], d[:, 0]], 1)
        out += [np.stack([a[i], b[i], b[i] + n[i], a[i] + n[i]]) for i in range(len(a))]
        out += [np.stack([b[i], b[i] + n[i], b[i] + n[i + 1]]) for i in range(len(a) - 1)
                if np.linalg.norm(n[i] - n[i + 1]) > 1e-9]
    return out


def crown_height(trunk: float, radius: float) -> float:
    """Height of a plant's crown centre above the ground it stands on (a tree's sphere sits on
    its trunk, a bush's is partly buried), as cameras, LiDAR and shadows place it.

    Example:
        >>> crown_height(2.0, 1.0), crown_height(0.0, 1.0)
        (2.8, 0.6)
    """
    return trunk + radius * (0.8 if trunk > 0 else 0.6)


def place_vegetation(frame: MapFrame, *, classes: ClassTable = DEFAULT_CLASSES, seed: int = 0,
                     density: float = 6.0) -> np.ndarray:
    """Trees (a trunk and a round crown) and bushes on the outer side of each boundary.

    Args:
        frame, classes, seed: as :func:`place_facades`.
        density: plants per 100 m of boundary (about; spacing jittered), in ``[0, 50]`` (0: none).

    Returns:
        ``(K, 5)`` float64 ``(x, y, trunk height, crown radius, green)``; a bush has trunk height
        0 (a crown resting on the ground), ``green`` in ``[0, 1]`` picks the shade. Plants stand
        1.5 to 2.5 m beyond the boundary (inside any facade's sidewalk).

    Example:
        >>> from geomap.data import MapElement
        >>> v = place_vegetation(MapFrame(gt=[MapElement(2, [[5.0, -30.0], [5.0, 30.0]])]), density=10)
        >>> len(v) > 2, bool((v[:, 0] > 6.4).all())
        (True, True)
    """
    if check_range("density", density, 0.0, 50.0) == 0:
        return np.zeros((0, 5))
    rng = np.random.default_rng(int(seed) + _WORLD_SEED + 1)
    div = _dividers(frame, classes)
    spacing = 100.0 / float(density)
    out = []
    for p in _lines(frame, classes, "boundary"):
        side = outward_side(p, div)
        for c, d in _walk(p, rng.uniform(0, spacing), lambda: spacing * rng.uniform(0.6, 1.4)):
            q = c + side * rng.uniform(1.5, 2.5) * np.array([-d[1], d[0]])
            tree = rng.random() < 0.6
            out.append((q[0], q[1], rng.uniform(1.8, 3.0) if tree else 0.0,
                        rng.uniform(1.0, 2.0) if tree else rng.uniform(0.4, 0.8), rng.random()))
    return np.array(out, np.float64).reshape(-1, 5)


def place_occluders(frame: MapFrame, canvas: Canvas, *, classes: ClassTable = DEFAULT_CLASSES, seed: int = 0,
                    count: int | None = None) -> torch.Tensor:
    """Vehicle-like boxes standing in the lanes: next to dividers, aligned with them.

    Args:
        frame: the frame whose dividers guide the placement (random placement without any).
        canvas: the range to place them in.
        classes: class table of the frame.
        seed: the random stream.
        count: number of boxes in ``[0, 50]`` (default 2 to 6 by seed); fewer when no free
            spot is found.

    Returns:
        ``(K, 6)`` float64 ``(x, y, yaw, length, width, height)``: footprint centre (metres),
        yaw of the length axis counter-clockwise from ``+y`` (radians), sizes (metres). Boxes
        keep clear of the ego vehicle (|x| < 2.5 m, -5 < y < 6 m) and of each other.

    Example:
        >>> place_occluders(MapFrame(), Canvas(), seed=0, count=3).shape
        torch.Size([3, 6])
    """
    check_frame_args(frame, canvas, classes)
    rng = np.random.default_rng(check_seed(seed) + 7919)
    if count is not None:
        check_range("count", count, 0, MAX_OCCLUDERS, integer=True)
    n = int(rng.integers(2, 7)) if count is None else int(count)
    lines = [e.points for e in frame.gt if len(e.points) >= 2 and classes.name(e.class_id) == "divider"]
    boxes = []
    for _ in range(60 * max(n, 1)):
        if len(boxes) >= n:
            break
        c, yaw = _box_spot(rng, lines, canvas)
        if c is None:
            continue
        length, width, height = rng.uniform(3.8, 5.2), rng.uniform(1.7, 2.0), rng.uniform(1.4, 1.9)
        if any(math.hypot(c[0] - bx, c[1] - by) < 0.5 * (length + bl) + 0.5 for bx, by, _, bl, _, _ in boxes):
            continue
        boxes.append((float(c[0]), float(c[1]), float(yaw), length, width, height))
    return torch.tensor(boxes, dtype=torch.float64).reshape(-1, 6)


def _box_spot(rng, lines, canvas):
    """A candidate box centre and yaw beside a random divider segment (anywhere on the canvas
    without dividers); ``(None, None)`` off the canvas, in the ego's clearance or on a
    degenerate segment."""
    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    if lines:
        p = lines[int(rng.integers(0, len(lines)))]
        i = int(rng.integers(0, len(p) - 1))
        a, b = p[i], p[i + 1]
        t = rng.random()
        d = b - a
        norm = float(np.hypot(*d))
        if norm < 1e-6:
            return None, None
        d = d / norm
        c = a + t * (b - a) + rng.choice([-1.0, 1.0]) * rng.uniform(1.5, 2.0) * np.array([-d[1], d[0]])
        yaw = math.atan2(-d[0], d[1]) + rng.normal(0, 0.05) + (math.pi if rng.random() < 0.3 else 0.0)
    else:
        c = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
        yaw = rng.normal(0, 0.1)
    if not (x0 <= c[0] <= x1 and y0 <= c[1] <= y1):
        return None, None
    if abs(c[0]) < 2.5 + 1.0 and -5.0 - 2.5 < c[1] < 6.0 + 2.5:
        return None, None
    return c, yaw
