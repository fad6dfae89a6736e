"""The synthetic cameras: a :class:`~geomap.sim.Scene` seen by a camera rig.

:func:`render_views` renders the scene's painted ground into every camera (a plane warp with
:func:`~geomap.bev.lift.render_ground`, or draped on the relief and the raised sidewalks with
:func:`~geomap.sim.relief.render_relief_ground`) and makes the images harder than a plain warp:
sky above the horizon, road beyond the canvas fading into haze, the scene's vehicle boxes
(ray-cast per camera, shaded, with a contact shadow), its poles, facades and vegetation, a wet
road, the sample's brightness and fog, then per-camera exposure and colour cast, vignetting and
Gaussian sensor noise. Lifting these images back is therefore not trivially perfect: occluders
hide the road and the photometric changes differ between overlapping cameras.

>>> from geomap.data import MapElement, MapFrame
>>> from geomap.bev import CameraRig
>>> frame = MapFrame(gt=[MapElement(0, [[-1.75, -30], [-1.75, 30]]), MapElement(2, [[5, -30], [5, 30]])])
>>> out = render_views(make_scene(frame, seed=1), CameraRig.nuscenes((64, 112)))
>>> out["images"].shape, float(out["images"].min()) >= 0, float(out["images"].max()) <= 1
(torch.Size([6, 3, 64, 112]), True, True)
"""
from __future__ import annotations

import numpy as np
import torch

from ..bev.lift import _render_ground, ground_hits, pixel_rays
from ..bev.rig import CameraRig
from .light import apply_fog
from .raycast import draw_objects, draw_vehicles
from .relief import render_relief_ground
from .scene import Scene, make_scene

__all__ = ["render_views"]


def _ground_views(tex, rig, canvas, surface, march):
    """The textured ground in every camera: ``(C, 3, h, w)`` image, ``(C, h, w)`` on-canvas,
    ``(C, h, w, 3)`` rays, ``(C, h, w)`` ground depth and ``(C, h, w, 2)`` ground hits."""
    rays = pixel_rays(rig)
    if march:  # a surface that is not the plane z = 0
        ground, on_canvas, t_ground, xy = render_relief_ground(tex, rig, canvas, surface, rays)
    else:
        ground, on_canvas = _render_ground(tex, rig, canvas, 0.0)
        t_ground, xy = ground_hits(rig, 0.0, rays)
    return ground, on_canvas, rays, t_ground, xy


def _sky_and_haze(scene, tex, ground, on_canvas, rays, t_ground):
    """(C, 3, h, w): sky from horizon haze to zenith blue by elevation; the road beyond the
    canvas in mean asphalt; haze towards the horizon colour with the distance (fully at t = inf)."""
    c_n, _, h, w = ground.shape
    dt, dev = ground.dtype, ground.device

    def col(v):
        return torch.tensor(np.asarray(v, dtype=np.float64), dtype=dt, device=dev)[:, None, None]

    horizon, zenith = col(scene.horizon), col(scene.zenith)
    dz = rays[..., 2]
    to_ground = ((dz < 0) | torch.isfinite(t_ground))[:, None]  # rays that meet the road (uphill too)
    sky_t = (dz * torch.rsqrt((rays * rays).sum(-1))).mul_(1 / 0.55).clamp_(0, 1)[:, None]  # (C, 1, h, w)
    far = tex.mean(dim=(1, 2))[:, None, None]
    img = torch.where(on_canvas[:, None], ground, far.expand(c_n, 3, h, w))
    fog = torch.exp(t_ground * (-1.0 / scene.haze))[:, None].neg_().add_(1.0)
    fog = torch.where(to_ground, fog, torch.ones_like(fog))
    img.mul_(1.0 - fog).add_(fog * horizon)
    img.add_(sky_t * (1.0 - to_ground.to(dt)) * (zenith - horizon))
    return img, horizon[:, 0, 0]


def _photometry(img, rng, seed):
    """Per-camera exposure and colour cast, vignetting and luminance sensor noise (in place)."""
    c_n, _, h, w = img.shape
    dt, dev = img.dtype, img.device
    gen = torch.Generator().manual_seed(seed)
    gain = torch.tensor(rng.uniform(0.75, 1.25) * rng.uniform(0.88, 1.12, c_n), dtype=dt, device=dev)
    cast = torch.tensor(rng.normal(1.0, 0.04, (c_n, 3)), dtype=dt, device=dev)
    vs = torch.linspace(-1, 1, h, dtype=dt, device=dev)[:, None]
    us = torch.linspace(-1, 1, w, dtype=dt, device=dev)[None, :]
    vignette = 1.0 - rng.uniform(0.05, 0.3) * (us ** 2 + vs ** 2) / 2
    gc = (gain[:, None] * cast)[:, :, None, None]  # (C, 3, 1, 1)
    img.mul_(gc * vignette)
    # sensor noise: luminance grain shared by the channels (colour comes from the casts)
    sigma = rng.uniform(0.005, 0.03)
    img.add_(torch.randn((c_n, 1, h, w), generator=gen, dtype=dt).to(dev), alpha=sigma)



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



