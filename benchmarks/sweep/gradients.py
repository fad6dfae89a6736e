"""The dice loss of rendered supervision and the gradient-quality metrics of the resolution sweep.

Units: predicted points are in metres, so every gradient here is ``d dice / d point`` in
``1/m`` (the dice of one element is dimensionless, in ``[0, 1]``). The elements of a batch are
independent (element ``k`` of the prediction is compared with element ``k`` of the ground
truth), so the gradient of ``sum_k dice_k`` with respect to the points of element ``k`` is the
gradient of that element's own dice.

Per predicted point ``p_i`` with gradient ``g_i``:

- the *true correction* ``c_i = n_i - p_i`` where ``n_i`` is the nearest point on the ground
  truth polyline (all its segments; rings include the closing segment); the *index
  correction* ``c'_i = gt_i - p_i`` is towards the ground-truth point with the same index (the
  target of a points L1 loss; it differs from ``c_i`` for points that slid along the line);
- *displaced*: ``|c_i| >= min_correction`` (default 5 cm); only displaced points are scored;
- *vanishing*: ``|g_i| < vanish`` (default ``1e-4 / m``: moving the point a whole metre would
  change its element's dice by less than 1e-4 to first order);
- *cosine*: ``cos(-g_i, c_i)`` over displaced, non-vanishing points;
- *right way*: the share of displaced points that have a non-vanishing gradient with
  ``cos(-g_i, c_i) > 0`` (a vanishing gradient does not count as pushed the right way);
- *spread*: ``p90 / p10`` of ``|g_i|`` over displaced, non-vanishing points (1 = every point
  gets the same pull; large = a few points get all of it).
"""
from __future__ import annotations

import math

import torch

from geomap.model.losses import dice_loss

from .geometry import nearest_on_polyline

__all__ = ["dice_loss", "dice_and_grad", "point_quality", "summarize", "METRIC_NAMES"]

METRIC_NAMES = ("cos", "right", "vanish", "g_med", "spread", "cos_idx", "right_idx", "n")


def dice_and_grad(pred_m: torch.Tensor, gt_m: torch.Tensor, labels: torch.Tensor, canvas, render,
                  **render_kw) -> tuple[torch.Tensor, torch.Tensor]:
    """Render prediction and ground truth on ``canvas`` and differentiate each element's dice.

    Args:
        pred_m: ``(N, P, 2)`` predicted points in metres.
        gt_m: ``(N, Q, 2)`` ground-truth points in metres (rendered with the same renderer).
        labels: ``(N,)`` class ids (line or polygon rendering by the class table).
        canvas: a :class:`geomap.render.Canvas` of the rendering resolution.
        render: ``render(points_px, labels, size, **render_kw) -> (N, H, W)``.
        **render_kw: softness and distance options passed to ``render``.

    Returns:
        ``(dice (N,), grad (N, P, 2))``, the gradient in ``1/m``.

    Example:
        >>> from geomap.render import Canvas
        >>> from geomap.render.reference import render_elements
        >>> g = torch.tensor([[[0., -10.], [0., 10.]]], dtype=torch.float64)
        >>> d, gr = dice_and_grad(g + torch.tensor([0.3, 0.]), g, torch.tensor([0]), Canvas().resized(32, 16),
        ...                       render_elements)
        >>> bool(gr[0, :, 0].gt(0).all())   # the prediction lies right of the GT: pushed left
        True
    """
    x = pred_m.detach().clone().requires_grad_(True)
    size = canvas.size
    with torch.no_grad():
        target = render(canvas.to_pixels(gt_m.detach()), labels, size, **render_kw)
    rendered = render(canvas.to_pixels(x), labels, size, **render_kw)
    dice = dice_loss(rendered, target)
    (grad,) = torch.autograd.grad(dice.sum(), x)
    return dice.detach(), grad


