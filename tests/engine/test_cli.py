"""``geomap train`` -> ``geomap predict`` -> ``geomap eval all`` -> ``geomap viz`` on a tiny config."""
import json

import numpy as np
import pytest

from geomap.cli import main
from geomap.data import MapFrame
from geomap.metrics import ap_chamfer

from .conftest import tiny_overrides


def _config(tmp_path):
    p = tmp_path / "tiny.yaml"
    p.write_text("name: tiny\ntrain:\n  recipe: maptr\n")
    return p


def test_train_predict_eval_viz(tmp_path, capsys):
    cfg = _config(tmp_path)
    args = ["train", "--config", str(cfg), "--quiet"]
    for o in tiny_overrides(tmp_path, name="cli", steps=3):
        args += ["--set", o]
    assert main(args + ["--set", "train.val_every=2"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads(printed[printed.index("{"):])
    assert summary["step"] == 3 and "ap_raster" in summary and "ap_chamfer" in summary
    assert summary["ap_unit"] == "points (0-100)"
    from geomap.engine.train import _val_line

    line = _val_line({"step": 2, "ap_raster": {"divider": 12.34, "mean": 5.0}, "ap_chamfer": {"mean": 31.71}})
    assert line == "val @ step 2:  ap_raster (points) divider=12.3 mean=5.0  ap_chamfer (points) mean=31.7"
    run = tmp_path / "cli"
    assert (run / "last.pt").exists() and (run / "config.yaml").exists() and (run / "curves.png").exists()
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r["kind"] == "train"] == [1, 2, 3]
    assert [r["step"] for r in log if r["kind"] == "val"] == [2, 3]

    pred = tmp_path / "pred.json"
    assert main(["predict", "--checkpoint", str(run / "last.pt"), "--out", str(pred), "--quiet"]) == 0
    data = json.loads(pred.read_text())
    assert len(data) == 2  # the run's validation frames
    frames = [MapFrame.from_toolkit(d, i) for i, d in enumerate(data)]
    assert all(len(f.dt) == 30 for f in frames)  # top-k = min(max_det 50, 10 queries x 3 classes)
    assert all(f.gt for f in frames) and all(0 <= e.score <= 1 for f in frames for e in f.dt)
    scores = [e.score for e in frames[0].dt]
    assert scores == sorted(scores, reverse=True)

    res = tmp_path / "res.json"
    assert main(["eval", "all", str(pred), "--quiet", "--out", str(res)]) == 0
    assert res.exists()
    # MapTR's layout, scored from the pair of files, gives the same AP_Chamfer
    mp = tmp_path / "pred_maptr.json"
    assert main(["predict", "--checkpoint", str(run / "last.pt"), "--out", str(mp), "--maptr-layout",
                 "--quiet"]) == 0
    assert (tmp_path / "pred_maptr_gt.json").exists()
    assert main(["eval", "chamfer", "--pred", str(mp), "--gt", str(tmp_path / "pred_maptr_gt.json"),
                 "--quiet", "--out", str(tmp_path / "res_maptr.json")]) == 0
    want = ap_chamfer(frames)
    got = json.loads((tmp_path / "res_maptr.json").read_text())
    assert abs(_find(got, "mAP") - want["mAP"]) < 1e-9

    out = tmp_path / "viz"
    assert main(["viz", str(pred), "--out", str(out), "--frame", "0", "--frame", "1", "--score", "0"]) == 0
    assert (out / "frame_0000_bev.png").stat().st_size > 1000 and (out / "frame_0001_bev.png").exists()
    capsys.readouterr()
    assert main(["viz", str(pred), "--out", str(out), "--cameras", "--checkpoint", str(run / "last.pt")]) == 2
    assert "data.input is 'raster': its model saw no camera views" in capsys.readouterr().err
    assert main(["viz", "--log", f"tiny={run / 'log.jsonl'}", "--out", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"


def test_errors_are_one_line(tmp_path, capsys):
    cfg = _config(tmp_path)
    assert main(["train", "--config", str(cfg), "--set", "train.stepz=3"]) == 2
    assert "geomap: error: train.stepz: unknown key" in capsys.readouterr().err
    assert main(["train", "--config", str(tmp_path / "none.yaml")]) == 2
    assert "config: no such file" in capsys.readouterr().err
    assert main(["predict", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "p.json")]) == 2
    assert "checkpoint: no such file" in capsys.readouterr().err
    assert main(["viz", "--out", str(tmp_path)]) == 2
    assert "expected a predictions JSON" in capsys.readouterr().err


def _find(d, key):
    """The first value stored under ``key`` anywhere in a nested dict."""
    if isinstance(d, dict):
        if key in d:
            return d[key]
        for v in d.values():
            r = _find(v, key)
            if r is not None:
                return r
    return None


def test_predict_gives_a_lidar_ground_camera_run_its_validation_predictions(tmp_path, capsys):
    """``geomap predict`` builds the run's inputs as its validation does: a camera model lifting
    its pixels onto the ground a LiDAR sweep measures (the shipped camera config) needs each
    sample's ``ground_height``, which a hand-made builder left out (the network refused the input)."""
    import torch

    from geomap.engine.predict import load_model
    from geomap.engine.train import Trainer
    from geomap.engine.config import TrainConfig

    over = tiny_overrides(tmp_path, name="cam", steps=2) + [
        "data.input=camera", "data.image_size=[32, 56]", "data.relief=1.0", "data.lidar.beams=16",
        "data.lidar.azimuth_step_deg=2.0", "model.lifting.pixel_grid=[32, 16]", "model.lifting.pixel_surface=lidar"]
    cfg_file = _config(tmp_path)
    args = ["train", "--config", str(cfg_file), "--quiet"]
    for o in over:
        args += ["--set", o]
    assert main(args) == 0
    capsys.readouterr()
    ckpt = tmp_path / "cam" / "last.pt"
    pred = tmp_path / "pred.json"
    assert main(["predict", "--checkpoint", str(ckpt), "--out", str(pred), "--batch-size", "2", "--quiet"]) == 0
    got = [MapFrame.from_toolkit(d, i) for i, d in enumerate(json.loads(pred.read_text()))]
    # the reference: the trainer of the same config, holding the checkpoint's weights, predicts its
    # validation frames with its own builder
    net, cfg = load_model(ckpt)
    assert cfg.model_config().lifting.pixel_surface == "lidar"
    trainer = Trainer(TrainConfig.from_dict({}, [o for o in over if not o.startswith("out_dir")]
                                            + [f"out_dir={tmp_path / 'ref'}"]))
    trainer.net.load_state_dict(net.state_dict())
    want = trainer.predict()
    assert len(got) == len(want) == 2
    for g, w in zip(got, want):
        assert [e.class_id for e in g.dt] == [e.class_id for e in w.dt]
        assert torch.allclose(torch.tensor([e.score for e in g.dt]), torch.tensor([e.score for e in w.dt]), atol=1e-5)
        for a, b in zip(g.dt, w.dt):
            assert abs(a.points - b.points).max() < 1e-3

    # viz --cameras --checkpoint draws the views the model saw: fed back to it, they give its predictions
    from geomap.engine.inputs import InputBuilder, sample_seed
    from geomap.engine.predict import postprocess
    from geomap.engine.views import validation_views
    from geomap.engine.train import VAL_SEED_OFFSET

    out = tmp_path / "viz"
    assert main(["viz", str(pred), "--out", str(out), "--frame", "1", "--cameras", "--checkpoint", str(ckpt)]) == 0
    assert (out / "frame_0001_cameras.png").read_bytes()[:4] == b"\x89PNG"
    v = validation_views(cfg, 1, got[1])
    b = InputBuilder.from_config(cfg).without_augmentation()
    sample = b.sample(want[1], sample_seed(cfg.seed + VAL_SEED_OFFSET, 1))
    assert torch.equal(v["images"], sample["images"]) and tuple(v["images"].shape[-2:]) == (32, 56)
    with torch.no_grad():
        o = net(b.collate([dict(sample, images=v["images"])]))
    again = postprocess(o["logits"][-1], o["points"][-1], cfg.canvas(), max_det=cfg.eval.max_det)[0]
    assert [round(e.score, 5) for e in again] == [round(e.score, 5) for e in got[1].dt]
    # the vectors are drawn on the scene's relief: the builder's ground heights of that sample
    centres = cfg.canvas().pixel_centres(dtype=torch.float64).reshape(-1, 2).numpy()
    grid = b.ground_heights(want[1], sample_seed(cfg.seed + VAL_SEED_OFFSET, 1)).reshape(-1).numpy()
    assert np.abs(v["heights"](centres) - grid).max() < 1e-5 and np.abs(grid).max() > 0.01
    with pytest.raises(ValueError, match="not validation frame 0 of the run"):
        validation_views(cfg, 0, got[1])
    assert main(["viz", str(pred), "--out", str(out), "--checkpoint", str(ckpt)]) == 2
    assert "expected it with --cameras" in capsys.readouterr().err
