"""Ray casting the objects of a :class:`~geomap.sim.Scene` into camera images.

Vehicle boxes (slab test per pixel inside the box's projected window, shaded, with a contact
shadow on the road), poles (vertical cylinders), building facades (vertical walls with rows of
windows), trees and bushes (trunks and spheres), each with a depth test against what the
pixel already shows and shaded by the scene's sun.

>>> from geomap.data import MapElement, MapFrame
>>> from geomap.sim import Appearance, make_scene, render_views
>>> from geomap.bev import CameraRig
>>> f = MapFrame(gt=[MapElement(2, [[6.0, -30.0], [6.0, 30.0]]), MapElement(2, [[-6.0, -30.0], [-6.0, 30.0]])])
>>> out = render_views(make_scene(f, appearance=Appearance(facades=True, poles=15)), CameraRig.nuscenes((32, 56)))
>>> len(out["facades"]) > 0, out["poles"].shape[1]
(True, 3)
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..bev.lift import pixel_rays
from ._common import box_window, ground_at
from .light import POLE_RADIUS
from .placement import crown_height

__all__ = ["draw_vehicles", "draw_objects", "box_corners"]


def box_corners(box, margin: float = 0.0) -> np.ndarray:
    """The 8 corners ``(8, 3)`` of a box ``(x, y, yaw, length, width, height)`` standing on
    ``z = 0``, grown by ``margin`` metres sideways (footprint corners, bottom then top).

    Example:
        >>> box_corners((0.0, 0.0, 0.0, 4.0, 2.0, 1.5))[:2].tolist()
        [[-1.0, -2.0, 0.0], [-1.0, -2.0, 1.5]]
    """
    x, y, yaw, length, width, height = box
    c, s = math.cos(yaw), math.sin(yaw)
    # local axes: u = width axis (right of the length axis), v = length axis
    ax_v = np.array([-s, c])
    ax_u = np.array([c, s])
    hw, hl = width / 2 + margin, length / 2 + margin
    corners = []
    for su in (-1, 1):
        for sv in (-1, 1):
            p = np.array([x, y]) + su * hw * ax_u + sv * hl * ax_v
            for z in (0.0, height):
                corners.append((p[0], p[1], z))
    return np.array(corners)


def _box_colour(paint, rot, sun, d, o, tnear, face, height):
    """Shaded box colour ``(3, ...)``: Lambert with the sun, a glass band in the upper part and
    a dark wheels band (local ray directions ``d``, origin ``o``, entry depth and face)."""
    sign = torch.sign(torch.gather(-d, -1, face[..., None]))[..., 0]
    normal_local = torch.nn.functional.one_hot(face, 3).to(d.dtype) * sign[..., None]
    normal = normal_local @ rot.T
    lam = 0.45 + 0.55 * (normal @ sun).clamp(min=0)
    zloc = o[2] + tnear * d[..., 2] + o.new_tensor(height / 2)  # height above the road
    colour = paint[:, None, None] * lam[None]
    glass = (zloc > 0.55 * height) & (zloc < 0.9 * height) & (face != 2)
    colour = torch.where(glass[None], 0.12 * lam[None] + 0.05, colour)
    return torch.where((zloc < 0.3)[None] & (face != 2)[None], 0.06 * lam[None], colour)


class _Box:
    """One vehicle box in the rig's dtype: rotation (columns u = width, v = length, z), half
    sizes, centre standing on the relief, paint colour and margin corners."""

    def __init__(self, box, paint, surface, dt, dev):
        x, y, yaw, length, width, height = box
        self.height = height
        self.paint = torch.tensor(paint, dtype=dt, device=dev)
        cy, sy = math.cos(yaw), math.sin(yaw)
        self.rot = torch.tensor([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]], dtype=dt, device=dev)
        self.half = torch.tensor([width / 2, length / 2, height / 2], dtype=dt, device=dev)
        base = float(surface.height(torch.tensor([x, y], dtype=torch.float64)))  # stands on the relief
        self.centre = torch.tensor([x, y, height / 2 + base], dtype=dt, device=dev)
        self.corners = torch.tensor(box_corners(box, margin=0.4), dtype=dt, device=dev)
        self.corners[:, 2] += base


def _draw_box(img, depth, occ, ci, win, box, ray, centre_cam, road, gxy, sun):
    """Ray-cast one box in camera ``ci`` inside its window: contact shadow on the visible road
    around the footprint, then the shaded box where it is nearer than ``depth``."""
    v0, v1, u0, u1 = win
    rot, half, centre = box.rot, box.half, box.centre
    d = ray @ rot  # local directions (rot^T d)
    o = (centre_cam - centre) @ rot
    dsafe = torch.where(d.abs() > 1e-12, d, torch.full_like(d, 1e-12))
    t1 = (-half - o) / dsafe
    t2 = (half - o) / dsafe
    tmin, tmax = torch.minimum(t1, t2), torch.maximum(t1, t2)
    tnear, face = tmin.max(dim=-1)
    tfar = tmax.min(dim=-1).values
    hit = (tnear < tfar) & (tnear > 1e-3)
    gl = (gxy - centre[:2]) @ rot[:2, :2]
    dist = torch.maximum(gl[..., 0].abs() - half[0], gl[..., 1].abs() - half[1])
    shadow = (dist / 0.4).clamp_(0, 1).mul_(0.6).add_(0.4)  # 0.4 inside, 1 from 0.4 m out
    img[ci, :, v0:v1, u0:u1] *= torch.where(road, shadow, 1.0)
    front = hit & (tnear < depth[ci, v0:v1, u0:u1])
    if not bool(front.any()):
        return
    colour = _box_colour(box.paint, rot, sun, d, o, tnear, face, box.height)
    region = img[ci, :, v0:v1, u0:u1]
    img[ci, :, v0:v1, u0:u1] = torch.where(front[None], colour, region)
    depth[ci, v0:v1, u0:u1] = torch.where(front, tnear, depth[ci, v0:v1, u0:u1])
    occ[ci, v0:v1, u0:u1] |= front


def draw_vehicles(img, scene, rig, rays, t_ground, xy):
    """Draw the scene's vehicle boxes into the views ``img`` ``(C, 3, h, w)`` (in place).

    Args:
        img: the views so far (ground and sky).
        scene: the :class:`~geomap.sim.Scene` (its ``vehicles``, ``vehicle_paint``,
            ``vehicle_sun`` and ``surface``).
        rig: the cameras; rays: ``(C, h, w, 3)`` their pixel rays.
        t_ground: ``(C, h, w)`` camera depth of the ground (``inf``: none).
        xy: ``(C, h, w, 2)`` where the rays meet the ground.

    Returns:
        The ``(C, h, w)`` bool vehicle mask and the camera depth ``(C, h, w)`` of what is seen.

    Example:
        >>> from geomap.bev import CameraRig, ground_hits
        >>> from geomap.data import MapFrame
        >>> from geomap.sim import make_scene
        >>> rig, s = CameraRig.nuscenes((16, 28)), make_scene(MapFrame(), num_occluders=3, seed=1)
        >>> rays = pixel_rays(rig)
        >>> t, xy = ground_hits(rig, 0.0, rays)
        >>> img = torch.zeros(6, 3, 16, 28)
        >>> occ, depth = draw_vehicles(img, s, rig, rays, t, xy)
        >>> bool(occ.any()), bool((depth[occ] < t[occ]).all())  # boxes stand in front of the road
        (True, True)
    """
    c_n, _, h, w = img.shape
    dt, dev = img.dtype, img.device
    occ = torch.zeros(c_n, h, w, dtype=torch.bool, device=dev)
    depth = t_ground.clone()
    if not len(scene.vehicles):
        return occ, depth
    road = torch.isfinite(t_ground)  # pixels whose ray meets the road plane
    centres, e = rig.centres, rig.ego_to_cam
    sun = np.asarray(scene.vehicle_sun, np.float64)
    sun = torch.tensor(sun / np.linalg.norm(sun), dtype=dt, device=dev)
    for raw, paint in zip(scene.vehicles.tolist(), scene.vehicle_paint):
        box = _Box(raw, paint, scene.surface, dt, dev)
        uv, _ = rig.project(box.corners)
        cdepth = box.corners @ e[:, 2, :3].T + e[:, 2, 3]  # (8, C)
        for ci in range(c_n):
            win = box_window(uv[ci], cdepth[:, ci], h, w)
            if win is None:
                continue
            v0, v1, u0, u1 = win
            _draw_box(img, depth, occ, ci, win, box, rays[ci, v0:v1, u0:u1], centres[ci],
                      road[ci, v0:v1, u0:u1], xy[ci, v0:v1, u0:u1], sun)
    return occ, depth


def _lambert(normal, sun):
    return 0.45 + 0.55 * (normal @ sun).clamp(min=0)  # AMBIENT + (1 - AMBIENT) cos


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


def _prims(scene, sun, dt, dev):
    """The primitives: ``(corners (8, 3), hit(o, d) -> (t, ok, colour (3, ...)))``."""
    def T(v):
        return torch.as_tensor(np.asarray(v, np.float64), dtype=dt, device=dev)

    def base(x, y):
        return ground_at(scene.surface, x, y)

    def box(x0, y0, x1, y1, z0, z1):
        return T([(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)])

    sun_t = T(sun)
    out = []
    for x, y, height in scene.poles:
        z0 = base(x, y)
        out.append((box(x - 0.2, y - 0.2, x + 0.2, y + 0.2, z0, z0 + height),
                    lambda o, d, x=x, y=y, z0=z0, hh=height: _shaded(_cylinder(o, d, x, y, POLE_RADIUS, z0, z0 + hh),
                                                                     T([0.55, 0.56, 0.58]), sun_t)))
    for x0, y0, x1, y1, height, grey, hue in scene.facades:
        z0 = min(base(x0, y0), base(x1, y1)) - 0.3
        colour = T(np.clip(grey * (1 + 0.3 * (hue - 0.5) * np.array([1.0, 0.1, -1.0])), 0, 1))
        out.append((box(min(x0, x1) - 0.1, min(y0, y1) - 0.1, max(x0, x1) + 0.1, max(y0, y1) + 0.1, z0,
                        z0 + height), lambda o, d, a=T([x0, y0]), b=T([x1, y1]), z0=z0, hh=height, c=colour:
                    _facade(_wall(o, d, a, b, z0, z0 + hh), c, sun_t)))
    for x, y, trunk, radius, green in scene.vegetation:
        z0 = base(x, y)
        if trunk > 0:
            out.append((box(x - 0.3, y - 0.3, x + 0.3, y + 0.3, z0, z0 + trunk),
                        lambda o, d, x=x, y=y, z0=z0, hh=trunk: _shaded(_cylinder(o, d, x, y, 0.15, z0, z0 + hh),
                                                                        T([0.33, 0.24, 0.15]), sun_t)))
        c = T([x, y, z0 + crown_height(trunk, radius)])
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


def draw_objects(img, depth, occ, scene, rig):
    """Ray-cast the scene's poles, facades and vegetation into every camera (in place), lit by
    ``scene.sun``; the nearest surface wins (``depth`` and the mask ``occ`` are updated).

    Args:
        img: ``(C, 3, h, w)`` views; depth: ``(C, h, w)`` camera depth of what each pixel shows;
            occ: ``(C, h, w)`` bool object mask.
        scene: the :class:`~geomap.sim.Scene`.
        rig: the cameras.

    Example:
        >>> from geomap.bev import CameraRig
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.sim import Appearance, make_scene
        >>> rig = CameraRig.nuscenes((16, 28))
        >>> s = make_scene(MapFrame(gt=[MapElement(2, [[4.0, -30.0], [4.0, 30.0]])]), appearance=Appearance(poles=5.0))
        >>> img, occ = torch.zeros(6, 3, 16, 28), torch.zeros(6, 16, 28, dtype=torch.bool)
        >>> depth = torch.full((6, 16, 28), float("inf"))
        >>> draw_objects(img, depth, occ, s, rig)
        >>> bool(occ.any()), bool(torch.isfinite(depth[occ]).all())
        (True, True)
    """
    prims = _prims(scene, scene.sun, img.dtype, img.device)
    if not prims:
        return
    rays = pixel_rays(rig)
    c_n, _, h, w = img.shape
    e = rig.ego_to_cam
    for corners, hit in prims:
        uv, _ = rig.project(corners)
        cdepth = corners @ e[:, 2, :3].T + e[:, 2, 3]
        for ci in range(c_n):
            win = box_window(uv[ci], cdepth[:, ci], h, w)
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

