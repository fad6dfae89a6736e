"""On-disk fixtures of real sensor datasets (helpers of conftest.py), written by the tests in the datasets' exact layouts.

- ``nuscenes_root``: a nuScenes dataroot (``v1.0-mini/*.json`` tables with the real field
  names, ``samples/CAM_*/*.jpg`` tiny JPEGs, ``maps/expansion/boston-seaport.json``) holding the
  ten v1.0-mini scene names, two keyframes each. The ego moves (10 m/s, turning) so that each
  camera's ``ego_pose`` differs from the sample's; every camera sees one known ground point,
  drawn as a 3 x 3 white block at the pixel the devkit's chain gives
  (global -> ego at the camera's time -> sensor -> intrinsics).
- ``av2_log``: an Argoverse 2 sensor log with the **real** calibration, poses and map of
  ``../shared/data/av2`` and JPEGs at 1/8 of the calibrated size (a downsampled copy); three
  reference times, the second with ``ring_side_left`` 40 ms late (out of tolerance).
"""
from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

AV2_SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "av2" / \
    "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
MINI_SCENES = ["scene-0061", "scene-0553", "scene-0655", "scene-0757", "scene-0796", "scene-1077", "scene-1094",
               "scene-1100", "scene-0103", "scene-0916"]
CAMS = {  # position in the nuScenes ego frame (x fwd, y left), yaw (deg), pitch down (deg), fx
    "CAM_FRONT": ((1.70, 0.02, 1.51), 0.0, 2.0, 126.6),
    "CAM_FRONT_RIGHT": ((1.55, -0.49, 1.50), -55.0, 1.0, 126.1),
    "CAM_FRONT_LEFT": ((1.52, 0.49, 1.51), 55.0, 1.5, 127.3),
    "CAM_BACK": ((0.03, 0.00, 1.58), 180.0, 2.5, 80.9),
    "CAM_BACK_LEFT": ((1.04, 0.48, 1.56), 110.0, 0.5, 125.7),
    "CAM_BACK_RIGHT": ((1.05, -0.48, 1.56), -110.0, 1.0, 126.0),
}
H, W = 90, 160


def quat_wxyz(r: np.ndarray) -> list:
    x, y, z, w = Rotation.from_matrix(r).as_quat()
    return [float(w), float(x), float(y), float(z)]


def matrix(rec) -> np.ndarray:
    """4 x 4 from a {rotation [w x y z], translation} record (scipy, independent of geomap)."""
    w, x, y, z = rec["rotation"]
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    m[:3, 3] = rec["translation"]
    return m


def draw(path: Path, h: int, w: int, uv) -> None:
    img = np.zeros((h, w, 3), np.uint8)
    iu, iv = int(round(uv[0])), int(round(uv[1]))
    img[max(iv - 1, 0):iv + 2, max(iu - 1, 0):iu + 2] = 255
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, 98])


def project(k, sensor_from_point) -> np.ndarray:
    p = sensor_from_point[:3]
    assert p[2] > 0
    q = np.asarray(k) @ p
    return q[:2] / q[2]


# -- nuScenes map expansion (hand-made) ------------------------------------------------------
def map_expansion() -> dict:
    """Road x 0..120 (y -10..10), intersection x 120..140 (y -12..12), lane y 0..3.5, crossing
    x 110..114, stop line x 106..108 (y -10..0), carpark x 80..95 (y 12..25), dividers y = 0, 3.5."""
    d = {k: [] for k in ("node", "line", "polygon", "drivable_area", "road_segment", "road_block", "lane",
                         "ped_crossing", "walkway", "stop_line", "carpark_area", "road_divider", "lane_divider")}
    d["version"] = "1.3"

    def nodes(pts):
        toks = []
        for x, y in pts:
            toks.append(f"n{len(d['node'])}")
            d["node"].append({"token": toks[-1], "x": float(x), "y": float(y)})
        return toks

    def poly(x0, y0, x1, y1):
        tok = f"p{len(d['polygon'])}"
        d["polygon"].append({"token": tok, "exterior_node_tokens": nodes([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]),
                             "holes": []})
        return tok

    def line(pts):
        tok = f"l{len(d['line'])}"
        d["line"].append({"token": tok, "node_tokens": nodes(pts)})
        return tok

    p_road, p_int = poly(0, -10, 120, 10), poly(120, -12, 140, 12)
    d["drivable_area"].append({"token": "da0", "polygon_tokens": [p_road, p_int]})
    d["road_segment"] += [{"token": "rs0", "polygon_token": p_road, "is_intersection": False, "drivable_area_token": "da0"},
                          {"token": "rs1", "polygon_token": p_int, "is_intersection": True, "drivable_area_token": "da0"}]
    d["lane"].append({"token": "ln0", "polygon_token": poly(0, 0, 120, 3.5), "lane_type": "CAR",
                      "from_edge_line_token": "", "to_edge_line_token": "", "left_lane_divider_segments": [],
                      "right_lane_divider_segments": []})
    d["ped_crossing"].append({"token": "pc0", "polygon_token": poly(110, -10, 114, 10), "road_segment_token": "rs0"})
    d["stop_line"].append({"token": "sl0", "polygon_token": poly(106, -10, 108, 0), "stop_line_type": "PED_CROSSING",
                           "ped_crossing_tokens": ["pc0"], "traffic_light_tokens": [], "road_block_token": None})
    d["carpark_area"].append({"token": "cp0", "polygon_token": poly(80, 12, 95, 25), "orientation": 0.0,
                              "road_block_token": None})
    d["road_divider"].append({"token": "rd0", "line_token": line([(0, 0), (120, 0)]), "road_segment_token": "rs0"})
    d["lane_divider"].append({"token": "ld0", "line_token": line([(0, 3.5), (120, 3.5)]),
                              "lane_divider_segments": []})
    return d


