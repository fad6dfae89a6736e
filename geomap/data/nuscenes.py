"""nuScenes map expansion -> vectorized ground truth (MapTR's nuScenes extraction).

The map expansion JSON (``maps/expansion/<location>.json``, v1.3) is read directly: the
geometry tables ``node`` (``token, x, y``), ``line`` (``node_tokens``) and ``polygon``
(``exterior_node_tokens``, ``holes[].node_tokens``), and the layer tables that point into
them (``road_divider``/``lane_divider``: ``line_token``; ``road_segment``, ``lane``,
``ped_crossing``, ``walkway``, ``stop_line``, ``carpark_area``: ``polygon_token``;
``drivable_area``: ``polygon_tokens``). nuscenes-devkit is NOT required; a devkit
``NuScenesMap`` object can be passed instead of a path (its tables have the same layout).

MapTR's classes (by name in the class table):

- ``divider`` = ``road_divider`` + ``lane_divider`` lines, clipped to the range, every part
  its own element (MapTR does not merge nuScenes dividers);
- ``ped_crossing`` = ``ped_crossing`` polygons, united (``unary_union``), clipped, exteriors
  kept as closed clockwise rings;
- ``boundary`` = outlines (exterior and interior rings) of the union of ``road_segment`` and
  ``lane`` polygons, clipped;
- extended classes named after a polygon layer (``stop_line``, ``carpark_area``,
  ``walkway``, ``road_block``, ``drivable_area``): clipped polygons (polygon geometry) or
  their outlines (line geometry);
- ``intersection``: the ``road_segment`` polygons flagged ``is_intersection``, united and
  clipped (nuScenes Map (extended), :meth:`geomap.classes.ClassTable.nuscenes_extended`).

Poses: like MapTR (``patch_angle = quaternion_yaw``) only the ego's position and yaw are used;
the origin is the given pose (MapTR uses the lidar's; pass the lidar pose for that), x right,
y forward.

>>> from pathlib import Path
>>> fixture = Path(__file__).resolve().parents[2] / "tests" / "data" / "fixtures" / "nuscenes_map_expansion.json"
>>> m = load_nuscenes_map(fixture)  # doctest: +SKIP
>>> f = nuscenes_frame(m, {"translation": [50, 0, 0], "rotation": [1, 0, 0, 0]})  # doctest: +SKIP
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from shapely.geometry import Polygon

from .._io import read_json
from ..classes import DEFAULT_CLASSES, ClassTable
from ..render.canvas import Canvas
from .elements import MapFrame
from .geometry import _check_pose, area_boundaries, city_to_bev, clip_lines, clip_polygons

__all__ = ["NuScenesMapData", "load_nuscenes_map", "nuscenes_frame", "nuscenes_frames", "pose_from_record"]

POLYGON_LAYERS = ("road_segment", "lane", "ped_crossing", "walkway", "stop_line", "carpark_area", "road_block",
                  "drivable_area")
LINE_LAYERS = ("road_divider", "lane_divider")
UNITED_LAYERS = ("intersection",)
"""Extended polygon classes whose touching pieces are united into one element (an
intersection digitized as several flagged road segments is one intersection)."""


@dataclass
class NuScenesMapData:
    """Geometry of one map location, by layer: ``lines[layer]`` lists of ``(P, 2)`` arrays and
    ``polygons[layer]`` lists of shapely polygons (with holes), in map coordinates (metres)."""

    name: str
    lines: dict = field(default_factory=dict)
    polygons: dict = field(default_factory=dict)


def _table(data, key, where):
    tab = data.get(key, []) if isinstance(data, dict) else getattr(data, key, [])
    if not isinstance(tab, list):
        raise ValueError(f"{where}: table {key!r} must be a list, got {type(tab).__name__}")
    return tab


def load_nuscenes_map(source) -> NuScenesMapData:
    """Read a nuScenes map expansion JSON (a path) or a nuscenes-devkit ``NuScenesMap``.

    Args:
        source: path of ``<location>.json``, or a devkit ``NuScenesMap``.

    Returns:
        :class:`NuScenesMapData`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: invalid JSON, a missing table or a dangling token (named in the message).
    """
    if isinstance(source, (str, Path)):
        path = Path(source)
        data = read_json(path, "nuScenes map expansion JSON")
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a JSON object with the map expansion tables")
        where, name = str(path), path.stem
    else:  # a devkit NuScenesMap
        data, where, name = source, f"NuScenesMap({getattr(source, 'map_name', '?')})", getattr(source, "map_name", "?")
    for key in ("node", "line", "polygon"):
        if (isinstance(data, dict) and key not in data) or (not isinstance(data, dict) and not hasattr(data, key)):
            raise ValueError(f"{where}: missing table {key!r}")
    try:
        return _parse_tables(data, where, name)
    except KeyError as e:
        raise ValueError(f"{where}: a record misses field {e}") from None
    except (TypeError, AttributeError) as e:
        raise ValueError(f"{where}: a malformed record ({e})") from None


def _parse_tables(data, where: str, name: str) -> NuScenesMapData:
    nodes = {}
    for n in _table(data, "node", where):
        try:
            xy = (float(n["x"]), float(n["y"]))
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{where}: malformed node record {n!r}") from None
        if isinstance(n["x"], (bool, str)) or isinstance(n["y"], (bool, str)) or not all(map(math.isfinite, xy)):
            raise ValueError(f"{where}: node {n['token']!r}, fields 'x', 'y': expected finite numbers, got "
                             f"{n['x']!r}, {n['y']!r}")
        nodes[n["token"]] = xy

    def pts(tokens, what):
        try:
            return np.array([nodes[t] for t in tokens], dtype=np.float64).reshape(-1, 2)
        except KeyError as e:
            raise ValueError(f"{where}: {what} refers to unknown node token {e}") from None

    lines = {ln["token"]: ln for ln in _table(data, "line", where)}
    polys = {pg["token"]: pg for pg in _table(data, "polygon", where)}

    def line(token, what):
        if token not in lines:
            raise ValueError(f"{where}: {what} refers to unknown line token {token!r}")
        return pts(lines[token]["node_tokens"], f"line {token}")

    def polygon(token, what):
        if token not in polys:
            raise ValueError(f"{where}: {what} refers to unknown polygon token {token!r}")
        pg = polys[token]
        ext = pts(pg["exterior_node_tokens"], f"polygon {token}")
        holes = [pts(h["node_tokens"], f"polygon {token} hole") for h in pg.get("holes", [])]
        holes = [h for h in holes if h.shape[0] >= 3]
        return Polygon(ext, holes) if ext.shape[0] >= 3 else None

    out = NuScenesMapData(name)
    for layer in LINE_LAYERS:
        out.lines[layer] = []
        for rec in _table(data, layer, where):
            arr = line(rec.get("line_token"), f"{layer} {rec.get('token')}")
            if arr.shape[0] >= 2:
                out.lines[layer].append(arr)
    for layer in POLYGON_LAYERS:
        out.polygons[layer] = []
        for rec in _table(data, layer, where):
            toks = rec["polygon_tokens"] if "polygon_tokens" in rec else [rec.get("polygon_token")]
            for tok in toks:
                pg = polygon(tok, f"{layer} {rec.get('token')}")
                if pg is not None:
                    out.polygons[layer].append(pg)
                    if layer == "road_segment" and rec.get("is_intersection"):
                        out.polygons.setdefault("intersection", []).append(pg)
    out.polygons.setdefault("intersection", [])
    return out


def pose_from_record(record) -> np.ndarray:
    """A level 4 x 4 map <- ego pose from a 4 x 4 matrix or a nuScenes ``ego_pose`` record
    (``translation [x, y, z]``, ``rotation [w, x, y, z]``); only position and yaw are kept.

    Example:
        >>> pose_from_record({"translation": [1, 2, 0], "rotation": [0.0, 0.0, 0.0, 1.0]}).round(6)[:2].tolist()
        [[-1.0, -0.0, 0.0, 1.0], [0.0, -1.0, 0.0, 2.0]]
    """
    if isinstance(record, dict):
        if "ego_pose" in record:
            return pose_from_record(record["ego_pose"])
        try:
            t = _reals(record["translation"], 3, "translation")
            w, x, y, z = _reals(record["rotation"], 4, "rotation")
        except KeyError as e:
            raise ValueError(f"pose: missing field {e} (expected {{'translation': [x, y, z], "
                             f"'rotation': [w, x, y, z]}} or a 4 x 4 matrix)") from None
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not norm > 1e-9:
            raise ValueError(f"pose, field 'rotation': a zero quaternion {[w, x, y, z]} is no rotation")
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        # quaternion_yaw: the x axis rotated by q, projected on the ground plane
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    else:
        m = _check_pose(record, "pose")
        t = m[:3, 3]
        yaw = math.atan2(m[1, 0], m[0, 0])
    pose = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:3, 3] = t
    return pose


def _reals(value, n: int, field: str) -> np.ndarray:
    """``n`` finite real numbers, or ValueError naming the field."""
    if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__len__") or len(value) != n or \
            any(isinstance(v, (bool, str)) or not isinstance(v, (int, float, np.integer, np.floating)) for v in value):
        raise ValueError(f"pose, field {field!r}: expected {n} numbers, got {value!r}")
    arr = np.asarray(value, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"pose, field {field!r}: expected finite numbers, got {value!r}")
    return arr


def _move(poly: Polygon, pose) -> Polygon:
    ext = city_to_bev(np.asarray(poly.exterior.coords), pose)
    holes = [city_to_bev(np.asarray(r.coords), pose) for r in poly.interiors]
    return Polygon(ext, holes)


def nuscenes_frame(nmap, pose, *, sample_token: str | None = None, canvas: Canvas = Canvas(),
                   classes: ClassTable = DEFAULT_CLASSES) -> MapFrame:
    """The ground truth of one pose on a nuScenes map (MapTR's extraction; see module doc).

    Args:
        nmap: :class:`NuScenesMapData` (or anything :func:`load_nuscenes_map` accepts).
        pose: a 4 x 4 map <- ego matrix or an ``ego_pose`` record (see :func:`pose_from_record`).
        sample_token: the frame's token.
        canvas: BEV range.
        classes: class table.

    Returns:
        :class:`MapFrame` with ``ego_pose`` the level pose used.
    """
    if not isinstance(nmap, NuScenesMapData):
        nmap = load_nuscenes_map(nmap)
    pose = pose_from_record(pose)
    radius = math.hypot(max(map(abs, canvas.x_range)), max(map(abs, canvas.y_range))) + 1.0
    cx, cy = pose[0, 3], pose[1, 3]

    def near_lines(items):
        return [city_to_bev(a, pose) for a in items
                if np.hypot(np.clip(cx, a[:, 0].min(), a[:, 0].max()) - cx,
                            np.clip(cy, a[:, 1].min(), a[:, 1].max()) - cy) <= radius]

    def near_polys(items):
        out = []
        for p in items:
            x0, y0, x1, y1 = p.bounds
            if math.hypot(min(max(cx, x0), x1) - cx, min(max(cy, y0), y1) - cy) <= radius:
                out.append(_move(p, pose))
        return out

    names = set(classes.names)
    gt = []
    from .elements import MapElement
    if "divider" in names:
        cid = classes.id_of("divider")
        div = near_lines(nmap.lines.get("road_divider", []) + nmap.lines.get("lane_divider", []))
        gt += [MapElement(cid, p) for p in clip_lines(div, canvas, merge=False)]
    if "ped_crossing" in names:
        cid = classes.id_of("ped_crossing")
        gt += [MapElement(cid, p) for p in clip_polygons(near_polys(nmap.polygons.get("ped_crossing", [])), canvas,
                                                         union=True)]
    if "boundary" in names:
        cid = classes.id_of("boundary")
        areas = near_polys(nmap.polygons.get("road_segment", []) + nmap.polygons.get("lane", []))
        gt += [MapElement(cid, p) for p in area_boundaries(areas, canvas)]
    for info in classes:
        if info.name in ("divider", "ped_crossing", "boundary") or info.name not in nmap.polygons:
            continue
        polys = near_polys(nmap.polygons[info.name])
        if info.geometry == "polygon":
            gt += [MapElement(info.id, p) for p in clip_polygons(polys, canvas, union=info.name in UNITED_LAYERS)]
        else:
            gt += [MapElement(info.id, p) for p in area_boundaries(polys, canvas)]
    return MapFrame(gt=gt, sample_token=sample_token, ego_pose=pose, meta={"location": nmap.name})


def nuscenes_frames(nmap, poses: Sequence, *, canvas: Canvas = Canvas(), classes: ClassTable = DEFAULT_CLASSES,
                    progress: bool = False, where: str = "poses") -> list[MapFrame]:
    """Frames for a list of poses: 4 x 4 matrices or records ``{"token", "translation", "rotation"}``
    (or ``{"token", "ego_pose": 4 x 4}``); tokens default to ``"<location>_<k>"``.

    A malformed pose (a NaN translation, a zero quaternion, a missing field) raises
    ``ValueError`` naming ``where``, the record's index and token.

    Example:
        >>> import numpy as np
        >>> m = NuScenesMapData("toy", lines={"road_divider": [np.array([[0.0, -100.0], [0.0, 100.0]])]})
        >>> f = nuscenes_frames(m, [np.eye(4)])[0]  # ego at the origin facing +x: the divider is lateral
        >>> f.sample_token, f.gt[0].points.tolist()
        ('toy_0', [[15.0, 0.0], [-15.0, 0.0]])
    """
    if not isinstance(nmap, NuScenesMapData):
        nmap = load_nuscenes_map(nmap)
    it = list(enumerate(poses))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=f"nuscenes {nmap.name}", unit="frame")
    out = []
    for k, rec in it:
        tok = rec.get("token", rec.get("sample_token")) if isinstance(rec, dict) else None
        name = f"{where}[{k}]" + (f" ({tok})" if tok is not None else "")
        if tok is not None and not isinstance(tok, str):
            raise ValueError(f"{name}, field 'token': expected a string, got {type(tok).__name__}")
        try:
            pose = pose_from_record(rec)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{name}: {e}") from None
        out.append(nuscenes_frame(nmap, pose, sample_token=tok if tok is not None else f"{nmap.name}_{k}",
                                  canvas=canvas, classes=classes))
    return out
