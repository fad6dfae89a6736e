"""The camera network's pixel lift (model.lifting.pixel_grid): the images themselves lifted onto
a fine flat-ground grid and read by a BEV-raster stem beside the lifted features."""
from __future__ import annotations

import pytest
import torch

from geomap.bev import CameraRig
from geomap.model import MapVRNet, ModelConfig
from geomap.model.camera_config import LiftingConfig
from geomap.render.canvas import Canvas
from tests.bev.test_lift import reference_lift


def _cfg(grid=(32, 16), **kw):
    base = ModelConfig.tiny()
    return base.replace(input="camera", lifting={**base.lifting.to_dict(), "kind": "ipm", "pixel_grid": grid}, **kw)


def _inputs(B=2, size=(32, 56), seed=0):
    rig = CameraRig.nuscenes(size)
    g = torch.Generator().manual_seed(seed)
    return {"images": torch.rand(B, len(rig), 3, *size, generator=g),
            "intrinsics": rig.intrinsics.expand(B, -1, -1, -1).clone(),
            "cam_to_ego": rig.cam_to_ego.expand(B, -1, -1, -1).clone()}, rig


def test_pixel_bev_is_the_masked_mean_of_the_normalized_pixels_projected_with_the_rig():
    torch.manual_seed(0)
    net = MapVRNet(_cfg((24, 16))).double()
    inputs, _ = _inputs(B=1)
    rig = CameraRig.nuscenes((32, 56), dtype=torch.float64)
    images = inputs["images"].double()
    got = net.pixel_bev(images, rig.intrinsics[None], rig.cam_to_ego[None])
    mean, std = net.image_mean, net.image_std  # (1, 3, 1, 1) float64 after .double()
    assert mean.dtype == torch.float64 and torch.allclose(mean.flatten(), torch.tensor(net.cfg.image_mean).double())
    canvas = Canvas(net.cfg.x_range, net.cfg.y_range, 24, 16)
    want, cov = reference_lift((images[0] - mean) / std, rig, canvas, 0.0)
    assert got.shape == (1, 4, 24, 16)
    assert torch.allclose(got[0, :3], want, atol=1e-9)
    assert torch.equal(got[0, 3:] > 0.5, cov)
    assert 0 < cov.double().mean() < 1  # some cells seen, some not


def test_off_by_default_and_the_network_unchanged():
    base = ModelConfig.tiny().replace(input="camera")
    assert base.lifting.pixel_grid == (0, 0)
    torch.manual_seed(0)
    off = MapVRNet(base)
    assert off.pixel_stem is None and not any(k.startswith("pixel_") for k in off.state_dict())
    with pytest.raises(ValueError, match="pixel_grid"):
        off.pixel_bev(*_inputs()[0].values())
    on = MapVRNet(_cfg())
    extra = sum(p.numel() for p in on.parameters()) - sum(p.numel() for p in off.parameters())
    stem = sum(p.numel() for p in on.pixel_stem.parameters())
    D, S = base.embed_dims, base.bev_stem_channels
    assert extra == stem + S * D  # the stem, plus the BEV encoder's input projection over S more channels


def test_the_pixel_branch_reads_the_images_and_learns():
    torch.manual_seed(0)
    net = MapVRNet(_cfg())
    inputs, _ = _inputs()
    bev = net.bev_features(inputs)
    other = dict(inputs, images=inputs["images"].clone())
    other["images"][:, 0] = 1.0 - other["images"][:, 0]  # the front camera changes
    assert not torch.allclose(net.pixel_bev(*other.values()), net.pixel_bev(*inputs.values()))
    net.bev_features(inputs).square().mean().backward()
    assert net.pixel_stem.body[0].weight.grad.abs().sum() > 0
    assert bev.shape == (2, net.cfg.embed_dims, *net.cfg.bev_size)


def test_a_blind_network_with_pixels_ignores_its_images():
    torch.manual_seed(0)
    net = MapVRNet(_cfg(blind=True)).eval()
    a, _ = _inputs(seed=1)
    b = dict(a, images=torch.rand_like(a["images"]))
    with torch.no_grad():
        assert torch.equal(net.bev_features(a), net.bev_features(b))


@pytest.mark.parametrize("grid", [(8, 8), (16, 0), (0, 16), (2048, 64), (True, 16), (16.0, 16), (16,)])
def test_bad_pixel_grids_are_refused(grid):
    with pytest.raises(ValueError, match=r"lifting\.pixel_grid: expected \(0, 0\) \(off\) or \(H, W\)"):
        LiftingConfig(pixel_grid=grid)


def test_pixel_grid_through_the_run_config():
    from geomap.engine.config import TrainConfig

    cfg = TrainConfig.from_dict({}, ["data.input=camera", "model.lifting.pixel_grid=[128,64]"])
    assert cfg.model_config().lifting.pixel_grid == (128, 64)
