"""A ground that is not flat: grades, rolling hills and a road crown, for the synthetic views.

:class:`GroundRelief` is a smooth height field ``z = g(x, y)`` in the ego frame (metres, 0 under
the ego origin): a planar grade, a few low-frequency sinusoidal hills and a crown (the road
falls off to both sides of ``x = 0``). :func:`relief_hits` finds where every pixel ray meets it
(march along the ray to the first sign change of ``ray z - g``, then bisection), so that the
painted map can be draped on the surface: flat-ground lifting is then wrong by the local
height, increasingly with distance.

>>> r = GroundRelief.from_seed(3)
>>> round(float(r.height(torch.zeros(1, 2))[0]), 6)  # 0 under the ego origin
0.0
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from ..render.canvas import Canvas
from ..bev.rig import CameraRig
from ._common import check_range

__all__ = ["GroundRelief", "RaisedGround", "relief_hits", "render_relief_ground"]


@dataclass(frozen=True)
class GroundRelief:
    """Height field parameters.

    Args:
        grade: ``(gx, gy)`` slopes (m / m) along x and y.
        hills: ``(amplitude m, kx rad/m, ky rad/m, phase)`` sinusoids.
        crown: cross-fall (m / m) away from ``x = 0`` (a smooth ``|x|``).
    """

    grade: tuple[float, float] = (0.0, 0.0)
    hills: tuple[tuple[float, float, float, float], ...] = ()
    crown: float = 0.0

    @classmethod
    def from_seed(cls, seed: int, strength: float = 1.0) -> "GroundRelief":
        """Random relief: grades up to 4 %, two hills up to 0.6 m over 25-80 m, crown up to 2.5 %,
        all times ``strength`` (0: flat; a scene accepts strengths up to 5).

        Example:
            >>> GroundRelief.from_seed(0, strength=0.0).height(torch.tensor([[3.0, 20.0]])).tolist()
            [0.0]
        """
        if not float(strength) >= 0:
            raise ValueError(f"strength: expected a value >= 0, got {strength!r}")
        rng = np.random.default_rng(int(seed) + 15485863)
        s = float(strength)
        grade = tuple(float(v) for v in rng.uniform(-0.04, 0.04, 2) * s)
        hills = []
        for _ in range(2):
            wave = rng.uniform(25.0, 80.0)
            ang = rng.uniform(0, 2 * math.pi)
            k = 2 * math.pi / wave
            hills.append((float(rng.uniform(0.1, 0.6) * s), k * math.cos(ang), k * math.sin(ang),
                          float(rng.uniform(0, 2 * math.pi))))
        return cls(grade, tuple(hills), float(rng.uniform(0.01, 0.025) * s))

    def _raw(self, x, y):
        z = self.grade[0] * x + self.grade[1] * y - self.crown * (torch.sqrt(x * x + 1.0) - 1.0)
        for amp, kx, ky, ph in self.hills:
            z = z + amp * torch.sin(kx * x + ky * y + ph)
        return z

    def height(self, xy: torch.Tensor) -> torch.Tensor:
        """Heights ``(...)`` of ego-frame points ``(..., 2)``, 0 at the origin."""
        zero = xy.new_zeros(())
        return self._raw(xy[..., 0], xy[..., 1]) - self._raw(zero, zero)

    def surface_bound(self) -> tuple[float, float, float, float, float]:
        """A bound of the surface: ``(gx, gy, c, u, lip)`` with
        ``height(x, y) <= gx x + gy y + c + min(u, lip * |(x, y)|)`` everywhere.

        The grade is the bound's plane; the hills add at most their amplitudes less their value
        at the origin (``u``) and at most their slope times the distance from the origin, where
        the height is 0 (``lip``); a crown ``>= 0`` only lowers the ground, a negative one rises
        by at most ``|crown|`` per metre off the centre line (then ``u`` is ``inf``).

        Example:
            >>> GroundRelief(grade=(0.01, 0.0), hills=((0.5, 0.1, 0.0, 0.0),)).surface_bound()
            (0.01, 0.0, 0.0, 0.5, 0.05)
        """
        u = sum(abs(a) - a * math.sin(ph) for a, _, _, ph in self.hills)
        lip = sum(abs(a) * math.hypot(kx, ky) for a, kx, ky, _ in self.hills)
        if self.crown < 0:
            u, lip = math.inf, lip - self.crown
        return float(self.grade[0]), float(self.grade[1]), 0.0, float(u), float(lip)


@dataclass(frozen=True, eq=False)
class RaisedGround:
    """A height field plus raised areas: ``base`` (a :class:`GroundRelief`) and a BEV raster of
    extra heights (sidewalks), bilinear between pixel centres and 0 beyond the canvas.

    Args:
        base: the ground below.
        raised: ``(H, W)`` extra height (m) on ``canvas`` (row 0 = ``y_min``), e.g. the
            sidewalk height inside the sidewalks and 0 elsewhere.
        canvas: the raster's canvas.

    Example:
        >>> c = Canvas(height=4, width=2)  # 15 x 15 m pixels
        >>> g = RaisedGround(GroundRelief(), torch.tensor([[0.0, 0.0], [0.0, 0.2], [0.0, 0.2], [0.0, 0.0]]), c)
        >>> [round(v, 6) for v in g.height(torch.tensor([[7.5, -7.5], [-7.5, -7.5], [0.0, -7.5], [40.0, 0.0]])).tolist()]
        [0.2, 0.0, 0.1, 0.0]
    """

    base: GroundRelief
    raised: torch.Tensor
    canvas: Canvas

    def __post_init__(self):
        if not isinstance(self.raised, torch.Tensor) or tuple(self.raised.shape) != tuple(self.canvas.size):
            got = tuple(self.raised.shape) if isinstance(self.raised, torch.Tensor) else type(self.raised).__name__
            raise ValueError(f"raised: expected a tensor of the canvas size {tuple(self.canvas.size)}, got {got}")

    def height(self, xy: torch.Tensor) -> torch.Tensor:
        """Heights ``(...)`` of ego-frame points ``(..., 2)``: the base's plus the raised raster's."""
        c = self.canvas
        span = xy.new_tensor([c.x_range[1] - c.x_range[0], c.y_range[1] - c.y_range[0]])
        lo = xy.new_tensor([c.x_range[0], c.y_range[0]])
        grid = ((xy.reshape(1, 1, -1, 2) - lo) * (2.0 / span) - 1.0).to(self.raised.dtype)
        r = self.raised.to(grid.device)
        up = F.grid_sample(r[None, None], grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        return self.base.height(xy) + up.reshape(xy.shape[:-1]).to(xy.dtype)

    def surface_bound(self) -> tuple[float, float, float, float, float]:
        """The base's :meth:`GroundRelief.surface_bound`, raised by the highest raised pixel.

        Example:
            >>> c = Canvas(height=4, width=2)
            >>> RaisedGround(GroundRelief(), torch.full((4, 2), 0.25), c).surface_bound()
            (0.0, 0.0, 0.25, 0.0, 0.0)
        """
        gx, gy, c, u, lip = self.base.surface_bound()
        return gx, gy, c + max(float(self.raised.max()), 0.0), u, lip


def relief_hits(rig: CameraRig, relief: GroundRelief, rays: torch.Tensor, t_max: float = 300.0, steps: int = 192,
                iters: int = 12) -> tuple[torch.Tensor, torch.Tensor]:
    """Where every pixel ray first meets the relief.

    Args:
        rig: ``C`` cameras (centres above the surface).
        relief: the height field: a :class:`GroundRelief`, a :class:`RaisedGround` or anything
            with their ``height(xy)``.
        rays: ``(C, h, w, 3)`` :func:`~geomap.bev.lift.pixel_rays` (unit camera depth).
        t_max: farthest camera depth searched, in ``[1, 10000]`` m.
        steps: geometric march samples between 0.3 m and ``t_max``, in ``[2, 4096]`` (3.7 % apart
            by default): a grazing ray that dips under a crest for less than one step may pass it.
        iters: bisection steps after the first sign change, in ``[0, 64]``.

    Only the rays still above the surface are marched on; each ray's arithmetic is that of
    marching all of them together. Where the relief gives a ``surface_bound()`` (see
    :meth:`GroundRelief.surface_bound`), a ray is marched only over the samples at which it can
    be below that bound (elsewhere no sample can be below the surface), and not at all where it
    never is (the sky): the brackets, and so the hits, are those of the full march.

    Returns:
        ``t`` ``(C, h, w)`` camera depth of the hit (``inf`` where none) and ``xyz`` ``(C, h, w, 3)``
        (0 where none).

    Example:
        >>> from geomap.bev.lift import pixel_rays, ground_hits
        >>> rig = CameraRig.nuscenes((9, 16))
        >>> t, _ = relief_hits(rig, GroundRelief(), pixel_rays(rig))
        >>> bool(torch.allclose(t[0, -1], ground_hits(rig)[0][0, -1], rtol=1e-3))  # flat: the plane
        True
    """
    check_range("t_max", t_max, 1.0, 10000.0)
    check_range("steps", steps, 2, 4096, integer=True)
    check_range("iters", iters, 0, 64, integer=True)
    shape = rays.shape[:3]
    o = rig.centres[:, None, None, :].expand_as(rays).reshape(-1, 3)
    d = rays.reshape(-1, 3)

    def f(idx, t):  # ray height above the surface at camera depth t (rays idx)
        p = o[idx] + t[:, None] * d[idx]
        return p[:, 2] - relief.height(p[:, :2])

    ts = torch.logspace(math.log10(0.3), math.log10(t_max), steps, dtype=rays.dtype, device=rays.device)
    n = d.shape[0]
    lo = torch.zeros(n, dtype=rays.dtype, device=rays.device)
    hi = torch.full_like(lo, float("inf"))
    first, last = _march_window(o, d, ts, getattr(relief, "surface_bound", lambda: None)())
    order = torch.argsort(first, stable=True)  # rays join the march at their first sample
    joins = torch.searchsorted(first[order], torch.arange(len(ts) + 1, device=rays.device))
    marched = int(joins[-1])  # rays with a window at all
    active = order[:0]  # rays not below the surface yet, within their window: only those are marched
    prev = 0.0
    for k, t in enumerate(ts.tolist()):
        active = torch.cat([active, order[joins[k]:joins[k + 1]]])
        active = active[last[active] >= k]
        if not len(active):
            if joins[k + 1] >= marched:
                break
            prev = t
            continue
        below = f(active, torch.full((len(active),), t, dtype=rays.dtype, device=rays.device)) <= 0
        hit = active[below]
        lo[hit], hi[hit] = prev, t
        active, prev = active[~below], t
    found = torch.isfinite(hi)
    idx = found.nonzero()[:, 0]
    a, b = lo[idx], hi[idx]
    for _ in range(iters):
        mid = 0.5 * (a + b)
        below = f(idx, mid) <= 0
        b = torch.where(below, mid, b)
        a = torch.where(below, a, mid)
    t = torch.full_like(lo, float("inf"))
    t[idx] = 0.5 * (a + b)
    xyz = torch.zeros_like(d)
    xyz[idx] = o[idx] + t[idx, None] * d[idx]
    t, xyz = t.reshape(shape), xyz.reshape(*shape, 3)
    return t, xyz


def _linear_window(a: torch.Tensor, b: torch.Tensor, tt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per ray, the first and last sample index of ``tt`` (ascending) where ``a + b t <= 0``,
    widened by one sample on both sides; ``(len(tt), -1)`` where there is none."""
    m = len(tt)
    cross = (-a / torch.where(b == 0, torch.ones_like(b), b)).contiguous()  # where a + b t = 0
    first = torch.zeros(a.shape, dtype=torch.long, device=a.device)
    last = torch.full_like(first, m - 1)
    down = b < 0
    first = torch.where(down & (a > 0), (torch.searchsorted(tt, cross.clamp(min=0)) - 1).clamp(min=0), first)
    last = torch.where((b > 0) & (a <= 0), torch.searchsorted(tt, cross, right=True).clamp(max=m - 1), last)
    never = (~down & (a > 0)) | ((b > 0) & (cross < tt[0]))
    return torch.where(never, m, first), torch.where(never, -1, last)


