"""The ground measured from a LiDAR sweep (geomap.bev.ground_from_points) against a slow,
loop-by-loop reference, hand cases and the synthetic world's true relief."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from geomap.bev import cell_lows, ground_from_points
from geomap.render.canvas import Canvas


def reference_lows(points, canvas):
    """Per cell the lowest z, one point at a time."""
    H, W = canvas.size
    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    out = [[math.inf] * W for _ in range(H)]
    for x, y, z in np.asarray(points, dtype=np.float64)[:, :3]:
        j, i = math.floor((x - x0) / (x1 - x0) * W), math.floor((y - y0) / (y1 - y0) * H)
        if 0 <= i < H and 0 <= j < W:
            out[i][j] = min(out[i][j], z)
    return np.array(out)


def reference_plane(values, weights, sigma):
    """A cell at a time: the weighted least-squares plane through the cells around it (Gaussian
    weights, ``sigma`` = (rows, columns) in cells, truncated at 4 sigma, scipy's ``gaussian_filter`` default; no data outside the grid;
    the slopes' ridge of the module), read at the cell; ``None`` where the weight is too small."""
    from geomap.bev.lidar_ground import MIN_WEIGHT, RIDGE

    H, W = values.shape
    ri, rj = int(4.0 * sigma[0] + 0.5), int(4.0 * sigma[1] + 0.5)
    ki = np.array([math.exp(-0.5 * (a / sigma[0]) ** 2) for a in range(-ri, ri + 1)])
    kj = np.array([math.exp(-0.5 * (b / sigma[1]) ** 2) for b in range(-rj, rj + 1)])
    ki, kj = ki / ki.sum(), kj / kj.sum()
    out = np.full((H, W), np.nan)
    for i in range(H):
        for j in range(W):
            rows, zs, ws = [], [], []
            for a in range(-ri, ri + 1):
                for b in range(-rj, rj + 1):
                    ii, jj = i + a, j + b
                    if 0 <= ii < H and 0 <= jj < W and weights[ii, jj] > 0:
                        rows.append([1.0, a, b])
                        zs.append(values[ii, jj])
                        ws.append(ki[a + ri] * kj[b + rj])
            s0 = sum(ws)
            if s0 <= MIN_WEIGHT * ki[ri] * kj[rj]:
                continue
            A, z, w = np.array(rows), np.array(zs), np.array(ws)
            normal = A.T @ (w[:, None] * A) + np.diag([0.0, sigma[0] ** 2, sigma[1] ** 2]) * RIDGE * s0
            out[i, j] = np.linalg.solve(normal, A.T @ (w * z))[0]
    return out


def reference_ground(points, canvas, sigma_m=2.8125, tol=0.05, iterations=3):
    H, W = canvas.size
    sigma = (sigma_m * H / (canvas.y_range[1] - canvas.y_range[0]), sigma_m * W / (canvas.x_range[1] - canvas.x_range[0]))
    lows = reference_lows(points, canvas)
    seen = np.isfinite(lows)
    if not seen.any():
        return np.zeros(canvas.size)
    vals = np.where(seen, lows, 0.0)
    surf = reference_plane(vals, seen, sigma)
    for _ in range(iterations):
        keep = seen & (vals <= np.nan_to_num(surf, nan=-np.inf) + tol)
        surf = reference_plane(vals, keep, sigma)
    ki, kj = np.nonzero(np.isfinite(surf))
    out = surf.copy()
    for i in range(H):  # the nearest fitted cell (ties: any of them; the cases below have none)
        for j in range(W):
            if not np.isfinite(surf[i, j]):
                n = np.argmin((ki - i) ** 2 + (kj - j) ** 2)
                out[i, j] = surf[ki[n], kj[n]]
    return out


def _random_points(n, rng, canvas, z):
    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    x = rng.uniform(x0 - 3, x1 + 3, n)  # some off the canvas
    y = rng.uniform(y0 - 3, y1 + 3, n)
    return np.stack([x, y, z(x, y, rng), rng.uniform(0, 255, n)], 1)


def test_cell_lows_match_the_point_by_point_reference():
    rng = np.random.default_rng(0)
    cv = Canvas().resized(12, 6)
    pts = _random_points(400, rng, cv, lambda x, y, r: r.normal(0, 1, len(x)))
    got = cell_lows(pts, cv)
    want = reference_lows(pts, cv)
    assert np.array_equal(np.isinf(got), np.isinf(want)) and np.isinf(got).any()  # empty cells stay inf
    assert np.allclose(got[np.isfinite(got)], want[np.isfinite(want)], atol=0, rtol=0)


@pytest.mark.parametrize("sigma,iterations", [(5.0, 0), (8.0, 3), (3.5, 2)])
def test_ground_matches_the_slow_reference_on_random_sweeps(sigma, iterations):
    rng = np.random.default_rng(int(sigma) + iterations)
    cv = Canvas().resized(10, 6)
    # a sloped road, with a share of the returns on objects up to 2 m above it
    pts = _random_points(150, rng, cv, lambda x, y, r: 0.03 * x - 0.02 * y + (r.random(len(x)) < 0.3) * r.uniform(0, 2, len(x)))
    got = ground_from_points(torch.from_numpy(pts), cv, sigma_m=sigma, iterations=iterations)
    want = reference_ground(pts, cv, sigma, 0.05, iterations)
    assert got.dtype == torch.float32 and got.shape == (10, 6)
    assert np.allclose(got.numpy(), want, atol=1e-5)


def test_far_cells_take_the_nearest_known_height():
    cv = Canvas().resized(16, 8)  # 3.75 m cells; one return in the first cell only
    got = ground_from_points(np.array([[-14.0, -29.0, 0.7]]), cv, sigma_m=2.0)
    assert torch.allclose(got, torch.full((16, 8), 0.7))
    assert np.allclose(got.numpy(), reference_ground(np.array([[-14.0, -29.0, 0.7]]), cv, 2.0), atol=1e-6)


def test_objects_above_a_flat_road_are_not_its_ground():
    rng = np.random.default_rng(3)
    cv = Canvas().resized(32, 16)
    pts = _random_points(6000, rng, cv, lambda x, y, r: np.full(len(x), -0.25))
    boxes = np.stack([rng.uniform(-10, 10, 1500), rng.uniform(-20, 20, 1500), rng.uniform(0.2, 1.8, 1500)], 1)
    got = ground_from_points(np.concatenate([pts[:, :3], boxes]), cv)  # cars, poles: returns 0.45-2 m up
    assert float((got + 0.25).abs().max()) < 1e-6


def test_a_sloped_road_is_recovered():
    rng = np.random.default_rng(4)
    cv = Canvas().resized(32, 16)
    plane = lambda x, y, r: 0.04 * y + 0.01 * x  # noqa: E731
    got = ground_from_points(_random_points(20000, rng, cv, plane), cv)
    c = cv.pixel_centres(dtype=torch.float64)
    want = plane(c[..., 0].numpy(), c[..., 1].numpy(), None)
    assert np.abs(got.numpy() - want).max() < 0.06  # the cells' lowest returns, about half a cell down-slope


def test_no_point_on_the_canvas_is_the_flat_ground():
    cv = Canvas().resized(8, 4)
    assert torch.equal(ground_from_points(np.zeros((0, 3)), cv), torch.zeros(8, 4))
    assert torch.equal(ground_from_points(np.array([[100.0, 0.0, 3.0]]), cv), torch.zeros(8, 4))


def test_bad_input_is_refused_with_the_argument_named():
    cv = Canvas().resized(8, 4)
    with pytest.raises(ValueError, match=r"points: expected shape \(N, >=3\)"):
        ground_from_points(np.zeros((5, 2)), cv)
    with pytest.raises(ValueError, match="points: expected finite"):
        ground_from_points(np.array([[0.0, 0.0, np.nan]]), cv)
    with pytest.raises(TypeError, match="points: expected a"):
        ground_from_points([[0.0, 0.0, 0.0]], cv)
    with pytest.raises(ValueError, match="sigma_m"):
        ground_from_points(np.zeros((1, 3)), cv, sigma_m=0)
    with pytest.raises(ValueError, match=r"sigma_m: 0\.01 m is"):
        ground_from_points(np.zeros((1, 3)), cv, sigma_m=0.01)
    with pytest.raises(ValueError, match="tolerance_m"):
        ground_from_points(np.zeros((1, 3)), cv, tolerance_m=-1.0)
    with pytest.raises(ValueError, match="iterations"):
        ground_from_points(np.zeros((1, 3)), cv, iterations=1.5)


def test_the_synthetic_sweep_measures_the_worlds_relief():
    """A sweep of the rich non-flat world: its ground within a third of the flat guess's error."""
    from geomap.data import MapElement, MapFrame
    from geomap.engine.inputs import InputBuilder
    from geomap.sim import Appearance

    frame = MapFrame(gt=[MapElement(2, [[7.0, -30.0], [7.0, 30.0]]), MapElement(2, [[-7.0, -30.0], [-7.0, 30.0]]),
                         MapElement(0, [[0.0, -30.0], [0.0, 30.0]])])
    b = InputBuilder("camera", Canvas().resized(128, 64), image_size=(16, 28), relief=1.0,
                     appearance=Appearance.rich(), ground_height=True, ground_source="lidar")
    err, flat = [], []
    for seed in (1, 2):
        truth = b.ground_heights(frame, seed)
        got = b.sample(frame, seed)["ground_height"]
        err.append(float((got - truth).abs().mean()))
        flat.append(float(truth.abs().mean()))
    assert np.mean(flat) > 0.1 and np.mean(err) < np.mean(flat) / 2.5, (err, flat)
