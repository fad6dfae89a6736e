"""SetCriterion and its loss terms against hand-computed values and slow references."""
from __future__ import annotations

import math

import pytest
import torch

from geomap.classes import DEFAULT_CLASSES
from geomap.model import (SetCriterion, dice_loss, get_recipe, gt_direction_loss, self_direction_loss,
                          self_half_direction_loss, sigmoid_focal_loss)
from geomap.model.losses import _flat_indices
from geomap.render.canvas import Canvas
from geomap.render.reference import render_elements as dense_render


def make_targets(elements, num_points=None, perms=None):
    """elements: per sample a list of (label, (N, 2) normalized points); perms: line -> 2 orders."""
    tgt = {k: [] for k in ("labels", "points", "perms", "perm_mask", "dense", "dense_lengths")}
    for sample in elements:
        labels = torch.tensor([lab for lab, _ in sample], dtype=torch.long)
        pts = torch.stack([p for _, p in sample]) if sample else torch.zeros(0, num_points, 2, dtype=torch.float64)
        variants, masks = [], []
        for lab, p in sample:
            if DEFAULT_CLASSES.is_polygon(lab):
                ring = p[:-1]
                v = [torch.cat([torch.roll(ring, -s, 0), torch.roll(ring, -s, 0)[:1]]) for s in range(ring.shape[0])]
            else:
                v = [p, p.flip(0)]
            variants.append(v)
        K = max([len(v) for v in variants], default=1)
        P = torch.zeros(len(sample), K, pts.shape[1], 2, dtype=pts.dtype)
        M = torch.zeros(len(sample), K, dtype=torch.bool)
        for i, v in enumerate(variants):
            P[i, :len(v)] = torch.stack(v)
            M[i, :len(v)] = True
        tgt["labels"].append(labels)
        tgt["points"].append(pts)
        tgt["perms"].append(P)
        tgt["perm_mask"].append(M)
        tgt["dense"].append(pts.clone())
        tgt["dense_lengths"].append(torch.full((len(sample),), pts.shape[1], dtype=torch.long))
    return tgt


def line(x0, y0, x1, y1, n=6, dtype=torch.float64):
    t = torch.linspace(0, 1, n, dtype=dtype)[:, None]
    return torch.tensor([x0, y0], dtype=dtype) * (1 - t) + torch.tensor([x1, y1], dtype=dtype) * t


def square(cx, cy, r, n=6, dtype=torch.float64):
    """A closed ring (first point repeated last) of n points around (cx, cy)."""
    corners = torch.tensor([[cx - r, cy - r], [cx + r, cy - r], [cx + r, cy + r], [cx - r, cy + r]], dtype=dtype)
    # n - 1 distinct points along the square's outline, then the first again
    per = torch.linspace(0, 4, n, dtype=dtype)[:-1]
    pts = []
    for s in per:
        i = int(s) % 4
        f = s - int(s)
        pts.append(corners[i] * (1 - f) + corners[(i + 1) % 4] * f)
    pts.append(pts[0])
    return torch.stack(pts)


# ------------------------------------------------------------------------------------------
# elementary terms vs hand-computed values
# ------------------------------------------------------------------------------------------
class TestFocal:
    def test_hand_value(self):
        x = torch.tensor([0.3, -1.2, 2.0], dtype=torch.float64)
        t = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
        got = sigmoid_focal_loss(x, t, 0.25, 2.0)
        expected = []
        for xi, ti in zip(x.tolist(), t.tolist()):
            p = 1 / (1 + math.exp(-xi))
            if ti == 1:
                expected.append(-0.25 * (1 - p) ** 2 * math.log(p))
            else:
                expected.append(-0.75 * p ** 2 * math.log(1 - p))
        torch.testing.assert_close(got, torch.tensor(expected, dtype=torch.float64), rtol=1e-12, atol=1e-12)

    def test_no_nan_extreme_logits(self):
        x = torch.tensor([-1e4, 1e4, 80.0, -80.0], requires_grad=True)
        loss = sigmoid_focal_loss(x, torch.tensor([1.0, 0.0, 1.0, 0.0])).sum()
        loss.backward()
        assert torch.isfinite(loss) and torch.isfinite(x.grad).all()

    def test_exception(self):
        with pytest.raises(ValueError, match="targets"):
            sigmoid_focal_loss(torch.zeros(3), torch.zeros(2))


