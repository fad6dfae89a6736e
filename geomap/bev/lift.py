"""Inverse perspective mapping (cameras -> BEV), its inverse, and the model's feature lifter.

* :func:`lift_to_bev` warps every camera image onto the BEV canvas with
  ``kornia.geometry.transform.warp_perspective`` and the ground homographies of
  :mod:`geomap.bev.homography`, then fuses the cameras.
* :func:`render_ground` is the inverse: the BEV image seen by each camera, as if painted on
  the plane ``z = height`` (black above the horizon and outside the canvas).
* :class:`FeatureLifter` is the differentiable lifting of the model: BEV grid points at one or
  more heights are projected into every camera and image features are sampled there with
  ``grid_sample``.

**Fusion** (both :func:`lift_to_bev` and :class:`FeatureLifter`): the masked mean over the
cameras (and heights) that see a BEV point, i.e. whose projection is in front of the camera
(depth > ``near``) and inside the image ``[-0.5, w - 0.5] x [-0.5, h - 0.5]``. Points no camera
sees are 0 and have coverage 0. Image samples are bilinear with border padding, so a point
seen right at the image edge reads the edge pixel rather than a blend with black.

>>> from geomap.render.canvas import Canvas
>>> rig = CameraRig.nuscenes((45, 80))
>>> bev, cov = lift_to_bev(torch.rand(6, 3, 45, 80), rig, Canvas(height=64, width=32))
>>> bev.shape, cov.shape, 0.9 < float(cov.mean()) <= 1.0
(torch.Size([3, 64, 32]), torch.Size([1, 64, 32]), True)
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from kornia.geometry.transform import warp_perspective
from torch import nn

from .._checks import check_size
from ..render.canvas import Canvas
from .homography import _check_height, _check_rig_canvas, ground_homographies
from .rig import CameraRig

__all__ = ["lift_to_bev", "render_ground", "ground_visibility", "ground_hits", "pixel_rays", "FeatureLifter",
           "check_lift_inputs"]


def _check_image_batch(x, name, expected_batch, expected_hw):
    if not isinstance(x, torch.Tensor) or not x.dtype.is_floating_point:
        raise TypeError(f"{name}: expected a float torch.Tensor of shape ({expected_batch}, F, "
                        f"{expected_hw[0]}, {expected_hw[1]}), got {getattr(x, 'dtype', type(x).__name__)}")
    if x.dim() != 4 or x.shape[0] != expected_batch or tuple(x.shape[2:]) != tuple(expected_hw):
        raise ValueError(f"{name}: expected shape ({expected_batch}, F, {expected_hw[0]}, {expected_hw[1]}), "
                         f"got shape {tuple(x.shape)}")
    if x.numel() and not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name}: expected finite values")


def lift_to_bev(images: torch.Tensor, rig: CameraRig, canvas: Canvas, height: float = 0.0
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp camera images onto the ground plane of a BEV canvas and fuse them.

    Args:
        images: ``(C, F, h, w)`` images of the rig's cameras (``F`` channels, usually 3),
            ``(h, w) == rig.image_size``.
        rig: the ``C`` cameras.
        canvas: the ``H x W`` BEV canvas.
        height: height of the ground plane in the ego frame (metres).

    Returns:
        ``bev`` ``(F, H, W)``: the masked mean over the cameras that see each BEV pixel centre
        (0 where none does) and ``coverage`` ``(1, H, W)`` in ``{0, 1}``.

    Example:
        >>> rig = CameraRig.nuscenes((45, 80))
        >>> bev, cov = lift_to_bev(torch.ones(6, 1, 45, 80), rig, Canvas(height=32, width=16))
        >>> torch.allclose(bev[cov.bool()], torch.tensor(1.0))
        True
    """
    _check_rig_canvas(rig, canvas)
    height = _check_height(height)
    _check_image_batch(images, "images", len(rig), rig.image_size)
    if images.device != rig.device:
        raise ValueError(f"images: expected a tensor on {rig.device} (the rig's device), got {images.device}")
    r = rig.to(dtype=images.dtype)
    h_bev_to_img = ground_homographies(r, canvas, height)
    m = torch.linalg.inv(h_bev_to_img)  # image pixel -> BEV pixel: warp_perspective's src -> dst
    warped = warp_perspective(images, m, canvas.size, mode="bilinear", padding_mode="border", align_corners=True)
    valid = _seen(h_bev_to_img, r.image_size, canvas.size)  # == ground_points(...)[2], no division
    w = valid[:, None].to(images.dtype)
    warped = torch.where(valid[:, None], warped, torch.zeros((), dtype=images.dtype, device=images.device))
    count = w.sum(0)
    bev = warped.sum(0) / count.clamp(min=1.0)
    return bev, (count > 0).to(images.dtype)


