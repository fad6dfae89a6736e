"""Synthetic LiDAR: analytic ranges on a flat plane, curbs, vehicles, paint intensity, noise."""
import math

import numpy as np
import pytest

from geomap.bev.lidar_sim import (SURFACES, LidarConfig, beam_directions, build_lidar_scene, marking_mask,
                                  simulate_sweep)
from geomap.data import MapElement, MapFrame
from geomap.render import Canvas

H = 1.84  # default sensor height


def _clean(**kw):
    base = dict(dropout=0.0, range_noise_m=0.0, intensity_noise=0.0, num_vehicles=0, pole_spacing=0.0)
    base.update(kw)
    return LidarConfig(**base)


def test_beam_directions_pattern():
    d, ring = beam_directions(LidarConfig(beams=3, elevation_deg=(-20, 10), azimuth_step_deg=1.0))
    assert d.shape == (3 * 360, 3) and ring.tolist() == [0] * 360 + [1] * 360 + [2] * 360
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    el = np.degrees(np.arcsin(d[:, 2]))
    np.testing.assert_allclose(el[::360], [-20, -5, 10], atol=1e-9)
    # azimuth 90 degrees = counter-clockwise from forward = towards -x
    np.testing.assert_allclose(d[90], [-math.cos(math.radians(20)), 0, -math.sin(math.radians(20))], atol=1e-12)


def test_flat_plane_ranges_are_analytic_per_beam():
    el = (-30.0, -20.0, -10.0, -5.0, -1.0, 0.0, 5.0)
    cfg = _clean(beams=len(el), elevations=el, azimuth_step_deg=2.0)
    pts = simulate_sweep(MapFrame(), cfg)
    o = np.array(cfg.position)
    r = np.linalg.norm(pts[:, :3] - o, axis=1)
    ring = pts[:, 4].astype(int)
    for k, e in enumerate(el):
        sel = ring == k
        want = H / math.sin(math.radians(-e)) if e < 0 else math.inf
        if want <= cfg.max_range:
            assert sel.sum() == 180  # every firing returns
            np.testing.assert_allclose(r[sel], want, rtol=2e-5)
        else:  # beyond the range limit (e = -1 deg: 105 m) or never meets the ground
            assert sel.sum() == 0
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=2e-4)


def test_curb_top_hit_analytic():
    # a curb along x = 5 (0.3 m wide, 0.15 m high); the beam that lands on its top centre
    e = -math.degrees(math.atan((H - 0.15) / 5.0))
    cfg = _clean(beams=1, elevations=(e,), azimuth_step_deg=90.0)
    frame = MapFrame(gt=[MapElement(2, [[5.0, -30.0], [5.0, 30.0]])])
    pts = simulate_sweep(frame, cfg)
    right = pts[np.argmax(pts[:, 0])]
    np.testing.assert_allclose(right[:3], [5.0, 0.94, 0.15], atol=2e-4)
    others = pts[pts[:, 0] < 4]
    np.testing.assert_allclose(others[:, 2], 0.0, atol=2e-4)
    assert len(others) == 3
    scene = build_lidar_scene(frame, cfg)
    assert set(SURFACES[k] for k in np.unique(scene.face_kind)) == {"ground", "curb"}


def test_vehicle_points_lie_on_the_boxes():
    frame = MapFrame(gt=[MapElement(0, [[1.75, -30.0], [1.75, 30.0]]), MapElement(0, [[-1.75, -30.0], [-1.75, 30.0]])])
    cfg = _clean(num_vehicles=4, azimuth_step_deg=1.0)
    scene = build_lidar_scene(frame, cfg, seed=3)
    assert len(scene.boxes) >= 1
    pts = simulate_sweep(frame, cfg, seed=3, scene=scene)
    high = pts[pts[:, 2] > 0.05]
    assert len(high) > 20
    # every raised return is on the surface of one of the boxes (distance to its boundary ~ 0)
    best = np.full(len(high), np.inf)
    for x, y, yaw, length, width, height in scene.boxes:
        c, s = math.cos(yaw), math.sin(yaw)
        d = high[:, :2] - [x, y]
        u = d[:, 0] * c + d[:, 1] * s  # width axis
        v = -d[:, 0] * s + d[:, 1] * c  # length axis
        q = np.stack([np.abs(u) - width / 2, np.abs(v) - length / 2, np.abs(high[:, 2] - height / 2) - height / 2], 1)
        outside = np.linalg.norm(np.maximum(q, 0), axis=1)
        inside = np.minimum(q.max(1), 0)
        best = np.minimum(best, np.abs(outside + inside))
    assert best.max() < 1e-3


def test_paint_returns_brighter():
    frame = MapFrame(gt=[MapElement(0, [[2.0, -30.0], [2.0, 30.0]]),
                         MapElement(1, [[-6.0, 8.0], [6.0, 8.0], [6.0, 11.0], [-6.0, 11.0], [-6.0, 8.0]])])
    cfg = _clean(azimuth_step_deg=0.2)
    pts = simulate_sweep(frame, cfg)
    ground = pts[np.abs(pts[:, 2]) < 1e-3]
    on_line = ground[(np.abs(ground[:, 0] - 2.0) < 0.04) & (np.abs(ground[:, 1]) < 25)]
    asphalt = ground[(np.abs(ground[:, 0] - 2.0) > 0.5) & ((ground[:, 1] < 7.0) | (ground[:, 1] > 12.0))]
    assert len(on_line) > 10
    # reflectivity 0.55 on paint, 0.08 on asphalt, same incidence law
    assert on_line[:, 3].mean() > 5 * asphalt[:, 3].mean()
    assert 0 <= pts[:, 3].min() and pts[:, 3].max() <= 255
    crossing = ground[(np.abs(ground[:, 0]) < 5.5) & (ground[:, 1] > 8.2) & (ground[:, 1] < 10.8)]
    bright = crossing[:, 3] > 3 * asphalt[:, 3].mean()
    assert 0.3 < bright.mean() < 0.7  # stripes: about half of the crossing is painted


