"""MapTRv2's training aids: the one-to-many query group (targets, masks, isolation, absence at
inference, gradients), the decoupled self-attention against a slow reference, the auxiliary BEV
segmentation on the camera and LiDAR BEV features, and their config keys."""
from __future__ import annotations

import math

import pytest
import torch

from geomap.classes import DEFAULT_CLASSES
from geomap.model import MapVRNet, ModelConfig, SetCriterion, get_recipe
from geomap.model.losses import repeat_targets
from geomap.model.config import One2ManyConfig
from geomap.model.decoder import DecoderLayer, group_attention_mask

from .test_losses import line, make_targets, square

SMALL = dict(num_queries=3, num_points=4, embed_dims=8, num_heads=2, ffn_dims=16, bev_size=(8, 4),
             bev_stem_channels=4, num_decoder_layers=2)
O2M = {"enabled": True, "k": 2, "queries": 5}


# -- the one-to-many targets --------------------------------------------------------------------
def test_repeat_targets_by_hand():
    """Two samples (2 and 0 ground truths), k = 3: every per-sample tensor tiled along its rows
    (g0, g1, g0, g1, g0, g1, as MapTRv2's ``instance_list * k``), the rest untouched."""
    g0, g1 = line(0.1, 0.1, 0.9, 0.1, n=4), line(0.2, 0.3, 0.2, 0.9, n=4)
    tgt = make_targets([[(0, g0), (2, g1)], []], num_points=4)
    tgt["token"] = ["a", "b"]
    rep = repeat_targets(tgt, 3)
    assert rep["labels"][0].tolist() == [0, 2, 0, 2, 0, 2]
    assert rep["labels"][1].tolist() == []
    for i, g in enumerate([g0, g1, g0, g1, g0, g1]):
        assert torch.equal(rep["points"][0][i], g)
        assert torch.equal(rep["perms"][0][i, 0], g) and torch.equal(rep["perms"][0][i, 1], g.flip(0))
        assert rep["perm_mask"][0][i].tolist() == [True, True]
        assert torch.equal(rep["dense"][0][i], g) and int(rep["dense_lengths"][0][i]) == 4
    assert rep["points"][1].shape == (0, 4, 2) and rep["perms"][1].shape[0] == 0
    assert rep["token"] == ["a", "b"]
    assert tgt["labels"][0].tolist() == [0, 2]  # the input is not modified
    assert torch.equal(repeat_targets(tgt, 1)["points"][0], tgt["points"][0])
    with pytest.raises(ValueError, match="k"):
        repeat_targets(tgt, 0)
    with pytest.raises(TypeError, match="targets"):
        repeat_targets([1], 2)


