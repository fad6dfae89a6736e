"""The synthetic spinning LiDAR: sweeps ray-cast against the meshes of a :class:`~geomap.sim.Scene`.

:func:`lidar_meshes` turns a scene (ego frame, x right, y forward, z up) into a triangle mesh
(trimesh): its ground (a plane, or the relief's triangulated height field), raised curbs along
the ``boundary`` lines (kerbs of ``curb_height`` x ``curb_width``), the scene's vehicle boxes,
poles, building facades, trees and bushes and raised sidewalks: the objects the cameras of the
same scene draw, at the same places and sizes. The ground also carries a painted marking raster
(``divider`` paint, solid / dashed / double as the frame's meta says, and zebra stripes of
``ped_crossing``) so that markings return a higher intensity, as retro-reflective paint does on
real LiDAR.

:func:`simulate_sweep` casts the rays of a spinning LiDAR (:class:`LidarConfig`: beams at
fixed elevation angles, an azimuth step, a range limit, per-ray dropout, Gaussian range
noise) from the sensor position and returns the hits as ``(N, 5)`` float32
``(x, y, z, intensity, ring)`` in the ego frame, the layout of nuScenes ``.pcd.bin`` sweeps
(intensity in ``[0, 255]``). Ray casting uses trimesh's Embree intersector when ``embreex``
is installed and its pure-Python one otherwise (same hits, slower).

>>> from geomap.data import MapElement, MapFrame
>>> from geomap.sim import make_scene
>>> cfg = LidarConfig(beams=4, azimuth_step_deg=10.0, dropout=0.0, range_noise_m=0.0)
>>> pts = simulate_sweep(make_scene(MapFrame(gt=[MapElement(2, [[8.0, -30.0], [8.0, 30.0]])])), cfg)
>>> pts.shape[1], pts.dtype, bool((pts[:, 4] < 4).all())
(5, dtype('float32'), True)
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import shapely
import torch

from ..classes import DEFAULT_CLASSES, ClassTable
from ..data.elements import MapFrame
from ..render.canvas import Canvas
from ._common import check_frame_args, check_range, dashes, meta_list, offset
from .appearance import Appearance
from .placement import MAX_OCCLUDERS, SIDEWALK_HEIGHT, crown_height
from .scene import Scene, make_scene

__all__ = ["LidarConfig", "LidarScene", "beam_directions", "marking_mask", "lidar_meshes", "build_lidar_scene",
           "simulate_sweep", "SURFACES", "MAX_RAYS"]

MAX_RAYS = 2_000_000  # the most rays of one sweep
MAX_GROUND_CELLS = 2000  # the most cells across the ground's height field
MAX_MARKING_PIXELS = 8192 * 8192  # the largest paint raster
_LIMITS = (("range_noise_m", 0.0, 1.0), ("intensity_noise", 0.0, 1.0), ("curb_height", 0.0, 1.0),
           ("curb_width", 0.01, 2.0), ("marking_resolution", 0.02, 1.0), ("ground_step", 0.05, 20.0))
SURFACES = ("ground", "curb", "vehicle", "pole", "facade", "vegetation", "sidewalk")
"""Surface kinds of the scene's faces (``LidarScene.face_kind`` indexes this tuple)."""

_REFLECTIVITY = {"ground": 0.08, "paint": 0.55, "curb": 0.22, "vehicle": 0.12, "pole": 0.3, "facade": 0.2,
                 "vegetation": 0.1, "sidewalk": 0.18}  # sidewalk: light concrete, brighter than asphalt
_CROWN_SUBDIVISIONS = 2  # icosphere of a crown: 320 faces, within 1.8 % of the radius of the sphere


