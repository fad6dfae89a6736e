"""Drawing the roadside world and the weather into the synthetic camera views.

:func:`draw_world` adds what an :class:`~geomap.bev.scene.Appearance` asks for to the images
of :func:`~geomap.bev.views.render_views`, before their camera photometry: poles (vertical
cylinders), building facades (vertical walls with rows of windows), trees and bushes (trunks
and spheres), all ray-cast per camera with a depth test against the road and the vehicle boxes
and shaded by the sample's sun; then a wet road, the sample's brightness and fog. Each step is
skipped when its strength is 0, so the plain views are unchanged bit for bit.

>>> from geomap.data import MapElement, MapFrame
>>> from geomap.render.canvas import Canvas
>>> from geomap.bev import CameraRig, render_views
>>> from geomap.bev.scene import Appearance
>>> f = MapFrame(gt=[MapElement(2, [[6.0, -30.0], [6.0, 30.0]]), MapElement(2, [[-6.0, -30.0], [-6.0, 30.0]])])
>>> out = render_views(f, CameraRig.nuscenes((32, 56)), Canvas(), appearance=Appearance(facades=True, poles=15))
>>> len(out["facades"]) > 0, out["poles"].shape[1]
(True, 3)
"""
from __future__ import annotations

import math

import numpy as np
import torch

from .scene import Appearance, place_facades, place_vegetation, scene_poles

__all__ = ["draw_world", "sample_light", "vary_texture", "apply_fog"]

_LIGHT_SEED = 86028121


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
    rng = np.random.default_rng(int(seed) + _LIGHT_SEED)
    az, el = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(10.0, 70.0))
    sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return sun, float(max(0.2, 1.0 + strength * rng.uniform(-0.45, 0.3)))


def vary_texture(tex: torch.Tensor, seed: int, strength: float) -> torch.Tensor:
    """A ground texture ``(3, H, W)`` with a per-sample tint and large stains (``strength`` 0: itself).

    Example:
        >>> t = torch.full((3, 16, 8), 0.5)
        >>> bool(torch.equal(vary_texture(t, 0, 0.0), t)), bool((vary_texture(t, 0, 1.0) - t).abs().max() > 0.01)
        (True, True)
    """
    if strength <= 0:
        return tex
    from .views import _smooth_noise

    rng = np.random.default_rng(int(seed) + _LIGHT_SEED + 1)
    _, h, w = tex.shape
    stain = _smooth_noise(rng, h, w, max(2.0, h / 6), 0.25 * strength)
    tint = rng.normal(0.0, 0.04 * strength, 3)
    gain = torch.as_tensor(1.0 + stain, dtype=tex.dtype, device=tex.device)[None]
    return (tex * gain + torch.as_tensor(tint, dtype=tex.dtype, device=tex.device)[:, None, None]).clamp_(0, 1)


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


def _lambert(normal, sun):
    return 0.45 + 0.55 * (normal @ sun).clamp(min=0)


def _cylinder(o, d, x, y, r, z0, z1):
    """First hit of rays ``o + t d`` with a vertical cylinder's side: ``t`` and normals."""
    ox, oy = o[0] - x, o[1] - y
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = d[..., 0] * ox + d[..., 1] * oy
    disc = b * b - a * (ox * ox + oy * oy - r * r)
    t = (-b - disc.clamp(min=0).sqrt()) / a.clamp(min=1e-12)
    z = o[2] + t * d[..., 2]
    ok = (disc >= 0) & (a > 1e-12) & (t > 1e-3) & (z >= z0) & (z <= z1)
    n = torch.stack([(ox + t * d[..., 0]) / r, (oy + t * d[..., 1]) / r, torch.zeros_like(t)], -1)
    return t, ok, n


def _sphere(o, d, centre, r):
    oc = o - centre
    a = (d * d).sum(-1)
    b = d @ oc
    disc = b * b - a * (float(oc @ oc) - r * r)
    t = (-b - disc.clamp(min=0).sqrt()) / a
    ok = (disc >= 0) & (t > 1e-3)
    n = (o + t[..., None] * d - centre) / r
    return t, ok, n


