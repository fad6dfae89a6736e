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

    with pytest.raises(ValueError, match=r"lifting\.pixel_surface: expected one of \('flat', 'truth', 'lidar', 'learned'\)"):
        LiftingConfig(pixel_grid=(32, 16), pixel_surface="hills")
    with pytest.raises(ValueError, match=r"pixel_surface: 'truth' needs the pixel lift"):
        LiftingConfig(pixel_surface="truth")
    cfg = TrainConfig.from_dict({}, ["data.input=camera", "model.lifting.pixel_grid=[128,64]",
                                     "model.lifting.pixel_surface=truth", "data.relief=1.0"])
    assert cfg.model_config().lifting.pixel_surface == "truth"
    assert InputBuilder.from_config(cfg).ground_height
    assert not InputBuilder.from_config(TrainConfig.from_dict({}, ["data.input=camera"])).ground_height


# -- the learned ground (pixel_surface='learned', recipe.height_weight) -------------------------
def test_the_learned_ground_starts_flat_and_is_trained_by_both_losses():
    from geomap.model import SetCriterion, get_recipe

    torch.manual_seed(0)
    net = MapVRNet(_cfg(surface="learned"))
    flat = MapVRNet(_cfg(surface="flat"))
    flat.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith("height_head")})
    inputs, _ = _inputs(B=2)
    out = net(inputs)
    hb, wb = net.cfg.bev_size
    assert out["ground_height"].shape == (2, hb, wb) and float(out["ground_height"].detach().abs().max()) == 0.0
    with torch.no_grad():  # zero heights: the flat network's features exactly
        assert torch.allclose(net.bev_features(inputs), flat.bev_features(inputs), atol=1e-6)
    truth = torch.full((2, 24, 16), 0.3)
    recipe = get_recipe("maptr").replace(height_weight=2.0)
    crit = SetCriterion(recipe)
    targets = {"labels": [torch.tensor([0]), torch.tensor([2])],
               "points": [torch.rand(1, 20, 2), torch.rand(1, 20, 2)], "ground_height": truth}
    _, terms = crit.dense_terms(out, targets)
    assert abs(float(terms["height"].detach()) - 2.0 * 0.3) < 1e-6  # weight x mean |0 - 0.3|
    net.zero_grad()
    terms["height"].backward()
    assert float(net.height_head[-1].bias.grad.abs()) > 0  # the height loss reaches the head
    net.zero_grad()
    out = net(inputs)
    out["logits"][-1].sum().backward()  # a map loss reaches it through the lift (past the zero init)
    assert float(net.height_head[-1].weight.grad.abs().sum()) > 0


def test_the_height_loss_resamples_the_truth_and_refuses_what_is_missing():
    from geomap.model import SetCriterion, get_recipe

    crit = SetCriterion(get_recipe("maptr").replace(height_weight=1.0))
    pred = torch.zeros(1, 2, 2)
    truth = torch.tensor([[[1.0, 1.0, 3.0, 3.0], [1.0, 1.0, 3.0, 3.0], [1.0, 1.0, 3.0, 3.0], [1.0, 1.0, 3.0, 3.0]]])
    # bilinear to 2 x 2 over the same range: cell centres at 1/4 and 3/4 of the width -> 1 and 3
    assert abs(float(crit.loss_height({"ground_height": pred}, {"ground_height": truth})) - 2.0) < 1e-6
    with pytest.raises(ValueError, match=r"outputs\['ground_height'\].*pixel_surface='learned'"):
        crit.loss_height({}, {"ground_height": truth})
    with pytest.raises(ValueError, match=r"targets\['ground_height'\]"):
        crit.loss_height({"ground_height": pred}, {})


def test_collate_copies_the_ground_into_the_targets_and_the_run_config_wires_it():
    from geomap.engine.config import TrainConfig
    from geomap.engine.stream import collate_train

    b = InputBuilder("camera", Canvas().resized(16, 8), image_size=(16, 28), relief=1.0, ground_height=True)
    from geomap.data import MapDataset

    items = [dict(MapDataset([FRAME], canvas=b.canvas)[0], input=b.sample(FRAME, s)) for s in (1, 2)]
    inputs, targets = collate_train(items)
    assert torch.equal(targets["ground_height"], inputs["ground_height"])
    assert torch.equal(targets["ground_height"][1], b.ground_heights(FRAME, 2))
    cfg = TrainConfig.from_dict({}, ["data.input=camera", "model.lifting.pixel_grid=[128,64]",
                                     "model.lifting.pixel_surface=learned", "recipe.height_weight=1.0"])
    assert InputBuilder.from_config(cfg).ground_height and cfg.make_recipe().height_weight == 1.0


def test_a_height_weight_without_the_learned_ground_is_refused():
    from geomap.engine.config import TrainConfig

    with pytest.raises(ValueError, match=r"recipe\.height_weight: 1\.0 > 0 .*pixel_surface=flat"):
        TrainConfig.from_dict({}, ["data.input=camera", "model.lifting.pixel_grid=[128,64]", "recipe.height_weight=1.0"])