def _sensor_records():
    sensors, calibs = [], []
    for i, (name, (pos, yaw, pitch, fx)) in enumerate(CAMS.items()):
        r0 = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # OpenCV camera -> ego (looking forward)
        r = Rotation.from_euler("z", yaw, degrees=True).as_matrix() @ r0 @ \
            Rotation.from_euler("x", -pitch, degrees=True).as_matrix()
        k = [[fx, 0.0, 81.3 - i * 0.4], [0.0, fx, 47.2 + i * 0.3], [0.0, 0.0, 1.0]]
        sensors.append({"token": f"sen{i}", "channel": name, "modality": "camera"})
        calibs.append({"token": f"cs{i}", "sensor_token": f"sen{i}", "translation": list(pos),
                       "rotation": quat_wxyz(r), "camera_intrinsic": k})
    sensors.append({"token": "senL", "channel": "LIDAR_TOP", "modality": "lidar"})
    calibs.append({"token": "csL", "sensor_token": "senL", "translation": [0.94, 0.0, 1.84],
                   "rotation": quat_wxyz(Rotation.from_euler("z", -90, degrees=True).as_matrix()),
                   "camera_intrinsic": []})
    return sensors, calibs


def _ego(t_us, t0_us, x0):
    """Ego pose (nuScenes record) at time t: 10 m/s, yaw 3 deg + 0.2 rad/s (a turn)."""
    dt = (t_us - t0_us) * 1e-6
    yaw = math.radians(3.0) + 0.2 * dt
    x, y = x0 + 10.0 * dt * math.cos(yaw), 0.2 + 10.0 * dt * math.sin(yaw)
    return {"translation": [x, y, 0.0], "rotation": [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]}


LIDAR_STATIC = np.array([[112.0, 4.0, 0.0], [96.0, -7.5, 1.2], [105.0, 9.0, 3.0]])  # global points every sweep sees


def write_pcd(path: Path, ego_pose, calib, k: int):
    """A LIDAR_TOP ``.pcd.bin``: the static global points in the sensor frame (intensity 10 k + i,
    ring i) and one return 0.5 m from the sensor (the ego itself, intensity 99)."""
    sensor_from_global = np.linalg.inv(matrix(calib)) @ np.linalg.inv(matrix(ego_pose))
    p = (sensor_from_global @ np.c_[LIDAR_STATIC, np.ones(len(LIDAR_STATIC))].T).T[:, :3]
    rows = [[*q, 10.0 * k + i, float(i)] for i, q in enumerate(p)] + [[0.3, 0.4, -1.0, 99.0, 5.0]]
    pts = np.asarray(rows, np.float32)
    path.parent.mkdir(parents=True, exist_ok=True)
    pts.tofile(path)
    return pts, ego_pose, calib


