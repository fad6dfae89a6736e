"""End to end on the sensor fixtures: ``geomap data nuscenes|av2-sensor`` -> ``geomap train`` with
real camera samples -> ``geomap predict`` -> ``geomap eval all`` (tiny sizes, a few steps)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from geomap.cli import main
from geomap.data.io import read_frames
from geomap.data.samples import CameraSample

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
TINY = ["device=cpu", "train.steps=2", "train.batch_size=2", "train.warmup_steps=1", "train.val_every=1000",
        "train.ckpt_every=1000", "data.train_frames=4", "data.val_frames=2", "data.image_size=[32, 64]",
        "data.input_size=[64, 32]", "model.embed_dims=32", "model.ffn_dims=64", "model.num_queries=10",
        "model.num_points=8", "model.bev_size=[16, 8]", "model.bev_stem_channels=16", "model.bev_encoder_blocks=1",
        "recipe.name=maptr"]


def _sets(items):
    out = []
    for o in items:
        out += ["--set", o]
    return out


def test_data_nuscenes_extended(nuscenes_root, tmp_path, capsys):
    out = tmp_path / "val.json"
    assert main(["data", "nuscenes", str(nuscenes_root.root), "--version", "v1.0-mini", "--split", "val",
                 "--out", str(out), "--extended"]) == 0
    assert "wrote 4 frames" in capsys.readouterr().out
    frames = read_frames(out)
    assert [f.sample_token for f in frames] == ["s8_0", "s8_1", "s9_0", "s9_1"]
    assert all(CameraSample.has_sample(f) and f.ego_pose.shape == (4, 4) for f in frames)
    s = CameraSample.from_frame(frames[0])
    assert len(s.image_paths) == 6 and all(Path(p).is_file() for p in s.image_paths)
    assert {e.class_id for f in frames for e in f.gt} == set(range(6))
    base = tmp_path / "basic.json"
    assert main(["data", "nuscenes", str(nuscenes_root.root), "--split", "val", "--out", str(base), "--quiet"]) == 0
    assert {e.class_id for f in read_frames(base) for e in f.gt} == {0, 1, 2}


def test_data_av2_sensor(av2_log, tmp_path, capsys):
    out = tmp_path / "av2.json"
    assert main(["data", "av2-sensor", str(av2_log.log), "--out", str(out), "--rate", "0"]) == 0
    printed = capsys.readouterr().out
    assert "wrote 2 frames" in printed and "skipped 1 reference images" in printed
    frames = read_frames(out)
    assert [f.sample_token for f in frames] == [f"{av2_log.log.name}_{t}" for t in (av2_log.refs[0], av2_log.refs[2])]
    assert len(CameraSample.from_frame(frames[1]).image_paths) == 7


def test_missing_table_is_one_clear_cli_error(nuscenes_root, tmp_path, capsys):
    (tmp_path / "root").mkdir()
    assert main(["data", "nuscenes", str(tmp_path / "root"), "--out", str(tmp_path / "x.json")]) == 2
    assert "nuScenes table folder not found" in capsys.readouterr().err


@pytest.mark.slow
def test_train_predict_eval_on_nuscenes(nuscenes_root, tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "--config", str(CONFIGS / "nuscenes_mini_cpu.yaml"), "--quiet", "--out-dir", str(run)]
    assert main(args + _sets(TINY + [f"data.dataroot={nuscenes_root.root}"])) == 0
    printed = capsys.readouterr().out
    assert json.loads(printed[printed.index("{"):])["step"] == 2
    assert (run / "last.pt").is_file()
    log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r["kind"] == "train"] == [1, 2]
    pred = tmp_path / "pred.json"
    assert main(["predict", "--checkpoint", str(run / "last.pt"), "--out", str(pred), "--quiet"]) == 0
    data = json.loads(pred.read_text())
    assert [d["sample_token"] for d in data] == ["s8_0", "s8_1"]  # the run's val frames (mini_val)
    assert all(d["dt"] and d["gt"] for d in data)
    assert {e["class"] for d in data for e in d["dt"]} <= set(range(6))
    capsys.readouterr()
    res = tmp_path / "res.json"
    assert main(["eval", "all", str(pred), "--classes", "nuscenes_extended", "--out", str(res), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "stop_line" in printed and "carpark_area" in printed
    result = json.loads(res.read_text())
    assert set(result) == {"raster", "chamfer"}
    def names(family):
        return {k.split(",")[2] for k in result["raster"][family] if k.startswith("AP,")} - {"all"}

    assert names("polygon") == {"stop_line", "intersection", "carpark_area", "ped_crossing"}
    assert names("line") == {"divider", "boundary"}


def test_eval_extended_ground_truth_as_predictions(nuscenes_root, tmp_path):
    """Predictions equal to the extended ground truth score 1 in every class, under both metrics."""
    from geomap.data import MapElement
    from geomap.data.io import write_frames

    src = tmp_path / "val.json"
    assert main(["data", "nuscenes", str(nuscenes_root.root), "--split", "val", "--out", str(src), "--extended",
                 "--quiet"]) == 0
    frames = read_frames(src)
    for f in frames:
        f.dt = [MapElement(e.class_id, e.points, 0.9) for e in f.gt]
    write_frames(frames, tmp_path / "perfect.json")
    res = tmp_path / "res.json"
    assert main(["eval", "all", str(tmp_path / "perfect.json"), "--classes", "nuscenes_extended", "--out", str(res),
                 "--quiet"]) == 0
    result = json.loads(res.read_text())
    from geomap.metrics.raster import raster_summary

    summary = raster_summary(result["raster"])
    assert set(summary) == {"divider", "ped_crossing", "boundary", "stop_line", "intersection", "carpark_area", "mean"}
    assert all(v == pytest.approx(1.0) for v in summary.values())
    assert result["chamfer"]["mAP"] == pytest.approx(1.0) and result["chamfer"]["carpark_area"] == pytest.approx(1.0)


@pytest.mark.slow
def test_train_from_frames_file_and_av2_sensor(nuscenes_root, av2_log, tmp_path):
    """The frames file alone is enough (data.source json, camera input); AV2 trains from its log."""
    frames = tmp_path / "train.json"
    assert main(["data", "nuscenes", str(nuscenes_root.root), "--split", "train", "--out", str(frames),
                 "--quiet"]) == 0
    args = ["train", "--config", str(CONFIGS / "nuscenes_mini_cpu.yaml"), "--quiet", "--out-dir", str(tmp_path / "j")]
    assert main(args + _sets(TINY + ["train.steps=1", "classes=null", "data.source=json",
                                     f"data.train_json={frames}", "data.val_source=json",
                                     f"data.val_json={frames}"])) == 0
    args = ["train", "--config", str(CONFIGS / "av2_sensor_cpu.yaml"), "--quiet", "--out-dir", str(tmp_path / "a")]
    assert main(args + _sets(TINY + ["train.steps=1", "data.val_frames=1", f"data.dataroot={av2_log.log}"])) == 0
    assert (tmp_path / "a" / "last.pt").is_file()
