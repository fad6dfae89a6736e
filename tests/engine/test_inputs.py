"""The noisy BEV-raster input: clean painting against hand-computed pixels, noise by seed."""
import numpy as np
import pytest
import torch

from geomap.data.elements import MapElement, MapFrame
from geomap.engine.config import NoiseConfig
from geomap.engine.inputs import InputBuilder, noisy_raster, sample_seed
from geomap.render import Canvas

CLEAN = NoiseConfig(dropout=0, jitter_m=0, point_noise_m=0, truncate=0, clutter=0, blur_px=0, pixel_noise=0)
CANVAS = Canvas().resized(64, 32)  # 0.9375 m per pixel


def _frame():
    return MapFrame(gt=[
        MapElement(0, [[0.0, -20.0], [0.0, 20.0]]),                     # divider: vertical line at x = 0
        MapElement(1, [[5.0, 5.0], [10.0, 5.0], [10.0, 15.0], [5.0, 15.0], [5.0, 5.0]]),  # crossing
        MapElement(2, [[-12.0, -25.0], [-12.0, 25.0]]),                 # boundary
    ])


class TestNoisyRaster:
    def test_clean_painting_hits_the_right_pixels(self):
        img = noisy_raster(_frame(), CANVAS, seed=0, noise=CLEAN).numpy()
        assert img.shape == (3, 64, 32) and img.dtype == np.float32
        # x = 0 m is the boundary between columns 15 and 16 (u = 16.0); rows for y in [-20, 20]
        # are 10.67 .. 53.3 (row 0 = y_min = -30 m).
        col = img[0].max(axis=0)
        assert col[15] > 0.9 and col[16] > 0.9 and col[:13].max() == 0 and col[19:].max() == 0
        rows = np.nonzero(img[0].max(axis=1) > 0.5)[0]
        assert abs(rows.min() - 10.7) <= 2 and abs(rows.max() - 53.3) <= 2
        # crossing: x in [5, 10] -> u in [21.3, 26.7]; y in [5, 15] -> v in [37.3, 48]: filled at 0.5
        assert img[1, 42, 24] == pytest.approx(0.5, abs=1e-6)
        assert img[1, 20, 5] == 0 and img[1].max() == pytest.approx(1.0, abs=0.05)
        # boundary at x = -12 -> u = 3.2; channel 2 only
        assert img[2, 32, 2:5].max() > 0.9 and img[2, :, 10:].max() == 0
        assert img[0, :, :10].max() == 0  # classes do not bleed into each other's channels

    def test_same_seed_same_raster_other_seed_differs(self):
        a = noisy_raster(_frame(), CANVAS, seed=3)
        b = noisy_raster(_frame(), CANVAS, seed=3)
        c = noisy_raster(_frame(), CANVAS, seed=4)
        assert torch.equal(a, b) and not torch.equal(a, c)
        assert float(a.min()) >= 0 and float(a.max()) <= 1

    def test_noise_is_not_the_answer(self):
        clean = noisy_raster(_frame(), CANVAS, seed=0, noise=CLEAN)
        noisy = noisy_raster(_frame(), CANVAS, seed=0)
        assert (clean - noisy).abs().mean() > 0.02

    def test_dropout_one_paints_nothing(self):
        noise = NoiseConfig(dropout=1.0, jitter_m=0, point_noise_m=0, truncate=0, clutter=0, blur_px=0, pixel_noise=0)
        assert noisy_raster(_frame(), CANVAS, seed=0, noise=noise).abs().sum() == 0

    def test_clutter_adds_ink_on_an_empty_frame(self):
        noise = NoiseConfig(dropout=0, jitter_m=0, point_noise_m=0, truncate=0, clutter=5.0, blur_px=0, pixel_noise=0)
        inks = [float(noisy_raster(MapFrame(), CANVAS, seed=s, noise=noise).sum()) for s in range(5)]
        assert max(inks) > 0

    def test_exception(self):
        with pytest.raises(TypeError, match="frame: expected a MapFrame"):
            noisy_raster([1, 2], CANVAS)


