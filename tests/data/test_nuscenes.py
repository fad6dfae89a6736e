"""nuScenes map expansion converter on a hand-made fixture (expected elements worked out by hand).

Fixture (map metres): a 20 m wide road x 0..100 (y -10..10) with a traffic-island hole
x 72..76, y -1..1; a narrower 8 m lane x 100..140; road divider y = 0 and lane dividers
y = +-3.5 over x 0..100; two overlapping crossings x 48..52 and 51..54 (y -10..10); a stop
line x 44..45, y -10..0; a lane polygon x 0..100, y 2..5 inside the road. The ego at (X, 0) facing +x sees map (x, y) at BEV (-y, x - X).
"""
import json
import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import LinearRing, LineString, Polygon

from geomap.classes import DEFAULT_CLASSES
from geomap.data import is_closed
from geomap.data.nuscenes import load_nuscenes_map, nuscenes_frame, nuscenes_frames, pose_from_record

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "nuscenes_map_expansion.json"


def _pose(x, y, yaw_deg):
    h = math.radians(yaw_deg) / 2
    return {"translation": [x, y, 1.5], "rotation": [math.cos(h), 0.0, 0.0, math.sin(h)]}


def _by_class(frame, cid):
    return [e.points for e in frame.gt if e.class_id == cid]


def _same_line(a, b):
    return LineString(a).hausdorff_distance(LineString(b)) < 1e-6


def _same_poly(a, b):
    return Polygon(a).symmetric_difference(Polygon(b)).area < 1e-9 and abs(Polygon(a).area - Polygon(b).area) < 1e-9


@pytest.fixture(scope="module")
def nmap():
    return load_nuscenes_map(FIXTURE)


def test_tables(nmap):
    assert len(nmap.lines["road_divider"]) == 1 and len(nmap.lines["lane_divider"]) == 2
    assert len(nmap.polygons["road_segment"]) == 1 and len(nmap.polygons["road_segment"][0].interiors) == 1
    assert len(nmap.polygons["lane"]) == 2 and len(nmap.polygons["ped_crossing"]) == 2
    assert len(nmap.polygons["drivable_area"]) == 2


def test_mid_road(nmap):
    f = nuscenes_frame(nmap, _pose(50, 0, 0), sample_token="s0")
    div = _by_class(f, 0)
    assert len(div) == 3
    for x in (0.0, -3.5, 3.5):  # map y = 0, 3.5, -3.5 -> bev x = 0, -3.5, 3.5; y_bev from -30 to 30
        assert sum(_same_line(d, [[x, -30], [x, 30]]) for d in div) == 1
    (pc,) = _by_class(f, 1)  # two overlapping crossings united: x 48..54 -> y_bev -2..4
    assert is_closed(pc) and not LinearRing(pc).is_ccw
    assert _same_poly(pc, [[-10, -2], [10, -2], [10, 4], [-10, 4]])
    bd = _by_class(f, 2)
    assert len(bd) == 3
    assert sum(_same_line(b, [[-10, -30], [-10, 30]]) for b in bd) == 1
    assert sum(_same_line(b, [[10, -30], [10, 30]]) for b in bd) == 1
    (hole,) = [b for b in bd if is_closed(b)]  # island x 72..76 -> y_bev 22..26, counter-clockwise
    assert LinearRing(hole).is_ccw and _same_poly(hole, [[-1, 22], [1, 22], [1, 26], [-1, 26]])
    # orientation: exterior clockwise = drivable area on the right of each boundary
    left = [b for b in bd if np.allclose(b[:, 0], -10)][0]
    assert left[0, 1] < left[-1, 1]  # the left curb runs forward
    assert f.sample_token == "s0"


