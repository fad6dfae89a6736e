"""Element geometry: fixed-N resampling, permutation-equivalent variants, local-map extraction.

Three groups of functions, all on one element's points ``(P, 2)``:

- :func:`resample_polyline`: ``n`` points equally spaced by arc length (MapTR's
  ``fixed_num_sampled_points``: ``LineString.interpolate`` at ``linspace(0, length, n)``),
  first and last point kept, so a closed ring stays closed.
- :func:`equivalent_permutations`: the orderings of one resampled ground truth that describe
  the same element: an open line has 2 (both directions), a closed ring of ``n`` points
  (last == first) has the ``n - 1`` cyclic shifts of its distinct resampled points, re-closed
  (and their reverses with ``both_orientations=True``) (geomap's ``resampled`` pattern).
- :func:`shifted_variants`: MapTR's own variants (``shift_fixed_num_sampled_points_v2`` /
  ``_v3``, the ``v2`` / ``v3`` patterns): the ring's ORIGINAL vertices are the start points,
  each shifted ring is resampled to ``n`` points, and a random subset of ``n - 1`` is kept
  when there are more.
- Local-map extraction with shapely, shared by every source (Argoverse 2, nuScenes, the
  synthetic world): :func:`city_to_bev` moves source coordinates into the geomap ego BEV frame
  (x right, y forward) and :func:`extract_local_map` clips them to the canvas range as MapTR
  does: lines clipped, split and merged; polygons clipped, each piece kept as a closed ring
  (clockwise); boundaries = exterior (clockwise) and interior (counter-clockwise) rings of
  the union of drivable areas, clipped to the range, merged and split into lines.

>>> import numpy as np
>>> resample_polyline(np.array([[0.0, 0.0], [4.0, 0.0]]), n=3).tolist()
[[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]]
>>> equivalent_permutations(np.array([[0.0, 0.0], [1.0, 0.0]]), closed=False).shape
(2, 2, 2)
"""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np
import shapely
import torch
from shapely import ops
from shapely.geometry import (GeometryCollection, LinearRing, LineString, MultiLineString, MultiPolygon,
                              Polygon, box)

from ..classes import DEFAULT_CLASSES, ClassTable
from ..render.canvas import Canvas
from .elements import MapElement

__all__ = [
    "resample_polyline",
    "equivalent_permutations",
    "num_permutations",
    "shifted_variants",
    "PERM_PATTERNS",
    "is_closed",
    "city_to_bev",
    "bev_from_city_matrix",
    "clip_lines",
    "clip_polygons",
    "area_boundaries",
    "extract_local_map",
]

_CLOSE_TOL = 1e-9
PERM_PATTERNS = ("v2", "v3", "resampled", "resampled_both")
"""The polygon permutation patterns: MapTR's ``v2`` / ``v3`` (:func:`shifted_variants`) and
geomap's ``resampled`` / ``resampled_both`` (:func:`equivalent_permutations`)."""