class TestInputBuilder:
    def test_raster_batch(self):
        b = InputBuilder("raster", CANVAS, noise=CLEAN)
        x = b.collate([b.sample(_frame(), 1), b.sample(MapFrame(), 2)])
        assert x["bev"].shape == (2, 3, 64, 32)
        assert torch.equal(x["bev"][0], noisy_raster(_frame(), CANVAS, seed=1, noise=CLEAN))
        assert x["bev"][1].abs().sum() == 0

    def test_exception(self):
        with pytest.raises(ValueError, match="option: expected one of"):
            InputBuilder("radar", CANVAS)
        with pytest.raises(ValueError, match="samples: expected at least one"):
            InputBuilder.collate([])

    def test_camera_options(self):
        from geomap import bev
        b = InputBuilder("camera", CANVAS, image_size=(32, 56))
        s = b.sample(_frame(), 0)
        assert s["images"].shape[1:] == (3, 32, 56) and s["intrinsics"].shape[-2:] == (3, 3)
        assert s["cam_to_ego"].shape == (s["images"].shape[0], 4, 4)
        lift = InputBuilder("lift", CANVAS, image_size=(32, 56)).sample(_frame(), 0)
        assert lift["bev"].shape == (3, 64, 32) and torch.isfinite(lift["bev"]).all()


def test_camera_augmentation_and_rig_jitter_keep_calibration():
    """Per-sample calibration: a jittered rig stays rigid, resize/crop moves the intrinsics as the
    image (a ground point projects to the same image content: tests/bev/test_augment.py)."""
    from geomap.bev import CameraRig, resize_crop
    from geomap.sim import render_views

    b = InputBuilder("camera", CANVAS, image_size=(32, 56), image_scale=(0.8, 1.25), rig_jitter=(2.0, 0.1))
    s1, s2 = b.sample(_frame(), 3), b.sample(_frame(), 4)
    assert not torch.equal(s1["intrinsics"], s2["intrinsics"]) and not torch.equal(s1["cam_to_ego"], s2["cam_to_ego"])
    for key in s1:  # reproducible from the seed
        assert torch.equal(s1[key], b.sample(_frame(), 3)[key])
    nominal = b.rig
    dz = s1["cam_to_ego"][:, 2, 3] - nominal.cam_to_ego[:, 2, 3]
    assert float(dz.abs().max()) < 0.1 + 0.3  # height jitter plus the pitch/roll lever arm (< 2 m x 2 deg)
    # the images are the renders of the jittered rig, resized and cropped with the returned intrinsics
    rig = CameraRig(nominal.names, nominal.intrinsics, s1["cam_to_ego"], nominal.image_size)
    views = torch.as_tensor(render_views(_frame(), rig, CANVAS, seed=3)["images"], dtype=torch.float32)
    k = s1["intrinsics"]
    sx = float(k[0, 0, 0] / nominal.intrinsics[0, 0, 0])
    x0 = round(sx * (float(nominal.intrinsics[0, 0, 2]) + 0.5) - 0.5 - float(k[0, 0, 2]))
    y0 = round(sx * (float(nominal.intrinsics[0, 1, 2]) + 0.5) - 0.5 - float(k[0, 1, 2]))
    ref, k_ref = resize_crop(views, nominal.intrinsics, sx, (x0, y0), (32, 56))
    torch.testing.assert_close(s1["images"], ref)
    torch.testing.assert_close(k, k_ref)
    plain = b.without_augmentation().sample(_frame(), 3)
    torch.testing.assert_close(plain["intrinsics"], nominal.intrinsics)
    assert torch.equal(plain["cam_to_ego"], s1["cam_to_ego"])  # the rig jitter is not an augmentation
    with pytest.raises(ValueError, match="image_scale"):
        InputBuilder("camera", CANVAS, image_scale=(1.2, 0.8))


def test_sample_seed_mixes():
    seeds = {sample_seed(s, k) for s in range(3) for k in range(100)}
    assert len(seeds) == 300 and all(0 <= v < 2 ** 63 for v in seeds)
