"""Real LiDAR sweeps: nuScenes .pcd.bin + tables and Argoverse 2 feather, on fixtures written here."""
import json
import math

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest

from geomap.data.lidar import (AV2_LIDAR_COLUMNS, NuScenesLidar, av2_sweep_paths, read_av2_sweep, read_pcd_bin,
                               se3_from_record, sensor_to_geomap)


def _yaw_quat(yaw):
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _se3_yaw(t, yaw):
    """Independent reference: a z-rotation by yaw and a translation."""
    m = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = t
    return m


# nuScenes LIDAR_TOP: 0.94 m ahead, 1.84 m up, rotated -90 degrees (its x axis points right)
CALIB = {"token": "cs", "sensor_token": "lidar", "translation": [0.94, 0.0, 1.84], "rotation": _yaw_quat(-math.pi / 2)}
POSES = {"ep0": ([100.0, 50.0, 0.0], math.radians(30)), "ep1": ([98.5, 49.0, 0.0], math.radians(28)),
         "ep2": ([97.0, 48.1, 0.0], math.radians(26))}
STATIC = np.array([110.0, 60.0, 0.5])  # a static world point seen by all sweeps


def _sensor_coords(world, pose_token):
    t, yaw = POSES[pose_token]
    ego_from_world = np.linalg.inv(_se3_yaw(t, yaw))
    sensor_from_ego = np.linalg.inv(_se3_yaw(CALIB["translation"], -math.pi / 2))
    return (sensor_from_ego @ ego_from_world @ np.append(world, 1.0))[:3]


@pytest.fixture
def nuscenes_root(tmp_path):
    root = tmp_path / "nuscenes"
    (root / "v1.0-mini").mkdir(parents=True)
    (root / "samples" / "LIDAR_TOP").mkdir(parents=True)
    (root / "sweeps" / "LIDAR_TOP").mkdir(parents=True)
    records = []
    chain = [("sd0", "ep0", 1_000_000_000, True, "samples"), ("sd1", "ep1", 999_950_000, False, "sweeps"),
             ("sd2", "ep2", 999_900_000, False, "sweeps")]
    for k, (tok, pose, ts, key, folder) in enumerate(chain):
        p = _sensor_coords(STATIC, pose)
        pts = np.array([[*p, 20.0 + k, 7.0], [0.3, 0.2, -1.0, 5.0, 1.0]], np.float32)  # 2nd: on the ego itself
        fn = f"{folder}/LIDAR_TOP/{tok}.pcd.bin"
        pts.tofile(root / fn)
        records.append({"token": tok, "sample_token": "s0" if key else "s0", "ego_pose_token": pose,
                        "calibrated_sensor_token": "cs", "timestamp": ts, "fileformat": "pcd", "is_key_frame": key,
                        "height": 0, "width": 0, "filename": fn,
                        "prev": chain[k + 1][0] if k + 1 < len(chain) else "", "next": chain[k - 1][0] if k else ""})
    records.append({"token": "cam0", "sample_token": "s0", "ego_pose_token": "ep0", "calibrated_sensor_token": "cs_cam",
                    "timestamp": 1_000_000_000, "is_key_frame": True, "filename": "samples/CAM_FRONT/x.jpg",
                    "prev": "", "next": ""})
    tables = {
        "sample_data": records,
        "calibrated_sensor": [CALIB, {"token": "cs_cam", "sensor_token": "cam", "translation": [1, 0, 1.5],
                                      "rotation": [1, 0, 0, 0], "camera_intrinsic": []}],
        "ego_pose": [{"token": k, "timestamp": 0, "translation": t, "rotation": _yaw_quat(y)}
                     for k, (t, y) in POSES.items()],
        "sensor": [{"token": "lidar", "channel": "LIDAR_TOP", "modality": "lidar"},
                   {"token": "cam", "channel": "CAM_FRONT", "modality": "camera"}],
    }
    for name, rows in tables.items():
        (root / "v1.0-mini" / f"{name}.json").write_text(json.dumps(rows))
    return root


def test_pcd_bin_roundtrip(tmp_path):
    pts = np.array([[1.5, -2.25, 0.125, 17.0, 31.0], [0, 0, 0, 0, 0]], np.float32)
    pts.tofile(tmp_path / "a.pcd.bin")
    np.testing.assert_array_equal(read_pcd_bin(tmp_path / "a.pcd.bin"), pts)
    np.arange(7, dtype=np.float32).tofile(tmp_path / "b.pcd.bin")
    with pytest.raises(ValueError, match="records of 5 values, got 7"):
        read_pcd_bin(tmp_path / "b.pcd.bin")
    with pytest.raises(FileNotFoundError):
        read_pcd_bin(tmp_path / "none.pcd.bin")


def test_se3_from_record_matches_reference():
    rec = {"translation": [1.0, -2.0, 0.5], "rotation": _yaw_quat(0.7)}
    np.testing.assert_allclose(se3_from_record(rec), _se3_yaw([1.0, -2.0, 0.5], 0.7), atol=1e-12)
    with pytest.raises(ValueError, match="translation"):
        se3_from_record({"rotation": [1, 0, 0, 0]})