class TestDice:
    def test_hand_value(self):
        p = torch.tensor([[[0.5, 1.0], [0.0, 0.25]]], dtype=torch.float64)
        g = torch.tensor([[[1.0, 1.0], [0.0, 0.0]]], dtype=torch.float64)
        # sum(pg) = 1.5, sum p = 1.75, sum g = 2 -> 1 - 4 / 4.75
        torch.testing.assert_close(dice_loss(p, g), torch.tensor([1 - 4 / 4.75], dtype=torch.float64))

    def test_empty_masks_finite(self):
        assert dice_loss(torch.zeros(2, 3, 3), torch.zeros(2, 3, 3)).tolist() == [0.0, 0.0]

    def test_exception(self):
        with pytest.raises(ValueError, match="gt_masks"):
            dice_loss(torch.zeros(1, 2, 2), torch.zeros(1, 2, 3))


class TestDirection:
    def test_self_hand_value(self):
        # segments (3, 3) then (3, 0): cos = 9 / (sqrt(18) * 3) = 1 / sqrt(2); then (3, 0), (0, -2): cos 0
        p = torch.tensor([[[0.0, 0.0], [3.0, 3.0], [6.0, 3.0], [6.0, 1.0]]], dtype=torch.float64)
        torch.testing.assert_close(self_direction_loss(p), torch.tensor([(1 - 1 / math.sqrt(2)) + 1.0],
                                                                         dtype=torch.float64))

    def test_self_straight_is_zero_and_reversal_is_two(self):
        straight = line(0, 0, 5, 1, n=5)[None]
        assert float(self_direction_loss(straight)) == pytest.approx(0.0, abs=1e-9)
        zigzag = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]]], dtype=torch.float64)
        assert float(self_direction_loss(zigzag)) == pytest.approx(2.0)

    def test_gt_hand_value(self):
        p = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]], dtype=torch.float64)
        g = torch.tensor([[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]], dtype=torch.float64)
        # segment 0: (1,0) vs (1,1) -> 1 - 1/sqrt2; segment 1: (0,1) vs (1,1) -> 1 - 1/sqrt2
        torch.testing.assert_close(gt_direction_loss(p, g), torch.tensor([2 * (1 - 1 / math.sqrt(2))],
                                                                          dtype=torch.float64))

    def test_self_half_against_the_half_angle(self):
        # 1 - cos(theta / 2) with theta the turning angle from atan2, per pair of segments
        g = torch.Generator().manual_seed(0)
        p = torch.randn(5, 7, 2, generator=g, dtype=torch.float64)
        d = p[:, 1:] - p[:, :-1]
        ang = torch.atan2(d[..., 1], d[..., 0])
        theta = torch.remainder(ang[:, 1:] - ang[:, :-1] + math.pi, 2 * math.pi) - math.pi
        torch.testing.assert_close(self_half_direction_loss(p), (1 - torch.cos(theta / 2)).sum(-1))

    def test_self_half_pulls_at_a_reversal(self):
        # nearly reversed (179 deg): 1 - cos has almost no gradient there, the half-angle form does
        a = math.radians(179.0)
        p = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [1.0 + math.cos(a), math.sin(a)]]], dtype=torch.float64,
                         requires_grad=True)
        g_half, = torch.autograd.grad(self_half_direction_loss(p).sum(), p)
        g_cos, = torch.autograd.grad(self_direction_loss(p).sum(), p)
        assert float(g_half[0, 2].norm()) == pytest.approx(0.5, rel=1e-3)  # slope 1/2 per radian, radius 1
        assert float(g_cos[0, 2].norm()) < 0.02
        assert torch.autograd.gradcheck(self_half_direction_loss, (p.detach().requires_grad_(),))

    def test_zero_length_segments_no_nan(self):
        p = torch.zeros(1, 4, 2, requires_grad=True)
        loss = self_direction_loss(p).sum() + gt_direction_loss(p, torch.zeros(1, 4, 2)).sum() + \
            self_half_direction_loss(p).sum()
        loss.backward()
        assert torch.isfinite(loss) and torch.isfinite(p.grad).all()


