"""MapTR-style decoder of hierarchical queries with per-layer reference refinement.

Queries are ``instance (Q) x point (N)`` embeddings (MapTR's hierarchical query): the embedding
of point query ``(q, n)`` is ``inst[q] + pts[n]`` (``2 D`` wide, split into a positional part
and a content part). Each layer: self-attention (over all ``Q N`` queries, or decoupled:
across instances then within an instance), deformable cross-attention into the BEV features
around each point's reference, a feed-forward block; post-norm. After layer ``l`` the point
head predicts ``delta`` and the points are ``sigmoid(inverse_sigmoid(ref) + delta)``; the
reference of the next layer is that result, detached (MapTR / Deformable DETR box refine).
The class head reads the mean of an instance's ``N`` point features.

MapTRv2's one-to-many group (``num_one2many`` > 0): extra instance queries decoded with the same
layers and heads, masked from the one-to-one queries (and they from it) in every
self-attention (:func:`group_attention_mask`), used only in training.

>>> dec = MapDecoder(16, num_queries=3, num_points=4, num_layers=2, num_heads=2, ffn_dims=32)
>>> logits, points = dec(torch.randn(2, 16, 10, 5))
>>> len(logits), logits[0].shape, points[-1].shape
(2, torch.Size([2, 3, 3]), torch.Size([2, 3, 4, 2]))
"""
from __future__ import annotations

import copy
import math

import torch
from torch import nn

from .attention import DeformableAttention, inverse_sigmoid

__all__ = ["DecoderLayer", "MapDecoder", "group_attention_mask"]


def group_attention_mask(num_one2one: int, num_one2many: int, device=None) -> torch.Tensor:
    """MapTRv2's self-attention mask between the one-to-one and the one-to-many query groups.

    Args:
        num_one2one: instances of the first group (``Q``).
        num_one2many: instances of the extra group (``Q2``).
        device: where the mask goes.

    Returns:
        ``(Q + Q2, Q + Q2)`` bool, ``True`` where attention is NOT allowed (the convention of
        ``torch.nn.MultiheadAttention``'s ``attn_mask``): query ``i`` may attend to key ``j`` only
        in its own group.

    Example:
        >>> group_attention_mask(2, 1).int().tolist()
        [[0, 0, 1], [0, 0, 1], [1, 1, 0]]
    """
    for name, v in (("num_one2one", num_one2one), ("num_one2many", num_one2many)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{name}: expected an integer >= 0, got {v!r}")
    group = torch.arange(num_one2one + num_one2many, device=device) >= num_one2one
    return group[:, None] != group[None, :]


class DecoderLayer(nn.Module):
    """One decoder layer (post-norm).

    Args:
        embed_dims: ``D``.
        num_heads: heads of self- and cross-attention.
        num_points: deformable sampling points per head.
        ffn_dims: feed-forward hidden width.
        dropout: dropout probability.
        self_attn: ``"full"`` or ``"decoupled"``.
    """

    def __init__(self, embed_dims, num_heads, num_points, ffn_dims, dropout=0.0, self_attn="full"):
        super().__init__()
        self.mode = self_attn
        self.attn = nn.MultiheadAttention(embed_dims, num_heads, dropout=dropout, batch_first=True)
        self.norm_attn = nn.LayerNorm(embed_dims)
        if self_attn == "decoupled":
            self.attn_pts = nn.MultiheadAttention(embed_dims, num_heads, dropout=dropout, batch_first=True)
            self.norm_pts = nn.LayerNorm(embed_dims)
        self.cross = DeformableAttention(embed_dims, num_heads, num_points)
        self.norm_cross = nn.LayerNorm(embed_dims)
        self.ffn = nn.Sequential(nn.Linear(embed_dims, ffn_dims), nn.ReLU(inplace=True), nn.Dropout(dropout),
                                 nn.Linear(ffn_dims, embed_dims))
        self.norm_ffn = nn.LayerNorm(embed_dims)
        self.drop = nn.Dropout(dropout)

    def _self_attention(self, x, pos, Q, N, mask=None):
        B, _, D = x.shape
        if self.mode == "full":
            q = x + pos
            if mask is not None:  # instance mask -> point-query mask (q, n) x (q', n')
                mask = mask.repeat_interleave(N, 0).repeat_interleave(N, 1)
            return self.norm_attn(x + self.drop(self.attn(q, q, x, attn_mask=mask, need_weights=False)[0]))
        # across instances, for each point index n: sequences of length Q (MapTRv2 masks the groups here)
        xi = x.reshape(B, Q, N, D).transpose(1, 2).reshape(B * N, Q, D)
        pi = pos.reshape(B, Q, N, D).transpose(1, 2).reshape(B * N, Q, D)
        xi = self.norm_attn(xi + self.drop(self.attn(xi + pi, xi + pi, xi, attn_mask=mask, need_weights=False)[0]))
        x = xi.view(B, N, Q, D).transpose(1, 2).reshape(B * Q, N, D)
        pp = pos.reshape(B * Q, N, D)
        x = self.norm_pts(x + self.drop(self.attn_pts(x + pp, x + pp, x, need_weights=False)[0]))
        return x.view(B, Q * N, D)

    def forward(self, x, pos, reference, bev, Q, N, mask=None):
        """Args: x, pos ``(B, Q N, D)``; reference ``(B, Q N, 2)`` normalized; bev ``(B, D, H, W)``;
        mask ``(Q, Q)`` bool (``True``: instance ``i`` may not attend to instance ``j``) or ``None``.

        Returns: ``(B, Q N, D)``.
        """
        x = self._self_attention(x, pos, Q, N, mask)
        x = self.norm_cross(x + self.drop(self.cross(x + pos, reference, bev)))
        return self.norm_ffn(x + self.drop(self.ffn(x)))


def _cls_branch(d, c):
    return nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU(inplace=True),
                         nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU(inplace=True), nn.Linear(d, c))


