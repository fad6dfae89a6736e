"""ResNet backbone on torchvision's modules: torchvision's own weights and forward, freezing, neck, configs."""
from __future__ import annotations

import pytest
import torch

from geomap.model import MapVRNet, ModelConfig
from geomap.model.backbone import FPNNeck, ResNetBackbone, load_backbone_weights, torchvision_resnet


def _tv_stages(net, x):
    x = net.maxpool(net.relu(net.bn1(net.conv1(x))))
    out = []
    for k in range(1, 5):
        x = getattr(net, f"layer{k}")(x)
        out.append(x)
    return out


@pytest.mark.parametrize("depth", [18, 34, 50])
def test_torchvision_state_dict_gives_torchvision_features(depth, tmp_path):
    """A state dict saved by torchvision itself (random weights, non-trivial BN statistics) loads, and the
    four stage outputs are torchvision's."""
    tv = torchvision_resnet()
    torch.manual_seed(depth)
    ref = getattr(tv, f"resnet{depth}")()
    with torch.no_grad():  # make the BatchNorm statistics and affine parameters non-trivial
        for m in ref.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.1, 0.1)
    path = tmp_path / f"resnet{depth}.pth"
    torch.save(ref.state_dict(), path)  # the layout of torchvision's published checkpoints (fc included)
    net = ResNetBackbone(depth)
    load_backbone_weights(net, path)
    ref.eval()
    net.eval()
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        ours, theirs = net(x), _tv_stages(ref, x)
    assert net.out_channels == tuple(t.shape[1] for t in theirs)
    for a, b in zip(ours, theirs):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    if depth == 50:
        assert net.out_channels == (256, 512, 1024, 2048)
        assert sum(p.numel() for p in net.parameters()) == sum(
            p.numel() for n, p in ref.named_parameters() if not n.startswith("fc."))


def test_frozen_stages_and_norm_eval():
    net = ResNetBackbone(50, widths=(8, 8, 16, 16), blocks=(1, 1, 1, 1), frozen_stages=1, norm_eval=True)
    net.train()
    frozen = [n for n, p in net.named_parameters() if not p.requires_grad]
    assert frozen and all(n.startswith(("conv1", "bn1", "layer1.")) for n in frozen)
    assert all(p.requires_grad for n, p in net.named_parameters() if n.startswith(("layer2", "layer3", "layer4")))
    assert not net.bn1.training and not net.layer1.training and net.layer2.training
    bns = [m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert all(not m.training for m in bns)  # norm_eval
    before = [m.running_mean.clone() for m in bns]
    net(torch.rand(2, 3, 32, 32)).__getitem__(-1).sum().backward()
    assert all(torch.equal(a, m.running_mean) for a, m in zip(before, bns))  # statistics untouched
    assert net.conv1.weight.grad is None and net.layer2[0].conv1.weight.grad is not None

    plain = ResNetBackbone(18, widths=(8, 8, 16, 16), blocks=(1, 1, 1, 1), frozen_stages=-1)
    plain.train()
    assert all(p.requires_grad for p in plain.parameters()) and plain.bn1.training
    with pytest.raises(ValueError, match="depth"):
        ResNetBackbone(101)
    with pytest.raises(ValueError, match="frozen_stages"):
        ResNetBackbone(18, frozen_stages=7)
    with pytest.raises(ValueError, match="norm"):
        ResNetBackbone(18, norm="layer")


def test_one_level_neck_is_maptr_fpn():
    """out_stride 32: one lateral 1 x 1 on the last stage, one 3 x 3 output convolution, nothing else."""
    neck = FPNNeck((256, 512, 1024, 2048), 32, out_stride=32)
    feats = [torch.randn(1, c, 32 // 2 ** k, 48 // 2 ** k) for k, c in enumerate((256, 512, 1024, 2048))]
    assert len(neck.lateral) == 1
    ref = neck.output(neck.lateral[0](feats[3]))
    torch.testing.assert_close(neck(feats), ref)
    assert neck(feats).shape == (1, 32, 4, 6)


def test_stride4_neck_is_the_top_down_sum_of_all_stages():
    """out_stride 4: the FPN's top-down pathway written out by hand (laterals, nearest x2, sums)."""
    import torch.nn.functional as F

    torch.manual_seed(0)
    neck = FPNNeck((8, 16, 32, 64), 12, out_stride=4).double()
    feats = [torch.randn(2, c, 16 // 2 ** k, 28 // 2 ** k, dtype=torch.float64) for k, c in enumerate((8, 16, 32, 64))]
    assert len(neck.lateral) == 4
    x = neck.lateral[3](feats[3])
    for k in (2, 1, 0):
        x = neck.lateral[k](feats[k]) + F.interpolate(x, size=feats[k].shape[-2:], mode="nearest")
    torch.testing.assert_close(neck(feats), neck.output(x), rtol=0, atol=0)
    assert neck(feats).shape == (2, 12, 16, 28)
    with pytest.raises(ValueError, match="out_stride: expected 4, 8, 16 or 32, got 2"):
        FPNNeck((8, 16, 32, 64), 12, out_stride=2)


def test_backbone_weights_key_in_a_training_config(tmp_path):
    """``model.backbone.weights: PATH`` (and other backbone keys) merge into the preset's sub-config."""
    from geomap.engine.config import TrainConfig

    src = ResNetBackbone(18, widths=(16, 32, 64, 128), blocks=(1, 1, 1, 1), norm="group")
    path = tmp_path / "w.pt"
    torch.save(src.state_dict(), path)
    cfg = TrainConfig.from_dict({"data": {"input": "camera"}, "model": {"preset": "tiny", "backbone": {"weights": str(path)}}},
                                ["model.lifting.kind=gkt", "model.backbone.frozen_stages=0"])
    mc = cfg.model_config()
    assert mc.backbone.weights == str(path) and mc.backbone.depth == 18 and mc.backbone.frozen_stages == 0
    assert mc.lifting.kind == "gkt" and mc.lifting.kernel == (3, 5)
    net = MapVRNet(mc)
    for k, v in src.state_dict().items():
        torch.testing.assert_close(net.backbone.state_dict()[k], v)
    with pytest.raises(ValueError, match="model.backbone: unknown key"):
        TrainConfig.from_dict({"data": {"input": "camera"}}, ["model.backbone.weigths=x"]).model_config()
    assert ModelConfig.from_dict(mc.to_dict()) == mc
