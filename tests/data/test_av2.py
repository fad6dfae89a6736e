"""Argoverse 2 loader against the shipped real logs, recomputed by hand from the raw files."""
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import shapely
from scipy.spatial.transform import Rotation
from shapely import ops
from shapely.geometry import LinearRing, LineString, Point, Polygon, box

from geomap.classes import ClassTable
from geomap.data import MapDataset, SyntheticWorld, is_closed
from geomap.data.av2 import av2_frame, av2_frames, load_av2_log, logged_indices, virtual_poses
from geomap.render.canvas import Canvas

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "av2"
SENSOR = DATA / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
FORECAST = DATA / "forecasting" / "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
pytestmark = pytest.mark.skipif(not SENSOR.is_dir(), reason=f"Argoverse 2 sample logs not found at {DATA}")


@pytest.fixture(scope="module")
def log():
    return load_av2_log(SENSOR)


@pytest.fixture(scope="module")
def raw():
    (path,) = (SENSOR / "map").glob("log_map_archive_*.json")
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def raw_poses():
    import pyarrow.feather as feather
    return feather.read_table(str(SENSOR / "city_SE3_egovehicle.feather")).to_pydict()


def _hand_to_bev(pts_xyz, row):
    """City -> AV2 ego (scipy quaternion, scalar last) -> geomap BEV (x = -y_ego, y = x_ego)."""
    rot = Rotation.from_quat([row["qx"], row["qy"], row["qz"], row["qw"]]).as_matrix()
    t = np.array([row["tx_m"], row["ty_m"], row["tz_m"]])
    ego = (np.asarray(pts_xyz) - t) @ rot  # R^T (p - t) for row vectors
    return np.stack([-ego[:, 1], ego[:, 0]], axis=1)


def _xyz(points):
    return np.array([[p["x"], p["y"], p["z"]] for p in points])


def _pose_row(raw_poses, i):
    return {k: raw_poses[k][i] for k in raw_poses}


PATCH = box(-15, -30, 15, 30)


@pytest.mark.parametrize("k", [0, 10, 25])
def test_logged_frames_match_hand_computation(log, raw, raw_poses, k):
    idx = logged_indices(log.poses.timestamps, 2.0)[k]
    row = _pose_row(raw_poses, idx)
    frame = av2_frames(log, rate=2.0)[k]
    assert frame.sample_token == f"{SENSOR.name}_{row['timestamp_ns']}"
    assert Canvas().contains(np.concatenate([e.points for e in frame.gt])).all()
    # -- dividers: every marked lane boundary, clipped by hand, is covered by an output divider
    hand = []
    for seg in raw["lane_segments"].values():
        for side in ("left", "right"):
            if seg[f"{side}_lane_mark_type"] != "NONE":
                piece = LineString(_hand_to_bev(_xyz(seg[f"{side}_lane_boundary"]), row)).intersection(PATCH)
                if piece.length > 0:
                    hand.append(piece)
    hand_union = ops.unary_union(hand)  # shared boundaries counted once
    dividers = [LineString(e.points) for e in frame.gt if e.class_id == 0]
    out_union = ops.unary_union(dividers)
    assert out_union.buffer(1e-6).contains(hand_union)
    assert math.isclose(sum(d.length for d in dividers), hand_union.length, rel_tol=1e-6)
    # no duplicates: two output dividers never share a stretch
    for i in range(len(dividers)):
        for j in range(i + 1, len(dividers)):
            assert dividers[i].intersection(dividers[j]).length < 1e-6
    # -- crossings: polygon edge1[0], edge1[1], edge2[1], edge2[0], by hand, clipped
    hand_c = []
    for pc in raw["pedestrian_crossings"].values():
        e1, e2 = _xyz(pc["edge1"]), _xyz(pc["edge2"])
        poly = Polygon(_hand_to_bev(np.array([e1[0], e1[1], e2[1], e2[0]]), row)).intersection(PATCH)
        if poly.area > 0:
            hand_c.append(poly)
    crossings = [e.points for e in frame.gt if e.class_id == 1]
    assert len(crossings) == len(hand_c)
    for ring in crossings:
        assert is_closed(ring) and not LinearRing(ring).is_ccw
        assert any(Polygon(ring).symmetric_difference(h).area < 1e-6 for h in hand_c)
    # -- boundaries: the outline of the union of drivable areas, inside the range
    union = ops.unary_union([Polygon(_hand_to_bev(_xyz(d["area_boundary"]), row))
                             for d in raw["drivable_areas"].values()])
    hand_b = union.boundary.intersection(PATCH)
    bounds = [LineString(e.points) for e in frame.gt if e.class_id == 2]
    assert math.isclose(sum(b.length for b in bounds), hand_b.length, rel_tol=1e-6)
    assert ops.unary_union(bounds).buffer(1e-6).contains(hand_b)


