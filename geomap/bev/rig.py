"""Camera rigs: named pinhole cameras around the ego vehicle, batched on kornia.

Frames: the geomap ego frame has ``x`` right, ``y`` forward, ``z`` up, metres,
origin on the ground under the vehicle reference point (``z = 0`` is the road). Cameras use
the OpenCV frame (``x`` right, ``y`` down, ``z`` forward). ``cam_to_ego`` (C, 4, 4) maps
camera coordinates to ego coordinates; kornia's ``PinholeCamera`` stores the inverse
(world-to-camera ``extrinsics``).

Image pixel convention: kornia's and OpenCV's, **integer pixel centres**. Pixel ``(i, j)``
(row, column) is centred at ``(u, v) = (j, i)`` and covers ``[j - 0.5, j + 0.5)``; an image of
width ``w`` spans ``u`` in ``[-0.5, w - 0.5]``. Resizing an image by ``s`` maps
``u -> s (u + 0.5) - 0.5``, so :meth:`CameraRig.resized` sets ``fx' = s fx`` and
``cx' = s (cx + 0.5) - 0.5`` (kornia's own ``PinholeCamera.scale`` uses ``cx' = s cx``,
half a pixel off in this convention, so it is not used).

>>> rig = CameraRig.nuscenes(image_size=(90, 160))
>>> rig.names[:3]
('CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_FRONT_LEFT')
>>> uv, valid = rig.project(torch.tensor([[-0.02, 21.7, 1.51]]))  # 20 m ahead of CAM_FRONT
>>> [round(v, 2) for v in uv[0, 0].tolist()], bool(valid[0, 0]), bool(valid[3, 0])
([79.5, 44.5], True, False)
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import torch
from kornia.geometry.camera import PinholeCamera
from kornia.geometry.conversions import quaternion_to_rotation_matrix

from .._checks import check_size

__all__ = ["CameraRig", "NUSCENES_CAMERAS", "AV2_RING_CAMERAS", "AV2_EGO_HEIGHT", "av2_to_geomap", "geomap_to_av2"]

NUSCENES_CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT",
                    "CAM_BACK_RIGHT")
"""nuScenes camera names in the order of the nuScenes/MapTR data pipelines."""

AV2_RING_CAMERAS = ("ring_front_center", "ring_front_left", "ring_front_right", "ring_side_left",
                    "ring_side_right", "ring_rear_left", "ring_rear_right")
"""Argoverse 2 ring cameras, the 7 of MapTR's Argoverse 2 setting."""

AV2_EGO_HEIGHT = 0.33
"""Height (m) of the Argoverse 2 ego origin (rear axle centre) above the road. Measured on an
Argoverse 2 sensor log (7fab2350-7eaf-3b7e-a39d-6937a4c1bede): the ego pose's z minus the
ground-height surface under it is 0.29 to 0.37 m along its 16 s drive (float16 surface,
0.06 m steps)."""

# Real nuScenes calibration (scene-0061, rounded): position (m) in the nuScenes ego frame
# (x forward, y left, z up, rear axle on the ground), yaw (deg, counter-clockwise from
# forward), fx at 1600 x 900. Pitch and roll (< 1 deg) are dropped; the principal point is
# put at the image centre.
_NUSCENES = {
    "CAM_FRONT": ((1.70, 0.02, 1.51), 0.0, 1266.4),
    "CAM_FRONT_RIGHT": ((1.55, -0.49, 1.50), -55.0, 1260.8),
    "CAM_FRONT_LEFT": ((1.52, 0.49, 1.51), 55.0, 1272.6),
    "CAM_BACK": ((0.03, 0.00, 1.58), 180.0, 809.2),
    "CAM_BACK_LEFT": ((1.04, 0.48, 1.56), 110.0, 1256.7),
    "CAM_BACK_RIGHT": ((1.05, -0.48, 1.56), -110.0, 1259.5),
}