def _weather(img, depth, occ, scene, rig, rays, horizon) -> None:
    """The scene's poles, facades and vegetation, a wet road, the brightness and fog (in place)."""
    appearance = scene.appearance
    dt, dev = img.dtype, img.device
    sun_t = torch.as_tensor(scene.sun, dtype=dt, device=dev)
    road = torch.isfinite(depth) & ~occ
    draw_objects(img, depth, occ, scene, rig)
    if appearance.wet > 0:
        _wet(img, rays, road & ~occ, sun_t, appearance.wet, horizon)
    if scene.brightness != 1.0:
        img.mul_(scene.brightness)
    if appearance.fog > 0:
        fog_colour = (0.6 * horizon + 0.4 * 0.78) * min(scene.brightness, 1.0)
        apply_fog(img, depth * torch.linalg.norm(rays, dim=-1), appearance.fog, fog_colour)


def render_views(scene, rig: CameraRig, canvas=None, *, noise: bool = True, **scene_options) -> dict:
    """The camera images of a synthetic world: painted road, sky, vehicles, roadside objects, weather.

    Args:
        scene: the :class:`~geomap.sim.Scene` (:func:`~geomap.sim.make_scene`); or a
            :class:`~geomap.data.MapFrame`, whose scene is then made for this call from
            ``canvas`` and ``scene_options`` (``classes``, ``seed``, ``occluders``,
            ``num_occluders``, ``relief``, ``appearance``: the arguments of
            :func:`~geomap.sim.make_scene`) in the rig's dtype.
        rig: the ``C`` cameras (their dtype and device are used).
        canvas: with a frame only: the canvas of the painted ground.
        noise: add per-camera exposure, colour cast, vignetting and sensor noise.

    Returns:
        dict with ``images`` ``(C, 3, h, w)`` in ``[0, 1]``; ``bev_texture`` ``(3, H, W)`` (the
        scene's painted ground); ``ground`` ``(C, 3, h, w)`` the plain rendering of it;
        ``ground_mask`` ``(C, 1, h, w)`` bool, pixels showing the canvas ground unoccluded;
        ``occluder_mask`` ``(C, 1, h, w)`` bool; ``occluders`` ``(K, 6)`` the scene's vehicle
        boxes; ``relief`` the ground surface; ``depth`` ``(C, 1, h, w)`` camera depth of the
        surface each pixel shows (``inf``: sky); ``ground_xy`` ``(C, h, w, 2)`` where each
        pixel's ray meets the ground, in metres (0 where it misses; the ground is visible where
        ``ground_mask``). With an appearance that asks for anything also
        ``poles``, ``facades``, ``vegetation``, ``sidewalks``, ``shadows`` and ``sun`` of the
        scene; its objects count in ``occluder_mask``.

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> f = MapFrame(gt=[MapElement(0, [[1.75, -30], [1.75, 30]])])
        >>> out = render_views(make_scene(f, seed=0, num_occluders=2), CameraRig.nuscenes((32, 56)))
        >>> out["occluders"].shape, out["ground_mask"].shape
        (torch.Size([2, 6]), torch.Size([6, 1, 32, 56]))
    """
    if not isinstance(rig, CameraRig):
        raise TypeError(f"rig: expected a CameraRig, got {type(rig).__name__}")
    if not isinstance(scene, Scene):
        scene = make_scene(scene, canvas=canvas, dtype=rig.dtype, device=rig.device, **scene_options)
    elif canvas is not None or scene_options:
        raise TypeError(f"render_views: a Scene takes no scene options, got {sorted(scene_options) or ['canvas']}")
    tex = scene.texture.to(dtype=rig.dtype, device=rig.device)
    ground, on_canvas, rays, t_ground, xy = _ground_views(tex, rig, scene.canvas, scene.surface,
                                                          not scene.flat or bool(scene.sidewalks))
    img, horizon = _sky_and_haze(scene, tex, ground, on_canvas, rays, t_ground)
    occ, depth = draw_vehicles(img, scene, rig, rays, t_ground, xy)
    extra = {}
    if scene.appearance.enabled:
        _weather(img, depth, occ, scene, rig, rays, horizon)
        extra = {"poles": scene.poles, "facades": scene.facades, "vegetation": scene.vegetation,
                 "sidewalks": list(scene.sidewalks), "shadows": list(scene.shadows), "sun": scene.sun}
    if noise:
        _photometry(img, scene.camera_rng(), scene.seed)
    img = img.clamp_(0, 1)
    return {"images": img, "bev_texture": tex, "ground": ground,
            "ground_mask": (on_canvas & ~occ)[:, None], "occluder_mask": occ[:, None], "occluders": scene.vehicles,
            "relief": scene.surface, "depth": depth[:, None], "ground_xy": xy, **extra}
