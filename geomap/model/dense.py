"""Dense auxiliary supervision of the camera branch (MapTRv2): perspective-view segmentation and depth.

Two heads read the neck's per-camera features ``(B * C, D, h', w')`` (stride ``neck_stride``),
each a 3 x 3 conv, ReLU and a 1 x 1 conv, as MapTRv2's ``pv_seg_head`` (and the BEV seg head):

- :class:`PVSegHead`: ``num_classes`` logits per feature cell (bias prior 0.01, as the BEV
  segmentation head), supervised by the perspective-view ground truth of the synthetic views
  (:func:`geomap.data.rendered.pv_ground_truth`) max-pooled to the feature grid
  (:func:`pv_seg_targets`) with MapTRv2's ``SimpleLoss`` (:func:`pv_seg_loss`: binary
  cross-entropy with logits, ``pos_weight`` 1, mean over the cells);
- :class:`DepthHead`: ``D`` depth-bin logits per cell, supervised as BEVDepth (and MapTRv2's
  ``LSSTransform``) do: per cell the minimum valid depth (:func:`cell_min_depth`), one bin
  (:func:`depth_bin_index`), the binary cross-entropy of the softmax over bins against the
  one-hot bin on the cells with a depth in range (:func:`depth_loss`).

>>> head = PVSegHead(8, 3)
>>> head(torch.zeros(2, 8, 4, 7)).shape, round(float(head(torch.zeros(1, 8, 1, 1)).detach().sigmoid().mean()), 3)
(torch.Size([2, 3, 4, 7]), 0.01)
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["PVSegHead", "DepthHead", "num_depth_bins", "pv_seg_targets", "cell_min_depth", "depth_bin_index",
           "pv_seg_loss", "depth_loss", "DEPTH_LOSSES"]

DEPTH_LOSSES = ("bevdepth", "maptrv2")


class _ConvHead(nn.Sequential):
    """3 x 3 conv, ReLU, 1 x 1 conv: ``(N, cin, h, w) -> (N, cout, h, w)``."""

    def __init__(self, cin: int, cout: int, prior: float | None = None):
        super().__init__(nn.Conv2d(cin, cin, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(cin, cout, 1))
        if prior is not None:
            nn.init.constant_(self[-1].bias, -math.log((1 - prior) / prior))


class PVSegHead(_ConvHead):
    """Perspective-view segmentation logits ``(N, num_classes, h, w)`` of image features
    ``(N, cin, h, w)`` (sigmoid prior 0.01 at initialization).

    Example:
        >>> PVSegHead(4, 3)(torch.zeros(1, 4, 2, 2)).shape
        torch.Size([1, 3, 2, 2])
    """

    def __init__(self, cin: int, num_classes: int):
        super().__init__(cin, num_classes, prior=0.01)


class DepthHead(_ConvHead):
    """Depth-bin logits ``(N, bins, h, w)`` of image features ``(N, cin, h, w)`` (softmax over bins).

    Example:
        >>> DepthHead(4, 68)(torch.zeros(1, 4, 2, 2)).shape
        torch.Size([1, 68, 2, 2])
    """

    def __init__(self, cin: int, bins: int):
        super().__init__(cin, bins)


def num_depth_bins(bins) -> int:
    """The number of bins ``round((max - min) / step)`` of ``bins = (min, max, step)`` metres.

    Example:
        >>> num_depth_bins((1.0, 35.0, 0.5))
        68
    """
    lo, hi, step = (float(v) for v in bins)
    return int(round((hi - lo) / step))


def _pool(x: torch.Tensor, stride: int, fill, reduce) -> torch.Tensor:
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride: expected a positive integer, got {stride!r}")
    if x.dim() < 2:
        raise ValueError(f"expected a tensor (..., h, w), got shape {tuple(x.shape)}")
    h, w = x.shape[-2:]
    hc, wc = -(-h // stride), -(-w // stride)  # the backbone's ceil of every stride-2 stage
    x = F.pad(x, (0, wc * stride - w, 0, hc * stride - h), value=fill)
    x = x.reshape(*x.shape[:-2], hc, stride, wc, stride)
    return reduce(reduce(x, -1), -2)


@torch.no_grad()
def pv_seg_targets(mask: torch.Tensor, stride: int) -> torch.Tensor:
    """The perspective-view masks at the feature grid: a cell is positive if any of its pixels is.

    Max-pooling keeps every element in the targets: a line is a few pixels wide in the image,
    so at stride 16 almost no cell is mostly line, and a mean or a nearest pick would drop the
    thin (far, or narrow) lines that the head should learn; MapTRv2 reaches the same by drawing
    its perspective ground truth directly at the feature resolution (lines 1 cell thick).
    Cells are ``stride`` x ``stride`` pixels from the top-left corner; a partial last row or
    column of cells (``h`` not a multiple of the stride) reads the pixels it has, as the
    backbone's padded convolutions do (``ceil(h / stride)`` cells).

    Args:
        mask: ``(..., h, w)`` bool (or 0/1) masks.
        stride: the feature stride (``model.backbone.neck_stride``).

    Returns:
        ``(..., ceil(h / stride), ceil(w / stride))`` bool.

    Example:
        >>> m = torch.zeros(1, 4, 6, dtype=torch.bool); m[0, 3, 5] = True
        >>> pv_seg_targets(m, 2)[0].tolist()
        [[False, False, False], [False, False, True]]
    """
    mask = torch.as_tensor(mask).bool()
    return _pool(mask, stride, False, lambda x, d: x.any(d))


@torch.no_grad()
def cell_min_depth(depth: torch.Tensor, stride: int) -> torch.Tensor:
    """Per feature cell the minimum valid depth (BEVDepth's ``get_downsampled_gt_depth``).

    Valid: finite and > 0 (the simulator's ``inf`` is sky, BEVDepth's 0 no LiDAR hit); a cell
    without a valid pixel gets ``inf``. Cells as :func:`pv_seg_targets`.

    Args:
        depth: ``(..., h, w)`` camera depth in metres.
        stride: the feature stride.

    Returns:
        ``(..., ceil(h / stride), ceil(w / stride))`` float.

    Example:
        >>> d = torch.tensor([[[5.0, 3.0, float("inf"), 0.0]]])
        >>> cell_min_depth(d, 2).tolist()
        [[[3.0, inf]]]
    """
    depth = torch.as_tensor(depth)
    if not depth.dtype.is_floating_point:
        raise TypeError(f"depth: expected a float tensor, got {depth.dtype}")
    depth = torch.where(torch.isfinite(depth) & (depth > 0), depth, torch.full_like(depth, float("inf")))
    return _pool(depth, stride, float("inf"), lambda x, d: x.amin(d))


def depth_bin_index(depth: torch.Tensor, bins) -> torch.Tensor:
    """The depth bin of each cell, ``-1`` where the depth is out of range (ignored).

    BEVDepth's (and MapTRv2's) rule: ``v = (d - (min - step)) / step``; bin ``int(v) - 1`` for
    ``1 <= v < D + 1``, i.e. bin ``j`` holds ``[min + j step, min + (j + 1) step)``.

    Args:
        depth: ``(...)`` metres (:func:`cell_min_depth`; ``inf``: none).
        bins: ``(min, max, step)`` metres (``model.depth_bins``).

    Returns:
        ``(...)`` long in ``[-1, D)``.

    Example:
        >>> depth_bin_index(torch.tensor([0.5, 1.0, 1.49, 34.99, 35.0, float("inf")]), (1.0, 35.0, 0.5)).tolist()
        [-1, 0, 0, 67, -1, -1]
    """
    lo, _, step = (float(v) for v in bins)
    D = num_depth_bins(bins)
    v = (depth - (lo - step)) / step
    ok = (v >= 1) & (v < D + 1)
    return torch.where(ok, torch.where(ok, v, torch.ones_like(v)).long() - 1, torch.full_like(v, -1).long())


def _check_pair(logits, target, name, tdesc):
    if not isinstance(logits, torch.Tensor) or logits.dim() != 5:
        raise ValueError(f"outputs[{name!r}]: expected logits (B, C, K, h, w), got "
                         f"{tuple(logits.shape) if isinstance(logits, torch.Tensor) else type(logits).__name__}")
    if not isinstance(target, torch.Tensor) or tuple(target.shape) != tdesc:
        raise ValueError(f"targets for {name!r}: expected shape {tdesc} (the logits' grid), got "
                         f"{tuple(target.shape) if isinstance(target, torch.Tensor) else type(target).__name__}")


def pv_seg_loss(logits: torch.Tensor, target: torch.Tensor, valid: torch.Tensor | None = None,
                pos_weight: float = 1.0) -> torch.Tensor:
    """MapTRv2's perspective-view segmentation loss (its ``SimpleLoss``): binary cross-entropy
    with logits, positives weighted by ``pos_weight``, mean over the cells of the ``valid``
    samples (a real sample without rendered truth is left out; none valid: 0, with a graph).

    Args:
        logits: ``(B, C, K, h, w)``.
        target: ``(B, C, K, h, w)`` bool / 0-1 (:func:`pv_seg_targets`).
        valid: ``(B,)`` bool (``None``: all).
        pos_weight: weight of the positive cells (MapTRv2's pv seg: 1.0).

    Returns:
        Scalar tensor.

    Example:
        >>> round(float(pv_seg_loss(torch.zeros(1, 1, 1, 1, 2), torch.tensor([[[[[1, 0]]]]]))), 4)
        0.6931
    """
    _check_pair(logits, target, "pv_seg", tuple(logits.shape) if isinstance(logits, torch.Tensor) else None)
    valid = torch.ones(logits.shape[0], dtype=torch.bool, device=logits.device) if valid is None else valid.bool()
    if not bool(valid.any()):
        return logits.sum() * 0.0
    x, t = logits[valid], target[valid].to(logits.dtype)
    return F.binary_cross_entropy_with_logits(x, t, pos_weight=x.new_tensor(float(pos_weight)))


def depth_loss(logits: torch.Tensor, index: torch.Tensor, mode: str = "bevdepth") -> torch.Tensor:
    """The depth loss of BEVDepth (``mode="bevdepth"``) or MapTRv2 (``"maptrv2"``).

    The predicted distribution is the softmax of ``logits`` over the bins. ``bevdepth``: the
    binary cross-entropy of every bin against the one-hot target bin, summed over the bins and
    the cells with a target (``index >= 0``), divided by their count (``max(1, n)``).
    ``maptrv2``: its ``LSSTransform`` keeps only the target bins' entries (``fg_mask =
    depth_labels > 0``), i.e. ``-log p(target bin)`` summed over the same cells, same divisor.
    Logs are clamped at -100 as ``F.binary_cross_entropy``.

    Args:
        logits: ``(B, C, D, h, w)``.
        index: ``(B, C, h, w)`` long bin per cell, ``-1`` ignored (:func:`depth_bin_index`).
        mode: ``"bevdepth"`` or ``"maptrv2"``.

    Returns:
        Scalar tensor (0 with a graph when no cell has a target).

    Example:
        >>> round(float(depth_loss(torch.zeros(1, 1, 2, 1, 1), torch.tensor([[[[1]]]]))), 4)  # 2 x -log(1/2)
        1.3863
    """
    if mode not in DEPTH_LOSSES:
        raise ValueError(f"mode: expected one of {DEPTH_LOSSES}, got {mode!r}")
    if not isinstance(logits, torch.Tensor) or logits.dim() != 5:
        raise ValueError(f"outputs['depth_logits']: expected (B, C, D, h, w), got "
                         f"{tuple(logits.shape) if isinstance(logits, torch.Tensor) else type(logits).__name__}")
    B, C, D, h, w = logits.shape
    _check_pair(logits, index, "depth_logits", (B, C, h, w))
    ok = index >= 0
    n = int(ok.sum())
    if n == 0:
        return logits.sum() * 0.0
    probs = logits.movedim(2, -1)[ok].softmax(-1)  # (n, D)
    onehot = F.one_hot(index[ok], D).to(probs.dtype)
    if mode == "bevdepth":
        return F.binary_cross_entropy(probs, onehot, reduction="sum") / max(1.0, n)
    return -probs.gather(1, index[ok][:, None]).log().clamp(min=-100).sum() / max(1.0, n)
