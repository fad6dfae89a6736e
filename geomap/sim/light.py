"""The light of a synthetic world: the sample's sun, the ground shadows of its objects, fog.

:func:`sample_light` draws the sun of a sample (its direction and brightness);
:func:`shadow_polygons` finds the ground shadows of the scene's facades, vehicles, poles and
plants under it, draped over the ground surface; :func:`apply_fog` blends what a camera sees
towards the fog colour by distance.

>>> sun, brightness = sample_light(0, 1.0)
>>> round(float(np.linalg.norm(sun)), 6), 0.2 <= brightness <= 1.6
(1.0, True)
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ._common import ground_at
from .placement import crown_height

__all__ = ["sample_light", "shadow_polygons", "apply_fog", "LIGHT_SEED", "POLE_RADIUS"]

LIGHT_SEED = 86028121
POLE_RADIUS = 0.12


def sample_light(seed: int, strength: float) -> tuple[np.ndarray, float]:
    """The sun of a sample: a unit direction (towards the sun) and a brightness factor.

    ``strength`` 0 gives a fixed sun (high, from the front right) and brightness 1; otherwise
    the azimuth is uniform, the elevation 10 to 70 degrees and the brightness
    ``1 + strength * U(-0.45, 0.3)`` (dusk to a bright noon).

    Example:
        >>> sun, b = sample_light(0, 0.0)
        >>> round(float(np.linalg.norm(sun)), 6), b
        (1.0, 1.0)
    """
    if strength <= 0:
        sun = np.array([0.3, 0.4, 1.0])
        return sun / np.linalg.norm(sun), 1.0
    rng = np.random.default_rng(int(seed) + LIGHT_SEED)
    az, el = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(10.0, 70.0))
    sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return sun, float(max(0.2, 1.0 + strength * rng.uniform(-0.45, 0.3)))


def _hull(pts):
    """Convex hull of ``(P, 2)`` points, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(map(tuple, np.asarray(pts, np.float64)))

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    return np.array(half(pts) + half(pts[::-1]), np.float64).reshape(-1, 2)


def shadow_polygons(sun, facades=None, boxes=None, poles=None, *, vegetation=None, surface=None) -> list:
    """The ground shadows of the scene's objects lit by ``sun``, draped over ``surface``.

    On a flat ground (``surface=None``) a point at height ``z`` over ``p`` falls at
    ``p - z (sun_x, sun_y) / sun_z``: the shadow of an upright prism of height ``h`` over a convex
    footprint ``F`` is the convex hull of ``F`` and ``F`` shifted by ``h`` times that offset. On a
    surface (the relief, with the raised sidewalks) each object stands where the views stand it,
    and each top point falls where the ray from it away from the sun first meets the surface
    (marched in 0.25 m steps of height, then bisected): a shadow on a slope that falls away is
    longer, one on a rise or on the sidewalk step shorter. A tree's crown (a sphere) casts the
    hull of its silhouette circle's shadow, its trunk that of a 0.15 m post. The hull of a wall's
    sampled top edge (every metre) stands for a shadow that a curved ground would bend.

    Args:
        sun: ``(3,)`` unit direction towards the sun, ``sun_z > 0``.
        facades: ``(K, 7)`` :func:`~geomap.sim.placement.place_facades` rows (a wall over its base
            segment, ``height`` high).
        boxes: ``(B, 6)`` vehicle boxes ``(x, y, yaw, length, width, height)``.
        poles: ``(N, 3)`` ``(x, y, height)`` (a 0.12 m radius, as a square).
        vegetation: ``(V, 5)`` :func:`~geomap.sim.placement.place_vegetation` rows.
        surface: ``None`` (flat ground at 0) or an object with ``height(xy) -> z`` on torch
            tensors (:class:`~geomap.sim.relief.GroundRelief`, :class:`~geomap.sim.relief.RaisedGround`).

    Returns:
        A list of convex ``(P, 2)`` polygons (metres, counter-clockwise).

    Example:
        >>> sun = np.array([1.0, 0.0, 1.0]) / np.sqrt(2.0)  # 45 degrees up in +x: shadows go to -x
        >>> shadow_polygons(sun, facades=np.array([[10.0, -5.0, 10.0, 5.0, 4.0, 0.5, 0.5]]))[0].tolist()
        [[6.0, -5.0], [10.0, -5.0], [10.0, 5.0], [6.0, 5.0]]
    """
    sun = np.asarray(sun, np.float64)
    if sun.shape != (3,) or not sun[2] > 0:
        raise ValueError(f"sun: expected a (3,) direction with sun_z > 0, got {sun.tolist()}")
    step = -sun[:2] / sun[2]
    casters = _casters(sun, facades, boxes, poles, vegetation, surface)  # [(foot (F, 2), tops (T, 3))]
    if surface is None:
        return [_hull(np.concatenate([foot, tops[:, :2] + tops[:, 2:] * step])) for foot, tops in casters]
    counts = [len(tops) for _, tops in casters]
    fall = np.split(_drape(np.concatenate([t for _, t in casters] or [np.zeros((0, 3))]), step, surface),
                    np.cumsum(counts)[:-1])
    return [_hull(np.concatenate([foot, q])) for (foot, _), q in zip(casters, fall)]