# ------------------------------------------------------------------------------------------
# the criterion vs an independent loop implementation
# ------------------------------------------------------------------------------------------
def _scene(dtype=torch.float64, seed=0):
    """Two samples; predictions close to their ground truths so that the matching is known."""
    g = torch.Generator().manual_seed(seed)
    N = 6
    gts = [
        [(0, line(0.2, 0.1, 0.3, 0.8, N)), (1, square(0.6, 0.5, 0.12, N)), (2, line(0.9, 0.05, 0.85, 0.95, N))],
        [(2, line(0.1, 0.9, 0.7, 0.6, N))],
    ]
    Q = 4
    logits = torch.randn(2, Q, 3, generator=g, dtype=dtype)
    points = torch.rand(2, Q, N, 2, generator=g, dtype=dtype) * 0.2 + 0.4
    # sample 0: query 2 <- gt 0 (reversed order), query 0 <- gt 1 (cyclic shift 2), query 3 <- gt 2
    match0 = {2: (0, gts[0][0][1].flip(0)), 0: (1, torch.cat([gts[0][1][1][:-1].roll(-2, 0),
                                                             gts[0][1][1][:-1].roll(-2, 0)[:1]])),
              3: (2, gts[0][2][1])}
    match1 = {1: (0, gts[1][0][1])}
    for b, m in enumerate((match0, match1)):
        for q, (_, p) in m.items():
            points[b, q] = p + 0.004 * torch.randn(N, 2, generator=g, dtype=dtype)
            logits[b, q, gts[b][m[q][0]][0]] += 3.0
    return gts, logits, points, (match0, match1)


def _reference_loss(recipe, gts, logits_l, points_l, matches, size, canvas=Canvas()):
    """Loop implementation from the formulas (matching given); ``recipe.polygon_render == "line"``
    renders a polygon class as a divider (a line class) would be."""
    G = sum(len(s) for s in gts)
    span = torch.tensor([canvas.x_range[1] - canvas.x_range[0], canvas.y_range[1] - canvas.y_range[0]],
                        dtype=points_l[0].dtype)
    total = 0.0
    parts = {"focal": 0.0, "l1": 0.0, "dice": 0.0, "dir": 0.0}
    for logits, points in zip(logits_l, points_l):
        focal = l1 = dice = dirl = 0.0
        for b in range(logits.shape[0]):
            for q in range(logits.shape[1]):
                for c in range(logits.shape[2]):
                    t = 1.0 if (q in matches[b] and gts[b][matches[b][q][0]][0] == c) else 0.0
                    p = torch.sigmoid(logits[b, q, c])
                    focal = focal + (-0.25 * (1 - p) ** 2 * torch.log(p) if t else -0.75 * p ** 2 * torch.log(1 - p))
            for q, (gi, variant) in matches[b].items():
                lab, gt_pts = gts[b][gi]
                pred = points[b, q]
                w = recipe.l1_polygon_weight
                lw = 1.0 if w is None or not DEFAULT_CLASSES.is_polygon(lab) else w / recipe.l1_weight
                l1 = l1 + lw * (pred - variant).abs().sum()
                if recipe.dice_weight:
                    H, W = size
                    sc = torch.tensor([W, H], dtype=pred.dtype)
                    rl = 0 if recipe.polygon_render == "line" and DEFAULT_CLASSES.is_polygon(lab) else lab
                    pm = dense_render((pred * sc)[None], torch.tensor([rl]), size)[0]
                    gm = dense_render((gt_pts * sc)[None], torch.tensor([rl]), size)[0]
                    dice = dice + 1 - (2 * (pm * gm).sum() + 1) / (pm.sum() + gm.sum() + 1)
                pm_m, gt_m = pred * span, variant * span
                dp = pm_m[1:] - pm_m[:-1]
                if recipe.dir_mode == "self":  # the paper's MapVR
                    for i in range(dp.shape[0] - 1):
                        dirl = dirl + 1 - torch.nn.functional.cosine_similarity(dp[i], dp[i + 1], dim=0, eps=0)
                elif recipe.dir_mode == "self_half":  # 1 - cos(theta / 2) = 1 - sqrt((1 + cos) / 2)
                    for i in range(dp.shape[0] - 1):
                        c = torch.nn.functional.cosine_similarity(dp[i], dp[i + 1], dim=0, eps=0)
                        dirl = dirl + 1 - torch.sqrt((1 + c) / 2)
                else:
                    dg = gt_m[1:] - gt_m[:-1]
                    for i in range(dp.shape[0]):
                        dirl = dirl + 1 - torch.nn.functional.cosine_similarity(dp[i], dg[i], dim=0, eps=0)
        layer = {"focal": recipe.cls_weight * focal / G, "l1": recipe.l1_weight * l1 / G,
                 "dice": recipe.dice_weight * dice / G, "dir": recipe.dir_weight * dirl / G}
        for k, v in layer.items():
            parts[k] += float(v)
            total = total + v
    return total, parts


