"""Camera samples of nuScenes and Argoverse 2 on fixtures written in the datasets' layouts.

The fixtures (``conftest.py``) draw one known ground point per camera at the pixel the
datasets' own transform chain gives; the samples must project that point to the same pixel
from the sample's ego frame (the frame of the map ground truth), in every camera.
"""
from __future__ import annotations

import math
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from shapely.geometry import Polygon

from geomap.classes import ClassTable
from geomap.data import is_closed
from geomap.data.av2_sensor import av2_sensor_samples
from geomap.data.nuscenes import load_nuscenes_map, nuscenes_frame
from geomap.data.nuscenes_samples import nuscenes_samples, split_scenes
from geomap.data.samples import CameraSample, preprocess_images, scale_intrinsics
from geomap.engine.inputs import sample_rig
from tests.data import sensor_fixtures as _fx

CAMS, map_expansion, matrix = _fx.CAMS, _fx.map_expansion, _fx.matrix

EXT = ClassTable.nuscenes_extended()


def _blob(img2d: np.ndarray) -> np.ndarray:
    """Intensity-weighted centre (u, v) of the bright pixels of a single-channel image."""
    w = np.clip(img2d.astype(np.float64) - 0.5 * img2d.max(), 0, None)
    v, u = np.mgrid[:img2d.shape[0], :img2d.shape[1]]
    return np.array([(u * w).sum(), (v * w).sum()]) / w.sum()


def _uv(k, cam_to_ego, p_ego) -> np.ndarray:
    q = np.linalg.inv(cam_to_ego) @ p_ego
    assert q[2] > 0
    q = k @ q[:3]
    return q[:2] / q[2]


def _nus_geomap(p_glob, ref) -> np.ndarray:
    """Global -> geomap ego of a level nuScenes reference pose, written out by hand."""
    w, _, _, z = ref["rotation"]
    yaw = 2 * math.atan2(z, w)
    dx, dy = p_glob[0] - ref["translation"][0], p_glob[1] - ref["translation"][1]
    fwd, left = math.cos(yaw) * dx + math.sin(yaw) * dy, -math.sin(yaw) * dx + math.cos(yaw) * dy
    return np.array([-left, fwd, p_glob[2] - ref["translation"][2], 1.0])


@pytest.fixture(scope="module")
def nus_val(nuscenes_root):
    return nuscenes_samples(nuscenes_root.root, "v1.0-mini", "val", classes=EXT)


def test_splits_are_maptr_lists():
    assert split_scenes("v1.0-mini", "val") == ["scene-0103", "scene-0916"]
    assert len(split_scenes("v1.0-mini", "train")) == 8
    train, val = split_scenes("v1.0-trainval", "train"), split_scenes("v1.0-trainval", "val")
    assert (len(train), len(val)) == (700, 150) and not set(train) & set(val)
    assert "scene-0061" in train and "scene-0103" in val  # mini scenes belong to the full splits
    with pytest.raises(ValueError, match="split"):
        split_scenes("v1.0-mini", "test")


def test_nuscenes_split_and_tokens(nuscenes_root, nus_val):
    assert [s.tokens["scene_name"] for s in nus_val] == ["scene-0103"] * 2 + ["scene-0916"] * 2
    assert [s.sample_token for s in nus_val] == ["s8_0", "s8_1", "s9_0", "s9_1"]
    s = nus_val[0]
    assert s.cameras == tuple(CAMS) and s.tokens["scene_token"] == "sc8" and s.tokens["location"] == "boston-seaport"
    assert all("/samples/" in p for p in s.image_paths)  # key frames, not sweeps
    assert s.tokens["sample_data"]["CAM_BACK"] == "sd_s8_0_3_0"
    assert len(nuscenes_samples(nuscenes_root.root, "v1.0-mini", "train")) == 16


def test_nuscenes_ground_point_projects_to_drawn_pixel(nuscenes_root, nus_val):
    for s in nus_val:
        images, k = s.load_images()
        for c, cam in enumerate(s.cameras):
            p_glob, uv_ref, ref = nuscenes_root.expected[s.sample_token][cam]
            p = _nus_geomap(p_glob, ref)
            assert abs(p[2]) < 1e-9  # the ground is z = 0 of the geomap ego frame
            uv = _uv(k[c], s.cam_to_ego[c], p)
            np.testing.assert_allclose(uv, uv_ref, atol=1e-6, err_msg=cam)
            assert np.abs(_blob(images[c][..., 0]) - uv_ref).max() < 0.75, cam


