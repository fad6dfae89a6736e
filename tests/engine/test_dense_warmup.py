"""train.dense_warmup_steps: the first steps train the dense terms alone; then everything trains."""
import pytest
import torch

from geomap.engine.config import TrainConfig
from geomap.engine.stream import collate_train
from geomap.engine.train import Trainer


def _cfg(tmp_path, **train):
    return TrainConfig.from_dict({
        "device": "cpu", "out_dir": str(tmp_path / "o"),
        "data": {"input": "camera", "image_size": [32, 56], "input_size": [32, 16], "train_frames": 2, "val_frames": 2},
        "model": {"num_queries": 4, "num_points": 4, "embed_dims": 32, "ffn_dims": 32, "bev_size": [8, 4],
                  "aux_pv": True, "aux_depth": True, "aux_seg": True},
        "recipe": {"name": "maptr", "pv_seg_weight": 2.0, "depth_weight": 3.0, "seg_weight": 1.0},
        "train": {"steps": 4, "warmup_steps": 0, **train}})


def test_decoder_gets_no_gradient_during_the_warm_up_then_does(tmp_path):
    tr = Trainer(_cfg(tmp_path, dense_warmup_steps=2), progress=False)
    inputs, targets = collate_train([tr.train_set[(0, 0)], tr.train_set[(1, 1)]])
    decoder = list(tr.net.decoder.parameters())
    for step in range(2):
        before = [p.detach().clone() for p in decoder]
        rec = tr.train_step(inputs, targets)
        assert all(p.grad is None for p in decoder), step
        assert all(torch.equal(a, p) for a, p in zip(before, decoder))  # AdamW leaves them untouched
        assert {"pv_seg", "depth", "seg"} <= set(rec) and "focal" not in rec
        assert abs(rec["loss"] - rec["pv_seg"] - rec["depth"] - rec["seg"]) < 1e-4
        assert tr.net.backbone.conv1.weight.grad is not None and tr.net.pv_head[0].weight.grad is not None
    rec = tr.train_step(inputs, targets)
    assert all(p.grad is not None for p in decoder if p.requires_grad) and {"focal", "l1", "pv_seg", "depth"} <= set(rec)


def test_warm_up_needs_a_dense_term():
    with pytest.raises(ValueError, match="dense_warmup_steps"):
        TrainConfig.from_dict({"train": {"dense_warmup_steps": 5}})


def test_a_checkpoint_from_before_the_dense_options_resumes(tiny_cfg, tmp_path):
    from geomap.engine.checkpoint import load_checkpoint, save_checkpoint

    tr = Trainer(tiny_cfg(steps=2), progress=False)
    tr.fit(until=1, validate=False, curves=False)
    path = tr.save()
    state = load_checkpoint(path)
    del state["config"]["train"]["dense_warmup_steps"]  # as written before the option existed
    for k in ("aux_pv", "aux_depth", "depth_bins"):
        del state["model_config"][k]
    save_checkpoint(path, model=tr.net, optimizer=tr.optimizer, scheduler=tr.scheduler, scaler=None, step=state["step"],
                    config=state["config"], model_config=state["model_config"], extra=state.get("extra", {}))
    again = Trainer(tiny_cfg(steps=2), progress=False)
    assert again.resume(path) == 1