def test_known_positions_first_frame(log, raw, raw_poses):
    """Crossing 2356005 (entirely visible) in frame 0: recomputed by hand from JSON + pose."""
    row = _pose_row(raw_poses, 0)
    frame = av2_frame(log, log.poses.matrices[0])
    pc = raw["pedestrian_crossings"]["2356005"]
    e1, e2 = _xyz(pc["edge1"]), _xyz(pc["edge2"])
    corners = _hand_to_bev(np.array([e1[0], e1[1], e2[1], e2[0]]), row)
    # the same numbers, printed once from the hand computation above (metres, BEV frame)
    np.testing.assert_allclose(corners, [[-14.654, -24.330], [5.224, -26.968], [2.892, -29.380], [-12.358, -27.404]],
                               atol=1e-3)
    rings = [e.points for e in frame.gt if e.class_id == 1]
    match = [r for r in rings if Polygon(r).symmetric_difference(Polygon(corners)).area < 1e-9]
    assert len(match) == 1
    ring = match[0]
    assert ring.shape == (5, 2) and is_closed(ring)
    assert {tuple(np.round(v, 6)) for v in ring[:-1]} == {tuple(np.round(v, 6)) for v in corners}
    # frame 0 counts per class (regression on the real log, checked on a plot)
    counts = [sum(e.class_id == c for e in frame.gt) for c in range(3)]
    assert counts == [3, 4, 4]
    np.testing.assert_allclose(frame.ego_pose, log.poses.matrices[0])


def test_map_preprocessing(log, raw):
    marked = [(seg[f"{s}_lane_boundary"], seg[f"{s}_lane_mark_type"]) for seg in raw["lane_segments"].values()
              for s in ("left", "right") if seg[f"{s}_lane_mark_type"] != "NONE"]
    keys = {tuple(sorted([tuple((p["x"], p["y"]) for p in b), tuple((p["x"], p["y"]) for p in b[::-1])]))
            for b, _ in marked}
    assert len(marked) == 86 and len(log.map.dividers) == len(keys) == 58
    assert len(log.map.crossings) == 11 and len(log.map.areas) == 13
    assert all(is_closed(c[:, :2]) and Polygon(c[:, :2]).is_valid for c in log.map.crossings)
    assert log.calibration_dir is not None and len(log.poses) == 2706
    ts = log.poses.timestamps
    assert (np.diff(ts) > 0).all()


def test_near_duplicate_dividers_dropped():
    """Forecasting map: some painted centre lines are digitized twice (different vertices); the
    StreamMapNet rule (0.3 m bands overlapping > 0.2 x shorter length) keeps one of each pair."""
    if not FORECAST.is_dir():
        pytest.skip(f"forecasting sample not found at {FORECAST}")
    (path,) = FORECAST.glob("log_map_archive_*.json")
    raw = json.loads(path.read_text())
    exact = {}
    for seg in raw["lane_segments"].values():
        for side in ("left", "right"):
            if seg[f"{side}_lane_mark_type"] != "NONE":
                pts = _xyz(seg[f"{side}_lane_boundary"])[:, :2]
                key = min(pts.round(3).tobytes(), pts[::-1].round(3).tobytes())
                exact.setdefault(key, pts)
    lines = [LineString(p) for p in exact.values()]

    def dup(a, b):
        return a.buffer(0.3).intersection(b.buffer(0.3)).area > 0.2 * min(a.length, b.length)

    kept = [LineString(d[:, :2]) for d in load_av2_log(FORECAST).map.dividers]
    assert len(kept) < len(lines)
    for i in range(len(kept)):
        for j in range(i + 1, len(kept)):
            assert not dup(kept[i], kept[j])
    for ln in lines:  # every exact-unique boundary is kept or has a kept near-duplicate
        assert any(ln.equals(k) or dup(ln, k) for k in kept)


def test_rate_and_tokens(log):
    fr = av2_frames(log, rate=2.0)
    span = (log.poses.timestamps[-1] - log.poses.timestamps[0]) / 1e9
    assert len(fr) == int(span * 2.0) + 1
    t = [int(f.sample_token.rsplit("_", 1)[1]) for f in fr]
    np.testing.assert_allclose(np.diff(t) / 1e9, 0.5, atol=0.01)
    assert len(av2_frames(log, rate=1.0)) == int(span) + 1