def test_nuscenes_ego_motion_is_folded_in(nuscenes_root, nus_val):
    """Ignoring each camera's own ego pose (up to 36 ms of motion at 10 m/s) misses by pixels."""
    s = nus_val[0]
    c = s.cameras.index("CAM_BACK_RIGHT")
    cal = {r["token"]: r for r in nuscenes_root.tables["calibrated_sensor"]}[f"cs{c}"]
    static = np.array([[0.0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]) @ matrix(cal)
    p_glob, uv_ref, ref = nuscenes_root.expected[s.sample_token]["CAM_BACK_RIGHT"]
    uv_static = _uv(s.intrinsics[c], static, _nus_geomap(p_glob, ref))
    assert np.abs(uv_static - uv_ref).max() > 2.0


def test_nuscenes_map_frame_in_the_same_ego_frame(nuscenes_root, nus_val):
    s = nus_val[0]
    ref = nuscenes_root.expected[s.sample_token]["CAM_FRONT"][2]
    w, _, _, z = ref["rotation"]
    yaw = 2 * math.atan2(z, w)
    div = [e.points for e in s.frame.gt if e.class_id == 0]
    assert len(div) == 2
    for pts in div:  # back to the map: dividers lie on map y = 0 and y = 3.5
        fwd, left = pts[:, 1], -pts[:, 0]
        gy = ref["translation"][1] + math.sin(yaw) * fwd + math.cos(yaw) * left
        assert np.allclose(gy, gy[0], atol=1e-6) and min(abs(gy[0]), abs(gy[0] - 3.5)) < 1e-6
    assert {e.class_id for e in s.frame.gt} == set(range(6))


def test_extended_classes_on_hand_made_map(tmp_path):
    path = tmp_path / "m.json"
    import json

    path.write_text(json.dumps(map_expansion()))
    nmap = load_nuscenes_map(path)
    assert len(nmap.polygons["intersection"]) == 1
    f = nuscenes_frame(nmap, {"translation": [100.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]}, classes=EXT)
    by = {cid: [e.points for e in f.gt if e.class_id == cid] for cid in range(6)}
    expect = {1: [[-10, 10], [-10, 10], [10, 14]],    # ped_crossing: x_bev, x_bev, y_bev ranges
              3: [[0, 10], [0, 10], [6, 8]],          # stop_line
              4: [[-12, 12], [-12, 12], [20, 30]],    # intersection, cut at y_bev = 30
              5: [[-15, -12], [-15, -12], [-20, -5]]}  # carpark, cut at x_bev = -15
    for cid, (_, (x0, x1), (y0, y1)) in expect.items():
        (pts,) = by[cid]
        assert EXT.is_polygon(cid) and is_closed(pts), EXT.name(cid)
        ref = Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])
        assert Polygon(pts).symmetric_difference(ref).area < 1e-9, EXT.name(cid)
    assert len(by[0]) == 2 and len(by[2]) >= 1 and not EXT.is_polygon(0) and not EXT.is_polygon(2)
    for e in f.gt:
        assert (np.abs(e.points[:, 0]) <= 15 + 1e-9).all() and (np.abs(e.points[:, 1]) <= 30 + 1e-9).all()
    # the default table ignores the extended layers
    assert {e.class_id for e in nuscenes_frame(nmap, np.eye(4) @ _level(100.0)).gt} <= {0, 1, 2}


def _level(x):
    m = np.eye(4)
    m[0, 3] = x
    return m


def test_devkit_tables_give_the_same_samples(nuscenes_root, nus_val):
    nusc = SimpleNamespace(**nuscenes_root.tables)
    got = nuscenes_samples(nuscenes_root.root, "v1.0-mini", "val", nusc=nusc, classes=EXT)
    assert [s.sample_token for s in got] == [s.sample_token for s in nus_val]
    np.testing.assert_array_equal(got[1].cam_to_ego, nus_val[1].cam_to_ego)


