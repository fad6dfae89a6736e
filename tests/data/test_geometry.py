"""resample_polyline, equivalent_permutations, frames and shapely clipping (MapTR protocol)."""
import math

import numpy as np
import pytest
import shapely
import torch
from shapely.geometry import LinearRing, LineString, Polygon

from geomap.data import (area_boundaries, city_to_bev, clip_lines, clip_polygons, equivalent_permutations,
                         extract_local_map, is_closed, num_permutations, resample_polyline, shifted_variants)
from geomap.render.canvas import Canvas


def _random_polyline(rng, p):
    return np.cumsum(rng.normal(size=(p, 2)) * 3.0, axis=0)


class TestResample:
    def test_smoke(self):
        out = resample_polyline(np.array([[0.0, 0.0], [10.0, 0.0]]), n=6)
        np.testing.assert_allclose(out, [[0, 0], [2, 0], [4, 0], [6, 0], [8, 0], [10, 0]])

    @pytest.mark.parametrize("p", [2, 3, 7, 30])
    def test_matches_shapely_interpolate(self, p):
        # MapTR's fixed_num_sampled_points: LineString.interpolate at linspace(0, length, n)
        rng = np.random.default_rng(p)
        for _ in range(5):
            pts = _random_polyline(rng, p)
            line = LineString(pts)
            ref = np.array([line.interpolate(d).coords[0] for d in np.linspace(0, line.length, 20)])
            np.testing.assert_allclose(resample_polyline(pts, 20), ref, atol=1e-9)

    def test_equal_spacing_and_endpoints(self):
        rng = np.random.default_rng(0)
        pts = _random_polyline(rng, 12)
        out = resample_polyline(pts, 50)
        assert out[0].tolist() == pts[0].tolist() and out[-1].tolist() == pts[-1].tolist()
        # consecutive samples lie on the line; chord <= arc step, and equals it on straight runs
        step = LineString(pts).length / 49
        chords = np.hypot(*np.diff(out, axis=0).T)
        assert (chords <= step + 1e-9).all() and np.median(chords) > 0.9 * step

    def test_closed_ring_stays_closed(self):
        ring = np.array([[0, 0], [4, 0], [4, 2], [0, 2], [0, 0]], dtype=float)
        out = resample_polyline(ring, 13)  # perimeter 12: one sample per metre
        assert is_closed(out)
        np.testing.assert_allclose(out[:5], [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0]], atol=1e-12)

    def test_degenerate(self):
        np.testing.assert_array_equal(resample_polyline([[1.0, 2.0]], 4), [[1, 2]] * 4)
        np.testing.assert_array_equal(resample_polyline([[1.0, 2.0], [1.0, 2.0]], 3), [[1, 2]] * 3)
        # repeated interior vertex is ignored
        out = resample_polyline([[0, 0], [1, 0], [1, 0], [2, 0]], 5)
        np.testing.assert_allclose(out[:, 0], [0, 0.5, 1, 1.5, 2])

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_torch_in_torch_out(self, dtype):
        t = torch.tensor([[0.0, 0.0], [0.0, 3.0]], dtype=dtype)
        out = resample_polyline(t, 4)
        assert isinstance(out, torch.Tensor) and out.dtype == dtype
        torch.testing.assert_close(out[:, 1], torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=dtype))

    def test_exception(self):
        with pytest.raises(ValueError, match=r"points: expected shape \(P, 2\), got shape \(3, 3\)"):
            resample_polyline(np.zeros((3, 3)))
        with pytest.raises(ValueError, match="at least 1 point"):
            resample_polyline(np.zeros((0, 2)))
        with pytest.raises(ValueError, match="finite"):
            resample_polyline([[0, 0], [np.nan, 1]])
        with pytest.raises(ValueError, match="n: expected an int >= 1"):
            resample_polyline([[0, 0], [1, 1]], 0)
        with pytest.raises(TypeError, match="n: expected an int"):
            resample_polyline([[0, 0], [1, 1]], 2.5)


def _roll_resampled_shifts(pts):
    """Cyclic shifts of already-resampled ring points (MapTR's shift_..._v1 loop; geomap's
    ``resampled`` pattern), written as that loop."""
    if (pts[0] == pts[-1]).all():
        to_shift = pts[:-1]
        out = []
        for i in range(len(pts) - 1):
            s = np.roll(to_shift, i, axis=0)
            out.append(np.concatenate([s, s[:1]], axis=0))
        return np.stack(out)
    return np.stack([pts, pts[::-1]])


