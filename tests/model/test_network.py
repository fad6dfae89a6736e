"""MapVRNet: shapes, gradients, refinement semantics, deformable attention vs a naive reference."""
from __future__ import annotations

import math

import pytest
import torch

from geomap.model import MapVRNet, ModelConfig, SetCriterion, get_recipe
from geomap.model.attention import DeformableAttention, inverse_sigmoid
from geomap.model.backbone import ResNetBackbone, load_backbone_weights

SMALL = dict(num_queries=6, num_points=5, embed_dims=16, num_heads=2, ffn_dims=32, bev_size=(16, 8),
             bev_stem_channels=8, backbone={"widths": (8, 8, 16, 16)})


def camera_inputs(B=1, h=48, w=80, dtype=torch.float32):
    from geomap import bev
    rig = bev.CameraRig.nuscenes(image_size=(h, w))
    C = rig.intrinsics.shape[0]
    return {"images": torch.rand(B, C, 3, h, w, dtype=dtype),
            "intrinsics": rig.intrinsics.to(dtype)[None].expand(B, -1, -1, -1),
            "cam_to_ego": rig.cam_to_ego.to(dtype)[None].expand(B, -1, -1, -1)}


class TestSmoke:
    @pytest.mark.parametrize("self_attn", ["full", "decoupled"])
    def test_bev_shapes(self, self_attn, device):
        cfg = ModelConfig.tiny(self_attn=self_attn, num_decoder_layers=3, **SMALL)
        out = MapVRNet(cfg).to(device)({"bev": torch.rand(2, 3, 64, 32, device=device)})
        assert len(out["logits"]) == len(out["points"]) == 3
        for lg, pt in zip(out["logits"], out["points"]):
            assert lg.device.type == pt.device.type == device.type
            assert lg.shape == (2, 6, 3) and pt.shape == (2, 6, 5, 2)
            assert torch.isfinite(lg).all() and (pt > 0).all() and (pt < 1).all()

    def test_camera_shapes_and_gradients(self):
        cfg = ModelConfig.tiny(input="camera", **SMALL)
        net = MapVRNet(cfg)
        inputs = camera_inputs(B=2)
        out = net(inputs)
        assert out["points"][-1].shape == (2, 6, 5, 2) and out["logits"][-1].shape == (2, 6, 3)
        (out["points"][-1].sum() + out["logits"][-1].sum()).backward()
        assert net.backbone.conv1.weight.grad is not None and net.backbone.conv1.weight.grad.abs().sum() > 0
        assert len(net.backbone_parameters()) > 0
        ids = {id(p) for p in net.backbone_parameters()}
        assert all(id(p) not in ids for p in net.head_parameters())
        assert len(net.backbone_parameters()) + len(net.head_parameters()) == len(list(net.parameters()))

    @pytest.mark.parametrize("kind", ["ipm", "gkt", "sca"])
    def test_camera_lifting_kinds_per_sample_calibration(self, kind):
        """Each lifting trains end to end, and the calibration is read per sample: changing sample 1's
        matrices changes only sample 1's output."""
        torch.manual_seed(0)
        cfg = ModelConfig.tiny(input="camera", lifting={"kind": kind, "heights": (0.0, 1.0), "num_heads": 2,
                                                       "ffn_dims": 16}, **SMALL)
        net = MapVRNet(cfg).eval()
        inputs = camera_inputs(B=2)
        inputs = {k: v.clone() for k, v in inputs.items()}
        inputs["images"][1] = inputs["images"][0]
        with torch.no_grad():
            bev = net.bev_features(inputs)
            torch.testing.assert_close(bev[0], bev[1])  # same images, same rig
            moved = dict(inputs, cam_to_ego=inputs["cam_to_ego"].clone())
            moved["cam_to_ego"][1, :, 2, 3] += 0.5  # sample 1's cameras 0.5 m higher
            bev2 = net.bev_features(moved)
        torch.testing.assert_close(bev2[0], bev[0])
        assert float((bev2[1] - bev[1]).abs().max()) > 1e-3
        net.train()
        out = net(inputs)
        (out["points"][-1].sum() + out["logits"][-1].sum()).backward()
        assert net.backbone.conv1.weight.grad.abs().sum() > 0
        if kind != "ipm":
            assert net.lifter.value_proj.weight.grad.abs().sum() > 0

    def test_any_raster_size(self):
        net = MapVRNet(ModelConfig.tiny(**SMALL))
        for size in ((16, 8), (50, 25), (200, 100)):
            assert net({"bev": torch.rand(1, 3, *size)})["points"][-1].shape == (1, 6, 5, 2)

    def test_float64(self):
        net = MapVRNet(ModelConfig.tiny(**SMALL)).double()
        out = net({"bev": torch.rand(1, 3, 32, 16, dtype=torch.float64)})
        assert out["points"][-1].dtype == torch.float64

    def test_presets(self):
        c = ModelConfig.maptr_tiny()
        assert (c.embed_dims, c.num_decoder_layers, c.num_queries, c.num_points, c.bev_size) == (256, 6, 50, 20, (200, 100))
        assert c.self_attn == "full" and c.input == "camera"
        assert ModelConfig.from_dict(c.to_dict()) == c
        t = ModelConfig.tiny()
        assert ModelConfig.from_dict(t.to_dict()) == t


