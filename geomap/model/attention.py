"""Deformable attention over a single BEV feature map, written with ``F.grid_sample``.

Each query attends to ``num_points`` locations per head around its reference point
(Deformable DETR): ``loc = ref + offset / (W, H)`` in normalized ``[0, 1]`` BEV coordinates
(``x`` along columns, ``y`` along rows, row 0 = ``y_min`` as geomap's Canvas), values are
sampled bilinearly (``align_corners=False``, zeros outside) and mixed with softmax weights.

>>> attn = DeformableAttention(16, num_heads=2, num_points=4)
>>> out = attn(torch.zeros(1, 5, 16), torch.full((1, 5, 2), 0.5), torch.randn(1, 16, 8, 4))
>>> out.shape
torch.Size([1, 5, 16])
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["DeformableAttention", "inverse_sigmoid"]


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    """``log(x / (1 - x))`` with ``x`` clamped to ``[0, 1]`` and both terms to ``>= eps``.

    Example:
        >>> round(float(inverse_sigmoid(torch.tensor(0.5))), 6)
        0.0
    """
    x = x.clamp(0, 1)
    return torch.log(x.clamp(min=eps) / (1 - x).clamp(min=eps))


class DeformableAttention(nn.Module):
    """Single-level multi-head deformable attention.

    Args:
        embed_dims: ``D`` (divisible by ``num_heads``).
        num_heads: heads.
        num_points: sampling points per head.

    Shapes:
        query ``(B, Nq, D)``, reference ``(B, Nq, 2)`` normalized, value ``(B, D, H, W)``
        -> ``(B, Nq, D)``.
    """

    def __init__(self, embed_dims: int, num_heads: int = 8, num_points: int = 4):
        super().__init__()
        if embed_dims % num_heads:
            raise ValueError(f"embed_dims: expected a multiple of num_heads={num_heads}, got {embed_dims}")
        self.embed_dims, self.num_heads, self.num_points = embed_dims, num_heads, num_points
        self.sampling_offsets = nn.Linear(embed_dims, num_heads * num_points * 2)
        self.attention_weights = nn.Linear(embed_dims, num_heads * num_points)
        self.value_proj = nn.Linear(embed_dims, embed_dims)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Deformable DETR init: offsets on rings around the reference (one direction per
        head, radius 1..num_points feature pixels), uniform attention weights."""
        nn.init.zeros_(self.sampling_offsets.weight)
        theta = torch.arange(self.num_heads, dtype=torch.float32) * (2.0 * math.pi / self.num_heads)
        grid = torch.stack([theta.cos(), theta.sin()], -1)
        grid = grid / grid.abs().max(-1, keepdim=True)[0]
        grid = grid[:, None, :].repeat(1, self.num_points, 1)
        grid = grid * torch.arange(1, self.num_points + 1, dtype=torch.float32)[None, :, None]
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(grid.flatten())
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        for lin in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)

    def forward(self, query: torch.Tensor, reference: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """See the class docstring for shapes."""
        B, Nq, D = query.shape
        H, W = value.shape[-2:]
        h, p = self.num_heads, self.num_points
        v = self.value_proj(value.flatten(2).transpose(1, 2))                      # (B, HW, D)
        v = v.transpose(1, 2).reshape(B * h, D // h, H, W)
        offsets = self.sampling_offsets(query).view(B, Nq, h, p, 2)
        scale = torch.tensor([W, H], dtype=query.dtype, device=query.device)
        loc = reference[:, :, None, None, :] + offsets / scale                     # (B, Nq, h, p, 2)
        grid = (2.0 * loc - 1.0).permute(0, 2, 1, 3, 4).reshape(B * h, Nq, p, 2)
        sampled = F.grid_sample(v, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        weights = self.attention_weights(query).view(B, Nq, h, p).softmax(-1)
        weights = weights.permute(0, 2, 1, 3).reshape(B * h, 1, Nq, p)
        out = (sampled * weights).sum(-1)                                          # (B*h, D/h, Nq)
        out = out.view(B, D, Nq).transpose(1, 2)
        return self.output_proj(out)
