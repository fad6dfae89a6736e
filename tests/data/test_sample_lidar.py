"""Real LiDAR sweeps as a training source: the nuScenes / Argoverse 2 sample's own sweep reaches
the lidar and fusion inputs in the sample's geomap ego frame (fixtures in the datasets' layouts)."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from geomap.data.av2_sensor import av2_sensor_samples
from geomap.data.nuscenes_samples import nuscenes_samples
from geomap.data.samples import CameraSample
from geomap.engine.config import TrainConfig
from geomap.engine.inputs import InputBuilder, sensor_frames
from geomap.render import Canvas
from tests.data import sensor_fixtures as _fx
from tests.data.test_samples import _nus_geomap

CANVAS = Canvas().resized(64, 32)
# geomap ego <- nuScenes / AV2 ego (x forward, y left), written out: x_g = -y, y_g = x
AXES = np.array([[0.0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def _model_points(frame, option="lidar"):
    """What the network receives: the builder's sample, collated as a batch of one."""
    b = InputBuilder(option, CANVAS, image_size=(90, 160))
    x = b.collate([b.sample(frame, seed=0)])
    return x["points"][0, :int(x["num_points"][0])].numpy()


def test_nuscenes_key_sweep_reaches_the_model(nuscenes_root):
    samples = nuscenes_samples(nuscenes_root.root, "v1.0-mini", "val")
    assert len(samples) == 4
    for s in samples:
        raw, ep, calib = nuscenes_root.lidar[(s.sample_token, False)]
        frame = s.to_frame()
        frame.meta = json.loads(json.dumps(frame.meta))  # as a frames file carries it
        got = _model_points(frame)
        # by hand: sensor -> nuScenes ego (calibrated_sensor) -> geomap axes; the sample's ego frame
        # is this sweep's own (level) ego pose, so no ego motion is involved
        want = (AXES @ _fx.matrix(calib) @ np.c_[raw[:, :3], np.ones(len(raw))].T).T[:, :3]
        np.testing.assert_allclose(got[:, :3], want, atol=1e-4)
        np.testing.assert_array_equal(got[:, 3], raw[:, 3])  # intensity
        assert got.shape[1] == 5 and not got[:, 4].any()  # the key frame's time lag (0) in place of the ring
        # and the static world points sit where the map frame's global -> ego chain puts them
        for i, p in enumerate(nuscenes_root.static):
            np.testing.assert_allclose(got[i, :3], _nus_geomap(p, ep)[:3], atol=1e-4)
        assert s.tokens["lidar_sample_data"] == f"sd_{s.sample_token}_6_0"


def test_nuscenes_previous_sweep_is_motion_compensated(nuscenes_root):
    cfg = TrainConfig.from_dict({"data": {"source": "nuscenes", "val_source": "nuscenes", "input": "fusion",
                                          "dataroot": str(nuscenes_root.root), "lidar_sweeps": 2,
                                          "image_size": [90, 160]}})
    frames = sensor_frames(cfg, "val")
    s = CameraSample.from_frame(frames[0])
    got = _model_points(frames[0], "fusion")
    key, ep, _ = nuscenes_root.lidar[(s.sample_token, False)]
    prev, ep_prev, calib = nuscenes_root.lidar[(s.sample_token, True)]
    assert len(got) == len(key) + len(prev) - 1  # the ego's own return is dropped from the earlier sweep
    assert np.abs(np.asarray(ep["translation"]) - ep_prev["translation"]).max() > 0.4  # the ego moved
    n = len(key)
    # the earlier sweep by hand: its sensor -> its ego -> global -> the key frame's ego -> geomap axes
    chain = AXES @ np.linalg.inv(_fx.matrix(ep)) @ _fx.matrix(ep_prev) @ _fx.matrix(calib)
    want = (chain @ np.c_[prev[:-1, :3], np.ones(len(prev) - 1)].T).T[:, :3]
    np.testing.assert_allclose(got[n:, :3], want, atol=1e-4)
    np.testing.assert_allclose(got[n:, :3], got[:n - 1, :3], atol=1e-4)  # static points: one place
    np.testing.assert_array_equal(got[n:, 3], prev[:-1, 3])
    lidar = s.load_lidar()
    np.testing.assert_allclose(lidar.time_lag, [0.0] * n + [0.05] * (n - 1), atol=1e-9)
    # the model's column 4: the time lag, the key sweep 0 and the earlier one 50 ms (the fixture's clocks)
    np.testing.assert_array_equal(got[:, 4], np.float32([0.0] * n + [0.05] * (n - 1)))


