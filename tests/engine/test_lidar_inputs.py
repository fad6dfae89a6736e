"""LiDAR and fusion inputs in the training engine: seeded sweeps in DataLoader workers, padding,
the cameras' vehicles in the sweep, and `geomap train` on the C & L and L configs."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from geomap.sim import LidarConfig, build_lidar_scene
from geomap.data import MapDataset, SyntheticWorld
from geomap.engine.config import TrainConfig, load_config
from geomap.engine.inputs import InputBuilder, sample_seed
from geomap.engine.stream import TrainSamples, collate_train
from geomap.render import Canvas

from .conftest import tiny_overrides

ROOT = Path(__file__).resolve().parents[2]
SMALL = LidarConfig(beams=8, azimuth_step_deg=2.0)


def test_lidar_samples_are_seeded_and_padded():
    canvas = Canvas().resized(64, 32)
    b = InputBuilder("lidar", canvas, lidar=SMALL)
    world = SyntheticWorld(length=3)
    s0, s0b, s1 = b.sample(world[0], 11), b.sample(world[0], 11), b.sample(world[0], 12)
    assert set(s0) == {"points"} and s0["points"].shape[1] == 5 and s0["points"].dtype == torch.float32
    torch.testing.assert_close(s0["points"], s0b["points"])
    assert not torch.equal(s0["points"], s1["points"])
    batch = b.collate([s0, b.sample(world[1], 3)])
    n = batch["num_points"].tolist()
    assert batch["points"].shape == (2, max(n), 5) and n[0] == len(s0["points"])
    torch.testing.assert_close(batch["points"][0, :n[0]], s0["points"])
    assert float(batch["points"][int(np.argmin(n)), min(n):].abs().sum()) == 0.0


def test_sweep_sees_the_camera_vehicles():
    from geomap.bev import CameraRig
    from geomap.sim import render_views

    canvas = Canvas().resized(64, 32)
    frame = SyntheticWorld(length=1)[0]
    seed = 5
    views = render_views(frame, CameraRig.nuscenes((32, 56)), canvas, seed=seed)
    scene = build_lidar_scene(frame, SMALL, canvas=canvas, seed=seed)
    np.testing.assert_array_equal(scene.boxes, views["occluders"].numpy())
    fused = InputBuilder("fusion", canvas, image_size=(32, 56), lidar=SMALL).sample(frame, seed)
    assert set(fused) == {"images", "intrinsics", "cam_to_ego", "points"}


@pytest.mark.slow
def test_dataloader_workers_give_the_same_sweeps():
    canvas = Canvas().resized(64, 32)
    b = InputBuilder("lidar", canvas, lidar=SMALL)
    ds = TrainSamples(MapDataset(SyntheticWorld(length=4), canvas=canvas, num_points=8), b, seed=3)
    keys = [(0, 0), (1, 1), (2, 2), (3, 3)]
    main = collate_train([ds[k] for k in keys])[0]
    loader = torch.utils.data.DataLoader(ds, batch_sampler=[keys[:2], keys[2:]], collate_fn=collate_train,
                                         num_workers=2, multiprocessing_context="forkserver")
    got = [x for x, _ in loader]
    n = main["num_points"].tolist()
    for j, (x, k) in enumerate(((got[0], 0), (got[0], 1), (got[1], 0), (got[1], 1))):
        m = int(x["num_points"][k])
        assert m == n[j]
        torch.testing.assert_close(x["points"][k, :m], main["points"][j, :m])
    assert sample_seed(3, 1) != sample_seed(3, 2)


def test_config_wiring():
    cfg = load_config(ROOT / "configs" / "fusion_cpu.yaml")
    mc = cfg.model_config()
    assert mc.input == "fusion" and mc.pillar_size == (0.3, 0.3) and cfg.lidar_config().beams == 32
    assert load_config(ROOT / "configs" / "lidar_cpu.yaml").model_config().input == "lidar"
    with pytest.raises(ValueError, match="data.lidar.beamz: unknown key"):
        TrainConfig.from_dict({"data": {"lidar": {"beamz": 3}}})
    with pytest.raises(ValueError, match="data.lidar: dropout"):
        TrainConfig.from_dict({"data": {"lidar": {"dropout": 2.0}}})
    with pytest.raises(ValueError, match="model.input"):
        TrainConfig.from_dict({"data": {"input": "lidar"}, "model": {"input": "camera"}}).model_config()


@pytest.mark.slow
@pytest.mark.parametrize("config", ["fusion_cpu", "lidar_cpu"])
def test_train_cli_on_lidar_configs(tmp_path, capsys, config):
    from geomap.cli import main

    args = ["train", "--config", str(ROOT / "configs" / f"{config}.yaml"), "--quiet"]
    over = tiny_overrides(tmp_path, name=config, steps=2) + [
        "model.pillar_size=[0.6, 0.6]", "data.image_size=[32, 56]", "data.lidar.beams=16",
        "data.lidar.azimuth_step_deg=1.0", "train.val_every=2", "eval.metrics=[chamfer]"]
    for o in over:
        args += ["--set", o]
    assert main(args) == 0
    log = [json.loads(line) for line in (tmp_path / config / "log.jsonl").read_text().splitlines()]
    train = [r for r in log if r["kind"] == "train"]
    assert [r["step"] for r in train] == [1, 2]
    assert all(np.isfinite(r["loss"]) for r in train)
    assert any(r["kind"] == "val" for r in log)


@pytest.mark.parametrize("option", ["lidar", "fusion"])
def test_relief_reaches_the_sweep(option):
    from geomap.sim import simulate_sweep
    from geomap.sim import GroundRelief

    cfg = TrainConfig.from_dict({"data": {"input": option, "relief": 1.0, "image_size": [32, 56],
                                          "lidar": {"beams": 8, "azimuth_step_deg": 2.0}}})
    canvas = Canvas().resized(64, 32)
    frame = SyntheticWorld(length=1)[0]
    b = InputBuilder(cfg.data.input, canvas, image_size=cfg.data.image_size, lidar=cfg.lidar_config(),
                     relief=cfg.data.relief)
    got = b.sample(frame, 7)["points"].numpy()
    want = simulate_sweep(frame, cfg.lidar_config(), canvas=canvas, seed=7, relief=1.0)
    np.testing.assert_array_equal(got[:, :4], want[:, :4])
    assert got.shape[1] == 5 and not got[:, 4].any()  # the model's column 4: a synthetic sweep's time lag, 0
    flat = InputBuilder(option, canvas, image_size=(32, 56), lidar=cfg.lidar_config()).sample(frame, 7)["points"]
    assert len(flat) != len(got) or not np.allclose(flat.numpy(), got)
    # the ground returns lie on the cameras' relief of the same seed (to the 1 m mesh's accuracy)
    z_ground = GroundRelief.from_seed(7, 1.0).height(torch.as_tensor(got[:, :2], dtype=torch.float64)).numpy()
    assert np.median(np.abs(got[:, 2] - z_ground)) < 0.05 < np.median(np.abs(got[:, 2]))


def test_a_checkpoint_from_before_the_time_lag_loads(tmp_path):
    # checkpoints written before the points carried a time lag have no pillar_time_lag and 9 pillar inputs
    import torch

    from geomap.engine.checkpoint import save_checkpoint
    from geomap.engine.predict import load_model
    from geomap.model import MapVRNet

    cfg = TrainConfig.from_dict({"data": {"input": "lidar"}, "model": {"pillar_time_lag": False}})
    old = MapVRNet(cfg.model_config())
    config, model_config = cfg.to_dict(), cfg.model_config().to_dict()
    del config["model"]["pillar_time_lag"], model_config["pillar_time_lag"]
    path = save_checkpoint(tmp_path / "old.pt", model=old, step=1, config=config, model_config=model_config)
    net, got = load_model(path)
    assert got.model_config().pillar_time_lag is False
    for (k, a), b in zip(old.state_dict().items(), net.state_dict().values()):
        assert torch.equal(a, b), k
