"""The synthetic world: determinism, splits, plausibility of the geometry."""
import collections

import numpy as np
import pytest
from shapely.geometry import LinearRing, LineString

from geomap.classes import ClassTable
from geomap.data import MapDataset, SyntheticWorld, is_closed, synthetic_frame
from geomap.data.synthetic import SPLIT_OFFSETS
from geomap.render.canvas import Canvas

FRAMES = [synthetic_frame(s) for s in range(120)]


def test_deterministic_by_seed():
    for s in (0, 7, 12345, 2 ** 31 + 5):
        a, b = synthetic_frame(s).to_toolkit(), synthetic_frame(s).to_toolkit()
        assert a == b
    assert synthetic_frame(1).to_toolkit() != synthetic_frame(2).to_toolkit()


def test_world_splits_disjoint_and_deterministic():
    tr, va = SyntheticWorld("train", length=50), SyntheticWorld("val", length=50)
    seeds_tr = {tr.frame_seed(i) for i in range(50)}
    seeds_va = {va.frame_seed(i) for i in range(50)}
    assert not seeds_tr & seeds_va
    assert all(s < SPLIT_OFFSETS["val"] for s in seeds_tr) and all(s >= SPLIT_OFFSETS["val"] for s in seeds_va)
    assert tr[3].to_toolkit() == SyntheticWorld("train", length=50)[3].to_toolkit()
    assert tr[3].to_toolkit() != va[3].to_toolkit()
    assert tr[-1].sample_token == tr[49].sample_token
    assert SyntheticWorld("train", seed=1, length=5)[0].sample_token != tr[0].sample_token
    with pytest.raises(IndexError):
        tr[50]
    with pytest.raises(ValueError, match="split: expected 'train' or 'val'"):
        SyntheticWorld("test")


def test_elements_inside_range_and_well_formed():
    c = Canvas()
    for f in FRAMES:
        assert len(f.meta["divider_style"]) == len(f.gt) == len(f.meta["divider_colour"])
        for e, style in zip(f.gt, f.meta["divider_style"]):
            assert c.contains(e.points).all()
            assert e.points.shape[0] >= 2 and LineString(e.points).length > 0
            if e.class_id == 1:
                assert is_closed(e.points) and not LinearRing(e.points).is_ccw
            if e.class_id == 0:
                assert style in ("dashed", "solid", "double_solid")
            else:
                assert style == ""


def test_variety_and_plausibility():
    layouts = collections.Counter(f.meta["layout"] for f in FRAMES)
    assert set(layouts) == {"straight", "curve", "T", "X"} and min(layouts.values()) >= 15
    counts = collections.Counter(e.class_id for f in FRAMES for e in f.gt)
    assert counts[0] > 3 * len(FRAMES) and counts[1] > 0.5 * len(FRAMES) and counts[2] > 1.5 * len(FRAMES)
    styles = collections.Counter(s for f in FRAMES for s in f.meta["divider_style"] if s)
    assert set(styles) == {"dashed", "solid", "double_solid"}
    # the ego drives on the road: it lies between two boundaries or near a divider, and a
    # divider never crosses the ego position
    for f in FRAMES:
        dividers = [e.points for e in f.gt if e.class_id == 0]
        assert all(LineString(d).distance(LineString([[0, -1.5], [0, 1.5]])) > 0.3 for d in dividers)
    # lane spacing: nearest parallel divider distance in [2.8, 3.8] m for straight roads
    widths = []
    for f in FRAMES:
        if f.meta["layout"] != "straight":
            continue
        d = [e.points for e, st in zip(f.gt, f.meta["divider_style"]) if e.class_id == 0 and st == "dashed"]
        axis = LineString([[-20, 0], [20, 0]])  # where each dashed line crosses y = 0
        xs = sorted(LineString(p).intersection(axis).x for p in d if LineString(p).intersects(axis))
        widths += [b - a for a, b in zip(xs, xs[1:]) if b - a > 1.0]
    assert widths and 2.7 < np.median(widths) < 4.2


def test_dividers_stay_on_the_road():
    # a lane marking never crosses a curb and never runs through an island (a closed boundary)
    from shapely.ops import unary_union
    from shapely.geometry import Polygon
    for f in FRAMES:
        bounds = [e.points for e in f.gt if e.class_id == 2]
        if not bounds:
            continue
        curbs = unary_union([LineString(b) for b in bounds])
        holes = [Polygon(b).buffer(-0.05) for b in bounds if is_closed(b)]
        for e in f.gt:
            if e.class_id == 0:
                line = LineString(e.points)
                assert not line.crosses(curbs), f.sample_token
                assert all(line.intersection(h).length == 0 for h in holes), f.sample_token


def test_crossings_cut_by_range_and_short_dividers_occur():
    c = Canvas()
    cut = sum(1 for f in FRAMES for e in f.gt if e.class_id == 1
              and (np.isclose(np.abs(e.points[:, 0]), 15).any() or np.isclose(np.abs(e.points[:, 1]), 30).any()))
    short = sum(1 for f in FRAMES for e in f.gt if e.class_id == 0 and LineString(e.points).length < 15)
    assert cut >= 5 and short >= 20
    # holes (interior rings) of the drivable area are closed boundaries
    closed_b = sum(1 for f in FRAMES for e in f.gt if e.class_id == 2 and is_closed(e.points))
    assert closed_b >= 1


def test_classes_table_and_canvas():
    t = ClassTable({0: ("ped_crossing", "polygon"), 1: ("boundary", "line")})
    f = synthetic_frame(4, classes=t)
    assert {e.class_id for e in f.gt} <= {0, 1}
    g = synthetic_frame(4)
    assert sum(e.class_id == 2 for e in g.gt) == sum(e.class_id == 1 for e in f.gt)
    small = Canvas(x_range=(-5, 5), y_range=(-10, 10))
    assert all(small.contains(e.points).all() for e in synthetic_frame(4, canvas=small).gt)


def test_dataset_over_world():
    it = MapDataset(SyntheticWorld(length=2))[1]
    assert it["points"].min() >= 0 and it["points"].max() <= 1


def test_exception():
    with pytest.raises(ValueError, match="seed: expected a non-negative int"):
        synthetic_frame(-1)
    with pytest.raises(TypeError, match="seed: expected a non-negative int"):
        synthetic_frame(1.5)