def test_one2many_matching_by_hand():
    """Two ground truths, k = 2, four extra queries predicting exactly g1, g0, g0, g1: each
    query is matched to a copy of the ground truth it predicts, every ground truth twice; the
    L1 and direction terms are 0 and the focal term is the independent sum."""
    g0, g1 = line(0.1, 0.1, 0.9, 0.1, n=4), line(0.2, 0.3, 0.2, 0.9, n=4)
    tgt = make_targets([[(0, g0), (2, g1)]], num_points=4)
    preds = torch.stack([g1, g0, g0.flip(0), g1])[None]                   # (1, 4, 4, 2)
    logits = torch.full((1, 4, 3), -4.0, dtype=torch.float64)
    logits[0, [0, 3], 2] = 4.0
    logits[0, [1, 2], 0] = 4.0
    one2one = {"logits": [torch.zeros(1, 2, 3, dtype=torch.float64)], "points": [torch.rand(1, 2, 4, 2, dtype=torch.float64)]}
    crit = SetCriterion(get_recipe("maptr"), one2many=One2ManyConfig(enabled=True, k=2, queries=4, weight=0.5))
    loss, terms = crit(dict(one2one, one2many={"logits": [logits], "points": [preds]}), tgt)
    pred_idx, gt_idx, _ = crit.one2many_criterion.last_indices[0]
    got = dict(zip(pred_idx.tolist(), gt_idx.tolist()))
    assert sorted(got) == [0, 1, 2, 3]
    assert [got[q] % 2 for q in range(4)] == [1, 0, 0, 1]                 # the copy of the right element
    assert sorted(got.values()) == [0, 1, 2, 3]                           # each of the 4 rows once
    assert terms["one2many_l1"] == pytest.approx(0.0, abs=1e-12)
    assert terms["one2many_dir"] == pytest.approx(0.0, abs=1e-9)
    target = torch.zeros(1, 4, 3, dtype=torch.float64)
    target[0, [0, 3], 2] = 1.0
    target[0, [1, 2], 0] = 1.0
    p = logits.sigmoid()
    ce = -(target * p.log() + (1 - target) * (1 - p).log())
    pt = p * target + (1 - p) * (1 - target)
    focal = (ce * (0.25 * target + 0.75 * (1 - target)) * (1 - pt) ** 2).sum() / 4  # / (k G) = 4
    assert terms["one2many_focal"] == pytest.approx(0.5 * 2.0 * float(focal), rel=1e-9)
    base_loss, base_terms = SetCriterion(get_recipe("maptr"))(one2one, tgt)
    assert float(loss) == pytest.approx(float(base_loss) + sum(v for k, v in terms.items() if k.startswith("one2many")))
    assert float(loss) == pytest.approx(sum(terms.values()))
    with pytest.raises(ValueError, match="one2many"):  # a group without a criterion config is an error
        SetCriterion(get_recipe("maptr"))(dict(one2one, one2many={"logits": [logits], "points": [preds]}), tgt)


@pytest.mark.parametrize("render", [False, True])
def test_one2many_render_option(render):
    """mapvr's extra group keeps its rendered dice only with ``render``; the BEV segmentation
    is never repeated on it; the other weights are the recipe's."""
    recipe = get_recipe("mapvr").replace(seg_weight=1.0)
    crit = SetCriterion(recipe, one2many=One2ManyConfig(enabled=True, render=render))
    sub = crit.one2many_criterion.recipe
    assert sub.seg_weight == 0.0
    assert (sub.dice_weight, sub.match_dice_weight) == ((15.0, 10.0) if render else (0.0, 0.0))
    assert (sub.l1_weight, sub.cls_weight, sub.dir_mode) == (1.0, 2.0, "self_half")
    assert SetCriterion(recipe, one2many=One2ManyConfig()).one2many_criterion is None  # disabled
    with pytest.raises(TypeError, match="one2many"):
        SetCriterion(recipe, one2many={"enabled": True})


# -- the attention mask and the isolation of the groups -----------------------------------------
def test_group_attention_mask_by_hand():
    m = group_attention_mask(2, 3)
    expect = [[0, 0, 1, 1, 1],
              [0, 0, 1, 1, 1],
              [1, 1, 0, 0, 0],
              [1, 1, 0, 0, 0],
              [1, 1, 0, 0, 0]]
    assert m.dtype == torch.bool and m.int().tolist() == expect
    assert not group_attention_mask(3, 0).any() and group_attention_mask(3, 0).shape == (3, 3)
    with pytest.raises(ValueError, match="num_one2many"):
        group_attention_mask(2, -1)