def point_quality(pred: torch.Tensor, grad: torch.Tensor, gt: torch.Tensor, *, min_correction: float = 0.05,
                  vanish: float = 1e-4) -> dict[str, torch.Tensor]:
    """Per-point quantities of the gradient-quality metrics (see the module docstring).

    Args:
        pred: ``(N, P, 2)`` predicted points (metres).
        grad: ``(N, P, 2)`` gradient of the loss with respect to ``pred`` (``1/m``).
        gt: ``(N, P, 2)`` ground truth (metres), same point count (index correspondence).
        min_correction: metres (default 5 cm); smaller corrections are not scored.
        vanish: ``1/m``; smaller gradient norms count as vanishing.

    Returns:
        dict of ``(N, P)`` tensors: ``cos``, ``cos_idx`` (NaN where undefined), ``gnorm``,
        ``displaced``, ``displaced_idx``, ``vanishing`` (bool).

    Example:
        >>> gt = torch.tensor([[[0., 0.], [0., 10.]]]); pred = gt + torch.tensor([1., 0.])
        >>> q = point_quality(pred, torch.tensor([[[2., 0.], [0.5, 0.5]]]), gt)
        >>> [round(v, 4) for v in q["cos"][0].tolist()]
        [1.0, 0.7071]
    """
    if pred.shape != grad.shape or pred.dim() != 3 or pred.shape[-1] != 2:
        raise ValueError(f"pred, grad: expected two (N, P, 2) tensors of one shape, got {tuple(pred.shape)} "
                         f"and {tuple(grad.shape)}")
    if gt.shape != pred.shape:
        raise ValueError(f"gt: expected shape {tuple(pred.shape)} (that of pred), got {tuple(gt.shape)}")
    corr = nearest_on_polyline(pred, gt) - pred
    corr_idx = gt - pred
    gnorm = grad.norm(dim=-1)
    neg = -grad

    def cosine(c):
        cn = c.norm(dim=-1)
        cos = (neg * c).sum(-1) / (gnorm * cn).clamp(min=1e-30)
        ok = (gnorm > 0) & (cn > 0)
        return torch.where(ok, cos, torch.full_like(cos, math.nan))

    return {
        "cos": cosine(corr),
        "cos_idx": cosine(corr_idx),
        "gnorm": gnorm,
        "displaced": corr.norm(dim=-1) >= min_correction,
        "displaced_idx": corr_idx.norm(dim=-1) >= min_correction,
        "vanishing": gnorm < vanish,
    }


def _nanmean(x: torch.Tensor) -> float:
    return float(x.double().mean()) if x.numel() else math.nan


def summarize(q: dict[str, torch.Tensor], mask: torch.Tensor | None = None) -> dict[str, float]:
    """Aggregate :func:`point_quality` over the points of ``mask`` (``(N,)`` elements or
    ``(N, P)`` points; all when ``None``).

    Returns:
        dict with ``cos`` (mean cosine), ``right`` (share pushed the right way), ``vanish``
        (share vanishing), ``g_med`` (median ``|g|`` in 1/m), ``spread`` (p90/p10 of ``|g|``),
        ``cos_idx`` / ``right_idx`` (the same with the index correction, over the points
        displaced from their same-index target), ``n`` (displaced points). Means
        over an empty set are NaN.

    Example:
        >>> gt = torch.tensor([[[0., 0.], [0., 10.]]]); pred = gt + torch.tensor([1., 0.])
        >>> s = summarize(point_quality(pred, torch.tensor([[[1., 0.], [0., 0.]]]), gt))
        >>> s["cos"], s["right"], s["vanish"], s["n"]
        (1.0, 0.5, 0.5, 2)
    """
    sel = torch.ones_like(q["vanishing"])
    if mask is not None:
        sel = mask.view(-1, 1).expand_as(sel) if mask.dim() == 1 else mask
    disp = q["displaced"] & sel
    live = disp & ~q["vanishing"]
    cos = q["cos"][live]
    cos = cos[~torch.isnan(cos)]
    n = int(disp.sum())
    g = q["gnorm"][live].double()
    if g.numel() >= 2:
        p10, p90 = torch.quantile(g, torch.tensor([0.1, 0.9], dtype=torch.float64, device=g.device)).tolist()
        spread = p90 / p10 if p10 > 0 else math.inf
    else:
        spread = math.nan
    disp_idx = q["displaced_idx"] & sel
    n_idx = int(disp_idx.sum())
    cos_idx = q["cos_idx"][disp_idx & ~q["vanishing"]]
    cos_idx = cos_idx[~torch.isnan(cos_idx)]
    return {
        "cos": _nanmean(cos),
        "right": float((q["cos"][live] > 0).sum()) / n if n else math.nan,
        "vanish": float((disp & q["vanishing"]).sum()) / n if n else math.nan,
        "g_med": float(q["gnorm"][disp].double().median()) if n else math.nan,
        "spread": spread,
        "cos_idx": _nanmean(cos_idx),
        "right_idx": float((cos_idx > 0).sum()) / n_idx if n_idx else math.nan,
        "n": n,
    }