def _wall(o, d, a, b, z0, z1):
    """Hits with a vertical rectangle over the base segment ``a -> b`` (xy): t, ok, normal, s, z."""
    length = float(torch.linalg.norm(b - a))
    u = (b - a) / length
    n = torch.stack([-u[1], u[0]])
    denom = d[..., :2] @ n
    t = ((a - o[:2]) @ n) / torch.where(denom.abs() > 1e-12, denom, torch.full_like(denom, 1e-12))
    p = o + t[..., None] * d
    s = (p[..., :2] - a) @ u
    z = p[..., 2]
    ok = (t > 1e-3) & (s >= 0) & (s <= length) & (z >= z0) & (z <= z1)
    normal = torch.cat([n, n.new_zeros(1)]) * -torch.sign(denom)[..., None]
    return t, ok, normal, s, z - z0


def _prims(scene, surface, sun, dt, dev):
    """The primitives: ``(corners (8, 3), hit(o, d) -> (t, ok, colour (3, ...)))``."""
    def T(v):
        return torch.as_tensor(np.asarray(v, np.float64), dtype=dt, device=dev)

    def base(x, y):
        return float(surface.height(torch.tensor([x, y], dtype=torch.float64)))

    def box(x0, y0, x1, y1, z0, z1):
        return T([(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)])

    sun_t = T(sun)
    out = []
    for x, y, height in scene["poles"]:
        z0 = base(x, y)
        out.append((box(x - 0.2, y - 0.2, x + 0.2, y + 0.2, z0, z0 + height),
                    lambda o, d, x=x, y=y, z0=z0, hh=height: _shaded(_cylinder(o, d, x, y, 0.12, z0, z0 + hh),
                                                                     T([0.55, 0.56, 0.58]), sun_t)))
    for x0, y0, x1, y1, height, grey, hue in scene["facades"]:
        z0 = min(base(x0, y0), base(x1, y1)) - 0.3
        colour = T(np.clip(grey * (1 + 0.3 * (hue - 0.5) * np.array([1.0, 0.1, -1.0])), 0, 1))
        out.append((box(min(x0, x1) - 0.1, min(y0, y1) - 0.1, max(x0, x1) + 0.1, max(y0, y1) + 0.1, z0,
                        z0 + height), lambda o, d, a=T([x0, y0]), b=T([x1, y1]), z0=z0, hh=height, c=colour:
                    _facade(_wall(o, d, a, b, z0, z0 + hh), c, sun_t)))
    for x, y, trunk, radius, green in scene["vegetation"]:
        z0 = base(x, y)
        if trunk > 0:
            out.append((box(x - 0.3, y - 0.3, x + 0.3, y + 0.3, z0, z0 + trunk),
                        lambda o, d, x=x, y=y, z0=z0, hh=trunk: _shaded(_cylinder(o, d, x, y, 0.15, z0, z0 + hh),
                                                                        T([0.33, 0.24, 0.15]), sun_t)))
        c = T([x, y, z0 + trunk + radius * (0.8 if trunk > 0 else 0.6)])
        leaf = T([0.12 + 0.12 * green, 0.3 + 0.25 * green, 0.08 + 0.1 * green])
        out.append((box(x - radius, y - radius, x + radius, y + radius, float(c[2]) - radius, float(c[2]) + radius),
                    lambda o, d, c=c, r=radius, leaf=leaf: _foliage(_sphere(o, d, c, r), leaf, sun_t)))
    return out


def _shaded(hit, colour, sun):
    t, ok, n = hit
    return t, ok, colour[:, None, None] * _lambert(n, sun)[None]


def _foliage(hit, colour, sun):
    t, ok, n = hit
    dapple = 0.8 + 0.2 * torch.sin(23.0 * n[..., 0]) * torch.sin(19.0 * n[..., 1] + 7.0 * n[..., 2])
    return t, ok, colour[:, None, None] * (_lambert(n, sun) * dapple)[None]


def _facade(hit, colour, sun):
    """Wall colour with windows: 3.2 m floors from 1 m up, 2.6 m bays (dark glass)."""
    t, ok, n, s, z = hit
    fz, fs = torch.remainder(z - 1.0, 3.2) / 3.2, torch.remainder(s, 2.6) / 2.6
    window = (z > 1.0) & (fz > 0.3) & (fz < 0.8) & (fs > 0.25) & (fs < 0.75)
    lam = _lambert(n, sun)[None]
    glass = colour.new_tensor([0.12, 0.15, 0.2])[:, None, None]
    return t, ok, torch.where(window[None], glass * (0.6 + 0.4 * lam), colour[:, None, None] * lam)


