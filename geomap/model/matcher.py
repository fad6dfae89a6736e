"""Hungarian matching of predicted map elements to ground truths (per sample, scipy).

The cost of assigning prediction ``q`` to ground truth ``g`` reads like the paper's equation::

    C[q, g] = w_cls * focal(q, label_g)
            + w_l1  * min_k sum_{n, xy} |P_q[n] - G_g^k[n]|      (k over the valid variants)
            + w_dice * (1 - (2 <R_q, R_g> + 1) / (|R_q| + |R_g| + 1))

``focal`` is MapTR's (mmdet's) ``FocalLossCost`` ``pos - neg`` with ``alpha = 0.25``,
``gamma = 2``, eps ``1e-12``; the points term is MapTR's ``OrderedPtsL1Cost`` (``cdist`` with
``p = 1`` on the flattened ``N x 2`` normalized coordinates: a SUM over points and
coordinates), minimized over the permutation-equivalent variants with ``perm_mask``
respected; ``R_q`` is prediction ``q`` soft-rendered at ``match_render_size`` with the
geometry of ``g``'s class (line or polygon), ``R_g`` the ground truth rendered the same way
(mapvr only). ``linear_sum_assignment`` minimizes the total cost.

>>> from geomap.model import get_recipe
>>> m = HungarianMatcher(get_recipe("maptr"))
>>> pts = torch.tensor([[[0.1, 0.1], [0.2, 0.1]], [[0.8, 0.8], [0.8, 0.9]]])[None]
>>> tgt = {"labels": [torch.tensor([0])], "points": [pts[0, 1:]],
...        "perms": [torch.stack([pts[0, 1], pts[0, 1].flip(0)])[None]],
...        "perm_mask": [torch.tensor([[True, True]])]}
>>> pred_idx, gt_idx, perm_idx = m(torch.zeros(1, 2, 3), pts, tgt)[0]
>>> pred_idx.tolist(), gt_idx.tolist(), perm_idx.tolist()
([1], [0], [0])
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from ..classes import DEFAULT_CLASSES, ClassTable
from ._targets import check_outputs, check_targets, default_renderer, render_normalized, render_targets
from .recipes import Recipe

__all__ = ["HungarianMatcher", "focal_cost", "points_cost", "dice_cost"]


def focal_cost(logits: torch.Tensor, labels: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0,
               eps: float = 1e-12) -> torch.Tensor:
    """MapTR's focal classification cost.

    Args:
        logits: ``(Q, C)`` class logits.
        labels: ``(n,)`` ground-truth class ids.
        alpha, gamma: focal parameters.
        eps: inside the logs.

    Returns:
        ``(Q, n)``: ``pos[:, labels] - neg[:, labels]`` with ``pos = -alpha (1-p)^gamma log(p)``,
        ``neg = -(1-alpha) p^gamma log(1-p)``, ``p = sigmoid(logits)``.

    Example:
        >>> round(float(focal_cost(torch.zeros(1, 2), torch.tensor([1]))), 6)
        -0.086643
    """
    p = logits.sigmoid()
    neg = -(1 - p + eps).log() * (1 - alpha) * p.pow(gamma)
    pos = -(p + eps).log() * alpha * (1 - p).pow(gamma)
    return pos[:, labels] - neg[:, labels]


def points_cost(points: torch.Tensor, perms: torch.Tensor, perm_mask: torch.Tensor):
    """Ordered-points L1 cost, minimized over permutation variants.

    Args:
        points: ``(Q, N, 2)`` predicted points (normalized).
        perms: ``(n, K, N, 2)`` ground-truth variants (normalized, padded).
        perm_mask: ``(n, K)`` True for real variants.

    Returns:
        ``(cost (Q, n), best_k (Q, n))``: ``min_k sum |points - perms[:, k]|`` and its argmin.

    Example:
        >>> p = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]])
        >>> g = torch.stack([p[0].flip(0), p[0]])[None]
        >>> c, k = points_cost(p, g, torch.tensor([[True, True]]))
        >>> c.tolist(), k.tolist()
        ([[0.0]], [[1]])
    """
    Q = points.shape[0]
    n, K = perms.shape[:2]
    if n == 0 or Q == 0:
        z = points.new_zeros((Q, n))
        return z, z.long()
    cost = torch.cdist(points.reshape(Q, -1), perms.reshape(n * K, -1).to(points.dtype), p=1).view(Q, n, K)
    cost = cost.masked_fill(~perm_mask[None].to(cost.device), float("inf"))
    return cost.min(-1)


def dice_cost(pred_masks: torch.Tensor, gt_masks: torch.Tensor) -> torch.Tensor:
    """Pairwise dice cost ``1 - (2 <p, g> + 1) / (sum p + sum g + 1)``.

    Args:
        pred_masks: ``(Q, H * W)`` soft masks.
        gt_masks: ``(n, H * W)`` soft masks.

    Returns:
        ``(Q, n)``.

    Example:
        >>> m = torch.tensor([[1.0, 0.0]])
        >>> dice_cost(m, torch.tensor([[1.0, 0.0], [0.0, 1.0]])).tolist()
        [[0.0, 0.667]]
    """
    inter = pred_masks @ gt_masks.transpose(0, 1)
    return 1 - (2 * inter + 1) / (pred_masks.sum(-1)[:, None] + gt_masks.sum(-1)[None, :] + 1)


class HungarianMatcher:
    """One-to-one assignment of predictions to ground truths, per sample.

    Args:
        recipe: weights (``match_cls_weight``, ``match_l1_weight``, ``match_dice_weight``), focal
            parameters, render size and softness.
        classes: class table (geometry of each class for the rendered cost).
        renderer: ``render_elements``-compatible callable; default ``geomap.render.render_elements``
            (only used when ``match_dice_weight > 0``).

    Call:
        ``matcher(logits (B, Q, C), points (B, Q, N, 2), targets, gt_masks=None)`` with
        ``targets`` the ``collate_maps`` dict. ``gt_masks`` may pass the ground truths already
        rendered at ``match_render_size`` (``(G, H * W)`` over the whole batch, from the
        criterion, so that every decoder layer reuses them).

    Returns:
        A list over the batch of ``(pred_idx, gt_idx, perm_idx)`` int64 tensors of equal
        length ``min(Q, n_b)`` on the device of ``points``; ``perm_idx`` is the chosen
        permutation variant of each matched ground truth.
    """

    def __init__(self, recipe: Recipe, classes: ClassTable = DEFAULT_CLASSES, *, renderer: Callable | None = None):
        if not isinstance(recipe, Recipe):
            raise TypeError(f"recipe: expected a Recipe (get_recipe('maptr'|'mapvr')), got {type(recipe).__name__}")
        if not isinstance(classes, ClassTable):
            raise TypeError(f"classes: expected a ClassTable, got {type(classes).__name__}")
        self.recipe, self.classes = recipe, classes
        self.use_dice = recipe.match_dice_weight > 0
        self.renderer = renderer if renderer is not None or not self.use_dice else default_renderer()

    @torch.no_grad()
    def cost_matrices(self, logits, points, targets, gt_masks=None) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per sample ``(C (Q, n), best_perm (Q, n))``, the total cost before assignment."""
        logits_l, points_l = check_outputs({"logits": logits, "points": points})
        logits, points = logits_l[0], points_l[0]
        B, Q, N = points.shape[:3]
        r = self.recipe
        need_dense = self.use_dice and r.gt_render == "dense"
        check_targets(targets, B, N, self.classes, need_dense)
        device, dtype = points.device, points.dtype
        if self.use_dice:
            size = r.match_render_size
            if gt_masks is None:
                gt_masks, offsets = render_targets(targets, size, r, self.classes, self.renderer, dtype, device)
            else:
                offsets = np.cumsum([0] + [int(t.shape[0]) for t in targets["labels"]]).tolist()
            # the predictions rendered once per geometry present among the batch's ground truths
            all_labels = torch.cat([t.to(device) for t in targets["labels"]]).long()
            poly = self.classes.polygon_mask(all_labels)
            reps = {}
            for is_poly, ids in ((False, self.classes.line_ids), (True, self.classes.polygon_ids)):
                if ids and bool((poly == is_poly).any()):
                    lab = torch.full((B * Q,), ids[0], dtype=torch.long, device=device)
                    reps[is_poly] = render_normalized(self.renderer, points.reshape(B * Q, N, 2), lab, size, r,
                                                      self.classes).reshape(B, Q, -1)
        out = []
        for b in range(B):
            labels = targets["labels"][b].to(device).long()
            n = labels.shape[0]
            if n == 0:
                out.append((points.new_zeros((Q, 0)), torch.zeros((Q, 0), dtype=torch.long, device=device)))
                continue
            cost = r.match_cls_weight * focal_cost(logits[b].to(dtype), labels, r.focal_alpha, r.focal_gamma)
            pc, best = points_cost(points[b], targets["perms"][b].to(device), targets["perm_mask"][b].to(device))
            cost = cost + r.match_l1_weight * pc
            if self.use_dice:
                g = gt_masks[offsets[b]:offsets[b + 1]]
                poly_b = self.classes.polygon_mask(labels)
                dc = torch.zeros_like(cost)
                for is_poly, masks in reps.items():
                    sel = poly_b == is_poly
                    if bool(sel.any()):
                        dc[:, sel] = dice_cost(masks[b], g[sel])
                cost = cost + r.match_dice_weight * dc
            out.append((cost, best))
        return out

    @torch.no_grad()
    def __call__(self, logits, points, targets, gt_masks=None):
        """See the class docstring."""
        device = points[-1].device if isinstance(points, (list, tuple)) else points.device
        result = []
        for cost, best in self.cost_matrices(logits, points, targets, gt_masks):
            if cost.shape[1] == 0:
                e = torch.zeros(0, dtype=torch.long, device=device)
                result.append((e, e, e))
                continue
            c = torch.nan_to_num(cost.detach().double().cpu(), nan=1e12, posinf=1e12, neginf=-1e12).numpy()
            rows, cols = linear_sum_assignment(c)
            rows_t = torch.as_tensor(rows, dtype=torch.long, device=device)
            cols_t = torch.as_tensor(cols, dtype=torch.long, device=device)
            result.append((rows_t, cols_t, best[rows_t, cols_t].long()))
        return result
