"""Camera samples of real sensor datasets (nuScenes, Argoverse 2): one type, one preprocessing.

A :class:`CameraSample` is one keyframe: the ``C`` camera image files, their intrinsics
(for the files' calibrated pixel size), their camera -> ego transforms, the ego pose, the
map frame (ground truth in the same ego frame) and the dataset's tokens. Frames:

- ``cam_to_ego`` ``(C, 4, 4)`` maps OpenCV camera coordinates (x right, y down, z forward)
  to the **geomap ego frame of the sample** (x right, y forward, z up, metres, ``z = 0`` on
  the road), the frame of ``frame.gt``. Each camera's own capture time is accounted for
  (the ego motion between the camera's and the sample's reference timestamp is folded in).
- ``ego_pose`` ``(4, 4)`` is the source dataset's map/city <- ego pose of the reference time.
- Pixels: integer pixel centres (see :mod:`geomap.bev.rig`).

A sample travels inside its :class:`~geomap.data.MapFrame` (``meta["camera_sample"]``, JSON
serialisable), so a frames file written by ``geomap data nuscenes`` / ``geomap data
av2-sensor`` is all that training needs.

Preprocessing (:func:`preprocess_images`) is MapTR's: scale every image by one factor
(``int(h * s), int(w * s)``, bilinear), normalise with ImageNet's mean and std (RGB), pad at the
bottom and right to a multiple of 32 (with 0 after normalisation, i.e. the mean colour) and
to a common size across cameras. The intrinsics follow the resize exactly in the pixel-centre
convention (``fx' = fx w'/w``, ``cx' = (cx + 0.5) w'/w - 0.5``; MapTR scales ``cx`` by ``s``, half
a pixel and a rounding off); padding leaves them unchanged.

>>> import numpy as np
>>> img = np.zeros((900, 1600, 3), np.uint8)
>>> K = np.array([[1266.4, 0, 816.3], [0, 1266.4, 491.5], [0, 0, 1]])
>>> x, K2 = preprocess_images([img], K[None], scale=0.5)
>>> tuple(x.shape), round(float(K2[0, 0, 0]), 1), round(float(K2[0, 0, 2]), 2)
((1, 3, 480, 800), 633.2, 407.9)
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .elements import MapFrame

__all__ = ["CameraSample", "IMAGENET_MEAN", "IMAGENET_STD", "read_image", "preprocess_images", "scale_intrinsics",
           "camera_samples", "se3"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
"""RGB mean of MapTR's ``img_norm_cfg`` (123.675, 116.28, 103.53) / 255."""
IMAGENET_STD = (0.229, 0.224, 0.225)
"""RGB std of MapTR's ``img_norm_cfg`` (58.395, 57.12, 57.375) / 255."""

META_KEY = "camera_sample"
ASPECT_TOLERANCE = 0.02
"""Largest relative difference of the x and y scale between an image file and its calibrated
size (a downsampled copy rounds each side to whole pixels)."""


