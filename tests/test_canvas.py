"""Canvas: the metres <-> pixels conventions, checked against hand-computed values."""
import numpy as np
import pytest
import torch

from geomap.render import AP_RASTER_CANVAS, Canvas


class TestCanvas:
    def test_defaults(self):
        c = Canvas()
        assert c.x_range == (-15.0, 15.0) and c.y_range == (-30.0, 30.0)
        assert (c.height, c.width) == (256, 128) and c.size == (256, 128)
        assert c.pc_range == (-15.0, -30.0, 15.0, 30.0)

    def test_ap_raster_canvas(self):
        assert AP_RASTER_CANVAS.size == (480, 240)
        assert AP_RASTER_CANVAS.metres_per_pixel == (0.125, 0.125)

    def test_to_pixels_hand_computed(self):
        c = Canvas(height=480, width=240)
        px = c.to_pixels(np.array([[-15.0, -30.0], [15.0, 30.0], [0.125, 0.25], [-14.9375, -29.9375]]))
        np.testing.assert_allclose(px, [[0, 0], [240, 480], [121, 242], [0.5, 0.5]])

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_round_trips_torch(self, dtype):
        c = Canvas(x_range=(-10, 20), y_range=(-5, 55), height=180, width=90)
        p = torch.rand(7, 5, 2, dtype=dtype) * 40 - 10
        for fwd, inv in [(c.to_pixels, c.from_pixels), (c.normalize, c.denormalize),
                         (c.normalized_to_pixels, c.pixels_to_normalized)]:
            q = fwd(p)
            assert q.dtype == dtype and q.shape == p.shape
            torch.testing.assert_close(inv(q), p)

    def test_numpy_in_numpy_out(self):
        out = Canvas().normalize([[0.0, 0.0]])
        assert isinstance(out, np.ndarray)
        np.testing.assert_allclose(out, [[0.5, 0.5]])

    def test_gradient_flows(self):
        p = torch.zeros(3, 2, dtype=torch.float64, requires_grad=True)
        Canvas().to_pixels(p).sum().backward()
        # d(u)/dx = W / 30 = 128/30, d(v)/dy = H / 60 = 256/60
        torch.testing.assert_close(p.grad, torch.tensor([[128 / 30, 256 / 60]] * 3, dtype=torch.float64))

    def test_toolkit_pixels_round_half_even(self):
        c = Canvas.ap_raster()
        # x = -15 + k * 0.125 / 2 -> col = k / 2 exactly; around() rounds halves to even.
        xs = -15 + np.arange(8) * 0.0625
        pts = np.stack([xs, np.zeros_like(xs)], -1)
        cols = c.toolkit_pixels(pts)[:, 0]
        assert cols.tolist() == [0, 0, 1, 2, 2, 2, 3, 4]
        assert c.toolkit_pixels(torch.tensor(pts)).tolist() == c.toolkit_pixels(pts).tolist()

    def test_pixel_centres(self):
        c = Canvas(height=4, width=2)
        g = c.pixel_centres(torch.float64)
        assert g.shape == (4, 2, 2)
        torch.testing.assert_close(g[0, 0], torch.tensor([-7.5, -22.5], dtype=torch.float64))
        torch.testing.assert_close(g[3, 1], torch.tensor([7.5, 22.5], dtype=torch.float64))
        # centres map to pixel coordinates j + 0.5, i + 0.5
        torch.testing.assert_close(c.to_pixels(g)[2, 1], torch.tensor([1.5, 2.5], dtype=torch.float64))

    def test_contains(self):
        c = Canvas()
        assert c.contains([[0, 0], [15, 30], [15.01, 0], [0, -30.5]]).tolist() == [True, True, False, False]

    def test_resized_keeps_range(self):
        c = Canvas(x_range=(0, 10), y_range=(0, 20), height=20, width=10).resized(40, 20)
        assert c.x_range == (0.0, 10.0) and c.size == (40, 20)

    @pytest.mark.parametrize("kwargs, exc, msg", [
        (dict(height=0), ValueError, "height"),
        (dict(width=2.5), TypeError, "width"),
        (dict(x_range=(1, 1)), ValueError, "x_range"),
        (dict(y_range=(0, float("nan"))), ValueError, "y_range"),
        (dict(x_range="ab"), TypeError, "x_range"),
    ])
    def test_exception_constructor(self, kwargs, exc, msg):
        with pytest.raises(exc, match=msg):
            Canvas(**kwargs)

    def test_exception_last_dim(self):
        with pytest.raises(ValueError, match=r"points: expected shape \(\.\.\., 2\), got shape \(4, 3\)"):
            Canvas().to_pixels(torch.zeros(4, 3))
