"""The ground of the synthetic camera world: raised, paved sidewalks and cast shadows, against
hand-computed positions, heights and shading factors."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from geomap.bev import CameraRig
from geomap.sim import render_views
from geomap.bev.lift import pixel_rays
from geomap.sim.relief import GroundRelief, RaisedGround
from geomap.sim import Appearance, place_facades, place_sidewalks
from geomap.sim import cast_shadows, sample_light, shadow_polygons, sidewalk_labels
from geomap.data import MapElement, MapFrame
from geomap.render.canvas import Canvas

CANVAS = Canvas(height=150, width=75)  # 0.4 m pixels


def one_side(x=5.0):
    """A divider at x = 0 and one boundary at ``x``: its sidewalk and facades lie beyond it."""
    return MapFrame(gt=[MapElement(0, [[0.0, -30.0], [0.0, 30.0]]), MapElement(2, [[x, -30.0], [x, 30.0]])])


def pixel_of(rig, point):
    """The (camera, v, u) of the nearest camera that sees ``point`` well inside its image."""
    uv, ok = rig.project(torch.tensor([point], dtype=rig.dtype))
    e = rig.ego_to_cam
    best = None
    for ci in range(len(rig)):
        u, v = (float(c) for c in uv[ci, 0])
        inside = 2 <= u <= rig.image_size[1] - 3 and 2 <= v <= rig.image_size[0] - 3
        zc = float(torch.tensor(point, dtype=rig.dtype) @ e[ci, 2, :3] + e[ci, 2, 3])
        if bool(ok[ci, 0]) and inside and (best is None or zc < best[0]):
            best = (zc, ci, int(round(v)), int(round(u)))
    assert best is not None, f"no camera sees {point}"
    return best[1:]


def tex_at(tex, xy):
    """Bilinear sample of a canvas texture ``(3, H, W)`` at one point (the renderer's lookup)."""
    g = torch.stack([(xy[0] - CANVAS.x_range[0]) / (CANVAS.x_range[1] - CANVAS.x_range[0]),
                     (xy[1] - CANVAS.y_range[0]) / (CANVAS.y_range[1] - CANVAS.y_range[0])]) * 2 - 1
    return F.grid_sample(tex[None], g.to(tex.dtype).reshape(1, 1, 1, 2), align_corners=False)[0, :, 0, 0]


def near_polygon(pts, poly, margin):
    """Whether points ``(N, 2)`` are inside a counter-clockwise convex polygon or within ``margin`` of it."""
    a, e = poly, np.roll(poly, -1, 0) - poly
    rel = pts[:, None, :] - a[None]
    inside = (e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0] >= 0).all(1)
    t = np.clip((rel * e[None]).sum(-1) / np.maximum((e * e).sum(-1), 1e-12)[None], 0, 1)
    dist = np.linalg.norm(rel - t[..., None] * e[None], axis=-1).min(1)
    return inside | (dist < margin)


class TestSidewalks:
    def test_sidewalk_pieces_by_hand(self):
        # a bend at (5, 0): the outer side is +x, then the normal turns with the second segment
        f = MapFrame(gt=[MapElement(2, [[5.0, -20.0], [5.0, 0.0], [5.0 + 20.0 / math.sqrt(2), 20.0 / math.sqrt(2)]])])
        pieces = place_sidewalks(f, seed=1)
        gap = float(pieces[0][2, 0] - 5.0)
        assert 3.0 <= gap <= 6.0
        np.testing.assert_allclose(place_facades(f, seed=1)[0, 0], 5.0 + gap)  # the facades' distance
        np.testing.assert_allclose(pieces[0], [[5, -20], [5, 0], [5 + gap, 0], [5 + gap, -20]], atol=1e-12)
        g = gap / math.sqrt(2)  # second segment's outward normal is (1, -1) / sqrt 2
        np.testing.assert_allclose(pieces[2], [[5, 0], [5 + gap, 0], [5 + g, -g]], atol=1e-12)  # the corner fan
        assert len(pieces) == 3
        assert place_sidewalks(MapFrame(), seed=1) == []

    def test_labels_reject_bad_pieces(self):
        with pytest.raises(ValueError, match=r"polygons\[0\]"):
            sidewalk_labels([np.zeros((2, 2))], CANVAS)
        with pytest.raises(ValueError, match="raised"):
            RaisedGround(GroundRelief(), torch.zeros(3, 3), CANVAS)

    def test_raised_and_paved_in_the_views(self):
        frame, seed = one_side(), 2
        (piece,) = place_sidewalks(frame, seed=seed)
        gap = float(piece[2, 0] - 5.0)
        p = (5.0 + gap / 2, 9.0)  # the middle of the sidewalk
        rig = CameraRig.nuscenes((96, 168))
        kw = {"seed": seed, "occluders": False, "noise": False}
        plain = render_views(frame, rig, CANVAS, **kw)
        out = render_views(frame, rig, CANVAS, appearance=Appearance(facades=True), **kw)
        # the ground height there is the curb height, 0.15 m; the road stays at 0
        assert math.isclose(float(out["relief"].height(torch.tensor(p))), 0.15, abs_tol=1e-6)
        assert float(out["relief"].height(torch.tensor([2.0, 9.0]))) == 0.0
        ci, v, u = pixel_of(rig, (*p, 0.15))
        ray = pixel_rays(rig)[ci, v, u]
        hit = rig.centres[ci] + out["depth"][ci, 0, v, u] * ray
        assert abs(float(hit[2]) - 0.15) < 2e-3  # the pixel's ray stops on the raised top
        assert abs(float(hit[0]) - p[0]) < 1.0 and abs(float(hit[1]) - p[1]) < 1.0
        flat = rig.centres[ci] + plain["depth"][ci, 0, v, u] * ray  # the same ray on the flat road
        assert abs(float(flat[2])) < 1e-4 and float(plain["depth"][ci, 0, v, u]) > float(out["depth"][ci, 0, v, u])
        # its colour is the paving's at that point, not the asphalt's
        paving, asphalt = tex_at(out["bev_texture"], hit[:2]), tex_at(plain["bev_texture"], hit[:2])
        assert float((paving - asphalt).mean()) > 0.15  # light concrete over dark asphalt
        seen = out["images"][ci, :, v, u]
        assert float((seen - paving).abs().max()) < 0.1 < float((seen - asphalt).abs().min())
        assert float((plain["images"][ci, :, v, u] - asphalt).abs().max()) < 0.1

    def test_no_facades_no_sidewalks(self):
        out = render_views(one_side(), CameraRig.nuscenes((16, 28)), CANVAS, seed=2,
                           appearance=Appearance(poles=10.0))
        assert out["sidewalks"] == [] and isinstance(out["relief"], GroundRelief)


