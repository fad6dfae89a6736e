"""BEV-side modules: the stem of the BEV-raster input and the convolutional BEV encoder.

The BEV encoder receives features already on the BEV grid ``(B, Cin, Hb, Wb)`` (lifted camera
features with their coverage channel, or the BEV-raster stem's output), appends two
coordinate channels (normalized x and y of each cell centre, so that convolutions know where
they are) and runs a few residual conv blocks at ``bev_size``.

>>> enc = BEVEncoder(5, 16, num_blocks=1)
>>> enc(torch.zeros(2, 5, 10, 6)).shape
torch.Size([2, 16, 10, 6])
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .backbone import BasicBlock, make_norm

__all__ = ["BEVRasterStem", "BEVEncoder", "coordinate_channels"]


def coordinate_channels(batch: int, height: int, width: int, *, dtype=None, device=None) -> torch.Tensor:
    """Normalized cell-centre coordinates ``(B, 2, H, W)``: channel 0 = x = (j + 0.5) / W,
    channel 1 = y = (i + 0.5) / H (row 0 = ``y_min``, as geomap's Canvas).

    Example:
        >>> coordinate_channels(1, 2, 2)[0, :, 0, 1].tolist()
        [0.75, 0.25]
    """
    xs = (torch.arange(width, dtype=dtype, device=device) + 0.5) / width
    ys = (torch.arange(height, dtype=dtype, device=device) + 0.5) / height
    yy, xx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([xx, yy], 0).expand(batch, 2, height, width)


class BEVRasterStem(nn.Module):
    """Two stride-2 conv blocks (stride 4), then resampling to exactly ``bev_size``
    (bilinear, antialiased when shrinking): any raster size ``(Hr, Wr)`` is accepted.

    Args:
        in_channels: raster channels (3 for an RGB BEV image).
        channels: output width.
        bev_size: ``(Hb, Wb)``.

    Example:
        >>> BEVRasterStem(3, 8, (50, 25))(torch.zeros(1, 3, 256, 128)).shape
        torch.Size([1, 8, 50, 25])
    """

    def __init__(self, in_channels: int, channels: int, bev_size: tuple[int, int]):
        super().__init__()
        self.bev_size = tuple(bev_size)
        self.body = nn.Sequential(
            nn.Conv2d(in_channels, channels, 3, 2, 1, bias=False), make_norm("group", channels), nn.ReLU(inplace=True),
            nn.Conv2d(channels, channels, 3, 2, 1, bias=False), make_norm("group", channels), nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, Cin, Hr, Wr) -> (B, channels, Hb, Wb)``."""
        x = self.body(x)
        if tuple(x.shape[-2:]) != self.bev_size:
            shrink = x.shape[-2] > self.bev_size[0] or x.shape[-1] > self.bev_size[1]
            x = F.interpolate(x, size=self.bev_size, mode="bilinear", align_corners=False, antialias=shrink)
        return x


class BEVEncoder(nn.Module):
    """1 x 1 projection of ``[features, x, y]`` to ``out_channels`` and residual conv blocks.

    Args:
        in_channels: input feature channels (coordinates are added inside).
        out_channels: ``D``.
        num_blocks: residual basic blocks.
    """

    def __init__(self, in_channels: int, out_channels: int, num_blocks: int = 2):
        super().__init__()
        self.proj = nn.Sequential(nn.Conv2d(in_channels + 2, out_channels, 1, bias=False),
                                  make_norm("group", out_channels), nn.ReLU(inplace=True))
        self.blocks = nn.Sequential(*[BasicBlock(out_channels, out_channels, 1, "group") for _ in range(num_blocks)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, in_channels, Hb, Wb) -> (B, out_channels, Hb, Wb)``."""
        B, _, H, W = x.shape
        coords = coordinate_channels(B, H, W, dtype=x.dtype, device=x.device)
        return self.blocks(self.proj(torch.cat([x, coords], 1)))