def _as_array(points, name: str) -> tuple[np.ndarray, bool, torch.Tensor | None]:
    """(float64 numpy view, was_torch, original tensor) after shape/finite validation."""
    if isinstance(points, torch.Tensor):
        if not points.dtype.is_floating_point:
            raise TypeError(f"{name}: expected a float tensor of shape (P, 2), got dtype {points.dtype}")
        arr = points.detach().cpu().double().numpy()
        was_torch, tensor = True, points
    else:
        try:
            arr = np.asarray(points, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError(f"{name}: expected an array of shape (P, 2), got {type(points).__name__}") from None
        was_torch, tensor = False, None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: expected shape (P, 2), got shape {tuple(arr.shape)}")
    if arr.shape[0] < 1:
        raise ValueError(f"{name}: expected at least 1 point, got shape {tuple(arr.shape)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return arr, was_torch, tensor


def _check_n(n, name="n", minimum=1) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{name}: expected an int >= {minimum}, got {type(n).__name__} {n!r}")
    if n < minimum:
        raise ValueError(f"{name}: expected an int >= {minimum}, got {n}")
    return int(n)


def is_closed(points, tol: float = _CLOSE_TOL) -> bool:
    """Whether a polyline ``(P, 2)`` is a closed ring: ``P >= 3`` and last point == first point.

    Example:
        >>> is_closed([[0, 0], [1, 0], [1, 1], [0, 0]]), is_closed([[0, 0], [1, 0]])
        (True, False)
    """
    arr, _, _ = _as_array(points, "points")
    return arr.shape[0] >= 3 and bool(np.abs(arr[0] - arr[-1]).max() <= tol)


def resample_polyline(points, n: int = 20):
    """Resample a polyline to ``n`` points equally spaced by arc length.

    The first and last input points are kept exactly (so a closed ring, last == first, stays
    closed); zero-length segments are ignored; a single point or a zero-length line gives ``n``
    copies of its first point. This is MapTR's ``fixed_num_sampled_points`` (shapely
    ``interpolate`` at ``numpy.linspace(0, length, n)``), written with ``numpy.interp``.

    Args:
        points: ``(P, 2)`` numpy array, list or torch tensor, ``P >= 1``.
        n: number of output points, ``n >= 1`` (``n == 1`` returns the first point).

    Returns:
        ``(n, 2)``: a float64 numpy array for numpy/list input, a tensor of the input's dtype
        and device for torch input.

    Example:
        >>> resample_polyline([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], n=5).tolist()
        [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 0.5], [1.0, 1.0]]
    """
    arr, was_torch, tensor = _as_array(points, "points")
    n = _check_n(n)
    seg = np.hypot(*np.diff(arr, axis=0).T) if arr.shape[0] > 1 else np.zeros(0)
    total = float(seg.sum())
    if arr.shape[0] == 1 or total <= 0.0:
        out = np.repeat(arr[:1], n, axis=0)
    else:
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        keep = np.concatenate([[True], seg > 0])  # strictly increasing abscissa for interp
        cum_k, arr_k = cum[keep], arr[keep]
        t = np.linspace(0.0, total, n)
        out = np.stack([np.interp(t, cum_k, arr_k[:, 0]), np.interp(t, cum_k, arr_k[:, 1])], axis=1)
        out[0] = arr[0]
        if n > 1:
            out[-1] = arr[-1]
    if was_torch:
        return torch.as_tensor(out, dtype=tensor.dtype, device=tensor.device)
    return out


def num_permutations(num_points: int, closed: bool, both_orientations: bool = False) -> int:
    """Number ``K`` of variants :func:`equivalent_permutations` returns.

    Example:
        >>> num_permutations(20, False), num_permutations(20, True), num_permutations(20, True, True)
        (2, 19, 38)
    """
    num_points = _check_n(num_points, "num_points")
    if not closed:
        return 2
    return (num_points - 1) * (2 if both_orientations else 1)


def equivalent_permutations(points, closed: bool, both_orientations: bool = False):
    """All orderings of one element's points that describe the same element.

    - Open line: ``[points, points[::-1]]`` (``K = 2``).
    - Closed ring (``points[-1] == points[0]``, ``n >= 3``): the ``n - 1`` distinct points
      rolled by ``0 .. n-2`` and re-closed with their first point (``K = n - 1``). With
      ``both_orientations`` the reversed ring's shifts follow (``K = 2 (n - 1)``; variant
      ``n - 1`` is the reversed ring). These roll the RESAMPLED points (geomap's ``resampled``
      pattern, as MapTR's ``shift_fixed_num_sampled_points_v1``); MapTR's configs use ``v2``,
      which starts at the original vertices instead (:func:`shifted_variants`).

    Args:
        points: ``(n, 2)`` numpy array, list or torch tensor (typically the output of
            :func:`resample_polyline`).
        closed: whether the element is a polygon ring; its last point must equal its first.
        both_orientations: for rings, also include the reversed orientation.

    Returns:
        ``(K, n, 2)``, numpy float64 or a tensor like the input. Variant 0 is the input.

    Raises:
        ValueError: ``closed=True`` but the ring is not closed or has fewer than 3 points.

    Example:
        >>> ring = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0]]
        >>> equivalent_permutations(ring, closed=True)[1].tolist()
        [[1.0, 1.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]
    """
    arr, was_torch, tensor = _as_array(points, "points")
    if not isinstance(closed, (bool, np.bool_)):
        raise TypeError(f"closed: expected a bool, got {type(closed).__name__}")
    n = arr.shape[0]
    if closed:
        if n < 3 or np.abs(arr[0] - arr[-1]).max() > _CLOSE_TOL:
            raise ValueError(f"points: closed=True expects a ring of shape (n >= 3, 2) with last point == first "
                             f"point, got shape {tuple(arr.shape)} with first {arr[0].tolist()} and last "
                             f"{arr[-1].tolist()}")
        m = n - 1
        idx = (np.arange(m)[None, :] - np.arange(m)[:, None]) % m  # row s: np.roll(distinct, s)
        idx = np.concatenate([idx, idx[:, :1]], axis=1)  # re-close with the new first point
        if both_orientations:
            rev = ((-np.arange(m)) % m)[idx]  # the same shifts of the reversed ring ring[::-1]
            idx = np.concatenate([idx, rev], axis=0)
    else:
        idx = np.stack([np.arange(n), np.arange(n)[::-1]], axis=0)
    if was_torch:  # index the original tensor: dtype, device and autograd are kept
        return tensor[torch.as_tensor(idx, device=tensor.device)]
    return arr[idx]


def shifted_variants(points, n: int = 20, closed: bool = True, pattern: str = "v2", rng=None) -> np.ndarray:
    """MapTR's permutation variants of one ground truth, from its ORIGINAL points.

    - Open line: ``[resampled, resampled[::-1]]`` (``K = 2``), as every pattern.
    - Closed ring of ``m + 1`` points (last == first): ``v2`` rolls the ``m`` distinct
      vertices by ``0 .. m-1`` (one orientation), re-closes each rotated ring and resamples it
      to ``n`` points by arc length (:func:`resample_polyline`: the same perimeter, a different
      start vertex); when ``m > n - 1``, ``n - 1`` of them are kept at random (without
      replacement, in the random order). ``v3`` adds the reversed ring ``distinct[::-1]``
      rolled the same way (``2 m`` variants; when ``m > n - 1`` the same random ``n - 1``
      shifts of both orientations). This is MapTR's ``shift_fixed_num_sampled_points_v2`` /
      ``_v3`` (without its clamping to the range).

    Args:
        points: ``(P, 2)`` original points (numpy, list or tensor).
        n: points per variant (``>= 2``).
        closed: whether the element is a ring (then ``points[-1] == points[0]``, ``P >= 3``).
        pattern: ``"v2"`` or ``"v3"``.
        rng: a ``numpy.random.Generator`` for the subsampling (default: a fresh unseeded one).

    Returns:
        ``(K, n, 2)`` float64: ``K = 2`` for a line, ``min(m, n - 1)`` (v2) or
        ``2 min(m, n - 1)`` (v3) for a ring.

    Example:
        >>> rect = [[0.0, 0.0], [3.0, 0.0], [3.0, 6.0], [0.0, 6.0], [0.0, 0.0]]
        >>> v = shifted_variants(rect, n=5)
        >>> v.shape, v[:, 0].tolist()
        ((4, 5, 2), [[0.0, 0.0], [0.0, 6.0], [3.0, 6.0], [3.0, 0.0]])
    """
    arr = _as_array(points, "points")[0]
    n = _check_n(n, minimum=2)
    if pattern not in ("v2", "v3"):
        raise ValueError(f"pattern: expected 'v2' or 'v3', got {pattern!r}")
    if not closed:
        fixed = resample_polyline(arr, n)
        return np.stack([fixed, fixed[::-1]])
    if arr.shape[0] < 3 or np.abs(arr[0] - arr[-1]).max() > _CLOSE_TOL:
        raise ValueError(f"points: closed=True expects a ring of shape (P >= 3, 2) with last point == first "
                         f"point, got shape {tuple(arr.shape)}")
    distinct = arr[:-1]
    m = distinct.shape[0]
    rings = [distinct] + ([distinct[::-1]] if pattern == "v3" else [])
    out = [[resample_polyline(np.concatenate([r := np.roll(ring, s, axis=0), r[:1]]), n) for s in range(m)]
           for ring in rings]
    out = np.asarray(out)                                                     # (orientations, m, n, 2)
    if m > n - 1:
        rng = np.random.default_rng() if rng is None else rng
        out = out[:, rng.choice(m, n - 1, replace=False)]
    return out.reshape(-1, n, 2)


# ------------------------------------------------------------------------------------------
# Frames: source (city / world) -> geomap ego BEV
# ------------------------------------------------------------------------------------------
def _check_pose(pose, name="city_from_ego") -> np.ndarray:
    try:
        m = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name}: expected a 4 x 4 matrix, got {type(pose).__name__}") from None
    if m.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4 x 4 matrix (city <- ego), got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError(f"{name}: expected finite values, got NaN or inf")
    return m


# geomap BEV (x right, y forward) from a source ego frame with x forward, y left:
# x_bev = -y_ego, y_bev = x_ego.
_BEV_FROM_EGO = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])


