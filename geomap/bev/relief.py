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
from .rig import CameraRig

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
        all times ``strength`` (0: flat).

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


def relief_hits(rig: CameraRig, relief: GroundRelief, rays: torch.Tensor, t_max: float = 300.0, steps: int = 192,
                iters: int = 12) -> tuple[torch.Tensor, torch.Tensor]:
    """Where every pixel ray first meets the relief.

    Args:
        rig: ``C`` cameras (centres above the surface).
        relief: the height field: a :class:`GroundRelief`, a :class:`RaisedGround` or anything
            with their ``height(xy)``.
        rays: ``(C, h, w, 3)`` :func:`~geomap.bev.lift.pixel_rays` (unit camera depth).
        t_max: farthest camera depth searched (m).
        steps: geometric march samples between 0.3 m and ``t_max`` (3.7 % apart by default): a
            grazing ray that dips under a crest for less than one step may pass it.
        iters: bisection steps after the first sign change.

    Only the rays still above the surface are marched on (sky rays to ``t_max``); each ray's
    arithmetic is that of marching all of them together.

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
    active = torch.arange(n, device=rays.device)  # rays not below the surface yet: only those are marched
    prev = 0.0
    for t in ts.tolist():
        if not len(active):
            break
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
