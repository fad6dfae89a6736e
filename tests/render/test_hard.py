"""geomap.render.hard: OpenCV scanline rasterizers, dilation, batched and bbox-local rendering."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from skimage.morphology import dilation

from geomap.render import dilate_square, hard_polygon, hard_polyline, hard_render, hard_render_local
from geomap.render.hard import to_cv_points

try:
    from skimage.morphology import footprint_rectangle

    def square(k):
        return footprint_rectangle((k, k))
except ImportError:  # pragma: no cover
    from skimage.morphology import square


class TestSmoke:
    def test_polyline_hand_computed(self):
        m = hard_polyline([[1, 1], [4, 1], [4, 3]], (5, 6))
        expected = np.zeros((5, 6), np.uint8)
        expected[1, 1:5] = 1
        expected[1:4, 4] = 1
        assert m.dtype == np.uint8 and m.shape == (5, 6)
        np.testing.assert_array_equal(m, expected)

    def test_polygon_hand_computed(self):
        m = hard_polygon([[1, 1], [4, 1], [4, 3], [1, 3]], (5, 6))
        expected = np.zeros((5, 6), np.uint8)
        expected[1:4, 1:5] = 1
        np.testing.assert_array_equal(m, expected)

    def test_closed_polyline(self):
        m = hard_polyline([[1, 1], [4, 1], [4, 3], [1, 3]], (5, 6), closed=True)
        assert m[2, 1] == 1 and m[2, 2] == 0  # closing edge drawn, interior empty

    def test_torch_and_float_input(self):
        pts = torch.tensor([[0.4, 0.0], [2.5, 2.5]], dtype=torch.float64)
        a = hard_polyline(pts, (4, 4))
        b = hard_polyline(np.array([[0, 0], [2, 2]]), (4, 4))  # 2.5 rounds half to even -> 2
        np.testing.assert_array_equal(a, b)

    def test_shift_subpixel(self):
        # with shift=2, 1.25 px is representable exactly; integer-equivalent input agrees with shift 0
        a = hard_polygon([[1.0, 1.0], [5.0, 1.0], [5.0, 4.0]], (6, 7), shift=2)
        b = hard_polygon([[1, 1], [5, 1], [5, 4]], (6, 7))
        np.testing.assert_array_equal(a, b)
        c = hard_polyline(np.array([[4, 4], [20, 4]]), (3, 7), shift=2)  # (1, 1) -> (5, 1)
        np.testing.assert_array_equal(c[1, 1:6], 1)

    def test_line_types_and_thickness(self):
        for lt in (cv2.LINE_4, cv2.LINE_8, cv2.LINE_AA):
            m = hard_polyline([[1, 1], [8, 6]], (10, 10), line_type=lt, thickness=2)
            assert set(np.unique(m)) <= {0, 1} and m.sum() > 8


class TestCardinality:
    def test_single_point_opencv_semantics(self):
        assert hard_polyline([[2, 2]], (5, 5)).sum() == 0  # OpenCV draws nothing for one point
        assert hard_polygon([[2, 2]], (5, 5)).sum() == 1  # a filled one-point polygon is a dot

    def test_empty(self):
        assert hard_polyline(np.zeros((0, 2)), (3, 4)).sum() == 0
        assert hard_polygon(np.zeros((0, 2)), (3, 4)).sum() == 0
        assert hard_render([], (3, 4), "line").shape == (0, 3, 4)

    def test_off_canvas(self):
        assert hard_polyline([[-50, -50], [-10, -40]], (8, 8)).sum() == 0
        m = hard_polyline([[-50, 3], [50, 3]], (8, 8))
        np.testing.assert_array_equal(m[3], 1)


class TestDilation:
    @pytest.mark.parametrize("k", [1, 2, 3, 4, 5, 6])
    def test_equals_skimage(self, k):
        rng = np.random.default_rng(k)
        m = (rng.random((23, 17)) < 0.05).astype(np.uint8)
        ref = dilation(m.astype(float), square(k)) > 0
        np.testing.assert_array_equal(dilate_square(m, k).astype(bool), ref)

    def test_torch_input(self):
        m = torch.zeros(5, 5)
        m[2, 2] = 1
        assert dilate_square(m, 3).sum() == 9


class TestLocal:
    def test_matches_full_canvas_random(self):
        """The bbox-local render equals the full-canvas render + dilation, clipping included."""
        rng = np.random.default_rng(0)
        H, W = 37, 23
        for _ in range(1500):
            n = int(rng.integers(1, 8))
            pts = rng.normal(size=(n, 2)) * rng.choice([3, 20, 200]) + [W / 2, H / 2]
            geom = "polygon" if rng.random() < 0.5 else "line"
            dil = int(rng.choice([1, 2, 3, 5]))
            th = int(rng.choice([1, 1, 2, 3]))
            full = hard_polygon(pts, (H, W)) if geom == "polygon" else hard_polyline(pts, (H, W), thickness=th)
            full = dilate_square(full, dil)
            crop, (r0, c0) = hard_render_local(pts, (H, W), geom, dilation=dil, thickness=th)
            rec = np.zeros((H, W), np.uint8)
            rec[r0:r0 + crop.shape[0], c0:c0 + crop.shape[1]] = crop
            np.testing.assert_array_equal(rec, full)
            if crop.size:  # tight: every border row/column has a set pixel
                assert crop[0].any() and crop[-1].any() and crop[:, 0].any() and crop[:, -1].any()

    def test_empty_crop(self):
        crop, origin = hard_render_local([[-100, -100], [-90, -95]], (10, 10), "line")
        assert crop.shape == (0, 0)


class TestBatched:
    def test_list_and_padded_agree(self):
        rng = np.random.default_rng(3)
        elems = [rng.uniform(0, 30, (int(rng.integers(2, 6)), 2)) for _ in range(5)]
        geoms = ["line", "polygon", "line", "polygon", "line"]
        a = hard_render(elems, (32, 32), geoms, dilation=3)
        pad = np.zeros((5, 6, 2))
        lengths = np.array([len(e) for e in elems])
        for k, e in enumerate(elems):
            pad[k, :len(e)] = e
        b = hard_render(torch.from_numpy(pad), (32, 32), geoms, lengths=torch.from_numpy(lengths), dilation=3)
        np.testing.assert_array_equal(a, b)
        for k, (e, g) in enumerate(zip(elems, geoms)):
            single = hard_polygon(e, (32, 32)) if g == "polygon" else hard_polyline(e, (32, 32))
            np.testing.assert_array_equal(a[k], dilate_square(single, 3))


class TestException:
    def test_bad_points(self):
        with pytest.raises(ValueError, match=r"points: expected shape \(P, 2\)"):
            hard_polyline(np.zeros((3, 3)), (4, 4))
        with pytest.raises(ValueError, match="finite"):
            hard_polygon([[0, 0], [np.nan, 1]], (4, 4))
        with pytest.raises(TypeError, match="dtype"):
            to_cv_points(np.array([["a", "b"]]))
        with pytest.raises(ValueError, match="int32"):
            hard_polyline([[0, 0], [2**31, 0]], (4, 4))

    def test_bad_options(self):
        with pytest.raises(ValueError, match="size"):
            hard_polyline([[0, 0], [1, 1]], (0, 4))
        with pytest.raises(ValueError, match="thickness"):
            hard_polyline([[0, 0], [1, 1]], (4, 4), thickness=0)
        with pytest.raises(ValueError, match="line_type"):
            hard_polyline([[0, 0], [1, 1]], (4, 4), line_type=3)
        with pytest.raises(ValueError, match="shift"):
            hard_polygon([[0, 0], [1, 1]], (4, 4), shift=17)
        with pytest.raises(ValueError, match="k: expected"):
            dilate_square(np.zeros((3, 3)), 0)
        with pytest.raises(ValueError, match="geometry"):
            hard_render_local([[0, 0], [1, 1]], (4, 4), "circle")
        with pytest.raises(ValueError, match="geometries"):
            hard_render([np.zeros((2, 2))], (4, 4), ["line", "line"])