def test_road_end_and_lane_union(nmap):
    # ego at x = 100: the road ends at y_bev = 0 and continues as the 8 m lane
    f = nuscenes_frame(nmap, _pose(100, 0, 0))
    div = _by_class(f, 0)
    assert len(div) == 3 and all(np.isclose(d[:, 1].max(), 0.0) and np.isclose(d[:, 1].min(), -30) for d in div)
    assert _by_class(f, 1) == []
    bd = _by_class(f, 2)
    (left,) = [b for b in bd if b[:, 0].min() < -9]
    assert _same_line(left, [[-10, -30], [-10, 0], [-4, 0], [-4, 30]])
    (hole,) = [b for b in bd if is_closed(b)]  # island x 72..76 -> y_bev -28..-24
    assert _same_poly(hole, [[-1, -28], [1, -28], [1, -24], [-1, -24]])
    assert len(bd) == 3


def test_crossing_cut_by_range(nmap):
    f = nuscenes_frame(nmap, _pose(80, 0, 0))
    (pc,) = _by_class(f, 1)  # x 48..54 -> y_bev -32..-26, cut at -30 and closed along the edge
    assert is_closed(pc) and _same_poly(pc, [[-10, -30], [10, -30], [10, -26], [-10, -26]])


def test_rotated_pose(nmap):
    # facing +y at (50, 0): map (x, y) -> bev (x - 50, y)
    f = nuscenes_frame(nmap, _pose(50, 0, 90))
    div = _by_class(f, 0)
    assert sum(_same_line(d, [[-15, 0], [15, 0]]) for d in div) == 1
    assert sum(_same_line(d, [[-15, 3.5], [15, 3.5]]) for d in div) == 1
    (pc,) = _by_class(f, 1)
    assert _same_poly(pc, [[-2, -10], [4, -10], [4, 10], [-2, 10]])
    np.testing.assert_allclose(f.ego_pose[:2, :2], [[0, -1], [1, 0]], atol=1e-12)


def test_extended_class_and_frames(nmap):
    table = DEFAULT_CLASSES.extended({3: ("stop_line", "polygon")})
    f = nuscenes_frame(nmap, _pose(50, 0, 0), classes=table)
    (sl,) = _by_class(f, 3)  # x 44..45, y -10..0 -> bev x 0..10, y -6..-5
    assert _same_poly(sl, [[0, -6], [10, -6], [10, -5], [0, -5]])
    poses = [dict(_pose(50, 0, 0), token="a"), np.eye(4)]
    fr = nuscenes_frames(FIXTURE, poses)
    assert [x.sample_token for x in fr] == ["a", "nuscenes_map_expansion_1"]


def test_pose_from_record_matches_matrix():
    rec = _pose(3, 4, 30)
    m = pose_from_record(rec)
    np.testing.assert_allclose(m[:2, :2], [[math.cos(math.pi / 6), -0.5], [0.5, math.cos(math.pi / 6)]], atol=1e-12)
    np.testing.assert_allclose(pose_from_record(m), m)


def test_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        load_nuscenes_map(tmp_path / "x.json")
    bad = tmp_path / "bad.json"
    bad.write_text("[1")
    with pytest.raises(ValueError, match="bad.json"):
        load_nuscenes_map(bad)
    d = json.loads(FIXTURE.read_text())
    d["ped_crossing"][0]["polygon_token"] = "nope"
    bad.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="ped_crossing pc0 refers to unknown polygon token 'nope'"):
        load_nuscenes_map(bad)
    del d["node"]
    bad.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="missing table 'node'"):
        load_nuscenes_map(bad)
    with pytest.raises(ValueError, match="pose, field 'translation': expected 3 numbers"):
        pose_from_record({"translation": [0, 0], "rotation": [1, 0, 0, 0]})