@dataclass(frozen=True)
class LidarConfig:
    """A spinning LiDAR, and the sizes of the LiDAR's view of a scene (curbs, ground mesh, paint raster).

    Defaults follow nuScenes' ``LIDAR_TOP`` (a 32-beam sensor, elevations -30.67 to +10.67
    degrees, mounted 1.84 m above the road, 0.94 m ahead of the ego origin).

    Args:
        beams: number of lasers (rings) in ``[1, 256]``; ring 0 is the lowest beam.
        elevation_deg: ``(lowest, highest)`` elevation in degrees, beams evenly spaced; or
            ``elevations`` gives every beam's angle explicitly.
        elevations: optional explicit per-beam elevations in degrees (length ``beams``, each
            in ``(-90, 90)``).
        azimuth_step_deg: horizontal angle between two firings, in ``[0.01, 360]``; a sweep has
            at most 2,000,000 rays (``beams * 360 / azimuth_step_deg``).
        min_range, max_range: returns outside ``[min_range, max_range]`` metres are dropped;
            ``0 <= min_range < max_range``, ``max_range`` in ``[0.1, 500]``.
        dropout: probability in ``[0, 1)`` that a return is lost.
        range_noise_m: standard deviation of the Gaussian range noise, in ``[0, 1]`` m.
        intensity_noise: relative standard deviation of the intensity noise, in ``[0, 1]``.
        position: sensor origin ``(x, y, z)`` in the ego frame (metres, finite).
        curb_height, curb_width: size of the raised curbs along boundaries, in ``[0, 1]`` and
            ``[0.01, 2]`` m.
        num_vehicles: vehicle boxes in ``[0, 50]`` of a scene made from a frame by
            :func:`build_lidar_scene` / :func:`simulate_sweep` (``None``: 2 to 6 by seed).
        pole_spacing: mean distance between poles along boundaries of a scene made from a frame
            (0: none, else in ``[1, 500]`` m; an appearance's poles win).
        marking_resolution: metres per pixel of the painted-marking raster, in ``[0.02, 1]``.
        ground_step: spacing (m, in ``[0.05, 20]``) of the triangulated height field of a
            non-flat ground and of the curb strips on it; at most 2,000 cells across
            ``2 (max_range + 10)``.

    Example:
        >>> LidarConfig().beams, LidarConfig(beams=1, elevation_deg=(-10, -10)).beams
        (32, 1)
    """

    beams: int = 32
    elevation_deg: tuple[float, float] = (-30.67, 10.67)
    elevations: tuple[float, ...] | None = None
    azimuth_step_deg: float = 0.4
    min_range: float = 1.0
    max_range: float = 70.0
    dropout: float = 0.05
    range_noise_m: float = 0.02
    intensity_noise: float = 0.1
    position: tuple[float, float, float] = (0.0, 0.94, 1.84)
    curb_height: float = 0.15
    curb_width: float = 0.3
    num_vehicles: int | None = None
    pole_spacing: float = 20.0
    marking_resolution: float = 0.05
    ground_step: float = 1.0

    def __post_init__(self):
        check_range("beams", self.beams, 1, 256, integer=True)
        if self.elevations is not None:
            el = tuple(float(e) for e in self.elevations)
            if len(el) != self.beams:
                raise ValueError(f"elevations: expected {self.beams} angles (one per beam), got {len(el)}")
            if not all(-90 < e < 90 for e in el):
                raise ValueError(f"elevations: expected angles in (-90, 90) degrees, got {self.elevations!r}")
            object.__setattr__(self, "elevations", el)
        lo, hi = (float(v) for v in self.elevation_deg)
        if not (-90 < lo <= hi < 90):
            raise ValueError(f"elevation_deg: expected -90 < lowest <= highest < 90, got {self.elevation_deg!r}")
        object.__setattr__(self, "elevation_deg", (lo, hi))
        check_range("azimuth_step_deg", self.azimuth_step_deg, 0.01, 360.0)
        rays = self.beams * math.ceil(360.0 / float(self.azimuth_step_deg) - 1e-9)
        if rays > MAX_RAYS:
            raise ValueError(f"beams, azimuth_step_deg: expected at most {MAX_RAYS} rays per sweep "
                             f"(beams * 360 / azimuth_step_deg), got {rays}")
        check_range("max_range", self.max_range, 0.1, 500.0)
        if not 0 <= float(self.min_range) < float(self.max_range):
            raise ValueError(f"min_range, max_range: expected 0 <= min_range < max_range, got "
                             f"{self.min_range!r}, {self.max_range!r}")
        if not 0 <= float(self.dropout) < 1:
            raise ValueError(f"dropout: expected a probability in [0, 1), got {self.dropout!r}")
        for name, lo, hi in _LIMITS:
            check_range(name, getattr(self, name), lo, hi)
        check_range("pole_spacing", self.pole_spacing, 1.0, 500.0, zero=True)
        cells = math.ceil(2 * (float(self.max_range) + 10.0) / float(self.ground_step) - 1e-9)
        if cells > MAX_GROUND_CELLS:
            raise ValueError(f"ground_step: expected at most {MAX_GROUND_CELLS} cells across the ground "
                             f"(2 (max_range + 10) / ground_step), got {cells}")
        if len(tuple(self.position)) != 3 or not all(math.isfinite(float(v)) for v in self.position):
            raise ValueError(f"position: expected finite (x, y, z), got {self.position!r}")
        object.__setattr__(self, "position", tuple(float(v) for v in self.position))
        if self.num_vehicles is not None:
            check_range("num_vehicles", self.num_vehicles, 0, MAX_OCCLUDERS, integer=True)

    @property
    def beam_elevations(self) -> np.ndarray:
        """``(beams,)`` elevations in degrees, lowest first."""
        if self.elevations is not None:
            return np.asarray(self.elevations, dtype=np.float64)
        return np.linspace(self.elevation_deg[0], self.elevation_deg[1], self.beams)


