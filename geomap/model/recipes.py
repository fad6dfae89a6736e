"""The two training recipes of the MapVR paper: ``maptr`` (baseline) and ``mapvr``.

Weights are the paper's (MapVR, NeurIPS 2023) and its public code's, but for ``mapvr``'s
direction term:

========== ============================== ==================================
recipe     loss                           Hungarian matching cost
========== ============================== ==================================
maptr      focal 2, L1 5, GT-dir 0.005    focal 2, L1 5
mapvr      focal 2, L1 1, dice 15,        focal 2, L1 1, dice 10
           half-angle self-dir 0.05
========== ============================== ==================================

The paper's self-direction term is ``1 - cos`` of consecutive predicted segments with weight
0.002 (``dir_mode="self", dir_weight=0.002``). ``1 - cos`` has no gradient where a polyline
folds back on itself, and with the paper's weak L1 the dice term leaves the points free to
slide along a line out of order, so the predicted lines zig-zag. ``mapvr`` uses the half-angle
form ``1 - cos(theta / 2)`` (``dir_mode="self_half"``) with weight 0.05, which pulls at reversals.

Soft rendering uses ``tau_line = 2``, ``tau_polygon = 4`` (squared pixel distance), masks at
256 x 128 for the loss and 128 x 64 for the matching cost. ``mapvr`` renders the ground truth
from its fixed-N resampled points in the loss and in the matching cost (``gt_render="fixed"``)
and uses the public kernel's weaker line backward (``line_grad="public"``), as the public code
does: its dice weight 15 was tuned for that pull; with the exact backward the dice term
outweighs L1 and slides the points along the lines out of order (zig-zag polylines).

>>> r = get_recipe("mapvr")
>>> r.dice_weight, r.match_dice_weight, r.dir_mode, r.dir_weight, r.line_grad
(15.0, 10.0, 'self_half', 0.05, 'public')
>>> get_recipe("maptr", l1_weight=2.0).l1_weight
2.0
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from typing import Any, Literal, Mapping

__all__ = ["Recipe", "get_recipe", "RECIPES"]

_DIR_MODES = ("none", "gt", "self", "self_half")
_GT_RENDER = ("dense", "fixed")
_LINE_GRADS = ("exact", "public")
_GEOMETRIES = ("polygon", "line")


@dataclass(frozen=True)
class Recipe:
    """Loss and matching weights of a training recipe.

    Args:
        name: a label for logs.
        cls_weight: weight of the sigmoid focal classification loss.
        l1_weight: weight of the ordered-points L1 loss (normalized coordinates).
        l1_polygon_weight: that weight for the polygon classes (ped_crossing) alone; ``None``
            (the default): ``l1_weight`` for every class.
        dice_weight: weight of the rendered dice loss (0 disables rendering in the loss).
        dir_weight: weight of the direction regularization.
        dir_mode: ``"gt"`` (MapTR: cosine between predicted and GT segment directions),
            ``"self"`` (MapVR: cosine between consecutive predicted segments), ``"self_half"``
            (the same pairs, ``1 - cos(theta / 2) = 1 - |u + v| / 2`` of the unit directions: it
            has a gradient at a reversal, where ``1 - cos(theta)`` has none) or ``"none"``.
        match_cls_weight: focal cost weight in the Hungarian matching.
        match_l1_weight: ordered-points L1 cost weight (min over permutation variants).
        match_dice_weight: rendered dice cost weight (0: no rendering in the matcher).
        focal_alpha: focal loss alpha.
        focal_gamma: focal loss gamma.
        tau_line: softness of rendered lines (px^2 when ``squared``).
        tau_polygon: softness of rendered polygons.
        squared: squared pixel distance in the renderer (the public implementation's choice).
        loss_render_size: ``(H, W)`` of the dice-loss masks.
        match_render_size: ``(H, W)`` of the dice-cost masks.
        gt_render: ``"dense"`` (GT masks from the original geometry) or ``"fixed"``
            (from the fixed-N resampled points, the public code's choice).
        line_grad: backward of the rendered lines, in the loss and the matching cost:
            ``"exact"`` (the true derivative ``-R / tau``) or ``"public"`` (the public CUDA
            kernel's ``s R (1 - R) / tau``, a weaker pull); the forward is the same.
        polygon_render: how polygon classes (ped_crossing) are rendered, in the loss and the
            matching cost, predictions and ground truths alike: ``"polygon"`` (filled, the
            inside-outside signed distance; the paper's choice) or ``"line"`` (the closed ring
            as a polyline, the paper's Table 6d ablation).
        seg_weight: weight of MapTRv2's auxiliary BEV segmentation loss (binary cross-entropy
            of the network's ``bev_seg`` logits against the ground truths drawn at the BEV grid,
            positives weighted by ``seg_pos_weight``); 0 disables it. Needs a model built
            with ``aux_seg=True``.
        seg_pos_weight: weight of the positive pixels in that loss (MapTRv2's 4.0).
        pv_seg_weight: weight of MapTRv2's auxiliary perspective-view segmentation loss (binary
            cross-entropy with logits of the network's ``pv_seg`` against the PV ground truth of
            the synthetic views at the feature grid, :func:`geomap.model.dense.pv_seg_loss`;
            MapTRv2: 2.0); 0 disables it. Needs a model built with ``aux_pv=True``.
        pv_seg_pos_weight: weight of the positive cells in that loss (MapTRv2's pv seg: 1.0).
        depth_weight: weight of the depth loss of the network's ``depth_logits``
            (:func:`geomap.model.dense.depth_loss`; MapTRv2's ``loss_depth_weight`` 3.0); 0
            disables it. Needs a model built with ``aux_depth=True``.
        depth_loss: ``"bevdepth"`` (binary cross-entropy of every bin of the softmax against the
            one-hot bin, BEVDepth) or ``"maptrv2"`` (MapTRv2's ``LSSTransform``: the target bins'
            entries only, ``-log p``).
        height_weight: weight of the L1 loss of the network's predicted ground height
            (``outputs["ground_height"]``, ``lifting.pixel_surface='learned'``) against the
            synthetic world's relief at the BEV grid (m); 0 disables it.
        match_dice_pruning: render, for the matching cost, only the predictions needed to prove
            the assignment optimal (lazy bounds, exact: see :class:`HungarianMatcher`);
            ``False`` renders every prediction with every geometry of its sample.
    """

    name: str = "custom"
    cls_weight: float = 2.0
    l1_weight: float = 5.0
    l1_polygon_weight: float | None = None
    dice_weight: float = 0.0
    dir_weight: float = 0.005
    dir_mode: Literal["none", "gt", "self", "self_half"] = "gt"
    match_cls_weight: float = 2.0
    match_l1_weight: float = 5.0
    match_dice_weight: float = 0.0
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    tau_line: float = 2.0
    tau_polygon: float = 4.0
    squared: bool = True
    loss_render_size: tuple[int, int] = (256, 128)
    match_render_size: tuple[int, int] = (128, 64)
    gt_render: Literal["dense", "fixed"] = "dense"
    line_grad: Literal["exact", "public"] = "exact"
    polygon_render: Literal["polygon", "line"] = "polygon"
    seg_weight: float = 0.0
    seg_pos_weight: float = 4.0
    pv_seg_weight: float = 0.0
    pv_seg_pos_weight: float = 1.0
    depth_weight: float = 0.0
    depth_loss: Literal["bevdepth", "maptrv2"] = "bevdepth"
    height_weight: float = 0.0
    match_dice_pruning: bool = True

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        for name in ("cls_weight", "l1_weight", "dice_weight", "dir_weight", "match_cls_weight",
                     "match_l1_weight", "match_dice_weight", "focal_gamma", "seg_weight", "seg_pos_weight",
                     "pv_seg_weight", "pv_seg_pos_weight", "depth_weight", "height_weight"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0 or v == float("inf"):
                raise ValueError(f"{name}: expected a finite number >= 0, got {v!r}")
            set_(name, float(v))
        v = self.l1_polygon_weight
        if v is not None:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0 or v == float("inf"):
                raise ValueError(f"l1_polygon_weight: expected None or a finite number >= 0, got {v!r}")
            if v > 0 and self.l1_weight == 0:
                raise ValueError(f"l1_polygon_weight: {v!r} > 0 needs l1_weight > 0 (the L1 term is off), "
                                 f"got l1_weight={self.l1_weight!r}")
            set_("l1_polygon_weight", float(v))
        if not 0.0 <= float(self.focal_alpha) <= 1.0:
            raise ValueError(f"focal_alpha: expected a value in [0, 1], got {self.focal_alpha!r}")
        set_("focal_alpha", float(self.focal_alpha))
        for name in ("tau_line", "tau_polygon"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or v == float("inf"):
                raise ValueError(f"{name}: expected a finite value > 0, got {v!r}")
            set_(name, float(v))
        for name in ("loss_render_size", "match_render_size"):
            v = getattr(self, name)
            try:
                h, w = (int(x) for x in v)
            except (TypeError, ValueError):
                raise ValueError(f"{name}: expected a pair (H, W) of positive integers, got {v!r}") from None
            if h < 1 or w < 1:
                raise ValueError(f"{name}: expected a pair (H, W) of positive integers, got {v!r}")
            set_(name, (h, w))
        if self.dir_mode not in _DIR_MODES:
            raise ValueError(f"dir_mode: expected one of {_DIR_MODES}, got {self.dir_mode!r}")
        if not isinstance(self.match_dice_pruning, bool):
            raise TypeError(f"match_dice_pruning: expected a bool, got {self.match_dice_pruning!r}")
        if self.gt_render not in _GT_RENDER:
            raise ValueError(f"gt_render: expected one of {_GT_RENDER}, got {self.gt_render!r}")
        if self.polygon_render not in _GEOMETRIES:
            raise ValueError(f"polygon_render: expected one of {_GEOMETRIES}, got {self.polygon_render!r}")
        if self.depth_loss not in ("bevdepth", "maptrv2"):
            raise ValueError(f"depth_loss: expected 'bevdepth' or 'maptrv2', got {self.depth_loss!r}")
        if self.line_grad not in _LINE_GRADS:
            raise ValueError(f"line_grad: expected one of {_LINE_GRADS}, got {self.line_grad!r}")

    @property
    def renders(self) -> bool:
        """Whether the loss or the matching cost uses the soft renderer."""
        return self.dice_weight > 0 or self.match_dice_weight > 0

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (lists for tuples)."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Recipe":
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``.

        Example:
            >>> Recipe.from_dict(get_recipe("mapvr").to_dict()) == get_recipe("mapvr")
            True
        """
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"Recipe: unknown field(s) {unknown}; known: {sorted(names)}")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()})

    def replace(self, **changes) -> "Recipe":
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


RECIPES: dict[str, Recipe] = {
    "maptr": Recipe(name="maptr", cls_weight=2.0, l1_weight=5.0, dice_weight=0.0, dir_weight=0.005,
                    dir_mode="gt", match_cls_weight=2.0, match_l1_weight=5.0, match_dice_weight=0.0),
    "mapvr": Recipe(name="mapvr", cls_weight=2.0, l1_weight=1.0, dice_weight=15.0, dir_weight=0.05,
                    dir_mode="self_half", match_cls_weight=2.0, match_l1_weight=1.0, match_dice_weight=10.0,
                    gt_render="fixed", line_grad="public"),
}
"""The named recipes (the paper's weights)."""


def get_recipe(name: str, **overrides) -> Recipe:
    """A named recipe (``"maptr"`` or ``"mapvr"``), optionally with fields overridden.

    Args:
        name: recipe name.
        **overrides: any :class:`Recipe` field, e.g. ``gt_render="fixed"``.

    Returns:
        The :class:`Recipe`.

    Example:
        >>> get_recipe("maptr").renders, get_recipe("mapvr").renders
        (False, True)
    """
    if name not in RECIPES:
        raise ValueError(f"name: expected one of {sorted(RECIPES)}, got {name!r}")
    return RECIPES[name].replace(**overrides) if overrides else RECIPES[name]
