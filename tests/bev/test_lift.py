"""Ground homographies, lift_to_bev, render_ground and FeatureLifter against slow references."""
from __future__ import annotations

import math

import pytest
import torch

from geomap.bev import (CameraRig, FeatureLifter, canvas_to_metres, ground_homographies, ground_points,
                        ground_visibility, lift_to_bev, render_ground)
from geomap.render.canvas import Canvas

DTYPES = [torch.float32, torch.float64]
DEVICES = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])


# -- slow, obviously-correct references ------------------------------------------------------
def bilinear_border(img: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Sample ``img`` (F, h, w) at integer-centred pixel coordinates (u, v) (any shape),
    clamping coordinates to the image (border padding)."""
    f, h, w = img.shape
    u = u.clamp(0, w - 1)
    v = v.clamp(0, h - 1)
    u0 = u.floor().long().clamp(max=w - 2) if w > 1 else u.floor().long()
    v0 = v.floor().long().clamp(max=h - 2) if h > 1 else v.floor().long()
    au, av = u - u0, v - v0
    out = 0
    for du, dv, wt in ((0, 0, (1 - au) * (1 - av)), (1, 0, au * (1 - av)), (0, 1, (1 - au) * av), (1, 1, au * av)):
        out = out + img[:, v0 + dv, u0 + du] * wt
    return out


def reference_lift(images, rig, canvas, height):
    """Every BEV pixel centre projected with rig.project, bilinear samples, masked mean."""
    xy = canvas.pixel_centres(dtype=images.dtype).reshape(-1, 2)
    pts = torch.cat([xy, torch.full_like(xy[:, :1], height)], 1)
    uv, valid = rig.project(pts)
    acc = torch.zeros(images.shape[1], xy.shape[0], dtype=images.dtype)
    cnt = torch.zeros(xy.shape[0], dtype=images.dtype)
    for c in range(len(rig)):
        s = bilinear_border(images[c], uv[c, :, 0], uv[c, :, 1])
        acc += s * valid[c]
        cnt += valid[c]
    bev = acc / cnt.clamp(min=1)
    return bev.reshape(-1, *canvas.size), (cnt > 0).reshape(1, *canvas.size)


def reference_render(bev, rig, canvas, height):
    """Every image pixel's ray intersected with the plane, then the BEV image sampled there."""
    h, w = rig.image_size
    out = torch.zeros(len(rig), bev.shape[0], h, w, dtype=bev.dtype)
    kinv = torch.linalg.inv(rig.intrinsics)
    vs, us = torch.meshgrid(torch.arange(h, dtype=bev.dtype), torch.arange(w, dtype=bev.dtype), indexing="ij")
    pix = torch.stack([us, vs, torch.ones_like(us)], -1)
    for c in range(len(rig)):
        d = pix @ kinv[c].T @ rig.cam_to_ego[c, :3, :3].T
        o = rig.centres[c]
        t = (height - o[2]) / d[..., 2]
        hit = o[:2] + t[..., None] * d[..., :2]
        ok = (t > 0) & canvas.contains(torch.nan_to_num(hit, nan=1e9, posinf=1e9, neginf=-1e9))
        cu = canvas.to_pixels(hit)
        s = bilinear_border(bev, cu[..., 0] - 0.5, cu[..., 1] - 0.5)  # canvas centres are at +0.5
        out[c] = torch.where(ok, s, torch.zeros_like(s))
    return out


def smooth_texture(canvas, dtype=torch.float64):
    xy = canvas.pixel_centres(dtype)
    x, y = xy[..., 0], xy[..., 1]
    return torch.stack([0.5 + 0.4 * torch.sin(x / 3.0) * torch.cos(y / 5.0),
                        0.5 + 0.4 * torch.cos(x / 4.0 + y / 7.0),
                        0.5 + 0.3 * torch.sin((x + y) / 6.0)])


# -- homographies ----------------------------------------------------------------------------
class TestHomography:
    @pytest.mark.parametrize("height", [0.0, 0.7])
    def test_matches_projection(self, height):
        rig = CameraRig.nuscenes((450, 800)).to(dtype=torch.float64)
        canvas = Canvas(height=40, width=20)
        hom = ground_homographies(rig, canvas, height)
        uv, depth, valid = ground_points(rig, canvas, height)
        i, j = torch.meshgrid(torch.arange(40.0, dtype=torch.float64), torch.arange(20.0, dtype=torch.float64),
                              indexing="ij")
        bev = torch.stack([j, i, torch.ones_like(i)], -1).reshape(-1, 3)
        p = torch.einsum("cij,nj->cni", hom, bev)
        got = (p[..., :2] / p[..., 2:]).reshape(6, 40, 20, 2)
        torch.testing.assert_close(got[valid], uv[valid])
        assert int(valid.sum()) > 500
        # the homogeneous w is the camera depth (K's last row is (0, 0, 1)): positive iff in front
        torch.testing.assert_close(p[..., 2].reshape(6, 40, 20), depth)

    def test_canvas_to_metres_agrees_with_canvas(self):
        canvas = Canvas((-10, 20), (-5, 35), height=17, width=9)
        a = canvas_to_metres(canvas)
        i, j = 5, 3
        m = a @ torch.tensor([j, i, 1.0], dtype=torch.float64)
        torch.testing.assert_close(m[:2], canvas.pixel_centres(torch.float64)[i, j])
        torch.testing.assert_close(canvas.to_pixels(m[:2]), torch.tensor([j + 0.5, i + 0.5], dtype=torch.float64))

    def test_exception(self):
        rig = CameraRig.nuscenes((9, 16))
        with pytest.raises(TypeError, match="canvas: expected a Canvas"):
            ground_homographies(rig, (256, 128))
        with pytest.raises(TypeError, match="rig: expected a CameraRig"):
            ground_homographies(None, Canvas())
        with pytest.raises(ValueError, match="height: expected a finite"):
            ground_homographies(rig, Canvas(), float("nan"))


# -- lift_to_bev / render_ground ---------------------------------------------------------------
class TestLiftToBev:
    @pytest.mark.parametrize("height", [0.0, 0.4])
    def test_against_reference(self, height):
        torch.manual_seed(0)
        rig = CameraRig.nuscenes((36, 64)).to(dtype=torch.float64)
        canvas = Canvas(height=48, width=24)
        images = torch.rand(6, 3, 36, 64, dtype=torch.float64)
        bev, cov = lift_to_bev(images, rig, canvas, height)
        ref, ref_cov = reference_lift(images, rig, canvas, height)
        assert cov.bool().equal(ref_cov)
        torch.testing.assert_close(bev, ref, atol=1e-9, rtol=0)
        assert 0.9 < float(cov.mean()) < 1.0

    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("device", DEVICES)
    def test_dtype_device(self, dtype, device):
        rig = CameraRig.nuscenes((36, 64), dtype=dtype, device=device)
        images = torch.rand(6, 3, 36, 64, dtype=dtype, device=device)
        bev, cov = lift_to_bev(images, rig, Canvas(height=32, width=16))
        assert bev.dtype == dtype and bev.device.type == device.type and bool(torch.isfinite(bev).all())
        cpu_bev, _ = lift_to_bev(images.cpu().double(), rig.to("cpu", torch.float64), Canvas(height=32, width=16))
        torch.testing.assert_close(bev.cpu().double(), cpu_bev, atol=1e-4, rtol=0)

    def test_exception(self):
        rig = CameraRig.nuscenes((36, 64))
        with pytest.raises(ValueError, match=r"images: expected shape \(6, F, 36, 64\), got shape \(5, 3, 36, 64\)"):
            lift_to_bev(torch.rand(5, 3, 36, 64), rig, Canvas())
        with pytest.raises(TypeError, match="images"):
            lift_to_bev(torch.zeros(6, 3, 36, 64, dtype=torch.uint8), rig, Canvas())


class TestRenderGround:
    def test_against_reference(self):
        rig = CameraRig.nuscenes((36, 64)).to(dtype=torch.float64)
        canvas = Canvas(height=64, width=32)
        bev = smooth_texture(canvas) + 0.1 * torch.rand(3, 64, 32, dtype=torch.float64)
        got = render_ground(bev, rig, canvas)
        ref = reference_render(bev, rig, canvas, 0.0)
        # 1e-7: kornia inverts the homography in normalized [-1, 1] coordinates; near the horizon
        # the map is badly conditioned and float64 round-off reaches ~1e-7 of a texture value
        torch.testing.assert_close(got, ref, atol=1e-6, rtol=0)
        vis = ground_visibility(rig, canvas)
        assert bool((got[~vis[:, None].expand_as(got)] == 0).all())
        assert 0.2 < float(vis.double().mean()) < 0.6  # road below, sky and far road above

    def test_horizon_black(self):
        rig = CameraRig.nuscenes((90, 160))
        out = render_ground(torch.ones(3, 256, 128), rig, Canvas())
        # level cameras: the horizon is the row of the principal point; above it nothing
        assert float(out[:, :, :44].abs().max()) == 0.0
        assert float(out[0, :, -1].min()) == pytest.approx(1.0, abs=1e-6)

    def test_exception(self):
        rig = CameraRig.nuscenes((36, 64))
        with pytest.raises(ValueError, match=r"bev_image: expected shape \(1, F, 256, 128\)"):
            render_ground(torch.rand(3, 10, 10), rig, Canvas())


def test_round_trip_bev_cameras_bev():
    """A smooth BEV texture rendered into the six 448 x 800 cameras and lifted back.

    Measured (float64): within 15 m of the car, mean |error| 0.00018 and 99th percentile 0.00038
    (texture values in [0.1, 0.9]); bounds here 0.001 / 0.002. The error is the two bilinear
    resamplings (BEV -> camera -> BEV): both are exact for a linear signal, so what remains is
    the texture's curvature times the squared sampling step. Exceptions: cells within 2 of the
    canvas edge, where a camera pixel's bilinear neighbours see the ground outside the canvas
    (rendered black): up to 0.35 in 16 such cells; they are excluded from the max bound (0.02).
    Far away a camera pixel covers several BEV cells (foreshortening) and the error grows:
    over everything covered the mean is 0.005.
    """
    canvas = Canvas(height=256, width=128)
    rig = CameraRig.nuscenes((448, 800)).to(dtype=torch.float64)
    tex = smooth_texture(canvas)
    images = render_ground(tex, rig, canvas)
    back, cov = lift_to_bev(images, rig, canvas)
    xy = canvas.pixel_centres(torch.float64)
    near = cov[0].bool() & (xy.norm(dim=-1) < 15)
    err = (back - tex).abs()
    assert int(near.sum()) > 5000
    assert float(err[:, near].mean()) < 0.001
    assert float(err[:, near].quantile(0.99)) < 0.002
    inner = torch.zeros_like(near)
    inner[2:-2, 2:-2] = True
    assert float(err[:, near & inner].max()) < 0.02
    assert float(err[:, cov[0].bool()].mean()) < 0.01


# -- FeatureLifter ------------------------------------------------------------------------------
def reference_feature_lift(features, intrinsics, cam_to_ego, image_size, canvas, heights, surface=None):
    """Loops over samples, cameras and heights with CameraRig.project and bilinear sampling of a
    feature map of stride (h / hf, w / wf): image pixel u maps to feature (u + 0.5) * wf / w - 0.5.
    With ``surface`` ``(B, H, W)``: one point per cell at that sample's own height instead."""
    b, c, f, hf, wf = features.shape
    h, w = image_size
    out = torch.zeros(b, f, *canvas.size, dtype=features.dtype)
    cnt = torch.zeros(b, 1, *canvas.size, dtype=features.dtype)
    xy = canvas.pixel_centres(dtype=features.dtype).reshape(-1, 2)
    for bi in range(b):
        rig = CameraRig([f"c{k}" for k in range(c)], intrinsics[bi], cam_to_ego[bi], image_size)
        zs = [torch.full_like(xy[:, :1], z) for z in heights] if surface is None else [surface[bi].reshape(-1, 1)]
        for z in zs:
            uv, valid = rig.project(torch.cat([xy, z], 1))
            for ci in range(c):
                fu = (uv[ci, :, 0] + 0.5) * wf / w - 0.5
                fv = (uv[ci, :, 1] + 0.5) * hf / h - 0.5
                s = bilinear_border(features[bi, ci], fu, fv) * valid[ci]
                out[bi] += s.reshape(f, *canvas.size)
                cnt[bi, 0] += valid[ci].reshape(canvas.size).to(features.dtype)
    return out / cnt.clamp(min=1), (cnt > 0).to(features.dtype)


def two_sample_batch(dtype=torch.float64):
    """Two samples with different rigs (the second one yawed by 20 deg and resized intrinsics)."""
    r1 = CameraRig.nuscenes((32, 56)).to(dtype=dtype)
    rot = torch.eye(4, dtype=dtype)
    a = math.radians(20)
    rot[:2, :2] = torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], dtype=dtype)
    k2 = r1.intrinsics.clone()
    k2[:, :2, :2] *= 0.8
    intr = torch.stack([r1.intrinsics, k2])
    ext = torch.stack([r1.cam_to_ego, rot @ r1.cam_to_ego])
    return intr, ext, r1.image_size


