"""The non-flat synthetic ground: ray hits on the height field, and flat-ground lifting becomes wrong."""
from __future__ import annotations

import math

import pytest
import torch

from geomap.bev import CameraRig, lift_to_bev, pixel_rays
from geomap.sim import GroundRelief, relief_hits, render_views
from geomap.bev.lift import ground_hits
from geomap.data import MapElement, MapFrame
from geomap.render.canvas import Canvas


@pytest.mark.slow
def test_hits_lie_on_the_surface_and_are_the_first_crossing():
    rig = CameraRig.nuscenes((24, 40), dtype=torch.float64)
    relief = GroundRelief.from_seed(5, strength=2.0)
    rays = pixel_rays(rig)
    t, xyz = relief_hits(rig, relief, rays)
    hit = torch.isfinite(t)
    assert hit.float().mean() > 0.4 and (~hit).any()  # road below, sky above
    z = relief.height(xyz[..., :2])
    assert float((xyz[..., 2] - z)[hit].abs().max()) < 1e-3
    # brute force: dense samples along each ray; no crossing before the returned hit
    c = rig.centres[:, None, None, :]
    ts = torch.linspace(0.3, 150.0, 3000, dtype=torch.float64)
    for s in ts[::7]:
        p = c + s * rays
        before = hit & (s < t - 1e-6)
        assert not bool(((p[..., 2] - relief.height(p[..., :2])) < -1e-3)[before].any())
    # a hit must exist wherever the dense march finds one within range
    p = c[..., None, :] + ts[:, None] * rays[..., None, :]
    below = (p[..., 2] - relief.height(p[..., :2])) < -1e-3
    assert bool((hit | ~below.any(-1)).all())


