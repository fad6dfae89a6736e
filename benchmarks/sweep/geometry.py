"""Batched polyline geometry in metres for the resolution sweep.

Every function works on fixed-size batches ``(N, P, 2)`` (all elements of the study are
resampled to the same number of points), on CPU or CUDA, float32 or float64. Closed rings
(crossings) are stored as MapTR does: last point equal to the first.
"""
from __future__ import annotations

import math

import torch

from geomap.metrics import resample_polylines

__all__ = [
    "resample",
    "arc_length",
    "nearest_on_polyline",
    "chamfer",
    "PERTURBATIONS",
    "perturb",
    "unit_normals",
]


def arc_length(points: torch.Tensor) -> torch.Tensor:
    """Length of each polyline.

    Args:
        points: ``(N, P, 2)``.

    Returns:
        ``(N,)``.

    Example:
        >>> arc_length(torch.tensor([[[0., 0.], [3., 4.], [3., 5.]]])).tolist()
        [6.0]
    """
    return (points[:, 1:] - points[:, :-1]).norm(dim=-1).sum(-1)


def _interp(points: torch.Tensor, t: torch.Tensor, extrapolate: bool = False) -> torch.Tensor:
    """Points at arc-length positions ``t (N, n)`` along ``points (N, P, 2)``.

    Positions outside ``[0, length]`` are clamped, or extrapolated along the first / last
    segment when ``extrapolate``.
    """
    seg = points[:, 1:] - points[:, :-1]                      # (N, S, 2)
    seg_len = seg.norm(dim=-1)                                # (N, S)
    cum = torch.cat([torch.zeros_like(seg_len[:, :1]), seg_len.cumsum(-1)], dim=-1)  # (N, P)
    total = cum[:, -1:]
    if not extrapolate:
        t = torch.minimum(t.clamp(min=0), total)
    idx = torch.searchsorted(cum[:, 1:-1].contiguous(), t.contiguous(), right=True)  # (N, n) in [0, S-1]
    start = cum.gather(1, idx)
    length = seg_len.gather(1, idx)
    frac = (t - start) / length.clamp(min=1e-12)
    frac = torch.where(length > 0, frac, torch.zeros_like(frac))
    p0 = points.gather(1, idx.unsqueeze(-1).expand(-1, -1, 2))
    d = seg.gather(1, idx.unsqueeze(-1).expand(-1, -1, 2))
    return p0 + frac.unsqueeze(-1) * d


def resample(points: torch.Tensor, n: int) -> torch.Tensor:
    """Resample polylines to ``n`` points evenly spaced by arc length (ends kept): the AP_Chamfer
    protocol's resampling, ``geomap.metrics.resample_polylines`` (no gradient).

    Args:
        points: ``(N, P, 2)``, P >= 2.
        n: number of output points, >= 2.

    Returns:
        ``(N, n, 2)``, the dtype and device of ``points``.

    Example:
        >>> resample(torch.tensor([[[0., 0.], [4., 0.]]]), 5)[0, :, 0].tolist()
        [0.0, 1.0, 2.0, 3.0, 4.0]
    """
    if points.dim() != 3 or points.shape[-1] != 2 or points.shape[1] < 2:
        raise ValueError(f"points: expected shape (N, P, 2) with P >= 2, got shape {tuple(points.shape)}")
    if n < 2:
        raise ValueError(f"n: expected an integer >= 2, got {n!r}")
    out = resample_polylines(points.detach().cpu().double().numpy(), num=n)
    return torch.as_tensor(out, dtype=points.dtype, device=points.device)


def nearest_on_polyline(query: torch.Tensor, polyline: torch.Tensor) -> torch.Tensor:
    """Nearest point on each polyline (all of its segments) to each query point.

    Args:
        query: ``(N, P, 2)`` points.
        polyline: ``(N, Q, 2)``, Q >= 2; a closed ring includes its closing segment when its
            last point repeats the first.

    Returns:
        ``(N, P, 2)``, the nearest points.

    Example:
        >>> nearest_on_polyline(torch.tensor([[[1., 2.]]]), torch.tensor([[[0., 0.], [4., 0.]]])).tolist()
        [[[1.0, 0.0]]]
    """
    a = polyline[:, :-1].unsqueeze(1)                  # (N, 1, S, 2)
    d = (polyline[:, 1:] - polyline[:, :-1]).unsqueeze(1)
    q = query.unsqueeze(2)                             # (N, P, 1, 2)
    dd = (d * d).sum(-1).clamp(min=1e-18)
    t = (((q - a) * d).sum(-1) / dd).clamp(0.0, 1.0)   # (N, P, S)
    proj = a + t.unsqueeze(-1) * d                     # (N, P, S, 2)
    dist = (proj - q).norm(dim=-1)
    best = dist.argmin(dim=-1, keepdim=True)           # (N, P, 1)
    return proj.gather(2, best.unsqueeze(-1).expand(-1, -1, 1, 2)).squeeze(2)


