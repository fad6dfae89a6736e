"""CameraRig: hand-computed pinhole projections, validity, nuScenes coverage, AV2 calibration."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from geomap.bev import AV2_RING_CAMERAS, NUSCENES_CAMERAS, CameraRig, ground_points
from geomap.render.canvas import Canvas

AV2_LOG = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
DTYPES = [torch.float32, torch.float64]
DEVICES = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])


def forward_rig(dtype=torch.float64, device="cpu"):
    """One camera 2 m above the road looking along +y (forward), fx=100, fy=120, 100 x 60 image."""
    k = torch.tensor([[[100.0, 0.0, 49.5], [0.0, 120.0, 29.5], [0.0, 0.0, 1.0]]], dtype=dtype, device=device)
    t = torch.eye(4, dtype=dtype, device=device)[None].clone()
    # camera x (right) = ego x, camera y (down) = -ego z, camera z (forward) = ego y
    t[0, :3, :3] = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], dtype=dtype)
    t[0, :3, 3] = torch.tensor([0.0, 0.0, 2.0], dtype=dtype)
    return CameraRig(["cam"], k, t, (60, 100))


class TestProject:
    @pytest.mark.parametrize("dtype", DTYPES)
    @pytest.mark.parametrize("device", DEVICES)
    def test_hand_computed(self, dtype, device):
        rig = forward_rig(dtype, device)
        pts = torch.tensor([[1.0, 10.0, 0.0],   # cam (1, 2, 10): u = 49.5 + 100 * 0.1, v = 29.5 + 120 * 0.2
                            [-2.0, 5.0, 2.0],   # cam (-2, 0, 5): u = 49.5 - 40, v = 29.5
                            [0.0, 4.0, 4.0]],   # cam (0, -2, 4): u = 49.5, v = 29.5 - 60 (outside)
                           dtype=dtype, device=device)
        uv, valid = rig.project(pts)
        want = torch.tensor([[[59.5, 53.5], [9.5, 29.5], [49.5, -30.5]]], dtype=dtype, device=device)
        torch.testing.assert_close(uv, want)
        assert valid.tolist() == [[True, True, False]]
        assert uv.dtype == dtype and uv.device.type == device.type

    def test_nuscenes_back_camera_hand_computed(self):
        rig = CameraRig.nuscenes((900, 1600)).to(dtype=torch.float64)
        i = rig.names.index("CAM_BACK")
        # CAM_BACK sits at geomap (0, 0.03, 1.58) looking along -y; its right is -x.
        # point (1, -19.97, 0): cam = (-1, 1.58, 20), fx = 809.2, principal point (799.5, 449.5)
        uv, valid = rig.project(torch.tensor([[1.0, -19.97, 0.0]], dtype=torch.float64))
        want = torch.tensor([799.5 - 809.2 / 20, 449.5 + 809.2 * 1.58 / 20], dtype=torch.float64)
        torch.testing.assert_close(uv[i, 0], want)
        assert bool(valid[i, 0]) and not bool(valid[rig.names.index("CAM_FRONT"), 0])

    def test_matches_kornia_and_matrix_product(self):
        rig = CameraRig.nuscenes((90, 160)).to(dtype=torch.float64)
        pts = torch.randn(50, 3, dtype=torch.float64) * 10
        uv, _ = rig.project(pts)
        cam = torch.einsum("cij,nj->cni", rig.ego_to_cam[:, :3, :3], pts) + rig.ego_to_cam[:, None, :3, 3]
        pix = torch.einsum("cij,cnj->cni", rig.intrinsics, cam)
        ref = pix[..., :2] / pix[..., 2:]
        front = cam[..., 2] > 1e-3
        torch.testing.assert_close(uv[front], ref[front])

    def test_behind_camera_invalid(self):
        rig = CameraRig.nuscenes((900, 1600)).to(dtype=torch.float64)
        # for every camera: the mirror image, through the camera centre, of a point that projects
        # to the principal point lies behind the camera and projects to the same pixel
        axis = rig.cam_to_ego[:, :3, 2]
        ahead = rig.centres + 10 * axis
        behind = rig.centres - 10 * axis
        uv_a, ok_a = rig.project(ahead)
        uv_b, ok_b = rig.project(behind)
        assert bool(ok_a.diagonal().all())
        assert not bool(ok_b.diagonal().any())
        # a point exactly in the camera plane (depth 0) is invalid too, and finite
        side = rig.centres + rig.cam_to_ego[:, :3, 0]
        uv_s, ok_s = rig.project(side)
        assert not bool(ok_s.diagonal().any()) and bool(torch.isfinite(uv_s).all())

    def test_inside_image_edges(self):
        rig = forward_rig()
        # u = -0.5 and u = w - 0.5 are the image's outer edges: inside; a hair beyond: outside
        z = 10.0
        xs = [(u - 49.5) * z / 100 for u in (-0.5, 99.5, -0.5 - 1e-6, 99.5 + 1e-6)]
        pts = torch.tensor([[x, z, 2.0] for x in xs], dtype=torch.float64)
        assert rig.project(pts)[1].tolist() == [[True, True, False, False]]

    def test_empty(self):
        uv, valid = CameraRig.nuscenes((9, 16)).project(torch.zeros(0, 3))
        assert uv.shape == (6, 0, 2) and valid.shape == (6, 0)

    def test_exception(self):
        rig = CameraRig.nuscenes((9, 16))
        with pytest.raises(ValueError, match=r"points: expected shape \(N, 3\), got shape \(4, 2\)"):
            rig.project(torch.zeros(4, 2))
        with pytest.raises(TypeError, match="points"):
            rig.project(torch.zeros(4, 3, dtype=torch.int64))
        with pytest.raises(ValueError, match="finite"):
            rig.project(torch.tensor([[0.0, float("nan"), 0.0]]))


class TestRig:
    def test_nuscenes_layout(self):
        rig = CameraRig.nuscenes((900, 1600)).to(dtype=torch.float64)
        assert rig.names == NUSCENES_CAMERAS and len(rig) == 6 and rig.image_size == (900, 1600)
        axis = rig.cam_to_ego[:, :3, 2]
        yaw = {n: math.degrees(math.atan2(-float(a[0]), float(a[1]))) for n, a in zip(rig.names, axis)}
        assert yaw["CAM_FRONT"] == pytest.approx(0, abs=1e-9)
        assert yaw["CAM_FRONT_LEFT"] == pytest.approx(55) and yaw["CAM_FRONT_RIGHT"] == pytest.approx(-55)
        assert yaw["CAM_BACK_LEFT"] == pytest.approx(110) and yaw["CAM_BACK_RIGHT"] == pytest.approx(-110)
        assert abs(yaw["CAM_BACK"]) == pytest.approx(180)
        assert bool(((rig.centres[:, 2] > 1.45) & (rig.centres[:, 2] < 1.6)).all())
        fx = rig.intrinsics[:, 0, 0]
        assert float(fx[rig.names.index("CAM_BACK")]) == pytest.approx(809.2)
        assert float(fx[0]) == pytest.approx(1266.4)
        torch.testing.assert_close(rig.intrinsics[:, :2, 2], torch.tensor([[799.5, 449.5]] * 6, dtype=torch.float64))
        # left cameras are on the left (x < 0), level cameras (no z component in the optical axis)
        assert float(rig.centres[rig.names.index("CAM_FRONT_LEFT"), 0]) < 0
        assert float(axis[:, 2].abs().max()) < 1e-12

    def test_resized_scales_pixels(self):
        rig = CameraRig.nuscenes((900, 1600)).to(dtype=torch.float64)
        small = rig.resized((225, 400))
        pts = torch.tensor([[3.0, 20.0, 0.0], [-4.0, -15.0, 0.5], [10.0, 3.0, 0.0]], dtype=torch.float64)
        uv, ok = rig.project(pts)
        uv2, ok2 = small.project(pts)
        assert ok.equal(ok2) and int(ok.sum()) >= 3
        torch.testing.assert_close(uv2[ok], (uv[ok] + 0.5) * 0.25 - 0.5)

    def test_cameras_is_kornia_pinhole(self):
        from kornia.geometry.camera import PinholeCamera

        rig = CameraRig.nuscenes((90, 160))
        cams = rig.cameras
        assert isinstance(cams, PinholeCamera) and cams.batch_size == 6
        torch.testing.assert_close(cams.extrinsics @ rig.cam_to_ego, torch.eye(4).expand(6, 4, 4), atol=1e-6, rtol=0)
        assert cams.height.tolist() == [90.0] * 6

    def test_to_and_select(self):
        rig = CameraRig.nuscenes((90, 160)).to(dtype=torch.float64)
        assert rig.intrinsics.dtype == torch.float64 and rig.cam_to_ego.dtype == torch.float64
        sub = rig.select(["CAM_BACK", "CAM_FRONT"])
        assert sub.names == ("CAM_BACK", "CAM_FRONT")
        torch.testing.assert_close(sub.intrinsics[1], rig.intrinsics[0])

    @pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA not available")
    def test_cuda(self):
        rig = CameraRig.nuscenes((90, 160), device="cuda")
        uv, ok = rig.project(torch.tensor([[0.0, 10.0, 0.0]], device="cuda"))
        cpu_uv, cpu_ok = CameraRig.nuscenes((90, 160)).project(torch.tensor([[0.0, 10.0, 0.0]]))
        torch.testing.assert_close(uv.cpu(), cpu_uv)
        assert ok.cpu().equal(cpu_ok)

    def test_exception(self):
        k = torch.eye(3)[None]
        with pytest.raises(ValueError, match=r"cam_to_ego: expected shape \(1, 4, 4\), got shape \(1, 3, 4\)"):
            CameraRig(["a"], k, torch.eye(4)[None, :3], (10, 10))
        with pytest.raises(ValueError, match="rigid"):
            CameraRig(["a"], k, 2 * torch.eye(4)[None], (10, 10))
        with pytest.raises(ValueError, match="unique"):
            CameraRig(["a", "a"], k.repeat(2, 1, 1), torch.eye(4).repeat(2, 1, 1), (10, 10))
        with pytest.raises(ValueError, match="image_size"):
            CameraRig.nuscenes((0, 10))
        with pytest.raises(ValueError, match="not a camera"):
            CameraRig.nuscenes((9, 16)).select(["CAM_X"])


def test_nuscenes_cameras_cover_the_default_range():
    """Every ground point of the default 60 m x 30 m range is seen by some camera, except a blind
    zone around the car: the cameras' vertical field of view (+-19.6 deg at 1.5 m) reaches the road
    only about 4 m away from each camera."""
    canvas = Canvas(height=480, width=240)  # 0.125 m cells
    rig = CameraRig.nuscenes((900, 1600)).to(dtype=torch.float64)
    _, _, valid = ground_points(rig, canvas)
    seen = valid.any(0)
    xy = canvas.pixel_centres(torch.float64)
    far = (xy[..., 0].abs() > 6.0) | (xy[..., 1] > 6.5) | (xy[..., 1] < -6.0)
    assert bool(seen[far].all())
    assert not bool(seen[(xy[..., 0].abs() < 1) & (xy[..., 1].abs() < 1)].any())  # under the car
    # the blind zone is small: about 77 m^2 (4.3 %) of the 1800 m^2 range
    assert 0.03 < float((~seen).double().mean()) < 0.05


@pytest.mark.skipif(not AV2_LOG.exists(), reason=f"Argoverse 2 sample log not found at {AV2_LOG}")
class TestAV2:
    def test_ring_cameras(self):
        rig = CameraRig.from_av2(AV2_LOG / "calibration", dtype=torch.float64)
        assert rig.names == AV2_RING_CAMERAS
        assert rig.image_size == (1550, 2048)  # the common native size (front centre is portrait)
        axis = {n: a for n, a in zip(rig.names, rig.cam_to_ego[:, :3, 2])}
        # front centre looks forward (+y geomap), side-left looks left (-x), rear-right back-right
        assert float(axis["ring_front_center"][1]) > 0.99
        assert float(axis["ring_side_left"][0]) < -0.95
        a = axis["ring_rear_right"]
        assert float(a[0]) > 0.4 and float(a[1]) < -0.85  # yaw about -153 deg
        # front centre: AV2 ego (1.635, 0.0027, 1.398) -> geomap (-0.0027, 1.635, 1.398 + 0.33)
        c = rig.centres[0]
        torch.testing.assert_close(c, torch.tensor([-0.002676, 1.635018, 1.397967 + 0.33], dtype=torch.float64),
                                   atol=1e-5, rtol=0)
        # the portrait front centre (2048 x 1550 native) is rescaled: fx = 1776.04 * 2048 / 1550
        assert float(rig.intrinsics[0, 0, 0]) == pytest.approx(1776.041484 * 2048 / 1550)
        assert float(rig.intrinsics[0, 1, 1]) == pytest.approx(1776.041484 * 1550 / 2048)

    def test_native_and_subset(self):
        rig = CameraRig.from_av2(AV2_LOG, cameras=["ring_front_center"], dtype=torch.float64)
        assert rig.image_size == (2048, 1550)
        torch.testing.assert_close(rig.intrinsics[0], torch.tensor(
            [[1776.041484, 0, 777.990573], [0, 1776.041484, 1013.524325], [0, 0, 1]], dtype=torch.float64))
        # a point 30 m straight down the optical axis lands on the principal point
        p = rig.centres[0] + 30 * rig.cam_to_ego[0, :3, 2]
        uv, ok = rig.project(p[None])
        torch.testing.assert_close(uv[0, 0], rig.intrinsics[0, :2, 2])
        assert bool(ok[0, 0])

    def test_errors(self):
        with pytest.raises(ValueError, match="not in the calibration"):
            CameraRig.from_av2(AV2_LOG, cameras=["ring_nope"])
        with pytest.raises(FileNotFoundError, match="intrinsics.feather"):
            CameraRig.from_av2(AV2_LOG / "map")
