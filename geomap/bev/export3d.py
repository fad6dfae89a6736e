"""A frame's map as a 3D scene (trimesh), for any glTF viewer.

Lines become thin ribbons (resampled every ``step`` metres so they follow the terrain),
polygons are triangulated (shapely's constrained Delaunay triangulation), and a ground grid
covers the canvas range. Everything lies on the plane ``z = 0`` of the geomap ego frame or, with
an Argoverse 2 ground-height surface (``map/*_ground_height_surface____PIT.npy`` and its
``*___img_Sim2_city.json``), on the real road: every vertex goes ego -> city with the frame's
``ego_pose`` (city <- AV2 ego), reads the surface there (bilinear, holes filled from the nearest
valid cell) and comes back to the ego frame, lifted by :data:`~geomap.bev.rig.AV2_EGO_HEIGHT`
so that the road under the car is at ``z ~ 0`` as in the rigs.

The exported glb is Y-up as glTF requires: glTF ``(X, Y, Z) = (x, z, -y)`` of the geomap ego
frame (x right, y forward, z up); :func:`build_scene` returns the scene in the geomap frame.

>>> from geomap.data import MapElement, MapFrame
>>> scene = build_scene(MapFrame(gt=[MapElement(0, [[0, -10], [0, 10]]),
...                                  MapElement(1, [[2, 0], [6, 0], [6, 3], [2, 3]])]))
>>> sorted(scene.geometry)
['000_divider', '001_ped_crossing', 'ground']
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..classes import DEFAULT_CLASSES, ClassTable
from ..data.elements import MapFrame
from ..render.canvas import Canvas
from .rig import AV2_EGO_HEIGHT

__all__ = ["GroundSurface", "ground_heights", "build_scene", "export_glb", "Y_UP"]

Y_UP = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
"""glTF (Y-up) <- geomap ego (Z-up): ``(X, Y, Z) = (x, z, -y)``."""

_COLOURS = {"divider": (255, 160, 0), "ped_crossing": (40, 90, 255), "boundary": (220, 30, 30)}
_PALETTE = [(30, 180, 60), (170, 60, 200), (0, 190, 190), (200, 200, 0), (120, 120, 120)]
_WIDTHS = {"divider": 0.15, "boundary": 0.3}
MAX_SAMPLES = 20_000  # ribbon samples per element at most (the step grows for longer elements)
MAX_COORD = 1e12  # metres: beyond, float64 cannot place centimetre ribbons reliably


@dataclass
class GroundSurface:
    """An Argoverse 2 ground-height raster and its ``img <- city`` similarity.

    ``img = s * (R @ city_xy + t)``; raster cell ``[row, col]`` is centred at ``img = (col, row)``.

    Args:
        heights: ``(rows, cols)`` float64 heights (metres, city frame); NaN = no data.
        rotation: ``(2, 2)``.
        translation: ``(2,)``.
        scale: pixels per metre.
        log_id: the Argoverse 2 log the raster belongs to (from its file name), if known.
    """

    heights: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    log_id: str | None = None

    def covers(self, city_xy) -> bool:
        """Whether the city point ``(2,)`` lies on the raster (within one cell)."""
        u, v = self.scale * (self.rotation @ np.asarray(city_xy, dtype=np.float64) + self.translation)
        rows, cols = self.heights.shape
        return bool(-1 <= u <= cols and -1 <= v <= rows)

    @classmethod
    def load(cls, npy, sim2) -> "GroundSurface":
        """Read the ``.npy`` raster and the Sim2 JSON ``{"R": [4], "t": [2], "s": s}``.

        Args:
            npy: path of ``*_ground_height_surface____*.npy``.
            sim2: path of ``*___img_Sim2_city.json`` or its parsed dict.

        Returns:
            The surface; NaN cells are filled with the nearest valid height.

        Example:
            >>> import tempfile
            >>> with tempfile.TemporaryDirectory() as d:
            ...     np.save(f"{d}/h.npy", np.array([[0.0, 1.0, np.nan]]))
            ...     s = GroundSurface.load(f"{d}/h.npy", {"R": [1, 0, 0, 1], "t": [0, 0], "s": 3.0})
            >>> s.heights.tolist(), s.scale  # the NaN cell takes the height of its nearest valid cell
            ([[0.0, 1.0, 1.0]], 3.0)
        """
        from scipy.ndimage import distance_transform_edt

        npy = Path(npy)
        if not npy.is_file():
            raise FileNotFoundError(f"ground height: no such file {str(npy)!r}")
        if not isinstance(sim2, dict):
            p = Path(sim2)
            if not p.is_file():
                raise FileNotFoundError(f"sim2: no such file {str(p)!r}")
            from geomap._io import read_json

            sim2 = read_json(p, "sim2 file")
        try:
            rot = np.asarray(sim2["R"], dtype=np.float64).reshape(2, 2)
            t = np.asarray(sim2["t"], dtype=np.float64).reshape(2)
            s = float(sim2["s"])
        except (KeyError, ValueError, TypeError) as e:
            raise ValueError(f"sim2: expected {{'R': [4 numbers], 't': [2 numbers], 's': number}}, got {sim2!r}") from e
        try:
            h = np.load(npy, allow_pickle=False).astype(np.float64)
        except (ValueError, OSError, EOFError) as e:
            raise ValueError(f"ground height {str(npy)!r}: not a readable .npy raster ({e})") from None
        if h.ndim != 2:
            raise ValueError(f"ground height: expected a 2D raster, got shape {h.shape}")
        bad = ~np.isfinite(h)
        if bad.all():
            raise ValueError("ground height: the raster has no valid cell")
        if bad.any():
            idx = distance_transform_edt(bad, return_distances=False, return_indices=True)
            h = h[tuple(idx)]
        log_id = npy.name.split("_ground_height_surface")[0] if "_ground_height_surface" in npy.name else None
        return cls(h, rot, t, s, log_id)

    def __call__(self, city_xy: np.ndarray) -> np.ndarray:
        """Bilinear heights ``(N,)`` at city points ``(N, 2)`` (clamped to the raster)."""
        p = np.asarray(city_xy, dtype=np.float64).reshape(-1, 2)
        img = self.scale * (p @ self.rotation.T + self.translation)
        rows, cols = self.heights.shape
        u = np.clip(img[:, 0], 0, cols - 1)
        v = np.clip(img[:, 1], 0, rows - 1)
        u0 = np.minimum(np.floor(u).astype(np.int64), max(cols - 2, 0))
        v0 = np.minimum(np.floor(v).astype(np.int64), max(rows - 2, 0))
        au, av = u - u0, v - v0
        u1, v1 = np.minimum(u0 + 1, cols - 1), np.minimum(v0 + 1, rows - 1)
        hh = self.heights
        return ((1 - au) * (1 - av) * hh[v0, u0] + au * (1 - av) * hh[v0, u1]
                + (1 - au) * av * hh[v1, u0] + au * av * hh[v1, u1])


def ground_heights(frame: MapFrame, ground: "GroundSurface | None", xy) -> np.ndarray:
    """Road height ``(N,)`` in the geomap ego frame at ego points ``xy`` ``(N, 2)`` (metres).

    Args:
        frame: the frame (its ``ego_pose``, city <- AV2 ego, is needed with a surface).
        ground: an Argoverse 2 :class:`GroundSurface`, or ``None`` for the plane ``z = 0``.
        xy: ``(N, 2)`` geomap ego points.

    Returns:
        ``(N,)`` heights: the surface read at the points' city position, brought back to the
        ego frame and raised by :data:`~geomap.bev.rig.AV2_EGO_HEIGHT` (0 without a surface).

    Example:
        >>> ground_heights(MapFrame(), None, np.zeros((2, 2))).tolist()
        [0.0, 0.0]
    """
    return _height_fn(frame, ground)(xy)


def _height_fn(frame, ground):
    if ground is None:
        return lambda xy: np.zeros(len(xy))
    if frame.ego_pose is None:
        raise ValueError("frame: a ground-height surface needs the frame's ego_pose (city <- AV2 ego), got None")
    pose = np.asarray(frame.ego_pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise ValueError(f"frame.ego_pose: expected a finite 4 x 4 matrix, got shape {pose.shape}")
    log = frame.meta.get("log_id") if isinstance(frame.meta, dict) else None
    if ground.log_id is not None and log is not None and log != ground.log_id:
        raise ValueError(f"ground: the surface is of Argoverse 2 log {ground.log_id}, the frame of log {log}")
    if not ground.covers(pose[:2, 3]):
        raise ValueError(f"ground: the frame's ego position {pose[:2, 3].round(1).tolist()} (city) is not on the "
                         f"ground-height raster{' of log ' + ground.log_id if ground.log_id else ''}: the frame "
                         f"and the surface are not of the same log/city")
    inv = np.linalg.inv(pose)

    def fn(xy):
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        n = len(xy)
        # geomap ego (x right, y forward) -> AV2 ego (x forward, y left), on the road under the car
        av2 = np.stack([xy[:, 1], -xy[:, 0], np.full(n, -AV2_EGO_HEIGHT), np.ones(n)], axis=1)
        city = av2 @ pose.T
        city[:, 2] = ground(city[:, :2])
        back = city @ inv.T
        return back[:, 2] + AV2_EGO_HEIGHT

    return fn


def _resample(points, step):
    p = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    p = p[keep]
    if len(p) < 2:
        return p
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    step = max(step, s[-1] / MAX_SAMPLES)  # bounded work for any finite length
    extra = np.arange(0.0, s[-1], step)
    ts = np.unique(np.concatenate([s, extra]))
    return np.stack([np.interp(ts, s, p[:, 0]), np.interp(ts, s, p[:, 1])], axis=1)


def _ribbon(points, width, zfn, lift, step):
    p = _resample(points, step)
    if len(p) < 2:
        return None
    d = np.gradient(p, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    left, right = p + 0.5 * width * n, p - 0.5 * width * n
    xy = np.empty((2 * len(p), 2))
    xy[0::2], xy[1::2] = left, right
    verts = np.column_stack([xy, zfn(xy) + lift])
    k = np.arange(len(p) - 1)
    l0, r0, l1, r1 = 2 * k, 2 * k + 1, 2 * k + 2, 2 * k + 3
    faces = np.concatenate([np.stack([l0, r0, l1], 1), np.stack([r0, r1, l1], 1)])
    return verts, faces


def _polygon(points, zfn, lift):
    import shapely

    poly = shapely.make_valid(shapely.Polygon(np.asarray(points, dtype=np.float64)))
    tris = shapely.constrained_delaunay_triangles(poly)
    coords = [np.asarray(t.exterior.coords)[:3] for t in shapely.get_parts(tris) if t.area > 1e-12]
    if not coords:
        return None
    tri = np.stack(coords)  # (T, 3, 2)
    # counter-clockwise seen from above: normals up
    area = ((tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
            - (tri[:, 2, 0] - tri[:, 0, 0]) * (tri[:, 1, 1] - tri[:, 0, 1]))
    tri[area < 0] = tri[area < 0][:, ::-1]
    xy, inverse = np.unique(tri.reshape(-1, 2).round(9), axis=0, return_inverse=True)
    verts = np.column_stack([xy, zfn(xy) + lift])
    return verts, inverse.reshape(-1, 3)


def build_scene(frame: MapFrame, *, classes: ClassTable = DEFAULT_CLASSES, canvas: Canvas | None = None,
                ground: GroundSurface | None = None, step: float = 0.5, lift: float = 0.03,
                ground_mesh: bool = True):
    """The frame's ground-truth map as a ``trimesh.Scene`` in the geomap ego frame (z up).

    Args:
        frame: the frame; its ``gt`` elements become one geometry each, named
            ``"{k:03d}_{class name}"``.
        classes: the class table (line classes -> ribbons, polygon classes -> triangulations).
        canvas: the range of the ground grid (default :class:`~geomap.render.Canvas`'s).
        ground: an Argoverse 2 :class:`GroundSurface` (needs ``frame.ego_pose``), else ``z = 0``.
        step: ribbon resampling step (metres).
        lift: height of the paint above the ground (metres), against z-fighting.
        ground_mesh: add a ``"ground"`` grid (1 m cells) over the canvas range.

    Returns:
        ``trimesh.Scene``; elements with fewer than 2 distinct points (lines) or no area
        (polygons) are skipped.

    Example:
        >>> from geomap.data import MapElement
        >>> s = build_scene(MapFrame(gt=[MapElement(2, [[5, -30], [5, 30]])]), ground_mesh=False)
        >>> m = s.geometry["000_boundary"]
        >>> [round(float(v), 2) for v in m.bounds[0]], [round(float(v), 2) for v in m.bounds[1]]
        ([4.85, -30.0, 0.03], [5.15, 30.0, 0.03])
    """
    import trimesh

    if not isinstance(frame, MapFrame):
        raise TypeError(f"frame: expected a MapFrame, got {type(frame).__name__}")
    if not isinstance(classes, ClassTable):
        raise TypeError(f"classes: expected a ClassTable, got {type(classes).__name__}")
    if ground is not None and not isinstance(ground, GroundSurface):
        raise TypeError(f"ground: expected a GroundSurface or None, got {type(ground).__name__}")
    canvas = Canvas() if canvas is None else canvas
    zfn = _height_fn(frame, ground)
    scene = trimesh.Scene()
    for k, e in enumerate(frame.gt):
        if e.class_id not in classes:
            raise ValueError(f"frame.gt[{k}]: class id {e.class_id} is not in the class table {list(classes.ids)}")
        big = float(np.abs(e.points).max(initial=0.0))
        if big > MAX_COORD:
            raise ValueError(f"frame.gt[{k}]: points: coordinates up to {big:.3g} m from the ego, beyond the "
                             f"{MAX_COORD:.0g} m a scene can hold")
        name = classes.name(e.class_id)
        colour = _COLOURS.get(name, _PALETTE[e.class_id % len(_PALETTE)])
        if classes.is_polygon(e.class_id):
            mesh = _polygon(e.points, zfn, lift) if len(e.points) >= 3 else None
        else:
            mesh = _ribbon(e.points, _WIDTHS.get(name, 0.15), zfn, lift, step) if len(e.points) >= 2 else None
        if mesh is None:
            continue
        tm = trimesh.Trimesh(vertices=mesh[0], faces=mesh[1], process=False)
        tm.visual.face_colors = np.tile(np.array([*colour, 255], np.uint8), (len(tm.faces), 1))
        scene.add_geometry(tm, node_name=f"{k:03d}_{name}", geom_name=f"{k:03d}_{name}")
    if ground_mesh:
        (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
        xs = np.linspace(x0, x1, max(2, int(round(x1 - x0)) + 1))
        ys = np.linspace(y0, y1, max(2, int(round(y1 - y0)) + 1))
        gx, gy = np.meshgrid(xs, ys)
        xy = np.column_stack([gx.ravel(), gy.ravel()])
        verts = np.column_stack([xy, zfn(xy)])
        nx = len(xs)
        i, j = np.meshgrid(np.arange(len(ys) - 1), np.arange(nx - 1), indexing="ij")
        a = (i * nx + j).ravel()
        faces = np.concatenate([np.stack([a, a + 1, a + nx + 1], 1), np.stack([a, a + nx + 1, a + nx], 1)])
        tm = trimesh.Trimesh(vertices=verts, faces=faces, process=False)
        tm.visual.face_colors = np.tile(np.array([70, 70, 75, 255], np.uint8), (len(faces), 1))
        scene.add_geometry(tm, node_name="ground", geom_name="ground")
    return scene


def export_glb(frame: MapFrame, path, **kwargs) -> Path:
    """Write :func:`build_scene` of ``frame`` as a binary glTF (``.glb``), Y-up.

    Args:
        frame: the frame.
        path: output ``.glb`` path (folders are created).
        **kwargs: forwarded to :func:`build_scene` (``classes``, ``canvas``, ``ground``, ...).

    Returns:
        The written path.

    Example:
        >>> import tempfile, os, trimesh
        >>> from geomap.data import MapElement
        >>> p = export_glb(MapFrame(gt=[MapElement(0, [[0, 0], [0, 9]])]), os.path.join(tempfile.mkdtemp(), "f.glb"))
        >>> sorted(trimesh.load(p).geometry)
        ['000_divider', 'ground']
    """
    scene = build_scene(frame, **kwargs)
    scene.apply_transform(Y_UP)
    from geomap._io import write_bytes

    return write_bytes(scene.export(file_type="glb"), path)  # atomic