class TestGradients:
    def test_whole_model_with_criterion(self, device):
        torch.manual_seed(0)
        net = MapVRNet(ModelConfig.tiny(**SMALL)).to(device)
        out = net({"bev": torch.rand(2, 3, 32, 16, device=device)})
        p = torch.rand(2, 5, 2, device=device)
        tgt = {"labels": [torch.tensor([0, 2], device=device), torch.tensor([1], device=device)], "points": [p, p[:1]],
               "perms": [torch.stack([p, p.flip(1)], 1), p[:1, None]],
               "perm_mask": [torch.ones(2, 2, dtype=torch.bool, device=device),
                             torch.ones(1, 1, dtype=torch.bool, device=device)]}
        loss, _ = SetCriterion(get_recipe("maptr"))(out, tgt)
        loss.backward()
        for name, prm in net.named_parameters():
            assert prm.grad is not None, name
            assert torch.isfinite(prm.grad).all(), name
        # the input side is reached
        assert net.stem.body[0].weight.grad.abs().sum() > 0
        assert net.decoder.instance_embedding.weight.grad.abs().sum() > 0

    def test_reference_refinement_is_detached_between_layers(self):
        torch.manual_seed(0)
        net = MapVRNet(ModelConfig.tiny(num_decoder_layers=2, **SMALL))
        for branch in net.decoder.reg_branches:   # non-zero deltas so that every layer moves
            torch.nn.init.normal_(branch[-1].weight, std=0.1)
        out = net({"bev": torch.rand(1, 3, 32, 16)})
        out["points"][-1].sum().backward()
        # layer 0's point head feeds only layer 0's points and the (detached) next reference
        assert all(p.grad is None or p.grad.abs().sum() == 0 for p in net.decoder.reg_branches[0].parameters())
        assert net.decoder.reg_branches[1][-1].weight.grad.abs().sum() > 0

    def test_refinement_formula(self):
        """points_l = sigmoid(inverse_sigmoid(points_{l-1}) + reg_l(x_l)), recomputed by hand."""
        torch.manual_seed(1)
        net = MapVRNet(ModelConfig.tiny(num_decoder_layers=2, **SMALL)).eval()
        for branch in net.decoder.reg_branches:
            torch.nn.init.normal_(branch[-1].weight, std=0.1)
        dec = net.decoder
        captured = []
        hook = dec.layers[1].register_forward_hook(lambda m, i, o: captured.append(o))
        out = net({"bev": torch.rand(1, 3, 32, 16)})
        hook.remove()
        x1 = captured[0]
        expected = (inverse_sigmoid(out["points"][0].reshape(1, -1, 2)) + dec.reg_branches[1](x1)).sigmoid()
        torch.testing.assert_close(out["points"][1].reshape(1, -1, 2), expected)

    def test_batch_independence(self):
        torch.manual_seed(0)
        net = MapVRNet(ModelConfig.tiny(**SMALL)).eval()
        x = torch.rand(3, 3, 32, 16)
        full = net({"bev": x})["points"][-1]
        one = net({"bev": x[1:2]})["points"][-1]
        torch.testing.assert_close(full[1:2], one, rtol=1e-5, atol=1e-6)