@pytest.mark.parametrize("name,polygon_render,extra", [
    ("maptr", "polygon", {}), ("mapvr", "polygon", {}), ("mapvr", "line", {}),
    ("mapvr", "polygon", {"l1_weight": 5.0, "l1_polygon_weight": 0.5, "dir_mode": "self", "dir_weight": 0.3}),
])
def test_criterion_matches_reference(name, polygon_render, extra):
    recipe = get_recipe(name, loss_render_size=(40, 20), match_render_size=(20, 10), polygon_render=polygon_render,
                        **extra)
    gts, logits, points, matches = _scene()
    targets = make_targets(gts)
    logits2, points2 = logits.clone(), points.clone()
    logits2[:, :, 0] -= 0.3  # a second "layer"
    crit = SetCriterion(recipe, renderer=dense_render)
    out = {"logits": [logits2, logits], "points": [points2, points]}
    loss, terms = crit(out, targets)
    ref, ref_parts = _reference_loss(recipe, gts, [logits2, logits], [points2, points], matches, (40, 20))
    torch.testing.assert_close(loss, ref, rtol=1e-9, atol=1e-9)
    for k in terms:
        assert terms[k] == pytest.approx(ref_parts[k], rel=1e-9, abs=1e-12), k
    assert sum(terms.values()) == pytest.approx(float(loss), rel=1e-12)
    # the matching found the intended pairs with the intended permutation variant
    pred_idx, gt_idx, perm_idx = crit.last_indices[0]
    assert dict(zip(pred_idx.tolist(), gt_idx.tolist())) == {2: 0, 0: 1, 3: 2}
    assert dict(zip(pred_idx.tolist(), perm_idx.tolist())) == {2: 1, 0: 2, 3: 0}


def test_criterion_with_real_renderer_agrees_with_dense_reference(device):
    from geomap.render.soft import render_elements

    recipe = get_recipe("mapvr", loss_render_size=(48, 24), match_render_size=(24, 12))
    gts, logits, points, _ = _scene(seed=3)
    targets = make_targets(gts)
    loss_ref, terms_ref = SetCriterion(recipe, renderer=dense_render)({"logits": [logits], "points": [points]}, targets)
    on = {k: [t.to(device) for t in v] for k, v in targets.items()}
    out = {"logits": [logits.to(device)], "points": [points.to(device)]}
    loss_fast, terms_fast = SetCriterion(recipe, renderer=render_elements)(out, on)
    assert loss_fast.device.type == device.type
    torch.testing.assert_close(loss_fast.cpu(), loss_ref, rtol=1e-8, atol=1e-8)
    assert terms_fast["dice"] > 0


def test_dice_gradient_reaches_points():
    recipe = get_recipe("mapvr", loss_render_size=(40, 20), match_render_size=(20, 10)).replace(
        cls_weight=0.0, l1_weight=0.0, dir_weight=0.0)
    gts, logits, points, matches = _scene()
    targets = make_targets(gts)
    points = points.clone().requires_grad_(True)
    crit = SetCriterion(recipe, renderer=dense_render)
    loss, terms = crit({"logits": [logits], "points": [points]}, targets)
    assert terms["dice"] > 0 and terms["l1"] == 0
    loss.backward()
    grad = points.grad
    matched = [(0, q) for q in matches[0]] + [(1, q) for q in matches[1]]
    for b, q in matched:
        assert float(grad[b, q].abs().sum()) > 0
    # unmatched queries are not rendered: no gradient
    assert float(grad[0, 1].abs().sum()) == 0.0 and float(grad[1, 0].abs().sum()) == 0.0
    # finite differences on one coordinate of a matched ped_crossing point (query 0, sample 0)
    eps = 1e-6
    for n, xy in ((1, 0), (3, 1)):
        p_plus, p_minus = points.detach().clone(), points.detach().clone()
        p_plus[0, 0, n, xy] += eps
        p_minus[0, 0, n, xy] -= eps
        f = lambda p: float(crit({"logits": [logits], "points": [p]}, targets)[0])  # noqa: E731
        fd = (f(p_plus) - f(p_minus)) / (2 * eps)
        assert grad[0, 0, n, xy].item() == pytest.approx(fd, rel=1e-4, abs=1e-8)