def test_marking_mask_dashes_and_stripes():
    canvas = Canvas().resized(1200, 600)  # 0.05 m
    line = [[0.0, -30.0], [0.0, 30.0]]
    solid = marking_mask(MapFrame(gt=[MapElement(0, line)]), canvas)
    dashed = marking_mask(MapFrame(gt=[MapElement(0, line)], meta={"divider_style": ["dashed"]}), canvas)
    col = 300  # x in [0, 0.05): on the line
    assert solid[:, col].mean() > 0.95
    assert abs(dashed[:, col].mean() - 3.0 / 8.0) < 0.03  # 3 m dash, 5 m gap
    double = marking_mask(MapFrame(gt=[MapElement(0, line)], meta={"divider_style": ["double_solid"]}), canvas)
    assert double[600, col] < 0.1 and double[600, 300 + 3] > 0.5 and double[600, 300 - 4] > 0.5  # +-0.15 m
    boundary = marking_mask(MapFrame(gt=[MapElement(2, line)]), canvas)
    assert boundary.max() == 0.0  # curbs are geometry, not paint


def test_seeded_and_noise_statistics():
    frame = MapFrame(gt=[MapElement(0, [[1.75, -30.0], [1.75, 30.0]])])
    cfg = LidarConfig(azimuth_step_deg=1.0)
    a, b = simulate_sweep(frame, cfg, seed=5), simulate_sweep(frame, cfg, seed=5)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, simulate_sweep(frame, cfg, seed=6))
    # dropout: binomial count; range noise: std of the residual to the analytic range
    el = (-20.0,)
    n_az = 3600
    noisy = LidarConfig(beams=1, elevations=el, azimuth_step_deg=0.1, dropout=0.3, range_noise_m=0.05,
                        num_vehicles=0, pole_spacing=0)
    p = simulate_sweep(MapFrame(), noisy, seed=1)
    sd = math.sqrt(n_az * 0.3 * 0.7)
    assert abs(len(p) - 0.7 * n_az) < 4 * sd
    res = np.linalg.norm(p[:, :3] - np.array(noisy.position), axis=1) - H / math.sin(math.radians(20))
    assert abs(res.mean()) < 4 * 0.05 / math.sqrt(len(p))
    assert abs(res.std() - 0.05) < 0.004


def test_range_limits():
    cfg = _clean(beams=2, elevations=(-20.0, -10.0), azimuth_step_deg=10.0, max_range=8.0)
    pts = simulate_sweep(MapFrame(), cfg)  # -20: 5.38 m kept, -10: 10.6 m beyond the limit
    assert set(pts[:, 4].tolist()) == {0.0}
    pts = simulate_sweep(MapFrame(), _clean(beams=1, elevations=(-20.0,), azimuth_step_deg=10.0, min_range=6.0))
    assert len(pts) == 0 and pts.shape == (0, 5)


def test_errors():
    with pytest.raises(ValueError, match="beams"):
        LidarConfig(beams=0)
    with pytest.raises(ValueError, match="elevations"):
        LidarConfig(beams=2, elevations=(1.0,))
    with pytest.raises(ValueError, match="dropout"):
        LidarConfig(dropout=1.0)
    with pytest.raises(ValueError, match="min_range"):
        LidarConfig(min_range=10, max_range=5)
    with pytest.raises(TypeError, match="frame"):
        simulate_sweep("not a frame")
    with pytest.raises(ValueError, match="class id 9"):
        simulate_sweep(MapFrame(gt=[MapElement(9, [[0, 0], [1, 1]])]))
    with pytest.raises(TypeError, match="scene"):
        simulate_sweep(MapFrame(), scene=3)


def test_views_cli_draws_the_sweep(tmp_path):
    import cv2

    from geomap.cli import main

    out = tmp_path / "views"
    assert main(["views", "--seed", "3", "--out", str(out), "--image-size", "64", "112",
                 "--canvas-size", "120", "60", "--quiet"]) == 0
    bev = cv2.imread(str(out / "lidar_bev.png"))
    assert bev.shape == (120, 60, 3) and (bev.sum(-1) > 0).mean() > 0.2  # points over much of the canvas
    # no returns under the sensor (x = 0, y = 0.94: row 57, column 30 of the forward-up image; 0.5 m pixels):
    assert bev[55:61, 27:33].sum() == 0  # the lowest beam meets the road 3.1 m away
    for name in ("CAM_FRONT", "CAM_BACK"):
        lid, cam = cv2.imread(str(out / f"lidar_{name}.png")), cv2.imread(str(out / f"cam_{name}.png"))
        assert lid.shape == cam.shape and (np.abs(lid.astype(int) - cam).sum(-1) > 0).mean() > 0.02
    assert main(["views", "--seed", "3", "--out", str(tmp_path / "n"), "--image-size", "64", "112",
                 "--canvas-size", "120", "60", "--quiet", "--no-lidar"]) == 0
    assert not (tmp_path / "n" / "lidar_bev.png").exists()