@dataclass
class LidarScene:
    """The ray-casting scene of one frame.

    Attributes:
        mesh: the ``trimesh.Trimesh`` (ego frame, metres).
        face_kind: ``(F,)`` int8 index into :data:`SURFACES` per mesh face.
        markings: ``(H, W)`` float32 paint coverage in ``[0, 1]`` of the ground over ``canvas``.
        canvas: the :class:`~geomap.render.Canvas` of ``markings`` (row 0 = ``y_min``).
        boxes: ``(K, 6)`` vehicle boxes ``(x, y, yaw, length, width, height)``.
        poles: ``(P, 3)`` ``(x, y, height)`` (:func:`~geomap.sim.placement.scene_poles`).
        facades: ``(F, 7)`` facade pieces (:func:`~geomap.sim.placement.place_facades`; none without
            an appearance asking for them).
        vegetation: ``(V, 5)`` trees and bushes (:func:`~geomap.sim.placement.place_vegetation`).
        sidewalks: the raised sidewalk pieces, convex ``(3 or 4, 2)`` polygons
            (:func:`~geomap.sim.placement.place_sidewalks`; with the facades only).
        world: the :class:`~geomap.sim.Scene` the meshes were built from.
    """

    mesh: object
    face_kind: np.ndarray
    markings: np.ndarray
    canvas: Canvas
    boxes: np.ndarray
    poles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    facades: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    vegetation: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    sidewalks: list = field(default_factory=list)
    world: Scene | None = None


def beam_directions(cfg: LidarConfig) -> tuple[np.ndarray, np.ndarray]:
    """Unit ray directions of one revolution, ring-major.

    Azimuth 0 looks forward (``+y``), counter-clockwise seen from above (towards ``-x``).

    Args:
        cfg: the sensor.

    Returns:
        ``directions`` ``(R, 3)`` float64 and ``ring`` ``(R,)`` int64 with
        ``R = beams * ceil(360 / azimuth_step_deg)``.

    Example:
        >>> d, ring = beam_directions(LidarConfig(beams=2, elevation_deg=(0, 0), azimuth_step_deg=90))
        >>> np.round(d[:4], 6).tolist(), ring.tolist()
        ([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [-0.0, -1.0, 0.0], [1.0, -0.0, 0.0]], [0, 0, 0, 0, 1, 1, 1, 1])
    """
    if not isinstance(cfg, LidarConfig):
        raise TypeError(f"cfg: expected a LidarConfig, got {type(cfg).__name__}")
    n_az = int(math.ceil(360.0 / float(cfg.azimuth_step_deg) - 1e-9))
    az = np.radians(np.arange(n_az) * float(cfg.azimuth_step_deg))
    el = np.radians(cfg.beam_elevations)
    e, a = np.meshgrid(el, az, indexing="ij")
    d = np.stack([-np.cos(e) * np.sin(a), np.cos(e) * np.cos(a), np.sin(e)], axis=-1).reshape(-1, 3)
    ring = np.repeat(np.arange(cfg.beams, dtype=np.int64), n_az)
    return d, ring


def _fill(img, geom, canvas, keep=None):
    """Paint ``img`` (uint8, 255) at the pixels whose centre lies in a shapely (multi)polygon
    (and where ``keep(x, y)`` holds): the pixel centres of the polygon's bounding box are tested
    exactly with shapely."""
    if geom.is_empty:
        return
    h, w = img.shape
    x0, y0 = canvas.x_range[0], canvas.y_range[0]
    sx, sy = canvas.metres_per_pixel
    bx0, by0, bx1, by1 = geom.bounds
    j0, j1 = max(0, int(math.floor((bx0 - x0) / sx))), min(w, int(math.ceil((bx1 - x0) / sx)) + 1)
    i0, i1 = max(0, int(math.floor((by0 - y0) / sy))), min(h, int(math.ceil((by1 - y0) / sy)) + 1)
    if j0 >= j1 or i0 >= i1:
        return
    centres = canvas.pixel_centres(torch.float64)[i0:i1, j0:j1].numpy()
    xx, yy = centres[..., 0], centres[..., 1]
    inside = shapely.contains_xy(geom, xx, yy)
    if keep is not None:
        inside &= keep(xx, yy)
    img[i0:i1, j0:j1][inside] = 255


