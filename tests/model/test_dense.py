"""MapTRv2's dense camera supervision: PV segmentation and depth heads and losses."""
import math

import pytest
import torch

from geomap.model import MapVRNet, ModelConfig, SetCriterion, get_recipe
from geomap.model.dense import depth_bin_index, depth_loss, num_depth_bins, pv_seg_loss

BINS = (1.0, 35.0, 0.5)


def _cam_cfg(**kw):
    base = dict(input="camera", num_queries=4, num_points=4, embed_dims=32, ffn_dims=32, bev_size=(8, 4),
                bev_encoder_blocks=1, backbone={"widths": (8, 8, 16, 16)})
    base.update(kw)
    return ModelConfig.tiny(**base)


def _inputs(B=2, C=2, h=32, w=48, seed=0):
    from geomap.bev import CameraRig

    g = torch.Generator().manual_seed(seed)
    rig = CameraRig.nuscenes((h, w))
    return {"images": torch.rand(B, C, 3, h, w, generator=g), "intrinsics": rig.intrinsics[:C].float().expand(B, C, 3, 3),
            "cam_to_ego": rig.cam_to_ego[:C].float().expand(B, C, 4, 4)}


def test_pv_seg_loss_against_a_hand_computation():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 2, 3, 4, 5, generator=g, dtype=torch.float64)
    t = torch.rand(3, 2, 3, 4, 5, generator=g) > 0.7
    valid = torch.tensor([True, False, True])
    for pw in (1.0, 4.0):
        total, n = 0.0, 0
        for b in (0, 2):
            for xi, ti in zip(x[b].flatten().tolist(), t[b].flatten().tolist()):
                p = 1 / (1 + math.exp(-xi))
                total += -(pw * math.log(p) if ti else math.log(1 - p))
                n += 1
        assert abs(float(pv_seg_loss(x, t, valid, pw)) - total / n) < 1e-12
    z = pv_seg_loss(x.requires_grad_(), t, torch.zeros(3, dtype=torch.bool))
    assert float(z.detach()) == 0.0 and z.requires_grad


@pytest.mark.parametrize("mode", ["bevdepth", "maptrv2"])
def test_depth_loss_against_a_slow_loop(mode):
    g = torch.Generator().manual_seed(1)
    D = 6
    x = torch.randn(2, 3, D, 2, 3, generator=g, dtype=torch.float64)
    index = torch.randint(-1, D, (2, 3, 2, 3), generator=g)
    total, n = 0.0, 0
    for b in range(2):
        for c in range(3):
            for i in range(2):
                for j in range(3):
                    k = int(index[b, c, i, j])
                    if k < 0:
                        continue
                    e = [math.exp(float(v)) for v in x[b, c, :, i, j]]
                    p = [v / sum(e) for v in e]
                    n += 1
                    if mode == "bevdepth":  # BCE of every bin against the one-hot target
                        total += -sum(math.log(p[d]) if d == k else math.log(1 - p[d]) for d in range(D))
                    else:  # MapTRv2: the target bin's entry only
                        total += -math.log(p[k])
    assert n > 5 and abs(float(depth_loss(x, index, mode)) - total / n) < 1e-10
    assert float(depth_loss(x, torch.full_like(index, -1), mode)) == 0.0


def test_depth_loss_gradcheck():
    g = torch.Generator().manual_seed(2)
    x = torch.randn(1, 2, 4, 2, 2, generator=g, dtype=torch.float64, requires_grad=True)
    index = torch.tensor([[[[0, 3], [-1, 1]], [[2, -1], [0, 0]]]])
    for mode in ("bevdepth", "maptrv2"):
        assert torch.autograd.gradcheck(lambda v: depth_loss(v, index, mode), (x,))


def test_heads_shapes_and_default_outputs_unchanged():
    torch.manual_seed(0)
    base = MapVRNet(_cam_cfg())
    torch.manual_seed(0)
    aux = MapVRNet(_cam_cfg(aux_pv=True, aux_depth=True))
    x = _inputs()
    a, b = base(x), aux(x)
    assert "pv_seg" not in a and "depth_logits" not in a
    assert b["pv_seg"].shape == (2, 2, 3, 2, 3) and b["depth_logits"].shape == (2, 2, num_depth_bins(BINS), 2, 3)
    # the heads are built last: every other weight and output is the default model's, bit for bit
    sd = aux.state_dict()
    assert all(torch.equal(v, sd[k]) for k, v in base.state_dict().items())
    assert all(torch.equal(u, v) for u, v in zip(a["points"], b["points"]))
    assert abs(float(b["pv_seg"].detach().sigmoid().mean()) - 0.01) < 0.005  # the bias prior