def _maptr_shifts_shapely(ring, n, reverse=False):
    """MapTR's shift_fixed_num_sampled_points_v2 / _v3 (before its random subset), written as
    its loop: roll the original distinct vertices, re-close, shapely interpolate at
    linspace(0, length, n)."""
    distinct = np.asarray(ring, dtype=float)[:-1]
    length = LineString(ring).length
    out = []
    for base in ([distinct] + ([distinct[::-1]] if reverse else [])):
        for i in range(len(distinct)):
            s = np.roll(base, i, axis=0)
            line = LineString(np.concatenate([s, s[:1]]))
            out.append([line.interpolate(d).coords[0] for d in np.linspace(0, length, n)])
    return np.asarray(out)


class TestShiftedVariants:
    RECT = [[0.0, 0.0], [3.0, 0.0], [3.0, 6.0], [0.0, 6.0], [0.0, 0.0]]  # 3 x 6 m, 4 vertices

    def test_rectangle_v2_has_four_start_points(self):
        out = shifted_variants(self.RECT, 20, closed=True, pattern="v2")
        assert out.shape == (4, 20, 2)
        np.testing.assert_allclose(out, _maptr_shifts_shapely(self.RECT, 20), atol=1e-12)
        # the variants start at the four corners ...
        assert sorted(map(tuple, out[:, 0])) == [(0, 0), (0, 6), (3, 0), (3, 6)]
        # ... three of which are not among the starts of the resampled-ring shifts
        ours = equivalent_permutations(resample_polyline(self.RECT, 20), closed=True)
        starts = {tuple(np.round(p, 9)) for p in ours[:, 0]}
        assert sum(tuple(np.round(c, 9)) not in starts for c in out[:, 0]) == 3
        ring = LinearRing(self.RECT)
        for v in out:  # closed, every point on the rectangle, 18 / 19 m apart along it from the corner
            assert is_closed(v) and max(ring.distance(shapely.Point(p)) for p in v) < 1e-12
            start = ring.project(shapely.Point(v[0]))
            arc = [(ring.project(shapely.Point(p)) - start) % 18.0 for p in v[1:-1]]
            np.testing.assert_allclose(arc, np.arange(1, 19) * 18.0 / 19, atol=1e-9)

    def test_rectangle_v3_adds_reversed_ring(self):
        out = shifted_variants(self.RECT, 20, closed=True, pattern="v3")
        assert out.shape == (8, 20, 2)
        np.testing.assert_allclose(out, _maptr_shifts_shapely(self.RECT, 20, reverse=True), atol=1e-12)
        # the second half runs the other way round (signed area of opposite sign); MapTR's
        # reversed ring distinct[::-1] starts at the last distinct vertex
        area = lambda v: 0.5 * float(np.sum(v[:-1, 0] * v[1:, 1] - v[1:, 0] * v[:-1, 1]))  # noqa: E731
        assert all(area(v) > 0 for v in out[:4]) and all(area(v) < 0 for v in out[4:])
        np.testing.assert_allclose(out[4, 0], [0.0, 6.0])

    def test_many_vertices_random_subset(self):
        ang = np.linspace(0, 2 * np.pi, 26)[:-1]
        ring = np.concatenate([np.stack([np.cos(ang), 2 * np.sin(ang)], 1), [[1.0, 0.0]]])  # 25 vertices
        full = _maptr_shifts_shapely(ring, 20, reverse=True)                                # (50, 20, 2)
        v2 = shifted_variants(ring, 20, closed=True, pattern="v2", rng=np.random.default_rng(3))
        assert v2.shape == (19, 20, 2)
        idx = np.random.default_rng(3).choice(25, 19, replace=False)  # MapTR: np.random.choice(m, 19, False)
        np.testing.assert_allclose(v2, full[idx], atol=1e-12)
        v3 = shifted_variants(ring, 20, closed=True, pattern="v3", rng=np.random.default_rng(3))
        assert v3.shape == (38, 20, 2)
        np.testing.assert_allclose(v3, np.concatenate([full[idx], full[25 + idx]]), atol=1e-12)
        assert len({v.tobytes() for v in v2}) == 19

    def test_open_line_and_exceptions(self):
        line = [[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]]
        out = shifted_variants(line, 3, closed=False)
        np.testing.assert_allclose(out, [[[0, 0], [4, 0], [4, 4]], [[4, 4], [4, 0], [0, 0]]])
        with pytest.raises(ValueError, match="pattern: expected 'v2' or 'v3'"):
            shifted_variants(self.RECT, 20, pattern="v4")
        with pytest.raises(ValueError, match="closed=True expects a ring"):
            shifted_variants(line, 20, closed=True)

    def test_dataset_v2_targets(self):
        from geomap.data import MapElement, MapFrame, MapDataset
        from geomap.render.canvas import Canvas

        canvas = Canvas()
        frame = MapFrame(gt=[MapElement(1, self.RECT), MapElement(0, [[0.0, -5.0], [0.0, 5.0]])])
        item = MapDataset([frame], perm_pattern="v2")[0]
        assert item["perms"].shape == (2, 19, 20, 2)
        assert item["perm_mask"][0].tolist() == [True] * 4 + [False] * 15
        assert item["perm_mask"][1].tolist() == [True] * 2 + [False] * 17
        ref = canvas.normalize(_maptr_shifts_shapely(self.RECT, 20))
        np.testing.assert_allclose(item["perms"][0, :4].numpy(), ref, atol=1e-6)