def marking_mask(frame: MapFrame, canvas: Canvas, *, classes: ClassTable = DEFAULT_CLASSES,
                 seed: int = 0) -> np.ndarray:
    """Where the road is painted: divider lines and crossing stripes, as a binary raster.

    Dividers are 0.15 m wide, solid, dashed (3 m dash, 5 m gap, phase by seed) or double
    (two lines 0.3 m apart) as ``frame.meta["divider_style"]`` says (solid when absent);
    other line classes except ``boundary`` are solid paint; ``ped_crossing`` rings are filled
    with stripes of 0.5 m every 1 m across their long axis. Curbs are geometry, not paint.

    Args:
        frame: the frame (ego BEV metres).
        canvas: the raster's range and size (rows along y, row 0 = ``y_min``).
        classes: the class table.
        seed: the dash phase.

    Returns:
        ``(H, W)`` float32 in ``[0, 1]``.

    Example:
        >>> from geomap.data import MapElement
        >>> m = marking_mask(MapFrame(gt=[MapElement(0, [[0.0, -30.0], [0.0, 30.0]])]), Canvas().resized(600, 300))
        >>> bool(m[300, 150] > 0.5), float(m[300, 140])
        (True, 0.0)
    """
    check_frame_args(frame, canvas, classes)
    h, w = canvas.size
    out = np.zeros((h, w), np.uint8)
    styles = meta_list(frame, "divider_style")
    rng = np.random.default_rng(int(seed) + 15485863)

    for k, e in enumerate(frame.gt):
        if len(e.points) < 2:
            continue
        name = classes.name(e.class_id)
        if classes.is_polygon(e.class_id):
            if name == "ped_crossing":  # stripes 0.5 m wide every 1 m across the long axis
                c = e.points.mean(0)
                axis = np.linalg.svd(e.points - c, full_matrices=False)[2][0]
                _fill(out, shapely.Polygon(e.points).buffer(0),
                      canvas, lambda x, y: np.mod((x - c[0]) * axis[0] + (y - c[1]) * axis[1], 1.0) < 0.5)
            continue
        if name == "boundary":
            continue
        style = styles[k] if styles and name == "divider" else "solid"
        if style == "double_solid":
            pieces = [offset(e.points, 0.15), offset(e.points, -0.15)]
        elif style == "dashed":
            pieces = dashes(e.points, 3.0, 5.0, rng.uniform(0, 8.0))
        else:
            pieces = [e.points]
        for piece in pieces:  # paint 0.15 m wide with flat ends
            if len(piece) >= 2:
                _fill(out, shapely.LineString(piece).buffer(0.075, cap_style="flat"), canvas)
    return out.astype(np.float32) / 255.0


def _segment_boxes(polyline, width, height):
    """One oriented box per segment of a polyline (a kerb), as trimesh meshes."""
    import trimesh

    out = []
    p = np.asarray(polyline, np.float64)
    for a, b in zip(p[:-1], p[1:]):
        d = b - a
        n = float(np.hypot(*d))
        if n < 1e-6:
            continue
        t = np.eye(4)
        t[:2, 0] = [d[1] / n, -d[0] / n]  # box x: across the segment
        t[:2, 1] = d / n  # box y: along it
        t[:3, 3] = [(a[0] + b[0]) / 2, (a[1] + b[1]) / 2, height / 2]
        out.append(trimesh.creation.box((width, n + width, height), transform=t))
    return out


def _heights(surface, xy):
    """Ground heights ``(...)`` of ego-frame points ``(..., 2)`` (0 on a flat ground)."""
    xy = np.asarray(xy, np.float64)
    if surface is None:
        return np.zeros(xy.shape[:-1])
    return surface.height(torch.from_numpy(xy)).numpy()


def _height_field(r, surface, step):
    """The ground as a triangulated height field over ``[-r, r]^2``: vertices every ``<= step``
    metres at the relief's exact height, two triangles per cell (split along the ``+x +y`` diagonal)."""
    import trimesh

    n = max(1, int(math.ceil(2 * r / step - 1e-9)))
    g = np.linspace(-r, r, n + 1)
    xx, yy = np.meshgrid(g, g, indexing="xy")  # row = y index, column = x index
    xy = np.stack([xx, yy], -1).reshape(-1, 2)
    v = np.concatenate([xy, _heights(surface, xy)[:, None]], axis=1)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()  # (x_j, y_i) corner of each cell
    b, c, d = a + 1, a + n + 2, a + n + 1
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return trimesh.Trimesh(vertices=v, faces=faces, process=False)


