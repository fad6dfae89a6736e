"""geomap pretrain: dense pretraining of the camera backbone and neck; the saved weights load."""
import json

import pytest
import torch

from geomap.engine.config import TrainConfig
from geomap.engine.pretrain import pretrain
from geomap.model import MapVRNet

DATA = {"input": "camera", "image_size": [32, 56], "input_size": [32, 16], "train_frames": 2, "val_frames": 2}
MODEL = {"num_queries": 4, "num_points": 4, "embed_dims": 32, "ffn_dims": 32, "bev_size": [8, 4]}


def _cfg(tmp_path, **over):
    d = {"device": "cpu", "out_dir": str(tmp_path / "run"), "data": dict(DATA), "model": dict(MODEL),
         "train": {"steps": 1, "warmup_steps": 0, "lr": 3e-3, "batch_size": 2}}
    for k, v in over.items():
        d[k] = {**d[k], **v}
    return TrainConfig.from_dict(d)


def test_saved_weights_load_and_reproduce_the_pretrained_outputs_bit_for_bit(tmp_path):
    res = pretrain(_cfg(tmp_path), steps=2, out=tmp_path / "pre", progress=False)
    net = res["net"].eval()
    # another camera config of the same backbone shape (another lifting, more queries, no dense heads)
    cfg = _cfg(tmp_path, model={"num_queries": 6, "lifting": {"kind": "ipm"},
                                "backbone": {"weights": res["backbone"], "neck_weights": res["neck"]}})
    other = MapVRNet(cfg.model_config()).eval()
    x = torch.rand(1, 6, 3, 32, 56)
    with torch.no_grad():
        assert all(torch.equal(a, b) for a, b in zip(net.backbone(x[0]), other.backbone(x[0])))
        assert torch.equal(net.image_features(x), other.image_features(x))
    fresh = MapVRNet(_cfg(tmp_path).model_config())
    assert not torch.equal(fresh.backbone.conv1.weight, other.backbone.conv1.weight)
    lines = [json.loads(s) for s in (tmp_path / "pre" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [1, 2] and {"pv_seg", "depth"} <= set(lines[0])
    with pytest.raises(ValueError, match="does not fit the neck"):
        MapVRNet(_cfg(tmp_path, model={"embed_dims": 16, "num_heads": 2,
                                       "backbone": {"neck_weights": res["neck"]}}).model_config())


def test_a_short_pretraining_lowers_its_loss(tmp_path):
    res = pretrain(_cfg(tmp_path), steps=12, out=tmp_path / "pre", progress=False)
    losses = [json.loads(s)["loss"] for s in (tmp_path / "pre" / "log.jsonl").read_text().splitlines()]
    assert sum(losses[-3:]) / 3 < 0.8 * sum(losses[:3]) / 3, losses


def test_refusals(tmp_path):
    from geomap.cli import main

    with pytest.raises(ValueError, match="data.input"):
        pretrain(_cfg(tmp_path, data={"input": "raster"}), steps=1, out=tmp_path / "p")
    (tmp_path / "p2").mkdir()
    (tmp_path / "p2" / "backbone.pt").write_text("")
    cfg = tmp_path / "c.yaml"
    import yaml

    cfg.write_text(yaml.safe_dump(_cfg(tmp_path).to_dict()))
    assert main(["pretrain", "--config", str(cfg), "--steps", "1", "--out", str(tmp_path / "p2"), "--quiet"]) == 2
