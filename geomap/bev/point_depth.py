"""LiDAR points seen from the cameras: a sparse depth image per camera.

:func:`points_depth` projects ego-frame points (a LiDAR sweep) into every camera of a
:class:`~geomap.bev.CameraRig` (:meth:`~geomap.bev.CameraRig.project`) and keeps per pixel
the nearest camera depth (the camera-frame ``z``, the convention of the synthetic views'
depth), ``inf`` where no point lands: BEVDepth's depth supervision from LiDAR, for samples
whose views were not rendered (real sensor samples).

>>> import torch
>>> from geomap.bev import CameraRig
>>> rig = CameraRig.nuscenes((9, 16))
>>> d = points_depth(torch.tensor([[0.0, 10.0, 0.0], [0.0, 20.0, 0.0]]), rig)
>>> d.shape, [round(v, 2) for v in d[0][torch.isfinite(d[0])].tolist()]  # the front camera, 1.7 m ahead
(torch.Size([6, 1, 9, 16]), [18.3, 8.3])
"""
from __future__ import annotations

import numpy as np
import torch

from .._checks import check_point_cloud

__all__ = ["points_depth"]


def points_depth(points, rig) -> torch.Tensor:
    """``(C, 1, h, w)`` float32: per pixel of every camera the nearest camera depth (m) of the
    points that project into it, ``inf`` where none does.

    Args:
        points: ``(N, >=3)`` ego-frame points ``(x, y, z, ...)`` (metres; extra columns such as
            intensity ignored), a tensor or an array.
        rig: the :class:`~geomap.bev.CameraRig` (``C`` cameras of ``image_size`` ``(h, w)``).

    Raises:
        TypeError / ValueError: ``points`` not an ``(N, >=3)`` finite tensor or array.

    Example:
        >>> import numpy as np
        >>> from geomap.bev import CameraRig
        >>> bool(torch.isinf(points_depth(np.zeros((0, 3)), CameraRig.nuscenes((9, 16)))).all())
        True
    """
    p = torch.from_numpy(check_point_cloud(points)).to(rig.dtype)
    h, w = rig.image_size
    c = len(rig)
    out = np.full((c, h * w), np.inf)
    if len(p):
        uv, ok = rig.project(p.to(rig.device))
        e = rig.ego_to_cam
        depth = (p.to(e.device) @ e[:, 2, :3].T + e[:, 2, 3]).T  # (C, N) camera z
        px = torch.round(uv).long()
        # project's valid range is -0.5 <= u <= w - 0.5: the far edge rounds to w, the last pixel's
        px[..., 0] = px[..., 0].clamp(0, w - 1)
        px[..., 1] = px[..., 1].clamp(0, h - 1)
        px, ok, depth = px.cpu().numpy(), ok.cpu().numpy(), depth.detach().cpu().numpy()
        for k in range(c):
            idx = px[k, ok[k], 1] * w + px[k, ok[k], 0]
            np.minimum.at(out[k], idx, depth[k, ok[k]])
    return torch.from_numpy(out.reshape(c, 1, h, w).astype(np.float32))