def chamfer(pred: torch.Tensor, gt: torch.Tensor, n: int = 100) -> torch.Tensor:
    """AP_Chamfer's distance between polylines: both resampled to ``n`` points by arc length,
    ``(mean_i min_j |p_i - g_j| + mean_j min_i |p_i - g_j|) / 2`` in metres.

    Args:
        pred: ``(N, P, 2)`` metres.
        gt: ``(N, Q, 2)`` metres.
        n: resampling size (100 in the protocol).

    Returns:
        ``(N,)`` metres.

    Example:
        >>> a = torch.tensor([[[0., 0.], [10., 0.]]])
        >>> round(chamfer(a, a + torch.tensor([0., 0.5])).item(), 6)
        0.5
    """
    p, g = resample(pred, n), resample(gt, n)
    dist = torch.cdist(p, g)
    return 0.5 * (dist.min(dim=2).values.mean(-1) + dist.min(dim=1).values.mean(-1))


def unit_normals(points: torch.Tensor, closed: torch.Tensor | None = None) -> torch.Tensor:
    """Unit normal (tangent rotated by +90 degrees) at every point, from central differences.

    Args:
        points: ``(N, P, 2)``.
        closed: optional ``(N,)`` bool; for closed rings the neighbours wrap around the
            ``P - 1`` distinct points.

    Returns:
        ``(N, P, 2)``.

    Example:
        >>> unit_normals(torch.tensor([[[0., 0.], [1., 0.], [2., 0.]]]))[0, 1].tolist()
        [-0.0, 1.0]
    """
    nxt = torch.cat([points[:, 1:], points[:, -1:]], dim=1)
    prv = torch.cat([points[:, :1], points[:, :-1]], dim=1)
    if closed is not None and bool(closed.any()):
        ring = points[:, :-1]
        r_nxt = torch.roll(ring, -1, dims=1)
        r_prv = torch.roll(ring, 1, dims=1)
        c = closed.view(-1, 1, 1)
        nxt = torch.where(c, torch.cat([r_nxt, r_nxt[:, :1]], dim=1), nxt)
        prv = torch.where(c, torch.cat([r_prv, r_prv[:, :1]], dim=1), prv)
    tan = nxt - prv
    tan = tan / tan.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    return torch.stack([-tan[..., 1], tan[..., 0]], dim=-1)


def _random_sign(n: int, gen: torch.Generator, like: torch.Tensor) -> torch.Tensor:
    return (torch.randint(0, 2, (n,), generator=gen) * 2 - 1).to(like)


def _reclose(out: torch.Tensor, closed: torch.Tensor) -> torch.Tensor:
    fixed = out.clone()
    fixed[:, -1] = out[:, 0]
    return torch.where(closed.view(-1, 1, 1), fixed, out)


def _shift(gt, closed, mag, gen):
    n = gt.shape[0]
    chord = gt[:, -1] - gt[:, 0]
    normal = torch.stack([-chord[:, 1], chord[:, 0]], dim=-1)
    ang = torch.rand(n, generator=gen).to(gt) * 2 * math.pi
    rand_dir = torch.stack([ang.cos(), ang.sin()], dim=-1)
    use_chord = (~closed) & (normal.norm(dim=-1) > 1e-6)
    direction = torch.where(use_chord.unsqueeze(-1), normal / normal.norm(dim=-1, keepdim=True).clamp(min=1e-12),
                            rand_dir)
    direction = direction * _random_sign(n, gen, gt).unsqueeze(-1)
    return gt + mag * direction.unsqueeze(1)


def _rotate(gt, closed, mag, gen):
    n = gt.shape[0]
    pivot = gt[:, :1]
    rel = gt - pivot
    reach = rel.norm(dim=-1).amax(dim=-1).clamp(min=1e-6)
    ang = mag / reach * _random_sign(n, gen, gt)
    c, s = ang.cos().view(-1, 1), ang.sin().view(-1, 1)
    rot = torch.stack([c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]], dim=-1)
    return pivot + rot