def test_bad_poses_are_refused_naming_the_record(nmap):
    """A NaN translation used to give a frame with 0 elements (and NaN in the JSON); a zero
    quaternion was taken as the identity."""
    good = {"token": "a", "translation": [0.0, 0.0, 0.0], "rotation": [1.0, 0.0, 0.0, 0.0]}
    cases = [({**good, "token": "nan_t", "translation": [float("nan"), 0.0, 0.0]}, r"poses\[1\] \(nan_t\): pose, field 'translation': expected finite"),
             ({**good, "token": "zero_q", "rotation": [0.0, 0.0, 0.0, 0.0]}, r"poses\[1\] \(zero_q\): pose, field 'rotation': a zero quaternion"),
             ({**good, "token": "str_q", "rotation": ["1", 0, 0, 0]}, r"poses\[1\] \(str_q\): pose, field 'rotation': expected 4 numbers"),
             ({"token": "no_t", "rotation": [1, 0, 0, 0]}, r"poses\[1\] \(no_t\): pose: missing field 'translation'")]
    for bad, msg in cases:
        with pytest.raises(ValueError, match=msg):
            nuscenes_frames(nmap, [good, bad])
    # a non-unit quaternion is normalized: the same yaw as the unit one
    a = pose_from_record({"translation": [1, 2, 0], "rotation": [0.0, 0.0, 0.0, 3.0]})
    np.testing.assert_allclose(a, pose_from_record({"translation": [1, 2, 0], "rotation": [0.0, 0.0, 0.0, 1.0]}))


def test_against_nuscenes_devkit(tmp_path, nmap):
    """MapTR's extraction written with the devkit's map explorer gives the same elements."""
    nus = pytest.importorskip("nuscenes.map_expansion.map_api", reason="nuscenes-devkit is not installed")
    from shapely import affinity, ops
    from shapely.geometry import box

    root = tmp_path / "maps" / "expansion"
    root.mkdir(parents=True)
    (root / "boston-seaport.json").write_text(FIXTURE.read_text())
    dk = nus.NuScenesMap(dataroot=str(tmp_path), map_name="boston-seaport")
    assert load_nuscenes_map(dk).polygons["road_segment"][0].equals(nmap.polygons["road_segment"][0])
    for x, yaw in ((50, 0), (80, 0), (50, 90), (100, 0)):
        ours = nuscenes_frame(nmap, _pose(x, 0, yaw))
        # MapTR: patch (x, y, 60, 30) at the lidar yaw (ego yaw - 90 deg: lidar x right, y forward)
        patch_box, angle = (x, 0, 60, 30), yaw - 90
        ped = dk.explorer._get_layer_polygon(patch_box, angle, "ped_crossing")
        roads = dk.explorer._get_layer_polygon(patch_box, angle, "road_segment")
        lanes = dk.explorer._get_layer_polygon(patch_box, angle, "lane")
        lines = (dk.explorer._get_layer_line(patch_box, angle, "road_divider")
                 + dk.explorer._get_layer_line(patch_box, angle, "lane_divider"))
        ref_div = [g for ln in lines for g in (ln.geoms if ln.geom_type == "MultiLineString" else [ln])]
        assert len(ref_div) == len(_by_class(ours, 0))
        ours_div = ops.unary_union([LineString(p) for p in _by_class(ours, 0)])
        assert ops.unary_union(ref_div).hausdorff_distance(ours_div) < 1e-6
        ped_u = ops.unary_union(ped)
        ours_pc = ops.unary_union([Polygon(p) for p in _by_class(ours, 1)]) if _by_class(ours, 1) else Polygon()
        assert ped_u.symmetric_difference(ours_pc).area < 1e-9
        union = ops.unary_union(roads + lanes)
        inner = box(-15 + 0.2, -30 + 0.2, 15 - 0.2, 30 - 0.2)  # MapTR's 0.2 m inset drops the patch edges
        ref_b = union.boundary.intersection(inner)
        ours_b = ops.unary_union([LineString(p) for p in _by_class(ours, 2)]).intersection(inner)
        assert ref_b.hausdorff_distance(ours_b) < 1e-6 and math.isclose(ref_b.length, ours_b.length, rel_tol=1e-9)
