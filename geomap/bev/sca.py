"""Learned camera -> BEV lifting: BEVFormer-style spatial cross-attention (deformable).

As :class:`~geomap.bev.gkt.GKTLifter`, but instead of a fixed kernel around each projected
pillar point every query predicts its own sample offsets (``num_points`` per head and height,
in feature pixels, Deformable DETR's ring initialization) and their attention logits; the
samples are bilinear (``grid_sample``) and the softmax runs over the (camera, height, point)
entries that see the query (:func:`~geomap.bev.gkt.camera_attention`).

>>> from geomap.render.canvas import Canvas
>>> from geomap.bev import CameraRig
>>> rig = CameraRig.nuscenes((64, 112))
>>> sca = SCALifter(Canvas(height=20, width=10), in_channels=8, embed_dims=16, heights=(0.0, 1.0))
>>> K, T = rig.intrinsics.expand(1, -1, -1, -1), rig.cam_to_ego.expand(1, -1, -1, -1)
>>> sca(torch.rand(1, 6, 8, 4, 7), K, T, rig.image_size)[0].shape
torch.Size([1, 16, 20, 10])
"""
from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn

from ..render.canvas import Canvas
from .gkt import GKTLifter

__all__ = ["SCALifter"]


class SCALifter(GKTLifter):
    """BEV queries lifted by spatial cross-attention with learned offsets (BEVFormer's SCA).

    Args:
        canvas, in_channels, embed_dims, heights, num_heads, ffn_dims, dropout, near: as
            :class:`~geomap.bev.gkt.GKTLifter`.
        num_points: learned samples per head and height around each projected pillar point.

    Shapes:
        as :class:`~geomap.bev.gkt.GKTLifter`.
    """

    def __init__(self, canvas: Canvas, in_channels: int, embed_dims: int = 256, heights: Sequence[float] = (0.0,),
                 num_points: int = 2, num_heads: int = 4, ffn_dims: int = 512, dropout: float = 0.0,
                 near: float = 1e-3):
        if isinstance(num_points, bool) or not isinstance(num_points, int) or num_points < 1:
            raise ValueError(f"num_points: expected a positive integer, got {num_points!r}")
        super().__init__(canvas, in_channels, embed_dims, heights, (1, num_points), num_heads, ffn_dims, dropout,
                         1, near)
        self.sampling_offsets = nn.Linear(embed_dims, num_heads * len(self.heights) * num_points * 2)
        self._reset_offsets()

    def _reset_offsets(self) -> None:
        """Deformable DETR: zero weights; biases on one direction per head, radius 1..num_points."""
        m, z, p = self.num_heads, len(self.heights), self.num_samples
        nn.init.zeros_(self.sampling_offsets.weight)
        theta = torch.arange(m, dtype=torch.float32) * (2.0 * math.pi / m)
        ring = torch.stack([theta.cos(), theta.sin()], -1)
        ring = ring / ring.abs().max(-1, keepdim=True)[0]
        ring = ring[:, None, None, :] * torch.arange(1, p + 1, dtype=torch.float32)[None, None, :, None]
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(ring.expand(m, z, p, 2).flatten())

    def sampling(self, query: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Learned offsets ``(B, Q, M, Z, P, 2)`` (feature pixels) and logits ``(B, Q, M, Z, P)``."""
        b, q, _ = query.shape
        shape = (b, q, self.num_heads, len(self.heights), self.num_samples)
        return self.sampling_offsets(query).view(*shape, 2), self.attention(query).view(shape)
