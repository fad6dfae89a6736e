"""Shared helpers of the matcher and the criterion: target validation, batched soft rendering
of normalized points, the default renderer. Private: the public API is in matcher.py/losses.py."""
from __future__ import annotations

from typing import Callable, Mapping

import torch

from ..classes import ClassTable

REQUIRED = ("labels", "points", "perms", "perm_mask")
DENSE = ("dense", "dense_lengths")


def default_renderer() -> Callable:
    """``geomap.render.render_elements`` (imported lazily: geomap.render is a leaf package)."""
    try:
        from geomap.render.soft import render_elements
    except ImportError as e:  # pragma: no cover - only before geomap.render.soft exists
        raise ImportError("the rendered dice terms need geomap.render.render_elements (the soft renderer); "
                          f"it could not be imported: {e}") from e
    return render_elements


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
