"""The shipped camera configs: ``camera_cpu.yaml`` trains with GKT lifting; ``maptr_tiny_gpu.yaml``
builds MapTR-tiny (ResNet-50, GKT, 200 x 100 BEV) and runs a training step on CPU at a tiny image size."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from geomap.cli import main
from geomap.engine.config import load_config
from geomap.engine.train import Trainer

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.slow
def test_camera_cpu_trains_with_gkt(tmp_path, capsys):
    cfg = load_config(CONFIGS / "camera_cpu.yaml")
    mc = cfg.model_config()
    assert mc.input == "camera" and mc.lifting.kind == "gkt" and mc.lifting.kernel == (3, 5)
    assert cfg.data.image_scale != (1.0, 1.0) and cfg.data.rig_jitter != (0.0, 0.0) and cfg.data.workers >= 1
    assert cfg.data.relief > 0  # the non-flat world
    args = ["train", "--config", str(CONFIGS / "camera_cpu.yaml"), "--quiet"]
    for o in (f"out_dir={tmp_path / 'cam'}", "train.steps=3", "data.train_frames=4", "data.val_frames=2",
              "train.val_every=3", "train.ckpt_every=3", "model.num_queries=6"):
        args += ["--set", o]
    assert main(args) == 0
    printed = capsys.readouterr().out
    summary = json.loads(printed[printed.index("{"):])
    assert summary["step"] == 3 and "ap_raster" in summary
    log = [json.loads(line) for line in (tmp_path / "cam" / "log.jsonl").read_text().splitlines()]
    train = [r for r in log if r["kind"] == "train"]
    assert [r["step"] for r in train] == [1, 2, 3] and all(math.isfinite(r["loss"]) for r in train)


@pytest.mark.slow
def test_maptr_tiny_gpu_config_builds_and_steps_on_cpu(tmp_path):
    cfg = load_config(CONFIGS / "maptr_tiny_gpu.yaml",
                      ["device=cpu", "data.image_size=[64, 112]", "data.train_frames=1", "data.val_frames=1",
                       "data.workers=0", "train.batch_size=1", "train.steps=1", "train.warmup_steps=1",
                       "train.recipe=maptr", f"out_dir={tmp_path / 'mt'}"])
    mc = cfg.model_config()
    assert (mc.embed_dims, mc.bev_size, mc.num_decoder_layers) == (256, (200, 100), 6)
    assert (mc.backbone.depth, mc.backbone.frozen_stages, mc.backbone.norm_eval, mc.backbone.neck_stride) == (
        50, 1, True, 32)
    assert (mc.lifting.kind, mc.lifting.kernel, mc.lifting.num_heads, len(mc.lifting.heights)) == ("gkt", (3, 5), 4, 4)
    tr = Trainer(cfg, progress=False)
    assert tr.net.backbone.out_channels[-1] == 2048 and tr.net.lifter.bev_embed.weight.shape == (20000, 256)
    stem = tr.net.backbone.conv1.weight.detach().clone()
    l4 = tr.net.backbone.layer4[0].conv1.weight.detach().clone()
    tr.fit(validate=False, curves=False)
    assert tr.step == 1 and math.isfinite(tr.history[-1]["loss"])
    assert torch.equal(stem, tr.net.backbone.conv1.weight)  # frozen stage
    assert not torch.equal(l4, tr.net.backbone.layer4[0].conv1.weight)


@pytest.mark.slow
def test_camera_world_cpu_builds_the_model_and_a_batch_of_the_rich_world():
    from geomap.sim import Appearance
    from geomap.engine.stream import collate_train

    cfg = load_config(CONFIGS / "camera_world_cpu.yaml",
                      ["data.image_size=[32, 56]", "data.train_frames=2", "data.val_frames=1", "data.workers=0",
                       "model.num_queries=6"])
    assert cfg.appearance_config() == Appearance.rich()  # the rich world, as documented in its header
    assert cfg.data.relief > 0 and cfg.data.rig_jitter != (0.0, 0.0) and cfg.data.input == "camera"
    mc = cfg.model_config()
    assert mc.lifting.kind == "gkt" and mc.lifting.kernel == (3, 5) and mc.bev_size == (50, 25)
    tr = Trainer(cfg, progress=False)
    inputs, targets = collate_train([tr.train_set[(k, k)] for k in range(2)])
    assert inputs["images"].shape == (2, 6, 3, 32, 56) and inputs["cam_to_ego"].shape == (2, 6, 4, 4)
    assert not torch.equal(inputs["cam_to_ego"][0], inputs["cam_to_ego"][1])  # rig jitter per sample
    with torch.no_grad():
        out = tr.net(inputs)
    assert out["logits"][-1].shape == (2, 6, 3) and bool(torch.isfinite(out["points"][-1]).all())
    # the views are the rich world's: the same sample without the appearance differs
    from geomap.engine.inputs import InputBuilder

    b = tr.builder
    plain = InputBuilder("camera", tr.canvas, image_size=b.image_size, classes=tr.classes, image_scale=b.image_scale,
                         rig_jitter=b.rig_jitter, relief=b.relief)
    frame = tr.train_set.dataset[0]["frame"]
    assert not torch.equal(plain.sample(frame, 5)["images"], b.sample(frame, 5)["images"])