def test_sample_round_trips_through_frame(nus_val):
    s = nus_val[1]
    back = CameraSample.from_frame(s.to_frame())
    np.testing.assert_array_equal(back.intrinsics, s.intrinsics)
    np.testing.assert_array_equal(back.cam_to_ego, s.cam_to_ego)
    assert back.image_paths == s.image_paths and back.tokens == s.tokens and len(back.frame.gt) == len(s.frame.gt)
    with pytest.raises(ValueError, match="camera_sample"):
        CameraSample.from_frame(s.frame)


@pytest.mark.parametrize("victim, named", [("v1.0-mini/ego_pose.json", "ego_pose.json"),
                                           ("maps/expansion/boston-seaport.json", "boston-seaport.json"),
                                           ("image", "CAM_FRONT_LEFT")])
def test_nuscenes_missing_file_is_named(nuscenes_root, tmp_path, victim, named):
    root = tmp_path / "nus"
    shutil.copytree(nuscenes_root.root, root)
    if victim == "image":
        victim = next((root / "samples" / "CAM_FRONT_LEFT").glob("*.jpg")).relative_to(root)
        named = str(root / victim)
    (root / victim).unlink()
    with pytest.raises(FileNotFoundError, match=named.replace(".", r"\.")):
        nuscenes_samples(root, "v1.0-mini", "all")


def test_preprocessing_is_maptr_and_intrinsics_follow(nus_val, nuscenes_root):
    import cv2

    s = nus_val[0]
    raw, k = s.load_images()
    x, k2 = preprocess_images(raw, k, scale=0.5)
    mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
    for c, img in enumerate(raw):  # MapTR's order: resize (int sizes), normalise, pad with 0
        r = cv2.resize(img, (int(W_ * 0.5), int(H_ * 0.5)), interpolation=cv2.INTER_LINEAR) / 255.0
        ref = np.zeros((64, 96, 3))
        ref[:r.shape[0], :r.shape[1]] = (r - mean) / std
        np.testing.assert_allclose(x[c].numpy().transpose(1, 2, 0), ref, atol=1e-5)
    y, _ = preprocess_images(raw, k, scale=0.5, normalize=False)
    np.testing.assert_allclose(((y - torch_t(mean)) / torch_t(std)).numpy(), x.numpy(), atol=1e-5)
    images, rig = sample_rig(s, (45, 80))  # the engine's path: same scale, the model normalises
    np.testing.assert_allclose(images.numpy(), y.numpy(), atol=1e-6)
    np.testing.assert_allclose(rig.intrinsics.numpy(), k2, atol=1e-4)
    for c, cam in enumerate(s.cameras):
        p_glob, _, ref = nuscenes_root.expected[s.sample_token][cam]
        uv = _uv(k2[c], s.cam_to_ego[c], _nus_geomap(p_glob, ref))
        assert np.abs(_blob(x[c, 0].numpy()[:45, :80]) - uv).max() < 0.75, cam


H_, W_ = 90, 160


def torch_t(v):
    import torch

    return torch.tensor(v, dtype=torch.float32).view(3, 1, 1)


def test_scale_intrinsics_matches_resized_pixel_centres():
    k = np.array([[1000.0, 0, 1023.5], [0, 1000.0, 774.5], [0, 0, 1]])  # centre of 2048 x 1550
    k2 = scale_intrinsics(k, (1550, 2048), (193, 256))
    assert k2[0, 2] == pytest.approx(127.5) and k2[1, 2] == pytest.approx(96.0)
    with pytest.raises(ValueError, match="size"):
        scale_intrinsics(k, (0, 2048), (193, 256))


# -- Argoverse 2 ------------------------------------------------------------------------------
def _av2_geomap(p_city, e_ref) -> np.ndarray:
    q = np.linalg.inv(e_ref) @ p_city
    return np.array([-q[1], q[0], q[2] + 0.33, 1.0])


def _av2_pose(fx, t):
    i = int(np.flatnonzero(fx.pose_timestamps == t)[0])
    p = fx.poses
    return matrix({"rotation": [p[k][i] for k in ("qw", "qx", "qy", "qz")],
                   "translation": [p[k][i] for k in ("tx_m", "ty_m", "tz_m")]})


