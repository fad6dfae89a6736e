"""Fitting by gradient descent: from a perturbed start back to the ground truth.

No network: the predicted points themselves (metres) are the parameters, optimised with Adam
at a fixed learning rate in metres (default 0.02 m; Adam's step per coordinate is about
``lr`` whatever the gradient's scale, so what decides the outcome is the gradient's
*direction*, as measured by :mod:`sweep.gradients`). The losses use MapVR's loss
weights: rendered dice 15.0 (mean over elements), points L1 1.0 on normalized
coordinates (mean over points and coordinates, minimum over the permutation-equivalent orders
of the ground truth: 2 for a line, every cyclic shift for a ring), direction regularization
0.002 x mean(1 - cos) between consecutive predicted segments (the public code's
cosine-embedding form, on the prediction itself).
"""
from __future__ import annotations

import torch

from geomap.data import equivalent_permutations
from geomap.model.losses import dice_loss, self_direction_loss

from .geometry import chamfer

__all__ = ["LOSSES", "WEIGHTS", "equivalent_orders", "direction_loss", "fit"]

LOSSES = ("render", "l1", "l1+render", "l1+render+dir")
"""The fitting variants: rendered dice alone, points L1 alone, both, both + direction."""

WEIGHTS = {"dice": 15.0, "l1": 1.0, "dir": 0.002}


def equivalent_orders(gt: torch.Tensor, closed: torch.Tensor) -> torch.Tensor:
    """Permutation-equivalent point orders of each ground truth (MapTR's targets), stacked.

    ``geomap.data.equivalent_permutations`` per element (line: the order and its reverse; ring,
    last point == first: every cyclic shift re-closed, one orientation); lines are padded to
    ``K = P - 1`` variants by repeating their first order (harmless under a minimum).

    Args:
        gt: ``(N, P, 2)``.
        closed: ``(N,)`` bool.

    Returns:
        ``(N, K, P, 2)``.

    Example:
        >>> g = torch.tensor([[[0., 0.], [1., 0.], [1., 1.], [0., 0.]]])
        >>> equivalent_orders(g, torch.tensor([True]))[0, 1].tolist()
        [[1.0, 1.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]
    """
    k = max(gt.shape[1] - 1, 2)
    out = []
    for points, ring in zip(gt, closed.tolist()):
        orders = equivalent_permutations(points, closed=bool(ring))
        out.append(torch.cat([orders, orders[:1].expand(k - orders.shape[0], -1, -1)]))
    return torch.stack(out) if out else gt.new_zeros(0, k, *gt.shape[1:])


def direction_loss(points: torch.Tensor) -> torch.Tensor:
    """``mean(1 - cos(P_i P_{i+1}, P_{i+1} P_{i+2}))`` over consecutive segments, per element:
    geomap's ``self_direction_loss`` averaged instead of summed.

    Args:
        points: ``(N, P, 2)``, P >= 3.

    Returns:
        ``(N,)``.

    Example:
        >>> direction_loss(torch.tensor([[[0., 0.], [1., 0.], [2., 0.]], [[0., 0.], [1., 0.], [1., 1.]]])).tolist()
        [0.0, 1.0]
    """
    return self_direction_loss(points) / (points.shape[1] - 2)


def fit(start: torch.Tensor, gt: torch.Tensor, labels: torch.Tensor, closed: torch.Tensor, canvas, render, *,
        loss: str, steps: int, lr: float = 0.02, tol: float = 0.1, **render_kw) -> dict:
    """Optimise the points ``start`` (metres) towards ``gt`` with one of :data:`LOSSES`.

    Args:
        start: ``(N, P, 2)`` perturbed points, metres.
        gt: ``(N, P, 2)`` ground truth, metres.
        labels: ``(N,)`` class ids used for rendering (line or polygon).
        closed: ``(N,)`` bool, rings (for the L1 orders).
        canvas: the rendering canvas (its size is the study's resolution).
        render: ``render(points_px, labels, size, **render_kw) -> (N, H, W)``.
        loss: one of :data:`LOSSES`.
        steps: Adam steps.
        lr: Adam learning rate in metres.
        tol: Chamfer tolerance in metres for ``steps_to_tol``.

    Returns:
        dict: ``points (N, P, 2)`` final, ``chamfer (N,)`` final (m), ``chamfer0 (N,)``
        initial, ``steps_to_tol (N,)`` (first step whose Chamfer is below ``tol``;
        ``steps + 1`` when never; 0 when the start already is).
    """
    if loss not in LOSSES:
        raise ValueError(f"loss: expected one of {LOSSES}, got {loss!r}")
    use_render = "render" in loss
    use_l1 = "l1" in loss
    use_dir = "dir" in loss
    x = start.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=lr)
    if use_render:
        with torch.no_grad():
            target = render(canvas.to_pixels(gt), labels, canvas.size, **render_kw)
    if use_l1:
        orders = canvas.normalize(equivalent_orders(gt, closed))                   # (N, K, P, 2)
    with torch.no_grad():
        ch0 = chamfer(x, gt)
    reached = torch.where(ch0 < tol, torch.zeros_like(ch0, dtype=torch.long),
                          torch.full_like(ch0, steps + 1, dtype=torch.long))
    for step in range(1, steps + 1):
        opt.zero_grad(set_to_none=True)
        total = x.new_zeros(())
        if use_render:
            rendered = render(canvas.to_pixels(x), labels, canvas.size, **render_kw)
            total = total + WEIGHTS["dice"] * dice_loss(rendered, target).mean()
        if use_l1:
            diff = (canvas.normalize(x).unsqueeze(1) - orders).abs().mean(dim=(-1, -2))   # (N, K)
            total = total + WEIGHTS["l1"] * diff.amin(dim=1).mean()
        if use_dir:
            total = total + WEIGHTS["dir"] * direction_loss(x).mean()
        total.backward()
        opt.step()
        with torch.no_grad():
            ch = chamfer(x, gt)
            newly = (ch < tol) & (reached > steps)
            reached = torch.where(newly, torch.full_like(reached, step), reached)
    with torch.no_grad():
        final = chamfer(x, gt)
    return {"points": x.detach(), "chamfer": final, "chamfer0": ch0, "steps_to_tol": reached}
