"""Local contrast normalization of a BEV image (the pixel lift's optional first step).

A lifted camera image carries the painted markings as local contrast (a bright stripe on
darker asphalt), but its absolute values also carry the sample's light, shadows, fog and
ground stain, which vary far more than the markings from one sample to the next. Dividing the
local deviation by the local spread keeps the first and removes most of the second; a small
convolutional stem cannot do that division itself.

Example:
    >>> x = torch.rand(1, 3, 32, 16)
    >>> local_contrast(x, torch.ones(1, 1, 32, 16)).shape
    torch.Size([1, 3, 32, 16])
"""
from __future__ import annotations

import math

import torch
from torch.nn import functional as F

__all__ = ["gaussian_kernel1d", "local_contrast"]


def gaussian_kernel1d(sigma: float, dtype=torch.float32, device=None) -> torch.Tensor:
    """The normalized 1-D Gaussian of standard deviation ``sigma`` (pixels), radius ``ceil(3 sigma)``.

    Example:
        >>> k = gaussian_kernel1d(1.0)
        >>> k.shape, round(float(k.sum()), 6)
        (torch.Size([7]), 1.0)
    """
    if not (isinstance(sigma, (int, float)) and not isinstance(sigma, bool) and 0 < sigma <= 64):
        raise ValueError(f"sigma: expected a number in (0, 64] pixels, got {sigma!r}")
    r = max(1, math.ceil(3 * sigma))
    t = torch.arange(-r, r + 1, dtype=torch.float64)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    return (k / k.sum()).to(dtype=dtype, device=device)


def _blur(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian blur of ``(B, C, H, W)`` with zero padding."""
    c, r = x.shape[1], k.numel() // 2
    x = F.conv2d(x, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), padding=(r, 0), groups=c)
    return F.conv2d(x, k.view(1, 1, 1, -1).expand(c, 1, 1, -1), padding=(0, r), groups=c)


def local_contrast(x: torch.Tensor, mask: torch.Tensor, sigma: float = 2.0, eps: float = 1e-2) -> torch.Tensor:
    """``(x - mean) / sqrt(var + eps)`` with the Gaussian-weighted mean and variance of each
    pixel's neighbourhood over the seen pixels (``mask``); 0 where unseen.

    Args:
        x: ``(B, C, H, W)`` a BEV image (e.g. lifted, normalized pixels).
        mask: ``(B, 1, H, W)`` in ``[0, 1]``: which pixels are seen (the lift's coverage);
            unseen pixels neither count in their neighbours' statistics nor get a value.
        sigma: the neighbourhood's Gaussian standard deviation in pixels.
        eps: added to the variance (a flat neighbourhood stays near 0 rather than amplified noise).

    Returns:
        ``(B, C, H, W)``, the same dtype.

    Raises:
        ValueError: shapes that do not match, ``sigma`` outside ``(0, 64]``, ``eps <= 0``.

    Example:
        >>> x = torch.zeros(1, 1, 9, 9); x[..., 4] = 1.0  # a one-pixel stripe
        >>> y = local_contrast(x, torch.ones(1, 1, 9, 9), sigma=1.0)
        >>> bool(y[0, 0, 4, 4] > 0 > y[0, 0, 4, 2])
        True
    """
    if not isinstance(x, torch.Tensor) or x.dim() != 4:
        raise ValueError(f"x: expected a tensor (B, C, H, W), got "
                         f"{tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__}")
    if not isinstance(mask, torch.Tensor) or tuple(mask.shape) != (x.shape[0], 1, *x.shape[2:]):
        raise ValueError(f"mask: expected shape {(x.shape[0], 1, *x.shape[2:])} (B, 1, H, W) of x, got "
                         f"{tuple(mask.shape) if isinstance(mask, torch.Tensor) else type(mask).__name__}")
    if not (isinstance(eps, (int, float)) and eps > 0):
        raise ValueError(f"eps: expected a number > 0, got {eps!r}")
    k = gaussian_kernel1d(sigma, x.dtype, x.device)
    m = mask.to(x.dtype)
    w = _blur(m, k).clamp_min(1e-6)
    mean = _blur(x * m, k) / w
    var = _blur((x - mean).square() * m, k) / w
    return (x - mean) / torch.sqrt(var + eps) * m