def _curb_strip(polyline, width, height, surface, step, embed=0.1):
    """A kerb following the ground: the polyline resampled every ``<= step`` m (extended by
    ``width / 2`` at both ends, as the flat boxes), top at ground + ``height``, sides down to
    ``embed`` m below the ground; None when the polyline has no length."""
    import trimesh

    p = np.asarray(polyline, np.float64)
    p = p[np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-6])]
    if len(p) < 2:
        return None
    t0, t1 = p[1] - p[0], p[-1] - p[-2]
    p[0] -= width / 2 * t0 / np.linalg.norm(t0)
    p[-1] += width / 2 * t1 / np.linalg.norm(t1)
    pts = [p[:1]]
    for a, b in zip(p[:-1], p[1:]):
        k = max(1, int(math.ceil(np.linalg.norm(b - a) / step - 1e-9)))
        pts.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
    q = np.concatenate(pts)
    seg = np.diff(q, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    tang = np.concatenate([seg[:1], seg[:-1] + seg[1:], seg[-1:]])
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
    nrm = np.stack([tang[:, 1], -tang[:, 0]], 1) * (width / 2)
    sides = [q - nrm, q + nrm]  # left, right
    z = [_heights(surface, s) for s in sides]
    v = np.concatenate([np.concatenate([s, (zz - embed)[:, None]], 1) for s, zz in zip(sides, z)] +
                       [np.concatenate([s, (zz + height)[:, None]], 1) for s, zz in zip(sides, z)])
    m = len(q)
    lb, rb, lt, rt = (np.arange(m) + k * m for k in range(4))
    quads = [(lt, rt), (lb, lt), (rb, rt)]  # top, left side, right side
    faces = []
    for u, w in quads:
        faces += [np.stack([u[:-1], w[:-1], w[1:]], 1), np.stack([u[:-1], w[1:], u[1:]], 1)]
    for e in (0, m - 1):  # end caps
        faces.append(np.array([[lb[e], rb[e], rt[e]], [lb[e], rt[e], lt[e]]]))
    return trimesh.Trimesh(vertices=v, faces=np.concatenate(faces), process=False)


def _piece_top(poly, step):
    """Top vertices ``(V, 2)`` of a sidewalk piece, its boundary loop (indices) and its triangles:
    a parallelogram ``a, b, b + n, a + n`` (:func:`~geomap.sim.placement.place_sidewalks`) as a grid
    of cells of at most ``step`` m, a corner triangle as itself."""
    p = np.asarray(poly, np.float64)
    if len(p) == 3:
        return p, np.arange(3), np.array([[0, 1, 2]])
    a, u, v = p[0], p[1] - p[0], p[3] - p[0]
    ku, kv = (max(1, int(math.ceil(np.linalg.norm(e) / step - 1e-9))) for e in (u, v))
    s, t = np.meshgrid(np.linspace(0, 1, ku + 1), np.linspace(0, 1, kv + 1), indexing="ij")
    xy = (a + s[..., None] * u + t[..., None] * v).reshape(-1, 2)
    idx = np.arange((ku + 1) * (kv + 1)).reshape(ku + 1, kv + 1)
    loop = np.concatenate([idx[:, 0], idx[-1, 1:], idx[-2::-1, -1], idx[0, -2:0:-1]])
    c = idx[:-1, :-1].ravel()
    tris = np.concatenate([np.stack([c, c + kv + 1, c + kv + 2], 1), np.stack([c, c + kv + 2, c + 1], 1)])
    return xy, loop, tris


def _sidewalk_slab(poly, height, surface, step, embed=0.1):
    """A raised sidewalk piece as a closed prism following the ground: its top ``height`` m above
    the ground (vertices every ``<= step`` m at the exact ground height), its walls down to
    ``embed`` m below it."""
    import trimesh

    xy, loop, tris = _piece_top(poly, step)
    z = _heights(surface, xy)
    n = len(xy)
    v = np.concatenate([np.concatenate([xy, (z + height)[:, None]], 1), np.concatenate([xy, (z - embed)[:, None]], 1)])
    a, b = loop, np.roll(loop, -1)
    walls = np.concatenate([np.stack([a, b, b + n], 1), np.stack([a, b + n, a + n], 1)])
    faces = np.concatenate([tris, walls, tris[:, ::-1] + n])
    return trimesh.Trimesh(vertices=v, faces=faces, process=False)


def _on_sidewalks(pieces, xy) -> np.ndarray:
    """Whether each point ``(..., 2)`` lies in one of the convex pieces (edges included)."""
    xy = np.asarray(xy, np.float64)
    inside = np.zeros(xy.shape[:-1], bool)
    for p in pieces:
        p = np.asarray(p, np.float64)
        e = np.roll(p, -1, axis=0) - p
        cross = e[:, 0] * (xy[..., None, 1] - p[:, 1]) - e[:, 1] * (xy[..., None, 0] - p[:, 0])
        inside |= (cross >= 0).all(-1) | (cross <= 0).all(-1)
    return inside


def _stand(surface, pieces, x, y) -> float:
    """The height an object standing at ``(x, y)`` stands on: the ground, plus the sidewalk's."""
    return float(_heights(surface, [x, y])) + (SIDEWALK_HEIGHT if _on_sidewalks(pieces, [x, y]) else 0.0)


def _scene_parts(scene: Scene, cfg: LidarConfig, surface) -> dict:
    """``{kind: [trimesh]}`` of a scene: ground, curbs, vehicles, roadside objects, sidewalks."""
    import trimesh

    r = float(cfg.max_range) + 10.0
    if surface is None:
        ground = trimesh.Trimesh(vertices=[[-r, -r, 0], [r, -r, 0], [r, r, 0], [-r, r, 0]],
                                 faces=[[0, 1, 2], [0, 2, 3]], process=False)
    else:
        ground = _height_field(r, surface, float(cfg.ground_step))
    parts = {"ground": [ground], "curb": [], "vehicle": []}
    if cfg.curb_height > 0:
        for e in scene.frame.gt:
            if scene.classes.name(e.class_id) != "boundary":
                continue
            if surface is None:
                parts["curb"] += _segment_boxes(e.points, cfg.curb_width, cfg.curb_height)
            else:
                strip = _curb_strip(e.points, cfg.curb_width, cfg.curb_height, surface, float(cfg.ground_step))
                parts["curb"] += [strip] if strip is not None else []
    for x, y, yaw, length, width, height in scene.vehicles.numpy():  # standing on the ground at their centre
        t = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])
        t[:3, 3] = [x, y, height / 2 + float(_heights(surface, [x, y]))]
        parts["vehicle"].append(trimesh.creation.box((width, length, height), transform=t))
    parts.update(_roadside_meshes(scene, surface))
    parts["sidewalk"] = [_sidewalk_slab(p, SIDEWALK_HEIGHT, surface, float(cfg.ground_step)) for p in scene.sidewalks]
    return parts