def test_gt_render_dense_vs_fixed():
    """dense renders the original geometry, fixed the N resampled points."""
    recipe_dense = get_recipe("mapvr", loss_render_size=(40, 20), match_render_size=(20, 10), gt_render="dense")
    recipe_fixed = recipe_dense.replace(gt_render="fixed")
    gts, logits, points, _ = _scene()
    targets = make_targets(gts)
    # dense geometry of the divider: an L-shape, different from the fixed points (a straight line)
    dense0 = targets["dense"][0]
    dense0 = torch.cat([dense0, torch.zeros(3, 2, 2, dtype=dense0.dtype)], 1)  # pad M 6 -> 8
    dense0[0, :3] = torch.tensor([[0.2, 0.1], [0.6, 0.1], [0.6, 0.8]], dtype=dense0.dtype)
    lengths0 = targets["dense_lengths"][0].clone()
    lengths0[0] = 3
    targets["dense"][0], targets["dense_lengths"][0] = dense0, lengths0
    out = {"logits": [logits], "points": [points]}
    _, t_dense = SetCriterion(recipe_dense, renderer=dense_render)(out, targets)
    _, t_fixed = SetCriterion(recipe_fixed, renderer=dense_render)(out, targets)
    # the fixed-points criterion ignores `dense` entirely: same as without the keys
    no_dense = {k: v for k, v in targets.items() if k not in ("dense", "dense_lengths")}
    _, t_fixed2 = SetCriterion(recipe_fixed, renderer=dense_render)(out, no_dense)
    assert t_fixed["dice"] == pytest.approx(t_fixed2["dice"], rel=1e-12)
    assert t_dense["dice"] > t_fixed["dice"]  # the prediction follows the fixed points, not the L
    # the dense GT mask is the L-shape: compare with a direct rendering
    from geomap.model._targets import render_targets
    masks, offsets = render_targets(targets, (40, 20), recipe_dense, DEFAULT_CLASSES, dense_render,
                                    torch.float64, torch.device("cpu"))
    direct = dense_render(torch.tensor([[[4.0, 4.0], [12.0, 4.0], [12.0, 32.0]]], dtype=torch.float64),
                          torch.tensor([0]), (40, 20))
    torch.testing.assert_close(masks[0].view(40, 20), direct[0])
    assert offsets == [0, 3, 4]


def test_no_ground_truth_and_degenerate_predictions():
    recipe = get_recipe("mapvr", loss_render_size=(32, 16), match_render_size=(16, 8))
    crit = SetCriterion(recipe, renderer=dense_render)
    N = 5
    empty = make_targets([[], []], num_points=N)
    logits = torch.full((2, 3, 3), 30.0, dtype=torch.float64, requires_grad=True)
    points = torch.full((2, 3, N, 2), 0.5, dtype=torch.float64, requires_grad=True)  # all points equal
    loss, terms = crit({"logits": [logits], "points": [points]}, empty)
    loss.backward()
    assert torch.isfinite(loss) and terms["l1"] == 0 and terms["dice"] == 0 and terms["focal"] > 0
    assert torch.isfinite(logits.grad).all() and torch.isfinite(points.grad).all()
    # with ground truth and collapsed predictions: still finite
    gts = [[(0, line(0.1, 0.1, 0.9, 0.9, N))], [(1, square(0.5, 0.5, 0.1, N))]]
    loss, _ = crit({"logits": [logits], "points": [points]}, make_targets(gts))
    logits.grad = points.grad = None
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(points.grad).all()


def test_float32_matches_float64():
    recipe = get_recipe("mapvr", loss_render_size=(40, 20), match_render_size=(20, 10))
    gts, logits, points, _ = _scene()
    t64 = make_targets(gts)
    t32 = {k: [v.float() if v.dtype == torch.float64 else v for v in vs] for k, vs in t64.items()}
    crit = SetCriterion(recipe, renderer=dense_render)
    l64, _ = crit({"logits": [logits], "points": [points]}, t64)
    l32, _ = crit({"logits": [logits.float()], "points": [points.float()]}, t32)
    assert float(l32) == pytest.approx(float(l64), rel=1e-4)


