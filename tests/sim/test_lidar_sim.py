"""Synthetic LiDAR: analytic ranges on a flat plane, curbs, vehicles, paint intensity, noise."""
import math

import numpy as np
import pytest

from geomap.sim.lidar import (SURFACES, LidarConfig, beam_directions, build_lidar_scene, marking_mask,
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
    pts = simulate_sweep(scene.world, cfg, meshes=scene)  # the meshes of the scene, read once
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
    with pytest.raises(TypeError, match="meshes: expected a LidarScene"):
        simulate_sweep(MapFrame(), meshes=3)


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


# -- a non-flat ground ----------------------------------------------------------------------
from geomap.sim.lidar import _cast  # noqa: E402
from geomap.sim.relief import GroundRelief  # noqa: E402


def _curvature_bound(relief: GroundRelief) -> float:
    """Largest spectral norm of the height field's Hessian, from its formula: a hill
    ``a sin(k.x + p)`` has Hessian ``-a sin(.) k k^T`` (norm <= a |k|^2), the crown
    ``-c (sqrt(x^2 + 1) - 1)`` has ``d2/dx2 = -c / (x^2 + 1)^1.5`` (<= c), the grade none."""
    return sum(a * (kx * kx + ky * ky) for a, kx, ky, _ in relief.hills) + relief.crown


def _p1_bound(m: float, a: float, b: float) -> float:
    """Error bound of linear interpolation on a right triangle with legs ``a``, ``b``: with
    barycentric weights l_i, f(p) - sum l_i f(x_i) = -1/2 sum l_i (x_i - p)^T H (x_i - p), and
    sum l_i |x_i - p|^2 = R^2 - |p - c|^2 <= R^2 (circumcentre c, radius R = hypotenuse / 2)."""
    return 0.5 * m * (a * a + b * b) / 4


def _down(scene, xy, z0=60.0):
    """Vertical rays from ``z0`` at ``xy`` (n, 2): hit z (nan where none) and surface kind."""
    xy = np.asarray(xy, np.float64)
    z, kind = np.full(len(xy), np.nan), np.full(len(xy), -1)
    for i, p in enumerate(xy):  # one ray at a time: the origin differs per ray
        ray, loc, tri = _cast(scene.mesh, np.array([p[0], p[1], z0]), np.array([[0.0, 0.0, -1.0]]))
        if len(ray):
            z[i], kind[i] = loc[0, 2], scene.face_kind[tri[0]]
    return z, kind


def _height(relief, xy):
    import torch

    return relief.height(torch.as_tensor(np.asarray(xy, np.float64))).numpy()


def test_relief_ground_is_the_cameras_height_field():
    cfg = _clean(ground_step=1.0)
    relief = GroundRelief.from_seed(3, 1.0)
    scene = build_lidar_scene(MapFrame(), cfg, seed=3, relief=1.0)  # strength + seed, as the cameras
    rng = np.random.default_rng(0)
    xy = rng.uniform(-60, 60, (200, 2))
    z, kind = _down(scene, xy)
    want = _height(relief, xy)
    tol = _p1_bound(_curvature_bound(relief), 1.0, 1.0) + 1e-6
    assert (kind == SURFACES.index("ground")).all()
    assert np.abs(want).max() > 0.3  # the relief is not flat here
    assert np.abs(z - want).max() <= tol, (np.abs(z - want).max(), tol)
    # on the mesh vertices (every metre from -80 m) the height is exact
    grid = np.array([[-7.0, 12.0], [31.0, -45.0], [0.0, 0.0], [55.0, 60.0]])
    zg, _ = _down(scene, grid)
    np.testing.assert_allclose(zg, _height(relief, grid), atol=1e-6)
    # a coarser mesh is further off than the fine one somewhere, within its own bound
    coarse = build_lidar_scene(MapFrame(), _clean(ground_step=4.0), seed=3, relief=relief)
    zc, _ = _down(coarse, xy)
    assert np.abs(zc - want).max() > np.abs(z - want).max()
    assert np.abs(zc - want).max() <= _p1_bound(_curvature_bound(relief), 4.0, 4.0) + 1e-6


def test_planar_grade_beams_are_analytic():
    # a planar relief is represented exactly: the range of every beam solves o + t d on z = gx x + gy y
    gx, gy = 0.03, -0.02
    cfg = _clean(beams=4, elevations=(-25.0, -12.0, -6.0, -3.0), azimuth_step_deg=7.5, ground_step=2.0)
    pts = simulate_sweep(MapFrame(), cfg, relief=GroundRelief(grade=(gx, gy)))
    o = np.array(cfg.position)
    ring = pts[:, 4].astype(int)
    d = (pts[:, :3] - o) / np.linalg.norm(pts[:, :3] - o, axis=1, keepdims=True)
    t = (gx * o[0] + gy * o[1] - o[2]) / (d[:, 2] - gx * d[:, 0] - gy * d[:, 1])
    np.testing.assert_allclose(np.linalg.norm(pts[:, :3] - o, axis=1), t, rtol=1e-5)
    np.testing.assert_allclose(pts[:, 2], gx * pts[:, 0] + gy * pts[:, 1], atol=2e-4)
    # which beams return: the analytic range of every nominal firing within [min_range, max_range]
    dn, rn = beam_directions(cfg)
    tn = (gx * o[0] + gy * o[1] - o[2]) / (dn[:, 2] - gx * dn[:, 0] - gy * dn[:, 1])
    ok = (tn >= cfg.min_range) & (tn <= cfg.max_range)
    assert len(pts) == ok.sum() < 4 * 48  # rising to the right, falling ahead: some -3 deg beams pass 70 m
    assert np.bincount(ring, minlength=4).tolist() == np.bincount(rn[ok], minlength=4).tolist()
    flat = simulate_sweep(MapFrame(), cfg)
    assert len(flat) == 4 * 48


def test_relief_zero_is_the_flat_scene():
    frame = MapFrame(gt=[MapElement(2, [[6.0, -30.0], [6.0, 30.0]]), MapElement(2, [[-6.0, -30.0], [-6.0, 30.0]]),
                         MapElement(0, [[0.0, -30.0], [0.0, 30.0]])])
    cfg = LidarConfig(beams=8, azimuth_step_deg=2.0)
    base = simulate_sweep(frame, cfg, seed=4)
    np.testing.assert_array_equal(simulate_sweep(frame, cfg, seed=4, relief=0.0), base)
    assert len(build_lidar_scene(frame, cfg, seed=4, relief=0).mesh.faces) == \
        len(build_lidar_scene(frame, cfg, seed=4).mesh.faces)
    # the height-field path with a flat GroundRelief agrees with the plane and boxes (mitred vs
    # overlapping kerb joints and the boxes' corners aside)
    mesh_path = simulate_sweep(frame, cfg, seed=4, relief=GroundRelief())
    assert len(mesh_path) == len(base)
    close = np.abs(mesh_path[:, :3] - base[:, :3]).max(1) < 1e-3
    assert close.mean() > 0.99
    with pytest.raises(ValueError, match="relief"):
        build_lidar_scene(frame, cfg, relief=-1.0)


def test_curbs_vehicles_and_poles_stand_on_the_relief():
    relief = GroundRelief.from_seed(8, 1.5)
    cfg = _clean(num_vehicles=4, pole_spacing=10.0, ground_step=1.0)
    frame = MapFrame(gt=[MapElement(2, [[5.0, -30.0], [5.0, 30.0]]), MapElement(2, [[-5.0, -30.0], [-4.0, 0.0], [-5.0, 30.0]])])
    scene = build_lidar_scene(frame, cfg, seed=8, relief=relief)
    m = _curvature_bound(relief)
    ys = np.linspace(-29.0, 29.0, 59)
    top = np.stack([np.full_like(ys, 5.0), ys], 1)
    z, kind = _down(scene, top)
    assert (kind == SURFACES.index("curb")).all()
    # the kerb top follows ground + 0.15 m (strip triangles 0.3 m x <= 1 m, ground triangles 1 m x 1 m)
    tol = _p1_bound(m, 0.3, 1.0) + 1e-6
    np.testing.assert_allclose(z, _height(relief, top) + 0.15, atol=tol)
    assert np.ptp(z) > 0.3  # it does follow the relief
    beside = top + [0.5, 0.0]  # next to the kerb: the ground, no gap under the kerb's side
    zb, kb = _down(scene, beside)
    assert (kb == SURFACES.index("ground")).all()
    np.testing.assert_allclose(zb, _height(relief, beside), atol=_p1_bound(m, 1.0, 1.0) + 1e-6)
    kerb = scene.mesh.vertices[np.unique(scene.mesh.faces[scene.face_kind == SURFACES.index("curb")])]
    assert (kerb[:, 2] <= _height(relief, kerb[:, :2]) + 0.15 + 1e-9).all()
    assert (kerb[:, 2] >= _height(relief, kerb[:, :2]) - 0.1 - 1e-9).all()
    # vehicles and poles: bottom at the ground height of their centre
    for kind_name, n in (("vehicle", 4), ("pole", None)):
        f = scene.mesh.faces[scene.face_kind == SURFACES.index(kind_name)]
        v = scene.mesh.vertices[np.unique(f)]
        assert len(v) and (n is None or len(scene.boxes) == n)
    for x, y, *_ in scene.boxes:
        zc, kc = _down(scene, [[x, y]])
        assert kc[0] == SURFACES.index("vehicle")
        h = scene.boxes[np.argmin(np.hypot(scene.boxes[:, 0] - x, scene.boxes[:, 1] - y)), 5]
        np.testing.assert_allclose(zc[0], _height(relief, [x, y]) + h, atol=1e-6)