def bev_from_city_matrix(city_from_ego) -> np.ndarray:
    """The ``(2, 4)`` matrix mapping homogeneous city points ``(x, y, z, 1)`` to geomap BEV ``(x, y)``.

    ``city_from_ego`` is the 4 x 4 pose of a source ego frame with x forward, y left, z up
    (Argoverse 2 and nuScenes ego frames): ``bev = A @ R^T (p - t)`` with
    ``A = [[0, -1, 0], [1, 0, 0]]``.

    Example:
        >>> bev_from_city_matrix(np.eye(4)) @ np.array([1.0, 2.0, 0.0, 1.0])
        array([-2.,  1.])
    """
    m = _check_pose(city_from_ego)
    rot, t = m[:3, :3], m[:3, 3]
    lin = _BEV_FROM_EGO @ rot.T
    return np.concatenate([lin, -(lin @ t)[:, None]], axis=1)


def city_to_bev(points, city_from_ego) -> np.ndarray:
    """City points ``(P, 2)`` or ``(P, 3)`` -> geomap ego BEV ``(P, 2)`` metres (x right, y forward).

    Points without ``z`` are taken at the ego's height (``z = t_z``), i.e. a yaw-only
    transform for a level pose.

    Args:
        points: ``(P, 2)`` or ``(P, 3)`` city coordinates.
        city_from_ego: ``(4, 4)`` pose of the source ego frame (x forward, y left, z up).

    Returns:
        ``(P, 2)`` float64.

    Example:
        >>> pose = np.eye(4); pose[:2, 3] = [10.0, 5.0]
        >>> city_to_bev([[12.0, 5.0], [10.0, 4.0]], pose).tolist()
        [[0.0, 2.0], [1.0, 0.0]]
    """
    m = bev_from_city_matrix(city_from_ego)
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise ValueError(f"points: expected shape (P, 2) or (P, 3), got shape {p.shape}")
    if p.shape[1] == 2:
        z = np.full((p.shape[0], 1), float(np.asarray(city_from_ego, dtype=np.float64)[2, 3]))
        p = np.concatenate([p, z], axis=1)
    return p @ m[:, :3].T + m[:, 3]