def test_lidar_top_axes_to_geomap():
    # the sensor's x axis points right and its y axis forward: geomap x = sensor x, y = sensor y + 0.94
    p = np.array([[2.0, 5.0, -1.0, 9.0, 4.0]], np.float32)
    np.testing.assert_allclose(sensor_to_geomap(p, CALIB), [[2.0, 5.94, 0.84, 9.0, 4.0]], atol=1e-5)


def test_nuscenes_single_sweep(nuscenes_root):
    lidar = NuScenesLidar(nuscenes_root)
    tok = lidar.sample_data_token("s0")
    assert tok == "sd0"
    sweep = lidar.load(tok)
    t, yaw = POSES["ep0"]
    ego = (np.linalg.inv(_se3_yaw(t, yaw)) @ np.append(STATIC, 1.0))[:3]  # nuScenes ego: x forward, y left
    want = [-ego[1], ego[0], ego[2]]
    np.testing.assert_allclose(sweep.points[0, :3], want, atol=1e-4)
    assert sweep.points[0, 3:].tolist() == [20.0, 7.0]
    assert len(sweep.points) == 2 and sweep.time_lag.tolist() == [0, 0] and sweep.sweep.tolist() == [0, 0]


def test_nuscenes_multisweep_ego_motion_compensation(nuscenes_root):
    sweep = NuScenesLidar(nuscenes_root).load("sd0", sweeps=3, remove_close=1.0)
    # the static point lands at one place from all three sweeps although the ego moved 3.5 m and turned 4 deg
    static = sweep.points[sweep.points[:, 3] >= 20]
    assert len(static) == 3
    np.testing.assert_allclose(static[:, :3], np.repeat(static[:1, :3], 3, 0), atol=1e-4)
    np.testing.assert_allclose(sorted(static[:, 3]), [20, 21, 22])
    np.testing.assert_allclose(sorted(sweep.time_lag[sweep.points[:, 3] >= 20]), [0.0, 0.05, 0.1], atol=1e-6)
    # the near-sensor return is kept in the key sweep only (remove_close acts on the previous sweeps)
    assert (sweep.points[:, 3] == 5.0).sum() == 1 and sweep.sweep.tolist().count(0) == 2
    # without compensation the raw sensor coordinates would differ by metres
    raw = [_sensor_coords(STATIC, p) for p in ("ep0", "ep2")]
    assert np.linalg.norm(raw[0] - raw[1]) > 2.0


def test_nuscenes_chain_end_and_errors(nuscenes_root):
    lidar = NuScenesLidar(nuscenes_root)
    assert set(lidar.load("sd1", sweeps=10).sweep.tolist()) == {0, 1}  # sd1 -> sd2 -> end
    with pytest.raises(KeyError, match="no key-frame LIDAR_TOP"):
        lidar.sample_data_token("nope")
    with pytest.raises(KeyError, match="unknown token"):
        lidar.load("nope")
    with pytest.raises(ValueError, match="sweeps"):
        lidar.load("sd0", sweeps=0)


def _write_av2(path, n=4):
    cols = {"x": np.array([10.0, -3.5, 0.25, 60.0][:n], np.float16), "y": np.array([2.0, 1.5, -4.0, 0.0][:n], np.float16),
            "z": np.array([0.5, -0.25, 1.0, 2.0][:n], np.float16), "intensity": np.array([30, 255, 0, 7][:n], np.uint8),
            "laser_number": np.array([7, 63, 0, 32][:n], np.uint8), "offset_ns": np.array([0, 10, 20, 30][:n], np.int32)}
    feather.write_feather(pa.table(cols), str(path))
    return cols


def test_av2_sweep(tmp_path):
    folder = tmp_path / "log" / "sensors" / "lidar"
    folder.mkdir(parents=True)
    _write_av2(folder / "315967376959702000.feather", 2)
    cols = _write_av2(folder / "315967376859506000.feather")
    table = feather.read_table(str(folder / "315967376859506000.feather"))
    assert tuple(table.column_names) == AV2_LIDAR_COLUMNS
    assert [str(t) for t in table.schema.types] == ["halffloat", "halffloat", "halffloat", "uint8", "uint8", "int32"]
    paths = av2_sweep_paths(tmp_path / "log")
    assert [t for t, _ in paths] == [315967376859506000, 315967376959702000]
    pts = read_av2_sweep(paths[0][1])
    assert pts.dtype == np.float32 and pts.shape == (4, 5)
    # AV2 ego (x forward, y left) -> geomap (x right, y forward)
    np.testing.assert_array_equal(pts[:, 0], -cols["y"].astype(np.float32))
    np.testing.assert_array_equal(pts[:, 1], cols["x"].astype(np.float32))
    np.testing.assert_array_equal(pts[:, 2], cols["z"].astype(np.float32))
    assert pts[:, 3].tolist() == [30, 255, 0, 7] and pts[:, 4].tolist() == [7, 63, 0, 32]