class TestExceptions:
    def setup_method(self):
        self.gts, self.logits, self.points, _ = _scene()
        self.targets = make_targets(self.gts)
        self.crit = SetCriterion(get_recipe("maptr"))

    def test_bad_recipe(self):
        with pytest.raises(TypeError, match="recipe"):
            SetCriterion("mapvr")

    def test_missing_key(self):
        t = dict(self.targets)
        del t["perms"]
        with pytest.raises(ValueError, match="perms"):
            self.crit({"logits": [self.logits], "points": [self.points]}, t)

    def test_wrong_batch(self):
        t = {k: v[:1] for k, v in self.targets.items()}
        with pytest.raises(ValueError, match="list of 2"):
            self.crit({"logits": [self.logits], "points": [self.points]}, t)

    def test_wrong_num_points(self):
        with pytest.raises(ValueError, match=r"targets\['points'\]\[0\]"):
            self.crit({"logits": [self.logits], "points": [self.points[:, :, :4]]}, self.targets)

    def test_wrong_num_classes(self):
        with pytest.raises(ValueError, match="3 classes"):
            self.crit({"logits": [self.logits[..., :2]], "points": [self.points]}, self.targets)

    def test_unknown_label(self):
        t = dict(self.targets)
        t["labels"] = [torch.tensor([0, 1, 7]), self.targets["labels"][1]]
        with pytest.raises(ValueError, match="labels"):
            self.crit({"logits": [self.logits], "points": [self.points]}, t)

    def test_bad_outputs(self):
        with pytest.raises(ValueError, match="outputs"):
            self.crit({"logits": [self.logits]}, self.targets)
        with pytest.raises(ValueError, match="points"):
            self.crit({"logits": [self.logits], "points": [self.points[0]]}, self.targets)

    def test_recipes(self):
        r = get_recipe("mapvr")
        assert (r.cls_weight, r.l1_weight, r.dice_weight, r.dir_weight, r.dir_mode) == (2.0, 1.0, 15.0, 0.05, "self_half")
        assert (r.match_cls_weight, r.match_l1_weight, r.match_dice_weight) == (2.0, 1.0, 10.0)
        m = get_recipe("maptr")
        assert (m.cls_weight, m.l1_weight, m.dice_weight, m.dir_weight, m.dir_mode) == (2.0, 5.0, 0.0, 0.005, "gt")
        assert (m.match_cls_weight, m.match_l1_weight, m.match_dice_weight) == (2.0, 5.0, 0.0)
        assert r.loss_render_size == (256, 128) and r.match_render_size == (128, 64)
        # the public code renders the 20 GT points, with its kernel's line backward
        assert (r.tau_line, r.tau_polygon, r.gt_render, r.line_grad) == (2.0, 4.0, "fixed", "public")
        assert m.line_grad == "exact" and m.gt_render == "dense"
        with pytest.raises(ValueError, match="name"):
            get_recipe("detr")
        with pytest.raises(ValueError, match="dice_weight"):
            get_recipe("mapvr", dice_weight=-1.0)
        with pytest.raises(ValueError, match="gt_render"):
            get_recipe("mapvr", gt_render="sparse")
        with pytest.raises(ValueError, match="l1_polygon_weight"):
            get_recipe("mapvr", l1_polygon_weight=-1.0)
        with pytest.raises(ValueError, match="needs l1_weight > 0"):
            get_recipe("mapvr", l1_weight=0.0, l1_polygon_weight=1.0)
        with pytest.raises(ValueError, match="dir_mode"):
            get_recipe("mapvr", dir_mode="half")
        assert get_recipe("mapvr", l1_polygon_weight=2).l1_polygon_weight == 2.0


def test_num_gts_reducer():
    """The normalizer can be replaced (DDP mean): the terms scale by G / reduced(G)."""
    recipe = get_recipe("maptr")
    gts, logits, points, _ = _scene()
    targets = make_targets(gts)
    out = {"logits": [logits], "points": [points]}
    loss, _ = SetCriterion(recipe)(out, targets)
    loss2, _ = SetCriterion(recipe, num_gts_reducer=lambda x: x * 2)(out, targets)
    assert float(loss2) == pytest.approx(float(loss) / 2, rel=1e-12)


def test_l1_and_normalization_by_hand():
    """Two ground truths, three queries: l1 = 5 * sum|P - G^k| / 2 with the matched variant."""
    recipe = get_recipe("maptr").replace(cls_weight=0.0, dir_weight=0.0)
    g0 = torch.tensor([[0.1, 0.1], [0.1, 0.3]], dtype=torch.float64)
    g1 = torch.tensor([[0.8, 0.8], [0.9, 0.8]], dtype=torch.float64)
    tgt = make_targets([[(0, g0), (2, g1)]])
    points = torch.tensor([[[[0.5, 0.5], [0.5, 0.5]],
                            [[0.1, 0.32], [0.12, 0.1]],      # g0 reversed: |0.02| + |0.02| = 0.04
                            [[0.8, 0.85], [0.9, 0.8]]]], dtype=torch.float64)  # g1: 0.05
    out = {"logits": [torch.zeros(1, 3, 3, dtype=torch.float64)], "points": [points]}
    loss, terms = SetCriterion(recipe)(out, tgt)
    assert terms["l1"] == pytest.approx(5.0 * (0.04 + 0.05) / 2, rel=1e-9)
    assert float(loss) == pytest.approx(terms["l1"], rel=1e-12)


