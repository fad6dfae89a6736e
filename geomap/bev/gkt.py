"""Learned camera -> BEV lifting: geometry-guided kernel attention (GKT), as in MapTR-tiny.

Every BEV cell is a learned query (embedding plus a learned row / column positional
embedding). Its pillar (the cell centre at a few heights) is projected into every camera with
the sample's own intrinsics and camera-to-ego matrices (:meth:`FeatureLifter.sampling_grid`);
around each projection a ``k_h x k_w`` kernel of feature pixels is sampled with
``grid_sample`` and the query attends over kernel x cameras x heights with ``num_heads``
heads (:func:`camera_attention`). One encoder layer follows (residual, LayerNorm, FFN).

Unlike MapTR's CUDA kernel, samples are bilinear at the kernel positions (no rounding to
the nearest pixel) and the softmax runs jointly over the (camera, height, kernel) entries
that see the query, so that with a ``1 x 1`` kernel and uniform attention the lifting is
exactly :class:`FeatureLifter`'s masked mean (the attention logits start at zero).

>>> from geomap.render.canvas import Canvas
>>> from geomap.bev import CameraRig
>>> rig = CameraRig.nuscenes((64, 112))
>>> gkt = GKTLifter(Canvas(height=20, width=10), in_channels=8, embed_dims=16, heights=(0.0, 1.0))
>>> K, T = rig.intrinsics.expand(2, -1, -1, -1), rig.cam_to_ego.expand(2, -1, -1, -1)
>>> bev, cov = gkt(torch.rand(2, 6, 8, 4, 7), K, T, rig.image_size)
>>> bev.shape, cov.shape
(torch.Size([2, 16, 20, 10]), torch.Size([2, 1, 20, 10]))
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from .._checks import check_size
from ..render.canvas import Canvas
from .lift import FeatureLifter, check_lift_inputs

__all__ = ["camera_attention", "attention_weights", "kernel_offsets", "GKTLifter"]


def kernel_offsets(kernel: tuple[int, int], dilation: int = 1) -> torch.Tensor:
    """Offsets ``(k_h * k_w, 2)`` as ``(dx, dy)`` feature pixels of a kernel centred on 0.

    Example:
        >>> kernel_offsets((1, 3)).tolist()
        [[-1.0, 0.0], [0.0, 0.0], [1.0, 0.0]]
    """
    kh, kw = check_size(kernel, "kernel")
    dy, dx = torch.meshgrid(torch.arange(kh) - kh // 2, torch.arange(kw) - kw // 2, indexing="ij")
    return (torch.stack([dx, dy], -1).reshape(-1, 2) * int(dilation)).float()


def attention_weights(logits: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Softmax over (camera, height, kernel) of logits shared by the cameras, masked to the
    (camera, height) pairs that see the query.

    ``w[b, q, m, c, z, k] = valid[b, c, z, q] exp(l[b, q, m, z, k]) / sum_{c', z', k'} valid exp(l)``;
    the weight of camera ``c`` is ``valid[b, c, z, q] * w_shared[b, q, m, z, k]`` (returned
    without the camera axis, which the callers apply per camera).

    Args:
        logits: ``(B, Q, M, Z, K)`` (``M`` heads, ``Z`` heights, ``K`` kernel samples).
        valid: ``(B, C, Z, Q)`` bool.

    Returns:
        ``w_shared`` ``(B, Q, M, Z, K)`` (0 for queries no camera sees) and ``count``
        ``(B, Q)``: the number of (camera, height) pairs that see each query.

    Example:
        >>> valid = torch.tensor([[[[True], [True]], [[True], [False]]]])  # (B=1, C=2, Z=2, Q=1)
        >>> w, n = attention_weights(torch.zeros(1, 1, 1, 2, 1), valid)
        >>> [round(v, 4) for v in w.flatten().tolist()], n.tolist()  # 3 (camera, height) pairs see it
        ([0.3333, 0.3333], [[3.0]])
    """
    n_z = valid.to(logits.dtype).sum(1).transpose(1, 2)  # (B, Q, Z): cameras seeing each height
    seen_z = (n_z > 0)[:, :, None, :, None]
    lmax = logits.masked_fill(~seen_z, float("-inf")).amax(dim=(3, 4), keepdim=True)
    lmax = torch.where(torch.isfinite(lmax), lmax, torch.zeros_like(lmax)).detach()
    e = torch.exp(logits - lmax) * seen_z
    denom = (e.sum(-1) * n_z[:, :, None, :]).sum(-1)  # (B, Q, M)
    w = e / denom.clamp(min=torch.finfo(logits.dtype).tiny)[..., None, None]
    return w, n_z.sum(-1)