# ------------------------------------------------------------------------------------------
# Clipping (shapely, MapTR's protocol), all in the BEV frame
# ------------------------------------------------------------------------------------------
def _parts_of(geom, polygons: bool) -> list:
    """Split a clip or union result into its non-degenerate LineStrings (``polygons=False``:
    rings become lines, points are dropped) or Polygons (``polygons=True``: zero-area ones dropped)."""
    if geom is None or geom.is_empty:
        return []
    if isinstance(geom, (MultiLineString, MultiPolygon, GeometryCollection)):
        return [part for g in geom.geoms for part in _parts_of(g, polygons)]
    if polygons:
        return [geom] if isinstance(geom, Polygon) and geom.area > 0 else []
    if isinstance(geom, (LineString, LinearRing)) and geom.length > 0:
        return [LineString(geom.coords) if isinstance(geom, LinearRing) else geom]
    return []


def _valid_polygons(items) -> list[Polygon]:
    """Shapely polygons (or ``(P, 2+)`` rings) made valid and split into non-degenerate Polygons."""
    polys = []
    for item in items:
        g = item if isinstance(item, (Polygon, MultiPolygon)) else Polygon(np.asarray(item)[:, :2])
        polys.extend(_polygons_of(g if g.is_valid else shapely.make_valid(g)))
    return polys