def test_flat_relief_is_the_plane():
    rig = CameraRig.nuscenes((12, 20), dtype=torch.float64)
    t, xyz = relief_hits(rig, GroundRelief(), pixel_rays(rig))
    t0, xy0 = ground_hits(rig, 0.0)
    near = torch.isfinite(t0) & (t0 < 250)
    torch.testing.assert_close(t[near], t0[near], rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(xyz[..., :2][near], xy0[near], rtol=1e-4, atol=1e-3)
    with pytest.raises(ValueError, match="strength"):
        GroundRelief.from_seed(0, strength=-1.0)


def test_flat_ground_lifting_is_wrong_on_the_relief():
    """IPM of the clean rendered ground matches the texture on the flat world, not on the relief."""
    canvas = Canvas(height=120, width=60)
    rig = CameraRig.nuscenes((180, 320))
    frame = MapFrame(gt=[MapElement(0, [[-1.75, -30], [-1.75, 30]]), MapElement(0, [[1.75, -30], [1.75, 30]]),
                         MapElement(2, [[-5.5, -30], [-5.5, 30]]), MapElement(2, [[5.5, -30], [5.5, 30]])])
    err = {}
    for rel in (0.0, 1.5):
        out = render_views(frame, rig, canvas, seed=2, occluders=False, noise=False, relief=rel)
        bev, cov = lift_to_bev(out["ground"], rig, canvas)
        m = cov.bool().expand_as(bev)
        err[rel] = float((bev - out["bev_texture"])[m].abs().mean())
        assert out["relief"].crown == pytest.approx(0.0) if rel == 0 else out["relief"].crown > 0
    assert err[1.5] > 3 * err[0.0]


def _dense_march(rig, relief, rays, t_max=300.0, steps=192, iters=12):
    """Reference: every ray marched at every step (the plain formulation of relief_hits)."""
    c = rig.centres[:, None, None, :]

    def f(t):
        p = c + t[..., None] * rays
        return p[..., 2] - relief.height(p[..., :2])

    lo = torch.zeros(rays.shape[:3], dtype=rays.dtype)
    hi = torch.full_like(lo, float("inf"))
    found = torch.zeros_like(lo, dtype=torch.bool)
    prev = lo.clone()
    for t in torch.logspace(math.log10(0.3), math.log10(t_max), steps, dtype=rays.dtype):
        below = (f(torch.full_like(lo, float(t))) <= 0) & ~found
        lo, hi = torch.where(below, prev, lo), torch.where(below, torch.full_like(lo, float(t)), hi)
        found |= below
        prev = torch.where(found, prev, torch.full_like(lo, float(t)))
    b = torch.where(found, hi, torch.ones_like(hi))
    for _ in range(iters):
        mid = 0.5 * (lo + b)
        below = f(mid) <= 0
        b, lo = torch.where(below, mid, b), torch.where(below, lo, mid)
    return torch.where(found, 0.5 * (lo + b), torch.full_like(lo, float("inf")))


def test_marching_only_the_active_rays_matches_the_dense_march():
    from geomap.sim.relief import RaisedGround

    rig = CameraRig.nuscenes((12, 20))
    rays = pixel_rays(rig)
    canvas = Canvas(height=60, width=30)
    raised = torch.zeros(canvas.size)
    raised[:, 20:25] = 0.15  # a raised strip, as a sidewalk
    for relief in (GroundRelief.from_seed(5, 1.5), RaisedGround(GroundRelief.from_seed(1, 1.0), raised, canvas)):
        t, _ = relief_hits(rig, relief, rays)
        ref = _dense_march(rig, relief, rays)
        assert torch.equal(torch.isinf(t), torch.isinf(ref)) and bool(torch.isinf(t).any())
        torch.testing.assert_close(t[torch.isfinite(t)], ref[torch.isfinite(ref)], rtol=1e-6, atol=1e-6)


def _reliefs():
    from geomap.sim.relief import RaisedGround

    canvas = Canvas(height=60, width=30)
    raised = torch.zeros(canvas.size, dtype=torch.float64)
    raised[:, 20:25] = 0.15  # a raised strip, as a sidewalk
    return [GroundRelief.from_seed(5, 1.5), GroundRelief.from_seed(2, 3.0),
            GroundRelief(grade=(0.03, -0.04), hills=((0.8, 0.2, 0.1, 1.0), (0.3, -0.05, 0.3, 4.0)), crown=-0.02),
            GroundRelief(grade=(0.0, 0.08)),  # a steep climb ahead: rays above the horizon still hit
            RaisedGround(GroundRelief.from_seed(1, 1.0), raised, canvas)]


@pytest.mark.parametrize("k", range(5))
def test_surface_bound_holds_everywhere(k):
    relief = _reliefs()[k]
    gx, gy, c, u, lip = relief.surface_bound()
    g = torch.Generator().manual_seed(k)
    xy = (torch.rand(20000, 2, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([600.0, 600.0])
    xy[:5000] *= 0.02  # near the origin, where the cone is the tighter bound
    bound = gx * xy[:, 0] + gy * xy[:, 1] + c + torch.minimum(torch.tensor(u, dtype=torch.float64),
                                                              lip * xy.norm(dim=1))
    assert bool((relief.height(xy) <= bound + 1e-9).all())


def test_windowed_march_matches_the_dense_march_on_bounds_of_every_kind():
    from geomap.sim.relief import _march_window

    for relief in _reliefs():
        for height in (1.6, 0.4):  # cameras above and inside the hills' envelope
            rig = CameraRig.nuscenes((12, 20), dtype=torch.float64)
            lift = torch.zeros(4, 4, dtype=torch.float64)
            lift[2, 3] = height - float(rig.centres[:, 2].mean())
            rig = CameraRig(rig.names, rig.intrinsics, rig.cam_to_ego + lift, rig.image_size)
            rays = pixel_rays(rig)
            t, _ = relief_hits(rig, relief, rays)
            ref = _dense_march(rig, relief, rays)
            assert torch.equal(torch.isinf(t), torch.isinf(ref))
            assert torch.equal(t[torch.isfinite(t)], ref[torch.isfinite(ref)])
    # the window does skip: on the flat world every ray above the horizon is never marched
    rig = CameraRig.nuscenes((12, 20), dtype=torch.float64)
    rays = pixel_rays(rig)
    o = rig.centres[:, None, None, :].expand_as(rays).reshape(-1, 3)
    ts = torch.logspace(math.log10(0.3), math.log10(300.0), 192, dtype=torch.float64)
    first, last = _march_window(o, rays.reshape(-1, 3), ts, GroundRelief().surface_bound())
    up = rays.reshape(-1, 3)[:, 2] >= 0
    assert bool((first[up] == 192).all()) and bool((first[~up] > 0).any()) and bool((last[~up] == 191).all())
