"""Tiny training configs shared by the engine tests."""
import pytest


def tiny_overrides(tmp_path, name="t", recipe="maptr", steps=4, **extra):
    """A seconds-sized run: 10 x 8 queries, 32-d, 64 x 32 raster input, 4 frames."""
    over = [
        f"name={name}", f"out_dir={tmp_path / name}", "device=cpu", f"recipe.name={recipe}",
        f"train.steps={steps}", "train.batch_size=2", "train.warmup_steps=2", "train.val_every=1000",
        "train.ckpt_every=1000", "train.lr=2e-3", "data.train_frames=4", "data.val_frames=2",
        "data.input_size=[64, 32]", "model.embed_dims=32", "model.ffn_dims=64", "model.num_queries=10",
        "model.num_points=8", "model.bev_size=[16, 8]", "model.bev_stem_channels=16",
        "model.bev_encoder_blocks=1",
    ]
    over += [f"{k}={v}" for k, v in extra.items()]
    return over


@pytest.fixture
def tiny_cfg(tmp_path):
    from geomap.engine.config import TrainConfig

    def make(**kw):
        return TrainConfig.from_dict({}, tiny_overrides(tmp_path, **kw))

    return make
