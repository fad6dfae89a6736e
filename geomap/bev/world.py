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

from ..render.canvas import Canvas
from .relief import RaisedGround
from .scene import SIDEWALK_HEIGHT, Appearance, crown_height, place_facades, place_sidewalks, place_vegetation, scene_poles

__all__ = ["draw_world", "prepare_ground", "world_scene", "sample_light", "vary_texture", "apply_fog",
           "sidewalk_labels", "pave_sidewalks", "shadow_polygons", "cast_shadows"]

_LIGHT_SEED = 86028121
_AMBIENT = 0.45  # the share of an object's light that is not direct sun (its Lambert floor)
_POLE_RADIUS = 0.12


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


def sidewalk_labels(polygons: list, canvas: Canvas) -> np.ndarray:
    """Rasterise sidewalk pieces: ``(H, W)`` int32, ``k + 1`` at the pixel centres inside piece
    ``k`` (the last piece wins where they overlap), 0 elsewhere; no anti-aliasing.

    Args:
        polygons: convex ``(P, 2)`` pieces in metres (:func:`~geomap.bev.scene.place_sidewalks`).
        canvas: the BEV raster.

    Example:
        >>> sq = np.array([[0.0, 0.0], [15.0, 0.0], [15.0, 30.0], [0.0, 30.0]])
        >>> sidewalk_labels([sq], Canvas(height=4, width=4)).tolist()  # 7.5 m pixels
        [[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 1], [0, 0, 1, 1]]
    """
    from .views import _SHIFT, _cv_pts

    import cv2

    labels = np.zeros(canvas.size, np.int32)
    for k, poly in enumerate(polygons):
        poly = np.asarray(poly, np.float64)
        if poly.ndim != 2 or poly.shape[1] != 2 or len(poly) < 3:
            raise ValueError(f"polygons[{k}]: expected a (P >= 3, 2) array, got shape {poly.shape}")
        cv2.fillConvexPoly(labels, _cv_pts(canvas, poly), k + 1, cv2.LINE_8, _SHIFT)
    return labels


def _piece_frames(polygons):
    """Per piece an origin on the boundary, the boundary direction and whether it is a corner fan."""
    origin = np.array([p[0] for p in polygons], np.float64).reshape(-1, 2)
    edge = np.array([p[1] - p[0] for p in polygons], np.float64).reshape(-1, 2)
    edge /= np.maximum(np.linalg.norm(edge, axis=1, keepdims=True), 1e-12)
    fan = np.array([len(p) == 3 for p in polygons], bool)
    edge[fan] = np.stack([edge[fan, 1], -edge[fan, 0]], 1)  # a fan's first edge is a normal
    return origin, edge, fan


def pave_sidewalks(tex: torch.Tensor, polygons: list, canvas: Canvas, seed: int, labels=None) -> torch.Tensor:
    """Concrete paving on the sidewalks of a BEV texture ``(3, H, W)`` (a new tensor).

    Square slabs (0.9 to 1.6 m, along the boundary) of a light concrete grey, each slab's tone
    varied, with dark joints; the first 0.2 m from the boundary keep the painted curb stone.

    Args:
        tex: the ground texture on ``canvas``.
        polygons: the sidewalk pieces (:func:`~geomap.bev.scene.place_sidewalks`).
        canvas: the texture's canvas.
        seed: the sample seed (colour, slab size).
        labels: :func:`sidewalk_labels` of the pieces when already computed.

    Example:
        >>> sq = np.array([[5.0, -30.0], [5.0, 30.0], [9.0, 30.0], [9.0, -30.0]])
        >>> t = pave_sidewalks(torch.full((3, 64, 32), 0.3), [sq], Canvas(height=64, width=32), 0)
        >>> bool(t[:, :, 22].mean() > 0.4), bool((t[:, :, :20] == 0.3).all())  # x = 7.0 m paved
        (True, True)
    """
    labels = sidewalk_labels(polygons, canvas) if labels is None else labels
    inside = labels > 0
    if not inside.any():
        return tex
    rng = np.random.default_rng(int(seed) + _LIGHT_SEED + 2)
    base = np.clip(rng.uniform(0.52, 0.68) + rng.normal(0.0, 0.015, 3), 0, 1)
    slab = rng.uniform(0.9, 1.6)
    origin, along, fan = _piece_frames(polygons)
    k = labels[inside] - 1
    rel = canvas.pixel_centres(torch.float64).numpy()[inside] - origin[k]
    s = (rel * along[k]).sum(1)
    r = rel[:, 1] * along[k, 0] - rel[:, 0] * along[k, 1]
    gi, gj = np.floor(s / slab), np.floor(r / slab)
    tone = 1.0 + 0.08 * (np.modf(np.abs(np.sin(gi * 12.9898 + gj * 78.233 + seed % 1000) * 43758.5453))[0] - 0.5)
    fs, fr = s / slab - gi, r / slab - gj
    joint = np.minimum(np.minimum(fs, 1 - fs), np.minimum(fr, 1 - fr)) * slab
    mpp = float(np.mean(canvas.metres_per_pixel))
    shade = tone * (1.0 - 0.35 * min(1.0, 0.15 / mpp) * np.clip(1.0 - joint / mpp, 0.0, 1.0))  # ~5 cm joints
    curb = np.where(fan[k], np.hypot(rel[:, 0], rel[:, 1]), np.abs(r)) < 0.2
    out = tex.clone()
    rows, cols = np.nonzero(inside)
    keep = ~curb
    paving = torch.as_tensor((base[:, None] * shade[None, keep]), dtype=tex.dtype, device=tex.device)
    out[:, torch.as_tensor(rows[keep]), torch.as_tensor(cols[keep])] = paving.clamp_(0, 1)
    return out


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
        facades: ``(K, 7)`` :func:`~geomap.bev.scene.place_facades` rows (a wall over its base
            segment, ``height`` high).
        boxes: ``(B, 6)`` vehicle boxes ``(x, y, yaw, length, width, height)``.
        poles: ``(N, 3)`` ``(x, y, height)`` (a 0.12 m radius, as a square).
        vegetation: ``(V, 5)`` :func:`~geomap.bev.scene.place_vegetation` rows.
        surface: ``None`` (flat ground at 0) or an object with ``height(xy) -> z`` on torch
            tensors (:class:`~geomap.bev.relief.GroundRelief`, :class:`~geomap.bev.relief.RaisedGround`).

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