class TestShadows:
    def test_box_and_wall_shadows_by_hand(self):
        sun = np.array([0.0, -0.6, 0.8])  # shadows go +y, 0.75 m per metre of height
        (box,) = shadow_polygons(sun, boxes=np.array([[0.0, 0.0, 0.0, 4.0, 2.0, 1.5]]))
        np.testing.assert_allclose(sorted(map(tuple, box)), [(-1, -2), (-1, 3.125), (1, -2), (1, 3.125)])
        (wall,) = shadow_polygons(sun, facades=np.array([[0.0, 0.0, 4.0, 0.0, 8.0, 0.5, 0.5]]))
        np.testing.assert_allclose(sorted(map(tuple, wall)), [(0, 0), (0, 6), (4, 0), (4, 6)])
        (pole,) = shadow_polygons(sun, poles=np.array([[1.0, 1.0, 4.0]]))
        np.testing.assert_allclose(pole[:, 1].max() - pole[:, 1].min(), 3.0 + 0.24)
        with pytest.raises(ValueError, match="sun"):
            shadow_polygons(np.array([0.0, 0.0, -1.0]))

    def test_tree_crown_shadow_is_the_spheres_ellipse(self):
        e = math.radians(40.0)
        sun = np.array([math.cos(e), 0.0, math.sin(e)])  # from +x, 40 degrees up
        x, y, trunk, r = 3.0, -2.0, 2.5, 1.5
        trunk_poly, crown = shadow_polygons(sun, vegetation=np.array([[x, y, trunk, r, 0.5]]))
        centre_z = trunk + 0.8 * r
        mid = np.array([x - centre_z / math.tan(e), y])  # the centre's shadow
        d = crown - mid
        np.testing.assert_allclose([d[:, 0].min(), d[:, 0].max()], [-r / math.sin(e), r / math.sin(e)], atol=1e-9)
        np.testing.assert_allclose([d[:, 1].min(), d[:, 1].max()], [-r, r], atol=1e-9)
        assert trunk_poly[:, 0].min() == pytest.approx(x - 0.15 - trunk / math.tan(e))

    def test_shadows_drape_over_slopes_and_the_sidewalk_step(self):
        class Plane:  # z = a x, or a 0.15 m step for x < -2
            def __init__(self, a=0.0, step=False):
                self.a, self.step = a, step

            def height(self, xy):
                z = self.a * xy[..., 0]
                return z + 0.15 * (xy[..., 0] < -2.0).to(xy.dtype) if self.step else z

        sun = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)  # from +x, 45 degrees: a drop of 1 per metre
        pole = np.array([[0.0, 0.0, 4.0]])
        tip = lambda s: shadow_polygons(sun, poles=pole, surface=s)[0][:, 0].min()  # noqa: E731
        xc = -0.12  # the pole's square: its top corner nearest the shadow's end
        assert tip(None) == pytest.approx(xc - 4.0)
        assert tip(Plane()) == pytest.approx(xc - 4.0, abs=1e-9)
        # the ground falls towards the shadow (rises along +x): 4 - t = a (xc - t) at t = (4 - a xc) / (1 - a)
        for a in (0.1, -0.1):  # a fall: longer; a rise: shorter
            assert tip(Plane(a=a)) == pytest.approx(xc - (4.0 - a * xc) / (1.0 - a), abs=1e-9)
        assert tip(Plane(step=True)) == pytest.approx(xc - 3.85, abs=1e-9)  # onto a raised sidewalk
        # a wall standing on a slope: its base 0.3 m below its lower end, as the views draw it
        wall = np.array([[0.0, -5.0, 0.0, 5.0, 4.0, 0.5, 0.5]])
        (poly,) = shadow_polygons(sun, facades=wall, surface=Plane(a=0.1))
        assert poly[:, 0].min() == pytest.approx(-3.7 / 0.9, abs=1e-9)

    def test_texture_darkened_inside_only(self):
        sun = np.array([0.6, 0.0, 0.8])
        sq = np.array([[-4.0, -4.0], [4.0, -4.0], [4.0, 4.0], [-4.0, 4.0]])
        tex = torch.full((3, 150, 75), 0.5)
        out = cast_shadows(tex, [sq, sq + 1.0], CANVAS, sun)  # overlaps darken once
        keep = 0.45 / (0.45 + 0.55 * 0.8)
        np.testing.assert_allclose(out[:, 75, 37].numpy(), 0.5 * keep, rtol=1e-6)  # (0, 0)
        np.testing.assert_allclose(out[:, 75, 52].numpy(), 0.5, rtol=0)  # (6, 0): outside
        assert cast_shadows(tex, [], CANVAS, sun) is tex

    def test_wall_shadow_in_the_views(self):
        frame = one_side()
        for seed in range(200):  # a sun on the +x side: the walls' shadows fall onto the sidewalk
            sun, bright = sample_light(seed, 1.0)
            step = -sun[:2] / sun[2]  # ground offset of a point per metre of height
            fac = place_facades(frame, seed=seed)
            x0, y0, x1, y1, h = fac[np.argmax(fac[:, 4])][:5]
            a, b = np.array([x0, y0]), np.array([x1, y1])
            beta = 1.0 / (h * -step[0])  # 1 m in front of the wall (x0 = x1), inside its shadow
            q = a + 0.5 * (b - a) + beta * h * step
            if step[0] < 0 and beta < 1.0 and abs(q[1]) < 25.0:
                break
        r = np.array([x0 + 1.0, q[1]])  # behind the wall: its shadow falls to -x, away from here
        rig = CameraRig.nuscenes((64, 112))
        kw = {"seed": seed, "occluders": False, "noise": False}
        lit = render_views(frame, rig, CANVAS, appearance=Appearance(facades=True, lighting=1.0), **kw)
        dark = render_views(frame, rig, CANVAS, appearance=Appearance(facades=True), **kw)
        keep = 0.45 / (0.45 + 0.55 * sun[2])
        for pt, factor in ((q, keep), (r, 1.0)):
            ix, iy = (int(c) for c in CANVAS.to_pixels(pt))
            np.testing.assert_allclose(lit["bev_texture"][:, iy, ix].numpy(),
                                       factor * dark["bev_texture"][:, iy, ix].numpy(), rtol=1e-5)
        # in the images: the pixel seeing q is darker than the brightness alone makes it
        ci, v, u = pixel_of(rig, (*q, 0.15))
        assert not bool(lit["occluder_mask"][ci, 0, v, u])
        ratio = lit["images"][ci, :, v, u] / (bright * dark["images"][ci, :, v, u])
        assert float(ratio.max()) < 0.5 * (1 + keep)
        # ground pixels seeing no shadow only change by the brightness
        ground = torch.isfinite(lit["depth"][:, 0]) & ~lit["occluder_mask"][:, 0]
        xy = (rig.centres[:, None, None] + lit["depth"][:, 0, ..., None] * pixel_rays(rig))[ground][:, :2].numpy()
        on = (np.abs(xy[:, 0]) < 14.5) & (np.abs(xy[:, 1]) < 29.5)  # beyond the canvas: the mean colour
        ground[ground.clone()] = torch.from_numpy(on)
        xy = xy[on]
        far = np.ones(len(xy), bool)
        for poly in lit["shadows"]:
            far &= ~near_polygon(xy, poly, 1.0)
        assert far.sum() > 1000 and (~far).sum() > 50
        lit_px, dark_px = lit["images"].permute(0, 2, 3, 1)[ground], dark["images"].permute(0, 2, 3, 1)[ground]
        torch.testing.assert_close(lit_px[torch.from_numpy(far)], bright * dark_px[torch.from_numpy(far)],
                                   rtol=1e-5, atol=1e-6)
        assert bool((lit_px[torch.from_numpy(~far)] < bright * dark_px[torch.from_numpy(~far)] - 1e-4).any())
