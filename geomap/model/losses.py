"""Training losses of the ``maptr`` and ``mapvr`` recipes, applied on every decoder layer.

Per layer (Hungarian matching first, :class:`~geomap.model.HungarianMatcher`), with ``G`` the
number of ground truths in the batch (``max(G, 1)``), as MapTR normalizes:

- focal: sigmoid focal loss (``gamma 2``, ``alpha 0.25``) over all ``B x Q x C`` logits, the
  matched queries' targets one-hot at the ground-truth class, summed / ``G``;
- l1: ``sum |P - G^k|`` over matched points and coordinates (normalized, ``k`` the variant
  chosen by the matcher) / ``G``;
- dice (mapvr): matched predictions soft-rendered at ``loss_render_size`` with the geometry
  of the matched ground truth's class (ped_crossing -> polygon), ground truths rendered with the
  same renderer from the dense geometry (or the fixed-N points); per instance
  ``1 - (2 sum(p g) + 1) / (sum p + sum g + 1)``, summed / ``G``;
- dir: ``maptr``: ``1 - cos(pred segment i, GT segment i)`` (MapTR's PtsDirCosLoss),
  ``mapvr``: ``1 - cos(pred segment i, pred segment i + 1)`` (self-direction, the public
  code's cosine-embedding loss); segments in metres; summed over segments / ``G``.
- seg (optional, ``seg_weight`` > 0): MapTRv2's auxiliary BEV segmentation, a weighted binary
  cross-entropy of the network's ``bev_seg`` logits against the ground truths drawn at the BEV
  grid; once per call, not per decoder layer.
- pv_seg, depth (optional, ``pv_seg_weight`` / ``depth_weight`` > 0): MapTRv2's dense
  supervision of the camera branch (:mod:`geomap.model.dense`), once per call.
- one2many (optional, ``one2many.enabled``): MapTRv2's one-to-many group (``outputs["one2many"]``)
  matched on its own against the ground truth repeated ``k`` times (:func:`repeat_targets`), with
  the same terms (normalized by the repeated count ``k G``) times ``one2many.weight``; without
  ``one2many.render`` the rendered dice loss and matching cost are left out for it.

All decoder layers are matched in one matcher call, only matched predictions are rendered (one
batched call for all layers), and the ground-truth masks are rendered once per call and
reused by every layer.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

import torch
import torch.nn.functional as F
from torch import nn

from ..classes import DEFAULT_CLASSES, ClassTable
from ..render.canvas import Canvas
from ._targets import (bev_seg_targets, check_outputs, check_targets, default_renderer, render_normalized,
                       render_targets)
from .dense import depth_bin_index, depth_loss, num_depth_bins, pv_seg_loss
from .matcher import HungarianMatcher
from .recipes import Recipe

__all__ = ["SetCriterion", "repeat_targets", "sigmoid_focal_loss", "dice_loss", "direction_cosine_loss", "self_direction_loss", "self_half_direction_loss",
           "gt_direction_loss"]

_COS_EPS = 1e-12  # torch.nn.CosineEmbeddingLoss's epsilon


def sigmoid_focal_loss(logits: torch.Tensor, targets: torch.Tensor, alpha: float = 0.25,
                       gamma: float = 2.0) -> torch.Tensor:
    """Element-wise sigmoid focal loss (mmdet / torchvision form).

    Args:
        logits: ``(...)`` logits.
        targets: ``(...)`` in ``{0, 1}`` (or soft), same shape.
        alpha, gamma: focal parameters.

    Returns:
        ``(...)``: ``BCE(logits, t) * (alpha t + (1 - alpha)(1 - t)) * (1 - p_t)^gamma``.

    Example:
        >>> round(float(sigmoid_focal_loss(torch.zeros(1), torch.ones(1))), 6)
        0.043322
    """
    if logits.shape != targets.shape:
        raise ValueError(f"targets: expected the shape of logits {tuple(logits.shape)}, got {tuple(targets.shape)}")
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    weight = (alpha * targets + (1 - alpha) * (1 - targets)) * (1 - p_t).pow(gamma)
    return ce * weight


def dice_loss(pred_masks: torch.Tensor, gt_masks: torch.Tensor) -> torch.Tensor:
    """Per-instance dice loss ``1 - (2 sum(p g) + 1) / (sum p + sum g + 1)``.

    Args:
        pred_masks: ``(M, H, W)`` (or ``(M, H * W)``) soft masks.
        gt_masks: same shape.

    Returns:
        ``(M,)``.

    Example:
        >>> dice_loss(torch.ones(1, 2, 2), torch.ones(1, 2, 2)).tolist()
        [0.0]
    """
    if pred_masks.shape != gt_masks.shape:
        raise ValueError(f"gt_masks: expected the shape of pred_masks {tuple(pred_masks.shape)}, "
                         f"got {tuple(gt_masks.shape)}")
    p, g = pred_masks.flatten(1), gt_masks.flatten(1)
    return 1 - (2 * (p * g).sum(-1) + 1) / (p.sum(-1) + g.sum(-1) + 1)


def direction_cosine_loss(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``1 - cos(a, b)`` along the last dim, as ``torch.nn.CosineEmbeddingLoss`` (target +1):
    ``cos = <a, b> / sqrt((|a|^2 + 1e-12)(|b|^2 + 1e-12))`` (zero vectors give 1, no NaN).

    Example:
        >>> direction_cosine_loss(torch.tensor([1.0, 0.0]), torch.tensor([0.0, 2.0])).item()
        1.0
    """
    num = (a * b).sum(-1)
    den = (((a * a).sum(-1) + _COS_EPS) * ((b * b).sum(-1) + _COS_EPS)).sqrt()
    return 1 - num / den