def naive_deformable(attn: DeformableAttention, query, reference, value):
    """Per query, head and point: manual bilinear interpolation (align_corners=False, zeros)."""
    B, Nq, D = query.shape
    _, _, H, W = value.shape
    h, P = attn.num_heads, attn.num_points
    v = attn.value_proj(value.flatten(2).transpose(1, 2)).view(B, H, W, h, D // h)
    off = attn.sampling_offsets(query).view(B, Nq, h, P, 2)
    w = attn.attention_weights(query).view(B, Nq, h, P).softmax(-1)
    out = torch.zeros(B, Nq, h, D // h, dtype=query.dtype)
    for b in range(B):
        for q in range(Nq):
            for hh in range(h):
                for p in range(P):
                    x = (reference[b, q, 0] + off[b, q, hh, p, 0] / W) * W - 0.5
                    y = (reference[b, q, 1] + off[b, q, hh, p, 1] / H) * H - 0.5
                    x0, y0 = math.floor(float(x.detach())), math.floor(float(y.detach()))
                    acc = torch.zeros(D // h, dtype=query.dtype)
                    for yy in (y0, y0 + 1):
                        for xx in (x0, x0 + 1):
                            if 0 <= yy < H and 0 <= xx < W:
                                acc = acc + (1 - abs(x - xx)) * (1 - abs(y - yy)) * v[b, yy, xx, hh]
                    out[b, q, hh] += w[b, q, hh, p] * acc
    return attn.output_proj(out.reshape(B, Nq, D))


def test_deformable_attention_vs_naive(device):
    torch.manual_seed(0)
    attn = DeformableAttention(8, num_heads=2, num_points=3).double()
    torch.nn.init.normal_(attn.sampling_offsets.weight, std=0.5)
    torch.nn.init.normal_(attn.attention_weights.weight, std=0.5)
    query = torch.randn(2, 4, 8, dtype=torch.float64)
    ref = torch.rand(2, 4, 2, dtype=torch.float64)
    ref[0, 0] = torch.tensor([0.02, 0.97])  # samples partly outside: zero padding
    value = torch.randn(2, 8, 5, 3, dtype=torch.float64)
    expected = naive_deformable(attn, query, ref, value)  # the CPU loop reference
    got = attn.to(device)(query.to(device), ref.to(device), value.to(device))
    torch.testing.assert_close(got.cpu(), expected)


def test_deformable_attention_gradcheck():
    torch.manual_seed(0)
    attn = DeformableAttention(4, num_heads=2, num_points=2).double()
    torch.nn.init.normal_(attn.sampling_offsets.weight, std=0.3)
    query = torch.randn(1, 3, 4, dtype=torch.float64, requires_grad=True)
    ref = (torch.rand(1, 3, 2, dtype=torch.float64) * 0.6 + 0.2).requires_grad_(True)
    value = torch.randn(1, 4, 4, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda q, r, v: attn(q, r, v), (query, ref, value))


def test_pretrained_backbone_roundtrip(tmp_path):
    src = ResNetBackbone(18, widths=(8, 8, 16, 16), blocks=(1, 1, 1, 1), norm="group")
    state = {f"module.{k}": v for k, v in src.state_dict().items()}
    state["fc.weight"] = torch.zeros(10, 16)  # a classifier head is ignored
    path = tmp_path / "backbone.pt"
    torch.save({"state_dict": state}, path)
    cfg = ModelConfig.tiny(input="camera", **{**SMALL, "backbone": {"widths": (8, 8, 16, 16), "weights": str(path)}})
    try:
        net = MapVRNet(cfg)
    except ImportError as e:
        pytest.skip(str(e))
    for k, v in src.state_dict().items():
        torch.testing.assert_close(net.backbone.state_dict()[k], v)
    with pytest.raises(FileNotFoundError, match="never downloaded"):
        load_backbone_weights(src, tmp_path / "missing.pt")
    torch.save(ResNetBackbone(18, widths=(8, 8, 8, 8), blocks=(1, 1, 1, 1), norm="group").state_dict(),
               tmp_path / "other.pt")
    with pytest.raises(ValueError, match="shape mismatch"):
        load_backbone_weights(src, tmp_path / "other.pt")


class TestExceptions:
    def setup_method(self):
        self.net = MapVRNet(ModelConfig.tiny(**SMALL))

    def test_config_values(self):
        with pytest.raises(ValueError, match="input"):
            ModelConfig.tiny(input="radar")
        with pytest.raises(ValueError, match="embed_dims"):
            ModelConfig.tiny(embed_dims=30, num_heads=4)
        with pytest.raises(ValueError, match="unknown field"):
            ModelConfig.from_dict({"embed_dim": 3})
        with pytest.raises(ValueError, match="num_points"):
            ModelConfig.tiny(num_points=1)

    def test_inputs(self):
        with pytest.raises(TypeError, match="inputs"):
            self.net(torch.rand(1, 3, 32, 16))
        with pytest.raises(ValueError, match="'bev'"):
            self.net({"images": torch.rand(1, 6, 3, 32, 16)})
        with pytest.raises(ValueError, match=r"\(B, 3, Hr, Wr\)"):
            self.net({"bev": torch.rand(1, 4, 32, 16)})
        with pytest.raises(TypeError, match="float"):
            self.net({"bev": torch.zeros(1, 3, 32, 16, dtype=torch.uint8)})
        bad = torch.rand(1, 3, 32, 16)
        bad[0, 0, 0, 0] = float("nan")
        with pytest.raises(ValueError, match="finite"):
            self.net({"bev": bad})

    def test_camera_inputs(self):
        try:
            net = MapVRNet(ModelConfig.tiny(input="camera", **SMALL))
        except ImportError as e:
            pytest.skip(str(e))
        inputs = camera_inputs()
        with pytest.raises(ValueError, match="missing"):
            net({"images": inputs["images"]})
        bad = dict(inputs, intrinsics=inputs["intrinsics"][:, :3])
        with pytest.raises(ValueError, match="intrinsics"):
            net(bad)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["maptr", "mapvr"])
def test_overfit_one_batch(name):
    """Model + matcher + criterion learn: on one fixed batch the loss falls and the matched
    predictions approach their ground truths."""
    torch.manual_seed(0)
    N = 8
    cfg = ModelConfig.tiny(num_queries=8, num_points=N, embed_dims=32, num_heads=4, ffn_dims=64, bev_size=(16, 8),
                           bev_stem_channels=16)
    net = MapVRNet(cfg)
    t = torch.linspace(0, 1, N)[:, None]
    div = torch.tensor([0.3, 0.1]) * (1 - t) + torch.tensor([0.35, 0.9]) * t
    bnd = torch.tensor([0.9, 0.05]) * (1 - t) + torch.tensor([0.85, 0.95]) * t
    ang = torch.linspace(0, 2 * math.pi, N)[:, None]
    ped = torch.cat([0.6 + 0.1 * ang.cos(), 0.5 + 0.05 * ang.sin()], 1)
    pts = torch.stack([div, ped, bnd])
    ring = [torch.cat([torch.roll(ped[:-1], -s, 0), torch.roll(ped[:-1], -s, 0)[:1]]) for s in range(N - 1)]
    perms = torch.zeros(3, N - 1, N, 2)
    mask = torch.zeros(3, N - 1, dtype=torch.bool)
    perms[0, :2] = torch.stack([div, div.flip(0)])
    perms[2, :2] = torch.stack([bnd, bnd.flip(0)])
    perms[1] = torch.stack(ring)
    mask[0, :2] = mask[2, :2] = True
    mask[1] = True
    tgt = {"labels": [torch.tensor([0, 1, 2])], "points": [pts], "perms": [perms], "perm_mask": [mask],
           "dense": [pts], "dense_lengths": [torch.full((3,), N)]}
    x = {"bev": torch.rand(1, 3, 32, 16)}
    crit = SetCriterion(get_recipe(name, loss_render_size=(64, 32), match_render_size=(32, 16)))
    opt = torch.optim.AdamW(net.parameters(), lr=2e-3)
    losses = []
    for _ in range(100):
        loss, _ = crit(net(x), tgt)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    # mapvr's dice of two identical soft masks is not 0 (about 0.4 here): a higher floor
    assert losses[-1] < (0.4 if name == "maptr" else 0.6) * losses[0]
    pred_idx, gt_idx, perm_idx = crit.last_indices[0]
    final = net(x)["points"][-1][0, pred_idx].detach()
    err = (final - perms[gt_idx, perm_idx]).abs().mean()
    assert float(err) < (0.02 if name == "maptr" else 0.08)  # mapvr: L1 weight 1 instead of 5, slower


def test_maptr_tiny_preset_as_public_configs():
    from geomap.model.decoder import MapDecoder

    c = ModelConfig.maptr_tiny()
    assert (c.dropout, c.reg_init) == (0.0, "default") and ModelConfig.tiny().reg_init == "zero"
    torch.manual_seed(0)
    zero = MapDecoder(32, num_queries=3, num_points=4, num_layers=2, num_heads=4, ffn_dims=64)
    default = MapDecoder(32, num_queries=3, num_points=4, num_layers=2, num_heads=4, ffn_dims=64, reg_init="default")
    for a, b in zip(zero.reg_branches, default.reg_branches):
        assert float(a[-1].weight.detach().abs().max()) == 0.0 and float(a[-1].bias.detach().abs().max()) == 0.0
        # PyTorch's Linear init: U(-1/sqrt(fan_in), 1/sqrt(fan_in)), not zero
        w = b[-1].weight.detach()
        bound = 1.0 / math.sqrt(w.shape[1])
        assert 0.5 * bound < float(w.abs().max()) <= bound
    with pytest.raises(ValueError, match="reg_init: expected 'zero' or 'default'"):
        ModelConfig.tiny(reg_init="ones")