def _rows(a, width):
    return np.asarray(a if a is not None else np.zeros((0, width)), np.float64).reshape(-1, width)


def _casters(sun, facades, boxes, poles, vegetation, surface):
    """Per object its footprint on the ground ``(F, 2)`` and the points that bound its shadow
    ``(T, 3)`` (absolute heights; on a flat ground objects stand at 0)."""
    def base(x, y):
        return 0.0 if surface is None else ground_at(surface, x, y)

    def prism(foot, z_top):
        return foot, np.concatenate([foot, np.full((len(foot), 1), z_top)], 1)

    def square(x, y, r):
        return np.array([[x - r, y - r], [x + r, y - r], [x + r, y + r], [x - r, y + r]])

    out = []
    for x0, y0, x1, y1, h, *_ in _rows(facades, 7):
        z0 = 0.0 if surface is None else min(base(x0, y0), base(x1, y1)) - 0.3  # as the views draw it
        n = 2 if surface is None else max(2, int(math.ceil(math.hypot(x1 - x0, y1 - y0))) + 1)  # every metre
        top = np.concatenate([np.linspace([x0, y0], [x1, y1], n), np.full((n, 1), z0 + h)], 1)
        out.append((np.array([[x0, y0], [x1, y1]]), top))
    for x, y, yaw, length, width, h in _rows(boxes, 6):
        c, s = math.cos(yaw), math.sin(yaw)
        u, v = np.array([c, s]) * width / 2, np.array([-s, c]) * length / 2
        out.append(prism(np.array([x, y]) + np.array([u + v, u - v, -u - v, -u + v]), base(x, y) + h))
    for x, y, h in _rows(poles, 3):
        out.append(prism(square(x, y, POLE_RADIUS), base(x, y) + h))
    e1 = np.cross(sun, [0.0, 0.0, 1.0])
    e1 = e1 / np.linalg.norm(e1) if np.linalg.norm(e1) > 1e-9 else np.array([1.0, 0.0, 0.0])
    e2 = np.cross(sun, e1)
    ang = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)[:, None]
    for x, y, trunk, radius, _green in _rows(vegetation, 5):
        z0 = base(x, y)
        if trunk > 0:
            out.append(prism(square(x, y, 0.15), z0 + trunk))
        centre = np.array([x, y, z0 + crown_height(trunk, radius)])
        rim = centre + radius * (np.cos(ang) * e1 + np.sin(ang) * e2)  # the silhouette seen from the sun
        rim[:, 2] = np.maximum(rim[:, 2], z0)  # a bush's buried part: its rim at the ground
        out.append((np.zeros((0, 2)), rim))
    return out


def _drape(points, step, surface, dz=0.25, iters=40):
    """Where the ray from each point ``(M, 3)`` along ``(step, -1)`` per metre of height first
    meets ``surface``: ``(M, 2)``."""
    def gap(tau):  # the ray's height above the surface after a drop of tau
        xy = points[:, :2] + tau[:, None] * step
        return points[:, 2] - tau - surface.height(torch.from_numpy(xy)).numpy()

    if not len(points):
        return np.zeros((0, 2))
    lo = np.zeros(len(points))
    hi = np.full(len(points), np.nan)
    limit = points[:, 2].max() + 50.0
    tau = 0.0
    while np.isnan(hi).any() and tau < limit:  # march to the first drop where the ray is at or below the ground
        tau += dz
        t = np.full(len(points), tau)
        below = np.isnan(hi) & (gap(t) <= 0)
        hi[below] = tau
        lo[np.isnan(hi)] = tau
    hi[np.isnan(hi)] = limit
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        above = gap(mid) > 0
        lo, hi = np.where(above, mid, lo), np.where(above, hi, mid)
    return points[:, :2] + hi[:, None] * step


def apply_fog(img: torch.Tensor, distance: torch.Tensor, density: float, colour: torch.Tensor) -> torch.Tensor:
    """Blend ``img`` ``(C, 3, h, w)`` towards ``colour`` ``(3,)`` by ``1 - exp(-density distance)`` (in place).

    ``distance`` ``(C, h, w)`` is the metric distance of the surface each pixel sees (``inf``:
    sky, which becomes the fog colour for any density > 0).

    Example:
        >>> img = torch.ones(1, 3, 1, 2)
        >>> apply_fog(img, torch.tensor([[[0.0, 100.0]]]), 0.01, torch.zeros(3))[0, 0].tolist()
        [[1.0, 0.3678794503211975]]
    """
    if density <= 0:
        return img
    keep = torch.exp(distance * -float(density))[:, None]
    return img.mul_(keep).add_((1.0 - keep) * colour.to(img.dtype)[:, None, None])