def test_pixel_contrast_normalizes_the_lifted_pixels():
    from geomap.model.contrast import local_contrast

    torch.manual_seed(0)
    inputs, _ = _inputs(B=1)
    plain = MapVRNet(_cfg(surface="flat"))
    lcn = MapVRNet(_cfg(surface="flat").replace(lifting={**_cfg(surface="flat").lifting.to_dict(), "pixel_contrast": 1.5}))
    a = plain.pixel_bev(inputs["images"], inputs["intrinsics"], inputs["cam_to_ego"])
    b = lcn.pixel_bev(inputs["images"], inputs["intrinsics"], inputs["cam_to_ego"])
    torch.testing.assert_close(b[:, :3], local_contrast(a[:, :3], a[:, 3:], sigma=1.5))
    assert torch.equal(b[:, 3:], a[:, 3:])
    with pytest.raises(ValueError, match=r"lifting\.pixel_contrast: expected a Gaussian sigma"):
        LiftingConfig(pixel_grid=(32, 16), pixel_contrast=-1.0)
    with pytest.raises(ValueError, match=r"lifting\.pixel_contrast: 2\.0 needs the pixel lift"):
        LiftingConfig(pixel_contrast=2.0)


# -- the measured ground (pixel_surface='lidar'): the LiDAR sweep's ground ------------------------
def _lidar_builder(option="camera", **kw):
    from geomap.sim import LidarConfig

    lidar = LidarConfig(beams=16, azimuth_step_deg=2.0)
    return InputBuilder(option, Canvas().resized(32, 16), image_size=(16, 28), relief=1.0, lidar=lidar,
                        ground_height=True, ground_source="lidar", **kw)


def test_a_camera_sample_gets_the_ground_of_a_sweep_of_its_own_scene():
    from geomap.bev import ground_from_points
    from geomap.data.lidar import model_points
    from geomap.sim import simulate_sweep

    b = _lidar_builder()
    s = b.sample(FRAME, 5)
    sweep = simulate_sweep(b.scene(FRAME, 5), b.lidar_config)  # the scene the cameras saw, swept here
    want = ground_from_points(model_points(sweep), b.canvas)
    assert s["ground_height"].shape == (32, 16) and torch.equal(s["ground_height"], want)
    relief = b.ground_heights(FRAME, 5)
    assert float((s["ground_height"] - relief).abs().mean()) < 0.5 * float(relief.abs().mean())  # it measures the relief
    plain = InputBuilder("camera", Canvas().resized(32, 16), image_size=(16, 28), relief=1.0).sample(FRAME, 5)
    assert torch.equal(s["images"], plain["images"]) and "points" not in s  # the views unchanged, no sweep input
    with pytest.raises(ValueError, match="ground_source: expected one of"):
        InputBuilder("camera", Canvas(), ground_source="radar")


def test_a_fusion_sample_measures_the_ground_from_its_own_points():
    b = _lidar_builder("fusion")
    s = b.sample(FRAME, 6)
    assert torch.equal(s["ground_height"], b.lidar_ground(s["points"]))


def test_a_rendered_folder_stores_the_measured_ground_and_the_config_fingerprints_it(tmp_path):
    from geomap.data import MapDataset
    from geomap.data.rendered import RenderedDataset, config_fingerprint, render_shards
    from geomap.engine.config import TrainConfig
    from geomap.engine.stream import TrainSamples, with_ground_height

    b = _lidar_builder()
    render_shards(tmp_path, [FRAME, FRAME], b, [11, 12], {"k": 1}, shard_size=1, progress=False)
    ds = RenderedDataset(tmp_path)
    samples = TrainSamples(MapDataset([FRAME, FRAME], canvas=b.canvas), b, seed=0, inputs=ds)
    assert torch.equal(samples[(7, 1)]["input"]["ground_height"], b.sample(FRAME, 12)["ground_height"])
    bare = {k: v for k, v in ds[0].items() if k != "ground_height"}  # a folder without it and without a sweep
    with pytest.raises(ValueError, match="neither a stored 'ground_height' nor LiDAR 'points'"):
        with_ground_height(b, FRAME, ds, 0, bare)
    over = ["data.input=camera", "model.lifting.pixel_grid=[128,64]", "data.relief=1.0"]
    lidar = config_fingerprint(TrainConfig.from_dict({}, over + ["model.lifting.pixel_surface=lidar"]))
    truth = config_fingerprint(TrainConfig.from_dict({}, over + ["model.lifting.pixel_surface=truth"]))
    assert lidar["ground"] == "lidar" and lidar["lidar"]["beams"] == 32 and "ground" not in truth
    built = InputBuilder.from_config(TrainConfig.from_dict({}, over + ["model.lifting.pixel_surface=lidar"]))
    assert built.ground_height and built.ground_source == "lidar"


def test_the_network_lifts_onto_the_measured_ground_as_onto_the_true_one():
    torch.manual_seed(0)
    truth = MapVRNet(_cfg(surface="truth")).eval()
    lidar = MapVRNet(_cfg(surface="lidar")).eval()
    lidar.load_state_dict(truth.state_dict())
    inputs, _ = _inputs(B=2)
    ground = 0.5 * torch.rand(2, 24, 16) - 0.25
    with torch.no_grad():
        assert torch.equal(lidar.bev_features(dict(inputs, ground_height=ground)),
                           truth.bev_features(dict(inputs, ground_height=ground)))
    with pytest.raises(ValueError, match="pixel_surface='lidar'.*'ground_height'.*missing"):
        lidar.bev_features(inputs)