def _lines_of(geom) -> list[LineString]:
    """The non-degenerate LineStrings of a clip result (points dropped)."""
    return _parts_of(geom, polygons=False)


def _polygons_of(geom) -> list[Polygon]:
    """The non-degenerate Polygons of a clip or union result."""
    return _parts_of(geom, polygons=True)


def _patch(canvas: Canvas, margin: float = 0.0) -> Polygon:
    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    return box(x0 - margin, y0 - margin, x1 + margin, y1 + margin)


def clip_lines(lines: Iterable, canvas: Canvas = Canvas(), *, merge: bool = True) -> list[np.ndarray]:
    """Clip polylines to the canvas range; split multi-part results; merge touching pieces.

    MapTR's divider protocol: ``line.intersection(patch)``, every part of a
    ``MultiLineString`` becomes its own element; with ``merge`` the pieces are then joined
    with ``shapely.ops.linemerge`` where they share an end point (consecutive lane boundaries
    of one divider become one element).

    Args:
        lines: iterable of ``(P, 2)`` arrays (BEV metres) or shapely lines.
        canvas: the range to clip to.
        merge: join pieces that share end points.

    Returns:
        list of ``(P_i, 2)`` float64 arrays, open polylines of positive length.

    Example:
        >>> [p.tolist() for p in clip_lines([[[0.0, 0.0], [0.0, 40.0]]])]
        [[[0.0, 0.0], [0.0, 30.0]]]
    """
    patch = _patch(canvas)
    pieces: list[LineString] = []
    for ln in lines:
        g = ln if isinstance(ln, (LineString, LinearRing, MultiLineString)) else LineString(np.asarray(ln)[:, :2])
        if g.is_empty or g.length <= 0:
            continue
        pieces.extend(_lines_of(g.intersection(patch)))
    if merge and len(pieces) > 1:
        pieces = _lines_of(ops.linemerge(pieces))
    return [np.asarray(p.coords, dtype=np.float64)[:, :2] for p in pieces]


def _oriented_ring(coords: np.ndarray, clockwise: bool) -> np.ndarray:
    ring = LinearRing(coords)
    if ring.is_ccw == clockwise:
        coords = coords[::-1]
    return np.ascontiguousarray(coords)


def clip_polygons(polygons: Iterable, canvas: Canvas = Canvas(), *, union: bool = False) -> list[np.ndarray]:
    """Clip polygons to the canvas range; every piece becomes a CLOSED clockwise ring.

    MapTR's ped_crossing protocol: ``polygon.intersection(patch)``; the exterior of each
    resulting polygon (a crossing cut by the range is closed along the range edge) is kept as
    a closed ring (last point == first point), clockwise as MapTR orders it. With ``union``
    overlapping polygons are merged first (MapTR's nuScenes ``unary_union`` of crossings).

    Args:
        polygons: iterable of ``(P, 2)`` exterior rings (BEV metres) or shapely polygons.
        canvas: the range.
        union: merge overlapping polygons before clipping.

    Returns:
        list of ``(P_i, 2)`` float64 closed rings.

    Example:
        >>> ring = clip_polygons([[[10, 0], [20, 0], [20, 2], [10, 2]]])[0]
        >>> ring[0].tolist() == ring[-1].tolist(), float(ring[:, 0].max())
        (True, 15.0)
    """
    patch = _patch(canvas)
    polys = _valid_polygons(polygons)
    if union and len(polys) > 1:
        polys = _polygons_of(ops.unary_union(polys))
    out = []
    for g in polys:
        for piece in _polygons_of(g.intersection(patch)):
            coords = np.asarray(piece.exterior.coords, dtype=np.float64)[:, :2]
            if coords.shape[0] >= 4:
                out.append(_oriented_ring(coords, clockwise=True))
    return out


