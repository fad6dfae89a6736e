"""Pillar encoder and fusion: indices, scatter reductions against loops, invariances, the network."""
import math

import numpy as np
import pytest
import torch

from geomap.model import MapVRNet, ModelConfig
from geomap.model.pillars import (ConvFuser, PillarEncoder, pad_points, pillar_index, scatter_max,
                                  scatter_mean)

XR, YR, ZR = (-15.0, 15.0), (-30.0, 30.0), (-5.0, 3.0)


def _cloud(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor([-17.0, -33.0, -6.0, 0.0, 0.0])
    span = torch.tensor([34.0, 66.0, 10.0, 255.0, 32.0])
    return torch.rand(n, 5, generator=g, dtype=torch.float64) * span + lo


def test_pillar_index_matches_loop():
    pts = _cloud(500)
    padded, counts = pad_points([pts, pts[:123]])
    keep, b, r, c = pillar_index(padded, counts, XR, YR, ZR, (0.5, 0.25))
    ref = []
    for bi, n in enumerate(counts.tolist()):
        for x, y, z, *_ in padded[bi, :n].tolist():
            if XR[0] <= x < XR[1] and YR[0] <= y < YR[1] and ZR[0] <= z < ZR[1]:
                ref.append((bi, math.floor((y - YR[0]) / 0.25), math.floor((x - XR[0]) / 0.5)))
    assert list(zip(b.tolist(), r.tolist(), c.tolist())) == ref
    assert int(keep.sum()) == len(ref) and not bool(keep[1, 123:].any())


def test_scatter_reductions_match_loops():
    g = torch.Generator().manual_seed(1)
    src = torch.randn(200, 3, generator=g, dtype=torch.float64)
    idx = torch.randint(0, 40, (200,), generator=g)
    idx[idx == 7] = 8  # group 7 empty
    mean, mx = scatter_mean(src, idx, 40), scatter_max(src, idx, 40)
    for k in range(40):
        rows = src[idx == k]
        want_mean = rows.mean(0) if len(rows) else torch.zeros(3, dtype=torch.float64)
        want_max = rows.max(0).values if len(rows) else torch.zeros(3, dtype=torch.float64)
        torch.testing.assert_close(mean[k], want_mean)
        torch.testing.assert_close(mx[k], want_max)
    assert mean[7].abs().sum() == 0 and mx[7].abs().sum() == 0


def test_scatter_gradcheck():
    g = torch.Generator().manual_seed(2)
    src = torch.randn(30, 2, generator=g, dtype=torch.float64, requires_grad=True)
    idx = torch.randint(0, 6, (30,), generator=g)
    assert torch.autograd.gradcheck(lambda s: scatter_mean(s, idx, 6), (src,))
    assert torch.autograd.gradcheck(lambda s: scatter_max(s, idx, 6), (src,))  # distinct values: max is smooth


def test_scatter_errors():
    with pytest.raises(ValueError, match="index: expected values in \\[0, 4\\)"):
        scatter_mean(torch.zeros(2, 1), torch.tensor([0, 4]), 4)
    with pytest.raises(ValueError, match="int64 tensor of shape \\(2,\\)"):
        scatter_max(torch.zeros(2, 1), torch.tensor([0.0, 1.0]), 4)


def test_point_lands_in_its_pillar():
    enc = PillarEncoder(XR, YR, ZR, (0.3, 0.3), bev_size=(50, 25))
    pts = torch.tensor([[[4.4, -10.1, 0.5, 80.0, 3.0]]])
    grid = enc.scatter(pts, torch.tensor([1]))
    assert grid.shape == (1, 32, 200, 100)
    nz = grid.abs().sum(1)[0].nonzero().tolist()
    assert nz == [[math.floor((-10.1 + 30) / 0.3), math.floor((4.4 + 15) / 0.3)]]  # row along y, column along x


def test_encoder_invariances():
    torch.manual_seed(0)
    enc = PillarEncoder(XR, YR, ZR, (0.6, 0.6), pillar_channels=8, out_channels=16, bev_size=(25, 12)).eval()
    pts = _cloud(300, seed=3).float()
    out = enc(pts[None], torch.tensor([300]))
    assert out.shape == (1, 16, 25, 12)
    perm = torch.randperm(300)
    torch.testing.assert_close(enc(pts[perm][None], torch.tensor([300])), out)  # order of points
    inside = ((pts[:, 0] >= -15) & (pts[:, 0] < 15) & (pts[:, 1] >= -30) & (pts[:, 1] < 30)
              & (pts[:, 2] >= -5) & (pts[:, 2] < 3))
    torch.testing.assert_close(enc(pts[inside][None], torch.tensor([int(inside.sum())])), out)  # range filter
    garbage = torch.cat([pts, torch.full((50, 5), 7.0)])
    torch.testing.assert_close(enc(garbage[None], torch.tensor([300])), out)  # padding ignored
    empty = enc(torch.zeros(1, 4, 5), torch.tensor([0]))
    torch.testing.assert_close(empty, enc(torch.zeros(1, 0, 5), torch.tensor([0])))  # no points: a constant map


def test_encoder_grid_and_errors():
    assert PillarEncoder(XR, YR, ZR, (0.1, 0.1), bev_size=(200, 100)).grid == (600, 300)  # MapTR's 0.1 m cells
    with pytest.raises(ValueError, match="pillar_size"):
        PillarEncoder(XR, YR, ZR, (0.7, 0.7))
    enc = PillarEncoder(XR, YR, ZR, (0.6, 0.6))
    with pytest.raises(ValueError, match="num_points: expected counts in \\[0, 3\\]"):
        enc(torch.zeros(1, 3, 5), torch.tensor([4]))
    with pytest.raises(ValueError, match="points: expected shape \\(B, N, D\\)"):
        enc(torch.zeros(3, 5), torch.tensor([3]))


def test_conv_fuser_is_concat_conv_bn_relu():
    torch.manual_seed(0)
    fuse = ConvFuser((4, 3), 5).eval()
    a, b = torch.randn(2, 4, 6, 3), torch.randn(2, 3, 6, 3)
    conv, bn = fuse.net[0], fuse.net[1]
    bn.running_mean.uniform_(-1, 1)
    bn.running_var.uniform_(0.5, 2)
    x = torch.nn.functional.conv2d(torch.cat([a, b], 1), conv.weight, padding=1)
    want = torch.relu((x - bn.running_mean[:, None, None]) / torch.sqrt(bn.running_var[:, None, None] + bn.eps)
                      * bn.weight[:, None, None] + bn.bias[:, None, None])
    torch.testing.assert_close(fuse(a, b), want)
    with pytest.raises(ValueError, match="channels \\(4, 3\\)"):
        fuse(b, a)


def _rig_inputs(B=2, size=(48, 80)):
    from geomap.bev import CameraRig

    rig = CameraRig.nuscenes(size)
    return {"images": torch.rand(B, 6, 3, *size), "intrinsics": rig.intrinsics.float().expand(B, -1, -1, -1),
            "cam_to_ego": rig.cam_to_ego.float().expand(B, -1, -1, -1)}


@pytest.mark.parametrize("mode", ["lidar", "fusion"])
def test_network_modes_train(mode):
    torch.manual_seed(0)
    net = MapVRNet(ModelConfig.tiny(input=mode, num_queries=4, num_points=5, embed_dims=32, ffn_dims=64,
                                    pillar_size=(0.6, 0.6)))
    pts, n = pad_points([_cloud(400, 1).float(), _cloud(100, 2).float()])
    inputs = {"points": pts, "num_points": n, **(_rig_inputs() if mode == "fusion" else {})}
    out = net(inputs)
    assert out["logits"][-1].shape == (2, 4, 3) and out["points"][-1].shape == (2, 4, 5, 2)
    (out["points"][-1].sum() + out["logits"][-1].sum()).backward()
    g = net.lidar_encoder.pfn.layer1[0].weight.grad
    assert g is not None and bool(g.abs().sum() > 0)
    assert (net.fuser is not None) == (mode == "fusion") and (net.backbone is not None) == (mode == "fusion")
    with pytest.raises(ValueError, match="missing \\['num_points'\\]"):
        net({k: v for k, v in inputs.items() if k != "num_points"})


def test_lidar_changes_the_fused_features():
    torch.manual_seed(0)
    net = MapVRNet(ModelConfig.tiny(input="fusion", num_queries=4, num_points=5, embed_dims=32, ffn_dims=64,
                                    pillar_size=(0.6, 0.6))).eval()
    cam = _rig_inputs(1)
    pts, n = pad_points([_cloud(400, 1).float()])
    with torch.no_grad():
        a = net.bev_features({**cam, "points": pts, "num_points": n})
        b = net.bev_features({**cam, "points": pts, "num_points": torch.tensor([0])})
    assert not torch.allclose(a, b)


def _first_layer_input(net, pts, pillar, centres, n):
    seen = []
    h = net.layer1[0].register_forward_hook(lambda m, i, o: seen.append(i[0].detach().clone()))
    out = net(pts, pillar, centres, n)
    h.remove()
    return seen[0], out


def test_time_lag_is_a_pillar_feature():
    from geomap.model.pillars import PillarFeatureNet

    torch.manual_seed(0)
    net = PillarFeatureNet(8).eval()
    assert net.in_features == 10 and net.layer1[0].in_features == 10
    assert PillarFeatureNet(8, time_lag=False).layer1[0].in_features == 9
    pts = torch.tensor([[1.0, 2.0, 0.5, 51.0, 0.0], [1.2, 2.4, -0.5, 102.0, 0.05], [7.0, 3.0, 0.0, 0.0, 0.1]],
                       dtype=torch.float64)
    net = net.double()
    pillar = torch.tensor([0, 0, 1])
    centres = torch.tensor([[1.25, 2.25], [1.25, 2.25], [7.25, 3.25]], dtype=torch.float64)  # per point
    feats, out = _first_layer_input(net, pts, pillar, centres, 2)
    # by hand, point 1: xyz, intensity / 255, its time lag, offsets to the pillar mean (1.1, 2.2, 0), to the centre
    want = [1.2, 2.4, -0.5, 0.4, 0.05, 0.1, 0.2, -0.5, -0.05, 0.15]
    torch.testing.assert_close(feats[1], torch.tensor(want, dtype=torch.float64))
    assert feats[2, 4] == 0.1 and feats[0, 4] == 0.0
    # points without the column (D = 4) are the key frame's: lag 0, the same as a zero column 4
    zero = pts.clone()
    zero[:, 4] = 0
    torch.testing.assert_close(net(pts[:, :4], pillar, centres, 2), net(zero, pillar, centres, 2))
    assert not torch.allclose(out, net(zero, pillar, centres, 2))  # the lag changes the features
    # time_lag=False: column 4 is not read (a sweep without it works as before)
    old = PillarFeatureNet(8, time_lag=False).double().eval()
    torch.testing.assert_close(old(pts, pillar, centres, 2), old(zero, pillar, centres, 2))
    assert _first_layer_input(old, pts, pillar, centres, 2)[0].shape == (3, 9)
    with pytest.raises(TypeError, match="time_lag: expected a bool"):
        PillarFeatureNet(8, time_lag=1)


def test_network_pillar_width_follows_the_config():
    net = MapVRNet(ModelConfig.tiny(input="lidar"))
    assert net.lidar_encoder.pfn.layer1[0].in_features == 10
    off = MapVRNet(ModelConfig.tiny(input="fusion", pillar_time_lag=False))
    assert off.lidar_encoder.pfn.layer1[0].in_features == 9
    with pytest.raises(TypeError, match="pillar_time_lag: expected a bool"):
        ModelConfig.tiny(input="lidar", pillar_time_lag="yes")
    pts, n = pad_points([_cloud(40, seed=5).float()[:, :4], _cloud(10, seed=6).float()[:, :4]])  # no lag column
    assert net({"points": pts, "num_points": n})["logits"][-1].shape[0] == 2


def test_unit_pillar_features_by_hand():
    from geomap.model.pillars import PillarFeatureNet

    enc = PillarEncoder(XR, YR, ZR, (0.3, 0.3), features="unit")
    pfn = enc.pfn
    assert pfn.position_centre == (0.0, 0.0, -1.0) and pfn.position_scale == (15.0, 30.0, 4.0)
    assert pfn.offset_scale == 0.3
    pts = torch.tensor([[1.0, 2.0, 0.5, 51.0, 0.0], [1.2, 2.4, -0.5, 102.0, 0.05]], dtype=torch.float64)
    centres = torch.tensor([[1.25, 2.25], [1.25, 2.25]], dtype=torch.float64)
    feats = pfn.double().decorate(pts, torch.tensor([0, 0]), centres, 1)
    # by hand, point 1: (1.2 / 15, 2.4 / 30, (-0.5 + 1) / 4), 102 / 255, lag 0.05, offsets / 0.3
    want = [0.08, 0.08, 0.125, 0.4, 0.05, 0.1 / 0.3, 0.2 / 0.3, -0.5 / 0.3, -0.05 / 0.3, 0.15 / 0.3]
    torch.testing.assert_close(feats[1], torch.tensor(want, dtype=torch.float64))
    # the metres features are PointPillars' (unchanged by the option's default)
    metres = PillarEncoder(XR, YR, ZR, (0.3, 0.3)).pfn.double()
    assert metres.position_scale == (1.0, 1.0, 1.0) and metres.offset_scale == 1.0
    torch.testing.assert_close(metres.decorate(pts, torch.tensor([0, 0]), centres, 1)[1],
                               torch.tensor([1.2, 2.4, -0.5, 0.4, 0.05, 0.1, 0.2, -0.5, -0.05, 0.15],
                                            dtype=torch.float64))
    net = MapVRNet(ModelConfig.tiny(input="lidar", pillar_features="unit"))
    assert net.lidar_encoder.features == "unit" and net.lidar_encoder.pfn.offset_scale == 0.3
    with pytest.raises(ValueError, match="pillar_features: expected one of"):
        ModelConfig.tiny(input="lidar", pillar_features="cm")
    with pytest.raises(ValueError, match="features: expected one of"):
        PillarEncoder(XR, YR, ZR, (0.3, 0.3), features="cm")
    with pytest.raises(ValueError, match="position_scale: expected three positive numbers"):
        PillarFeatureNet(8, position_scale=(1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="offset_scale: expected a positive number"):
        PillarFeatureNet(8, offset_scale=-1)
    with pytest.raises(ValueError, match="offset_scale: expected a positive number, got 'wide'"):
        PillarFeatureNet(8, offset_scale="wide")
