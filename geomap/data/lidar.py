"""Real LiDAR sweeps in the geomap ego frame: nuScenes ``LIDAR_TOP`` and Argoverse 2.

Every loader returns points as ``(N, 5)`` float32 ``(x, y, z, intensity, ring)`` in the geomap
ego frame (x right, y forward, z up, metres), the layout the synthetic LiDAR
(:func:`geomap.sim.simulate_sweep`) produces, so that a model sees one format.

- **nuScenes** (``samples/LIDAR_TOP/*.pcd.bin`` and ``sweeps/LIDAR_TOP/*.pcd.bin``): float32
  records of five values ``(x, y, z, intensity, ring)`` in the sensor frame;
  :func:`sensor_to_geomap` applies the sample data's ``calibrated_sensor`` (sensor -> nuScenes
  ego, x forward, y left) and the ego-axes change to geomap. :class:`NuScenesLidar` reads the
  tables of a ``<dataroot>/<version>/`` folder (``sample_data``, ``calibrated_sensor``,
  ``ego_pose``, ``sensor``) and accumulates ``sweeps`` consecutive sweeps (the key frame and
  the ones before it, along ``prev``) with ego-motion compensation: every sweep goes sensor ->
  its ego -> global (its ``ego_pose``) -> the key frame's ego, and its points carry their time
  lag (seconds) to the key frame.

**The time lag** of an accumulated point is the key frame's timestamp minus its sweep's, in
seconds (nuScenes timestamps are microseconds: ``1e-6 * (t_key - t_sweep)``), 0 for the key
frame's own points, as mmdet3d's ``LoadPointsFromMultiSweeps`` (MapTR's fusion loader) sets
it. :func:`model_points` writes it where that loader does, in the fifth column in place of the
ring index: ``(x, y, z, intensity, time_lag)``, the point layout the model receives (the
pillar feature net reads column 4 as the time lag).
- **Argoverse 2** (``<log>/sensors/lidar/<timestamp_ns>.feather``): columns ``x``, ``y``,
  ``z`` (float16, already in the AV2 ego frame, x forward, y left, motion compensated to the
  sweep timestamp), ``intensity`` (uint8), ``laser_number`` (uint8, 0-63 over the two stacked
  32-beam sensors) and ``offset_ns`` (int32); :func:`read_av2_sweep` converts them.

The AV2 / nuScenes ego axes -> geomap axes change is :func:`geomap.bev.av2_to_geomap`.

**A camera sample's sweep** (:class:`~geomap.data.samples.CameraSample` ``lidar``, JSON in the
frame's metadata) is a record ``{"format": "nuscenes" | "av2", "sweeps": [{"path", "to_ego",
"time_lag"}, ...], "remove_close": metres}``: every sweep file with the 4 x 4 transform from its
points' frame (the nuScenes sensor, the AV2 ego at the sweep's time) to the geomap ego frame of
the sample (the frame of its ``cam_to_ego`` and ground truth). :func:`nuscenes_sweep_record` and
:func:`av2_sweep_record` write it, :func:`load_sample_lidar` reads it.

>>> import numpy as np
>>> calib = {"translation": [1.0, 0.0, 2.0], "rotation": [1.0, 0.0, 0.0, 0.0]}
>>> sensor_to_geomap(np.array([[10.0, 0.0, 0.0, 5.0, 3.0]], np.float32), calib).tolist()
[[0.0, 11.0, 2.0, 5.0, 3.0]]
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import read_json

__all__ = ["read_pcd_bin", "se3_from_record", "sensor_to_geomap", "LidarSweep", "NuScenesLidar", "read_av2_sweep",
           "av2_sweep_paths", "AV2_LIDAR_COLUMNS", "nuscenes_sweep_record", "av2_sweep_record", "load_sample_lidar",
           "SWEEP_FORMATS", "model_points", "TIME_LAG_COLUMN"]

TIME_LAG_COLUMN = 4
"""Column of the time lag in :func:`model_points` (mmdet3d's: it replaces the ring index)."""

SWEEP_FORMATS = ("nuscenes", "av2")
"""Sweep file formats of a sample's LiDAR record: ``.pcd.bin`` and ``.feather``."""

AV2_LIDAR_COLUMNS = ("x", "y", "z", "intensity", "laser_number", "offset_ns")
"""Columns of an Argoverse 2 ``sensors/lidar/<timestamp_ns>.feather`` sweep."""


def _geomap_from_source() -> np.ndarray:
    from geomap.bev.rig import av2_to_geomap

    return av2_to_geomap().numpy()


def read_pcd_bin(path, dims: int = 5) -> np.ndarray:
    """A nuScenes ``.pcd.bin`` sweep: float32 records of ``dims`` values.

    Args:
        path: the file.
        dims: values per point (5 for nuScenes: x, y, z, intensity, ring).

    Returns:
        ``(N, dims)`` float32 in the file's (sensor) frame.

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "a.pcd.bin")
        >>> np.arange(10, dtype=np.float32).tofile(p)
        >>> read_pcd_bin(p).tolist()[1]
        [5.0, 6.0, 7.0, 8.0, 9.0]
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"LiDAR sweep not found: {path}")
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size % dims:
        raise ValueError(f"{path}: expected float32 records of {dims} values, got {raw.size} values "
                         f"({path.stat().st_size} bytes)")
    return raw.reshape(-1, dims)


def se3_from_record(record) -> np.ndarray:
    """The 4 x 4 transform of a nuScenes ``calibrated_sensor`` / ``ego_pose`` record.

    Args:
        record: ``{"translation": [x, y, z], "rotation": [w, x, y, z]}`` (child -> parent).

    Returns:
        ``(4, 4)`` float64.

    Example:
        >>> se3_from_record({"translation": [1, 2, 3], "rotation": [0.0, 0.0, 0.0, 1.0]}).round(6).tolist()[0]
        [-1.0, 0.0, 0.0, 1.0]
    """
    from .av2 import quat_to_matrix

    try:
        t = np.asarray(record["translation"], dtype=np.float64).reshape(3)
        q = np.asarray(record["rotation"], dtype=np.float64).reshape(4)
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"record: expected {{'translation': [x, y, z], 'rotation': [w, x, y, z]}}, "
                         f"got {record!r}") from None
    if not (np.isfinite(t).all() and np.isfinite(q).all()) or np.linalg.norm(q) < 1e-9:
        raise ValueError(f"record: expected finite values and a non-zero quaternion, got {record!r}")
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(*q)
    m[:3, 3] = t
    return m


def _transform(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    out = np.array(points, dtype=np.float32, copy=True)
    xyz = points[:, :3].astype(np.float64) @ m[:3, :3].T + m[:3, 3]
    out[:, :3] = xyz
    return out


def _check_points(points, name="points"):
    if not isinstance(points, np.ndarray) or points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"{name}: expected an array of shape (N, >= 3), got "
                         f"{getattr(points, 'shape', type(points).__name__)}")
    return points


def sensor_to_geomap(points: np.ndarray, calibrated_sensor) -> np.ndarray:
    """nuScenes sensor-frame points -> the geomap ego frame.

    Args:
        points: ``(N, D)`` with ``x, y, z`` first (other columns kept).
        calibrated_sensor: the sensor's ``calibrated_sensor`` record (sensor -> nuScenes ego).

    Returns:
        ``(N, D)`` float32.

    Example:
        >>> p = np.array([[0.0, 1.0, 0.0]], np.float32)  # 1 m left of a sensor at the origin
        >>> sensor_to_geomap(p, {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0]}).tolist()
        [[-1.0, 0.0, 0.0]]
    """
    _check_points(points)
    return _transform(points, _geomap_from_source() @ se3_from_record(calibrated_sensor))


@dataclass
class LidarSweep:
    """Points of one sample, possibly accumulated over several sweeps.

    Attributes:
        points: ``(N, 5)`` float32 ``(x, y, z, intensity, ring)`` in the geomap ego frame of
            the reference (key-frame) time.
        time_lag: ``(N,)`` float32 seconds from each point's sweep to the reference time (>= 0).
        sweep: ``(N,)`` int64 index of the source sweep (0 = the reference sweep).
    """

    points: np.ndarray
    time_lag: np.ndarray
    sweep: np.ndarray

    def model_points(self) -> np.ndarray:
        """``(N, 5)`` float32 ``(x, y, z, intensity, time_lag)``: :func:`model_points` of the sweep.

        Example:
            >>> s = LidarSweep(np.ones((2, 5), np.float32), np.array([0.0, 0.05], np.float32), np.array([0, 1]))
            >>> s.model_points()[:, 4].tolist()
            [0.0, 0.05000000074505806]
        """
        return model_points(self.points, self.time_lag)


def model_points(points: np.ndarray, time_lag=None) -> np.ndarray:
    """Points in the model's layout ``(x, y, z, intensity, time_lag)`` (mmdet3d's multi-sweep one).

    Args:
        points: ``(N, >= 4)`` with ``x, y, z, intensity`` first (e.g. ``(x, y, z, intensity,
            ring)`` of a sweep file or of :func:`geomap.sim.simulate_sweep`).
        time_lag: ``(N,)`` seconds from each point's sweep to the key frame (>= 0), or None for
            a single sweep (all 0).

    Returns:
        ``(N, 5)`` float32: the first four columns of ``points`` and the time lag in column
        :data:`TIME_LAG_COLUMN` (any ring index is dropped, as mmdet3d's loader overwrites it).

    Raises:
        ValueError: ``points`` is not ``(N, >= 4)``, or ``time_lag`` is not ``(N,)`` finite and >= 0.

    Example:
        >>> p = np.array([[1.0, 2.0, 0.5, 40.0, 7.0], [3.0, 4.0, 0.0, 9.0, 2.0]], np.float32)
        >>> model_points(p, [0.0, 0.25]).tolist()
        [[1.0, 2.0, 0.5, 40.0, 0.0], [3.0, 4.0, 0.0, 9.0, 0.25]]
        >>> model_points(p)[:, 4].tolist()  # one sweep: the key frame's lag, 0
        [0.0, 0.0]
    """
    if not isinstance(points, np.ndarray) or points.ndim != 2 or points.shape[1] < 4:
        raise ValueError(f"points: expected an array of shape (N, >= 4) (x, y, z, intensity, ...), got "
                         f"{getattr(points, 'shape', type(points).__name__)}")
    out = np.zeros((len(points), 5), np.float32)
    out[:, :4] = points[:, :4]
    if time_lag is not None:
        lag = np.asarray(time_lag, np.float64)
        if lag.shape != (len(points),) or not np.isfinite(lag).all() or (lag < 0).any():
            raise ValueError(f"time_lag: expected ({len(points)},) finite seconds >= 0, got shape {lag.shape}"
                             f"{'' if lag.shape != (len(points),) else ' with negative or non-finite values'}")
        out[:, TIME_LAG_COLUMN] = lag
    return out


class NuScenesLidar:
    """``LIDAR_TOP`` sweeps of a nuScenes dataset folder (no nuscenes-devkit needed).

    Args:
        dataroot: the folder holding ``<version>/`` and ``samples/`` / ``sweeps/``.
        version: table folder name, e.g. ``"v1.0-mini"``.
        channel: the LiDAR channel.

    Example:
        >>> NuScenesLidar("/no/such/folder")
        Traceback (most recent call last):
        ...
        FileNotFoundError: nuScenes table not found: /no/such/folder/v1.0-mini/sample_data.json
    """

    def __init__(self, dataroot, version: str = "v1.0-mini", channel: str = "LIDAR_TOP"):
        self.dataroot = Path(dataroot)
        tables = self.dataroot / version

        def table(name):
            rows = read_json(tables / f"{name}.json", "nuScenes table")
            if not isinstance(rows, list):
                raise ValueError(f"{tables / name}.json: expected a JSON list of records")
            return {r["token"]: r for r in rows}

        self.sample_data = table("sample_data")
        self.calibrated_sensor = table("calibrated_sensor")
        self.ego_pose = table("ego_pose")
        sensors = table("sensor")
        self.channel = channel
        self._key = {}
        for r in self.sample_data.values():
            cs = self.calibrated_sensor.get(r.get("calibrated_sensor_token"))
            if cs is not None and sensors.get(cs.get("sensor_token"), {}).get("channel") == channel \
                    and r.get("is_key_frame"):
                self._key[r["sample_token"]] = r["token"]

    def sample_data_token(self, sample_token: str) -> str:
        """The key-frame ``sample_data`` token of ``channel`` for a sample."""
        if sample_token not in self._key:
            raise KeyError(f"sample_token: no key-frame {self.channel} sample_data for {sample_token!r}")
        return self._key[sample_token]

    def _points(self, rec) -> np.ndarray:
        pts = read_pcd_bin(self.dataroot / rec["filename"])
        return sensor_to_geomap(pts, self.calibrated_sensor[rec["calibrated_sensor_token"]])

    def load(self, sample_data_token: str, sweeps: int = 1, *, remove_close: float = 1.0) -> LidarSweep:
        """The sweep of ``sample_data_token`` and the ``sweeps - 1`` sweeps before it.

        Args:
            sample_data_token: a ``sample_data`` token (e.g. :meth:`sample_data_token`).
            sweeps: number of sweeps to accumulate (fewer when the chain of ``prev`` ends).
            remove_close: drop points within this horizontal radius (m) of their sensor in
                the previous sweeps (returns from the ego vehicle itself), as MapTR's loader.

        Returns:
            A :class:`LidarSweep` in the reference sweep's geomap ego frame.
        """
        if sample_data_token not in self.sample_data:
            raise KeyError(f"sample_data_token: unknown token {sample_data_token!r}")
        ref = self.sample_data[sample_data_token]
        record = nuscenes_sweep_record(self.dataroot, sample_data_token, self.sample_data, self.calibrated_sensor,
                                       self.ego_pose, se3_from_record(self.ego_pose[ref["ego_pose_token"]]),
                                       sweeps=sweeps, remove_close=remove_close)
        return load_sample_lidar(record)


def nuscenes_sweep_record(dataroot, sample_data_token: str, sample_data: dict, calibrated_sensor: dict,
                          ego_pose: dict, reference: np.ndarray, *, sweeps: int = 1,
                          remove_close: float = 1.0) -> dict:
    """The LiDAR record of a nuScenes sample: its key sweep and up to ``sweeps - 1`` before it.

    Sweep ``k`` maps to the reference ego frame by ``A @ inv(reference) @ E_k @ S_k`` (``S_k``
    its ``calibrated_sensor``, ``E_k`` its ``ego_pose``, ``A`` the axes change to geomap), the
    chain the cameras of a sample use. Files are not opened here.

    Args:
        dataroot: the nuScenes root (``sample_data.filename`` is relative to it).
        sample_data_token: the key-frame ``LIDAR_TOP`` ``sample_data`` token.
        sample_data, calibrated_sensor, ego_pose: the tables as ``{token: record}``.
        reference: ``(4, 4)`` global <- reference ego (e.g. the sample's level ego pose).
        sweeps: number of sweeps (fewer when the ``prev`` chain ends).
        remove_close: radius (m) of the ego's own returns dropped from the previous sweeps.

    Returns:
        The record (see the module docstring).

    Example:
        >>> sd = {"a": {"token": "a", "filename": "samples/LIDAR_TOP/a.pcd.bin", "calibrated_sensor_token": "c",
        ...             "ego_pose_token": "e", "timestamp": 0, "prev": ""}}
        >>> cs = {"c": {"translation": [0.94, 0, 1.84], "rotation": [1, 0, 0, 0]}}
        >>> ep = {"e": {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0]}}
        >>> r = nuscenes_sweep_record("/data/nuscenes", "a", sd, cs, ep, np.eye(4))
        >>> r["format"], len(r["sweeps"]), np.round(r["sweeps"][0]["to_ego"], 2)[:2].tolist()
        ('nuscenes', 1, [[0.0, -1.0, 0.0, -0.0], [1.0, 0.0, 0.0, 0.94]])
    """
    if isinstance(sweeps, bool) or not isinstance(sweeps, int) or sweeps < 1:
        raise ValueError(f"sweeps: expected an int >= 1, got {sweeps!r}")
    if sample_data_token not in sample_data:
        raise KeyError(f"sample_data_token: unknown token {sample_data_token!r}")
    ref_inv = np.linalg.inv(np.asarray(reference, np.float64).reshape(4, 4))
    g = _geomap_from_source()
    rec = sample_data[sample_data_token]
    t_ref = rec["timestamp"]
    out = []
    for _ in range(sweeps):
        m = g @ ref_inv @ se3_from_record(ego_pose[rec["ego_pose_token"]]) @ \
            se3_from_record(calibrated_sensor[rec["calibrated_sensor_token"]])
        out.append({"path": str(Path(dataroot) / rec["filename"]), "to_ego": m.tolist(),
                    "time_lag": 1e-6 * (t_ref - rec["timestamp"])})
        rec = sample_data.get(rec.get("prev") or "")
        if rec is None:
            break
    return {"format": "nuscenes", "sweeps": out, "remove_close": float(remove_close)}


def av2_sweep_record(path, to_ego: np.ndarray) -> dict:
    """The LiDAR record of an Argoverse 2 sample: one sweep file and ``to_ego`` ``(4, 4)``, the
    transform from the AV2 ego at the sweep's time to the sample's geomap ego frame.

    Example:
        >>> av2_sweep_record("/log/sensors/lidar/1.feather", np.eye(4))["sweeps"][0]["time_lag"]
        0.0
    """
    return {"format": "av2", "sweeps": [{"path": str(path), "to_ego": np.asarray(to_ego, np.float64).tolist(),
                                         "time_lag": 0.0}], "remove_close": 0.0}


def _read_av2_raw(path) -> np.ndarray:
    """``(N, 5)`` float32 ``(x, y, z, intensity, laser_number)`` in the AV2 ego frame."""
    from .av2 import _read_table

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"LiDAR sweep not found: {path}")
    x, y, z, inten, ring = _read_table(path, list(AV2_LIDAR_COLUMNS[:5]), numeric=AV2_LIDAR_COLUMNS[:5])
    pts = np.stack([x, y, z, inten, ring], axis=1).astype(np.float64)
    if not np.isfinite(pts).all():
        raise ValueError(f"{path}: non-finite point values")
    return pts.astype(np.float32)


def load_sample_lidar(record) -> LidarSweep:
    """The points of a sample's LiDAR record (see the module docstring) in its geomap ego frame.

    Args:
        record: the dict of :func:`nuscenes_sweep_record` / :func:`av2_sweep_record`.

    Returns:
        A :class:`LidarSweep`; sweep ``k > 0`` loses its points within ``remove_close`` metres
        (horizontal, in its own sensor frame) of its sensor.

    Raises:
        FileNotFoundError: a sweep file is missing (``"LiDAR sweep not found: <path>"``).
        ValueError: a malformed record.

    Example:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "a.pcd.bin")
        >>> np.array([[1, 2, 3, 40, 5]], np.float32).tofile(p)
        >>> m = np.eye(4); m[:3, 3] = [10, 0, 0]
        >>> load_sample_lidar({"format": "nuscenes", "sweeps": [{"path": p, "to_ego": m.tolist(), "time_lag": 0}]}).points
        array([[11.,  2.,  3., 40.,  5.]], dtype=float32)
    """
    try:
        fmt, sweeps = record["format"], list(record["sweeps"])
        mats = [np.asarray(s["to_ego"], np.float64).reshape(4, 4) for s in sweeps]
        paths, lags = [Path(s["path"]) for s in sweeps], [float(s.get("time_lag", 0.0)) for s in sweeps]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"record: expected {{'format', 'sweeps': [{{'path', 'to_ego' (4, 4), 'time_lag'}}]}}, "
                         f"got {record!r} ({e})") from None
    if fmt not in SWEEP_FORMATS or not sweeps:
        raise ValueError(f"record: expected a format in {list(SWEEP_FORMATS)} and at least one sweep, got "
                         f"{fmt!r} with {len(sweeps)} sweeps")
    close = float(record.get("remove_close", 0.0))
    pts, lag, idx = [], [], []
    for k, (path, m, t) in enumerate(zip(paths, mats, lags)):
        raw = read_pcd_bin(path) if fmt == "nuscenes" else _read_av2_raw(path)
        if k > 0 and close > 0:
            raw = raw[np.hypot(raw[:, 0], raw[:, 1]) >= close]
        pts.append(_transform(raw, m))
        lag.append(np.full(len(raw), t, np.float32))
        idx.append(np.full(len(raw), k, np.int64))
    return LidarSweep(np.concatenate(pts), np.concatenate(lag), np.concatenate(idx))


def read_av2_sweep(path) -> np.ndarray:
    """An Argoverse 2 LiDAR sweep in the geomap ego frame.

    Args:
        path: ``<log>/sensors/lidar/<timestamp_ns>.feather``.

    Returns:
        ``(N, 5)`` float32 ``(x, y, z, intensity, ring)``, ring = ``laser_number``.

    Example:
        >>> import tempfile, os, pyarrow as pa, pyarrow.feather as feather
        >>> p = os.path.join(tempfile.mkdtemp(), "315967376859506000.feather")
        >>> cols = {"x": np.float16([10]), "y": np.float16([2]), "z": np.float16([0.5]),
        ...         "intensity": np.uint8([30]), "laser_number": np.uint8([7]), "offset_ns": np.int32([0])}
        >>> feather.write_feather(pa.table(cols), p)
        >>> read_av2_sweep(p).tolist()
        [[-2.0, 10.0, 0.5, 30.0, 7.0]]
    """
    return _transform(_read_av2_raw(path), _geomap_from_source())


def av2_sweep_paths(log_dir) -> list[tuple[int, Path]]:
    """The sweeps of an Argoverse 2 log, ``[(timestamp_ns, path)]`` sorted by time.

    Example:
        >>> av2_sweep_paths("/no/such/log")
        Traceback (most recent call last):
        ...
        FileNotFoundError: no LiDAR folder: /no/such/log/sensors/lidar
    """
    folder = Path(log_dir) / "sensors" / "lidar"
    if not folder.is_dir():
        raise FileNotFoundError(f"no LiDAR folder: {folder}")
    out = []
    for p in folder.glob("*.feather"):
        if p.stem.isdigit():
            out.append((int(p.stem), p))
    return sorted(out)