def area_boundaries(areas: Iterable, canvas: Canvas = Canvas(), *, merge: bool = True) -> list[np.ndarray]:
    """Boundary lines of the union of (drivable) areas, clipped to the range.

    MapTR's boundary protocol: union of the areas, exterior rings made clockwise and interior
    rings counter-clockwise (the drivable side is on the right of every boundary), each ring
    intersected with the range and merged (``linemerge``) into lines. Rings are clipped as
    rings, so the range edge never appears as a boundary.

    Args:
        areas: iterable of ``(P, 2)`` rings (BEV metres) or shapely polygons.
        canvas: the range.
        merge: merge the clipped pieces of one ring that touch (a ring cut open once).

    Returns:
        list of ``(P_i, 2)`` float64 polylines (a ring entirely inside the range stays closed).

    Example:
        >>> [b.shape for b in area_boundaries([[[-5, -40], [5, -40], [5, 40], [-5, 40]]])]
        [(2, 2), (2, 2)]
    """
    polys = _valid_polygons(areas)
    if not polys:
        return []
    union = _polygons_of(ops.unary_union(polys)) if len(polys) > 1 else polys
    patch = _patch(canvas)
    pbox = patch.bounds
    out = []
    for poly in union:
        b = poly.bounds
        if b[2] < pbox[0] or b[0] > pbox[2] or b[3] < pbox[1] or b[1] > pbox[3]:
            continue
        rings = [(np.asarray(poly.exterior.coords), True)] + [(np.asarray(r.coords), False) for r in poly.interiors]
        for coords, clockwise in rings:
            ring = LinearRing(_oriented_ring(coords[:, :2], clockwise))
            parts = _lines_of(ring.intersection(patch))
            if merge and len(parts) > 1:
                parts = _lines_of(ops.linemerge(parts))
            out.extend(np.asarray(p.coords, dtype=np.float64)[:, :2] for p in parts)
    return out


def extract_local_map(*, dividers: Sequence = (), crossings: Sequence = (), areas: Sequence = (),
                      canvas: Canvas = Canvas(), classes: ClassTable = DEFAULT_CLASSES,
                      merge_dividers: bool = True, union_crossings: bool = False,
                      extra: dict | None = None) -> list[MapElement]:
    """A frame's ground truth from BEV-frame geometry (already transformed, not yet clipped).

    Args:
        dividers: ``(P, 2)`` polylines of the ``"divider"`` class.
        crossings: ``(P, 2)`` polygon rings of the ``"ped_crossing"`` class.
        areas: ``(P, 2)`` drivable-area rings (or shapely polygons with holes) whose union's
            outlines are the ``"boundary"`` class.
        canvas: the range.
        classes: the class table; a role whose name is not in the table is skipped.
        merge_dividers: linemerge divider pieces that share end points.
        union_crossings: union overlapping crossings first (nuScenes protocol).
        extra: ``{class name: list of geometry}`` for extended classes of the table (lines
            clipped as dividers, polygons as crossings).

    Returns:
        list of :class:`MapElement`, dividers first, then crossings, boundaries, extras.

    Example:
        >>> els = extract_local_map(dividers=[[[0, -50], [0, 50]]])
        >>> els[0].class_id, els[0].points.tolist()
        (0, [[0.0, -30.0], [0.0, 30.0]])
    """
    if not isinstance(classes, ClassTable):
        raise TypeError(f"classes: expected a ClassTable, got {type(classes).__name__}")
    if not isinstance(canvas, Canvas):
        raise TypeError(f"canvas: expected a Canvas, got {type(canvas).__name__}")
    names = set(classes.names)
    out: list[MapElement] = []
    if "divider" in names and len(dividers):
        cid = classes.id_of("divider")
        out.extend(MapElement(cid, p) for p in clip_lines(dividers, canvas, merge=merge_dividers))
    if "ped_crossing" in names and len(crossings):
        cid = classes.id_of("ped_crossing")
        out.extend(MapElement(cid, p) for p in clip_polygons(crossings, canvas, union=union_crossings))
    if "boundary" in names and len(areas):
        cid = classes.id_of("boundary")
        out.extend(MapElement(cid, p) for p in area_boundaries(areas, canvas))
    for name, geoms in (extra or {}).items():
        if name not in names or not len(geoms):
            continue
        cid = classes.id_of(name)
        if classes.is_polygon(cid):
            out.extend(MapElement(cid, p) for p in clip_polygons(geoms, canvas))
        else:
            out.extend(MapElement(cid, p) for p in clip_lines(geoms, canvas, merge=merge_dividers))
    return out