def _march_window(o: torch.Tensor, d: torch.Tensor, ts: torch.Tensor, bound) -> tuple[torch.Tensor, torch.Tensor]:
    """Per ray, the first and last march sample (indices into ``ts``) at which the ray can be at
    or below the surface ``bound`` ``(gx, gy, c, u, lip)`` (:meth:`GroundRelief.surface_bound`);
    ``first = len(ts)`` where it never is. Without a bound: every sample.

    Along the ray, the height above the bound's plane is ``q0 + t s`` (linear in the depth
    ``t``), and the distance from the origin is at most ``r0 + t r1``: the ray can be below
    the surface only where ``q0 + t s <= u`` and ``q0 + t s <= lip (r0 + t r1)``, two intervals
    of ``t``. A 1 cm margin covers rounding.
    """
    m, n = len(ts), o.shape[0]
    if bound is None:
        return (torch.zeros(n, dtype=torch.long, device=o.device),
                torch.full((n,), m - 1, dtype=torch.long, device=o.device))
    gx, gy, c, u, lip = bound
    o, d, tt = o.double(), d.double(), ts.double().contiguous()
    q0 = o[:, 2] - gx * o[:, 0] - gy * o[:, 1] - c - 0.01
    s = d[:, 2] - gx * d[:, 0] - gy * d[:, 1]
    first, last = _linear_window(q0 - lip * o[:, :2].norm(dim=1), s - lip * d[:, :2].norm(dim=1), tt)
    if math.isfinite(u):
        f2, l2 = _linear_window(q0 - u, s, tt)
        first, last = torch.maximum(first, f2), torch.minimum(last, l2)
    empty = first > last
    return torch.where(empty, m, first), torch.where(empty, -1, last)