def test_all_layers_at_once_equals_layer_by_layer():
    """The criterion matches every layer in one matcher call and renders every layer's matched
    predictions in one renderer call; that must equal running each layer on its own."""
    from geomap.render.soft import render_elements

    recipe = get_recipe("mapvr", loss_render_size=(48, 24), match_render_size=(24, 12))
    gts, logits, points, _ = _scene(seed=5)
    targets = make_targets(gts)
    g = torch.Generator().manual_seed(11)
    logits_l = [logits + 0.5 * torch.randn(logits.shape, generator=g, dtype=logits.dtype) for _ in range(3)]
    points_l = [(points + 0.05 * torch.randn(points.shape, generator=g, dtype=points.dtype)).requires_grad_(True)
                for _ in range(3)]
    crit = SetCriterion(recipe, renderer=render_elements)
    loss, terms = crit({"logits": logits_l, "points": points_l}, targets)
    grads = torch.autograd.grad(loss, points_l)
    ref_loss, ref_terms, ref_idx = 0.0, dict.fromkeys(terms, 0.0), None
    for lg, pt in zip(logits_l, points_l):
        loss_1, terms_1 = crit({"logits": [lg], "points": [pt]}, targets)
        ref_loss = ref_loss + loss_1
        ref_idx = crit.last_indices
        for k in terms_1:
            ref_terms[k] += terms_1[k]
    ref_grads = torch.autograd.grad(ref_loss, points_l)
    torch.testing.assert_close(loss, ref_loss, rtol=1e-12, atol=1e-12)
    for k in terms:
        assert terms[k] == pytest.approx(ref_terms[k], rel=1e-12, abs=1e-15)
    for a, b in zip(grads, ref_grads):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-14)
    crit({"logits": logits_l, "points": points_l}, targets)
    for (p, gi, k), (rp, rg, rk) in zip(crit.last_indices, ref_idx):
        assert p.tolist() == rp.tolist() and gi.tolist() == rg.tolist() and k.tolist() == rk.tolist()


@pytest.mark.parametrize("name", ["maptr", "mapvr"])
def test_get_loss_dispatch_sums_to_forward(name):
    """One method per term: the weighted get_loss of every layer and term adds up to forward."""
    recipe = get_recipe(name, loss_render_size=(40, 20), match_render_size=(20, 10))
    gts, logits, points, _ = _scene()
    targets = make_targets(gts)
    crit = SetCriterion(recipe, renderer=dense_render)
    out = {"logits": [logits, logits * 0.5], "points": [points, points.flip(2)]}
    loss, terms = crit(out, targets)
    batch = crit._prepare(out["logits"], out["points"], targets)
    per_layer = crit.matcher.match_layers(out["logits"], out["points"], targets)
    matched = [_flat_indices(ix, batch.offsets) for ix in per_layer]
    batch.dice = crit._matched_dice(out["points"], matched, batch)
    w = crit.weights()
    again = {t: sum(w[t] * float(crit.get_loss(t, i, lg, pt, matched[i], batch))
                    for i, (lg, pt) in enumerate(zip(out["logits"], out["points"])))
             for t in SetCriterion.TERMS}
    assert again == pytest.approx(terms, rel=1e-12)
    assert float(loss) == pytest.approx(sum(terms.values()), rel=1e-12)
    # the L1 term by hand: sum |P - G^k| over the final layer's matches / G
    b, q, g, k = matched[1]
    l1 = sum(float((out["points"][1][bi, qi] - targets["perms"][bi][gi - batch.offsets[bi], ki]).abs().sum())
             for bi, qi, gi, ki in zip(b.tolist(), q.tolist(), g.tolist(), k.tolist())) / batch.num_gts
    assert float(crit.loss_l1(1, None, out["points"][1], matched[1], batch)) == pytest.approx(l1, rel=1e-12)
    with pytest.raises(ValueError, match="term: expected one of"):
        crit.get_loss("giou", 0, logits, points, matched[0], batch)


# -- the auxiliary BEV segmentation (MapTRv2) ------------------------------------------------
def test_bev_seg_targets_by_hand():
    """A horizontal divider across row 1 and a crossing square, drawn at a 4 x 8 grid."""
    from geomap.model._targets import bev_seg_targets

    div = torch.tensor([[0.0625, 0.375], [0.5, 0.375], [0.5, 0.375], [0.9375, 0.375], [0.9375, 0.375]],
                       dtype=torch.float64)  # pixel centres (0.5, 1.5)..(7.5, 1.5); repeated points too
    ring = torch.tensor([[0.0625, 0.625], [0.3125, 0.625], [0.3125, 0.875], [0.0625, 0.875], [0.0625, 0.625]],
                        dtype=torch.float64)  # pixel centres cols 0..2, rows 2..3
    tgt = {"labels": [torch.tensor([0, 1]), torch.zeros(0, dtype=torch.long)],
           "points": [torch.stack([div, ring]), torch.zeros(0, 5, 2, dtype=torch.float64)]}
    m = bev_seg_targets(tgt, (4, 8), DEFAULT_CLASSES)
    assert m.shape == (2, 3, 4, 8) and m.dtype == torch.float32
    expect_div = torch.zeros(4, 8)
    expect_div[1] = 1.0
    expect_ped = torch.zeros(4, 8)
    expect_ped[2:4, 0:3] = 1.0
    assert torch.equal(m[0, 0], expect_div)
    assert torch.equal(m[0, 1], expect_ped)
    assert m[0, 2].sum() == 0 and m[1].sum() == 0


