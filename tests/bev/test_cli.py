"""`geomap views` and `geomap export3d`: real files out, checked for content."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from geomap.cli import main
from geomap.data import MapElement, MapFrame

AV2_LOG = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
CAMS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")


def frames_file(tmp_path):
    f0 = MapFrame(gt=[MapElement(0, [[0.0, -30.0], [0.0, 30.0]]), MapElement(2, [[6.0, -30.0], [6.0, 30.0]])])
    f1 = MapFrame(gt=[MapElement(0, [[-1.75, -30.0], [-1.75, 30.0]]), MapElement(0, [[1.75, -30.0], [1.75, 30.0]]),
                      MapElement(1, [[-5.0, 10.0], [5.0, 10.0], [5.0, 13.0], [-5.0, 13.0]]),
                      MapElement(2, [[-5.0, -30.0], [-5.0, 30.0]]), MapElement(2, [[5.0, -30.0], [5.0, 30.0]])],
                  sample_token="f1")
    p = tmp_path / "frames.json"
    p.write_text(json.dumps([f0.to_toolkit(), f1.to_toolkit()]))
    return p


def check_views_folder(out: Path, cams=CAMS, size=(90, 160), canvas=(200, 100), min_corr=0.5):
    for n in cams:
        img = cv2.imread(str(out / f"cam_{n}.png"))
        assert img is not None and img.shape == (*size, 3)
        assert img.std() > 10  # sky, road, paint: not a flat image
    painted = cv2.imread(str(out / "bev_painted.png"))
    lifted = cv2.imread(str(out / "bev_lifted.png"))
    cov = cv2.imread(str(out / "coverage.png"), cv2.IMREAD_GRAYSCALE)
    assert painted.shape == lifted.shape == (*canvas, 3) and cov.shape == canvas
    assert 0.85 < (cov > 127).mean() < 1.0  # blind zone around the car only
    # where covered the lifted BEV resembles the painted one (same road, other photometry)
    m = cov > 127
    m[:50] = m[150:] = False  # within 15 m ahead/behind, where 160 px wide cameras resolve the paint
    corr = np.corrcoef(painted.mean(2)[m], lifted.mean(2)[m])[0, 1]
    assert corr > min_corr
    assert (out / "overview.png").stat().st_size > 20_000
    return painted, lifted


def test_views_from_frames_file(tmp_path):
    out = tmp_path / "views"
    rc = main(["views", "--frames", str(frames_file(tmp_path)), "--frame", "1", "--out", str(out), "--quiet",
               "--image-size", "90", "160", "--canvas-size", "200", "100", "--no-occluders"])
    assert rc == 0
    painted, _ = check_views_folder(out)
    # the crossing (y in [10, 13] m) is in the painted BEV, forward up: rows 200 - (y + 30) / 0.3
    rows = slice(200 - int(43 / 0.3), 200 - int(40 / 0.3))
    band = painted[rows, 35:65].mean(2)
    road = painted[100:120, 35:45].mean()
    assert (band > road + 40).mean() > 0.25


def test_views_from_seed(tmp_path, capsys):
    out = tmp_path / "s"
    rc = main(["views", "--seed", "3", "--out", str(out), "--image-size", "90", "160",
               "--canvas-size", "200", "100", "--quiet"])
    assert rc == 0
    # seed 3 puts a bus-sized box in the next lane, smeared over the lifted BEV: lower bar
    check_views_folder(out, min_corr=0.35)


@pytest.mark.skipif(not AV2_LOG.exists(), reason=f"Argoverse 2 sample log not found at {AV2_LOG}")
def test_views_with_av2_rig(tmp_path):
    out = tmp_path / "a"
    rc = main(["views", "--frames", str(frames_file(tmp_path)), "--frame", "1", "--out", str(out), "--quiet",
               "--rig", str(AV2_LOG), "--image-size", "90", "120", "--canvas-size", "200", "100"])
    assert rc == 0
    names = ("ring_front_center", "ring_front_left", "ring_front_right", "ring_side_left", "ring_side_right",
             "ring_rear_left", "ring_rear_right")
    for n in names:
        assert cv2.imread(str(out / f"cam_{n}.png")).shape == (90, 120, 3)


def test_views_errors(tmp_path, capsys):
    assert main(["views", "--frames", str(frames_file(tmp_path)), "--frame", "5", "--out", str(tmp_path)]) == 2
    assert "--frame: expected an index in [0, 2) ("  in capsys.readouterr().err
    assert main(["views", "--frames", str(tmp_path / "nope.json"), "--out", str(tmp_path)]) == 2
    assert main(["views", "--seed", "1", "--rig", str(tmp_path / "nope"), "--out", str(tmp_path)]) == 2


def test_export3d_flat(tmp_path, capsys):
    out = tmp_path / "k.glb"
    assert main(["export3d", str(frames_file(tmp_path)), "--frame", "1", "--out", str(out)]) == 0
    assert "5 elements" in capsys.readouterr().out
    scene = trimesh.load(out)
    assert len(scene.geometry) == 5 + 1  # elements + ground
    assert sorted(scene.geometry)[:3] == ["000_divider", "001_divider", "002_ped_crossing"]
    assert main(["export3d", str(frames_file(tmp_path)), "--out", str(out), "--sim2", "x.json"]) == 2
    assert "go together" in capsys.readouterr().err


def test_views_cameras_and_lidar_see_one_scene(tmp_path, monkeypatch, count_placements):
    """``geomap views`` builds the world once: every object is placed once for both sensors, and
    the LiDAR's poles (its config's default spacing) are in the camera images too."""
    calls = count_placements("place_occluders", "scene_poles", "paint_bev")
    seen = []
    import geomap.sim as sim

    real = sim.render_views
    monkeypatch.setattr(sim, "render_views", lambda scene, rig, **k: seen.append(scene) or real(scene, rig, **k))
    rc = main(["views", "--seed", "3", "--out", str(tmp_path / "v"), "--image-size", "45", "80",
               "--canvas-size", "100", "50", "--quiet"])
    assert rc == 0
    assert calls == {"place_occluders": 1, "scene_poles": 1, "paint_bev": 1}
    assert len(seen) == 1 and len(seen[0].poles) > 0   # the LiDAR config's poles, seen by the cameras
    assert (tmp_path / "v" / "lidar_bev.png").exists()