class TestEquivalentPermutations:
    def test_open_line(self):
        pts = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]])
        out = equivalent_permutations(pts, closed=False)
        np.testing.assert_array_equal(out, [pts, pts[::-1]])

    def test_matches_roll_loop(self):
        rng = np.random.default_rng(1)
        ring = resample_polyline(np.concatenate([rng.normal(size=(5, 2)), np.zeros((1, 2))])[[0, 1, 2, 3, 4, 0]], 20)
        out = equivalent_permutations(ring, closed=True)
        assert out.shape == (19, 20, 2)
        np.testing.assert_array_equal(out, _roll_resampled_shifts(ring))

    def test_both_orientations(self):
        ring = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=float)
        out = equivalent_permutations(ring, closed=True, both_orientations=True)
        assert out.shape == (8, 5, 2) == (num_permutations(5, True, True), 5, 2)
        np.testing.assert_array_equal(out[:4], _roll_resampled_shifts(ring))
        np.testing.assert_array_equal(out[4], ring[::-1])
        np.testing.assert_array_equal(out[4:], _roll_resampled_shifts(ring[::-1].copy()))
        # every variant is the same set of directed edges, reversed for the second half
        for v in out:
            assert is_closed(v) and {tuple(p) for p in v} == {tuple(p) for p in ring}
        assert len({v.tobytes() for v in out}) == 8

    def test_round_trip_resample_permute(self):
        # each variant resampled again is itself (points already equally spaced)
        ring = resample_polyline(np.array([[0, 0], [6, 0], [6, 3], [0, 3], [0, 0]], dtype=float), 19)
        for v in equivalent_permutations(ring, closed=True, both_orientations=True):
            np.testing.assert_allclose(resample_polyline(v, 19), v, atol=1e-9)

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_torch_keeps_dtype_and_grad(self, dtype):
        ring = torch.tensor([[0, 0], [1, 0], [1, 1], [0, 0]], dtype=dtype, requires_grad=True)
        out = equivalent_permutations(ring, closed=True)
        assert out.dtype == dtype and out.shape == (3, 4, 2)
        np.testing.assert_array_equal(out.detach().double().numpy(), _roll_resampled_shifts(ring.detach().double().numpy()))
        out.sum().backward()
        # each distinct point appears once per variant, the re-closing point once more
        assert ring.grad is not None and float(ring.grad.sum()) > 0

    def test_exception(self):
        with pytest.raises(ValueError, match="closed=True expects a ring"):
            equivalent_permutations([[0, 0], [1, 0], [1, 1]], closed=True)
        with pytest.raises(TypeError, match="closed: expected a bool"):
            equivalent_permutations([[0, 0], [1, 0]], closed="yes")