def _ground(surface, x, y) -> float:
    """The surface's height at one point ``(x, y)``: where an object there stands."""
    return float(surface.height(torch.tensor([x, y], dtype=torch.float64)))


def _rows(a, width):
    return np.asarray(a if a is not None else np.zeros((0, width)), np.float64).reshape(-1, width)


def _casters(sun, facades, boxes, poles, vegetation, surface):
    """Per object its footprint on the ground ``(F, 2)`` and the points that bound its shadow
    ``(T, 3)`` (absolute heights; on a flat ground objects stand at 0)."""
    def base(x, y):
        return 0.0 if surface is None else _ground(surface, x, y)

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
        out.append(prism(square(x, y, _POLE_RADIUS), base(x, y) + h))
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


def cast_shadows(tex: torch.Tensor, polygons: list, canvas: Canvas, sun) -> torch.Tensor:
    """Darken a BEV texture ``(3, H, W)`` inside shadow polygons (a new tensor).

    Shaded like the objects (:func:`draw_world`): the lit ground gets ``0.45 + 0.55 sun_z`` of
    the light, the shadow only the ambient 0.45, so a shadowed texel keeps
    ``0.45 / (0.45 + 0.55 sun_z)`` of its colour (anti-aliased edges, overlaps darken once).

    Args:
        tex: the ground texture on ``canvas``.
        polygons: convex ``(P, 2)`` shadow polygons in metres (:func:`shadow_polygons`).
        canvas: the texture's canvas.
        sun: ``(3,)`` unit direction towards the sun.

    Example:
        >>> sun = np.array([0.0, 0.6, 0.8])
        >>> sq = np.array([[0.0, 0.0], [15.0, 0.0], [15.0, 30.0], [0.0, 30.0]])
        >>> t = cast_shadows(torch.ones(3, 4, 4), [sq], Canvas(height=4, width=4), sun)
        >>> round(float(t[0, 3, 3]), 4), float(t[0, 0, 0]), round(0.45 / (0.45 + 0.55 * 0.8), 4)
        (0.5056, 1.0, 0.5056)
    """
    from .views import _SHIFT, _cv_pts

    import cv2

    if not polygons:
        return tex
    mask = np.zeros(canvas.size, np.uint8)
    for poly in polygons:
        cv2.fillConvexPoly(mask, _cv_pts(canvas, poly), 255, cv2.LINE_AA, _SHIFT)
    keep = _AMBIENT / (_AMBIENT + (1.0 - _AMBIENT) * float(sun[2]))
    dark = torch.as_tensor(mask.astype(np.float32) / 255.0, dtype=tex.dtype, device=tex.device)
    return tex * (1.0 - (1.0 - keep) * dark)