def se3(rotation, translation) -> np.ndarray:
    """A 4 x 4 rigid transform from a unit quaternion ``[w, x, y, z]`` and a translation.

    Example:
        >>> se3([0.7071068, 0, 0, 0.7071068], [1, 2, 3]).round(6)[:3].tolist()
        [[0.0, -1.0, 0.0, 1.0], [1.0, 0.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0]]
    """
    from .av2 import quat_to_matrix

    m = np.eye(4)
    m[:3, :3] = quat_to_matrix(*np.asarray(rotation, dtype=np.float64).reshape(4))
    m[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return m


def _array(value, shape, name) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: expected finite values")
    return a


@dataclass
class CameraSample:
    """One keyframe of a sensor dataset (see the module docstring for the frames).

    Args:
        sample_token: the sample's token (nuScenes ``sample.token``; AV2 ``<log_id>_<timestamp_ns>``).
        cameras: ``C`` camera names.
        image_paths: ``C`` image files.
        image_sizes: ``(C, 2)`` ``(h, w)`` the intrinsics are calibrated for.
        intrinsics: ``(C, 3, 3)``.
        cam_to_ego: ``(C, 4, 4)`` OpenCV camera -> geomap ego of the sample.
        ego_pose: ``(4, 4)`` map/city <- source ego at the reference time.
        frame: the map frame (ground truth in the geomap ego frame).
        tokens: the dataset's identifiers (``scene_token``, ``scene_name``, ``log_id``,
            ``location``, ``timestamp``, per-camera ``sample_data`` tokens, ...).
        lidar: optional LiDAR sweep record of the sample (its sweep files and their transforms
            to the sample's geomap ego frame; :func:`geomap.data.lidar.load_sample_lidar`).

    Example:
        >>> s = CameraSample("t0", ["CAM_FRONT"], ["/data/f.jpg"], [[900, 1600]], np.eye(3)[None],
        ...                  np.eye(4)[None], np.eye(4), tokens={"scene_name": "scene-0103"})
        >>> f = s.to_frame()
        >>> sorted(f.meta["camera_sample"]), CameraSample.from_frame(f).tokens
        (['cam_to_ego', 'cameras', 'image_sizes', 'images', 'intrinsics', 'tokens'], {'scene_name': 'scene-0103'})
    """

    sample_token: str
    cameras: tuple
    image_paths: tuple
    image_sizes: np.ndarray
    intrinsics: np.ndarray
    cam_to_ego: np.ndarray
    ego_pose: np.ndarray
    frame: MapFrame = field(default_factory=MapFrame)
    tokens: dict = field(default_factory=dict)
    lidar: dict | None = None

    def __post_init__(self):
        self.cameras = tuple(str(c) for c in self.cameras)
        self.image_paths = tuple(str(p) for p in self.image_paths)
        where = f"sample {self.sample_token!r}"
        if isinstance(self.tokens, dict) and "timestamp" in self.tokens:
            where += f" (timestamp {self.tokens['timestamp']})"
        c = len(self.cameras)
        if c == 0 or len(self.image_paths) != c:
            raise ValueError(f"{where}: image_paths: expected one path per camera ({c}), got {len(self.image_paths)}")
        try:
            sizes = np.asarray(self.image_sizes, dtype=np.float64)
            if sizes.size != 2 * c or not np.isfinite(sizes).all() or (sizes != np.round(sizes)).any():
                raise ValueError(f"image_sizes: expected {c} integer pairs (h, w), got {self.image_sizes!r}")
            self.image_sizes = sizes.astype(np.int64).reshape(c, 2)
            self.intrinsics = _array(self.intrinsics, (c, 3, 3), "intrinsics")
            self.cam_to_ego = _array(self.cam_to_ego, (c, 4, 4), "cam_to_ego")
            self.ego_pose = _array(self.ego_pose, (4, 4), "ego_pose")
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: {e}") from None
        for i, cam in enumerate(self.cameras):
            (h, w), k = self.image_sizes[i], self.intrinsics[i]
            if min(h, w) < 1:
                raise ValueError(f"{where}, camera {cam!r}: image_sizes: expected (h, w) >= 1, got {(h, w)}")
            if not (k[0, 0] > 0 and k[1, 1] > 0):
                raise ValueError(f"{where}, camera {cam!r}: intrinsics: expected focal lengths fx > 0 and fy > 0 "
                                 f"(pixels), got fx {k[0, 0]}, fy {k[1, 1]}")
        if self.lidar is not None and not (isinstance(self.lidar, dict) and "sweeps" in self.lidar):
            raise ValueError(f"{where}: lidar: expected None or a sweep record dict with 'sweeps', got {self.lidar!r}")

    def load_lidar(self):
        """The sample's LiDAR points in its geomap ego frame (:class:`geomap.data.lidar.LidarSweep`).

        Raises:
            ValueError: the sample carries no LiDAR record.
            FileNotFoundError: a sweep file is missing (named in the message).
        """
        from .lidar import load_sample_lidar

        if self.lidar is None:
            raise ValueError(f"sample {self.sample_token!r}: carries no LiDAR sweep (a log without sensors/lidar, "
                             f"or frames written without one)")
        return load_sample_lidar(self.lidar)

    # -- images -----------------------------------------------------------------------------
    def load_images(self) -> tuple[list[np.ndarray], np.ndarray]:
        """Read the ``C`` images (RGB uint8 ``(h, w, 3)``) and the intrinsics for their pixels.

        A file whose pixel size differs from the calibrated ``image_sizes`` (a downsampled
        copy of the dataset) gets its intrinsics rescaled to the file's size; one whose aspect
        ratio differs by more than :data:`ASPECT_TOLERANCE` (rotated, cropped) is refused.

        Returns:
            ``(images, intrinsics (C, 3, 3))``.

        Raises:
            FileNotFoundError: an image file is missing (named in the message).
            ValueError: a file cannot be decoded (named in the message).
        """
        images = [read_image(p) for p in self.image_paths]
        for p, im, (h, w) in zip(self.image_paths, images, self.image_sizes):
            h2, w2 = im.shape[:2]
            ratio = (w2 / w) / (h2 / h)
            if abs(ratio - 1.0) > ASPECT_TOLERANCE:
                raise ValueError(f"{p}: the image is {h2} x {w2} (h x w), its calibration is for {h} x {w}: the aspect "
                                 f"ratio differs (x / y scale {ratio:.3g}; a rotated or cropped image?), the "
                                 f"intrinsics cannot follow")
        k = np.stack([scale_intrinsics(self.intrinsics[i], tuple(self.image_sizes[i]), im.shape[:2])
                      for i, im in enumerate(images)])
        return images, k

    # -- (de)serialisation ------------------------------------------------------------------
    def to_frame(self) -> MapFrame:
        """The map frame carrying this sample in ``meta["camera_sample"]`` (JSON-serialisable)."""
        meta = dict(self.frame.meta)
        meta[META_KEY] = {"cameras": list(self.cameras), "images": list(self.image_paths),
                          "image_sizes": self.image_sizes.tolist(), "intrinsics": self.intrinsics.tolist(),
                          "cam_to_ego": self.cam_to_ego.tolist(), "tokens": dict(self.tokens)}
        if self.lidar is not None:
            meta[META_KEY]["lidar"] = self.lidar
        return MapFrame(gt=list(self.frame.gt), dt=list(self.frame.dt), sample_token=self.sample_token,
                        ego_pose=self.ego_pose, meta=meta)

    @classmethod
    def from_frame(cls, frame: MapFrame) -> "CameraSample":
        """The sample stored in a frame by :meth:`to_frame`.

        Raises:
            ValueError: the frame carries no camera sample (or a malformed one).
        """
        meta = getattr(frame, "meta", None) or {}
        d = meta.get(META_KEY)
        if not isinstance(d, dict):
            raise ValueError(f"frame {getattr(frame, 'sample_token', None)!r}: expected meta['{META_KEY}'] "
                             f"(a frame written by geomap data nuscenes / av2-sensor), got none")
        try:
            rest = {k: v for k, v in meta.items() if k != META_KEY}
            return cls(frame.sample_token, d["cameras"], d["images"], d["image_sizes"], d["intrinsics"],
                       d["cam_to_ego"], frame.ego_pose, MapFrame(gt=list(frame.gt), sample_token=frame.sample_token,
                                                                 ego_pose=frame.ego_pose, meta=rest),
                       d.get("tokens", {}), d.get("lidar"))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"frame {frame.sample_token!r}: malformed meta['{META_KEY}'] ({e})") from None

    @staticmethod
    def has_sample(frame) -> bool:
        """Whether ``frame`` carries a camera sample."""
        return isinstance(getattr(frame, "meta", None), dict) and META_KEY in frame.meta