def pixel_rays(rig: CameraRig) -> torch.Tensor:
    """Ego-frame ray direction of every camera pixel centre, scaled to unit camera depth.

    Args:
        rig: ``C`` cameras.

    Returns:
        ``(C, h, w, 3)``: ``R K^-1 (u, v, 1)``, so ``centre + t * ray`` has camera depth ``t``.

    Example:
        >>> rays = pixel_rays(CameraRig.nuscenes((9, 16)))
        >>> rays.shape, [round(v, 3) for v in rays[0, 4, 7].tolist()]  # near the centre: forward
        (torch.Size([6, 9, 16, 3]), [-0.0, 1.0, 0.0])
    """
    if not isinstance(rig, CameraRig):
        raise TypeError(f"rig: expected a CameraRig, got {type(rig).__name__}")
    h, w = rig.image_size
    dt, dev = rig.dtype, rig.device
    v, u = torch.meshgrid(torch.arange(h, dtype=dt, device=dev), torch.arange(w, dtype=dt, device=dev), indexing="ij")
    pix = torch.stack([u, v, torch.ones_like(u)], dim=-1).reshape(-1, 3)  # (h w, 3)
    m = rig.cam_to_ego[:, :3, :3] @ torch.linalg.inv(rig.intrinsics)  # (C, 3, 3)
    return (pix @ m.transpose(1, 2)).reshape(len(rig), h, w, 3)


