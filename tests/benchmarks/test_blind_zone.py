"""benchmarks/blind_zone.py: the rig's blind zone against the closed form of the front camera's
lowest image row, region counting by hand, and the reload of a tiny camera run reproducing its
logged AP."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from shapely import box

from benchmarks.blind_zone import (CELL, SHIFT, camera_blind_mask, blind_polygon, cell_centres, crossings_in,
                                   main, prior, regions, score_predictions)
from geomap.bev import CameraRig
from geomap.data import MapElement, MapFrame
from geomap.render import Canvas

RING = np.array([[-4.0, -2.0], [4.0, -2.0], [4.0, 2.0], [-4.0, 2.0]])  # 32 m^2 around the ego origin


@pytest.mark.parametrize("size", [(64, 112), (32, 56)])
def test_the_blind_zone_straight_ahead_ends_where_the_front_cameras_lowest_row_meets_the_ground(size):
    rig = CameraRig.nuscenes(size).to(dtype=torch.float64)
    h = size[0]
    fy, cy = float(rig.intrinsics[0, 1, 1]), float(rig.intrinsics[0, 1, 2])
    t = rig.cam_to_ego[0]
    # a level camera at height z sees the ground from z * fy / (v_max - cy) ahead, v_max = h - 0.5
    nearest = float(t[1, 3]) + float(t[2, 3]) * fy / ((h - 0.5) - cy)
    canvas = Canvas()
    mask = camera_blind_mask(rig, canvas)
    x, y = cell_centres(canvas)
    col = int(np.argmin(np.abs(x[0] - CELL / 2)))  # the column at x = +0.125 m
    ahead = (y[:, col] > 0)
    first_seen = float(y[:, col][ahead & ~mask[:, col]].min())
    assert abs(first_seen - nearest) <= CELL
    assert mask[:, col][ahead & (y[:, col] < nearest - CELL)].all()
    zone = blind_polygon(mask, canvas)
    assert zone.contains(box(-0.5, -0.5, 0.5, 0.5)) and zone.area > 10


def test_crossings_in_a_region_and_degenerate_rings():
    region = box(-1.0, -1.0, 1.0, 1.0)
    assert crossings_in([RING], region)
    assert not crossings_in([RING + [0.0, 2.6]], region)  # overlaps 0.4 x 2 = 0.8 m^2 <= 1
    assert crossings_in([RING + [0.0, 2.4]], region)  # 0.6 x 2 = 1.2 m^2
    flat = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])  # zero area
    assert not crossings_in([flat, RING[:2], np.repeat(RING[:1], 4, 0)], region)
    r = regions(region)
    assert r["ahead"].bounds == (-1.0, -1.0 + SHIFT, 1.0, 1.0 + SHIFT)


def test_false_alarms_and_hits_counted_by_hand():
    canvas = Canvas()
    x, y = cell_centres(canvas)
    regs = regions(box(-2.0, -2.0, 2.0, 2.0))
    frames = [
        MapFrame(gt=[MapElement(1, RING)], dt=[MapElement(1, RING, 0.9)]),  # hit in the blind zone
        MapFrame(gt=[], dt=[MapElement(1, RING, 0.8)]),  # false alarm in the blind zone
        MapFrame(gt=[], dt=[MapElement(1, RING, 0.2)]),  # below the score: nothing drawn
        MapFrame(gt=[MapElement(1, RING + [0.0, SHIFT])], dt=[MapElement(1, RING + [0.0, SHIFT], 0.5),
                                                             MapElement(0, RING, 0.9)]),  # a divider is not a crossing
    ]
    out, phantom = score_predictions(frames, regs, 1, x, y)
    assert out["blind"] == {"gt": 1, "no_gt": 3, "false_alarm": 1, "hit": 1, "false_alarm_rate": 1 / 3,
                            "hit_rate": 1.0}
    assert out["ahead"]["hit"] == 1 and out["ahead"]["false_alarm"] == 0 and out["behind"]["hit_rate"] is None
    # only frame 1 draws a crossing where none lies: RING's 32 m^2 on 0.25 m cells, in one frame of four
    assert phantom.sum() * CELL ** 2 == pytest.approx(32.0 / 4)


def test_prior_counts_layouts():
    regs = regions(box(-2.0, -2.0, 2.0, 2.0))
    x, y = cell_centres(Canvas())
    world = [MapFrame(gt=[MapElement(1, RING)], meta={"layout": "X"}), MapFrame(gt=[], meta={"layout": "X"}),
             MapFrame(gt=[MapElement(1, RING + [0.0, -SHIFT])], meta={"layout": "straight"})]
    p, freq = prior(world, 3, regs, 1, x, y)
    assert p["layout_frames"] == {"straight": 1, "curve": 0, "T": 0, "X": 2, "all": 3}
    assert p["share"]["X"] == {"blind": 0.5, "ahead": 0.0, "behind": 0.0}
    assert p["share"]["straight"]["behind"] == 1.0 and p["share"]["all"]["blind"] == pytest.approx(1 / 3)
    assert freq.max() == pytest.approx(1 / 3)


def test_a_camera_run_is_reloaded_with_its_logged_ap(tmp_path, tiny_camera_run):
    ckpt, _ = tiny_camera_run
    out = tmp_path / "bz"
    assert main(["--run", f"a={ckpt}", "--run", f"a={ckpt}", "--run", f"b={ckpt}", "--frames", "3",
                 "--prior-frames", "4", "--out", str(out), "--stem", "t"]) == 0
    res = json.loads((out / "t.json").read_text())
    for row in res["runs"]["a"]["per_seed"] + res["runs"]["b"]["per_seed"]:
        assert row["ap_check"]["recomputed"] == pytest.approx(row["ap_check"]["logged"], abs=1e-9)
    a, b = res["runs"]["a"]["pooled"], res["runs"]["b"]["pooled"]
    assert a["frames"] == 6 and b["frames"] == 3
    assert all(a[r][k] == 2 * b[r][k] for r in ("blind", "ahead", "behind") for k in ("gt", "no_gt", "hit"))
    assert res["prior"]["0"]["frames"] == 4 and res["zone"]["image_size"] == [32, 56]
    assert (out / "t.png").read_bytes()[:4] == b"\x89PNG" and "| a | 0, 0 | 6 |" in (out / "t.md").read_text()
    with pytest.raises(SystemExit):
        main(["--run", "no_equals_sign", "--out", str(out)])
    with pytest.raises(SystemExit):
        main(["--run", f"a={tmp_path / 'none.pt'}", "--out", str(out)])


def test_a_relative_output_path_inside_the_repository(monkeypatch):
    from benchmarks.blind_zone import ROOT, repo_path

    monkeypatch.chdir(ROOT / "benchmarks")
    assert repo_path(Path("results") / "x.png") == "benchmarks/results/x.png"
