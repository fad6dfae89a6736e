"""Dense camera targets of real samples: the map projected with the sample's own calibration onto
the flat ground, and its LiDAR sweep's depth per camera (nuScenes-layout fixture)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from geomap.bev import CameraRig, points_depth
from geomap.data import MapElement, MapFrame
from geomap.engine.inputs import InputBuilder
from geomap.engine.stream import dense_truth
from geomap.render import Canvas


def reference_depth(points, rig):
    """One point at a time: its camera depth, kept where nearer than what the pixel holds."""
    h, w = rig.image_size
    out = np.full((len(rig), 1, h, w), np.inf)
    e = rig.ego_to_cam.double().numpy()
    K = rig.intrinsics.double().numpy()
    for p in np.asarray(points, dtype=np.float64)[:, :3]:
        for c in range(len(rig)):
            q = e[c, :3, :3] @ p + e[c, :3, 3]
            if q[2] <= 1e-3:
                continue
            u, v = (K[c] @ q)[:2] / q[2]
            if -0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5:
                j, i = min(int(np.round(u)), w - 1), min(int(np.round(v)), h - 1)
                out[c, 0, i, j] = min(out[c, 0, i, j], q[2])
    return out


def test_points_depth_matches_the_point_by_point_reference():
    rng = np.random.default_rng(0)
    rig = CameraRig.nuscenes((18, 32))
    pts = np.c_[rng.uniform(-30, 30, (3000, 2)), rng.uniform(-1, 3, 3000), rng.uniform(0, 255, 3000)]
    got = points_depth(torch.from_numpy(pts).float(), rig)
    want = reference_depth(torch.from_numpy(pts).float().double().numpy(), rig)
    assert got.shape == (6, 1, 18, 32) and torch.isfinite(got).any() and torch.isinf(got).any()
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-5)
    with pytest.raises(ValueError, match=r"points: expected shape \(N, >=3\)"):
        points_depth(np.zeros((3, 2)), rig)


def test_a_real_sample_gets_projected_pv_truth_and_lidar_depth(nuscenes_root):
    from geomap.data.nuscenes_samples import nuscenes_samples
    from geomap.data.rendered import real_view_truth
    from geomap.data.samples import CameraSample

    s = nuscenes_samples(nuscenes_root.root, "v1.0-mini", "val")[0]
    frame = s.to_frame()
    frame.meta = json.loads(json.dumps(frame.meta))
    frame.gt = [MapElement(0, [[0.0, -30.0], [0.0, 30.0]]), MapElement(2, [[5.0, -30.0], [5.0, 30.0]])]
    b = InputBuilder("camera", Canvas().resized(64, 32), image_size=(90, 160))
    views: dict = {}
    x = b.sample(frame, 0, views=views)
    assert views["real"] and views["rig"].image_size == tuple(x["images"].shape[-2:])
    truth = real_view_truth(b, frame, views["rig"])
    rig = views["rig"]
    # every pixel the divider's centreline (on z = 0) projects to is divider in the truth
    ys = np.linspace(-30, 30, 601)
    uv, ok = rig.project(torch.tensor(np.c_[np.zeros_like(ys), ys, np.zeros_like(ys)], dtype=rig.dtype))
    assert bool(ok.any())
    from geomap.bev import ground_visibility

    vis = ground_visibility(rig, b.canvas).numpy()  # pixels whose ground hit lies on the canvas
    seen = 0
    for c in range(len(rig)):
        px = torch.round(uv[c, ok[c]]).long().numpy()
        px[:, 0] = px[:, 0].clip(0, rig.image_size[1] - 1)
        px[:, 1] = px[:, 1].clip(0, rig.image_size[0] - 1)
        on = vis[c, px[:, 1], px[:, 0]]
        assert truth["pv_mask"][c, 0, px[on, 1], px[on, 0]].all()
        seen += int(on.sum())
    assert seen > 0.8 * int(ok.sum())
    assert not truth["pv_mask"][:, 1].any()  # no crossing in this frame
    # the depth is the sample's own sweep seen from its cameras
    want = points_depth(CameraSample.from_frame(frame).load_lidar().model_points(), rig).numpy()
    assert np.array_equal(truth["depth"], want) and np.isfinite(want).any()
    x2, t = dense_truth(b, frame, 0, 16)
    assert bool(t["dense_valid"]) and bool(t["pv_seg"][:, 0].any()) and bool(torch.isfinite(t["depth"]).any())
    assert torch.equal(x2["images"], x["images"])


def test_a_real_sample_without_a_sweep_has_no_depth_truth():
    from geomap.data.rendered import real_view_truth

    b = InputBuilder("camera", Canvas().resized(32, 16))
    t = real_view_truth(b, MapFrame(gt=[MapElement(2, [[3.0, 2.0], [3.0, 30.0]])]), CameraRig.nuscenes((18, 32)))
    assert np.isinf(t["depth"]).all() and t["pv_mask"][:, 2].any()


def test_a_real_fusion_sample_reads_its_sweep_once_for_input_and_depth(nuscenes_root, monkeypatch):
    from geomap.data.nuscenes_samples import nuscenes_samples
    from geomap.data.samples import CameraSample

    frame = nuscenes_samples(nuscenes_root.root, "v1.0-mini", "val")[0].to_frame()
    frame.meta = json.loads(json.dumps(frame.meta))
    frame.gt = [MapElement(0, [[0.0, -30.0], [0.0, 30.0]])]
    reads = []
    load = CameraSample.load_lidar
    monkeypatch.setattr(CameraSample, "load_lidar", lambda self: reads.append(1) or load(self))
    b = InputBuilder("fusion", Canvas().resized(64, 32), image_size=(90, 160))
    x, t = dense_truth(b, frame, 0, 16)
    assert len(reads) == 1  # the input's sweep is the depth truth's
    reads.clear()
    views: dict = {}
    b.sample(frame, 0, views=views)
    from geomap.data.rendered import real_view_truth

    fresh = real_view_truth(b, frame, views["rig"])  # reads the sweep itself: the same depth
    assert len(reads) == 2 and torch.equal(views["points"], x["points"])
    assert bool(torch.isfinite(t["depth"]).any())
    from geomap.data.rendered import crop_truth
    from geomap.model.dense import cell_min_depth

    crop = b.augmentation(0, synthetic=False)[1]
    want = cell_min_depth(crop_truth(fresh, crop, tuple(x["images"].shape[-2:]))["depth"][:, 0], 16)
    assert torch.equal(t["depth"], want)