def self_direction_loss(points: torch.Tensor) -> torch.Tensor:
    """MapVR's self-direction regularization per element.

    Args:
        points: ``(M, N, 2)`` predicted points in metres.

    Returns:
        ``(M,)``: ``sum_i 1 - cos(P_i P_{i+1}, P_{i+1} P_{i+2})`` over ``N - 2`` pairs.

    Example:
        >>> self_direction_loss(torch.tensor([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]])).tolist()
        [1.0]
    """
    d = points[:, 1:] - points[:, :-1]
    return direction_cosine_loss(d[:, :-1], d[:, 1:]).sum(-1)


def self_half_direction_loss(points: torch.Tensor) -> torch.Tensor:
    """The self-direction pairs of :func:`self_direction_loss` with a gradient at reversals.

    Per pair of consecutive segments with unit directions ``u``, ``v`` (angle ``theta``):
    ``1 - cos(theta / 2) = 1 - |u + v| / 2``, 0 when straight, 1 when reversed. ``1 - cos(theta)``
    is flat at ``theta = 180`` degrees, so a zig-zag that folds back on itself feels no pull;
    this form has slope 1/2 in ``theta`` there. Zero-length segments give a zero direction
    (``u = 0``: the pair costs ``1 - |v| / 2``), never NaN.

    Args:
        points: ``(M, N, 2)`` predicted points in metres.

    Returns:
        ``(M,)``: the sum over the ``N - 2`` pairs.

    Example:
        >>> p = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]])
        >>> [round(x, 4) for x in self_half_direction_loss(p).tolist()]
        [1.0, 0.2929]
    """
    d = points[:, 1:] - points[:, :-1]
    u = d * ((d * d).sum(-1, keepdim=True) + _COS_EPS).rsqrt()
    s = u[:, :-1] + u[:, 1:]
    return (1 - ((s * s).sum(-1) + _COS_EPS).sqrt() / 2).sum(-1)


