"""Synthetic views: painted texture content, occluder geometry, lifting the rendered views back."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from geomap.bev import CameraRig, lift_to_bev
from geomap.sim import paint_bev, place_occluders, render_views
from geomap.classes import ClassTable
from geomap.data import MapElement, MapFrame
from geomap.render.canvas import Canvas

CANVAS = Canvas(height=300, width=150)  # 0.2 m cells


def straight_road(style="dashed", colour="white"):
    gt = [MapElement(0, [[0.0, -30.0], [0.0, 30.0]]),           # centre line
          MapElement(0, [[-3.5, -30.0], [-3.5, 30.0]]),
          MapElement(2, [[-7.0, -30.0], [-7.0, 30.0]]),
          MapElement(2, [[7.0, -30.0], [7.0, 30.0]]),
          MapElement(1, [[-7.0, 12.0], [7.0, 12.0], [7.0, 15.0], [-7.0, 15.0]])]  # crossing 14 m x 3 m
    meta = {"divider_style": [style, "solid", "", "", ""], "divider_colour": [colour, "yellow", "", "", ""]}
    return MapFrame(gt=gt, meta=meta)


def column(canvas, x):
    return int((x - canvas.x_range[0]) / canvas.metres_per_pixel[0])


def row(canvas, y):
    return int((y - canvas.y_range[0]) / canvas.metres_per_pixel[1])


class TestPaintBev:
    def test_paint_where_the_elements_are(self):
        tex = paint_bev(straight_road("solid"), CANVAS, seed=3)
        assert tex.shape == (3, 300, 150) and tex.dtype == torch.float32
        assert float(tex.min()) >= 0 and float(tex.max()) <= 1
        lum = tex.mean(0)
        road = lum[row(CANVAS, -20):row(CANVAS, 0), column(CANVAS, 1.5):column(CANVAS, 3)].mean()
        line = lum[row(CANVAS, -20):row(CANVAS, 0), column(CANVAS, 0.0)].mean()
        assert float(line) > float(road) + 0.2
        # the second divider is yellow: red and green well above blue
        y = tex[:, row(CANVAS, -20):row(CANVAS, 0), column(CANVAS, -3.5)].mean(1)
        assert float(y[0]) > float(y[2]) + 0.15 and float(y[1]) > float(y[2]) + 0.1

    def test_dashed_has_gaps_solid_does_not(self):
        def paint_fraction(style):
            lum = paint_bev(straight_road(style), CANVAS, seed=5).mean(0)
            road = float(lum[:, column(CANVAS, 2):column(CANVAS, 3)].median())
            c = column(CANVAS, 0.0)  # x = 0 is a pixel edge: the 1 px line spreads over 2 columns
            centre = lum[row(CANVAS, -28):row(CANVAS, 8), c - 1:c + 1].max(dim=1).values
            return float((centre > road + 0.15).double().mean())

        solid, dashed = paint_fraction("solid"), paint_fraction("dashed")
        assert solid > 0.9
        assert 0.15 < dashed < 0.6  # dash / (dash + gap) with dash in [2, 4] m, gap in [3, 7] m

    def test_crossing_stripes_alternate_inside_only(self):
        tex = paint_bev(straight_road(), CANVAS, seed=1).mean(0)
        r = row(CANVAS, 13.5)
        across = tex[r, column(CANVAS, -6):column(CANVAS, 6)]
        road = float(tex[row(CANVAS, -10), column(CANVAS, 2):column(CANVAS, 3)].mean())
        bright = (across > road + 0.15).double()
        assert 0.3 < float(bright.mean()) < 0.7
        # stripes: many bright/dark transitions along the crossing's long (x) axis, period ~1 m
        assert int((bright[1:] != bright[:-1]).sum()) >= 16
        # outside the crossing (y = 18 m) no stripes
        outside = tex[row(CANVAS, 18), column(CANVAS, -2.5):column(CANVAS, -1)]
        assert float(outside.max()) < road + 0.15

    def test_seed_determinism_and_variation(self):
        f = straight_road()
        a, b, c = paint_bev(f, CANVAS, seed=7), paint_bev(f, CANVAS, seed=7), paint_bev(f, CANVAS, seed=8)
        assert torch.equal(a, b)
        assert float((a - c).abs().mean()) > 0.01

    def test_extended_classes(self):
        table = ClassTable.default().extended({3: ("stop_line", "line"), 4: ("carpark", "polygon")})
        f = MapFrame(gt=[MapElement(3, [[-5, 0], [5, 0]]), MapElement(4, [[-10, -25], [-4, -25], [-4, -15]])])
        tex = paint_bev(f, CANVAS, classes=table, seed=0)
        assert float(tex[:, row(CANVAS, 0), column(CANVAS, 0)].mean()) > float(tex[:, row(CANVAS, 10), 75].mean())

    def test_exception(self):
        with pytest.raises(TypeError, match="frame: expected a MapFrame"):
            paint_bev([MapElement(0, [[0, 0], [1, 1]])], CANVAS)
        with pytest.raises(ValueError, match=r"frame.gt\[0\]: class id 7"):
            paint_bev(MapFrame(gt=[MapElement(7, [[0, 0], [1, 1]])]), CANVAS)
        with pytest.raises(TypeError, match="seed"):
            paint_bev(MapFrame(), CANVAS, seed=-1)


class TestOccluders:
    def test_placement(self):
        boxes = place_occluders(straight_road(), Canvas(), seed=2, count=5)
        assert boxes.shape == (5, 6)
        x, y, length = boxes[:, 0], boxes[:, 1], boxes[:, 3]
        assert bool(((x >= -15) & (x <= 15) & (y >= -30) & (y <= 30)).all())
        assert not bool(((x.abs() < 2.5) & (y > -5) & (y < 6)).any())
        d = torch.cdist(boxes[:, :2], boxes[:, :2]) + torch.eye(5) * 1e3
        assert float((d - 0.5 * (length[:, None] + length[None])).min()) > 0
        # boxes stand in lanes, aligned with the (vertical) dividers: yaw 0 or pi
        yaw = torch.remainder(boxes[:, 2] + 0.5 * math.pi, math.pi) - 0.5 * math.pi
        assert float(yaw.abs().max()) < 0.3

    def test_box_is_drawn_where_the_rig_projects_it(self):
        rig = CameraRig.nuscenes((180, 320)).to(dtype=torch.float64)
        f = straight_road()
        out = render_views(f, rig, CANVAS, seed=4, num_occluders=3, noise=False)
        boxes = out["occluders"]
        assert boxes.shape[0] >= 1
        occ = out["occluder_mask"][:, 0]
        total = 0
        for x, y, yaw, length, width, height in boxes.tolist():
            # the centre of the box's faces seen from the cameras: its centre at half height
            uv, ok = rig.project(torch.tensor([[x, y, height / 2]], dtype=torch.float64))
            for c in range(6):
                if ok[c, 0]:
                    u, v = (int(round(float(t))) for t in uv[c, 0])
                    assert bool(occ[c, v, u]), (c, x, y)
                    total += 1
        assert total >= 1
        # every occluded pixel lies inside the projected bounding rectangle of some box
        for c in range(6):
            allowed = torch.zeros_like(occ[c])
            for x, y, yaw, length, width, height in boxes.tolist():
                cs, sn = math.cos(yaw), math.sin(yaw)
                corners = torch.tensor([[x + su * width / 2 * cs - sv * length / 2 * sn,
                                         y + su * width / 2 * sn + sv * length / 2 * cs, z]
                                        for su in (-1, 1) for sv in (-1, 1) for z in (0.0, height)],
                                       dtype=torch.float64)
                cam = corners @ rig.ego_to_cam[c, :3, :3].T + rig.ego_to_cam[c, :3, 3]
                if bool((cam[:, 2] <= 0).any()):
                    allowed[:] = True
                    continue
                uv, _ = rig.project(corners)
                u0, v0 = uv[c].min(0).values.floor().long().tolist()
                u1, v1 = uv[c].max(0).values.ceil().long().tolist()
                allowed[max(v0, 0):max(v1 + 1, 0), max(u0, 0):max(u1 + 1, 0)] = True
            assert not bool((occ[c] & ~allowed).any())


class TestRenderViews:
    def test_outputs(self):
        rig = CameraRig.nuscenes((90, 160))
        out = render_views(straight_road(), rig, CANVAS, seed=0)
        img = out["images"]
        assert img.shape == (6, 3, 90, 160) and img.dtype == torch.float32
        assert float(img.min()) >= 0 and float(img.max()) <= 1 and bool(torch.isfinite(img).all())
        assert out["bev_texture"].shape == (3, 300, 150)
        assert out["ground_mask"].shape == (6, 1, 90, 160) and out["ground_mask"].dtype == torch.bool
        # sky above the horizon (row 44.5 for level cameras): bluish, brighter than the road
        sky = img[:, :, :30].mean(dim=(0, 2, 3))
        road = img[:, :, 70:].mean(dim=(0, 2, 3))
        assert float(sky[2]) > float(sky[0]) and float(sky.mean()) > float(road.mean())

    def test_deterministic(self):
        rig = CameraRig.nuscenes((45, 80))
        a = render_views(straight_road(), rig, CANVAS, seed=11)["images"]
        b = render_views(straight_road(), rig, CANVAS, seed=11)["images"]
        c = render_views(straight_road(), rig, CANVAS, seed=12)["images"]
        assert torch.equal(a, b) and not torch.equal(a, c)

    def test_lift_back_is_close_but_not_trivial(self):
        """Clean views (no noise, no boxes) lift back to the painted texture near the car; the
        distractions make it measurably worse, most of all under the boxes."""
        rig = CameraRig.nuscenes((224, 400))
        f = straight_road()
        xy = CANVAS.pixel_centres()
        near = xy.norm(dim=-1) < 12

        def lifted_error(**kw):
            out = render_views(f, rig, CANVAS, seed=6, **kw)
            bev, cov = lift_to_bev(out["images"], rig, CANVAS)
            m = near & cov[0].bool()
            return (bev - out["bev_texture"]).abs()[:, m].mean().item(), out, bev, cov

        clean, _, bev_clean, _ = lifted_error(occluders=False, noise=False)
        noisy, _, bev_noisy, _ = lifted_error(occluders=False, noise=True)
        assert clean < 0.03  # bilinear resampling of sharp paint edges, 2 % haze at 12 m
        # exposure, colour cast, vignetting and grain change the lifted road measurably
        assert float((bev_noisy - bev_clean).abs()[:, near].mean()) > 0.01
        _, out, bev, cov = lifted_error(occluders=True, noise=False, num_occluders=4)
        boxes = out["occluders"]
        # BEV cells right behind a box (seen through it) are wrong: compare the box footprints
        inside = torch.zeros(CANVAS.size, dtype=torch.bool)
        for x, y, yaw, length, width, height in boxes.tolist():
            inside |= ((xy[..., 0] - x).abs() < width / 2 - 0.2) & ((xy[..., 1] - y).abs() < length / 2 - 0.5)
        m = inside & cov[0].bool()
        assert int(m.sum()) > 20
        assert float((bev - out["bev_texture"]).abs()[:, m].mean()) > 0.05


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA not available")
def test_cuda_matches_cpu():
    f = straight_road()
    cpu = render_views(f, CameraRig.nuscenes((45, 80)), CANVAS, seed=2, noise=False)
    gpu = render_views(f, CameraRig.nuscenes((45, 80), device="cuda"), CANVAS, seed=2, noise=False)
    assert gpu["images"].device.type == "cuda"
    # same scene: identical boxes, images equal up to float32 arithmetic order
    assert torch.equal(cpu["occluders"], gpu["occluders"])
    assert float((gpu["images"].cpu() - cpu["images"]).abs().mean()) < 1e-3


AV2_LOG = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"


@pytest.mark.skipif(not AV2_LOG.exists(), reason=f"Argoverse 2 sample log not found at {AV2_LOG}")
def test_real_av2_geometry_with_av2_rig():
    """A real Argoverse 2 map frame (geomap.data) painted and seen by the real AV2 ring cameras:
    the lifted road matches the painted one near the car."""
    import itertools

    from geomap.data import av2_frames
    frame = next(itertools.islice(av2_frames(AV2_LOG), 2, None))
    assert len(frame.gt) > 3
    rig = CameraRig.from_av2(AV2_LOG, image_size=(194, 256))
    out = render_views(frame, rig, CANVAS, seed=0, occluders=False, noise=False)
    bev, cov = lift_to_bev(out["images"], rig, CANVAS)
    xy = CANVAS.pixel_centres()
    m = cov[0].bool() & (xy.norm(dim=-1) < 12)
    assert int(m.sum()) > 2000
    assert float((bev - out["bev_texture"]).abs()[:, m].mean()) < 0.05