def camera_attention(values: torch.Tensor, grid: torch.Tensor, valid: torch.Tensor, offsets: torch.Tensor,
                     logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Multi-head attention of BEV queries over image features around their projections.

    For query ``q`` and head ``m`` (channels ``m D/M .. (m+1) D/M``):
    ``out[q] = sum_{c, z, k} w[q, m, c, z, k] * bilinear(values[c], grid[c, z, q] + offsets[q, m, z, k])``
    with the weights of :func:`attention_weights`. Each camera only processes the queries it
    sees (compacted per camera), so the cost grows with the coverage, not with ``C * Q``; per
    camera the weighted bilinear taps form a ``(queries x feature pixels)`` matrix that
    multiplies the values (no ``queries x samples x D`` tensor, forward or backward).

    Args:
        values: ``(B, C, D, hf, wf)`` per-camera feature maps covering the whole image.
        grid: ``(B, C, Z, Q, 2)`` projections in ``grid_sample``'s normalized coordinates
            (``align_corners=False``).
        valid: ``(B, C, Z, Q)`` bool: the projection is in front of the camera and in the image.
        offsets: ``(B or 1, Q or 1, M or 1, Z or 1, K, 2)`` sample offsets ``(dx, dy)`` in
            feature pixels (fixed kernel for GKT, learned for deformable attention).
        logits: ``(B, Q, M, Z, K)`` attention logits (``M`` divides ``D``).

    Returns:
        ``out`` ``(B, Q, D)`` (0 for unseen queries) and ``count`` ``(B, Q)`` (see
        :func:`attention_weights`). Samples use border padding.

    Example:
        >>> v = torch.arange(4.0).view(1, 1, 1, 1, 4)  # one camera, a 1 x 4 feature row
        >>> g = torch.zeros(1, 1, 1, 1, 2)  # projected at the centre: feature pixel 1.5
        >>> out, n = camera_attention(v, g, torch.ones(1, 1, 1, 1, dtype=torch.bool),
        ...                           kernel_offsets((1, 3))[None, None, None, None], torch.zeros(1, 1, 1, 1, 3))
        >>> out.tolist()  # mean of the samples at 0.5, 1.5, 2.5
        [[[1.5]]]
    """
    b, c, d, hf, wf = values.shape
    z, q = grid.shape[2], grid.shape[3]
    m, k = logits.shape[2], logits.shape[4]
    w_shared, count = attention_weights(logits, valid)
    scale = torch.tensor([2.0 / wf, 2.0 / hf], dtype=values.dtype, device=values.device)
    offsets = offsets.expand(b, q, m, z, k, 2)
    # (B, M, hf wf, D/M): each head's values as the rows of a matrix
    v_rows = values.reshape(b, c, m, d // m, hf * wf).transpose(-1, -2)
    out = values.new_zeros(b, q, d)
    for ci in range(c):
        seen = valid[:, ci].any(1)  # (B, Q)
        n = seen.sum(1)
        length = int(n.max())
        if length == 0:
            continue
        order = torch.sort(seen.to(torch.int8), dim=1, descending=True, stable=True).indices[:, :length]
        keep = torch.arange(length, device=values.device)[None] < n[:, None]  # (B, L)
        g = grid[:, ci].gather(2, order[:, None, :, None].expand(-1, z, -1, 2)).transpose(1, 2)  # (B, L, Z, 2)
        vz = valid[:, ci].gather(2, order[:, None].expand(-1, z, -1)).transpose(1, 2) & keep[..., None]
        idx6 = order[:, :, None, None, None, None]
        loc = g[:, :, None, :, None, :] + offsets.gather(1, idx6.expand(-1, -1, m, z, k, 2)) * scale
        w = w_shared.gather(1, idx6[..., 0].expand(-1, -1, m, z, k)) * vz[:, :, None, :, None]
        mat = _bilinear_matrix(loc.transpose(1, 2).reshape(b, m, length, z * k, 2),
                               w.transpose(1, 2).reshape(b, m, length, z * k), hf, wf)  # (B, M, L, hf wf)
        contrib = (mat @ v_rows[:, ci]).transpose(1, 2).reshape(b, length, d)  # (B, L, D)
        out = out.scatter_add(1, order[..., None].expand(-1, -1, d), contrib)
    return out, count


def _bilinear_matrix(loc: torch.Tensor, weights: torch.Tensor, hf: int, wf: int) -> torch.Tensor:
    """The linear map of weighted bilinear samples: ``(..., L, S, 2)`` normalized locations
    (``align_corners=False``, border padding as ``grid_sample``) and ``(..., L, S)`` weights ->
    ``(..., L, hf * wf)`` with ``mat @ rows == sum_s weights * bilinear(map, loc_s)``.

    Building the (small: one camera's feature pixels) matrix and multiplying it with the value
    rows is exact and avoids materializing ``L x S x D`` samples, in the forward and the backward.
    """
    x = (((loc[..., 0] + 1.0) * wf - 1.0) * 0.5).clamp(0.0, wf - 1.0)
    y = (((loc[..., 1] + 1.0) * hf - 1.0) * 0.5).clamp(0.0, hf - 1.0)
    x0, y0 = x.detach().floor(), y.detach().floor()
    fx, fy = x - x0, y - y0
    x0, y0 = x0.long(), y0.long()
    x1, y1 = (x0 + 1).clamp(max=wf - 1), (y0 + 1).clamp(max=hf - 1)
    idx = torch.cat([y0 * wf + x0, y0 * wf + x1, y1 * wf + x0, y1 * wf + x1], -1)  # (..., L, 4 S)
    tap = torch.cat([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], -1) * weights.repeat(
        *([1] * (weights.dim() - 1)), 4)
    mat = tap.new_zeros(*tap.shape[:-1], hf * wf)
    return mat.scatter_add(-1, idx, tap)


class GKTLifter(nn.Module):
    """BEV queries lifted from multi-camera features by geometry-guided kernel attention.

    Args:
        canvas: the BEV grid ``H x W`` (one query per cell).
        in_channels: channels ``F`` of the image features.
        embed_dims: ``D``, the width of the queries and of the output.
        heights: pillar heights (metres above the road) projected into the cameras.
        kernel: ``(k_h, k_w)`` feature pixels sampled around each projection (MapTR: 3 x 5).
        num_heads: attention heads ``M`` (divides ``D``).
        ffn_dims: hidden width of the feed-forward block.
        dropout: dropout after the attention and in the feed-forward block.
        dilation: spacing of the kernel samples in feature pixels.
        near: smallest camera depth (m) counted as in front.

    Shapes:
        ``forward(features (B, C, F, hf, wf), intrinsics (B, C, 3, 3), cam_to_ego (B, C, 4, 4),
        image_size)`` -> ``bev (B, D, H, W)``, ``coverage (B, 1, H, W)`` in ``{0, 1}``.
    """

    def __init__(self, canvas: Canvas, in_channels: int, embed_dims: int = 256, heights: Sequence[float] = (0.0,),
                 kernel: tuple[int, int] = (3, 5), num_heads: int = 4, ffn_dims: int = 512, dropout: float = 0.0,
                 dilation: int = 1, near: float = 1e-3):
        super().__init__()
        for name, v in (("in_channels", in_channels), ("embed_dims", embed_dims), ("num_heads", num_heads),
                        ("ffn_dims", ffn_dims), ("dilation", dilation)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        if embed_dims % num_heads or embed_dims % 2:
            raise ValueError(f"embed_dims: expected an even multiple of num_heads={num_heads}, got {embed_dims}")
        self.geometry = FeatureLifter(canvas, heights, near)
        self.canvas, self.heights = canvas, self.geometry.heights
        self.embed_dims, self.num_heads = embed_dims, num_heads
        self.register_buffer("offsets", kernel_offsets(kernel, dilation), persistent=False)
        hh, ww = canvas.size
        self.bev_embed = nn.Embedding(hh * ww, embed_dims)
        self.row_embed = nn.Embedding(hh, embed_dims // 2)
        self.col_embed = nn.Embedding(ww, embed_dims // 2)
        self.value_proj = nn.Linear(in_channels, embed_dims)
        self.attention = nn.Linear(embed_dims, num_heads * len(self.heights) * self.num_samples)
        self.output_proj = nn.Linear(embed_dims, embed_dims)
        self.norm1, self.norm2 = nn.LayerNorm(embed_dims), nn.LayerNorm(embed_dims)
        self.ffn = nn.Sequential(nn.Linear(embed_dims, ffn_dims), nn.ReLU(inplace=True), nn.Dropout(dropout),
                                 nn.Linear(ffn_dims, embed_dims))
        self.dropout = nn.Dropout(dropout)
        self.reset_parameters()

    @property
    def num_samples(self) -> int:
        """Samples per (head, height, camera): the kernel size."""
        return int(self.offsets.shape[0])

    def reset_parameters(self) -> None:
        """MapTR's initialization: zero attention logits (uniform weights), xavier projections."""
        nn.init.uniform_(self.row_embed.weight)
        nn.init.uniform_(self.col_embed.weight)
        nn.init.zeros_(self.attention.weight)
        nn.init.zeros_(self.attention.bias)
        for lin in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)

    def extra_repr(self) -> str:
        return f"canvas={self.canvas}, heights={self.heights}, kernel_samples={self.num_samples}"

    def queries(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, H W, D)`` BEV queries and their learned positional embedding (row-major cells)."""
        hh, ww = self.canvas.size
        pos = torch.cat([self.col_embed.weight[None, :, :].expand(hh, -1, -1),
                         self.row_embed.weight[:, None, :].expand(-1, ww, -1)], -1).reshape(hh * ww, -1)
        return self.bev_embed.weight[None].expand(batch, -1, -1), pos[None].expand(batch, -1, -1)

    def sampling(self, query: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample offsets ``(1, 1, 1, 1, K, 2)`` (the fixed kernel) and logits ``(B, Q, M, Z, K)``."""
        b, q, _ = query.shape
        logits = self.attention(query).view(b, q, self.num_heads, len(self.heights), self.num_samples)
        return self.offsets.to(query.dtype)[None, None, None, None], logits

    def forward(self, features: torch.Tensor, intrinsics: torch.Tensor, cam_to_ego: torch.Tensor,
                image_size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """Lift ``features``; see the class docstring for shapes."""
        k, t, image_size = check_lift_inputs(features, intrinsics, cam_to_ego, image_size)
        b, c = features.shape[:2]
        hh, ww = self.canvas.size
        grid, valid = self.geometry.sampling_grid(k, t, image_size)  # (B, C, Z, H, W, 2)
        grid = grid.flatten(3, 4)
        valid = valid.flatten(3, 4)
        query, pos = self.queries(b)
        query, pos = query.to(features.dtype), pos.to(features.dtype)
        values = self.value_proj(features.permute(0, 1, 3, 4, 2)).permute(0, 1, 4, 2, 3)
        offsets, logits = self.sampling(query + pos)
        out, count = camera_attention(values, grid, valid, offsets, logits)
        x = self.norm1(query + self.dropout(self.output_proj(out)))
        x = self.norm2(x + self.dropout(self.ffn(x)))
        bev = x.transpose(1, 2).reshape(b, self.embed_dims, hh, ww)
        return bev, (count > 0).to(features.dtype).view(b, 1, hh, ww)
