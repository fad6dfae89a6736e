"""Argoverse 2: map archives and ego poses -> vectorized ground truth (MapTR's AV2 classes).

A *log folder* is either

- a sensor-dataset log: ``map/log_map_archive_*.json``, ``city_SE3_egovehicle.feather``
  (``timestamp_ns, qw qx qy qz, tx_m ty_m tz_m``: city <- ego) and ``calibration/``
  (``intrinsics.feather``, ``egovehicle_SE3_sensor.feather``; optional), or
- a motion-forecasting scenario: ``log_map_archive_*.json`` and ``scenario_*.parquet``
  (the ego track ``"AV"`` at 10 Hz: ``position_x/y``, ``heading``; its pose is level, z = 0).

Classes (MapTR's Argoverse 2 setting, by name in the class table):

- ``divider``: lane boundaries whose mark type is not ``NONE`` (nor ``UNKNOWN``); a boundary
  shared by two neighbouring lanes (the same polyline, in either direction) appears once,
  and so does one painted line digitized twice (StreamMapNet's ``remove_repeated_lines``
  rule: 0.3 m bands overlapping by more than 0.2 x the shorter length); consecutive
  boundaries are merged (``linemerge``) after clipping.
- ``ped_crossing``: the polygon ``edge1[0], edge1[-1], edge2[-1], edge2[0]`` (av2's
  ``PedestrianCrossing.polygon``; when the edges run in opposite directions that order would
  self-intersect and ``edge2`` is reversed), clipped, kept closed.
- ``boundary``: exterior and interior rings of the union of the drivable areas, clipped.

Geometry is moved to the ego frame with the full SE(3) pose (3-D points, as MapTR's
``ego_SE3_city.transform_point_cloud``) and then to geomap's BEV frame
(``x = -y_ego``, ``y = x_ego``) before clipping.

>>> from pathlib import Path
>>> root = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "av2"
>>> log = load_av2_log(root / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede")  # doctest: +SKIP
>>> frames = av2_frames(log, rate=2.0, virtual=10)  # doctest: +SKIP
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon

from .._io import read_json
from ..classes import DEFAULT_CLASSES, ClassTable
from ..render.canvas import Canvas
from .elements import MapFrame
from .geometry import _check_pose, city_to_bev, extract_local_map

__all__ = ["Av2Map", "Av2Poses", "Av2Log", "load_av2_map", "load_av2_log", "av2_frame", "av2_frames",
           "virtual_poses", "av2_virtual_frame", "quat_to_matrix"]

_NO_MARK = ("NONE", "UNKNOWN")
_DRIVING_LANES = ("VEHICLE", "BUS")


def quat_to_matrix(qw, qx, qy, qz) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` from unit quaternions (scalar first, as Argoverse 2).

    Example:
        >>> quat_to_matrix(math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)).round(6).tolist()
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    """
    q = np.stack(np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (qw, qx, qy, qz))), axis=-1)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def _xyz(points, where) -> np.ndarray:
    try:
        arr = np.array([[p["x"], p["y"], p.get("z", 0.0)] for p in points], dtype=np.float64)
    except (TypeError, KeyError, AttributeError) as e:
        raise ValueError(f"{where}: expected a list of {{x, y, z}} points ({e})") from None
    if arr.ndim != 2 or arr.shape[0] < 2 or not np.isfinite(arr).all():
        raise ValueError(f"{where}: expected at least 2 finite {{x, y, z}} points, got {len(points)}")
    return arr


