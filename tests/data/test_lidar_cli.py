"""``geomap data nuscenes DATAROOT --lidar-sweeps K`` (and ``av2-sensor --lidar-tolerance-ms``) on the
sensor fixtures: the written samples carry K sweeps with their time lags; bad values are clear errors."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from geomap.cli import main
from geomap.data.io import read_frames
from geomap.data.samples import CameraSample
from tests.data import sensor_fixtures as _fx

LAG = 0.05  # the fixture's LIDAR_TOP sweep is 50 ms before its key frame


def _records(path):
    return [CameraSample.from_frame(f).lidar for f in read_frames(path)]


@pytest.mark.parametrize("k, per_sample", [(2, 2), (5, 2), (1, 1)])  # the fixture's prev chain ends after 2
def test_lidar_sweeps_flag(nuscenes_root, tmp_path, capsys, k, per_sample):
    out = tmp_path / "val.json"
    assert main(["data", "nuscenes", str(nuscenes_root.root), "--split", "val", "--lidar-sweeps", str(k),
                 "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "wrote 4 frames" in printed
    assert (f"LiDAR: 4 of 4 samples carry a sweep record, {per_sample} to {per_sample} sweeps each "
            f"({4 * per_sample} sweep files in all)") in printed
    recs = _records(out)
    for f, rec in zip(read_frames(out), recs):
        tok = f.sample_token
        files = {r["token"]: r["filename"] for r in nuscenes_root.tables["sample_data"]}
        want = [str(nuscenes_root.root / files[f"sd_{tok}_6_{j}"]) for j in range(per_sample)]  # key, then prev
        assert [s["path"] for s in rec["sweeps"]] == want
        assert [s["time_lag"] for s in rec["sweeps"]] == pytest.approx([0.0, LAG][:per_sample], abs=1e-9)
        sweep = CameraSample.from_frame(f).load_lidar()
        key, _, _ = nuscenes_root.lidar[(tok, False)]
        n_prev = len(nuscenes_root.lidar[(tok, True)][0]) - 1 if per_sample == 2 else 0  # ego return dropped
        assert len(sweep.points) == len(key) + n_prev
        np.testing.assert_array_equal(sweep.model_points()[:, 4], np.float32([0.0] * len(key) + [LAG] * n_prev))


def test_lidar_sweeps_zero_writes_no_record(nuscenes_root, tmp_path, capsys):
    out = tmp_path / "none.json"
    assert main(["data", "nuscenes", str(nuscenes_root.root), "--lidar-sweeps", "0", "--out", str(out),
                 "--quiet"]) == 0
    assert "LiDAR: none of the 4 samples carries a sweep record" in capsys.readouterr().out
    assert _records(out) == [None] * 4


@pytest.mark.parametrize("value", ["-1", "1.5", "two"])
def test_lidar_sweeps_bad_values(nuscenes_root, tmp_path, capsys, value):
    assert main(["data", "nuscenes", str(nuscenes_root.root), "--lidar-sweeps", value,
                 "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert "--lidar-sweeps" in err and "expected an integer in [0, 64]" in err and value in err
    assert not (tmp_path / "x.json").exists()


def test_lidar_sweeps_need_a_dataroot(nuscenes_root, tmp_path, capsys):
    poses = tmp_path / "poses.json"
    poses.write_text('[{"token": "a", "translation": [100, 0, 0], "rotation": [1, 0, 0, 0]}]')
    m = nuscenes_root.root / "maps" / "expansion" / "boston-seaport.json"
    assert main(["data", "nuscenes", str(m), "--poses", str(poses), "--lidar-sweeps", "3",
                 "--out", str(tmp_path / "x.json")]) == 2
    assert "--lidar-sweeps: only with a DATAROOT" in capsys.readouterr().err


def test_av2_sensor_lidar_tolerance(av2_log, tmp_path, capsys):
    out = tmp_path / "a.json"
    assert main(["data", "av2-sensor", str(av2_log.log), "--lidar-tolerance-ms", "x", "--out", str(out)]) == 2
    assert main(["data", "av2-sensor", str(av2_log.log), "--lidar-tolerance-ms", "-5", "--out", str(out)]) == 2
    assert "--lidar-tolerance-ms: expected a number of milliseconds in [0, 10000], got -5.0" in capsys.readouterr().err
    log = tmp_path / av2_log.log.name
    shutil.copytree(av2_log.log, log)
    pts = av2_log.pose_timestamps
    near = int(pts[np.argmin(np.abs(pts - av2_log.refs[0]))])
    late = int(pts[np.argmin(np.abs(pts - (av2_log.refs[2] + 70e6)))])  # 70 ms after the third reference
    _fx.write_av2_lidar(log, pts, av2_log.poses, [near, late])
    assert main(["data", "av2-sensor", str(log), "--rate", "0", "--out", str(out), "--quiet"]) == 0
    assert "LiDAR: 1 of 1 samples carry a sweep record, 1 to 1 sweeps each" in capsys.readouterr().out
    assert main(["data", "av2-sensor", str(log), "--rate", "0", "--lidar-tolerance-ms", "100", "--out", str(out),
                 "--quiet"]) == 0
    assert "LiDAR: 2 of 2 samples carry a sweep record" in capsys.readouterr().out
    assert [r["sweeps"][0]["path"].split("/")[-1] for r in _records(out)] == [f"{near}.feather", f"{late}.feather"]