def write_nuscenes(root: Path) -> SimpleNamespace:
    """Write the nuScenes fixture under ``root``; returns what the tests check against."""
    tab = {k: [] for k in ("scene", "log", "sample", "sample_data", "ego_pose")}
    tab["sensor"], tab["calibrated_sensor"] = _sensor_records()
    tab["log"].append({"token": "log0", "location": "boston-seaport", "logfile": "n015-fixture", "vehicle": "n015",
                       "date_captured": "2018-07-24"})
    calib = {c["sensor_token"]: c for c in tab["calibrated_sensor"]}
    expected = {}  # sample token -> {camera: (global point, uv)}
    lidar_points = {}  # (sample token, is the previous sweep) -> (sensor-frame points, ego_pose, calib)
    for si, name in enumerate(MINI_SCENES):
        toks = [f"s{si}_{j}" for j in range(2)]
        tab["scene"].append({"token": f"sc{si}", "name": name, "log_token": "log0", "nbr_samples": 2,
                             "first_sample_token": toks[0], "last_sample_token": toks[-1], "description": "fixture"})
        for j, tok in enumerate(toks):
            t0 = 1_532_402_927_000_000 + si * 100_000_000 + j * 500_000
            x0 = 100.0 + 2.0 * j + 0.5 * si
            tab["sample"].append({"token": tok, "timestamp": t0, "scene_token": f"sc{si}",
                                  "prev": toks[j - 1] if j else "", "next": toks[j + 1] if j + 1 < len(toks) else ""})
            expected[tok] = {}
            for c, sensor in enumerate(tab["sensor"]):
                for sweep in (False, True):
                    lidar = sensor["channel"] == "LIDAR_TOP"  # the sample's timestamp is the lidar's
                    t = t0 + (0 if lidar else (c - 3) * 12_000) + ((-50_000 if lidar else 25_000) if sweep else 0)
                    ep = dict(_ego(t, t0, x0), token=f"ep_{tok}_{c}_{int(sweep)}", timestamp=t)
                    tab["ego_pose"].append(ep)
                    ch = sensor["channel"]
                    cam = ch.startswith("CAM")
                    fn = f"{'sweeps' if sweep else 'samples'}/{ch}/n015-fixture__{ch}__{t}.{'jpg' if cam else 'pcd.bin'}"
                    tab["sample_data"].append({
                        "token": f"sd_{tok}_{c}_{int(sweep)}", "sample_token": tok, "ego_pose_token": ep["token"],
                        "calibrated_sensor_token": calib[sensor["token"]]["token"], "timestamp": t,
                        "fileformat": "jpg" if cam else "pcd", "is_key_frame": not sweep, "height": H if cam else 0,
                        "width": W if cam else 0, "filename": fn,
                        "prev": f"sd_{tok}_{c}_1" if lidar and not sweep else "", "next": ""})
                    if lidar:  # the sweep before the key frame is its prev
                        lidar_points[(tok, sweep)] = write_pcd(root / fn, ep, calib[sensor["token"]], si + j + sweep)
                    if not cam or sweep:
                        continue
                    pos, yaw, _, _ = CAMS[ch]
                    a = math.radians(yaw)
                    p_ego = np.array([pos[0] + 8 * math.cos(a) - 1.0 * math.sin(a),
                                      pos[1] + 8 * math.sin(a) + 1.0 * math.cos(a), 0.0, 1.0])
                    e = matrix(ep)
                    p_glob = e @ p_ego
                    s = matrix(calib[sensor["token"]])
                    uv = project(calib[sensor["token"]]["camera_intrinsic"], np.linalg.inv(s) @ np.linalg.inv(e) @ p_glob)
                    assert 2 <= uv[0] <= W - 3 and 2 <= uv[1] <= H - 3, (ch, uv)
                    draw(root / fn, H, W, uv)
                    expected[tok][ch] = (p_glob, uv, _ego(t0, t0, x0))
    folder = root / "v1.0-mini"
    folder.mkdir(parents=True)
    for name in ("scene", "log", "sample", "sample_data", "calibrated_sensor", "sensor", "ego_pose"):
        (folder / f"{name}.json").write_text(json.dumps(tab[name]))
    (root / "maps" / "expansion").mkdir(parents=True)
    (root / "maps" / "expansion" / "boston-seaport.json").write_text(json.dumps(map_expansion()))
    return SimpleNamespace(root=root, expected=expected, tables=tab, lidar=lidar_points, static=LIDAR_STATIC)


# -- Argoverse 2 sensor log (real calibration, poses and map) ---------------------------------
AV2_RING = ("ring_front_center", "ring_front_left", "ring_front_right", "ring_side_left", "ring_side_right",
            "ring_rear_left", "ring_rear_right")