def _cast(img, depth, occ, rig, prims):
    """Ray-cast the primitives into every camera (in place), nearest surface wins."""
    from .lift import pixel_rays
    from .views import _box_window

    rays = pixel_rays(rig)
    c_n, _, h, w = img.shape
    e = rig.ego_to_cam
    for corners, hit in prims:
        uv, _ = rig.project(corners)
        cdepth = corners @ e[:, 2, :3].T + e[:, 2, 3]
        for ci in range(c_n):
            win = _box_window(uv[ci], cdepth[:, ci], h, w)
            if win is None:
                continue
            v0, v1, u0, u1 = win
            t, ok, colour = hit(rig.centres[ci], rays[ci, v0:v1, u0:u1])
            front = ok & (t < depth[ci, v0:v1, u0:u1])
            if not bool(front.any()):
                continue
            img[ci, :, v0:v1, u0:u1] = torch.where(front[None], colour.to(img.dtype), img[ci, :, v0:v1, u0:u1])
            depth[ci, v0:v1, u0:u1] = torch.where(front, t, depth[ci, v0:v1, u0:u1])
            occ[ci, v0:v1, u0:u1] |= front


def _wet(img, rays, road, sun, wet, sky):
    """Wet road on the ``road`` pixels: darker (40 % of the dry albedo when fully wet), a
    Schlick-Fresnel reflection of the sky (water's 2 % at normal incidence) and a sun glint."""
    d = rays / torch.linalg.norm(rays, dim=-1, keepdim=True)
    cos = (-d[..., 2]).clamp(0, 1)
    fresnel = 0.02 + 0.98 * (1.0 - cos) ** 5
    refl = torch.stack([d[..., 0], d[..., 1], -d[..., 2]], -1)
    glint = (refl @ sun).clamp(min=0) ** 60
    wet_img = img * (1.0 - 0.6 * wet) + wet * (0.8 * fresnel[:, None] * sky[:, None, None] + 0.9 * glint[:, None])
    img.copy_(torch.where(road[:, None], wet_img, img))


def draw_world(img, depth, occ, frame, rig, surface, rays, horizon, appearance: Appearance, *, classes,
               seed: int) -> dict:
    """Add the :class:`Appearance`'s world and weather to the views (in place).

    Args:
        img: ``(C, 3, h, w)`` views (road, sky, vehicle boxes), modified in place.
        depth: ``(C, h, w)`` camera depth of what each pixel shows (``inf``: sky), updated.
        occ: ``(C, h, w)`` bool occluder mask, updated with the new objects.
        frame, rig, surface, rays: the sample (its map, cameras, relief and pixel rays).
        horizon: ``(3,)`` horizon colour of the sample's sky (wet reflections, fog colour).
        appearance: what to add.
        classes: the class table of the frame.
        seed: the sample seed.

    Returns:
        dict with ``poles`` ``(N, 3)``, ``facades`` ``(K, 7)``, ``vegetation`` ``(V, 5)``
        (:mod:`geomap.bev.scene`'s placements) and ``sun`` ``(3,)``.
    """
    sun, bright = sample_light(seed, appearance.lighting)
    scene = {"poles": scene_poles(frame, classes=classes, seed=seed, spacing=appearance.poles)
             if appearance.poles > 0 else np.zeros((0, 3)),
             "facades": place_facades(frame, classes=classes, seed=seed) if appearance.facades else np.zeros((0, 7)),
             "vegetation": place_vegetation(frame, classes=classes, seed=seed, density=appearance.vegetation)}
    dt, dev = img.dtype, img.device
    sun_t = torch.as_tensor(sun, dtype=dt, device=dev)
    road = torch.isfinite(depth) & ~occ
    prims = _prims(scene, surface, sun, dt, dev)
    if prims:
        _cast(img, depth, occ, rig, prims)
    if appearance.wet > 0:
        _wet(img, rays, road & ~occ, sun_t, appearance.wet, horizon)
    if bright != 1.0:
        img.mul_(bright)
    if appearance.fog > 0:
        fog_colour = (0.6 * horizon + 0.4 * 0.78) * min(bright, 1.0)
        apply_fog(img, depth * torch.linalg.norm(rays, dim=-1), appearance.fog, fog_colour)
    return {**scene, "sun": sun}