class TestFrames:
    def test_city_to_bev_hand(self):
        # ego at (100, 50) facing city +y (yaw 90 deg): city (100, 60) is 10 m ahead (bev y = 10);
        # facing +y, city -x is the ego's left, so (95, 50) is 5 m left (bev x = -5).
        pose = np.eye(4)
        pose[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
        pose[:3, 3] = [100, 50, 3]
        out = city_to_bev(np.array([[100.0, 60.0, 3.0], [95.0, 50.0, 3.0], [104.0, 50.0, 3.0]]), pose)
        np.testing.assert_allclose(out, [[0, 10], [-5, 0], [4, 0]], atol=1e-12)

    def test_exception(self):
        with pytest.raises(ValueError, match=r"city_from_ego: expected a 4 x 4 matrix"):
            city_to_bev([[0, 0]], np.eye(3))
        with pytest.raises(ValueError, match=r"points: expected shape \(P, 2\) or \(P, 3\)"):
            city_to_bev(np.zeros((2, 4)), np.eye(4))


class TestClipping:
    canvas = Canvas()

    def test_line_crossing_range_twice_gives_two_pieces(self):
        # a U-shaped line that leaves the range at x = 15 and comes back
        line = [[10, -10], [20, -10], [20, 10], [10, 10]]
        out = clip_lines([line], self.canvas)
        assert len(out) == 2
        got = sorted(p.tolist() for p in out)
        assert got == [[[10.0, -10.0], [15.0, -10.0]], [[15.0, 10.0], [10.0, 10.0]]]

    def test_touching_pieces_are_merged(self):
        a, b = [[0, -10], [0, 0]], [[0, 0], [1, 10]]
        assert len(clip_lines([a, b], self.canvas)) == 1
        assert len(clip_lines([a, b], self.canvas, merge=False)) == 2
        merged = clip_lines([a, b], self.canvas)[0]
        assert LineString(merged).equals(LineString([[0, -10], [0, 0], [1, 10]]))

    def test_outside_and_touching_dropped(self):
        assert clip_lines([[[20, 0], [30, 0]]], self.canvas) == []
        assert clip_lines([[[15, 0], [20, 0]]], self.canvas) == []  # touches the edge in a point
        assert clip_polygons([[[15, 0], [20, 0], [20, 1], [15, 1]]], self.canvas) == []

    def test_polygon_inside_kept_closed_clockwise(self):
        sq = [[0, 0], [2, 0], [2, 2], [0, 2]]  # counter-clockwise input
        (ring,) = clip_polygons([sq], self.canvas)
        assert is_closed(ring) and not LinearRing(ring).is_ccw
        assert Polygon(ring).equals(Polygon(sq))

    def test_polygon_cut_by_range_closed_along_edge(self):
        (ring,) = clip_polygons([[[10, 0], [20, 0], [20, 4], [10, 4]]], self.canvas)
        assert is_closed(ring)
        assert Polygon(ring).equals(Polygon([[10, 0], [15, 0], [15, 4], [10, 4]]))

    def test_polygon_cut_into_two_pieces(self):
        # a U-shaped crossing whose bottom lies beyond y = -30: two closed pieces
        u = [[-5, -40], [5, -40], [5, -20], [3, -20], [3, -35], [-3, -35], [-3, -20], [-5, -20]]
        out = clip_polygons([u], self.canvas)
        assert len(out) == 2 and all(is_closed(r) for r in out)
        assert math.isclose(sum(Polygon(r).area for r in out), 2 * 2 * 10)

    def test_union_of_overlapping_crossings(self):
        a = [[0, 0], [4, 0], [4, 2], [0, 2]]
        b = [[2, 0], [6, 0], [6, 2], [2, 2]]
        assert len(clip_polygons([a, b], self.canvas)) == 2
        (u,) = clip_polygons([a, b], self.canvas, union=True)
        assert math.isclose(Polygon(u).area, 12.0)

    def test_boundaries_of_a_road_strip(self):
        # a vertical road through the whole range: two boundary lines, drivable side on the right
        out = area_boundaries([[[-5, -40], [5, -40], [5, 40], [-5, 40]]], self.canvas)
        got = sorted(p.tolist() for p in out)
        assert got == [[[-5.0, -30.0], [-5.0, 30.0]], [[5.0, 30.0], [5.0, -30.0]]]

    def test_boundaries_union_and_hole(self):
        # two overlapping areas -> one outline; a hole -> an interior ring, counter-clockwise
        a = Polygon([[-10, -10], [0, -10], [0, 10], [-10, 10]])
        b = Polygon([[-1, -10], [10, -10], [10, 10], [-1, 10]], holes=[[[2, -2], [6, -2], [6, 2], [2, 2]]])
        out = area_boundaries([a, b], self.canvas)
        assert len(out) == 2 and all(is_closed(p) for p in out)
        ext, hole = sorted(out, key=lambda p: -Polygon(p).area)
        assert Polygon(ext).equals(Polygon([[-10, -10], [10, -10], [10, 10], [-10, 10]]))
        assert not LinearRing(ext).is_ccw and LinearRing(hole).is_ccw
        assert Polygon(hole).equals(Polygon([[2, -2], [6, -2], [6, 2], [2, 2]]))

    def test_boundary_ring_cut_by_range_merged(self):
        # a square ring cut by the top edge: the remaining three sides form ONE line (the
        # ring's start vertex lies inside, so raw clipping would give two pieces)
        out = area_boundaries([[[0, 20], [0, 40], [10, 40], [10, 20]]], self.canvas)
        assert len(out) == 1
        assert LineString(out[0]).equals(LineString([[0, 30], [0, 20], [10, 20], [10, 30]]))

    def test_extract_local_map_classes(self):
        from geomap.classes import ClassTable
        els = extract_local_map(dividers=[[[0, -50], [0, 50]]], crossings=[[[1, 1], [3, 1], [3, 3], [1, 3]]],
                                areas=[[[-5, -40], [5, -40], [5, 40], [-5, 40]]])
        assert [e.class_id for e in els] == [0, 1, 2, 2]
        only = ClassTable({0: ("boundary", "line")})
        els = extract_local_map(dividers=[[[0, -50], [0, 50]]], areas=[[[-5, -40], [5, -40], [5, 40], [-5, 40]]],
                                classes=only)
        assert [e.class_id for e in els] == [0, 0]