def test_virtual_poses(log, raw):
    poses = virtual_poses(log, 200, seed=3)
    assert len(poses) == 200
    again = virtual_poses(log, 200, seed=3)
    assert all(np.array_equal(a, b) for a, b in zip(poses, again))
    assert not np.array_equal(virtual_poses(log, 1, seed=4)[0], poses[0])
    # distinct: no two poses within 2 m and 10 degrees
    xy = np.array([p[:2, 3] for p in poses])
    yaw = np.array([math.atan2(p[1, 0], p[0, 0]) for p in poses])
    for i in range(200):
        d = np.hypot(*(xy - xy[i]).T)
        a = np.degrees(np.abs((yaw - yaw[i] + np.pi) % (2 * np.pi) - np.pi))
        assert ((d < 2.0) & (a < 10.0)).sum() == 1
    # on a driving lane, heading along it: some lane polygon (left boundary + reversed right
    # boundary) contains the pose and its left boundary's local direction there matches the yaw
    lanes = []
    for seg in raw["lane_segments"].values():
        if seg["lane_type"] in ("VEHICLE", "BUS"):
            left, right = _xyz(seg["left_lane_boundary"])[:, :2], _xyz(seg["right_lane_boundary"])[:, :2]
            lanes.append((Polygon(np.concatenate([left, right[::-1]])).buffer(1e-3), LineString(left)))

    def local_dir(line, pt):
        s = line.project(pt)
        a, b = line.interpolate(max(s - 0.5, 0)), line.interpolate(min(s + 0.5, line.length))
        return math.atan2(b.y - a.y, b.x - a.x)

    ok = 0
    for p, a in zip(poses, yaw):
        pt = Point(p[:2, 3])
        diffs = [abs(math.degrees((local_dir(left, pt) - a + math.pi) % (2 * math.pi) - math.pi))
                 for poly, left in lanes if poly.contains(pt)]
        ok += bool(diffs) and min(diffs) < 15
    assert ok >= 195


@pytest.mark.slow
def test_virtual_poses_beyond_map_capacity_stay_distinct(log):
    # more poses than fit at 2 m / 10 deg spacing: spacing is halved, poses stay distinct
    big = virtual_poses(log, 2000, seed=0)
    keys = {(round(p[0, 3], 3), round(p[1, 3], 3), round(math.atan2(p[1, 0], p[0, 0]), 3)) for p in big}
    assert len(keys) == 2000


def test_virtual_frames_many_and_distinct(log):
    fr = av2_frames(log, rate=0, virtual=100, seed=1)
    assert len(fr) == 100 and len({f.sample_token for f in fr}) == 100
    sigs = {json.dumps(f.to_toolkit()["gt"]) for f in fr}
    assert len(sigs) >= 95
    assert sum(len(f.gt) > 0 for f in fr) >= 95
    it = MapDataset(fr)[0]
    assert it["points"].shape[1:] == (20, 2)


def test_synthetic_world_with_real_maps(log):
    w = SyntheticWorld("train", length=20, real_maps=[log], real_fraction=0.5)
    kinds = [w[i].meta["layout"] for i in range(20)]
    assert 3 <= kinds.count("av2") <= 17
    assert w[5].to_toolkit() == SyntheticWorld("train", length=20, real_maps=[log], real_fraction=0.5)[5].to_toolkit()


def test_forecasting_scenario():
    if not FORECAST.is_dir():
        pytest.skip(f"forecasting sample not found at {FORECAST}")
    import pyarrow.parquet as pq
    log = load_av2_log(FORECAST)
    assert log.kind == "forecasting" and len(log.poses) == 110
    (scen,) = FORECAST.glob("scenario_*.parquet")
    t = pq.read_table(str(scen)).to_pydict()
    rows = [i for i, tr in enumerate(t["track_id"]) if tr == "AV" and t["timestep"][i] == 0]
    (r,) = rows
    pose = log.poses.matrices[0]
    np.testing.assert_allclose(pose[:2, 3], [t["position_x"][r], t["position_y"][r]])
    assert math.isclose(math.atan2(pose[1, 0], pose[0, 0]), t["heading"][r], abs_tol=1e-9)
    fr = av2_frames(log, rate=2.0)
    assert len(fr) == 22 and all(len(f.gt) for f in fr)


def test_classes_argument(log):
    t = ClassTable({0: ("boundary", "line"), 1: ("ped_crossing", "polygon")})
    f = av2_frame(log, log.poses.matrices[0], classes=t)
    g = av2_frame(log, log.poses.matrices[0])
    assert sum(e.class_id == 0 for e in f.gt) == sum(e.class_id == 2 for e in g.gt)


def test_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="log folder not found"):
        load_av2_log(tmp_path / "nope")
    d = tmp_path / "log"
    shutil.copytree(SENSOR, d)
    (mp,) = (d / "map").glob("log_map_archive_*.json")
    mp.write_text("{not json")
    with pytest.raises(ValueError, match=mp.name):
        load_av2_log(d)
    mp.write_text(json.dumps({"lane_segments": {}, "pedestrian_crossings": {}}))
    with pytest.raises(ValueError, match="drivable_areas"):
        load_av2_log(d)
    mp.unlink()
    with pytest.raises(FileNotFoundError, match="no map archive"):
        load_av2_log(d)
    shutil.copy(next((SENSOR / "map").glob("log_map_archive_*.json")), d / "map")
    (d / "city_SE3_egovehicle.feather").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="city_SE3_egovehicle.feather"):
        load_av2_log(d)
    (d / "city_SE3_egovehicle.feather").unlink()
    with pytest.raises(FileNotFoundError, match="city_SE3_egovehicle.feather"):
        load_av2_log(d)
    shutil.copy(SENSOR / "city_SE3_egovehicle.feather", d)
    shutil.rmtree(d / "calibration")
    assert load_av2_log(d).calibration_dir is None
    with pytest.raises(FileNotFoundError, match="intrinsics.feather"):
        load_av2_log(d, require_calibration=True)