def _roadside_meshes(scene: Scene, surface) -> dict:
    """Meshes of the scene's roadside objects, sized as the cameras draw them: poles (0.12 m
    cylinders), facades (vertical walls from 0.3 m below their lower base corner), trunks
    (0.15 m) and crowns."""
    import trimesh

    pieces = scene.sidewalks

    def cylinder(x, y, radius, height):
        t = np.eye(4)
        t[:3, 3] = [x, y, height / 2 + _stand(surface, pieces, x, y)]
        return trimesh.creation.cylinder(radius, height, sections=8, transform=t)

    out = {"pole": [cylinder(x, y, 0.12, h) for x, y, h in scene.poles], "facade": [], "vegetation": []}
    for x0, y0, x1, y1, height, _grey, _hue in scene.facades:
        z0 = min(float(_heights(surface, [x0, y0])), float(_heights(surface, [x1, y1]))) - 0.3
        v = [[x0, y0, z0], [x1, y1, z0], [x1, y1, z0 + height], [x0, y0, z0 + height]]
        out["facade"].append(trimesh.Trimesh(vertices=v, faces=[[0, 1, 2], [0, 2, 3]], process=False))
    for x, y, trunk, radius, _green in scene.vegetation:
        if trunk > 0:
            out["vegetation"].append(cylinder(x, y, 0.15, trunk))
        crown = trimesh.creation.icosphere(subdivisions=_CROWN_SUBDIVISIONS, radius=radius)
        crown.apply_translation([x, y, _stand(surface, pieces, x, y) + crown_height(trunk, radius)])
        out["vegetation"].append(crown)
    return out


def frame_scene(frame: MapFrame, cfg: LidarConfig = LidarConfig(), *, canvas: Canvas = Canvas(),
                classes: ClassTable = DEFAULT_CLASSES, seed: int = 0, relief=0.0, appearance=None,
                dtype=torch.float32) -> Scene:
    """The :class:`~geomap.sim.Scene` a LiDAR config asks for around a frame: vehicles as
    ``cfg.num_vehicles``, poles every ``cfg.pole_spacing`` m unless the appearance has its own.

    Example:
        >>> s = frame_scene(MapFrame(), LidarConfig(num_vehicles=3))
        >>> len(s.vehicles), s.appearance.poles
        (3, 20.0)
    """
    if appearance is not None and not isinstance(appearance, Appearance):
        raise TypeError(f"appearance: expected an Appearance or None, got {type(appearance).__name__}")
    a = appearance if appearance is not None else Appearance()
    if a.poles <= 0 and cfg.pole_spacing > 0:
        a = dataclasses.replace(a, poles=float(cfg.pole_spacing))
    return make_scene(frame, canvas=canvas, classes=classes, seed=seed, appearance=a, relief=relief,
                      num_occluders=cfg.num_vehicles, dtype=dtype)