def camera_samples(frames: Sequence[MapFrame]) -> list[CameraSample]:
    """The camera samples of frames written by ``geomap data nuscenes`` / ``av2-sensor``.

    Example:
        >>> camera_samples([])
        []
    """
    return [CameraSample.from_frame(f) for f in frames]


def read_image(path) -> np.ndarray:
    """Read an image file as RGB uint8 ``(h, w, 3)`` (OpenCV).

    Raises:
        FileNotFoundError: ``"camera image not found: <path>"``.
        ValueError: the file cannot be decoded, or is a JPEG cut short (no end-of-image marker).

    Example:
        >>> read_image("/no/such.jpg")
        Traceback (most recent call last):
        ...
        FileNotFoundError: camera image not found: /no/such.jpg
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"camera image not found: {p}")
    raw = p.read_bytes()
    if raw[:2] == b"\xff\xd8" and not raw.rstrip(b"\x00")[-2:] == b"\xff\xd9":  # OpenCV only warns, greys the rest
        raise ValueError(f"{p}: a truncated JPEG file ({len(raw)} bytes, no end-of-image marker)")
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR) if raw else None
    if img is None:
        raise ValueError(f"{p}: cannot be decoded as an image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def scale_intrinsics(k, size, new_size) -> np.ndarray:
    """Intrinsics ``(3, 3)`` of an image of ``size`` ``(h, w)`` resized to ``new_size``
    (pixel-centre convention: ``fx' = fx sx``, ``cx' = (cx + 0.5) sx - 0.5``).

    Example:
        >>> scale_intrinsics(np.array([[100.0, 0, 49.5], [0, 100, 24.5], [0, 0, 1]]), (50, 100), (25, 50)).tolist()
        [[50.0, 0.0, 24.5], [0.0, 50.0, 12.0], [0.0, 0.0, 1.0]]
    """
    k = np.array(k, dtype=np.float64).reshape(3, 3)
    (h, w), (h2, w2) = (int(v) for v in size), (int(v) for v in new_size)
    if min(h, w, h2, w2) <= 0:
        raise ValueError(f"size: expected positive (h, w), got {size} -> {new_size}")
    sx, sy = w2 / w, h2 / h
    k[0, :2] *= sx
    k[1, 1] *= sy
    k[0, 2] = (k[0, 2] + 0.5) * sx - 0.5
    k[1, 2] = (k[1, 2] + 0.5) * sy - 0.5
    return k


def preprocess_images(images: Sequence[np.ndarray], intrinsics, *, scale: float, size_divisor: int = 32,
                      normalize: bool = True, mean=IMAGENET_MEAN, std=IMAGENET_STD):
    """MapTR's multi-view image preprocessing: scale, normalise, pad (see the module docstring).

    Args:
        images: ``C`` RGB uint8 images ``(h_i, w_i, 3)`` (sizes may differ between cameras).
        intrinsics: ``(C, 3, 3)`` for those images.
        scale: resize factor (> 0), the same for every camera; sizes ``int(h * s), int(w * s)``.
        size_divisor: pad height and width up to a multiple of it (and to the largest camera).
        normalize: ``True``: ``(x / 255 - mean) / std``, padding 0 (MapTR's tensors);
            ``False``: ``x / 255`` in ``[0, 1]``, padding ``mean`` (the same tensors once a
            model normalises them with ``mean`` and ``std``).
        mean, std: RGB normalisation in ``[0, 1]`` units.

    Returns:
        ``(x, K)``: float32 torch tensor ``(C, 3, H, W)`` and float64 ``(C, 3, 3)`` intrinsics of
        ``x``'s pixels.

    Example:
        >>> x, K = preprocess_images([np.full((10, 20, 3), 255, np.uint8)], np.eye(3)[None], scale=1.0,
        ...                          normalize=False)
        >>> tuple(x.shape), float(x[0, 0, 0, 0]), round(float(x[0, 0, 31, 0]), 3)
        ((1, 3, 32, 32), 1.0, 0.485)
    """
    import cv2
    import torch

    if not isinstance(scale, (int, float)) or isinstance(scale, bool) or not scale > 0:
        raise ValueError(f"scale: expected a number > 0, got {scale!r}")
    if isinstance(size_divisor, bool) or not isinstance(size_divisor, int) or size_divisor < 1:
        raise ValueError(f"size_divisor: expected an int >= 1, got {size_divisor!r}")
    c = len(images)
    k = np.asarray(intrinsics, dtype=np.float64)
    if c == 0 or k.shape != (c, 3, 3):
        raise ValueError(f"intrinsics: expected shape ({c}, 3, 3) for {c} images, got shape {k.shape}")
    resized, ks = [], []
    for i, img in enumerate(images):
        if not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise TypeError(f"images[{i}]: expected a uint8 array (h, w, 3), got "
                            f"{getattr(img, 'dtype', type(img).__name__)} {getattr(img, 'shape', '')}")
        h, w = img.shape[:2]
        h2, w2 = max(1, int(h * scale)), max(1, int(w * scale))
        resized.append(cv2.resize(img, (w2, h2), interpolation=cv2.INTER_LINEAR) if (h2, w2) != (h, w) else img)
        ks.append(scale_intrinsics(k[i], (h, w), (h2, w2)))
    hp = -(-max(r.shape[0] for r in resized) // size_divisor) * size_divisor
    wp = -(-max(r.shape[1] for r in resized) // size_divisor) * size_divisor
    m = np.asarray(mean, dtype=np.float32).reshape(3, 1, 1)
    s = np.asarray(std, dtype=np.float32).reshape(3, 1, 1)
    out = np.empty((c, 3, hp, wp), dtype=np.float32)
    out[:] = 0.0 if normalize else m
    for i, r in enumerate(resized):
        x = r.transpose(2, 0, 1).astype(np.float32) / 255.0
        out[i, :, :r.shape[0], :r.shape[1]] = (x - m) / s if normalize else x
    return torch.from_numpy(out), np.stack(ks)