def render_relief_ground(texture: torch.Tensor, rig: CameraRig, canvas: Canvas, relief: GroundRelief,
                         rays: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The BEV texture draped on the relief, seen by every camera.

    Args:
        texture: ``(3, H, W)`` on ``canvas``.
        rig, relief, rays: as :func:`relief_hits`.

    Returns:
        ``image`` ``(C, 3, h, w)`` (bilinear texture samples at the hits, 0 off the canvas),
        ``on_canvas`` ``(C, h, w)`` bool, ``t`` ``(C, h, w)`` and ``xy`` ``(C, h, w, 2)`` of the hits.
    """
    t, xyz = relief_hits(rig, relief, rays)
    xy = xyz[..., :2]
    gx = (xy[..., 0] - canvas.x_range[0]) / (canvas.x_range[1] - canvas.x_range[0]) * 2 - 1
    gy = (xy[..., 1] - canvas.y_range[0]) / (canvas.y_range[1] - canvas.y_range[0]) * 2 - 1
    on = torch.isfinite(t) & (gx.abs() <= 1) & (gy.abs() <= 1)
    grid = torch.stack([gx, gy], -1).masked_fill(~on[..., None], 0.0)
    c = len(rig)
    img = F.grid_sample(texture[None].expand(c, -1, -1, -1), grid.to(texture.dtype), mode="bilinear",
                        padding_mode="border", align_corners=False)
    return img * on[:, None].to(img.dtype), on, t, xy