def test_av2_sync_skips_out_of_tolerance(av2_log):
    res = av2_sensor_samples(av2_log.log, rate=0)
    assert [s.tokens["timestamp"] for s in res.samples] == [av2_log.refs[0], av2_log.refs[2]]
    assert list(res.skipped) == [av2_log.refs[1]] and "ring_side_left" in res.skipped[av2_log.refs[1]]
    assert len(av2_sensor_samples(av2_log.log, rate=0, tolerance_ms=60).samples) == 3
    s = res.samples[0]
    assert s.sample_token == f"{av2_log.log.name}_{av2_log.refs[0]}"
    for cam in s.cameras:
        assert s.tokens["camera_timestamps"][cam] == av2_log.expected[av2_log.refs[0]][cam][2]


def test_av2_ground_point_projects_to_drawn_pixel(av2_log):
    res = av2_sensor_samples(av2_log.log, rate=0)
    for s in res.samples:
        t_ref = s.tokens["timestamp"]
        e_ref = _av2_pose(av2_log, t_ref)
        np.testing.assert_allclose(s.ego_pose, e_ref, atol=1e-12)
        images, k = s.load_images()
        assert images[0].shape[:2] == (256, 193) and images[1].shape[:2] == (193, 256)
        for c, cam in enumerate(s.cameras):
            p_city, uv_ref, _ = av2_log.expected[t_ref][cam]
            uv = _uv(k[c], s.cam_to_ego[c], _av2_geomap(p_city, e_ref))
            np.testing.assert_allclose(uv, uv_ref, atol=1e-6, err_msg=cam)
            assert np.abs(_blob(images[c][..., 0]) - uv_ref).max() < 0.75, cam
        assert s.frame.gt and s.frame.sample_token == s.sample_token


def test_av2_missing_files_are_named(av2_log, tmp_path):
    log = tmp_path / av2_log.log.name
    shutil.copytree(av2_log.log, log)
    shutil.rmtree(log / "sensors" / "cameras" / "ring_rear_left")
    with pytest.raises(FileNotFoundError, match="ring_rear_left"):
        av2_sensor_samples(log)
    (log / "calibration" / "intrinsics.feather").unlink()
    with pytest.raises(FileNotFoundError, match="intrinsics.feather"):
        av2_sensor_samples(log)


def test_av2_bad_arguments(av2_log):
    with pytest.raises(ValueError, match="reference"):
        av2_sensor_samples(av2_log.log, cameras=["ring_front_left"])
    with pytest.raises(ValueError, match="tolerance_ms"):
        av2_sensor_samples(av2_log.log, tolerance_ms=-1)


def test_engine_lift_input_sees_the_ground_points(nuscenes_root, nus_val):
    """The engine's lift option on a real sample: each camera's drawn ground point lights up its BEV cell."""
    from geomap.engine.inputs import InputBuilder
    from geomap.render import Canvas

    canvas = Canvas((-15.0, 15.0), (-30.0, 30.0), 600, 300)  # 0.1 m cells
    s = nus_val[0]
    bev = InputBuilder("lift", canvas, image_size=(90, 160)).sample(s.to_frame(), seed=0)["bev"][0].numpy()
    lit = []
    for cam in s.cameras:
        p_glob, _, ref = nuscenes_root.expected[s.sample_token][cam]
        p = _nus_geomap(p_glob, ref)
        u, v = canvas.to_pixels(np.array([p[:2]]))[0]
        lit.append(bev[int(v) - 1:int(v) + 2, int(u) - 1:int(u) + 2].max())
    assert min(lit) > 0.8, lit  # (0.3 m off, half of them go dark)
    assert float(np.median(bev)) < 0.01  # everything else is black


def test_touching_intersection_segments_are_one_intersection():
    from geomap.data.nuscenes import NuScenesMapData

    halves = [Polygon([(0, -5), (4, -5), (4, 5), (0, 5)]), Polygon([(4, -5), (8, -5), (8, 5), (4, 5)])]
    m = NuScenesMapData("toy", polygons={"intersection": halves, "carpark_area": halves})
    f = nuscenes_frame(m, np.eye(4), classes=EXT)
    (inter,) = [e.points for e in f.gt if e.class_id == 4]
    assert is_closed(inter) and Polygon(inter).area == pytest.approx(80.0)  # (x 0..8 -> y_bev 0..8) x 10
    assert len([e for e in f.gt if e.class_id == 5]) == 2  # carparks stay separate instances