def _bend(gt, closed, mag, gen):
    n, p, _ = gt.shape
    closed_cpu = closed.cpu()
    distinct = torch.where(closed_cpu, torch.full_like(closed_cpu, p - 1, dtype=torch.long),
                           torch.full_like(closed_cpu, p, dtype=torch.long))
    lo = (distinct.float() / 3).floor()
    span = (distinct.float() / 3).clamp(min=1)
    centre = lo + torch.rand(n, generator=gen) * span                        # middle third
    idx = torch.arange(p, dtype=torch.float32).view(1, -1)
    width = 1.5
    bump = torch.exp(-((idx - centre.view(-1, 1)) / width) ** 2).to(gt)       # (N, P)
    sign = _random_sign(n, gen, gt).view(-1, 1)
    out = gt + (mag * sign * bump).unsqueeze(-1) * unit_normals(gt, closed)
    return _reclose(out, closed)


def _jitter(gt, closed, mag, gen):
    noise = torch.randn(gt.shape, generator=gen).to(gt) * mag
    return _reclose(gt + noise, closed)


def _slide(gt, closed, mag, gen):
    """Move every point along the polyline by ``mag`` times the point spacing (rings: around
    the ring; open lines: the last point(s) are extrapolated along the last segment)."""
    n, p, _ = gt.shape
    length = arc_length(gt)
    spacing = length / (p - 1)
    sign = _random_sign(n, gen, gt)
    base = torch.linspace(0, 1, p, dtype=gt.dtype, device=gt.device).view(1, -1) * length.view(-1, 1)
    t = base + (mag * spacing * sign).view(-1, 1)
    t_ring = torch.remainder(t, length.view(-1, 1).clamp(min=1e-9))
    open_pts = _interp(gt, t, extrapolate=True)
    ring_pts = _reclose(_interp(gt, t_ring), torch.ones_like(closed))
    return torch.where(closed.view(-1, 1, 1), ring_pts, open_pts)


PERTURBATIONS = {
    "shift": (_shift, 0.5, "lateral shift of the whole element by 0.5 m (lines: normal of the chord; rings: random direction)"),
    "rotate": (_rotate, 1.0, "rotation about the first point, the farthest point moves 1.0 m"),
    "bend": (_bend, 0.75, "local bend: a Gaussian bump of 0.75 m (1.5 points wide) along the normal, middle third"),
    "jitter": (_jitter, 0.25, "independent N(0, 0.25 m) noise on every coordinate"),
    "slide": (_slide, 0.5, "every point slides along the element by half the point spacing"),
}
"""name -> (function, default magnitude, description). Magnitudes are metres except
``slide`` (a fraction of the point spacing)."""


def perturb(gt: torch.Tensor, closed: torch.Tensor, kind: str, magnitude: float | None = None,
            seed: int = 0) -> torch.Tensor:
    """A perturbed copy of ground-truth elements (metres), deterministic by ``seed``.

    Args:
        gt: ``(N, P, 2)`` ground truth in metres.
        closed: ``(N,)`` bool, True for closed rings (kept closed).
        kind: one of :data:`PERTURBATIONS`.
        magnitude: overrides the default magnitude.
        seed: seed of the random signs / directions / noise.

    Returns:
        ``(N, P, 2)``.

    Example:
        >>> g = torch.tensor([[[0., 0.], [0., 5.], [0., 10.]]], dtype=torch.float64)
        >>> perturb(g, torch.tensor([False]), "shift", 0.5)[0, :, 0].abs().tolist()
        [0.5, 0.5, 0.5]
    """
    if kind not in PERTURBATIONS:
        raise ValueError(f"kind: expected one of {sorted(PERTURBATIONS)}, got {kind!r}")
    if gt.dim() != 3 or gt.shape[-1] != 2:
        raise ValueError(f"gt: expected shape (N, P, 2), got shape {tuple(gt.shape)}")
    if tuple(closed.shape) != (gt.shape[0],):
        raise ValueError(f"closed: expected shape ({gt.shape[0]},), got shape {tuple(closed.shape)}")
    fn, default, _ = PERTURBATIONS[kind]
    gen = torch.Generator().manual_seed(int(seed))
    closed = closed.to(gt.device)
    return fn(gt, closed, float(default if magnitude is None else magnitude), gen)