def _resample_xyz(xyz: np.ndarray, n: int) -> np.ndarray:
    """(P, 3) -> (n, 3) equally spaced by planar arc length, z interpolated along."""
    seg = np.hypot(*np.diff(xyz[:, :2], axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] <= 0:
        return np.repeat(xyz[:1], n, axis=0)
    keep = np.concatenate([[True], seg > 0])
    t = np.linspace(0.0, cum[-1], n)
    return np.stack([np.interp(t, cum[keep], xyz[keep, c]) for c in range(3)], axis=1)


def _key(xyz: np.ndarray) -> bytes:
    return np.round(xyz[:, :2] * 1000.0).astype(np.int64).tobytes()


def _drop_near_duplicates(dividers, marks, buffer: float = 0.3, ratio: float = 0.2):
    """Second de-duplication pass (StreamMapNet's ``remove_repeated_lines`` rule): a divider
    whose ``buffer``-m band overlaps a kept divider's band by more than ``ratio`` x the shorter
    length is the same painted line stored twice (e.g. the shared centre line of two opposite
    lanes digitized separately) and is dropped; the first one is kept."""
    from shapely import STRtree
    from shapely.geometry import LineString

    if len(dividers) < 2:
        return dividers, marks
    lines = [LineString(d[:, :2]) for d in dividers]
    bands = [ln.buffer(buffer) for ln in lines]
    tree = STRtree(bands)
    keep = np.ones(len(lines), dtype=bool)
    for i in range(len(lines)):
        for j in sorted(int(j) for j in tree.query(bands[i])):
            if j >= i or not keep[j]:
                continue
            if bands[i].intersection(bands[j]).area > ratio * min(lines[i].length, lines[j].length):
                keep[i] = False
                break
    return [d for d, k in zip(dividers, keep) if k], [m for m, k in zip(marks, keep) if k]


@dataclass
class Av2Map:
    """One map archive in city coordinates, pre-processed for MapTR's classes.

    Attributes:
        path: the JSON file.
        dividers: ``(P, 3)`` lane boundaries with a mark, each shared boundary once.
        divider_marks: the mark type of each divider.
        crossings: ``(5, 3)`` closed crossing polygons.
        areas: ``(P, 3)`` drivable-area rings.
        centerlines: ``(P, 3)`` centre lines of driving lanes (vehicle, bus), in travel direction.
        num_lane_segments: lane segments in the archive.
    """

    path: Path
    dividers: list = field(default_factory=list)
    divider_marks: list = field(default_factory=list)
    crossings: list = field(default_factory=list)
    areas: list = field(default_factory=list)
    centerlines: list = field(default_factory=list)
    num_lane_segments: int = 0

    def __post_init__(self):
        def boxes(items):
            if not items:
                return np.zeros((0, 4))
            return np.array([[a[:, 0].min(), a[:, 1].min(), a[:, 0].max(), a[:, 1].max()] for a in items])

        self._boxes = {k: boxes(getattr(self, k)) for k in ("dividers", "crossings", "areas")}

    def nearby(self, kind: str, xy: np.ndarray, radius: float) -> list[int]:
        """Indices of ``kind`` items whose bounding box comes within ``radius`` of ``xy``."""
        b = self._boxes[kind]
        if not len(b):
            return []
        dx = np.maximum(np.maximum(b[:, 0] - xy[0], xy[0] - b[:, 2]), 0.0)
        dy = np.maximum(np.maximum(b[:, 1] - xy[1], xy[1] - b[:, 3]), 0.0)
        return np.nonzero(dx * dx + dy * dy <= radius * radius)[0].tolist()


def load_av2_map(path) -> Av2Map:
    """Read an Argoverse 2 map archive JSON (``lane_segments``, ``pedestrian_crossings``, ``drivable_areas``).

    Args:
        path: the ``log_map_archive_*.json`` file.

    Returns:
        :class:`Av2Map`.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: the file is not valid JSON or lacks a key (the message names file and key).
    """
    path = Path(path)
    data = read_json(path, "Argoverse 2 map archive")
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object with lane_segments, pedestrian_crossings, drivable_areas")
    for key in ("lane_segments", "pedestrian_crossings", "drivable_areas"):
        if key not in data or not isinstance(data[key], dict):
            raise ValueError(f"{path}: missing or malformed key {key!r} (expected an object of id -> item)")
    dividers, marks, seen = [], [], set()
    centerlines = []
    for sid, seg in data["lane_segments"].items():
        where = f"{path}: lane_segments[{sid}]"
        try:
            left = _xyz(seg["left_lane_boundary"], where + ".left_lane_boundary")
            right = _xyz(seg["right_lane_boundary"], where + ".right_lane_boundary")
            lmark, rmark = str(seg["left_lane_mark_type"]), str(seg["right_lane_mark_type"])
        except KeyError as e:
            raise ValueError(f"{where}: missing key {e}") from None
        except (TypeError, AttributeError):
            raise ValueError(f"{where}: expected an object, got {type(seg).__name__} {seg!r:.60}") from None
        for line, mark in ((left, lmark), (right, rmark)):
            if mark in _NO_MARK:
                continue
            k, kr = _key(line), _key(line[::-1])
            if k in seen or kr in seen:  # shared by two neighbouring lanes (in either direction)
                continue
            seen.add(k)
            dividers.append(line)
            marks.append(mark)
        if str(seg.get("lane_type", "VEHICLE")) in _DRIVING_LANES:
            n = max(left.shape[0], right.shape[0], 2)
            # av2's centre line: both boundaries resampled to n points by arc length, averaged
            centerlines.append((_resample_xyz(left, n) + _resample_xyz(right, n)) / 2.0)
    dividers, marks = _drop_near_duplicates(dividers, marks)
    crossings = []
    for cid, pc in data["pedestrian_crossings"].items():
        where = f"{path}: pedestrian_crossings[{cid}]"
        try:
            e1, e2 = _xyz(pc["edge1"], where + ".edge1"), _xyz(pc["edge2"], where + ".edge2")
        except KeyError as e:
            raise ValueError(f"{where}: missing key {e}") from None
        except (TypeError, AttributeError):
            raise ValueError(f"{where}: expected an object, got {type(pc).__name__} {pc!r:.60}") from None
        ring = np.array([e1[0], e1[-1], e2[-1], e2[0], e1[0]])
        if not Polygon(ring[:, :2]).is_valid:  # edges in opposite directions: a bow tie
            ring = np.array([e1[0], e1[-1], e2[0], e2[-1], e1[0]])
        crossings.append(ring)
    areas = []
    for aid, da in data["drivable_areas"].items():
        where = f"{path}: drivable_areas[{aid}]"
        try:
            ring = _xyz(da["area_boundary"], where + ".area_boundary")
        except KeyError as e:
            raise ValueError(f"{where}: missing key {e}") from None
        except (TypeError, AttributeError):
            raise ValueError(f"{where}: expected an object, got {type(da).__name__} {da!r:.60}") from None
        if ring.shape[0] >= 3:
            areas.append(ring)
    return Av2Map(path, dividers, marks, crossings, areas, centerlines, len(data["lane_segments"]))


@dataclass
class Av2Poses:
    """Ego poses of a log: ``timestamps`` ``(T,)`` int64 ns and ``matrices`` ``(T, 4, 4)`` city <- ego."""

    timestamps: np.ndarray
    matrices: np.ndarray

    def __len__(self):
        return len(self.timestamps)


@dataclass
class Av2Log:
    """A loaded log folder: ``log_id``, ``map`` (:class:`Av2Map`), ``poses`` (:class:`Av2Poses`),
    ``calibration_dir`` (``None`` when absent) and ``root``."""

    log_id: str
    map: Av2Map
    poses: Av2Poses
    root: Path
    calibration_dir: Path | None = None
    kind: str = "sensor"


def _read_table(path: Path, names, numeric=()):
    """The columns ``names`` of a feather/parquet file (:func:`geomap._io.read_table`: every error
    names the file and the column)."""
    from .._io import read_table

    t = read_table(path, names, numeric=numeric)
    return [t[n] for n in names]


def _check_quaternions(q: np.ndarray, ts, path) -> None:
    """Unit-length quaternions ``(N, 4)``: a zero or far-from-unit one names its row and timestamp."""
    norm = np.linalg.norm(q, axis=-1)
    bad = np.flatnonzero(~(np.abs(norm - 1.0) < 0.1))
    if len(bad):
        i = int(bad[0])
        raise ValueError(f"{path}, row {i} (timestamp_ns {int(ts[i])}): expected a unit quaternion (qw, qx, qy, qz), "
                         f"got {q[i].tolist()} (norm {norm[i]:.3g})")


def _check_timestamps(ts, path, name) -> None:
    """Integer nanoseconds, unique, spanning at most a day (one log)."""
    if ts.dtype.kind not in "iu":
        raise ValueError(f"{path}, column {name!r}: expected integer nanoseconds, got {ts.dtype}")
    if len(np.unique(ts)) != len(ts):
        raise ValueError(f"{path}, column {name!r}: duplicate timestamps")
    span = (int(ts.max()) - int(ts.min())) / 1e9
    if span > 86400:
        raise ValueError(f"{path}, column {name!r}: the timestamps span {span:.3g} s (one log is under a day)")


def _sensor_poses(path: Path) -> Av2Poses:
    names = ["timestamp_ns", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m"]
    ts, qw, qx, qy, qz, tx, ty, tz = cols = _read_table(path, names)
    if len(ts) == 0:
        raise ValueError(f"{path}: no poses")
    _check_timestamps(ts, path, "timestamp_ns")
    for name, c in zip(names[1:], cols[1:]):
        if c.dtype.kind not in "iuf":
            raise ValueError(f"{path}, column {name!r}: expected numbers, got {c.dtype}")
        bad = np.flatnonzero(~np.isfinite(c))
        if len(bad):
            raise ValueError(f"{path}, row {bad[0]} (timestamp_ns {int(ts[bad[0]])}), column {name!r}: expected a "
                             f"finite ego pose value, got {c[bad[0]]}")
    _check_quaternions(np.stack([qw, qx, qy, qz], axis=1).astype(np.float64), ts, path)
    m = np.tile(np.eye(4), (len(ts), 1, 1))
    m[:, :3, :3] = quat_to_matrix(qw, qx, qy, qz)
    m[:, :3, 3] = np.stack([tx, ty, tz], axis=1)
    order = np.argsort(ts, kind="stable")
    return Av2Poses(ts.astype(np.int64)[order], m[order])


def _scenario_poses(path: Path) -> Av2Poses:
    track, step, x, y, heading, start = _read_table(
        path, ["track_id", "timestep", "position_x", "position_y", "heading", "start_timestamp"],
        numeric=["timestep", "position_x", "position_y", "heading", "start_timestamp"])
    sel = np.asarray([str(v) == "AV" for v in track])
    if not sel.any():
        raise ValueError(f"{path}: no ego track (track_id 'AV')")
    order = np.argsort(step[sel], kind="stable")
    step, x, y, h = step[sel][order], x[sel][order], y[sel][order], heading[sel][order]
    ts = (np.int64(round(float(start[0]))) + step.astype(np.int64) * 100_000_000).astype(np.int64)  # 10 Hz
    m = np.tile(np.eye(4), (len(ts), 1, 1))
    c, s = np.cos(h), np.sin(h)
    m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = c, -s, s, c
    m[:, 0, 3], m[:, 1, 3] = x, y
    return Av2Poses(ts, m)


def load_av2_log(log_dir, *, require_calibration: bool = False) -> Av2Log:
    """Read an Argoverse 2 log folder (sensor log or forecasting scenario; see module doc).

    Args:
        log_dir: the folder.
        require_calibration: raise when a sensor log has no ``calibration/`` files.

    Returns:
        :class:`Av2Log`.

    Raises:
        FileNotFoundError: the folder, its map archive or its pose file is missing (the
            message names what was looked for).
        ValueError: a file is corrupt (the message names the file).
    """
    root = Path(log_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"Argoverse 2 log folder not found: {root}")
    maps = sorted((root / "map").glob("log_map_archive_*.json")) + sorted(root.glob("log_map_archive_*.json"))
    if not maps:
        raise FileNotFoundError(f"{root}: no map archive (expected map/log_map_archive_*.json or "
                                f"log_map_archive_*.json)")
    pose_file = root / "city_SE3_egovehicle.feather"
    scenarios = sorted(root.glob("scenario_*.parquet"))
    if pose_file.is_file():
        poses, kind = _sensor_poses(pose_file), "sensor"
    elif scenarios:
        poses, kind = _scenario_poses(scenarios[0]), "forecasting"
    else:
        raise FileNotFoundError(f"{root}: no ego poses (expected city_SE3_egovehicle.feather or scenario_*.parquet)")
    calib = root / "calibration"
    if kind == "sensor":
        needed = [calib / "intrinsics.feather", calib / "egovehicle_SE3_sensor.feather"]
        missing = [str(p) for p in needed if not p.is_file()]
        if missing and require_calibration:
            raise FileNotFoundError(f"{root}: missing calibration file(s) {missing}")
        calib_dir = None if missing else calib
    else:
        calib_dir = None
    return Av2Log(root.name, load_av2_map(maps[0]), poses, root, calib_dir, kind)


def _as_log(log) -> Av2Log:
    return log if isinstance(log, Av2Log) else load_av2_log(log)


def av2_frame(log, city_from_ego, *, sample_token: str | None = None, canvas: Canvas = Canvas(),
              classes: ClassTable = DEFAULT_CLASSES) -> MapFrame:
    """The ground truth of one ego pose on a log's map.

    Args:
        log: an :class:`Av2Log` or a log folder.
        city_from_ego: ``(4, 4)`` city <- ego pose (Argoverse 2 ego axes: x forward, y left).
        sample_token: the frame's token.
        canvas: the BEV range.
        classes: class table.

    Returns:
        :class:`MapFrame` with ``ego_pose = city_from_ego``.
    """
    log = _as_log(log)
    pose = _check_pose(city_from_ego)
    m = log.map
    xy = pose[:2, 3]
    radius = math.hypot(max(map(abs, canvas.x_range)), max(map(abs, canvas.y_range))) + 1.0
    div = [city_to_bev(m.dividers[i], pose) for i in m.nearby("dividers", xy, radius)]
    cross = [city_to_bev(m.crossings[i], pose) for i in m.nearby("crossings", xy, radius)]
    areas = [city_to_bev(m.areas[i], pose) for i in m.nearby("areas", xy, radius)]
    gt = extract_local_map(dividers=div, crossings=cross, areas=areas, canvas=canvas, classes=classes)
    return MapFrame(gt=gt, sample_token=sample_token, ego_pose=pose, meta={"log_id": log.log_id})


def _level_pose(p3: np.ndarray, yaw: float) -> np.ndarray:
    pose = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:3, 3] = p3
    return pose


def _sample_lane_pose(m: Av2Map, rng, lengths) -> np.ndarray:
    k = int(rng.choice(len(m.centerlines), p=lengths / lengths.sum()))
    cl = m.centerlines[k]
    seg = np.hypot(*np.diff(cl[:, :2], axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = float(rng.uniform(0.0, cum[-1]))
    j = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    while seg[j] <= 0 and j > 0:
        j -= 1
    u = (s - cum[j]) / seg[j] if seg[j] > 0 else 0.0
    p = cl[j] + u * (cl[j + 1] - cl[j])
    d = cl[j + 1, :2] - cl[j, :2]
    return _level_pose(p, math.atan2(d[1], d[0]))


def virtual_poses(log, n: int, *, seed: int = 0, min_distance: float = 2.0, min_angle_deg: float = 10.0,
                  max_tries: int = 100) -> list[np.ndarray]:
    """Distinct virtual ego poses along the map's driving lanes, deterministic by ``seed``.

    A pose is a uniformly random point along the centre line of a lane segment (segments
    drawn proportionally to their length), heading along the lane's travel direction, level
    (no roll or pitch) at the lane's height. A pose closer than ``min_distance`` metres AND
    ``min_angle_deg`` degrees to an earlier one is redrawn, so every pose is distinct; when
    ``max_tries`` draws fail (the map is full at that spacing, e.g. thousands of poses on one
    small map) the spacing is halved for the remaining poses.

    Args:
        log: an :class:`Av2Log` or a log folder.
        n: number of poses.
        seed: random seed.
        min_distance: metres.
        min_angle_deg: degrees.
        max_tries: redraws per pose before the spacing is halved.

    Returns:
        list of ``n`` ``(4, 4)`` city <- ego matrices.
    """
    log = _as_log(log)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise ValueError(f"n: expected a non-negative int, got {n!r}")
    m = log.map
    if n and not m.centerlines:
        raise ValueError(f"{m.path}: no driving lane in lane_segments to place virtual poses on")
    lengths = np.array([np.hypot(*np.diff(c[:, :2], axis=0).T).sum() for c in m.centerlines]) if m.centerlines \
        else np.zeros(0)
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    xy = np.zeros((max(int(n), 1), 2))
    yaw = np.zeros(max(int(n), 1))
    dist = float(min_distance)
    for k in range(int(n)):
        placed = False
        while not placed:
            for _try in range(max_tries):
                pose = _sample_lane_pose(m, rng, lengths)
                a = math.atan2(pose[1, 0], pose[0, 0])
                near = np.hypot(*(xy[:k] - pose[:2, 3]).T) < dist
                dyaw = np.abs(np.degrees((yaw[:k][near] - a + math.pi) % (2 * math.pi) - math.pi))
                if not (dyaw < min_angle_deg).any():
                    out.append(pose)
                    xy[k], yaw[k] = pose[:2, 3], a
                    placed = True
                    break
            if not placed:  # the map is full at this spacing: halve it
                dist /= 2.0
                if dist < 0.01:
                    raise ValueError(f"n: could not place {n} distinct virtual poses on {m.path}")
    return out


def av2_virtual_frame(log, seed: int, *, canvas: Canvas = Canvas(), classes: ClassTable = DEFAULT_CLASSES) -> MapFrame:
    """One frame of real map geometry at a virtual pose drawn from ``seed`` (token
    ``<log_id>_virtual_<seed>``); used by :class:`~geomap.data.SyntheticWorld` with ``real_maps``."""
    log = _as_log(log)
    (pose,) = virtual_poses(log, 1, seed=seed)
    f = av2_frame(log, pose, sample_token=f"{log.log_id}_virtual_{seed}", canvas=canvas, classes=classes)
    f.meta["layout"] = "av2"
    return f


def logged_indices(timestamps: np.ndarray, rate: float) -> np.ndarray:
    """Indices of the poses nearest to ``t0, t0 + 1/rate, ...`` (unique, increasing).

    Example:
        >>> logged_indices(np.arange(0, 2_000_000_000, 100_000_000), 2.0).tolist()
        [0, 5, 10, 15]
    """
    ts = np.asarray(timestamps, dtype=np.int64)
    if not ts.size:
        return np.zeros(0, dtype=np.int64)
    step = 1e9 / rate
    count = int((ts[-1] - ts[0]) // step) + 1
    if count > 100 * len(ts) + 1000:  # more targets than poses to take them from: bounded work
        raise ValueError(f"rate: {rate} Hz over {(ts[-1] - ts[0]) / 1e9:.3g} s of {len(ts)} poses asks for {count} "
                         f"frames")
    targets = ts[0] + np.arange(0, count) * step
    idx = np.clip(np.searchsorted(ts, targets), 0, len(ts) - 1)
    prev = np.clip(idx - 1, 0, len(ts) - 1)
    idx = np.where(np.abs(ts[prev] - targets) <= np.abs(ts[idx] - targets), prev, idx)
    return np.unique(idx)


def av2_frames(log_dir, *, rate: float = 2.0, virtual: int = 0, seed: int = 0, canvas: Canvas = Canvas(),
               classes: ClassTable = DEFAULT_CLASSES, progress: bool = False) -> list[MapFrame]:
    """Frames of a log: along the logged trajectory at ``rate`` Hz, then ``virtual`` virtual poses.

    Args:
        log_dir: a log folder or an :class:`Av2Log`.
        rate: frames per second along the trajectory (``0`` for none); each frame takes the
            pose nearest to ``t0 + k / rate``.
        virtual: number of extra frames at virtual poses along the lanes (:func:`virtual_poses`).
        seed: seed of the virtual poses.
        canvas: BEV range.
        classes: class table.
        progress: show a tqdm bar.

    Returns:
        list of :class:`MapFrame`; tokens ``<log_id>_<timestamp_ns>`` for logged frames and
        ``<log_id>_virtual_<seed>_<k>`` for virtual ones; ``ego_pose`` is city <- ego.
    """
    log = _as_log(log_dir)
    try:
        rate = float(rate)
    except (TypeError, ValueError):
        raise TypeError(f"rate: expected a number of frames per second, got {rate!r}") from None
    if not math.isfinite(rate) or rate < 0:
        raise ValueError(f"rate: expected a finite value >= 0, got {rate}")
    jobs = []
    if rate > 0:
        for i in logged_indices(log.poses.timestamps, rate):
            jobs.append((f"{log.log_id}_{int(log.poses.timestamps[i])}", log.poses.matrices[i]))
    for k, pose in enumerate(virtual_poses(log, virtual, seed=seed)):
        jobs.append((f"{log.log_id}_virtual_{seed}_{k}", pose))
    it = jobs
    if progress:
        from tqdm import tqdm
        it = tqdm(jobs, desc=f"av2 {log.log_id[:8]}", unit="frame")
    return [av2_frame(log, pose, sample_token=tok, canvas=canvas, classes=classes) for tok, pose in it]
