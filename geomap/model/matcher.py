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

Rendering every prediction with every geometry is the expensive part of the mapvr matching
(most of the ``Q`` predictions are far from every ground truth). With
``recipe.match_dice_pruning`` (default) the matcher renders lazily and stays exact: since
``0 <= dice < 1``, the matrices with the unrendered pairs at dice 1 (``C_up``) and at a lower
bound (``C_lo``: ``(|g| - M) / (M + |g| + 1)`` with ``M`` the ground truth's mass inside the
prediction's support, its segments' boxes grown by the renderer's reach; ``1 - 1 / (|g| + 1)``
when disjoint) bound the full one, ``min C_lo <= min C <= C(s) <= C_up(s)`` for the optimum ``s``
of ``C_up``; when both optimal totals agree ``s`` is optimal for the full matrix, otherwise the
unrendered pairs of the two optima are rendered and the bounds tightened (it terminates: each
round renders at least one pair of the lower-bound optimum, and also the pairs whose lower
bound beats the current cost of their ground truth's match). :meth:`HungarianMatcher.match_layers`
matches all decoder layers in one call. It starts from the two cheapest
(focal + L1) predictions of every ground truth.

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

import math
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
        self.reach = _renderer_reach(self.renderer)

    def _support_radius(self, is_poly: bool) -> float | None:
        """Pixels beyond which a rendered element is exactly 0 (outside its points' box), or
        ``None`` when the renderer does not say (then no disjointness bound is used)."""
        if self.reach is None:
            return None
        tau = self.recipe.tau_polygon if is_poly else self.recipe.tau_line
        return (math.sqrt(self.reach * tau) if self.recipe.squared else self.reach * tau) + 1.0

    def _dice_lower_bounds(self, points, gt_masks, spans, polys):
        """Per sample ``(Q, n)`` lower bounds of the dice cost without rendering.

        A rendered line is exactly 0 outside the union of its segments' boxes grown by the
        renderer's reach, a polygon outside its points' box grown by the reach. With
        ``R_q <= 1`` the intersection ``I = <R_q, R_g>`` is at most the ground truth's mass ``M``
        inside that support (a summed-area table of the mask, 4 look-ups per box; a line's
        support mass is bounded by the sum over its segments' boxes and by its whole box), and
        also ``I <= |R_q|``, so ``dice = 1 - (2 I + 1) / (|R_q| + |R_g| + 1)
        >= (|R_g| - M) / (M + |R_g| + 1)`` (``1 - 1 / (|R_g| + 1)`` when disjoint, 0 when the
        support holds all of the ground truth), less a slack for the rounding of the rendered
        dice (``1e-5`` in float32, ``1e-12`` in float64).
        """
        Q = points.shape[1]
        H, W = self.recipe.match_render_size
        out = [points.new_zeros((Q, sl.stop - sl.start)) for sl in spans]
        if self.reach is None or gt_masks.shape[0] == 0:
            return out
        slack = 1e-5 if points.dtype != torch.float64 else 1e-12
        G = gt_masks.shape[0]
        sat = torch.zeros(G, H + 1, W + 1, dtype=torch.float64, device=gt_masks.device)
        sat[:, 1:, 1:] = gt_masks.view(G, H, W).double().cumsum(1).cumsum(2)
        flat = sat.flatten(1)                                                    # (G, (H+1)(W+1))
        mass = flat[:, -1]
        px = (points * torch.tensor([W, H], dtype=points.dtype, device=points.device)).double()
        seg_lo = torch.minimum(px[:, :, 1:], px[:, :, :-1])                     # (B, Q, N-1, 2)
        seg_hi = torch.maximum(px[:, :, 1:], px[:, :, :-1])
        all_lo, all_hi = px.min(2, keepdim=True).values, px.max(2, keepdim=True).values  # (B, Q, 1, 2)

        def box_mass(rows, lo, hi, r):
            """Mass of the ground truths ``rows`` in the pixel boxes ``[lo - r, hi + r]``: ``(m, Q, S)``."""
            # pixel index ranges whose centres (j + 0.5, i + 0.5) lie in [lo - r, hi + r]
            j0 = torch.ceil(lo[..., 0] - r - 0.5).clamp(0, W).long()
            j1 = torch.maximum(torch.floor(hi[..., 0] + r - 0.5).clamp(-1, W - 1).long() + 1, j0)
            i0 = torch.ceil(lo[..., 1] - r - 0.5).clamp(0, H).long()
            i1 = torch.maximum(torch.floor(hi[..., 1] + r - 0.5).clamp(-1, H - 1).long() + 1, i0)
            t = flat.index_select(0, rows)
            look = lambda i, j: t[:, (i * (W + 1) + j).flatten()].view(len(rows), *i.shape)  # noqa: E731
            return (look(i1, j1) - look(i0, j1) - look(i1, j0) + look(i0, j0)).clamp(min=0)

        for b, sl in enumerate(spans):
            n = sl.stop - sl.start
            if n == 0:
                continue
            m_up = torch.zeros(Q, n, dtype=torch.float64, device=points.device)
            for is_poly in (False, True):
                cols = (polys[b] == is_poly).nonzero().flatten()
                if cols.numel() == 0:
                    continue
                r = self._support_radius(is_poly)
                rows = cols + sl.start
                m = box_mass(rows, all_lo[b], all_hi[b], r)[..., 0]                    # (m, Q)
                if not is_poly:
                    m = torch.minimum(m, box_mass(rows, seg_lo[b], seg_hi[b], r).sum(-1))
                m_up[:, cols] = m.transpose(0, 1)
            g = mass[sl][None, :]
            m_up = torch.minimum(m_up, g)
            bound = ((g - m_up) / (m_up + g + 1) - slack).clamp(min=0)
            out[b] = bound.to(points.dtype)
        return out

    # -- the cost terms -----------------------------------------------------------------
    def _cheap(self, logits, points, targets):
        """Validated inputs and, per sample, the focal + L1 part ``(Q, n)``, best variant, polygon mask."""
        logits_l, points_l = check_outputs({"logits": logits, "points": points})
        logits, points = logits_l[0], points_l[0]
        B, Q, N = points.shape[:3]
        r = self.recipe
        check_targets(targets, B, N, self.classes, self.use_dice and r.gt_render == "dense")
        cheap, bests, polys = [], [], []
        for b in range(B):
            labels = targets["labels"][b].to(points.device).long()
            cost = r.match_cls_weight * focal_cost(logits[b].to(points.dtype), labels, r.focal_alpha, r.focal_gamma)
            pc, best = points_cost(points[b], targets["perms"][b].to(points.device),
                                   targets["perm_mask"][b].to(points.device))
            cheap.append(cost + r.match_l1_weight * pc)
            bests.append(best)
            polys.append(self.classes.polygon_mask(labels))
        return points, cheap, bests, polys

    def _gt_masks(self, targets, points, gt_masks, repeat: int = 1):
        """Ground-truth masks ``(G, H * W)`` and each (stacked) sample's slice of their rows: the
        batch's ``B`` samples, ``repeat`` times (the decoder layers share the masks)."""
        r = self.recipe
        if gt_masks is None:
            gt_masks, offsets = render_targets(targets, r.match_render_size, r, self.classes, self.renderer,
                                               points.dtype, points.device)
        else:
            offsets = np.cumsum([0] + [int(t.shape[0]) for t in targets["labels"]]).tolist()
        spans = [slice(offsets[b], offsets[b + 1]) for b in range(len(offsets) - 1)]
        return gt_masks, spans * repeat

    def _render_jobs(self, points, jobs, gt_masks, spans, polys, dice, known):
        """Render predictions ``(b, is_poly, q)`` with one geometry and fill their dice costs."""
        if not jobs:
            return
        line_id = self.classes.line_ids[0] if self.classes.line_ids else None
        poly_id = self.classes.polygon_ids[0] if self.classes.polygon_ids else None
        pts = torch.cat([points[b, q] for b, _, q in jobs])
        labs = torch.cat([torch.full((q.numel(),), poly_id if is_poly else line_id, dtype=torch.long,
                                     device=points.device) for _, is_poly, q in jobs])
        masks = render_normalized(self.renderer, pts, labs, self.recipe.match_render_size, self.recipe,
                                  self.classes).flatten(1)
        start = 0
        for b, is_poly, q in jobs:
            sel = (polys[b] == is_poly).nonzero().flatten()
            g = gt_masks[spans[b]][sel]
            block = dice_cost(masks[start:start + q.numel()], g)
            start += q.numel()
            dice[b][q[:, None], sel[None, :]] = block
            known[b][q[:, None], sel[None, :]] = True

    @staticmethod
    def _jobs_for(b, pairs, polys_b, known_b):
        """Jobs (b, is_poly, queries) that make the (q, g) ``pairs`` known."""
        jobs = []
        q_all, g_all = pairs
        for is_poly in (False, True):
            m = (polys_b[g_all] == is_poly) & ~known_b[q_all, g_all]
            if bool(m.any()):
                jobs.append((b, is_poly, q_all[m].unique()))
        return jobs

    @torch.no_grad()
    def cost_matrices(self, logits, points, targets, gt_masks=None) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per sample the FULL cost matrix ``(C (Q, n), best_perm (Q, n))`` (every prediction
        rendered with every ground-truth geometry present in its sample)."""
        points, cheap, bests, polys = self._cheap(logits, points, targets)
        if not self.use_dice:
            return list(zip(cheap, bests))
        gt_masks, spans = self._gt_masks(targets, points, gt_masks)
        return self._full_costs(points, cheap, bests, polys, gt_masks, spans)

    def _full_costs(self, points, cheap, bests, polys, gt_masks, spans):
        """Every prediction rendered with every ground-truth geometry of its sample."""
        Q = points.shape[1]
        dice = [torch.ones_like(c) for c in cheap]
        known = [torch.zeros_like(c, dtype=torch.bool) for c in cheap]
        jobs = []
        for b, c in enumerate(cheap):
            for is_poly in (False, True):
                if c.shape[1] and bool((polys[b] == is_poly).any()):
                    jobs.append((b, is_poly, torch.arange(Q, device=points.device)))
        self._render_jobs(points, jobs, gt_masks, spans, polys, dice, known)
        w = self.recipe.match_dice_weight
        return [(c + w * d, k) for c, d, k in zip(cheap, dice, bests)]

    @torch.no_grad()
    def __call__(self, logits, points, targets, gt_masks=None):
        """See the class docstring."""
        return self._match(logits, points, targets, gt_masks, 1)

    @torch.no_grad()
    def match_layers(self, logits, points, targets, gt_masks=None) -> list[list[tuple]]:
        """Match every decoder layer at once: ``logits [(B, Q, C)] * L``, ``points [(B, Q, N, 2)] * L``.

        The layers are matched as ``L x B`` independent samples of one call (one render call per
        lazy round for all of them, the ground-truth masks and their bounds computed once), so
        the result equals ``[matcher(lg, pt, targets) for lg, pt in zip(logits, points)]``.

        Returns:
            A list over the layers of the per-sample lists of ``__call__``.
        """
        if not isinstance(logits, (list, tuple)) or not isinstance(points, (list, tuple)) or len(logits) != len(points) \
                or not logits:
            raise ValueError("logits, points: expected two lists of the same length >= 1 (one tensor per layer), "
                             f"got {type(logits).__name__} and {type(points).__name__}")
        L = len(logits)
        if L == 1:
            return [self(logits[0], points[0], targets, gt_masks)]
        check_outputs({"logits": list(logits), "points": list(points)})
        if any(lg.shape != logits[0].shape or pt.shape != points[0].shape for lg, pt in zip(logits, points)):
            raise ValueError("logits, points: expected every layer to have the shapes of the first "
                             f"{tuple(logits[0].shape)} and {tuple(points[0].shape)}, got "
                             f"{[tuple(t.shape) for t in logits]} and {[tuple(t.shape) for t in points]}")
        B = logits[0].shape[0]
        stacked = {k: list(v) * L for k, v in targets.items() if isinstance(v, (list, tuple))} \
            if isinstance(targets, dict) else targets
        flat = self._match(torch.cat(list(logits)), torch.cat(list(points)), stacked, gt_masks, L, targets)
        return [flat[layer * B:(layer + 1) * B] for layer in range(L)]

    def _match(self, logits, points, targets, gt_masks, repeat, base_targets=None):
        """Assignments of the samples of ``logits``/``points``: the ``B`` samples of
        ``base_targets`` (default ``targets``) stacked ``repeat`` times."""
        points, cheap, bests, polys = self._cheap(logits, points, targets)
        if not self.use_dice:
            costs = list(zip(cheap, bests))                                  # C = w_cls C_cls + w_l1 C_l1
        else:
            # the ground truths are rendered once for all stacked layers; each sample's rows by span
            gt_masks, spans = self._gt_masks(base_targets if base_targets is not None else targets, points,
                                             gt_masks, repeat)
            if self.recipe.match_dice_pruning:  # the same assignment, rendering only what proves it
                return self._match_pruned(points, cheap, bests, polys, gt_masks, spans)
            costs = self._full_costs(points, cheap, bests, polys, gt_masks, spans)  # ... + w_dice C_dice
        return [_assign(c, k, points.device) for c, k in costs]

    # -- the exact lazy pruning (``recipe.match_dice_pruning``) ----------------------------
    def _match_pruned(self, points, cheap, bests, polys, gt_masks, spans):
        """Lazy rendering with bounds: the dice cost is in ``[0, 1)``, so with the unrendered
        pairs at 1 (upper bound ``C_up``) and at their no-render lower bound (``C_lo``,
        :meth:`_dice_lower_bounds`), ``min C_lo <= min C <= C(s_up) <= C_up(s_up)``. Equality of
        the two optimal totals proves ``s_up`` optimal for the full matrix; otherwise more pairs
        are rendered (:meth:`_prune_round`) and the bounds recomputed."""
        device = points.device
        result = [None] * len(cheap)
        dice = [torch.ones_like(c) for c in cheap]
        known = [torch.zeros_like(c, dtype=torch.bool) for c in cheap]
        lower = self._dice_lower_bounds(points, gt_masks, spans, polys)
        jobs, active = [], []
        for b, c in enumerate(cheap):
            Q, n = c.shape
            if n == 0:
                result[b] = _assign(c, bests[b], device)
                continue
            active.append(b)
            # start from the 2 cheapest predictions of every ground truth
            top = c.topk(min(2, Q), dim=0, largest=False).indices           # (k, n)
            gi = torch.arange(n, device=device)[None].expand_as(top)
            jobs += self._jobs_for(b, (top.flatten(), gi.flatten()), polys[b], known[b])
        while active:
            self._render_jobs(points, jobs, gt_masks, spans, polys, dice, known)
            jobs, still = [], []
            for b in active:
                done, more = self._prune_round(cheap[b], dice[b], known[b], lower[b], bests[b], polys[b], b)
                if done is not None:
                    result[b] = done
                else:
                    jobs += more
                    still.append(b)
            active = still
        return result

    def _prune_round(self, cheap, dice, known, lower, best, polys, b):
        """One sample's bound check: ``(assignment, [])`` when proven optimal, else
        ``(None, jobs)`` rendering the lower-bound optimum's unknown pairs and every unknown pair
        whose lower bound beats the current cost of its ground truth's match (fewer rounds)."""
        w = self.recipe.match_dice_weight
        device = cheap.device
        c_up = (cheap + w * dice).double().cpu()
        c_lo = (cheap + w * torch.where(known, dice, lower)).double().cpu()
        r_up, k_up = _lsa(c_up)
        r_lo, k_lo = _lsa(c_lo)
        total_up, total_lo = float(c_up[r_up, k_up].sum()), float(c_lo[r_lo, k_lo].sum())
        if total_lo >= total_up - 1e-9 * (1.0 + abs(total_up)):
            rows = torch.as_tensor(r_up, dtype=torch.long, device=device)
            cols = torch.as_tensor(k_up, dtype=torch.long, device=device)
            return (rows, cols, best[rows, cols].long()), []
        current = torch.full((c_up.shape[1],), float("inf"), dtype=torch.float64)
        current[torch.as_tensor(k_up)] = c_up[r_up, k_up]
        beats = (c_lo < current[None, :]) & ~known.cpu()
        q_more, g_more = beats.nonzero(as_tuple=True)
        pairs = (torch.cat([torch.as_tensor(r_lo), q_more]).to(device),
                 torch.cat([torch.as_tensor(k_lo), g_more]).to(device))
        return None, self._jobs_for(b, pairs, polys, known)


def _renderer_reach(renderer) -> float | None:
    """The reach (in units of tau) of geomap's soft renderer, or a renderer's ``reach`` attribute."""
    try:
        from geomap.render import soft
    except ImportError:  # pragma: no cover
        soft = None
    if soft is not None and renderer is getattr(soft, "render_elements", None):
        return float(soft.REACH)
    reach = getattr(renderer, "reach", None)
    return None if reach is None else float(reach)


def _lsa(cost: torch.Tensor):
    c = torch.nan_to_num(cost, nan=1e12, posinf=1e12, neginf=-1e12).numpy()
    return linear_sum_assignment(c)


def _assign(cost: torch.Tensor, best: torch.Tensor, device):
    """``(pred_idx, gt_idx, variant_idx)`` of the optimal assignment of one sample's ``cost``."""
    if cost.shape[1] == 0 or cost.shape[0] == 0:
        e = torch.zeros(0, dtype=torch.long, device=device)
        return e, e, e
    rows, cols = _lsa(cost.detach().double().cpu())  # scipy's linear_sum_assignment
    rows_t = torch.as_tensor(rows, dtype=torch.long, device=device)
    cols_t = torch.as_tensor(cols, dtype=torch.long, device=device)
    return rows_t, cols_t, best[rows_t, cols_t].long()