@pytest.mark.parametrize("self_attn", ["decoupled", "full"])
def test_extra_group_is_isolated_and_dropped_at_inference(self_attn):
    """The one-to-one outputs are the same with and without the extra group (float64, equal to
    1e-12), and the same as those of a network built without the group from the same weights;
    changing the extra group's queries changes nothing of the one-to-one outputs; at inference
    (``eval()``) only the one-to-one queries are returned."""
    torch.manual_seed(0)
    net = MapVRNet(ModelConfig.tiny(self_attn=self_attn, one2many=O2M, **SMALL)).double()
    plain = MapVRNet(ModelConfig.tiny(self_attn=self_attn, **SMALL)).double()
    state = {k: v for k, v in net.state_dict().items() if "one2many" not in k}
    plain.load_state_dict(state)
    x = {"bev": torch.rand(2, 3, 16, 8, dtype=torch.float64)}
    net.train()
    out = net(x)
    assert [t.shape for t in out["one2many"]["points"]] == [(2, 5, 4, 2)] * 2
    assert [t.shape for t in out["points"]] == [(2, 3, 4, 2)] * 2
    with torch.no_grad():
        net.decoder.instance_embedding_one2many.weight.mul_(-3.0).add_(1.0)
    moved = net(x)
    assert float((moved["one2many"]["points"][-1] - out["one2many"]["points"][-1]).detach().abs().max()) > 1e-6
    net.eval()
    inf = net(x)
    assert sorted(inf) == ["logits", "points"]
    ref = plain.eval()(x)
    for key in ("logits", "points"):
        for a, b, c, d in zip(out[key], moved[key], inf[key], ref[key]):
            assert a.shape[1] == 3 and c.shape[1] == 3
            torch.testing.assert_close(a, b, rtol=0, atol=1e-12)
            torch.testing.assert_close(a, c, rtol=0, atol=1e-12)
            torch.testing.assert_close(c, d, rtol=0, atol=0)   # the same computation: bit for bit


def test_gradient_reaches_the_extra_queries_and_not_across_groups():
    """The one-to-many loss reaches the extra group's instance queries; it does not reach the
    one-to-one instance queries (the mask blocks it), while the one-to-one loss does."""
    torch.manual_seed(1)
    net = MapVRNet(ModelConfig.tiny(one2many=O2M, **SMALL)).double().train()
    tgt = make_targets([[(0, line(0.1, 0.1, 0.9, 0.2, n=4)), (1, square(0.5, 0.5, 0.2, n=4))]], num_points=4)
    crit = SetCriterion(get_recipe("maptr"), one2many=net.cfg.one2many)
    out = net({"bev": torch.rand(1, 3, 16, 8, dtype=torch.float64)})
    loss, terms = crit(out, tgt)
    assert {"one2many_focal", "one2many_l1", "one2many_dir"} <= set(terms)
    o2m = sum(crit.one2many_criterion(out["one2many"], repeat_targets(tgt, 2))[0] for _ in [0])
    inst, extra = net.decoder.instance_embedding.weight, net.decoder.instance_embedding_one2many.weight
    g_inst, g_extra = torch.autograd.grad(o2m, [inst, extra], retain_graph=True)
    assert float(g_extra.abs().sum()) > 0
    assert float(g_inst.abs().max()) == 0.0
    g_inst_all, g_extra_all = torch.autograd.grad(loss, [inst, extra])
    assert float(g_inst_all.abs().sum()) > 0 and float(g_extra_all.abs().sum()) > 0


# -- decoupled self-attention against a slow reference -----------------------------------------
def _mha_reference(attn, q_in, k_in, v_in, mask=None):
    """``nn.MultiheadAttention`` on one sequence ``(S, D)`` with explicit loops over heads,
    queries and keys (``mask[i][j]`` True: key ``j`` hidden from query ``i``)."""
    D, h = attn.embed_dim, attn.num_heads
    dh = D // h
    W, b = attn.in_proj_weight, attn.in_proj_bias
    q = q_in @ W[:D].T + b[:D]
    k = k_in @ W[D:2 * D].T + b[D:2 * D]
    v = v_in @ W[2 * D:].T + b[2 * D:]
    S = q.shape[0]
    out = torch.zeros_like(q)
    for head in range(h):
        sl = slice(head * dh, (head + 1) * dh)
        for i in range(S):
            scores = [float((q[i, sl] * k[j, sl]).sum().detach()) / math.sqrt(dh)
                      if mask is None or not mask[i][j] else -math.inf for j in range(S)]
            top = max(scores)
            w = [math.exp(s - top) for s in scores]
            total = sum(w)
            out[i, sl] = sum(w[j] / total * v[j, sl] for j in range(S))
    return out @ attn.out_proj.weight.T + attn.out_proj.bias


