"""Shared helpers of the matcher and the criterion: target validation, batched soft rendering
of normalized points, the default renderer. Private: the public API is in matcher.py/losses.py."""
from __future__ import annotations

from typing import Callable, Mapping

import torch

from ..classes import ClassTable

REQUIRED = ("labels", "points", "perms", "perm_mask")
DENSE = ("dense", "dense_lengths")


def default_renderer() -> Callable:
    """``geomap.render.render_elements`` (imported when first needed)."""
    from geomap.render.soft import render_elements

    return render_elements


@torch.no_grad()
def bev_seg_targets(targets, size, classes: ClassTable, *, device=None) -> torch.Tensor:
    """Per-class binary BEV masks of the ground truths, for the auxiliary segmentation loss.

    Each ground truth's fixed-N points (normalized, ``(x, y) * (W, H)`` = soft-renderer pixel
    units, as the decoder's sampling) are drawn by OpenCV at ``size``: lines one pixel wide,
    polygons filled; the masks of a class are united.

    Args:
        targets: the ``collate_maps`` dict (``labels``, ``points``).
        size: ``(H, W)``, the BEV feature grid.
        classes: class table (geometry per class).
        device: where the result goes.

    Returns:
        ``(B, C, H, W)`` float masks, 0 or 1.

    Example:
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> t = {"labels": [torch.tensor([2])], "points": [torch.tensor([[[0.1, 0.5], [0.9, 0.5]]])]}
        >>> m = bev_seg_targets(t, (4, 10), DEFAULT_CLASSES)
        >>> m.shape, m[0, 2, 2].tolist()
        (torch.Size([1, 3, 4, 10]), [0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    """
    from geomap.render.hard import hard_render

    H, W = (int(v) for v in size)
    B, C = len(targets["labels"]), classes.num_classes
    out = torch.zeros((B, C, H, W))
    scale = torch.tensor([W, H], dtype=torch.float64)
    for b, (lab, pts) in enumerate(zip(targets["labels"], targets["points"])):
        if not lab.numel():
            continue
        lab = lab.long().cpu()
        pix = pts.detach().cpu().double() * scale - 0.5  # OpenCV's integer coordinate is a pixel centre
        masks = hard_render(pix.numpy(), (H, W), [classes.geometry(int(c)) for c in lab], shift=2)
        out[b].index_add_(0, lab, torch.from_numpy(masks).float())
    return out.clamp_(max=1.0).to(device) if device is not None else out.clamp_(max=1.0)