def test_av2_errors(tmp_path):
    feather.write_feather(pa.table({"x": np.zeros(2, np.float16)}), str(tmp_path / "1.feather"))
    with pytest.raises(ValueError, match="missing column"):
        read_av2_sweep(tmp_path / "1.feather")
    with pytest.raises(FileNotFoundError):
        read_av2_sweep(tmp_path / "2.feather")


# -- the per-point time lag (mmdet3d LoadPointsFromMultiSweeps: column 4 = t_key - t_sweep, seconds) --------
T_US = (1_532_402_928_147_847, 1_532_402_928_098_105, 1_532_402_928_047_332)  # key frame, then two before it
LAGS = (0.0, 0.049742, 0.100515)  # by hand: (T_US[0] - T_US[k]) microseconds in seconds
SIZES = (3, 2, 4)  # points per sweep (the last sweep also has one return within 1 m, dropped)


def _three_sweeps(tmp_path):
    """Tables of three LIDAR_TOP sweeps at T_US (identity poses) and their files."""
    sd, cs, ep = {}, {"cs": {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0]}}, {}
    rng = np.random.default_rng(0)
    for k, (t, n) in enumerate(zip(T_US, SIZES)):
        pts = np.c_[rng.uniform(5, 20, (n, 2)), rng.uniform(-1, 1, (n, 1)), np.full((n, 1), 10.0 * k),
                    np.arange(n, dtype=np.float64)[:, None] + 3].astype(np.float32)
        if k == 2:
            pts = np.r_[pts, np.float32([[0.2, 0.3, -0.5, 99.0, 1.0]])]
        pts.tofile(tmp_path / f"sd{k}.pcd.bin")
        ep[f"ep{k}"] = {"translation": [0, 0, 0], "rotation": [1, 0, 0, 0]}
        sd[f"sd{k}"] = {"token": f"sd{k}", "filename": f"sd{k}.pcd.bin", "calibrated_sensor_token": "cs",
                        "ego_pose_token": f"ep{k}", "timestamp": t, "prev": f"sd{k + 1}" if k < 2 else ""}
    return sd, cs, ep


def test_time_lag_per_point_of_three_sweeps(tmp_path):
    from geomap.data.lidar import TIME_LAG_COLUMN, load_sample_lidar, model_points, nuscenes_sweep_record

    sd, cs, ep = _three_sweeps(tmp_path)
    rec = nuscenes_sweep_record(tmp_path, "sd0", sd, cs, ep, np.eye(4), sweeps=3)
    assert [s["time_lag"] for s in rec["sweeps"]] == pytest.approx(LAGS, abs=1e-12)
    sweep = load_sample_lidar(rec)
    want = np.repeat(LAGS, SIZES)  # every point its sweep's lag, in file order; the key frame's own points 0
    assert sweep.sweep.tolist() == np.repeat([0, 1, 2], SIZES).tolist()  # the near return of sweep 2 is gone
    np.testing.assert_array_equal(sweep.time_lag, want.astype(np.float32))
    # mmdet3d's arithmetic, ts = key timestamp / 1e6 and points_sweep[:, 4] = ts - sweep_ts, agrees to the
    # resolution of float64 seconds since 1970 (2.4e-7 s), which the difference of the integer microseconds avoids
    mm = np.repeat([T_US[0] / 1e6 - t / 1e6 for t in T_US], SIZES)
    np.testing.assert_allclose(sweep.time_lag, mm, rtol=0, atol=5e-7)
    pts = sweep.model_points()
    assert pts.shape == (sum(SIZES), 5) and pts.dtype == np.float32 and TIME_LAG_COLUMN == 4
    np.testing.assert_array_equal(pts[:, 4], want.astype(np.float32))
    np.testing.assert_array_equal(pts[:, :4], sweep.points[:, :4])  # x, y, z, intensity unchanged
    np.testing.assert_array_equal(pts[:, 3], np.repeat([0.0, 10.0, 20.0], SIZES))
    # two sweeps: the chain is cut, the lags of the remaining points are the same
    two = load_sample_lidar(nuscenes_sweep_record(tmp_path, "sd0", sd, cs, ep, np.eye(4), sweeps=2))
    np.testing.assert_array_equal(two.time_lag, np.repeat(LAGS[:2], SIZES[:2]).astype(np.float32))
    with pytest.raises(ValueError, match=r"time_lag: expected \(2,\) finite seconds >= 0"):
        model_points(pts[:2], [0.0, -0.1])
    with pytest.raises(ValueError, match=r"points: expected an array of shape \(N, >= 4\)"):
        model_points(pts[:, :3])


def test_loaded_lags_follow_the_sweep_index(nuscenes_root):
    sweep = NuScenesLidar(nuscenes_root).load("sd0", sweeps=3)
    for k, lag in enumerate((0.0, 0.05, 0.1)):  # the fixture's clocks: 1000, 999.95, 999.9 s
        np.testing.assert_array_equal(sweep.time_lag[sweep.sweep == k], np.float32(lag))
    np.testing.assert_array_equal(sweep.model_points()[:, 4], sweep.time_lag)
