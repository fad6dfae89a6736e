"""`geomap data ...` end to end, in process."""
import json
from pathlib import Path

import numpy as np
import pytest

from geomap.cli import main
from geomap.data.io import read_frames

DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "av2"
SENSOR = DATA / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
FIXTURE = Path(__file__).resolve().parent / "fixtures" / "nuscenes_map_expansion.json"


@pytest.mark.skipif(not SENSOR.is_dir(), reason=f"Argoverse 2 sample logs not found at {DATA}")
def test_av2_and_show(tmp_path, capsys):
    out = tmp_path / "f.json"
    assert main(["data", "av2", str(SENSOR), "--out", str(out), "--rate", "1", "--virtual", "5", "--quiet"]) == 0
    rows = json.loads(out.read_text())
    from geomap.data.av2 import load_av2_log, logged_indices
    log = load_av2_log(SENSOR)
    idx = logged_indices(log.poses.timestamps, 1.0)
    span = (log.poses.timestamps[-1] - log.poses.timestamps[0]) / 1e9
    assert len(idx) == int(span) + 1 and len(rows) == len(idx) + 5
    for r, i in zip(rows, idx):
        assert r["sample_token"] == f"{SENSOR.name}_{log.poses.timestamps[i]}"
        np.testing.assert_allclose(r["ego_pose"], log.poses.matrices[i])
        assert r["dt"] == [] and r["gt"] and {g["class"] for g in r["gt"]} <= {0, 1, 2}
    assert rows[-1]["sample_token"] == f"{SENSOR.name}_virtual_0_4"
    png = tmp_path / "k.png"
    assert main(["data", "show", str(out), "--frame", "3", "--out", str(png), "--quiet"]) == 0
    import matplotlib.image as mpimg
    img = mpimg.imread(str(png))
    assert img.ndim == 3 and img.shape[0] > img.shape[1] > 100  # portrait: 60 m forward x 30 m
    # something other than white was drawn
    assert (img[..., :3] < 0.9).any(axis=-1).mean() > 0.01


def test_synthetic_deterministic(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["data", "synthetic", "--frames", "5", "--seed", "2", "--out", str(a), "--quiet"]) == 0
    assert main(["data", "synthetic", "--frames", "5", "--seed", "2", "--out", str(b), "--quiet"]) == 0
    assert a.read_text() == b.read_text()
    fr = read_frames(a)
    from geomap.data import SyntheticWorld
    assert [f.to_toolkit() for f in fr] == [f.to_toolkit() for f in SyntheticWorld("train", seed=2, length=5)]


def test_nuscenes(tmp_path):
    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps([{"token": "t0", "translation": [50, 0, 0], "rotation": [1, 0, 0, 0]}]))
    out = tmp_path / "n.json"
    assert main(["data", "nuscenes", str(FIXTURE), "--poses", str(poses), "--out", str(out), "--quiet"]) == 0
    (f,) = read_frames(out)
    assert f.sample_token == "t0" and [sum(e.class_id == c for e in f.gt) for c in range(3)] == [3, 1, 3]


def test_errors_are_one_line(tmp_path, capsys):
    assert main(["data", "av2", str(tmp_path / "missing"), "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("geomap: error:") and "missing" in err and "Traceback" not in err
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert main(["data", "show", str(bad), "--out", str(tmp_path / "x.png")]) == 2
    assert "bad.json" in capsys.readouterr().err
    assert main(["data", "synthetic", "--frames", "-1", "--out", str(tmp_path / "x.json")]) == 2