def check_outputs(outputs) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Validate ``{"logits": [(B, Q, C)] * L, "points": [(B, Q, N, 2)] * L}``."""
    if not isinstance(outputs, Mapping) or "logits" not in outputs or "points" not in outputs:
        raise ValueError("outputs: expected a dict with 'logits' [(B, Q, C)] * L and 'points' [(B, Q, N, 2)] * L, "
                         f"got {type(outputs).__name__} with keys {sorted(outputs) if isinstance(outputs, Mapping) else None}")
    logits, points = outputs["logits"], outputs["points"]
    if isinstance(logits, torch.Tensor):
        logits = [logits]
    if isinstance(points, torch.Tensor):
        points = [points]
    if len(logits) != len(points) or not logits:
        raise ValueError(f"outputs: expected as many 'logits' as 'points' layers (>= 1), got {len(logits)} and {len(points)}")
    for lg, pt in zip(logits, points):
        if not isinstance(lg, torch.Tensor) or lg.dim() != 3:
            raise ValueError(f"outputs['logits']: expected tensors of shape (B, Q, C), got {getattr(lg, 'shape', type(lg))}")
        if not isinstance(pt, torch.Tensor) or pt.dim() != 4 or pt.shape[-1] != 2 or tuple(pt.shape[:2]) != tuple(lg.shape[:2]):
            raise ValueError(f"outputs['points']: expected tensors of shape {tuple(lg.shape[:2]) + ('N', 2)}, "
                             f"got {tuple(getattr(pt, 'shape', ()))}")
    return list(logits), list(points)


def check_targets(targets, batch: int, num_points: int, classes: ClassTable, need_dense: bool) -> None:
    """Validate the ``collate_maps`` dict (lists of per-sample tensors)."""
    if not isinstance(targets, Mapping):
        raise TypeError(f"targets: expected the dict of collate_maps, got {type(targets).__name__}")
    keys = REQUIRED + (DENSE if need_dense else ())
    missing = [k for k in keys if k not in targets]
    if missing:
        raise ValueError(f"targets: missing key(s) {missing} (expected the dict of geomap.data.collate_maps)")
    for k in keys:
        if len(targets[k]) != batch:
            raise ValueError(f"targets[{k!r}]: expected a list of {batch} per-sample tensors (the batch of the "
                             f"outputs), got {len(targets[k])}")
    for b in range(batch):
        lab, pts, perms, mask = (targets[k][b] for k in REQUIRED)
        if not isinstance(lab, torch.Tensor) or lab.dim() != 1 or lab.dtype.is_floating_point:
            raise ValueError(f"targets['labels'][{b}]: expected an integer tensor (n,), got {getattr(lab, 'shape', type(lab))}")
        n = lab.shape[0]
        if tuple(pts.shape) != (n, num_points, 2):
            raise ValueError(f"targets['points'][{b}]: expected shape ({n}, {num_points}, 2), got {tuple(pts.shape)}")
        if perms.dim() != 4 or perms.shape[0] != n or tuple(perms.shape[2:]) != (num_points, 2):
            raise ValueError(f"targets['perms'][{b}]: expected shape ({n}, K, {num_points}, 2), got {tuple(perms.shape)}")
        if tuple(mask.shape) != tuple(perms.shape[:2]) or mask.dtype != torch.bool:
            raise ValueError(f"targets['perm_mask'][{b}]: expected a bool tensor of shape {tuple(perms.shape[:2])}, "
                             f"got {mask.dtype} {tuple(mask.shape)}")
        if n and not bool(mask.any(1).all()):
            raise ValueError(f"targets['perm_mask'][{b}]: every element needs at least one valid variant")
        classes.polygon_mask(lab)  # raises ValueError for unknown class ids
        if need_dense:
            dense, dl = targets["dense"][b], targets["dense_lengths"][b]
            if dense.dim() != 3 or dense.shape[0] != n or dense.shape[-1] != 2 or tuple(dl.shape) != (n,):
                raise ValueError(f"targets['dense'][{b}] / ['dense_lengths'][{b}]: expected ({n}, M, 2) and ({n},), "
                                 f"got {tuple(dense.shape)} and {tuple(dl.shape)}")


def render_normalized(renderer, points, labels, size, recipe, classes, lengths=None) -> torch.Tensor:
    """Render ``(M, P, 2)`` normalized points as ``(M, H, W)`` soft masks by class geometry."""
    H, W = size
    if points.shape[0] == 0:
        return points.new_zeros((0, H, W))
    scale = torch.tensor([W, H], dtype=points.dtype, device=points.device)
    if recipe.polygon_render == "line":  # polygon classes drawn as their closed rings' outlines
        classes = ClassTable({c.id: (c.name, "line") for c in classes})
    # a renderer needs the line_grad keyword only for the public backward
    extra = {} if recipe.line_grad == "exact" else {"line_grad": recipe.line_grad}
    return renderer(points * scale, labels, (H, W), classes=classes, tau_line=recipe.tau_line,
                    tau_polygon=recipe.tau_polygon, lengths=lengths, squared=recipe.squared, **extra)


@torch.no_grad()
def render_targets(targets, size, recipe, classes, renderer, dtype, device) -> tuple[torch.Tensor, list[int]]:
    """All ground truths of the batch rendered once: ``(G, H * W)`` and per-sample offsets.

    ``recipe.gt_render == "dense"`` renders the original geometry (``dense`` + lengths),
    ``"fixed"`` the fixed-N points.
    """
    labels = torch.cat([t.to(device) for t in targets["labels"]]) if targets["labels"] else torch.zeros(0, dtype=torch.long)
    offsets = [0]
    for t in targets["labels"]:
        offsets.append(offsets[-1] + int(t.shape[0]))
    G = offsets[-1]
    H, W = size
    if G == 0:
        return torch.zeros((0, H * W), dtype=dtype, device=device), offsets
    if recipe.gt_render == "dense":
        M = max(int(d.shape[1]) for d in targets["dense"])
        chunks = []
        for d in targets["dense"]:
            d = d.to(device=device, dtype=dtype)
            if d.shape[1] < M:
                d = torch.cat([d, d.new_zeros(d.shape[0], M - d.shape[1], 2)], 1)
            chunks.append(d)
        pts = torch.cat(chunks)
        lengths = torch.cat([t.to(device) for t in targets["dense_lengths"]]).long()
        masks = render_normalized(renderer, pts, labels.long(), size, recipe, classes, lengths)
    else:
        pts = torch.cat([t.to(device=device, dtype=dtype) for t in targets["points"]])
        masks = render_normalized(renderer, pts, labels.long(), size, recipe, classes)
    return masks.reshape(G, H * W), offsets
