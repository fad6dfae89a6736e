"""The synthetic camera world: poles (shared with the LiDAR scene), facades, vegetation, lighting,
fog, wet road and texture variation in the views."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from geomap.bev import CameraRig
from geomap.sim import render_views
from geomap.bev.lift import pixel_rays
from geomap.sim import (Appearance, outward_side, place_facades, place_poles, place_vegetation,
                              scene_poles)
from geomap.sim import apply_fog, sample_light, sidewalk_labels
from geomap.classes import DEFAULT_CLASSES
from geomap.data import MapElement, MapFrame
from geomap.render.canvas import Canvas

CANVAS = Canvas(height=150, width=75)


def road():
    return MapFrame(gt=[MapElement(0, [[0.0, -30.0], [0.0, 30.0]]), MapElement(2, [[-5.0, -30.0], [-5.0, 30.0]]),
                        MapElement(2, [[5.0, -30.0], [5.0, 30.0]])])


def plain_and(appearance, size=(64, 112), seed=2, **kw):
    rig = CameraRig.nuscenes(size)
    kw = {"occluders": False, "noise": False, **kw}
    return rig, render_views(road(), rig, CANVAS, seed=seed, **kw), \
        render_views(road(), rig, CANVAS, seed=seed, appearance=appearance, **kw)


class TestScene:
    def test_poles_beside_the_curbs_away_from_the_lanes(self):
        p = scene_poles(road(), seed=1, spacing=10.0)
        assert len(p) >= 8
        np.testing.assert_allclose(np.abs(p[:, 0]), 5.8, atol=1e-9)  # 0.8 m outside x = +-5
        assert ((p[:, 2] >= 4.0) & (p[:, 2] <= 7.0)).all()
        assert scene_poles(road(), seed=1, spacing=0.0).shape == (0, 3)

    def test_same_poles_as_the_lidar_scene(self):
        pytest.importorskip("trimesh")
        from geomap.sim.lidar import SURFACES, LidarConfig, build_lidar_scene

        s = build_lidar_scene(road(), LidarConfig(num_vehicles=0, pole_spacing=12.0), seed=4)
        faces = s.mesh.faces[s.face_kind == SURFACES.index("pole")]
        verts = s.mesh.vertices[np.unique(faces)]
        poles = scene_poles(road(), seed=4, spacing=12.0)
        assert len(poles) > 0
        owner = np.argmin(np.linalg.norm(verts[:, None, :2] - poles[None, :, :2], axis=-1), axis=1)
        for k, (x, y, hgt) in enumerate(poles):
            mine = verts[owner == k]
            assert len(mine) > 0
            np.testing.assert_allclose(mine[:, :2].mean(0), [x, y], atol=1e-6)
            assert math.isclose(mine[:, 2].max(), hgt, abs_tol=1e-6)
        assert np.linalg.norm(verts[:, :2] - poles[owner, :2], axis=1).max() < 0.13

    def test_place_poles_on_an_explicit_stream(self):
        f = MapFrame(gt=[MapElement(2, [[5.0, -10.0], [5.0, 10.0]])])
        a = place_poles(f, DEFAULT_CLASSES, np.random.default_rng(3), 5.0, np.zeros((0, 2)))
        b = place_poles(f, DEFAULT_CLASSES, np.random.default_rng(3), 5.0, np.zeros((0, 2)))
        assert len(a) >= 3 and all(np.array_equal(u, v) for u, v in zip(a, b))
        assert all(abs(q[0] - 5.8) < 1e-9 for q in a)

    def test_outward_side_and_facades(self):
        line = np.array([[5.0, -30.0], [5.0, 30.0]])
        assert outward_side(line, np.zeros((0, 2))) == -1.0
        assert outward_side(line[::-1], np.zeros((0, 2))) == 1.0
        assert outward_side(line, np.array([[9.0, 0.0]])) == 1.0  # lanes on the +x side: outside is -x
        f = place_facades(road(), seed=0)
        xs = f[:, [0, 2]]
        right, left = xs[xs[:, 0] > 0], xs[xs[:, 0] < 0]
        assert len(right) and len(left)
        assert ((right >= 8.0 - 1e-9) & (right <= 11.0 + 1e-9)).all()
        assert ((left <= -8.0 + 1e-9) & (left >= -11.0 - 1e-9)).all()
        np.testing.assert_allclose(right[:, 0], right[:, 1])  # parallel to the straight curb
        assert ((f[:, 4] >= 4) & (f[:, 4] <= 14)).all()

    def test_vegetation(self):
        v = place_vegetation(road(), seed=0, density=10.0)
        assert len(v) >= 6
        assert ((np.abs(v[:, 0]) >= 6.5 - 1e-9) & (np.abs(v[:, 0]) <= 7.5 + 1e-9)).all()
        assert place_vegetation(road(), density=0).shape == (0, 5)

    def test_appearance_checks(self):
        with pytest.raises(ValueError, match="fog"):
            Appearance(fog=-0.1)
        with pytest.raises(ValueError, match="wet"):
            Appearance(wet=1.5)
        with pytest.raises(TypeError, match="facades"):
            Appearance(facades=1)
        with pytest.raises(TypeError, match="appearance"):
            render_views(road(), CameraRig.nuscenes((8, 16)), CANVAS, appearance={"fog": 0.1})


class TestDrawing:
    def test_pole_where_its_projection_predicts(self):
        rig, plain, out = plain_and(Appearance(poles=10.0), size=(192, 336), seed=5)
        poles = out["poles"]
        assert np.array_equal(poles, scene_poles(road(), seed=5, spacing=10.0))
        e, fx = rig.ego_to_cam, float(rig.intrinsics[0, 0, 0])
        checked = 0
        for x, y, hgt in poles:
            pt = torch.tensor([[x, y, 1.0]], dtype=rig.dtype)
            uv, ok = rig.project(pt)
            for ci in range(len(rig)):
                zc = float(pt[0] @ e[ci, 2, :3] + e[ci, 2, 3])
                if not bool(ok[ci, 0]) or zc > 25:
                    continue
                u, v = (int(round(float(c))) for c in uv[ci, 0])
                assert bool(out["occluder_mask"][ci, 0, v, u])
                d = float(out["depth"][ci, 0, v, u])
                assert zc - 0.13 <= d <= zc + 1e-6  # the pole's front surface
                assert float(plain["depth"][ci, 0, v, u]) > d + 1.0  # the road behind it is hidden
                assert not torch.equal(out["images"][ci, :, v, u], plain["images"][ci, :, v, u])
                # its width on that row: 2 r f / depth pixels
                run = out["occluder_mask"][ci, 0, v, max(0, u - 40):u + 40].sum().item()
                assert abs(run - 0.24 * fx / zc) <= 2.0
                checked += 1
        assert checked >= 3

    def test_only_the_new_objects_change_the_image(self):
        _, plain, out = plain_and(Appearance(poles=8.0, vegetation=8.0))
        changed = (out["images"] != plain["images"]).any(1)
        assert torch.equal(changed, out["occluder_mask"][:, 0] & ~plain["occluder_mask"][:, 0])
        assert float(changed.float().mean()) > 0.02
        # facades also pave and raise their sidewalks: the other changed ground pixels all see one
        rig, plain, out = plain_and(Appearance(facades=True))
        # (the raised ground is ray-marched: the road's hits move by float rounding, hence the tolerance)
        changed = ((out["images"] - plain["images"]).abs() > 1e-4).any(1) & ~out["occluder_mask"][:, 0]
        near = cv2.dilate((sidewalk_labels(out["sidewalks"], CANVAS) > 0).astype(np.uint8), np.ones((3, 3)))
        rays = pixel_rays(rig)
        seen = torch.zeros_like(changed)
        for o in (plain, out):
            xy = (rig.centres[:, None, None] + o["depth"][:, 0, ..., None] * rays)[..., :2]
            pix = CANVAS.to_pixels(torch.nan_to_num(xy, posinf=1e6, neginf=-1e6).double()).floor().long()
            ok = (pix[..., 0] >= 0) & (pix[..., 0] < CANVAS.width) & (pix[..., 1] >= 0) & (pix[..., 1] < CANVAS.height)
            pix = pix.clamp(min=0)
            hit = torch.from_numpy(near)[pix[..., 1].clamp(max=CANVAS.height - 1), pix[..., 0].clamp(max=CANVAS.width - 1)]
            seen |= ~ok | (hit > 0)  # beyond the canvas: the texture's mean colour, paving included
        assert float(changed.float().mean()) > 0.02 and not bool((changed & ~seen).any())

    def test_hit_points_lie_on_the_objects(self):
        rig, _, out = plain_and(Appearance(poles=8.0, facades=True, vegetation=8.0), size=(48, 84))
        rays = pixel_rays(rig)
        occ = out["occluder_mask"][:, 0]
        pts = (rig.centres[:, None, None] + out["depth"][:, 0, ..., None] * rays)[occ].numpy()  # (M, 3)
        dist = np.full(len(pts), np.inf)
        def base(x, y):  # the ground under an object: the raised sidewalk there
            return float(out["relief"].height(torch.tensor([x, y], dtype=torch.float64)))

        for x, y, hgt in out["poles"]:
            r = np.hypot(pts[:, 0] - x, pts[:, 1] - y)
            z = pts[:, 2] - base(x, y)
            dist = np.minimum(dist, np.where((z >= -1e-6) & (z <= hgt + 1e-6), abs(r - 0.12), np.inf))
        for x0, y0, x1, y1, hgt, _, _ in out["facades"]:
            a, b = np.array([x0, y0]), np.array([x1, y1])
            u = (b - a) / np.linalg.norm(b - a)
            rel = pts[:, :2] - a
            s, n = rel @ u, rel @ np.array([-u[1], u[0]])
            inside = (s >= -1e-4) & (s <= np.linalg.norm(b - a) + 1e-4) & (pts[:, 2] <= hgt)
            dist = np.minimum(dist, np.where(inside, np.abs(n), np.inf))
        for x, y, trunk, radius, _ in out["vegetation"]:
            if trunk > 0:
                r = np.hypot(pts[:, 0] - x, pts[:, 1] - y)
                dist = np.minimum(dist, np.where(pts[:, 2] - base(x, y) <= trunk + 1e-6, abs(r - 0.15), np.inf))
            c = np.array([x, y, base(x, y) + trunk + radius * (0.8 if trunk > 0 else 0.6)])
            dist = np.minimum(dist, abs(np.linalg.norm(pts - c, axis=1) - radius))
        assert len(pts) > 100 and dist.max() < 1e-3

    def test_fog_zero_is_the_plain_image(self):
        rig = CameraRig.nuscenes((32, 56))
        for kw in ({}, {"relief": 1.0}):
            base = render_views(road(), rig, CANVAS, seed=7, **kw)
            for app in (Appearance(fog=0.0), Appearance()):
                other = render_views(road(), rig, CANVAS, seed=7, appearance=app, **kw)
                assert torch.equal(base["images"], other["images"])
                assert torch.equal(base["occluder_mask"], other["occluder_mask"])

    def test_fog_lowers_contrast_with_depth(self):
        rig, plain, out = plain_and(Appearance(fog=0.04), size=(96, 168))
        dist = (plain["depth"][:, 0] * torch.linalg.norm(pixel_rays(rig), dim=-1))
        ratios = []

        def local_contrast(img, m):  # mean |difference| of horizontal neighbours (about equally far)
            return (img[..., 1:] - img[..., :-1]).abs().sum(1)[m[..., 1:] & m[..., :-1]].mean()

        on = plain["ground_mask"][:, 0]  # the painted canvas (beyond it the road is uniform)
        for lo in (2.0, 4.0, 8.0, 16.0):
            m = (dist >= lo) & (dist < 2 * lo) & on
            assert int(m.sum()) > 50
            ratio = float(local_contrast(out["images"], m) / local_contrast(plain["images"], m))
            assert math.exp(-0.04 * 2 * lo) - 0.02 <= ratio <= math.exp(-0.04 * lo) + 0.02
            ratios.append(ratio)
        assert all(a > b for a, b in zip(ratios, ratios[1:]))
        sky = ~torch.isfinite(plain["depth"][:, 0])  # fully fogged: one colour per image
        for ci in range(len(rig)):
            px = out["images"][ci].permute(1, 2, 0)[sky[ci]]
            assert len(px) and float((px - px[0]).abs().max()) < 1e-6

    def test_apply_fog_formula(self):
        img = torch.rand(2, 3, 4, 5)
        dist = torch.rand(2, 4, 5) * 100
        colour = torch.tensor([0.7, 0.8, 0.9])
        k = torch.exp(-0.03 * dist)[:, None]
        expect = img * k + (1 - k) * colour[:, None, None]
        assert torch.allclose(apply_fog(img.clone(), dist, 0.03, colour), expect, atol=1e-6)

    def test_lighting_scales_by_the_sample_brightness(self):
        _, plain, out = plain_and(Appearance(lighting=1.0))
        sun, bright = sample_light(2, 1.0)
        assert bright != 1.0 and math.isclose(float(np.linalg.norm(sun)), 1.0) and sun[2] > 0.17
        assert torch.allclose(out["images"], (plain["images"] * bright).clamp(0, 1), atol=1e-6)

    def test_wet_road_darker_near_more_reflective_at_grazing(self):
        rig, plain, out = plain_and(Appearance(wet=1.0), size=(96, 168))
        dist = plain["depth"][:, 0] * torch.linalg.norm(pixel_rays(rig), dim=-1)
        near = torch.isfinite(dist) & (dist < 4)
        dry, wet = plain["images"].mean(1), out["images"].mean(1)
        assert float(wet[near].mean()) < 0.9 * float(dry[near].mean())
        extra = wet - 0.4 * dry  # the reflection term
        means = [float(extra[(dist >= lo) & (dist < 2 * lo)].mean()) for lo in (3.0, 6.0, 12.0, 24.0)]
        assert all(a < b for a, b in zip(means, means[1:]))
        sky = ~torch.isfinite(dist)
        assert torch.equal(out["images"].permute(0, 2, 3, 1)[sky], plain["images"].permute(0, 2, 3, 1)[sky])

    def test_texture_variation(self):
        _, plain, out = plain_and(Appearance(texture=1.0))
        assert not torch.equal(plain["bev_texture"], out["bev_texture"])
        assert float((plain["bev_texture"] - out["bev_texture"]).abs().mean()) > 0.01

    def test_same_seed_same_image(self):
        rig = CameraRig.nuscenes((32, 56))
        a = render_views(road(), rig, CANVAS, seed=11, relief=1.0, appearance=Appearance.rich())
        b = render_views(road(), rig, CANVAS, seed=11, relief=1.0, appearance=Appearance.rich())
        c = render_views(road(), rig, CANVAS, seed=12, relief=1.0, appearance=Appearance.rich())
        assert torch.equal(a["images"], b["images"]) and not torch.equal(a["images"], c["images"])


class TestConfig:
    def test_data_appearance_reaches_the_views(self):
        from geomap.engine.config import TrainConfig
        from geomap.engine.inputs import InputBuilder

        cfg = TrainConfig.from_dict({"data": {"input": "camera", "image_size": [16, 28],
                                              "appearance": {"poles": 10, "fog": 0.01}}})
        app = cfg.appearance_config()
        assert app == Appearance(poles=10.0, fog=0.01)
        b = InputBuilder("camera", CANVAS, image_size=(16, 28), appearance=app)
        plain = InputBuilder("camera", CANVAS, image_size=(16, 28))
        assert not torch.equal(b.sample(road(), 3)["images"], plain.sample(road(), 3)["images"])
        with pytest.raises(ValueError, match="data.appearance"):
            TrainConfig.from_dict({}, ["data.appearance.wet=3"]).appearance_config()

    def test_cli_parse(self):
        from geomap.cli.bev_cmd import parse_appearance

        assert parse_appearance(None) is None
        assert parse_appearance(["rich", "wet=0.5"]) == Appearance(**{**Appearance.rich().__dict__, "wet": 0.5})
        with pytest.raises(ValueError, match="--appearance"):
            parse_appearance(["smog=1"])