def test_seg_loss_is_weighted_bce_and_needs_the_head():
    from geomap.model._targets import bev_seg_targets

    recipe = get_recipe("maptr").replace(seg_weight=2.0, seg_pos_weight=3.0)
    g0 = line(0.1, 0.2, 0.9, 0.7)
    tgt = make_targets([[(2, g0)]])
    out = {"logits": [torch.zeros(1, 2, 3, dtype=torch.float64)], "points": [torch.rand(1, 2, 6, 2, dtype=torch.float64)]}
    seg = torch.randn(1, 3, 5, 6, dtype=torch.float64, requires_grad=True)
    loss, terms = SetCriterion(recipe)(dict(out, bev_seg=seg), tgt)
    y = bev_seg_targets(tgt, (5, 6), DEFAULT_CLASSES).double()
    x = seg.detach()
    bce = -(3.0 * y * torch.log(torch.sigmoid(x)) + (1 - y) * torch.log(1 - torch.sigmoid(x))).mean()
    assert y.sum() > 0
    assert terms["seg"] == pytest.approx(2.0 * float(bce), rel=1e-6)
    assert float(loss.detach()) == pytest.approx(sum(terms.values()), rel=1e-6)
    loss.backward()
    assert seg.grad is not None and torch.isfinite(seg.grad).all()
    base_loss, base_terms = SetCriterion(get_recipe("maptr"))(out, tgt)  # seg_weight 0: no term, no head needed
    assert "seg" not in base_terms
    with pytest.raises(ValueError, match="bev_seg"):
        SetCriterion(recipe)(out, tgt)


def test_network_aux_seg_head_shape():
    from geomap.model import MapVRNet, ModelConfig

    net = MapVRNet(ModelConfig.tiny(aux_seg=True, num_queries=4))
    out = net({"bev": torch.zeros(2, 3, 64, 32)})
    assert out["bev_seg"].shape == (2, 3) + net.cfg.bev_size
    assert "bev_seg" not in MapVRNet(ModelConfig.tiny(num_queries=4))({"bev": torch.zeros(1, 3, 64, 32)})
    with pytest.raises(TypeError, match="aux_seg"):
        ModelConfig.tiny(aux_seg=1)


def test_polygon_render_as_line_changes_only_the_polygon_dice():
    """Crossings rendered as their outlines (the paper's Table 6d): a different dice for the
    crossing, the same for the lines; a bad value is refused."""
    gts, logits, points, _ = _scene(seed=1)
    targets = make_targets(gts)
    out = {"logits": [logits], "points": [points]}
    size = dict(loss_render_size=(40, 20), match_render_size=(20, 10))
    crit_p = SetCriterion(get_recipe("mapvr", **size), renderer=dense_render)
    crit_l = SetCriterion(get_recipe("mapvr", polygon_render="line", **size), renderer=dense_render)
    crit_p(out, targets)
    crit_l(out, targets)
    assert [tuple(map(torch.Tensor.tolist, m)) for m in crit_p.last_indices] == \
        [tuple(map(torch.Tensor.tolist, m)) for m in crit_l.last_indices]
    batch_p = crit_p._prepare([logits], [points], targets)
    batch_l = crit_l._prepare([logits], [points], targets)
    flat = _flat_indices(crit_p.last_indices, batch_p.offsets)
    d_p = crit_p._matched_dice([points], [flat], batch_p)[0]
    d_l = crit_l._matched_dice([points], [flat], batch_l)[0]
    is_poly = torch.tensor([DEFAULT_CLASSES.is_polygon(int(c)) for c in batch_p.labels[flat[2]]])
    assert is_poly.any() and (~is_poly).any()
    torch.testing.assert_close(d_p[~is_poly], d_l[~is_poly])
    assert not torch.allclose(d_p[is_poly], d_l[is_poly])
    with pytest.raises(ValueError, match="polygon_render"):
        get_recipe("mapvr", polygon_render="outline")