def lidar_meshes(scene: Scene, cfg: LidarConfig = LidarConfig()) -> LidarScene:
    """The LiDAR's view of a scene: its ground, curbs, vehicles, poles, facades, vegetation and
    sidewalks as one triangle mesh, plus the painted-marking raster.

    A flat ground is one plane at ``z = 0`` with box curbs. A non-flat one is the scene's
    relief triangulated every ``cfg.ground_step`` metres (vertices at the exact height, linear
    in between); curbs then follow it (strips resampled every ``ground_step``), vehicles and
    poles stand on its height at their centre, objects on a sidewalk on its top.

    Args:
        scene: the :class:`~geomap.sim.Scene`.
        cfg: sizes of curbs, marking resolution (a paint raster of at most 8192 x 8192 pixels
            over the scene's canvas), range (the ground extends ``max_range + 10`` m around the
            ego), ground mesh step.

    Returns:
        A :class:`LidarScene`.

    Example:
        >>> from geomap.data import MapElement
        >>> from geomap.sim import make_scene
        >>> s = lidar_meshes(make_scene(MapFrame(gt=[MapElement(2, [[8.0, -30.0], [8.0, 30.0]])]), num_occluders=0))
        >>> [SURFACES[k] for k in np.unique(s.face_kind)], round(float(s.mesh.bounds[1, 2]), 2)
        (['ground', 'curb'], 0.15)
    """
    import trimesh

    if not isinstance(scene, Scene):
        raise TypeError(f"scene: expected a Scene, got {type(scene).__name__}")
    if not isinstance(cfg, LidarConfig):
        raise TypeError(f"cfg: expected a LidarConfig, got {type(cfg).__name__}")
    parts = _scene_parts(scene, cfg, None if scene.flat else scene.relief)
    meshes, kinds = [], []
    for k, name in enumerate(SURFACES):
        for m in parts[name]:
            meshes.append(m)
            kinds.append(np.full(len(m.faces), k, np.int8))
    mesh = trimesh.util.concatenate(meshes)
    c = scene.canvas
    h = max(1, int(round((c.y_range[1] - c.y_range[0]) / cfg.marking_resolution)))
    w = max(1, int(round((c.x_range[1] - c.x_range[0]) / cfg.marking_resolution)))
    if h * w > MAX_MARKING_PIXELS:
        raise ValueError(f"marking_resolution: expected a paint raster of at most {MAX_MARKING_PIXELS} pixels over "
                         f"the scene's canvas, got {h} x {w} at {cfg.marking_resolution} m")
    fine = c.resized(h, w)
    return LidarScene(mesh, np.concatenate(kinds), marking_mask(scene.frame, fine, classes=scene.classes, seed=scene.seed),
                      fine, scene.vehicles.numpy(), poles=scene.poles, facades=scene.facades,
                      vegetation=scene.vegetation, sidewalks=list(scene.sidewalks), world=scene)


def build_lidar_scene(scene, cfg: LidarConfig = LidarConfig(), **scene_options) -> LidarScene:
    """The LiDAR meshes of a :class:`~geomap.sim.Scene` (:func:`lidar_meshes`), or of the scene
    of a frame (:func:`frame_scene` with ``scene_options``: ``canvas``, ``classes``, ``seed``,
    ``relief``, ``appearance``).

    Example:
        >>> cfg = LidarConfig(max_range=10, ground_step=2.0, num_vehicles=0, pole_spacing=0)  # 20 x 20 cells
        >>> len(build_lidar_scene(MapFrame(), cfg, relief=1.0).mesh.faces)
        800
    """
    if not isinstance(scene, Scene):
        if not isinstance(cfg, LidarConfig):
            raise TypeError(f"cfg: expected a LidarConfig, got {type(cfg).__name__}")
        scene = frame_scene(scene, cfg, **scene_options)
    elif scene_options:
        raise TypeError(f"build_lidar_scene: a Scene takes no scene options, got {sorted(scene_options)}")
    return lidar_meshes(scene, cfg)


def _cast(mesh, origin, dirs):
    """First hits: ``(ray index, location (M, 3), triangle index)`` of the rays that hit."""
    if len(dirs) == 0:
        return np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0, np.int64)
    origins = np.broadcast_to(origin, dirs.shape).copy()
    loc, ray, tri = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    return np.asarray(ray, np.int64), np.asarray(loc, np.float64).reshape(-1, 3), np.asarray(tri, np.int64)


