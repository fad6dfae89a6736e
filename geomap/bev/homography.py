"""Ground-plane homographies between a BEV :class:`~geomap.render.Canvas` and camera images.

For the plane ``z = h`` of the ego frame, a ground point ``(x, y, h)`` reaches camera pixels by
``K (R (x, y, h)^T + t) = K [r1 r2 (h r3 + t)] (x, y, 1)^T`` with ``[R | t]`` the ego -> camera
transform: the classical ``H = K [r1 r2 t']``. It is composed with the canvas map from BEV
pixel indices to metres. BEV pixels follow kornia's integer-centre convention here: BEV pixel
``(i, j)`` (row ``i`` along ``y``, column ``j`` along ``x``) is the point ``(j, i)``, which the
Canvas places at metres ``(x_min + (j + 0.5) sx, y_min + (i + 0.5) sy)`` (its ``+0.5`` centre
rule). Row 0 is ``y_min`` (no flip), as everywhere in geomap.

>>> from geomap.render.canvas import Canvas
>>> from geomap.bev.rig import CameraRig
>>> H = ground_homographies(CameraRig.nuscenes((90, 160)), Canvas())
>>> H.shape
torch.Size([6, 3, 3])
"""
from __future__ import annotations

import torch

from ..render.canvas import Canvas
from .rig import CameraRig

__all__ = ["ground_homographies", "canvas_to_metres", "ground_points"]


def _check_rig_canvas(rig, canvas):
    if not isinstance(rig, CameraRig):
        raise TypeError(f"rig: expected a CameraRig, got {type(rig).__name__}")
    if not isinstance(canvas, Canvas):
        raise TypeError(f"canvas: expected a Canvas, got {type(canvas).__name__}")


def _check_height(height):
    if isinstance(height, bool) or not isinstance(height, (int, float)):
        raise TypeError(f"height: expected a real number (metres), got {type(height).__name__} {height!r}")
    height = float(height)
    if height != height or abs(height) == float("inf"):
        raise ValueError(f"height: expected a finite number, got {height!r}")
    return height


def canvas_to_metres(canvas: Canvas, dtype=torch.float64, device=None) -> torch.Tensor:
    """The ``(3, 3)`` affine map BEV pixel index ``(j, i, 1)`` -> ground metres ``(x, y, 1)``.

    Args:
        canvas: the BEV canvas.
        dtype: floating dtype of the result.
        device: device of the result.

    Returns:
        ``(3, 3)`` matrix ``[[sx, 0, x_min + sx / 2], [0, sy, y_min + sy / 2], [0, 0, 1]]``.

    Example:
        >>> canvas_to_metres(Canvas(height=2, width=2)).tolist()
        [[15.0, 0.0, -7.5], [0.0, 30.0, -15.0], [0.0, 0.0, 1.0]]
    """
    if not isinstance(canvas, Canvas):
        raise TypeError(f"canvas: expected a Canvas, got {type(canvas).__name__}")
    sx, sy = canvas.metres_per_pixel
    return torch.tensor([[sx, 0.0, canvas.x_range[0] + 0.5 * sx],
                         [0.0, sy, canvas.y_range[0] + 0.5 * sy],
                         [0.0, 0.0, 1.0]], dtype=dtype, device=device)


def ground_homographies(rig: CameraRig, canvas: Canvas, height: float = 0.0) -> torch.Tensor:
    """Per camera, the homography BEV pixel -> image pixel for the plane ``z = height``.

    Built from the rig's kornia ``PinholeCamera`` (its ``intrinsics`` and world-to-camera
    ``extrinsics``): ``H = K [r1 r2 (height r3 + t)] A`` with ``A`` = :func:`canvas_to_metres`.
    Valid only for ground points in front of the camera: the homography also maps points
    behind it (a projective map does not know the sign of the depth), see
    :func:`ground_points` for the depth.

    Args:
        rig: ``C`` cameras.
        canvas: the BEV canvas.
        height: the plane's height in the ego frame (metres).

    Returns:
        ``(C, 3, 3)`` homographies (rig dtype and device), BEV pixel ``(j, i, 1)`` -> image ``(u, v, w)``.

    Example:
        >>> rig = CameraRig.nuscenes((900, 1600)).to(dtype=torch.float64)
        >>> c = Canvas()
        >>> H = ground_homographies(rig, c)
        >>> uv = (H[0] @ torch.tensor([63.5, 127.5 + 64, 1.0], dtype=torch.float64))  # (0, 15) m
        >>> (uv[:2] / uv[2]).round().tolist()
        [801.0, 593.0]
    """
    _check_rig_canvas(rig, canvas)
    height = _check_height(height)
    cams = rig.cameras
    k = cams.intrinsics[:, :3, :3]
    e = cams.extrinsics
    plane = torch.stack([e[:, :3, 0], e[:, :3, 1], height * e[:, :3, 2] + e[:, :3, 3]], dim=-1)  # (C, 3, 3)
    a = canvas_to_metres(canvas, rig.dtype, rig.device)
    return k @ plane @ a


def ground_points(rig: CameraRig, canvas: Canvas, height: float = 0.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every BEV pixel centre at ``z = height`` projected into every camera.

    Args:
        rig: ``C`` cameras.
        canvas: the ``H x W`` BEV canvas.
        height: plane height (metres).

    Returns:
        ``uv`` ``(C, H, W, 2)`` image pixels (finite, arbitrary where not valid), ``depth``
        ``(C, H, W)`` camera-frame z, ``valid`` ``(C, H, W)`` bool (in front and inside the image).

    Example:
        >>> uv, depth, valid = ground_points(CameraRig.nuscenes((90, 160)), Canvas(height=8, width=4))
        >>> uv.shape, valid.any(0).sum().item()  # the 4 cells next to the car are unseen
        (torch.Size([6, 8, 4, 2]), 28)
    """
    _check_rig_canvas(rig, canvas)
    height = _check_height(height)
    xy = canvas.pixel_centres(dtype=rig.dtype, device=rig.device).reshape(-1, 2)
    pts = torch.cat([xy, xy.new_full((xy.shape[0], 1), height)], dim=1)
    uv, valid = rig.project(pts)
    e = rig.ego_to_cam
    depth = (pts @ e[:, 2, :3].T + e[:, 2, 3]).T
    hh, ww = canvas.size
    c = len(rig)
    return uv.reshape(c, hh, ww, 2), depth.reshape(c, hh, ww), valid.reshape(c, hh, ww)