def write_av2(root: Path, shrink: int = 8) -> SimpleNamespace:
    import pyarrow.feather as feather

    if not AV2_SHARED.is_dir():
        pytest.skip("the Argoverse 2 sample log is not available")
    log = root / AV2_SHARED.name
    (log / "calibration").mkdir(parents=True)
    for f in ("intrinsics.feather", "egovehicle_SE3_sensor.feather"):
        shutil.copy(AV2_SHARED / "calibration" / f, log / "calibration" / f)
    shutil.copy(AV2_SHARED / "city_SE3_egovehicle.feather", log / "city_SE3_egovehicle.feather")
    shutil.copytree(AV2_SHARED / "map", log / "map")
    poses = feather.read_table(log / "city_SE3_egovehicle.feather").to_pydict()
    pts = np.asarray(poses["timestamp_ns"], dtype=np.int64)
    intr = feather.read_table(log / "calibration" / "intrinsics.feather").to_pydict()
    extr = feather.read_table(log / "calibration" / "egovehicle_SE3_sensor.feather").to_pydict()

    def pose_at(i, names, tab):
        j = tab["sensor_name"].index(names) if isinstance(names, str) else i
        return matrix({"rotation": [tab[k][j] for k in ("qw", "qx", "qy", "qz")],
                       "translation": [tab[k][j] for k in ("tx_m", "ty_m", "tz_m")]})

    def nearest(t):
        return int(np.argmin(np.abs(pts - t)))

    refs = [int(pts[600]), int(pts[1200]), int(pts[1800])]
    expected, late = {}, {}
    for r, t_ref in enumerate(refs):
        expected[t_ref] = {}
        for c, cam in enumerate(AV2_RING):
            want = t_ref + c * 3_000_000 + (40_000_000 if (r == 1 and cam == "ring_side_left") else 0)
            i = nearest(want) if c else nearest(t_ref)
            t = int(pts[i])
            if r == 1 and cam == "ring_side_left":
                late[t_ref] = t
            e = pose_at(i, None, poses)
            s = pose_at(None, cam, extr)
            ci = intr["sensor_name"].index(cam)
            k = np.array([[intr["fx_px"][ci], 0, intr["cx_px"][ci]], [0, intr["fy_px"][ci], intr["cy_px"][ci]],
                          [0, 0, 1]])
            h0, w0 = int(intr["height_px"][ci]), int(intr["width_px"][ci])
            # a road point 12 m along the camera's viewing direction, 1 m to its left, in the ego frame at t
            fwd = s[:3, 2].copy()
            fwd[2] = 0
            fwd /= np.linalg.norm(fwd)
            left = np.array([-fwd[1], fwd[0], 0.0])
            p_ego = np.r_[s[:2, 3] + 12 * fwd[:2] + 1.0 * left[:2], -0.33, 1.0]
            p_city = e @ p_ego
            uv = project(k, np.linalg.inv(s) @ p_ego)
            h, w = h0 // shrink, w0 // shrink
            uv_small = (uv + 0.5) * np.array([w / w0, h / h0]) - 0.5
            assert 2 <= uv_small[0] <= w - 3 and 2 <= uv_small[1] <= h - 3, (cam, uv_small)
            draw(log / "sensors" / "cameras" / cam / f"{t}.jpg", h, w, uv_small)
            expected[t_ref][cam] = (p_city, uv_small, t)
    return SimpleNamespace(log=log, refs=refs, expected=expected, late=late, pose_timestamps=pts, poses=poses)


def write_av2_lidar(log: Path, pose_timestamps, poses, sweeps) -> dict:
    """Write ``sensors/lidar/<timestamp_ns>.feather`` sweeps (AV2 columns, float16 x y z) at the
    pose timestamps ``sweeps`` holds: city points 8 to 30 m around the ego, in the ego frame of the
    sweep's time. Returns ``{timestamp: table columns as written}``."""
    import pyarrow as pa
    import pyarrow.feather as feather

    folder = log / "sensors" / "lidar"
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for n, t in enumerate(sweeps):
        i = int(np.flatnonzero(pose_timestamps == t)[0])
        e = matrix({"rotation": [poses[k][i] for k in ("qw", "qx", "qy", "qz")],
                    "translation": [poses[k][i] for k in ("tx_m", "ty_m", "tz_m")]})
        local = np.array([[12.0, 3.0, -0.3], [-8.0, -5.5, 0.8], [25.0, -11.0, 1.5], [3.0, 30.0, -0.2]])
        city = (e @ np.c_[local, np.ones(4)].T).T
        ego = (np.linalg.inv(e) @ city.T).T[:, :3]
        cols = {"x": ego[:, 0].astype(np.float16), "y": ego[:, 1].astype(np.float16),
                "z": ego[:, 2].astype(np.float16), "intensity": np.array([5, 50, 150, 250], np.uint8) + n,
                "laser_number": np.array([0, 17, 32, 63], np.uint8), "offset_ns": np.array([0, 1, 2, 3], np.int32)}
        feather.write_feather(pa.table(cols), str(folder / f"{int(t)}.feather"))
        out[int(t)] = cols
    return out