def test_gradient_of_each_dense_loss_reaches_the_backbone():
    net = MapVRNet(_cam_cfg(aux_pv=True, aux_depth=True))
    out = net(_inputs())
    g = torch.Generator().manual_seed(3)
    targets = {"pv_seg": torch.rand(out["pv_seg"].shape, generator=g) > 0.8,
               "depth": torch.rand(2, 2, 2, 3, generator=g) * 30 + 2, "dense_valid": torch.tensor([True, True])}
    for weight in ("pv_seg_weight", "depth_weight"):
        crit = SetCriterion(get_recipe("maptr", **{weight: 1.0}), depth_bins=BINS)
        net.zero_grad()
        loss, terms = crit(net(_inputs()), targets, dense_only=True)
        loss.backward()
        assert list(terms) == [weight.replace("_weight", "")]
        assert float(net.backbone.conv1.weight.grad.abs().sum()) > 0
        assert all(p.grad is None for p in net.decoder.parameters())


def test_criterion_terms_are_the_weighted_losses_and_masked_samples_drop_out():
    net = MapVRNet(_cam_cfg(aux_pv=True, aux_depth=True))
    with torch.no_grad():
        out = net(_inputs())
    g = torch.Generator().manual_seed(4)
    depth = torch.rand(2, 2, 2, 3, generator=g) * 40
    tgt = {"labels": [torch.tensor([0]), torch.tensor([2])], "points": [torch.rand(1, 4, 2, generator=g)] * 2,
           "pv_seg": torch.rand(out["pv_seg"].shape, generator=g) > 0.8, "depth": depth,
           "dense_valid": torch.tensor([True, False])}
    tgt["perms"] = [p[:, None] for p in tgt["points"]]
    tgt["perm_mask"] = [torch.ones(1, 1, dtype=torch.bool)] * 2
    recipe = get_recipe("maptr", pv_seg_weight=2.0, depth_weight=3.0)
    loss, terms = SetCriterion(recipe, depth_bins=BINS)(out, tgt)
    base_loss, base_terms = SetCriterion(get_recipe("maptr"))(out, tgt)
    pv = pv_seg_loss(out["pv_seg"][:1], tgt["pv_seg"][:1])
    index = depth_bin_index(depth, BINS)
    index[1] = -1
    assert abs(terms["pv_seg"] - 2.0 * float(pv)) < 1e-6
    assert abs(terms["depth"] - 3.0 * float(depth_loss(out["depth_logits"], index))) < 1e-6
    assert abs(float(loss) - float(base_loss) - terms["pv_seg"] - terms["depth"]) < 1e-4
    assert {k: v for k, v in terms.items() if k in base_terms} == base_terms


def test_bad_configs_are_refused():
    from geomap.engine.config import TrainConfig

    with pytest.raises(ValueError, match="aux_pv: the dense camera heads"):
        ModelConfig.tiny(aux_pv=True)  # input "bev"
    with pytest.raises(ValueError, match="aux_depth"):
        ModelConfig.tiny(input="lidar", aux_depth=True)
    with pytest.raises(ValueError, match="depth_bins"):
        _cam_cfg(depth_bins=(5.0, 1.0, 0.5))
    with pytest.raises(ValueError, match=r"recipe.pv_seg_weight: 2.0 > 0 needs the head it trains \(model.aux_pv"):
        TrainConfig.from_dict({"data": {"input": "camera"}, "recipe": {"pv_seg_weight": 2.0}})
    with pytest.raises(ValueError, match="recipe.depth_weight"):
        TrainConfig.from_dict({"data": {"input": "camera"}, "recipe": {"depth_weight": 3.0}})
    with pytest.raises(ValueError, match="model.aux_pv"):
        TrainConfig.from_dict({"data": {"input": "raster"}, "model": {"aux_pv": True}})
    with pytest.raises(ValueError, match="outputs\\['pv_seg'\\]"):
        SetCriterion(get_recipe("maptr", pv_seg_weight=1.0))({"logits": [torch.zeros(1, 2, 3)]}, {}, dense_only=True)
    with pytest.raises(ValueError, match="no dense term"):
        SetCriterion(get_recipe("maptr"))({}, {}, dense_only=True)
    cfg = TrainConfig.from_dict({"data": {"input": "camera"}, "model": {"aux_pv": True, "depth_bins": [1, 60, 1]}},
                                ["recipe.pv_seg_weight=2"])
    assert cfg.model_config().aux_pv and cfg.model_config().depth_bins == (1.0, 60.0, 1.0)
    assert cfg.make_recipe().pv_seg_weight == 2.0 and cfg.make_recipe().pv_seg_pos_weight == 1.0