def _reg_branch(d):
    return nn.Sequential(nn.Linear(d, d), nn.ReLU(inplace=True), nn.Linear(d, d), nn.ReLU(inplace=True),
                         nn.Linear(d, 2))


class MapDecoder(nn.Module):
    """Hierarchical queries, ``num_layers`` decoder layers, per-layer class and point heads.

    Args:
        embed_dims: ``D``.
        num_queries: ``Q`` instance queries.
        num_points: ``N`` point queries per instance.
        num_classes: class logits per instance (sigmoid).
        num_layers: ``L``.
        num_heads, num_sampling_points, ffn_dims, dropout, self_attn: see :class:`DecoderLayer`.
        reg_init: ``"zero"`` or ``"default"`` last point layer (see :meth:`reset_parameters`).
        num_one2many: instance queries of MapTRv2's one-to-many group (0: none).

    Returns (forward):
        ``(logits, points)``: lists of ``L`` tensors ``(B, Q', num_classes)`` and
        ``(B, Q', N, 2)`` in normalized ``[0, 1]`` coordinates; the last is the final layer.
        ``Q' = Q`` without the one-to-many group, ``Q + num_one2many`` with it (the first ``Q``
        are the one-to-one queries).
    """

    def __init__(self, embed_dims, num_queries=50, num_points=20, num_classes=3, num_layers=6, num_heads=8,
                 num_sampling_points=4, ffn_dims=512, dropout=0.0, self_attn="full", reg_init="zero",
                 num_one2many=0):
        super().__init__()
        self.Q, self.N, self.D = num_queries, num_points, embed_dims
        self.Q2 = int(num_one2many)
        self.reg_init = reg_init
        self.instance_embedding = nn.Embedding(num_queries, 2 * embed_dims)
        # MapTRv2's one-to-many group: its own instance queries, the point queries shared
        self.instance_embedding_one2many = nn.Embedding(self.Q2, 2 * embed_dims) if self.Q2 else None
        self.point_embedding = nn.Embedding(num_points, 2 * embed_dims)
        self.reference_points = nn.Linear(embed_dims, 2)
        layer = DecoderLayer(embed_dims, num_heads, num_sampling_points, ffn_dims, dropout, self_attn)
        self.layers = nn.ModuleList(copy.deepcopy(layer) for _ in range(num_layers))
        self.cls_branches = nn.ModuleList(_cls_branch(embed_dims, num_classes) for _ in range(num_layers))
        self.reg_branches = nn.ModuleList(_reg_branch(embed_dims) for _ in range(num_layers))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Focal-loss prior 0.01 on the class bias; xavier reference projection; last point layer
        zero (``reg_init="zero"``) or PyTorch's default (``"default"``, MapTR's)."""
        bias = -math.log((1 - 0.01) / 0.01)
        for branch in self.cls_branches:
            nn.init.constant_(branch[-1].bias, bias)
        nn.init.xavier_uniform_(self.reference_points.weight)
        nn.init.zeros_(self.reference_points.bias)
        for branch in self.reg_branches if self.reg_init == "zero" else ():  # start at the references
            nn.init.zeros_(branch[-1].weight)
            nn.init.zeros_(branch[-1].bias)

    def forward(self, bev: torch.Tensor, one2many: bool | None = None):
        """Args: bev ``(B, D, Hb, Wb)``; one2many: decode the one-to-many group too (``None``:
        when training and the group exists). Returns: ``(logits, points)`` lists (see class doc)."""
        B = bev.shape[0]
        N, D = self.N, self.D
        inst, mask = self.instance_embedding.weight, None
        if (self.training if one2many is None else one2many) and self.Q2:
            inst = torch.cat([inst, self.instance_embedding_one2many.weight])
            mask = group_attention_mask(self.Q, self.Q2, device=bev.device)
        Q = inst.shape[0]
        embed = (inst[:, None, :] + self.point_embedding.weight[None, :, :]).flatten(0, 1)
        pos, x = torch.split(embed, D, dim=-1)                                    # (Q N, D) each
        pos = pos[None].expand(B, -1, -1).to(bev.dtype)
        x = x[None].expand(B, -1, -1).to(bev.dtype)
        reference = self.reference_points(pos).sigmoid()                         # (B, Q N, 2)
        all_logits, all_points = [], []
        for layer, cls_head, reg_head in zip(self.layers, self.cls_branches, self.reg_branches):
            x = layer(x, pos, reference, bev, Q, N, mask)
            points = (inverse_sigmoid(reference) + reg_head(x)).sigmoid()
            all_points.append(points.view(B, Q, N, 2))
            all_logits.append(cls_head(x.view(B, Q, N, D).mean(2)))
            reference = points.detach()
        return all_logits, all_points
