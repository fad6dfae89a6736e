"""Argoverse 2 sensor logs -> :class:`~geomap.data.samples.CameraSample` (ring cameras + map frame).

A sensor log folder holds ``sensors/cameras/<camera>/<timestamp_ns>.jpg``,
``calibration/intrinsics.feather`` (``sensor_name, fx_px, fy_px, cx_px, cy_px, k1, k2, k3,
height_px, width_px``), ``calibration/egovehicle_SE3_sensor.feather`` (``sensor_name, qw, qx,
qy, qz, tx_m, ty_m, tz_m``: sensor -> ego), ``city_SE3_egovehicle.feather`` (``timestamp_ns``
and the same pose columns: ego -> city) and ``map/log_map_archive_*.json``.

Synchronisation: every image of the reference camera (``ring_front_center``) at the chosen
rate is a sample; each other camera takes its image nearest in time. A sample with a camera
(or an ego pose) further than ``tolerance_ms`` from the reference timestamp is skipped and
counted (:attr:`Av2SensorSamples.skipped`). The default tolerance is half the 20 Hz ring
camera period.

Frames: the sample's ego frame is the ego pose nearest to the reference timestamp, in geomap
axes (``x = -y_av2``, ``y = x_av2``) and lowered by
:data:`~geomap.bev.rig.AV2_EGO_HEIGHT` so that ``z = 0`` is the road (as
:meth:`geomap.bev.CameraRig.from_av2`); camera ``c`` captured at ``t_c`` maps to it through
the ego motion ``inv(E_ref) @ E(t_c)``. The map frame is :func:`geomap.data.av2.av2_frame` at
the reference pose. Lens distortion (k1..k3) is ignored, as by ``CameraRig.from_av2``.

LiDAR: when the log holds ``sensors/lidar/<timestamp_ns>.feather``, each sample references the
sweep nearest to its reference timestamp (within ``lidar_tolerance_ms``, by default half the
10 Hz sweep period, else the sample is skipped), mapped to the sample's frame through the ego
motion ``A_h @ inv(E_ref) @ E(t_sweep)`` (the points are in the AV2 ego frame of the sweep's
time): :func:`~geomap.data.lidar.av2_sweep_record`.

>>> from geomap.bev.rig import AV2_RING_CAMERAS
>>> len(AV2_RING_CAMERAS)
7
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..classes import DEFAULT_CLASSES, ClassTable
from ..render.canvas import Canvas
from .av2 import av2_frame, load_av2_log, logged_indices
from .lidar import av2_sweep_paths
from .samples import CameraSample

__all__ = ["Av2SensorSamples", "av2_sensor_samples", "camera_timestamps", "DEFAULT_TOLERANCE_MS",
           "DEFAULT_LIDAR_TOLERANCE_MS"]

DEFAULT_TOLERANCE_MS = 25.0
"""Half the period of the 20 Hz Argoverse 2 ring cameras."""
DEFAULT_LIDAR_TOLERANCE_MS = 50.0
"""Half the period of the 10 Hz Argoverse 2 LiDAR sweeps."""


@dataclass
class Av2SensorSamples:
    """The synchronised samples of a log and what was skipped.

    ``samples``: list of :class:`CameraSample`; ``skipped``: ``{reference timestamp_ns:
    reason}`` for each reference image without a full set of cameras and pose within tolerance.
    """

    samples: list = field(default_factory=list)
    skipped: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.samples)


def camera_timestamps(log_dir, camera: str) -> np.ndarray:
    """Sorted int64 timestamps (ns) of ``sensors/cameras/<camera>/<timestamp_ns>.jpg``.

    Raises:
        FileNotFoundError: the camera folder is missing or holds no image (named in the message).

    Example:
        >>> camera_timestamps("/no/log", "ring_front_center")
        Traceback (most recent call last):
        ...
        FileNotFoundError: camera folder not found: /no/log/sensors/cameras/ring_front_center
    """
    folder = Path(log_dir) / "sensors" / "cameras" / camera
    if not folder.is_dir():
        raise FileNotFoundError(f"camera folder not found: {folder}")
    ts = []
    for p in folder.glob("*.jpg"):
        try:
            ts.append(int(p.stem))
        except ValueError:
            raise ValueError(f"{p}: expected an image named <timestamp_ns>.jpg") from None
    if not ts:
        raise FileNotFoundError(f"{folder}: no <timestamp_ns>.jpg image")
    return np.sort(np.asarray(ts, dtype=np.int64))


def _nearest(ts: np.ndarray, t: int) -> int:
    i = int(np.clip(np.searchsorted(ts, t), 0, len(ts) - 1))
    if i > 0 and abs(int(ts[i - 1]) - t) <= abs(int(ts[i]) - t):
        i -= 1
    return i


def _geomap_from_av2(height: float) -> np.ndarray:
    """``A_h``: geomap ego (road at z = 0) <- Argoverse 2 ego."""
    from ..bev.rig import av2_to_geomap

    lift = np.eye(4)
    lift[2, 3] = height
    return av2_to_geomap().numpy() @ lift


def _calibration(log, cameras, height):
    """Per camera: native (h, w), K, and T = A_h @ ego_SE3_sensor (from CameraRig.from_av2)."""
    import torch

    from ..bev.rig import CameraRig

    out = []
    for c in cameras:
        rig = CameraRig.from_av2(log.calibration_dir, [c], ego_height=height, dtype=torch.float64)
        out.append((rig.image_size, rig.intrinsics[0].numpy(), rig.cam_to_ego[0].numpy()))
    return out


def _lidar_record(sweeps, t, pose_ts, pose_mats, to_ref, lidar_tol, tol):
    """``(record, None)`` of the sweep nearest to ``t`` (ns), or ``(None, reason)``."""
    from .lidar import av2_sweep_record

    ts = np.asarray([s[0] for s in sweeps], dtype=np.int64)
    j = _nearest(ts, t)
    if abs(int(ts[j]) - t) > lidar_tol:
        return None, f"no LiDAR sweep within {lidar_tol / 1e6} ms"
    p = _nearest(pose_ts, int(ts[j]))
    if abs(int(pose_ts[p]) - int(ts[j])) > tol:
        return None, f"no ego pose within {tol / 1e6} ms of the LiDAR sweep {int(ts[j])}"
    return av2_sweep_record(sweeps[j][1], to_ref @ pose_mats[p]), None


def _check_args(cameras, reference, rate, tolerance_ms, lidar_tolerance_ms) -> None:
    if reference not in cameras:
        raise ValueError(f"reference: expected one of the cameras {list(cameras)}, got {reference!r}")
    for name, v, what in (("tolerance_ms", tolerance_ms, "a number of milliseconds >= 0"),
                          ("rate", rate, "a number of samples per second >= 0"),
                          ("lidar_tolerance_ms", lidar_tolerance_ms, "a number of milliseconds >= 0")):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name}: expected {what}, got {v!r}")


def _check_image_sizes(root: Path, stamps: dict, calib) -> None:
    """The first image of each camera has its calibration's aspect ratio (a downsampled copy is
    fine, a rotated or cropped one is refused, naming the file); every image is checked again when read."""
    from PIL import Image

    from .samples import ASPECT_TOLERANCE

    for (c, ts), ((h, w), _, _) in zip(stamps.items(), calib):
        p = root / "sensors" / "cameras" / c / f"{int(ts[0])}.jpg"
        try:
            with Image.open(p) as im:
                w2, h2 = im.size
        except OSError as e:
            raise ValueError(f"{p}: cannot be read as an image ({e})") from None
        ratio = (w2 / w) / (h2 / h)
        if abs(ratio - 1.0) > ASPECT_TOLERANCE:
            raise ValueError(f"{p}: the image is {h2} x {w2} (h x w), the calibration of {c} is for {h} x {w}: the "
                             f"aspect ratio differs (x / y scale {ratio:.3g}; a rotated or cropped image?)")


def av2_sensor_samples(log_dir, *, cameras: Sequence[str] | None = None, reference: str = "ring_front_center",
                       rate: float = 2.0, tolerance_ms: float = DEFAULT_TOLERANCE_MS, canvas: Canvas = Canvas(),
                       classes: ClassTable = DEFAULT_CLASSES, progress: bool = False,
                       lidar_tolerance_ms: float = DEFAULT_LIDAR_TOLERANCE_MS) -> Av2SensorSamples:
    """Synchronised ring-camera samples of an Argoverse 2 sensor log (see the module docstring).

    Args:
        log_dir: the log folder.
        cameras: camera names (default the 7 ring cameras); must include ``reference``.
        reference: the camera whose timestamps define the samples.
        rate: samples per second (reference images nearest to ``t0 + k / rate``); ``0``: all.
        tolerance_ms: largest allowed time offset of a camera or pose to the reference.
        canvas: BEV range of the map frames.
        classes: class table.
        progress: show a tqdm bar.
        lidar_tolerance_ms: largest allowed offset of the LiDAR sweep to the reference (logs
            with ``sensors/lidar``).

    Returns:
        :class:`Av2SensorSamples`; tokens ``<log_id>_<reference timestamp_ns>``.

    Raises:
        FileNotFoundError: a calibration, pose, map file or camera folder is missing (named).

    Example:
        >>> res = av2_sensor_samples("av2/sensor/val/<log_id>", rate=10.0)  # doctest: +SKIP
        >>> len(res.samples), len(res.skipped), res.samples[0].cameras[0]  # doctest: +SKIP
        (155, 1, 'ring_front_center')
    """
    from ..bev.rig import AV2_EGO_HEIGHT, AV2_RING_CAMERAS

    cameras = tuple(AV2_RING_CAMERAS if cameras is None else cameras)
    _check_args(cameras, reference, rate, tolerance_ms, lidar_tolerance_ms)
    log = load_av2_log(log_dir, require_calibration=True)
    if log.kind != "sensor":
        raise ValueError(f"{log.root}: expected a sensor log (city_SE3_egovehicle.feather), got a {log.kind} log")
    stamps = {c: camera_timestamps(log.root, c) for c in cameras}
    calib = _calibration(log, cameras, AV2_EGO_HEIGHT)
    _check_image_sizes(log.root, stamps, calib)
    a_h = _geomap_from_av2(AV2_EGO_HEIGHT)
    a_inv = np.linalg.inv(a_h)
    tol = int(round(tolerance_ms * 1e6))
    ref_ts = stamps[reference]
    refs = ref_ts[logged_indices(ref_ts, rate)] if rate > 0 else ref_ts
    out = Av2SensorSamples()
    pts = log.poses.timestamps
    sweeps = av2_sweep_paths(log.root) if (log.root / "sensors" / "lidar").is_dir() else []
    it = refs
    if progress:
        from tqdm import tqdm
        it = tqdm(refs, desc=f"av2-sensor {log.log_id[:8]}", unit="sample")
    for t in it:
        t = int(t)
        chosen = {c: int(stamps[c][_nearest(stamps[c], t)]) for c in cameras}
        late = [c for c in cameras if abs(chosen[c] - t) > tol]
        poses = {c: _nearest(pts, chosen[c]) for c in cameras}
        far = [c for c in cameras if abs(int(pts[poses[c]]) - chosen[c]) > tol]
        if late or far:
            out.skipped[t] = (f"cameras {late} beyond {tolerance_ms} ms" if late else
                              f"no ego pose within {tolerance_ms} ms for {far}")
            continue
        e_ref = log.poses.matrices[poses[reference]]
        to_ref = a_h @ np.linalg.inv(e_ref)
        lidar, why = (_lidar_record(sweeps, t, pts, log.poses.matrices, to_ref, lidar_tolerance_ms * 1e6, tol)
                      if sweeps else (None, None))
        if why:
            out.skipped[t] = why
            continue
        ts_mat = [to_ref @ log.poses.matrices[poses[c]] @ a_inv @ calib[i][2] for i, c in enumerate(cameras)]
        token = f"{log.log_id}_{t}"
        frame = av2_frame(log, e_ref, sample_token=token, canvas=canvas, classes=classes)
        paths = [log.root / "sensors" / "cameras" / c / f"{chosen[c]}.jpg" for c in cameras]
        out.samples.append(CameraSample(token, cameras, paths, [k[0] for k in calib], np.stack([k[1] for k in calib]),
                                        np.stack(ts_mat), e_ref, frame,
                                        {"log_id": log.log_id, "timestamp": t,
                                         "camera_timestamps": {c: chosen[c] for c in cameras}}, lidar))
    return out