class TestFeatureLifter:
    @pytest.mark.parametrize("stride", [1, 4])
    def test_against_reference(self, stride):
        torch.manual_seed(1)
        intr, ext, size = two_sample_batch()
        canvas = Canvas(height=30, width=16)
        heights = (0.0, 0.8, 2.0)
        feats = torch.rand(2, 6, 5, size[0] // stride, size[1] // stride, dtype=torch.float64)
        bev, cov = FeatureLifter(canvas, heights)(feats, intr, ext, size)
        ref, ref_cov = reference_feature_lift(feats, intr, ext, size, canvas, heights)
        torch.testing.assert_close(cov, ref_cov)
        torch.testing.assert_close(bev, ref, atol=1e-9, rtol=0)
        # the samples differ (different rigs): batching does not mix them
        assert float((bev[0] - bev[1]).abs().max()) > 0.05

    def test_matches_lift_to_bev_at_full_resolution(self):
        torch.manual_seed(2)
        rig = CameraRig.nuscenes((36, 64)).to(dtype=torch.float64)
        canvas = Canvas(height=40, width=20)
        images = torch.rand(6, 3, 36, 64, dtype=torch.float64)
        bev, cov = lift_to_bev(images, rig, canvas)
        got, got_cov = FeatureLifter(canvas)(images[None], rig.intrinsics[None], rig.cam_to_ego[None], rig.image_size)
        torch.testing.assert_close(got[0], bev, atol=1e-9, rtol=0)
        torch.testing.assert_close(got_cov[0], cov)

    def test_gradcheck(self):
        torch.manual_seed(3)
        intr, ext, size = two_sample_batch()
        canvas = Canvas(height=6, width=4)
        lifter = FeatureLifter(canvas, heights=(0.0, 1.0))
        feats = torch.rand(2, 6, 2, 4, 7, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda x: lifter(x, intr, ext, size)[0], (feats,))

    def test_gradient_reaches_seen_features_only(self):
        rig = CameraRig.nuscenes((32, 56))
        feats = torch.rand(1, 6, 3, 8, 14, requires_grad=True)
        bev, cov = FeatureLifter(Canvas(height=20, width=10))(feats, rig.intrinsics[None], rig.cam_to_ego[None],
                                                              rig.image_size)
        bev.sum().backward()
        g = feats.grad
        assert bool(torch.isfinite(g).all()) and float(g.abs().sum()) > 0
        # upper half of every front-facing image (above the horizon) gets no gradient
        assert float(g[0, 0, :, :3].abs().max()) == 0.0

    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("device", DEVICES)
    def test_dtype_device(self, dtype, device):
        rig = CameraRig.nuscenes((32, 56), dtype=dtype, device=device)
        lifter = FeatureLifter(Canvas(height=20, width=10), heights=(0.0, 1.0))
        feats = torch.rand(2, 6, 4, 8, 14, dtype=dtype, device=device)
        k = rig.intrinsics.expand(2, -1, -1, -1)
        t = rig.cam_to_ego.expand(2, -1, -1, -1)
        bev, cov = lifter(feats, k, t, rig.image_size)
        assert bev.shape == (2, 4, 20, 10) and cov.shape == (2, 1, 20, 10)
        assert bev.dtype == dtype and bev.device.type == device.type
        ref, _ = lifter(feats.cpu().double(), k.cpu().double(), t.cpu().double(), rig.image_size)
        torch.testing.assert_close(bev.cpu().double(), ref, atol=1e-4, rtol=0)

    def test_no_parameters_and_module(self):
        lifter = FeatureLifter(Canvas(height=8, width=4), heights=0.5)
        assert lifter.heights == (0.5,) and len(list(lifter.parameters())) == 0
        assert lifter.grid_points().shape == (1, 8, 4, 3)

    def test_exception(self):
        rig = CameraRig.nuscenes((32, 56))
        lifter = FeatureLifter(Canvas(height=8, width=4))
        k, t = rig.intrinsics[None], rig.cam_to_ego[None]
        with pytest.raises(ValueError, match=r"features: expected shape \(B, C, F, hf, wf\), got shape \(6, 3, 8, 14\)"):
            lifter(torch.rand(6, 3, 8, 14), k, t, (32, 56))
        with pytest.raises(ValueError, match=r"intrinsics: expected shape \(1, 6, 3, 3\)"):
            lifter(torch.rand(1, 6, 3, 8, 14), k[:, :5], t, (32, 56))
        with pytest.raises(ValueError, match=r"cam_to_ego: expected shape \(1, 6, 4, 4\)"):
            lifter(torch.rand(1, 6, 3, 8, 14), k, t[..., :3, :], (32, 56))
        with pytest.raises(ValueError, match="image_size"):
            lifter(torch.rand(1, 6, 3, 8, 14), k, t, (0, 56))
        with pytest.raises(ValueError, match="heights"):
            FeatureLifter(Canvas(), heights=())
        with pytest.raises(TypeError, match="canvas"):
            FeatureLifter((10, 10))


def reference_surface_lift(features, intrinsics, cam_to_ego, image_size, canvas, surface):
    """:func:`reference_feature_lift` with one point per cell at that sample's own ground height."""
    return reference_feature_lift(features, intrinsics, cam_to_ego, image_size, canvas, (), surface)


class TestSurfaceLift:
    """FeatureLifter(..., surface=): every cell sampled at its own ground height."""

    def test_against_reference(self):
        torch.manual_seed(4)
        intr, ext, size = two_sample_batch()
        canvas = Canvas(height=30, width=16)
        feats = torch.rand(2, 6, 5, size[0] // 4, size[1] // 4, dtype=torch.float64)
        surface = 0.8 * torch.rand(2, 30, 16, dtype=torch.float64) - 0.4
        bev, cov = FeatureLifter(canvas)(feats, intr, ext, size, surface=surface)
        ref, ref_cov = reference_surface_lift(feats, intr, ext, size, canvas, surface)
        torch.testing.assert_close(cov, ref_cov)
        torch.testing.assert_close(bev, ref, atol=1e-9, rtol=0)
        # a non-flat surface samples other image points than the flat ground
        flat, _ = FeatureLifter(canvas)(feats, intr, ext, size)
        assert float((bev - flat).abs().max()) > 0.05

    def test_constant_surface_is_that_plane(self):
        torch.manual_seed(5)
        intr, ext, size = two_sample_batch()
        canvas = Canvas(height=12, width=6)
        feats = torch.rand(2, 6, 3, size[0], size[1], dtype=torch.float64)
        got = FeatureLifter(canvas)(feats, intr, ext, size, surface=torch.full((2, 12, 6), 0.7, dtype=torch.float64))
        want = FeatureLifter(canvas, heights=(0.7,))(feats, intr, ext, size)
        torch.testing.assert_close(got[0], want[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(got[1], want[1])

    def test_gradcheck_features_and_surface(self):
        torch.manual_seed(6)
        intr, ext, size = two_sample_batch()
        canvas = Canvas(height=6, width=4)
        lifter = FeatureLifter(canvas)
        feats = torch.rand(2, 6, 2, 4, 7, dtype=torch.float64, requires_grad=True)
        # heights away from where a sample point crosses a feature-cell centre (bilinear kinks)
        surface = (0.3 * torch.rand(2, 6, 4, dtype=torch.float64) + 0.1).requires_grad_(True)
        assert torch.autograd.gradcheck(lambda x, z: lifter(x, intr, ext, size, surface=z)[0], (feats, surface))

    def test_errors(self):
        rig = CameraRig.nuscenes((32, 56))
        lifter = FeatureLifter(Canvas(height=8, width=4))
        k, t, f = rig.intrinsics[None], rig.cam_to_ego[None], torch.rand(1, 6, 3, 8, 14)
        with pytest.raises(ValueError, match=r"surface: expected shape \(1, 8, 4\) \(B, H, W\) of the canvas, got \(1, 4, 8\)"):
            lifter(f, k, t, (32, 56), surface=torch.zeros(1, 4, 8))
        with pytest.raises(ValueError, match="surface: expected finite heights"):
            lifter(f, k, t, (32, 56), surface=torch.full((1, 8, 4), float("nan")))
        with pytest.raises(TypeError, match="surface: expected a tensor"):
            lifter(f, k, t, (32, 56), surface=0.5)
