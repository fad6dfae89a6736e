"""The pixel lift onto the true ground (model.lifting.pixel_surface='truth'): the input
``ground_height`` that the builder computes from the synthetic world's relief, and the lift at it."""
from __future__ import annotations

import pytest
import torch

from geomap.bev import CameraRig
from geomap.data import MapElement, MapFrame
from geomap.engine.inputs import InputBuilder
from geomap.model import MapVRNet, ModelConfig
from geomap.model.camera_config import LiftingConfig
from geomap.render.canvas import Canvas
from tests.bev.test_lift import reference_surface_lift
from tests.model.test_pixel_lift import _inputs


def _cfg(grid=(24, 16), surface="truth", **kw):
    base = ModelConfig.tiny()
    return base.replace(input="camera", lifting={**base.lifting.to_dict(), "kind": "ipm", "pixel_grid": grid,
                                                  "pixel_surface": surface}, **kw)


FRAME = MapFrame(gt=[MapElement(2, [[6.0, -30.0], [6.0, 30.0]]), MapElement(0, [[0.0, -30.0], [0.0, 30.0]])])


def test_ground_heights_are_the_scenes_relief_at_the_canvas_cells():
    b = InputBuilder("camera", Canvas().resized(16, 8), image_size=(16, 28), relief=1.0)
    seed = 2 ** 31 + 77  # the scene reduces its seed modulo 2^31
    got = b.ground_heights(FRAME, seed)
    scene = b.scene(FRAME, seed)
    want = scene.relief.height(b.canvas.pixel_centres(dtype=torch.float64)).float()
    assert got.shape == (16, 8) and got.dtype == torch.float32
    assert torch.equal(got, want) and float(want.abs().max()) > 0.05  # a real relief, exactly its heights
    # flat ground: zeros
    assert float(InputBuilder("camera", Canvas().resized(16, 8)).ground_heights(FRAME, seed).abs().max()) == 0.0


def test_samples_carry_ground_height_only_when_asked():
    kw = dict(image_size=(16, 28), relief=1.0)
    plain = InputBuilder("camera", Canvas().resized(16, 8), **kw).sample(FRAME, 5)
    asked = InputBuilder("camera", Canvas().resized(16, 8), ground_height=True, **kw)
    s = asked.sample(FRAME, 5)
    assert "ground_height" not in plain and torch.equal(s["images"], plain["images"])
    assert torch.equal(s["ground_height"], asked.ground_heights(FRAME, 5))
    assert "ground_height" not in InputBuilder("lift", Canvas().resized(16, 8), ground_height=True, **kw).sample(FRAME, 5)
    with pytest.raises(TypeError, match="ground_height: expected a bool"):
        InputBuilder("camera", Canvas(), ground_height=1)


def test_a_rendered_sample_gets_the_ground_height_of_its_own_seed(tmp_path):
    from geomap.data import MapDataset
    from geomap.data.rendered import RenderedDataset, render_shards
    from geomap.engine.stream import TrainSamples

    b = InputBuilder("camera", Canvas().resized(16, 8), image_size=(16, 28), relief=1.0, ground_height=True)
    frames = [FRAME, FRAME]
    render_shards(tmp_path, frames, b, [11, 12], {"k": 1}, shard_size=1, progress=False)
    samples = TrainSamples(MapDataset(frames, canvas=b.canvas), b, seed=0, inputs=RenderedDataset(tmp_path))
    item = samples[(7, 1)]
    assert torch.equal(item["input"]["ground_height"], b.ground_heights(FRAME, 12))
    assert torch.equal(item["input"]["images"], b.sample(FRAME, 12)["images"])


def test_the_lift_at_the_true_ground_against_the_slow_reference():
    torch.manual_seed(0)
    net = MapVRNet(_cfg((24, 16))).double()
    inputs, _ = _inputs(B=2)
    rig = CameraRig.nuscenes((32, 56), dtype=torch.float64)
    K, T = rig.intrinsics.expand(2, -1, -1, -1), rig.cam_to_ego.expand(2, -1, -1, -1)
    images = inputs["images"].double()
    ground = 0.6 * torch.rand(2, 12, 8, dtype=torch.float64) - 0.3  # coarser than the pixel grid: resampled
    got = net.pixel_bev(images, K, T, ground)
    fine = torch.nn.functional.interpolate(ground[:, None], size=(24, 16), mode="bilinear", align_corners=False)[:, 0]
    canvas = Canvas(net.cfg.x_range, net.cfg.y_range, 24, 16)
    x = (images - net.image_mean) / net.image_std
    want, cov = reference_surface_lift(x, K, T, (32, 56), canvas, fine)
    assert torch.allclose(got[:, :3], want, atol=1e-9) and torch.equal(got[:, 3:], cov)
    flat = MapVRNet(_cfg((24, 16), surface="flat")).double()
    assert not torch.allclose(flat.pixel_bev(images, K, T), got)  # not the flat ground's lift
    zero = net.pixel_bev(images, K, T, torch.zeros(2, 24, 16, dtype=torch.float64))
    assert torch.allclose(zero, flat.pixel_bev(images, K, T), atol=1e-12)  # height 0 is the flat lift


def test_the_network_reads_ground_height_and_refuses_it_missing():
    torch.manual_seed(0)
    net = MapVRNet(_cfg()).eval()
    inputs, _ = _inputs(B=2)
    with pytest.raises(ValueError, match="pixel_surface='truth'.*'ground_height'.*missing"):
        net.bev_features(inputs)
    with pytest.raises(ValueError, match=r"ground_height"):
        net.bev_features(dict(inputs, ground_height=torch.zeros(3, 24, 16)))
    with torch.no_grad():
        a = net.bev_features(dict(inputs, ground_height=torch.zeros(2, 24, 16)))
        b = net.bev_features(dict(inputs, ground_height=torch.full((2, 24, 16), 0.5)))
    assert not torch.allclose(a, b)
    blind = MapVRNet(_cfg(blind=True)).eval()  # the blind control does not see the ground either
    with torch.no_grad():
        assert torch.equal(blind.bev_features(dict(inputs, ground_height=torch.zeros(2, 24, 16))),
                           blind.bev_features(dict(inputs, ground_height=torch.full((2, 24, 16), 0.5))))


def test_config_and_builder_from_the_run_config():
    from geomap.engine.config import TrainConfig

    with pytest.raises(ValueError, match=r"lifting\.pixel_surface: expected one of \('flat', 'truth'\)"):
        LiftingConfig(pixel_grid=(32, 16), pixel_surface="hills")
    with pytest.raises(ValueError, match=r"pixel_surface: 'truth' needs the pixel lift"):
        LiftingConfig(pixel_surface="truth")
    cfg = TrainConfig.from_dict({}, ["data.input=camera", "model.lifting.pixel_grid=[128,64]",
                                     "model.lifting.pixel_surface=truth", "data.relief=1.0"])
    assert cfg.model_config().lifting.pixel_surface == "truth"
    assert InputBuilder.from_config(cfg).ground_height
    assert not InputBuilder.from_config(TrainConfig.from_dict({}, ["data.input=camera"])).ground_height