def world_scene(frame, appearance: Appearance, *, classes, seed: int) -> dict:
    """The placements of an :class:`Appearance`: ``poles`` ``(N, 3)``, ``facades`` ``(K, 7)``,
    ``vegetation`` ``(V, 5)`` and ``sidewalks`` (a list of pieces; with the facades only).

    Example:
        >>> from geomap.data import MapFrame
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> sorted(world_scene(MapFrame(), Appearance(), classes=DEFAULT_CLASSES, seed=0))
        ['facades', 'poles', 'sidewalks', 'vegetation']
    """
    return {"poles": scene_poles(frame, classes=classes, seed=seed, spacing=appearance.poles)
            if appearance.poles > 0 else np.zeros((0, 3)),
            "facades": place_facades(frame, classes=classes, seed=seed) if appearance.facades else np.zeros((0, 7)),
            "vegetation": place_vegetation(frame, classes=classes, seed=seed, density=appearance.vegetation),
            "sidewalks": place_sidewalks(frame, classes=classes, seed=seed) if appearance.facades else []}


def prepare_ground(tex, surface, frame, canvas, boxes, appearance: Appearance, *, classes, seed: int):
    """The ground of an :class:`Appearance` before it is rendered.

    Paves and raises the sidewalks (by :data:`~geomap.bev.scene.SIDEWALK_HEIGHT`) when
    ``appearance.facades``, varies the texture, and with ``appearance.lighting > 0`` darkens the
    ground shadows of the facades, vehicle boxes and poles under the sample's sun.

    Args:
        tex: ``(3, H, W)`` painted ground on ``canvas``.
        surface: the :class:`~geomap.bev.relief.GroundRelief` of the sample.
        frame, canvas: the sample's map and BEV canvas.
        boxes: ``(B, 6)`` vehicle boxes.
        appearance, classes, seed: as :func:`draw_world`.

    Returns:
        ``(tex, surface, scene)``: the texture, the surface (a
        :class:`~geomap.bev.relief.RaisedGround` over ``surface`` when there are sidewalks) and
        :func:`world_scene` with ``shadows`` (polygons) added.

    Example:
        >>> from geomap.bev.relief import GroundRelief
        >>> from geomap.data import MapFrame
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> t = torch.rand(3, 8, 4)
        >>> t2, s, sc = prepare_ground(t, GroundRelief(), MapFrame(), Canvas(height=8, width=4), np.zeros((0, 6)),
        ...                            Appearance(), classes=DEFAULT_CLASSES, seed=0)
        >>> bool(torch.equal(t2, t)), type(s).__name__, sc["shadows"]
        (True, 'GroundRelief', [])
    """
    scene = world_scene(frame, appearance, classes=classes, seed=seed)
    if scene["sidewalks"]:
        labels = sidewalk_labels(scene["sidewalks"], canvas)
        tex = pave_sidewalks(tex, scene["sidewalks"], canvas, seed, labels=labels)
        raised = torch.as_tensor((labels > 0) * SIDEWALK_HEIGHT, dtype=tex.dtype, device=tex.device)
        surface = RaisedGround(surface, raised, canvas)
    tex = vary_texture(tex, seed, appearance.texture)
    scene["shadows"] = []
    if appearance.lighting > 0:
        sun = sample_light(seed, appearance.lighting)[0]
        scene["shadows"] = shadow_polygons(sun, scene["facades"], np.asarray(boxes, np.float64), scene["poles"],
                                           vegetation=scene["vegetation"], surface=surface)
        tex = cast_shadows(tex, scene["shadows"], canvas, sun)
    return tex, surface, scene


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
        return _ground(surface, x, y)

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


def draw_world(img, depth, occ, scene, rig, surface, rays, horizon, appearance: Appearance, *, seed: int) -> dict:
    """Add the :class:`Appearance`'s world and weather to the views (in place).

    Args:
        img: ``(C, 3, h, w)`` views (road, sky, vehicle boxes), modified in place.
        depth: ``(C, h, w)`` camera depth of what each pixel shows (``inf``: sky), updated.
        occ: ``(C, h, w)`` bool occluder mask, updated with the new objects.
        scene: the sample's placements (:func:`world_scene`, as :func:`prepare_ground` returns it).
        rig, surface, rays: the sample's cameras, ground surface and pixel rays.
        horizon: ``(3,)`` horizon colour of the sample's sky (wet reflections, fog colour).
        appearance: what to add.
        seed: the sample seed.

    Returns:
        ``scene`` with ``sun`` ``(3,)`` added.
    """
    sun, bright = sample_light(seed, appearance.lighting)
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