def av2_to_geomap(dtype=torch.float64) -> torch.Tensor:
    """The 4 x 4 rotation ``geomap ego <- AV2 (or nuScenes) ego``: ``x_g = -y``, ``y_g = x``.

    Example:
        >>> (av2_to_geomap() @ torch.tensor([1.0, 0.0, 0.0, 1.0], dtype=torch.float64)).tolist()
        [0.0, 1.0, 0.0, 1.0]
    """
    m = torch.zeros(4, 4, dtype=dtype)
    m[0, 1] = -1.0
    m[1, 0] = 1.0
    m[2, 2] = 1.0
    m[3, 3] = 1.0
    return m


def geomap_to_av2(dtype=torch.float64) -> torch.Tensor:
    """The inverse of :func:`av2_to_geomap` (``x = y_g``, ``y = -x_g``).

    Example:
        >>> (geomap_to_av2() @ av2_to_geomap()).equal(torch.eye(4, dtype=torch.float64))
        True
    """
    return av2_to_geomap(dtype).T.contiguous()


def _look_rotation(yaw_deg: float, pitch_deg: float = 0.0, dtype=torch.float64) -> torch.Tensor:
    """Rotation ``geomap ego <- OpenCV camera`` for a camera looking along ``yaw`` (counter-clockwise
    from forward, seen from above) tilted down by ``pitch``: columns are the camera x, y, z axes."""
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    # forward in geomap: +y; counter-clockwise (towards the left, -x) by yaw
    fwd = torch.tensor([-math.sin(yaw) * math.cos(pitch), math.cos(yaw) * math.cos(pitch), -math.sin(pitch)],
                       dtype=dtype)
    right = torch.tensor([math.cos(yaw), math.sin(yaw), 0.0], dtype=dtype)
    down = torch.linalg.cross(fwd, right)
    return torch.stack([right, down, fwd], dim=1)


def _check_matrix(x, name, tail, batch=None):
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor of shape (C, {', '.join(map(str, tail))}), "
                        f"got {type(x).__name__}")
    if not x.dtype.is_floating_point:
        raise TypeError(f"{name}: expected a float tensor, got dtype {x.dtype}")
    if x.dim() != 1 + len(tail) or tuple(x.shape[1:]) != tuple(tail) or (batch is not None and x.shape[0] != batch):
        want = f"({batch if batch is not None else 'C'}, {', '.join(map(str, tail))})"
        raise ValueError(f"{name}: expected shape {want}, got shape {tuple(x.shape)}")
    if x.numel() and not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name}: expected finite values")
    return x


