"""Image augmentation that keeps the camera calibration consistent: resize, then crop / pad.

Resizing an image by ``(sx, sy)`` maps a pixel centre ``u`` to ``sx (u + 0.5) - 0.5`` (the
integer-centre convention of :class:`~geomap.bev.CameraRig`), cropping at ``(x0, y0)``
subtracts the offset, so the intrinsics become ``fx' = sx fx``, ``cx' = sx (cx + 0.5) - 0.5 - x0``
(same for y); camera-to-ego is unchanged. A point projected with the new intrinsics lands on the
same image content.

>>> K = torch.tensor([[[100.0, 0.0, 39.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]]])
>>> imgs, K2 = resize_crop(torch.rand(1, 3, 48, 80), K, scale=2.0, offset=(40, 24), out_size=(48, 80))
>>> imgs.shape, K2[0, 0].tolist(), K2[0, 1, 2].item()
(torch.Size([1, 3, 48, 80]), [200.0, 0.0, 39.5], 23.5)
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from .._checks import check_size

__all__ = ["resize_crop", "resize_crop_nearest"]


def _check_crop(scale, offset, out_size) -> tuple[int, int, int, int]:
    """``(x0, y0, ho, wo)`` of a resize / crop's arguments, checked (a positive scale, an integer
    offset, a valid output size)."""
    if not float(scale) > 0:
        raise ValueError(f"scale: expected a positive factor, got {scale!r}")
    x0, y0 = offset
    if int(x0) != x0 or int(y0) != y0:
        raise ValueError(f"offset: expected integer (x0, y0), got {offset!r}")
    ho, wo = check_size(out_size, "out_size")
    return int(x0), int(y0), ho, wo


def resize_crop(images: torch.Tensor, intrinsics: torch.Tensor, scale: float, offset: tuple[int, int],
                out_size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Resize camera images by ``scale``, crop an ``out_size`` window at ``offset``, update ``K``.

    Args:
        images: ``(C, F, h, w)`` float images of ``C`` cameras.
        intrinsics: ``(C, 3, 3)`` for images of ``(h, w)``.
        scale: resize factor (> 0); the resized size is ``round(h * scale), round(w * scale)``
            and the exact per-axis factors are used for the intrinsics.
        offset: ``(x0, y0)`` integer top-left corner of the window in the resized image; the
            window may leave the resized image (zero padding there).
        out_size: ``(h_out, w_out)``.

    Returns:
        ``images`` ``(C, F, h_out, w_out)`` (bilinear, antialiased when shrinking) and the
        new ``intrinsics`` ``(C, 3, 3)``.

    Raises:
        ValueError: bad shapes, a non-positive scale or a non-integer offset.
    """
    if not isinstance(images, torch.Tensor) or not images.dtype.is_floating_point or images.dim() != 4:
        raise ValueError(f"images: expected a float tensor (C, F, h, w), got "
                         f"{getattr(images, 'shape', type(images).__name__)}")
    c, _, h, w = images.shape
    if not isinstance(intrinsics, torch.Tensor) or tuple(intrinsics.shape) != (c, 3, 3):
        raise ValueError(f"intrinsics: expected shape ({c}, 3, 3), got {getattr(intrinsics, 'shape', intrinsics)}")
    x0, y0, ho, wo = _check_crop(scale, offset, out_size)
    hs, ws = max(1, round(h * float(scale))), max(1, round(w * float(scale)))
    sx, sy = ws / w, hs / h
    resized = F.interpolate(images, size=(hs, ws), mode="bilinear", align_corners=False,
                            antialias=hs < h or ws < w)
    out = images.new_zeros(c, images.shape[1], ho, wo)
    xa, ya = max(0, x0), max(0, y0)  # the window's overlap with the resized image
    xb, yb = min(ws, x0 + wo), min(hs, y0 + ho)
    if xb > xa and yb > ya:
        out[:, :, ya - y0:yb - y0, xa - x0:xb - x0] = resized[:, :, ya:yb, xa:xb]
    k = intrinsics.clone()
    k[:, 0, :] *= sx
    k[:, 1, :] *= sy
    k[:, 0, 2] = sx * (intrinsics[:, 0, 2] + 0.5) - 0.5 - x0
    k[:, 1, 2] = sy * (intrinsics[:, 1, 2] + 0.5) - 0.5 - y0
    return out, k


def resize_crop_nearest(maps: torch.Tensor, scale: float, offset: tuple[int, int], out_size: tuple[int, int],
                        fill=0) -> torch.Tensor:
    """The window of :func:`resize_crop` applied to per-pixel maps (masks, depth), by nearest sampling.

    Output pixel ``(u', v')`` shows the input pixel whose centre is nearest to where
    :func:`resize_crop` takes its content from: column ``floor((u' + x0 + 0.5) / sx)`` with
    ``sx = round(w * scale) / w`` (the same per-axis factors), rows alike; pixels of the window
    outside the resized image get ``fill`` (as the images get zeros). Values are copied, never
    mixed, so a mask stays a mask and a depth stays metric (the camera depth of a surface does
    not change with the image scale).

    Args:
        maps: ``(C, F, h, w)`` tensor of any dtype (e.g. bool ``(C, K, h, w)`` masks or float
            ``(C, 1, h, w)`` depth).
        scale: the resize factor given to :func:`resize_crop`.
        offset: its ``(x0, y0)``.
        out_size: its ``(h_out, w_out)``.
        fill: value of the pixels outside the resized image (e.g. ``inf`` for a depth: no hit).

    Returns:
        ``(C, F, h_out, w_out)``, dtype of ``maps``.

    Example:
        >>> m = torch.arange(4.0).view(1, 1, 1, 4)
        >>> resize_crop_nearest(m, 2.0, (1, 0), (2, 4)).tolist()
        [[[[0.0, 1.0, 1.0, 2.0], [0.0, 1.0, 1.0, 2.0]]]]
    """
    if not isinstance(maps, torch.Tensor) or maps.dim() != 4:
        raise ValueError(f"maps: expected a tensor (C, F, h, w), got {getattr(maps, 'shape', type(maps).__name__)}")
    x0, y0, ho, wo = _check_crop(scale, offset, out_size)
    h, w = maps.shape[-2:]
    hs, ws = max(1, round(h * float(scale))), max(1, round(w * float(scale)))

    def index(n_out, start, n_resized, n_in):
        pos = torch.arange(n_out, dtype=torch.float64) + int(start)  # pixel of the resized image
        src = torch.floor((pos + 0.5) * (n_in / n_resized)).long().clamp_(0, n_in - 1)
        return src.to(maps.device), ((pos >= 0) & (pos < n_resized)).to(maps.device)

    rows, rows_ok = index(ho, y0, hs, h)
    cols, cols_ok = index(wo, x0, ws, w)
    out = maps[:, :, rows][:, :, :, cols]
    inside = rows_ok[:, None] & cols_ok[None, :]
    return torch.where(inside, out, torch.as_tensor(fill, dtype=maps.dtype, device=maps.device))