def _layer_norm(x, norm):
    mean = x.mean(-1, keepdim=True)
    var = ((x - mean) ** 2).mean(-1, keepdim=True)
    return (x - mean) / torch.sqrt(var + norm.eps) * norm.weight + norm.bias


def test_decoupled_self_attention_vs_loops():
    """MapTRv2's decoupled self-attention, as its decoder: first across the instances for each
    point index (masked between the groups), then within each instance; each with residual and
    LayerNorm. float64, loops over batch, point index and instance."""
    torch.manual_seed(2)
    B, Q, N, D = 2, 4, 3, 8
    layer = DecoderLayer(D, 2, 2, 16, self_attn="decoupled").double()
    for p in layer.parameters():
        torch.nn.init.normal_(p, std=0.5)
    x = torch.randn(B, Q * N, D, dtype=torch.float64)
    pos = torch.randn(B, Q * N, D, dtype=torch.float64)
    mask = group_attention_mask(1, 3)
    got = layer._self_attention(x, pos, Q, N, mask)
    xs, ps = x.view(B, Q, N, D), pos.view(B, Q, N, D)
    inter = torch.zeros_like(xs)
    for b in range(B):
        for n in range(N):  # across instances: the sequence xs[b, :, n]
            seq, sp = xs[b, :, n], ps[b, :, n]
            inter[b, :, n] = _layer_norm(seq + _mha_reference(layer.attn, seq + sp, seq + sp, seq, mask), layer.norm_attn)
    expect = torch.zeros_like(xs)
    for b in range(B):
        for q in range(Q):  # within an instance: the sequence inter[b, q]
            seq, sp = inter[b, q], ps[b, q]
            expect[b, q] = _layer_norm(seq + _mha_reference(layer.attn_pts, seq + sp, seq + sp, seq), layer.norm_pts)
    torch.testing.assert_close(got, expect.view(B, Q * N, D), rtol=1e-10, atol=1e-10)
    # full mode: one attention over all Q N point queries, the instance mask expanded to points
    full = DecoderLayer(D, 2, 2, 16, self_attn="full").double()
    full.attn.load_state_dict(layer.attn.state_dict())
    full.norm_attn.load_state_dict(layer.norm_attn.state_dict())
    point_mask = [[bool(mask[i // N, j // N]) for j in range(Q * N)] for i in range(Q * N)]
    expect_full = torch.stack([_layer_norm(x[b] + _mha_reference(full.attn, x[b] + pos[b], x[b] + pos[b], x[b],
                                                                 point_mask), full.norm_attn) for b in range(B)])
    torch.testing.assert_close(full._self_attention(x, pos, Q, N, mask), expect_full, rtol=1e-10, atol=1e-10)


# -- the auxiliary BEV segmentation on sensor BEV features --------------------------------------
@pytest.mark.parametrize("kind", ["lidar", "camera"])
def test_bev_segmentation_on_sensor_bev(kind):
    """The segmentation head reads the decoder's input BEV of the camera and LiDAR paths, and the
    seg loss trains the sensor encoder through it."""
    from geomap.model.pillars import pad_points

    from .test_network import camera_inputs

    torch.manual_seed(3)
    cfg = ModelConfig.tiny(input=kind, aux_seg=True, num_queries=3, num_points=4, embed_dims=16, num_heads=2,
                           ffn_dims=16, bev_size=(8, 4), pillar_size=(1.0, 1.0), pillar_channels=8, lidar_channels=8,
                           backbone={"widths": (8, 8, 16, 16)}, num_decoder_layers=1)
    net = MapVRNet(cfg)
    if kind == "lidar":
        pts = torch.rand(300, 5) * torch.tensor([30.0, 60.0, 2.0, 255.0, 0.0]) - torch.tensor([15.0, 30.0, 1.0, 0, 0])
        x = dict(zip(("points", "num_points"), pad_points([pts])))
    else:
        x = camera_inputs(B=1, h=32, w=48)
    out = net(x)
    assert out["bev_seg"].shape == (1, 3, 8, 4)
    torch.testing.assert_close(out["bev_seg"], net.seg_head(net.bev_features(x)))
    tgt = make_targets([[(0, line(0.1, 0.1, 0.9, 0.9, n=4).float())]], num_points=4)
    crit = SetCriterion(get_recipe("maptr").replace(seg_weight=1.0))
    _, terms = crit(out, tgt)
    assert terms["seg"] > 0
    crit.loss_seg(out, tgt).backward()
    first = net.lidar_encoder if kind == "lidar" else net.backbone
    assert sum(float(p.grad.abs().sum()) for p in first.parameters() if p.grad is not None) > 0


# -- config ------------------------------------------------------------------------------------
def test_config_keys():
    from geomap.engine.config import load_config

    cfg = load_config("configs/quick_cpu.yaml", ["model.one2many.enabled=true", "model.one2many.k=3",
                                                 "model.one2many.queries=90", "model.one2many.weight=0.5",
                                                 "model.one2many.render=true", "model.self_attn=full"])
    m = cfg.model_config()
    assert m.one2many == One2ManyConfig(enabled=True, k=3, queries=90, weight=0.5, render=True)
    assert m.self_attn == "full"
    assert ModelConfig.from_dict(m.to_dict()) == m
    assert load_config("configs/quick_cpu.yaml").model_config().one2many.enabled is False
    with pytest.raises(ValueError, match="one2many"):
        load_config("configs/quick_cpu.yaml", ["model.one2many.repeats=3"])
    with pytest.raises(ValueError, match="one2many.k"):
        ModelConfig.tiny(one2many={"enabled": True, "k": 0})
    with pytest.raises(ValueError, match="one2many.weight"):
        One2ManyConfig(weight=-1.0)
    with pytest.raises(TypeError, match="one2many.enabled"):
        One2ManyConfig(enabled=1)


@pytest.mark.parametrize("recipe", ["maptr", "mapvr"])
def test_training_steps_with_one2many(tmp_path, recipe):
    """Two training steps of the engine with the extra group: its terms are logged and finite,
    its queries are trained, and prediction returns the one-to-one queries only."""
    from geomap.engine.config import TrainConfig
    from geomap.engine.train import Trainer

    from ..engine.conftest import tiny_overrides

    over = tiny_overrides(tmp_path, recipe=recipe, steps=2) + ["model.one2many.enabled=true", "model.one2many.k=2",
                                                                "model.one2many.queries=6"]
    tr = Trainer(TrainConfig.from_dict({}, over), progress=False)
    before = tr.net.decoder.instance_embedding_one2many.weight.detach().clone()
    tr.fit(validate=False, curves=False)
    recs = [r for r in tr.history if r["kind"] == "train"]
    assert len(recs) == 2 and all(math.isfinite(r["loss"]) and math.isfinite(r["one2many_l1"]) for r in recs)
    assert ("one2many_dice" in recs[0]) and recs[0]["one2many_dice"] == 0.0   # render off: no dice on the group
    assert not torch.equal(before, tr.net.decoder.instance_embedding_one2many.weight)
    frame = tr.predict(tr.val_frames[:1])[0]
    # top-50 (query, class) pairs: at most 10 x 3 from the one-to-one queries (16 x 3 with the group)
    assert tr.cfg.eval.max_det == 50 and len(frame.to_toolkit()["dt"]) == 10 * 3