def ground_hits(rig: CameraRig, height: float = 0.0, rays: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Where every pixel ray meets the plane ``z = height``.

    Args:
        rig: ``C`` cameras.
        height: plane height (metres).
        rays: optional precomputed :func:`pixel_rays`.

    Returns:
        ``t`` ``(C, h, w)`` camera depth of the hit (``inf`` where the ray misses the plane in
        front of the camera) and ``xy`` ``(C, h, w, 2)`` the hit in metres (0 where missed).

    Example:
        >>> t, xy = ground_hits(CameraRig.nuscenes((9, 16)))
        >>> bool(torch.isinf(t[0, 0]).all()), bool(torch.isfinite(t[0, -1]).all())
        (True, True)
    """
    height = _check_height(height)
    if rays is None:
        rays = pixel_rays(rig)
    c = rig.centres[:, None, None, :]
    dz = rays[..., 2]
    t = (height - c[..., 2]) / dz  # +-inf or nan where dz == 0
    ok = t > 0  # False for nan; +inf (dz -> 0) is caught below
    t = t.masked_fill_(~ok, float("inf"))
    xy = torch.addcmul(c[..., :2], t.masked_fill(~ok, 0.0)[..., None], rays[..., :2])
    bad = ~torch.isfinite(t)
    t.masked_fill_(bad, float("inf"))
    xy.masked_fill_(bad[..., None], 0.0)
    return t, xy


def ground_visibility(rig: CameraRig, canvas: Canvas, height: float = 0.0) -> torch.Tensor:
    """Per camera pixel, whether its ray meets the plane ``z = height`` in front of the camera
    inside the canvas range.

    Args:
        rig: ``C`` cameras.
        canvas: the BEV canvas.
        height: plane height (metres).

    Returns:
        ``(C, h, w)`` bool.

    Example:
        >>> vis = ground_visibility(CameraRig.nuscenes((90, 160)), Canvas())
        >>> vis.shape, bool(vis[0, -1].all()), bool(vis[0, 0].any())  # bottom row: road; top: sky
        (torch.Size([6, 90, 160]), True, False)
    """
    _check_rig_canvas(rig, canvas)
    height = _check_height(height)
    return _visible(ground_homographies(rig, canvas, height), rig.image_size, canvas.size)


def _affine_rows(m, h, w):
    """The three rows of ``m @ (x, y, 1)`` over the integer grid ``x < w``, ``y < h``: (C, h, w) each."""
    dt, dev = m.dtype, m.device
    x = torch.arange(w, dtype=dt, device=dev)[None, None, :]
    y = torch.arange(h, dtype=dt, device=dev)[None, :, None]
    return [m[:, r, 0, None, None] * x + (m[:, r, 1, None, None] * y + m[:, r, 2, None, None]) for r in range(3)]


def _seen(h_bev_to_img, image_size, canvas_size, near=1e-3):
    """BEV cells whose centre is in front of the camera (depth > near) and inside the image,
    division-free: ``H (j, i, 1) = (u d, v d, d)`` with ``d`` the depth."""
    h, w = image_size
    a, b, d = _affine_rows(h_bev_to_img, *canvas_size)
    return (d > near) & (a >= -0.5 * d) & (a <= (w - 0.5) * d) & (b >= -0.5 * d) & (b <= (h - 0.5) * d)


def _visible(h_bev_to_img, image_size, canvas_size):
    """Pixels whose ground point is in front of the camera and on the canvas, by the inverse
    homography and no division: image ``(u, v, 1)`` maps to BEV ``(a, b, c)`` with ``c = 1 / depth``
    (K's last row is (0, 0, 1)), so the test is ``c > 0`` and ``-0.5 c <= a <= (W - 0.5) c``, same for b."""
    hh, ww = canvas_size
    a, b, c = _affine_rows(torch.linalg.inv(h_bev_to_img), *image_size)
    return ((c > 0) & (a >= -0.5 * c) & (a <= (ww - 0.5) * c) & (b >= -0.5 * c) & (b <= (hh - 0.5) * c))


def render_ground(bev_image: torch.Tensor, rig: CameraRig, canvas: Canvas, height: float = 0.0) -> torch.Tensor:
    """Render a BEV image lying on the plane ``z = height`` into every camera.

    Args:
        bev_image: ``(F, H, W)`` image on ``canvas`` (row 0 = ``y_min``).
        rig: the ``C`` cameras.
        canvas: the BEV canvas of ``bev_image``.
        height: plane height (metres).

    Returns:
        ``(C, F, h, w)``: bilinear samples of the BEV image by ``warp_perspective`` with the ground
        homographies; 0 (black) where the pixel ray misses the plane (above the horizon) or
        meets it outside the canvas.

    Example:
        >>> rig = CameraRig.nuscenes((45, 80))
        >>> imgs = render_ground(torch.ones(3, 64, 32), rig, Canvas(height=64, width=32))
        >>> imgs.shape, float(imgs[0, :, 0].max()), float(imgs[0, :, -1].min())
        (torch.Size([6, 3, 45, 80]), 0.0, 1.0)
    """
    _check_rig_canvas(rig, canvas)
    height = _check_height(height)
    _check_image_batch(bev_image[None] if isinstance(bev_image, torch.Tensor) and bev_image.dim() == 3 else bev_image,
                       "bev_image", 1, canvas.size)
    if bev_image.device != rig.device:
        raise ValueError(f"bev_image: expected a tensor on {rig.device} (the rig's device), got {bev_image.device}")
    return _render_ground(bev_image, rig.to(dtype=bev_image.dtype), canvas, height)[0]


def _render_ground(bev_image, rig, canvas, height):
    """render_ground without checks; also returns the visibility ``(C, h, w)``."""
    m = ground_homographies(rig, canvas, height)  # BEV pixel -> image pixel: src -> dst
    src = bev_image[None].expand(len(rig), -1, -1, -1)
    out = warp_perspective(src, m, rig.image_size, mode="bilinear", padding_mode="border", align_corners=True)
    vis = _visible(m, rig.image_size, canvas.size)
    out = torch.where(vis[:, None], out, torch.zeros((), dtype=out.dtype, device=out.device))  # no NaN leaks
    return out, vis


def check_lift_inputs(features, intrinsics, cam_to_ego, image_size):
    """Validate the inputs of a feature lifter; returns the matrices in the features' dtype.

    Args:
        features: ``(B, C, F, hf, wf)`` float per-camera feature maps.
        intrinsics: ``(B, C, 3, 3)`` on the device of ``features``.
        cam_to_ego: ``(B, C, 4, 4)`` on the device of ``features``.
        image_size: ``(h, w)``.

    Returns:
        ``(intrinsics, cam_to_ego, image_size)``, matrices cast to ``features.dtype``.

    Example:
        >>> k, t, size = check_lift_inputs(torch.zeros(1, 2, 4, 3, 5), torch.eye(3).expand(1, 2, 3, 3),
        ...                                torch.eye(4).expand(1, 2, 4, 4), (48, 80))
        >>> k.shape, size
        (torch.Size([1, 2, 3, 3]), (48, 80))
    """
    if not isinstance(features, torch.Tensor) or not features.dtype.is_floating_point:
        raise TypeError(f"features: expected a float torch.Tensor of shape (B, C, F, hf, wf), got "
                        f"{getattr(features, 'dtype', type(features).__name__)}")
    if features.dim() != 5:
        raise ValueError(f"features: expected shape (B, C, F, hf, wf), got shape {tuple(features.shape)}")
    b, c = features.shape[:2]
    for name, x, tail in (("intrinsics", intrinsics, (3, 3)), ("cam_to_ego", cam_to_ego, (4, 4))):
        if not isinstance(x, torch.Tensor) or not x.dtype.is_floating_point:
            raise TypeError(f"{name}: expected a float torch.Tensor of shape ({b}, {c}, {tail[0]}, {tail[1]}), "
                            f"got {getattr(x, 'dtype', type(x).__name__)}")
        if tuple(x.shape) != (b, c, *tail):
            raise ValueError(f"{name}: expected shape ({b}, {c}, {tail[0]}, {tail[1]}) (B, C of features), "
                             f"got shape {tuple(x.shape)}")
        if x.device != features.device:
            raise ValueError(f"{name}: expected a tensor on {features.device} (the device of features), "
                             f"got {x.device}")
    image_size = check_size(image_size, "image_size")
    return intrinsics.to(features.dtype), cam_to_ego.to(features.dtype), image_size


class FeatureLifter(nn.Module):
    """Differentiable lifting of multi-camera image features onto a BEV grid (no parameters).

    Every BEV pixel centre of ``canvas`` at every height of ``heights`` is projected into every
    camera; the features are sampled there by ``grid_sample`` (bilinear, ``align_corners=False``,
    border padding) in normalized image coordinates ``(2 u + 1) / w - 1``, ``(2 v + 1) / h - 1``
    (integer pixel centres of an image of ``image_size``), so features of any stride covering
    the image work with the intrinsics of the full image. The result is the masked mean over
    the (camera, height) pairs that see the point (in front, inside the image).

    Args:
        canvas: the BEV canvas ``H x W``.
        heights: plane heights (metres) of the pillar of sample points above each BEV cell.
        near: smallest camera depth (m) counted as in front.

    Example:
        >>> rig = CameraRig.nuscenes((64, 112))
        >>> lifter = FeatureLifter(Canvas(height=50, width=25), heights=(0.0, 1.0))
        >>> feats = torch.rand(2, 6, 8, 16, 28)  # stride 4
        >>> K, T = rig.intrinsics.expand(2, -1, -1, -1), rig.cam_to_ego.expand(2, -1, -1, -1)
        >>> bev, cov = lifter(feats, K, T, rig.image_size)
        >>> bev.shape, cov.shape
        (torch.Size([2, 8, 50, 25]), torch.Size([2, 1, 50, 25]))
    """

    def __init__(self, canvas: Canvas, heights: Sequence[float] = (0.0,), near: float = 1e-3):
        super().__init__()
        if not isinstance(canvas, Canvas):
            raise TypeError(f"canvas: expected a Canvas, got {type(canvas).__name__}")
        if isinstance(heights, (int, float)):
            heights = (heights,)
        heights = tuple(_check_height(h) for h in heights)
        if not heights:
            raise ValueError("heights: expected at least one height, got none")
        self.canvas = canvas
        self.heights = heights
        self.near = float(near)

    def extra_repr(self) -> str:
        return f"canvas={self.canvas}, heights={self.heights}"

    def grid_points(self, dtype=torch.float32, device=None) -> torch.Tensor:
        """``(Z, H, W, 3)`` ego-frame sample points: BEV pixel centres at every height.

        Example:
            >>> FeatureLifter(Canvas(height=4, width=2), (0.0, 2.0)).grid_points()[1, 0, 0].tolist()
            [-7.5, -22.5, 2.0]
        """
        xy = self.canvas.pixel_centres(dtype=dtype, device=device)
        z = torch.tensor(self.heights, dtype=dtype, device=device)
        hh, ww = self.canvas.size
        return torch.cat([xy.expand(len(self.heights), -1, -1, -1),
                          z[:, None, None, None].expand(-1, hh, ww, 1)], dim=-1)

    def sampling_grid(self, intrinsics: torch.Tensor, cam_to_ego: torch.Tensor, image_size: tuple[int, int],
                      surface: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalized sample locations and validity of every grid point in every camera.

        Args:
            intrinsics: ``(B, C, 3, 3)`` for ``image_size``.
            cam_to_ego: ``(B, C, 4, 4)`` camera -> geomap ego.
            image_size: ``(h, w)``.
            surface: optional ``(B, H, W)`` ground height (m) of every BEV cell of every sample;
                it replaces ``heights`` (one sample point per cell, ``Z = 1``).

        Returns:
            ``grid`` ``(B, C, Z, H, W, 2)`` in ``[-1, 1]`` where valid (0 elsewhere) and
            ``valid`` ``(B, C, Z, H, W)`` bool.
        """
        h, w = image_size
        b, c = intrinsics.shape[:2]
        r = cam_to_ego[..., :3, :3]
        t = cam_to_ego[..., :3, 3]
        if surface is None:
            pts = self.grid_points(intrinsics.dtype, intrinsics.device).reshape(1, 1, -1, 3)  # (1, 1, P, 3)
            z_n = len(self.heights)
        else:
            xy = self.canvas.pixel_centres(dtype=intrinsics.dtype, device=intrinsics.device)
            pts = torch.cat([xy.expand(b, -1, -1, -1), surface.to(intrinsics.dtype)[..., None]], -1)
            pts, z_n = pts.reshape(b, 1, -1, 3), 1
        # ego -> camera: R^T (p - t)
        cam = torch.einsum("bcji,bcpj->bcpi", r, pts - t[:, :, None, :])  # (B, C, P, 3)
        z = cam[..., 2]
        front = z > self.near
        zs = torch.where(front, z, torch.ones_like(z))
        pix = torch.einsum("bcij,bcpj->bcpi", intrinsics, cam / zs[..., None])
        gx = (2.0 * pix[..., 0] + 1.0) / w - 1.0
        gy = (2.0 * pix[..., 1] + 1.0) / h - 1.0
        grid = torch.stack([gx, gy], dim=-1)
        valid = front & (gx.abs() <= 1.0) & (gy.abs() <= 1.0)
        grid = torch.where(valid[..., None], grid, torch.zeros_like(grid))
        hh, ww = self.canvas.size
        return grid.reshape(b, c, z_n, hh, ww, 2), valid.reshape(b, c, z_n, hh, ww)

    def forward(self, features: torch.Tensor, intrinsics: torch.Tensor, cam_to_ego: torch.Tensor,
                image_size: tuple[int, int], surface: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Lift ``features`` onto the BEV grid.

        Args:
            features: ``(B, C, F, hf, wf)`` per-camera feature maps covering the whole image.
            intrinsics: ``(B, C, 3, 3)`` intrinsics for images of ``image_size``.
            cam_to_ego: ``(B, C, 4, 4)`` camera -> geomap ego transforms.
            image_size: ``(h, w)`` of the images the intrinsics refer to.
            surface: optional ``(B, H, W)`` ground height (m, ego frame) of every BEV cell: the
                features are sampled where each cell's point on that surface projects, instead
                of at the planes of ``heights`` (a lift that knows the ground; differentiable
                in ``surface`` too).

        Returns:
            ``bev`` ``(B, F, H, W)`` (masked mean, 0 where unseen) and ``coverage``
            ``(B, 1, H, W)`` in ``{0, 1}`` (seen by at least one camera at one height).

        Raises:
            ValueError: ``surface`` not ``(B, H, W)`` of the canvas, or not finite.

        Example:
            >>> rig = CameraRig.nuscenes((32, 56))
            >>> lifter = FeatureLifter(Canvas(height=20, width=10))
            >>> feats, K, T = torch.rand(1, 6, 3, 32, 56), rig.intrinsics[None], rig.cam_to_ego[None]
            >>> flat = lifter(feats, K, T, rig.image_size)[0]
            >>> same = lifter(feats, K, T, rig.image_size, surface=torch.zeros(1, 20, 10))[0]
            >>> bool(torch.allclose(flat, same, atol=1e-6))
            True
        """
        k, tr, image_size = check_lift_inputs(features, intrinsics, cam_to_ego, image_size)
        b, c, f = features.shape[:3]
        if surface is not None:
            if not isinstance(surface, torch.Tensor):
                raise TypeError(f"surface: expected a tensor (B, H, W), got {type(surface).__name__}")
            if tuple(surface.shape) != (b, *self.canvas.size):
                raise ValueError(f"surface: expected shape {(b, *self.canvas.size)} (B, H, W) of the canvas, "
                                 f"got {tuple(surface.shape)}")
            if not bool(torch.isfinite(surface).all()):
                raise ValueError("surface: expected finite heights, got NaN or inf")
        grid, valid = self.sampling_grid(k, tr, image_size, surface)
        z_n = grid.shape[2]
        hh, ww = self.canvas.size
        wgt = valid.to(features.dtype)  # (B, C, Z, H, W)
        # one grid_sample per camera (batched over samples and heights): the (B, F, Z, H, W)
        # slices stay cache-sized, 1.5x faster on CPU than one (B, C, F, Z, H, W) sample + reduce
        num = features.new_zeros(b, f, hh, ww)
        for ci in range(c):
            s = F.grid_sample(features[:, ci], grid[:, ci].reshape(b, z_n * hh, ww, 2), mode="bilinear",
                              padding_mode="border", align_corners=False).reshape(b, f, z_n, hh, ww)
            num = num + (s * wgt[:, ci, None]).sum(dim=2)
        count = wgt.sum(dim=(1, 2))[:, None]  # (B, 1, H, W)
        return num / count.clamp(min=1.0), (count > 0).to(features.dtype)
