"""Input validation shared by every public function (one place for the error style).

Every check raises ``TypeError`` (wrong kind of object or dtype) or ``ValueError`` (wrong
shape or value) with a message that names the argument, what was expected and what was
received, e.g. ``points: expected a float tensor of shape (..., P, 2), got shape (3, 5, 3)``.
"""
from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:  # imported where a tensor is checked: the canvas and the metrics need no torch
    import torch

__all__ = [
    "check_points",
    "check_point_cloud",
    "check_size",
    "check_positive",
    "check_lengths",
    "check_same_device",
    "is_tensor",
]


def is_tensor(x) -> bool:
    """``isinstance(x, torch.Tensor)`` without importing torch (no tensor exists before it is).

    Example:
        >>> is_tensor([1.0, 2.0])
        False
    """
    torch = sys.modules.get("torch")
    return torch is not None and isinstance(x, torch.Tensor)


def _shape(x) -> tuple:
    return tuple(x.shape)


def check_points(points, name: str = "points", *, min_points: int = 1, allow_empty_batch: bool = True) -> torch.Tensor:
    """Validate a floating point tensor of shape ``(..., P, 2)`` with finite values.

    Args:
        points: the tensor to check.
        name: the argument name used in error messages.
        min_points: smallest allowed ``P``.
        allow_empty_batch: whether leading dimensions may be 0.

    Returns:
        The same tensor (unchanged).

    Example:
        >>> import torch
        >>> check_points(torch.zeros(4, 3, 2)).shape
        torch.Size([4, 3, 2])
    """
    import torch

    if not isinstance(points, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor of shape (..., P, 2), got {type(points).__name__}")
    if points.dtype not in (torch.float32, torch.float64, torch.float16, torch.bfloat16):
        raise TypeError(
            f"{name}: expected a float32 or float64 tensor of shape (..., P, 2), got dtype {points.dtype}"
        )
    if points.dim() < 2 or points.shape[-1] != 2:
        raise ValueError(f"{name}: expected shape (..., P, 2), got shape {_shape(points)}")
    if points.shape[-2] < min_points:
        raise ValueError(
            f"{name}: expected at least {min_points} point(s) along dim -2 of shape (..., P, 2), "
            f"got shape {_shape(points)}"
        )
    if not allow_empty_batch and points.numel() == 0:
        raise ValueError(f"{name}: expected a non-empty batch, got shape {_shape(points)}")
    if points.numel() and not bool(torch.isfinite(points).all()):
        bad = (~torch.isfinite(points)).nonzero()[0].tolist()
        raise ValueError(f"{name}: expected finite values, got a non-finite value at index {bad}")
    return points


def check_size(size, name: str = "size") -> tuple[int, int]:
    """Validate a canvas size ``(H, W)`` of positive integers.

    Example:
        >>> check_size((256, 128))
        (256, 128)
    """
    if not isinstance(size, Sequence) or len(size) != 2:  # a torch.Size is a tuple
        raise ValueError(f"{name}: expected a pair (H, W) of positive integers, got {size!r}")
    out = []
    for v in size:
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name}: expected a pair (H, W) of positive integers, got {size!r}")
        if v <= 0:
            raise ValueError(f"{name}: expected a pair (H, W) of positive integers, got {size!r}")
        out.append(int(v))
    return out[0], out[1]


def check_positive(value, name: str) -> float:
    """Validate a finite, strictly positive real number (e.g. a softness ``tau``).

    Example:
        >>> check_positive(2.0, "tau")
        2.0
    """
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name}: expected a positive real number, got {type(value).__name__} {value!r}")
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name}: expected a finite value > 0, got {value!r}")
    return value


def check_lengths(lengths, batch_shape: tuple, num_points: int, device: torch.device, name: str = "lengths",
                  min_length: int = 0) -> torch.Tensor | None:
    """Validate per-element point counts of shape ``batch_shape`` with values in ``[min_length, P]``.

    Returns:
        ``None`` when ``lengths`` is ``None``, else an int64 tensor on ``device``.

    Example:
        >>> import torch
        >>> check_lengths(torch.tensor([3, 1]), (2,), 4, torch.device("cpu")).tolist()
        [3, 1]
    """
    if lengths is None:
        return None
    import torch

    if not isinstance(lengths, torch.Tensor):
        raise TypeError(f"{name}: expected an integer torch.Tensor of shape {tuple(batch_shape)}, "
                        f"got {type(lengths).__name__}")
    if lengths.dtype.is_floating_point or lengths.dtype.is_complex or lengths.dtype == torch.bool:
        raise TypeError(f"{name}: expected an integer tensor of shape {tuple(batch_shape)}, got dtype {lengths.dtype}")
    if tuple(lengths.shape) != tuple(batch_shape):
        raise ValueError(f"{name}: expected shape {tuple(batch_shape)} (the batch shape of points), "
                         f"got shape {tuple(lengths.shape)}")
    if lengths.device != device:
        raise ValueError(f"{name}: expected a tensor on {device} (the device of points), got {lengths.device}")
    if lengths.numel():
        lo, hi = int(lengths.min()), int(lengths.max())
        if lo < min_length or hi > num_points:
            raise ValueError(f"{name}: expected values in [{min_length}, {num_points}], got values in [{lo}, {hi}]")
    return lengths.long()


def check_same_device(**tensors: torch.Tensor) -> torch.device:
    """Check that all given tensors live on one device and return it.

    Example:
        >>> import torch
        >>> check_same_device(a=torch.zeros(1), b=torch.ones(2))
        device(type='cpu')
    """
    import torch

    devices = {k: v.device for k, v in tensors.items() if isinstance(v, torch.Tensor)}
    if len(set(devices.values())) > 1:
        desc = ", ".join(f"{k} on {d}" for k, d in devices.items())
        raise ValueError(f"expected all tensors on one device, got {desc}")
    return next(iter(devices.values())) if devices else torch.device("cpu")


def check_point_cloud(points, name: str = "points"):
    """Validate a point cloud ``(N, >=3)`` (a tensor or an array; ``x, y, z`` finite, extra
    columns such as intensity unchecked) and return its ``(N, 3)`` float64 numpy ``x, y, z``.

    Example:
        >>> import numpy as np
        >>> check_point_cloud(np.zeros((2, 5), np.float32)).shape
        (2, 3)
    """
    import torch

    if not isinstance(points, (torch.Tensor, np.ndarray)):
        raise TypeError(f"{name}: expected a (N, >=3) tensor or array, got {type(points).__name__}")
    p = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
    if p.ndim != 2 or p.shape[1] < 3:
        raise ValueError(f"{name}: expected shape (N, >=3) (x, y, z, ...), got shape {tuple(p.shape)}")
    p = p[:, :3].astype(np.float64)
    if not np.isfinite(p).all():
        raise ValueError(f"{name}: expected finite x, y, z, got NaN or inf")
    return p