def gt_direction_loss(points: torch.Tensor, gt_points: torch.Tensor) -> torch.Tensor:
    """MapTR's GT-direction loss per element.

    Args:
        points: ``(M, N, 2)`` predicted points in metres.
        gt_points: ``(M, N, 2)`` matched ground truth (chosen variant) in metres.

    Returns:
        ``(M,)``: ``sum_i 1 - cos(P_i P_{i+1}, G_i G_{i+1})`` over ``N - 1`` segments.

    Example:
        >>> p = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]])
        >>> gt_direction_loss(p, p.flip(1)).tolist()
        [2.0]
    """
    return direction_cosine_loss(points[:, 1:] - points[:, :-1], gt_points[:, 1:] - gt_points[:, :-1]).sum(-1)


def repeat_targets(targets: Mapping, k: int) -> dict:
    """The ground truth of every sample repeated ``k`` times, for the one-to-many matching.

    As MapTRv2 (``instance_list * k``, ``labels.repeat(k)``) the copies are tiled: sample ``b``'s
    ground truths ``g_0 .. g_{n-1}`` become ``g_0 .. g_{n-1}, g_0 .. g_{n-1}, ...`` (``k n`` rows).

    Args:
        targets: the ``collate_maps`` dict; its per-sample tensors ``labels``, ``points``,
            ``perms``, ``perm_mask`` (and ``dense``, ``dense_lengths`` when present) are repeated
            along their first dimension, other keys are kept as they are.
        k: repeats (>= 1).

    Returns:
        a new dict of the same layout.

    Example:
        >>> t = {"labels": [torch.tensor([0, 2])]}
        >>> repeat_targets(t, 3)["labels"][0].tolist()
        [0, 2, 0, 2, 0, 2]
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"k: expected a positive integer, got {k!r}")
    if not isinstance(targets, Mapping):
        raise TypeError(f"targets: expected the dict of collate_maps, got {type(targets).__name__}")
    out = dict(targets)
    for key in ("labels", "points", "perms", "perm_mask", "dense", "dense_lengths"):
        if key in targets:
            out[key] = [t.repeat(k, *([1] * (t.dim() - 1))) for t in targets[key]]
    return out


class SetCriterion(nn.Module):
    """Matching + losses on every decoder layer.

    Args:
        recipe: :class:`~geomap.model.Recipe` (``get_recipe("maptr")`` / ``get_recipe("mapvr")``).
        classes: class table (geometry per class, number of classes).
        canvas: the BEV range (metres) the normalized coordinates refer to; only its range is
            used (segment directions in metres). Default ``Canvas()`` (x in [-15, 15], y in
            [-30, 30]).
        renderer: ``render_elements``-compatible callable; default
            ``geomap.render.render_elements`` (needed only when the recipe renders).
        matcher: a :class:`HungarianMatcher`; default one from the same recipe and renderer.
        num_gts_reducer: optional function applied to the batch's ground-truth count (a float64
            tensor of shape ``(1,)``) before it normalizes the terms; with DDP pass the mean over
            ranks (``all_reduce(x) / world_size``), as MapTR's ``reduce_mean``.
        one2many: a :class:`~geomap.model.config.One2ManyConfig` (or ``None``): with ``enabled``,
            ``outputs["one2many"]`` (the network's one-to-many group) is matched against the
            ground truth repeated ``k`` times by a criterion of its own (:attr:`one2many_criterion`:
            the same recipe, without its dice loss and cost unless ``render``, without the BEV
            segmentation), and its loss times ``weight`` is added; its terms are reported as
            ``one2many_<term>``.
        depth_bins: ``(min, max, step)`` metres of the network's depth bins (``model.depth_bins``),
            used with the recipe's ``depth_weight`` > 0.

    Call:
        ``loss, terms = criterion(outputs, targets)`` with ``outputs`` from
        :class:`~geomap.model.MapVRNet` and ``targets`` the ``collate_maps`` dict (normalized
        coordinates). ``loss`` is a scalar tensor (the weighted sum over layers and terms);
        ``terms`` maps ``focal``, ``l1``, ``dice``, ``dir`` to their weighted contribution
        summed over layers (floats; ``sum(terms.values()) == loss``), plus ``seg``, ``pv_seg``
        and ``depth`` (the dense terms, once per call) where their weights are > 0. The dense
        camera terms read ``targets["pv_seg"]`` ``(B, C, K, h', w')``, ``targets["depth"]``
        ``(B, C, h', w')`` (the cells' minimum depth) and ``targets["dense_valid"]`` ``(B,)``
        (:func:`geomap.engine.stream.dense_truth`). ``criterion(outputs, targets,
        dense_only=True)``: the dense terms alone (no matching; the warm-up of
        ``train.dense_warmup_steps``). The last call's matching of the final layer is kept in
        :attr:`last_indices`.

    Example:
        >>> from geomap.model import get_recipe
        >>> crit = SetCriterion(get_recipe("maptr"))
        >>> out = {"logits": [torch.zeros(1, 2, 3)], "points": [torch.rand(1, 2, 4, 2)]}
        >>> p = torch.rand(1, 4, 2)
        >>> tgt = {"labels": [torch.tensor([2])], "points": [p], "perms": [p[:, None]],
        ...        "perm_mask": [torch.tensor([[True]])]}
        >>> loss, terms = crit(out, tgt)
        >>> sorted(terms), bool(torch.isfinite(loss))
        (['dice', 'dir', 'focal', 'l1'], True)
    """

    def __init__(self, recipe: Recipe, classes: ClassTable = DEFAULT_CLASSES, *, canvas: Canvas | None = None,
                 renderer: Callable | None = None, matcher: HungarianMatcher | None = None,
                 num_gts_reducer: Callable[[torch.Tensor], torch.Tensor] | None = None, one2many=None,
                 depth_bins=(1.0, 35.0, 0.5)):
        super().__init__()
        self.depth_bins = tuple(float(v) for v in depth_bins)
        if one2many is not None and not all(hasattr(one2many, a) for a in ("enabled", "k", "weight", "render")):
            raise TypeError(f"one2many: expected a One2ManyConfig or None, got {type(one2many).__name__}")
        if not isinstance(recipe, Recipe):
            raise TypeError(f"recipe: expected a Recipe (get_recipe('maptr'|'mapvr')), got {type(recipe).__name__}")
        if not isinstance(classes, ClassTable):
            raise TypeError(f"classes: expected a ClassTable, got {type(classes).__name__}")
        self.recipe, self.classes = recipe, classes
        self.canvas = canvas if canvas is not None else Canvas()
        if not isinstance(self.canvas, Canvas):
            raise TypeError(f"canvas: expected a geomap Canvas, got {type(canvas).__name__}")
        if renderer is None and recipe.renders:
            renderer = default_renderer()
        self.renderer = renderer
        self.matcher = matcher if matcher is not None else HungarianMatcher(recipe, classes, renderer=renderer)
        self.num_gts_reducer = num_gts_reducer
        self.last_indices = None
        self.one2many = one2many if one2many is not None and one2many.enabled else None
        self.one2many_criterion = None
        if self.one2many is not None:
            sub = recipe.replace(seg_weight=0.0, pv_seg_weight=0.0, depth_weight=0.0, height_weight=0.0)
            if not self.one2many.render:
                sub = sub.replace(dice_weight=0.0, match_dice_weight=0.0)
            self.one2many_criterion = SetCriterion(sub, classes, canvas=self.canvas, renderer=renderer,
                                                   num_gts_reducer=num_gts_reducer)

    #: the loss terms, in the order of :attr:`terms`; each has a ``loss_<term>`` method
    TERMS = ("focal", "l1", "dice", "dir")

    def weights(self) -> dict:
        """The recipe's weight of each term."""
        r = self.recipe
        return {"focal": r.cls_weight, "l1": r.l1_weight, "dice": r.dice_weight, "dir": r.dir_weight}

    def dense_weights(self) -> dict:
        """The recipe's weight of each dense term (BEV seg, PV seg, depth, ground height)."""
        r = self.recipe
        return {"seg": r.seg_weight, "pv_seg": r.pv_seg_weight, "depth": r.depth_weight, "height": r.height_weight}

    def dense_terms(self, outputs, targets) -> tuple[torch.Tensor | None, dict]:
        """``(sum, {term: weighted tensor})`` of the dense terms whose weight is > 0 (``None``, {} if none)."""
        losses = {"seg": self.loss_seg, "pv_seg": self.loss_pv_seg, "depth": self.loss_depth,
                  "height": self.loss_height}
        out = {k: w * losses[k](outputs, targets) for k, w in self.dense_weights().items() if w > 0}
        return (sum(out.values()) if out else None), out

    def forward(self, outputs, targets, *, dense_only: bool = False):
        """See the class docstring."""
        if dense_only:
            total, terms = self.dense_terms(outputs, targets)
            if total is None:
                raise ValueError("dense_only: the recipe has no dense term (seg_weight, pv_seg_weight and "
                                 "depth_weight are all 0)")
            return total, {k: float(v.detach()) for k, v in terms.items()}
        logits_l, points_l = check_outputs(outputs)
        batch = self._prepare(logits_l, points_l, targets)
        # every layer is matched in one matcher call (HungarianMatcher.match_layers)
        match_layers = getattr(self.matcher, "match_layers", None)
        if match_layers is not None:
            per_layer = match_layers(logits_l, points_l, targets, gt_masks=batch.match_masks)
        else:  # a user's matcher with only __call__
            per_layer = [self.matcher(lg, pt, targets, gt_masks=batch.match_masks) for lg, pt in zip(logits_l, points_l)]
        self.last_indices = per_layer[-1]
        matched = [_flat_indices(indices, batch.offsets) for indices in per_layer]
        batch.dice = self._matched_dice(points_l, matched, batch)
        total = points_l[-1].new_zeros(())
        sums = dict.fromkeys(self.TERMS, 0.0)
        weights = self.weights()
        for layer, (logits, points) in enumerate(zip(logits_l, points_l)):
            for term in self.TERMS:
                v = weights[term] * self.get_loss(term, layer, logits, points, matched[layer], batch)
                total = total + v
                sums[term] = sums[term] + v.detach()
        _, dense = self.dense_terms(outputs, targets)  # MapTRv2's auxiliary dense terms (once, not per layer)
        for k, v in dense.items():
            total = total + v
            sums[k] = v.detach()
        total = self._add_one2many(outputs, targets, total, sums)
        return total, {k: float(v) for k, v in sums.items()}  # one device sync per term, not per layer

    def _add_one2many(self, outputs, targets, total, sums):
        """``total`` plus the one-to-many group's weighted loss (its terms into ``sums``)."""
        group = outputs.get("one2many") if isinstance(outputs, Mapping) else None
        if group is None:
            return total
        if self.one2many_criterion is None:
            raise ValueError("outputs['one2many']: the network returned a one-to-many group but the criterion has "
                             "no enabled one2many config (SetCriterion(..., one2many=model_cfg.one2many))")
        loss, terms = self.one2many_criterion(group, repeat_targets(targets, self.one2many.k))
        w = self.one2many.weight
        sums.update({f"one2many_{k}": w * v for k, v in terms.items()})
        return total + w * loss

    def get_loss(self, term: str, layer: int, logits, points, matched, batch) -> torch.Tensor:
        """The unweighted ``term`` (``focal``, ``l1``, ``dice``, ``dir``) of one decoder layer.

        Args:
            term: a name of :attr:`TERMS`.
            layer: the decoder layer (its rendered dice is precomputed in ``batch``).
            logits: ``(B, Q, C)``; points: ``(B, Q, N, 2)`` of that layer.
            matched: ``(batch_idx, query_idx, gt_idx, variant_idx)`` of the layer's matching
                (``gt_idx`` into the batch's concatenated ground truths).
            batch: the per-call context of :meth:`forward`.
        """
        losses = {"focal": self.loss_focal, "l1": self.loss_l1, "dice": self.loss_dice, "dir": self.loss_dir}
        if term not in losses:
            raise ValueError(f"term: expected one of {list(losses)}, got {term!r}")
        return losses[term](layer, logits, points, matched, batch)

    # -- the terms (DETR's loss_labels / loss_boxes style) --------------------------------
    def loss_focal(self, layer, logits, points, matched, batch) -> torch.Tensor:
        """Sigmoid focal loss over all ``B x Q x C`` logits, targets one-hot at the matched classes."""
        b_idx, q_idx, g_idx, _ = matched
        cls_target = torch.zeros_like(logits)
        if g_idx.numel():
            cls_target[b_idx, q_idx, batch.labels[g_idx]] = 1.0
        r = self.recipe
        return sigmoid_focal_loss(logits, cls_target, r.focal_alpha, r.focal_gamma).sum() / batch.num_gts

    def loss_l1(self, layer, logits, points, matched, batch) -> torch.Tensor:
        """``sum |P - G^k|`` over the matched points (normalized), ``k`` the matched variant."""
        b_idx, q_idx, g_idx, k_idx = matched
        if not g_idx.numel():
            return points.sum() * 0.0
        diff = (points[b_idx, q_idx] - batch.perms[g_idx, k_idx]).abs().sum((-2, -1))
        w = self.recipe.l1_polygon_weight
        if w is not None and self.recipe.l1_weight > 0:  # per class: polygons get w / l1_weight
            diff = torch.where(batch.is_polygon[g_idx], diff * (w / self.recipe.l1_weight), diff)
        return diff.sum() / batch.num_gts

    def loss_dice(self, layer, logits, points, matched, batch) -> torch.Tensor:
        """Dice of the matched predictions' renders against their ground truths' masks."""
        if batch.dice is None or not matched[2].numel():
            return points.sum() * 0.0
        return batch.dice[layer].sum() / batch.num_gts

    def loss_dir(self, layer, logits, points, matched, batch) -> torch.Tensor:
        """Direction term in metres: ``self`` (MapVR) or ``gt`` (MapTR) mode."""
        b_idx, q_idx, g_idx, k_idx = matched
        r = self.recipe
        if not g_idx.numel() or r.dir_weight == 0 or r.dir_mode == "none":
            return points.sum() * 0.0
        pred = points[b_idx, q_idx] * batch.span
        if r.dir_mode == "self":
            return self_direction_loss(pred).sum() / batch.num_gts
        if r.dir_mode == "self_half":
            return self_half_direction_loss(pred).sum() / batch.num_gts
        return gt_direction_loss(pred, batch.perms[g_idx, k_idx] * batch.span).sum() / batch.num_gts

    def loss_seg(self, outputs, targets) -> torch.Tensor:
        """Binary cross-entropy of ``outputs["bev_seg"]`` ``(B, C, Hb, Wb)`` logits against the
        ground truths drawn at that grid (:func:`bev_seg_targets`), positives weighted by
        ``seg_pos_weight``, averaged over pixels."""
        seg = outputs.get("bev_seg") if isinstance(outputs, Mapping) else None
        C = self.classes.num_classes
        if not isinstance(seg, torch.Tensor) or seg.dim() != 4 or seg.shape[1] != C:
            raise ValueError(f"outputs['bev_seg']: the recipe's seg_weight > 0 needs (B, {C}, Hb, Wb) BEV "
                             f"segmentation logits (a model with aux_seg=True), got "
                             f"{tuple(seg.shape) if isinstance(seg, torch.Tensor) else type(seg).__name__}")
        gt = bev_seg_targets(targets, seg.shape[-2:], self.classes, device=seg.device)  # float32 0/1
        seg = seg.float()
        return F.binary_cross_entropy_with_logits(seg, gt, pos_weight=seg.new_tensor(self.recipe.seg_pos_weight))

    def loss_height(self, outputs, targets) -> torch.Tensor:
        """Mean absolute error (m) of ``outputs["ground_height"]`` ``(B, Hb, Wb)`` against
        ``targets["ground_height"]`` ``(B, Hg, Wg)`` (the synthetic world's relief, bilinearly
        resampled to the prediction's grid over the same BEV range)."""
        pred = outputs.get("ground_height") if isinstance(outputs, Mapping) else None
        if not isinstance(pred, torch.Tensor) or pred.dim() != 3:
            raise ValueError(f"outputs['ground_height']: the recipe's height_weight > 0 needs (B, Hb, Wb) predicted "
                             f"heights (a camera model with lifting.pixel_surface='learned'), got "
                             f"{tuple(pred.shape) if isinstance(pred, torch.Tensor) else type(pred).__name__}")
        if not isinstance(targets, Mapping) or "ground_height" not in targets:
            raise ValueError("targets['ground_height']: the recipe's height_weight > 0 needs the true ground heights "
                             "(samples of InputBuilder(ground_height=True); collate_train copies them)")
        t = targets["ground_height"].to(pred.device, torch.float32)
        if tuple(t.shape[1:]) != tuple(pred.shape[1:]):
            t = F.interpolate(t[:, None], size=tuple(pred.shape[1:]), mode="bilinear", align_corners=False)[:, 0]
        return (pred.float() - t).abs().mean()

    def _dense_target(self, outputs, targets, out_key, target_key, head_flag, weight_name):
        x = outputs.get(out_key) if isinstance(outputs, Mapping) else None
        if not isinstance(x, torch.Tensor) or x.dim() != 5:
            raise ValueError(f"outputs[{out_key!r}]: the recipe's {weight_name} > 0 needs (B, C, ., h', w') logits "
                             f"(a camera or fusion model with {head_flag}=True), got "
                             f"{tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__}")
        if not isinstance(targets, Mapping) or target_key not in targets:
            raise ValueError(f"targets[{target_key!r}]: the recipe's {weight_name} > 0 needs the dense camera targets "
                             f"(geomap.engine.stream.dense_truth; TrainSamples(truth_stride=...))")
        t = targets[target_key].to(x.device)
        valid = targets.get("dense_valid")
        valid = torch.ones(x.shape[0], dtype=torch.bool, device=x.device) if valid is None else valid.to(x.device)
        return x.float(), t, valid.bool()

    def loss_pv_seg(self, outputs, targets) -> torch.Tensor:
        """MapTRv2's PV segmentation loss (:func:`~geomap.model.dense.pv_seg_loss`) of
        ``outputs["pv_seg"]`` against ``targets["pv_seg"]``, samples with ``dense_valid``."""
        x, t, valid = self._dense_target(outputs, targets, "pv_seg", "pv_seg", "aux_pv", "pv_seg_weight")
        return pv_seg_loss(x, t, valid, self.recipe.pv_seg_pos_weight)

    def loss_depth(self, outputs, targets) -> torch.Tensor:
        """The depth loss (:func:`~geomap.model.dense.depth_loss`, ``recipe.depth_loss``) of
        ``outputs["depth_logits"]`` against the bins of ``targets["depth"]`` (cells' minimum
        depth), samples with ``dense_valid``."""
        x, t, valid = self._dense_target(outputs, targets, "depth_logits", "depth", "aux_depth", "depth_weight")
        if x.shape[2] != num_depth_bins(self.depth_bins):
            raise ValueError(f"outputs['depth_logits']: expected {num_depth_bins(self.depth_bins)} bins (depth_bins "
                             f"{self.depth_bins}), got {x.shape[2]}")
        index = depth_bin_index(t, self.depth_bins)
        index = torch.where(valid.view(-1, *([1] * (index.dim() - 1))), index, torch.full_like(index, -1))
        return depth_loss(x, index, self.recipe.depth_loss)

    # -- per call ----------------------------------------------------------------------------
    def _prepare(self, logits_l, points_l, targets) -> "_Batch":
        """Validate the targets; concatenate labels and variants; render the GT masks once."""
        r = self.recipe
        B, N = points_l[-1].shape[0], points_l[-1].shape[2]
        C = logits_l[-1].shape[-1]
        if C != self.classes.num_classes:
            raise ValueError(f"outputs['logits']: expected {self.classes.num_classes} classes (the class table), got {C}")
        check_targets(targets, B, N, self.classes, r.renders and r.gt_render == "dense")
        device, dtype = points_l[-1].device, points_l[-1].dtype
        labels = torch.cat([t.to(device) for t in targets["labels"]]).long() if B else torch.zeros(0, dtype=torch.long)
        num_gts = float(labels.numel())
        if self.num_gts_reducer is not None:  # e.g. the mean over DDP ranks, as MapTR's reduce_mean
            num_gts = float(self.num_gts_reducer(torch.tensor([num_gts], dtype=torch.float64, device=device)))
        offsets = [0]
        for t in targets["labels"]:
            offsets.append(offsets[-1] + int(t.shape[0]))
        K = max([int(p.shape[1]) for p in targets["perms"]], default=1)  # samples may pad to different K
        perms = torch.cat([F.pad(p, (0, 0, 0, 0, 0, K - p.shape[1])).to(device=device, dtype=dtype)
                           for p in targets["perms"]]) if B else None
        render = lambda size: render_targets(targets, size, r, self.classes, self.renderer, dtype, device)[0]  # noqa: E731
        span = torch.tensor([self.canvas.x_range[1] - self.canvas.x_range[0],
                             self.canvas.y_range[1] - self.canvas.y_range[0]], dtype=dtype, device=device)
        is_polygon = torch.isin(labels, torch.tensor(self.classes.polygon_ids, dtype=labels.dtype, device=device))
        return _Batch(labels=labels, num_gts=max(num_gts, 1.0), offsets=offsets, perms=perms, span=span,
                      is_polygon=is_polygon,
                      match_masks=render(r.match_render_size) if r.match_dice_weight > 0 else None,
                      loss_masks=render(r.loss_render_size) if r.dice_weight > 0 else None)

    def _matched_dice(self, points_l, matched, batch):
        """Per layer the ``(M,)`` dice of its matched predictions, all layers rendered in one call
        (per element the renderer's values do not depend on the other elements of a call)."""
        r = self.recipe
        if r.dice_weight == 0 or not any(m[2].numel() for m in matched):
            return None
        pred = torch.cat([points[b_idx, q_idx] for points, (b_idx, q_idx, _, _) in zip(points_l, matched)])
        g_all = torch.cat([m[2] for m in matched])
        masks = render_normalized(self.renderer, pred, batch.labels[g_all], r.loss_render_size, r, self.classes)
        return dice_loss(masks.flatten(1), batch.loss_masks[g_all]).split([m[2].numel() for m in matched])


@dataclass
class _Batch:
    """What every layer's terms share in one :class:`SetCriterion` call."""

    labels: torch.Tensor          # (G,) the batch's ground-truth classes, concatenated
    num_gts: float                # the normalizer max(G, 1) (reduced over ranks)
    offsets: list                 # sample b's ground truths are rows offsets[b]:offsets[b + 1]
    perms: torch.Tensor | None    # (G, K, N, 2) their variants (padded to the batch's K)
    span: torch.Tensor            # (2,) metres per normalized unit
    is_polygon: torch.Tensor      # (G,) bool: ground truth of a polygon class
    match_masks: torch.Tensor | None
    loss_masks: torch.Tensor | None
    dice: tuple | None = None     # per layer (M,) dice of the matched predictions


def _flat_indices(indices, offsets):
    """Per-sample ``(pred, gt, variant)`` matches as flat ``(batch, query, gt, variant)`` indices."""
    b_idx = torch.cat([torch.full_like(p, b) for b, (p, _, _) in enumerate(indices)])
    q_idx = torch.cat([p for p, _, _ in indices])
    g_idx = torch.cat([g + offsets[b] for b, (_, g, _) in enumerate(indices)])
    k_idx = torch.cat([k for _, _, k in indices])
    return b_idx, q_idx, g_idx, k_idx