AV2_INTRINSICS_COLUMNS = ("sensor_name", "fx_px", "fy_px", "cx_px", "cy_px", "height_px", "width_px")
AV2_EXTRINSICS_COLUMNS = ("sensor_name", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")


def _read_av2_calibration(calibration_dir):
    """The ``intrinsics`` and ``egovehicle_SE3_sensor`` tables of an Argoverse 2 log's
    ``calibration/`` folder (or of the log folder holding it), as column dicts, checked: every
    column present and finite (:func:`geomap._io.read_table` names the file and the column),
    focal lengths and image sizes > 0, unit quaternions (the file and the camera named)."""
    from geomap._io import FileFormatError, read_table

    d = Path(calibration_dir)
    if (d / "calibration").is_dir():
        d = d / "calibration"
    for f in ("intrinsics.feather", "egovehicle_SE3_sensor.feather"):
        if not (d / f).is_file():
            raise FileNotFoundError(f"calibration_dir: expected {f} in {d}, not found")
    ip, ep = d / "intrinsics.feather", d / "egovehicle_SE3_sensor.feather"
    intr = read_table(ip, AV2_INTRINSICS_COLUMNS, numeric=AV2_INTRINSICS_COLUMNS[1:])
    extr = read_table(ep, AV2_EXTRINSICS_COLUMNS, numeric=AV2_EXTRINSICS_COLUMNS[1:])
    for i, name in enumerate(intr["sensor_name"]):
        for col in ("fx_px", "fy_px", "height_px", "width_px"):
            if not intr[col][i] > 0:
                raise FileFormatError(f"{ip}, camera {name!r}: column {col!r}: expected a value > 0, got "
                                      f"{intr[col][i]}")
    for i, name in enumerate(extr["sensor_name"]):
        q = [float(extr[k][i]) for k in ("qw", "qx", "qy", "qz")]
        norm = sum(v * v for v in q) ** 0.5
        if not abs(norm - 1.0) < 0.1:
            raise FileFormatError(f"{ep}, camera {name!r}: expected a unit quaternion (qw, qx, qy, qz), got {q} "
                                  f"(norm {norm:.3g})")
    return ({k: list(v) for k, v in intr.items()}, {k: list(v) for k, v in extr.items()})


class CameraRig:
    """A batch of ``C`` named pinhole cameras sharing one image size.

    Args:
        names: ``C`` camera names.
        intrinsics: ``(C, 3, 3)`` matrices ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` for
            ``image_size`` (integer pixel centres, see the module docstring).
        cam_to_ego: ``(C, 4, 4)`` rigid transforms, OpenCV camera -> geomap ego frame.
        image_size: ``(h, w)`` of every camera image.

    Example:
        >>> K = torch.tensor([[[100.0, 0, 49.5], [0, 100.0, 24.5], [0, 0, 1]]])
        >>> T = torch.eye(4)[None]
        >>> T[0, :3, :3] = torch.tensor([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # looks along +y
        >>> rig = CameraRig(["cam"], K, T, (50, 100))
        >>> rig.project(torch.tensor([[1.0, 10.0, 0.0]]))[0].tolist()
        [[[59.5, 24.5]]]
    """

    def __init__(self, names: Sequence[str], intrinsics: torch.Tensor, cam_to_ego: torch.Tensor,
                 image_size: tuple[int, int]):
        names = tuple(str(n) for n in names)
        if not names:
            raise ValueError("names: expected at least one camera name, got none")
        if len(set(names)) != len(names):
            raise ValueError(f"names: expected unique camera names, got {names}")
        c = len(names)
        _check_matrix(intrinsics, "intrinsics", (3, 3), c)
        _check_matrix(cam_to_ego, "cam_to_ego", (4, 4), c)
        if cam_to_ego.dtype != intrinsics.dtype or cam_to_ego.device != intrinsics.device:
            raise ValueError(f"cam_to_ego: expected dtype {intrinsics.dtype} on {intrinsics.device} (as intrinsics), "
                             f"got {cam_to_ego.dtype} on {cam_to_ego.device}")
        rot = cam_to_ego[:, :3, :3].double()
        eye = torch.eye(3, dtype=torch.float64, device=rot.device)
        if float((rot.transpose(1, 2) @ rot - eye).abs().max()) > 1e-4 or bool((torch.det(rot) < 0).any()):
            raise ValueError("cam_to_ego: expected rigid transforms (orthonormal rotation blocks with det +1)")
        self.names = names
        self.intrinsics = intrinsics
        self.cam_to_ego = cam_to_ego
        self.image_size = check_size(image_size, "image_size")

    # -- constructors ---------------------------------------------------------------------
    @classmethod
    def nuscenes(cls, image_size: tuple[int, int] = (900, 1600), *, dtype=torch.float32,
                 device=None) -> "CameraRig":
        """The nuScenes six-camera layout (real calibration of scene-0061, rounded).

        Cameras about 1.5 m above the road, yaws 0, -55, +55, 180, +110, -110 degrees
        (counter-clockwise from forward), level, fx about 1266 px at 1600 x 900 (809 px for
        ``CAM_BACK``), principal point at the image centre. The ego origin is the nuScenes
        ego origin (rear axle, on the road).

        Args:
            image_size: ``(h, w)``; the intrinsics are scaled from 1600 x 900.
            dtype: floating dtype of the matrices.
            device: device of the matrices.

        Returns:
            A rig with cameras :data:`NUSCENES_CAMERAS`.

        Example:
            >>> rig = CameraRig.nuscenes(image_size=(450, 800))
            >>> round(float(rig.intrinsics[0, 0, 0]), 1), rig.intrinsics[0, :2, 2].tolist()
            (633.2, [399.5, 224.5])
        """
        h, w = check_size(image_size, "image_size")
        ks, ts = [], []
        to_g = av2_to_geomap()
        for name in NUSCENES_CAMERAS:
            pos, yaw, fx = _NUSCENES[name]
            k = torch.tensor([[fx, 0.0, (1600 - 1) / 2], [0.0, fx, (900 - 1) / 2], [0.0, 0.0, 1.0]],
                             dtype=torch.float64)
            t = torch.eye(4, dtype=torch.float64)
            t[:3, :3] = _look_rotation(yaw)
            t[:3, 3] = (to_g @ torch.tensor([*pos, 1.0], dtype=torch.float64))[:3]
            ks.append(k)
            ts.append(t)
        rig = cls(NUSCENES_CAMERAS, torch.stack(ks), torch.stack(ts), (900, 1600))
        return rig.resized((h, w)).to(device, dtype)

    @classmethod
    def from_av2(cls, calibration_dir, cameras: Sequence[str] | None = None,
                 image_size: tuple[int, int] | None = None, *, ego_height: float = AV2_EGO_HEIGHT,
                 dtype=torch.float32, device=None) -> "CameraRig":
        """Argoverse 2 cameras from a log's ``calibration/`` folder.

        Reads ``intrinsics.feather`` (fx, fy, cx, cy, k1..k3, height, width) and
        ``egovehicle_SE3_sensor.feather`` (sensor -> AV2 ego, quaternion ``qw qx qy qz`` and
        translation). AV2 ego (x forward, y left, origin at the rear axle) is turned into the
        geomap ego frame (``x_g = -y``, ``y_g = x``) and lowered to the road by
        ``ego_height``. **Radial distortion (k1, k2, k3) is ignored**: the rig is the ideal
        pinhole of the rectified image; the AV2 ring cameras bend straight lines by up to tens
        of pixels at the image corners, so lifting raw AV2 images with this rig is only exact
        near the principal point.

        Args:
            calibration_dir: the ``calibration`` folder (or the log folder containing it).
            cameras: camera names, default the 7 ring cameras :data:`AV2_RING_CAMERAS`.
            image_size: ``(h, w)`` of the rig. Default: the native size when all chosen cameras
                share it, else the most common native size; every camera of another size is
                rescaled to it (``fx != fy`` then, the portrait front camera is squeezed).
            ego_height: height (m) of the AV2 ego origin above the road.
            dtype: floating dtype of the matrices.
            device: device of the matrices.

        Returns:
            The rig, cameras in the order of ``cameras``.

        Example:
            A forward camera (OpenCV axes in AV2 ego: x -> -y, y -> -z, z -> x) 1.6 m ahead of
            the rear axle and 1.4 m above it; a point 10 m in front of it at its height lands on
            the principal point, one metre to the right 100 px (fx / 10) to the right of it:

            >>> import tempfile, pyarrow as pa, pyarrow.feather as feather
            >>> cam = {"sensor_name": ["ring_front_center"]}
            >>> with tempfile.TemporaryDirectory() as d:
            ...     feather.write_feather(pa.table(dict(cam, fx_px=[1e3], fy_px=[1e3], cx_px=[775.0], cy_px=[1023.0],
            ...                                         width_px=[1550], height_px=[2048])), f"{d}/intrinsics.feather")
            ...     feather.write_feather(pa.table(dict(cam, qw=[0.5], qx=[-0.5], qy=[0.5], qz=[-0.5], tx_m=[1.6],
            ...                                         ty_m=[0.0], tz_m=[1.4])), f"{d}/egovehicle_SE3_sensor.feather")
            ...     rig = CameraRig.from_av2(d, cameras=["ring_front_center"])
            >>> rig.names, rig.image_size
            (('ring_front_center',), (2048, 1550))
            >>> z = 1.4 + AV2_EGO_HEIGHT  # the camera's height above the road
            >>> uv, valid = rig.project(torch.tensor([[0.0, 11.6, z], [1.0, 11.6, z]]))
            >>> [[round(v, 1) for v in p] for p in uv[0].tolist()], valid.tolist()
            ([[775.0, 1023.0], [875.0, 1023.0]], [[True, True]])
        """
        intr, extr = _read_av2_calibration(calibration_dir)
        cameras = tuple(AV2_RING_CAMERAS if cameras is None else cameras)
        if not cameras:
            raise ValueError("cameras: expected at least one camera name, got none")
        iname, ename = list(intr["sensor_name"]), list(extr["sensor_name"])
        for c in cameras:
            if c not in iname or c not in ename:
                raise ValueError(f"cameras: {c!r} is not in the calibration; available: {sorted(set(iname) & set(ename))}")
        sizes = [(int(intr["height_px"][iname.index(c)]), int(intr["width_px"][iname.index(c)])) for c in cameras]
        if image_size is None:
            image_size = max(set(sizes), key=sizes.count)
        h, w = check_size(image_size, "image_size")
        to_g = av2_to_geomap()
        ks, ts = [], []
        for c, (h0, w0) in zip(cameras, sizes):
            i = iname.index(c)
            sx, sy = w / w0, h / h0
            ks.append(torch.tensor([[intr["fx_px"][i] * sx, 0.0, (intr["cx_px"][i] + 0.5) * sx - 0.5],
                                    [0.0, intr["fy_px"][i] * sy, (intr["cy_px"][i] + 0.5) * sy - 0.5],
                                    [0.0, 0.0, 1.0]], dtype=torch.float64))
            e = ename.index(c)
            q = torch.tensor([extr[k][e] for k in ("qw", "qx", "qy", "qz")], dtype=torch.float64)
            t = torch.eye(4, dtype=torch.float64)
            t[:3, :3] = quaternion_to_rotation_matrix(q / q.norm())
            t[:3, 3] = torch.tensor([extr["tx_m"][e], extr["ty_m"][e], extr["tz_m"][e] + ego_height],
                                    dtype=torch.float64)
            ts.append(to_g @ t)
        return cls(cameras, torch.stack(ks), torch.stack(ts), (h, w)).to(device, dtype)

    # -- properties -----------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        return (f"CameraRig({list(self.names)}, image_size={self.image_size}, dtype={self.dtype}, "
                f"device={self.device})")

    @property
    def dtype(self) -> torch.dtype:
        return self.intrinsics.dtype

    @property
    def device(self) -> torch.device:
        return self.intrinsics.device

    @property
    def ego_to_cam(self) -> torch.Tensor:
        """``(C, 4, 4)``: geomap ego -> camera (kornia's ``extrinsics``), the rigid inverse."""
        r = self.cam_to_ego[:, :3, :3]
        t = self.cam_to_ego[:, :3, 3:]
        out = torch.zeros_like(self.cam_to_ego)
        out[:, :3, :3] = r.transpose(1, 2)
        out[:, :3, 3:] = -r.transpose(1, 2) @ t
        out[:, 3, 3] = 1.0
        return out

    @property
    def centres(self) -> torch.Tensor:
        """``(C, 3)`` camera centres in the ego frame (metres)."""
        return self.cam_to_ego[:, :3, 3]

    @property
    def cameras(self) -> PinholeCamera:
        """The rig as one batched kornia ``PinholeCamera`` (batch = cameras)."""
        c = len(self)
        k4 = torch.eye(4, dtype=self.dtype, device=self.device).repeat(c, 1, 1)
        k4[:, :3, :3] = self.intrinsics
        h, w = self.image_size
        return PinholeCamera(k4, self.ego_to_cam, torch.full((c,), float(h), dtype=self.dtype, device=self.device),
                             torch.full((c,), float(w), dtype=self.dtype, device=self.device))

    # -- derived rigs ---------------------------------------------------------------------
    def to(self, device=None, dtype=None) -> "CameraRig":
        """A copy on ``device`` with floating ``dtype`` (``None`` keeps the current one).

        Example:
            >>> CameraRig.nuscenes((9, 16)).to(dtype=torch.float64).dtype
            torch.float64
        """
        if dtype is not None and not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise TypeError(f"dtype: expected a floating torch.dtype, got {dtype!r}")
        kw = {"device": device, "dtype": dtype}
        return CameraRig(self.names, self.intrinsics.to(**kw), self.cam_to_ego.to(**kw), self.image_size)

    def resized(self, image_size: tuple[int, int]) -> "CameraRig":
        """The same cameras for images resized to ``(h, w)`` (intrinsics scaled, integer centres).

        Example:
            >>> rig = CameraRig.nuscenes((900, 1600)).resized((450, 800))
            >>> rig.image_size, rig.intrinsics[0, 0, 2].item()
            ((450, 800), 399.5)
        """
        h, w = check_size(image_size, "image_size")
        h0, w0 = self.image_size
        sx, sy = w / w0, h / h0
        k = self.intrinsics.clone()
        k[:, 0, 0] *= sx
        k[:, 0, 1] *= sx
        k[:, 1, 1] *= sy
        k[:, 0, 2] = (k[:, 0, 2] + 0.5) * sx - 0.5
        k[:, 1, 2] = (k[:, 1, 2] + 0.5) * sy - 0.5
        return CameraRig(self.names, k, self.cam_to_ego.clone(), (h, w))

    def select(self, names: Sequence[str]) -> "CameraRig":
        """A rig with a subset of the cameras, in the order of ``names``.

        Example:
            >>> CameraRig.nuscenes((9, 16)).select(["CAM_BACK"]).names
            ('CAM_BACK',)
        """
        idx = []
        for n in names:
            if n not in self.names:
                raise ValueError(f"names: {n!r} is not a camera of this rig {list(self.names)}")
            idx.append(self.names.index(n))
        i = torch.tensor(idx, device=self.device)
        return CameraRig([self.names[j] for j in idx], self.intrinsics[i], self.cam_to_ego[i], self.image_size)

    # -- projection -----------------------------------------------------------------------
    def project(self, points: torch.Tensor, *, near: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor]:
        """Project ego-frame points into every camera (kornia ``PinholeCamera.project``).

        Args:
            points: ``(N, 3)`` points in the geomap ego frame (x right, y forward, z up), metres.
            near: smallest camera depth (m) counted as in front of the camera.

        Returns:
            ``uv`` ``(C, N, 2)`` pixel coordinates (integer pixel centres; meaningless where not
            valid, but finite) and ``valid`` ``(C, N)`` bool: depth > ``near`` and
            ``-0.5 <= u <= w - 0.5``, ``-0.5 <= v <= h - 0.5``.

        Example:
            >>> rig = CameraRig.nuscenes((900, 1600))
            >>> uv, ok = rig.project(torch.tensor([[0.0, 10.0, 0.0], [0.0, -10.0, 0.0]]))
            >>> ok[0].tolist(), ok[3].tolist()
            ([True, False], [False, True])
        """
        if not isinstance(points, torch.Tensor) or not points.dtype.is_floating_point:
            raise TypeError(f"points: expected a float torch.Tensor of shape (N, 3), got "
                            f"{getattr(points, 'dtype', type(points).__name__)}")
        if points.dim() != 2 or points.shape[1] != 3:
            raise ValueError(f"points: expected shape (N, 3), got shape {tuple(points.shape)}")
        if points.device != self.device:
            raise ValueError(f"points: expected a tensor on {self.device} (the rig's device), got {points.device}")
        if points.numel() and not bool(torch.isfinite(points).all()):
            raise ValueError("points: expected finite values")
        pts = points.to(self.dtype)
        c = len(self)
        e = self.ego_to_cam
        depth = (pts @ e[:, 2, :3].T + e[:, 2, 3]).T  # (C, N)
        front = depth > near
        # points behind/at the camera are projected at a dummy depth: finite, flagged invalid
        if points.shape[0] == 0:
            uv = pts.new_zeros(c, 0, 2)
        else:
            uv = self.cameras.project(pts.expand(c, -1, -1))
            uv = torch.where(front[..., None], uv, torch.zeros_like(uv))
        h, w = self.image_size
        inside = (uv[..., 0] >= -0.5) & (uv[..., 0] <= w - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] <= h - 0.5)
        return uv, front & inside