def _intensity(scene, kind, loc, dirs, normals, rng, noise):
    """Return intensity in [0, 255]: reflectivity of the surface (paint on the ground) x
    (0.5 + 0.5 |cos incidence|), with multiplicative Gaussian noise."""
    refl = np.array([_REFLECTIVITY[n] for n in SURFACES])[kind]
    on_ground = kind == SURFACES.index("ground")
    if on_ground.any():
        c = scene.canvas
        uv = c.to_pixels(loc[on_ground, :2])
        h, w = c.size
        j, i = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        inside = (j >= 0) & (j < w) & (i >= 0) & (i < h)
        paint = np.zeros(len(j), np.float64)
        paint[inside] = scene.markings[i[inside], j[inside]]
        refl[on_ground] = (1 - paint) * _REFLECTIVITY["ground"] + paint * _REFLECTIVITY["paint"]
    cos = np.abs((dirs * normals).sum(-1))
    val = 255.0 * refl * (0.5 + 0.5 * cos)
    if noise > 0:
        val *= 1.0 + noise * rng.standard_normal(len(val))
    return np.clip(val, 0.0, 255.0)


def simulate_sweep(scene, cfg: LidarConfig = LidarConfig(), *, meshes: LidarScene | None = None,
                   seed: int | None = None, **scene_options) -> np.ndarray:
    """One revolution of the spinning LiDAR in a scene.

    Args:
        scene: the :class:`~geomap.sim.Scene`; or a :class:`~geomap.data.MapFrame`, whose
            scene is then made for this call (:func:`frame_scene` with ``seed`` and
            ``scene_options``: ``canvas``, ``classes``, ``relief``, ``appearance``).
        cfg: the sensor (:class:`LidarConfig`).
        meshes: the scene's prebuilt :func:`lidar_meshes` (else built from ``scene``).
        seed: the sensor noise (dropout, range and intensity noise); default the scene's seed.
            Equal seeds give equal sweeps.

    Returns:
        ``(N, 5)`` float32 ``(x, y, z, intensity, ring)`` in the ego frame (x right, y
        forward, z up), intensity in ``[0, 255]``, ring in ``[0, beams)``; rays without a
        hit within ``[min_range, max_range]`` and dropped returns are absent.

    Example:
        >>> from geomap.sim import make_scene
        >>> cfg = LidarConfig(beams=1, elevation_deg=(-10, -10), azimuth_step_deg=90, dropout=0, range_noise_m=0)
        >>> pts = simulate_sweep(make_scene(MapFrame(), num_occluders=0), cfg)
        >>> np.round(np.linalg.norm(pts[:, :3] - np.array(cfg.position), axis=1), 3).tolist()
        [10.596, 10.596, 10.596, 10.596]
    """
    if not isinstance(cfg, LidarConfig):
        raise TypeError(f"cfg: expected a LidarConfig, got {type(cfg).__name__}")
    if not isinstance(scene, Scene):
        scene = frame_scene(scene, cfg, seed=0 if seed is None else seed, **scene_options)
    elif scene_options:
        raise TypeError(f"simulate_sweep: a Scene takes no scene options, got {sorted(scene_options)}")
    if meshes is None:
        meshes = lidar_meshes(scene, cfg)
    elif not isinstance(meshes, LidarScene):
        raise TypeError(f"meshes: expected a LidarScene or None, got {type(meshes).__name__}")
    seed = scene.seed if seed is None else seed
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 86028121])
    dirs, ring = beam_directions(cfg)
    keep = rng.random(len(dirs)) >= float(cfg.dropout)
    dirs, ring = dirs[keep], ring[keep]
    origin = np.asarray(cfg.position, np.float64)
    ray, loc, tri = _cast(meshes.mesh, origin, dirs)
    dirs, ring = dirs[ray], ring[ray]
    rng_m = np.linalg.norm(loc - origin, axis=1)
    if cfg.range_noise_m > 0:
        rng_m = rng_m + rng.normal(0.0, float(cfg.range_noise_m), len(rng_m))
    ok = (rng_m >= cfg.min_range) & (rng_m <= cfg.max_range)
    dirs, ring, tri, rng_m = dirs[ok], ring[ok], tri[ok], rng_m[ok]
    xyz = origin + rng_m[:, None] * dirs
    kind = meshes.face_kind[tri]
    inten = _intensity(meshes, kind, xyz, dirs, meshes.mesh.face_normals[tri], rng, float(cfg.intensity_noise))
    return np.concatenate([xyz, inten[:, None], ring[:, None]], axis=1).astype(np.float32)