def test_missing_or_absent_sweeps_are_clear_errors(nuscenes_root, tmp_path):
    root = tmp_path / "nus"
    shutil.copytree(nuscenes_root.root, root)
    s = nuscenes_samples(root, "v1.0-mini", "val")[0]
    victim = root / s.lidar["sweeps"][0]["path"]
    victim.unlink()
    with pytest.raises(FileNotFoundError, match=str(victim).replace(".", r"\.")):
        _model_points(s.to_frame())
    none = nuscenes_samples(root, "v1.0-mini", "val", lidar_sweeps=0)[0]
    assert none.lidar is None and "lidar" not in none.to_frame().meta["camera_sample"]
    with pytest.raises(ValueError, match="carries no LiDAR sweep"):
        _model_points(none.to_frame(), "fusion")
    with pytest.raises(ValueError, match="lidar_sweeps"):
        nuscenes_samples(root, "v1.0-mini", "val", lidar_sweeps=-1)
    with pytest.raises(ValueError, match="lidar"):
        CameraSample("t", ["c"], ["p"], [[1, 1]], np.eye(3)[None], np.eye(4)[None], np.eye(4), lidar={"x": 1})


def _pose(av2_log, t):
    i = int(np.flatnonzero(av2_log.pose_timestamps == t)[0])
    p = av2_log.poses
    return _fx.matrix({"rotation": [p[k][i] for k in ("qw", "qx", "qy", "qz")],
                       "translation": [p[k][i] for k in ("tx_m", "ty_m", "tz_m")]})


def test_av2_nearest_sweep_reaches_the_model(av2_log, tmp_path):
    log = tmp_path / av2_log.log.name
    shutil.copytree(av2_log.log, log)
    pts = av2_log.pose_timestamps
    offsets = (20e6, 0.0, 70e6)  # the third reference's only sweep is 70 ms away
    sweeps = [int(pts[np.argmin(np.abs(pts - (t + d)))]) for t, d in zip(av2_log.refs, offsets)]
    assert abs(sweeps[0] - av2_log.refs[0] - 20e6) < 10e6 and sweeps[2] - av2_log.refs[2] > 50e6
    cols = _fx.write_av2_lidar(log, pts, av2_log.poses, sweeps)
    res = av2_sensor_samples(log, rate=0)
    assert [s.tokens["timestamp"] for s in res.samples] == [av2_log.refs[0]]
    assert "ring_side_left" in res.skipped[av2_log.refs[1]] and "LiDAR" in res.skipped[av2_log.refs[2]]
    assert len(av2_sensor_samples(log, rate=0, lidar_tolerance_ms=100).samples) == 2
    s = res.samples[0]
    assert s.lidar["sweeps"][0]["path"].endswith(f"sensors/lidar/{sweeps[0]}.feather")
    got = _model_points(s.to_frame())
    c = cols[sweeps[0]]
    ego = np.stack([c["x"], c["y"], c["z"]], 1).astype(np.float64)  # the float16 values as stored
    # by hand: AV2 ego at the sweep -> city -> AV2 ego at the reference -> geomap axes, road at z = 0
    lift = np.eye(4)
    lift[2, 3] = 0.33
    chain = AXES @ lift @ np.linalg.inv(_pose(av2_log, av2_log.refs[0])) @ _pose(av2_log, sweeps[0])
    np.testing.assert_allclose(got[:, :3], (chain @ np.c_[ego, np.ones(4)].T).T[:, :3], atol=1e-4)
    np.testing.assert_array_equal(got[:, 3], c["intensity"])
    assert not got[:, 4].any()  # one sweep: time lag 0 (mmdet3d's layout drops the laser number)
    # the ego motion over the 20 ms matters: without it the points would be off by decimetres
    no_motion = (AXES @ lift @ np.c_[ego, np.ones(4)].T).T[:, :3]
    assert np.abs(got[:, :3] - no_motion).max() > 0.1
    (log / "sensors" / "lidar" / f"{sweeps[0]}.feather").unlink()
    with pytest.raises(FileNotFoundError, match=f"{sweeps[0]}.feather"):
        _model_points(s.to_frame(), "fusion")
