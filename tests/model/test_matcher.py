"""HungarianMatcher vs brute-force assignment; cost terms vs loop references."""
from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest
import torch

from geomap.classes import DEFAULT_CLASSES
from geomap.model import HungarianMatcher, dice_cost, focal_cost, get_recipe, points_cost
from geomap.render.reference import render_elements as dense_render


def random_case(seed, B=2, Q=5, n=(3, 2), N=4, K=3, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(B, Q, 3, generator=g, dtype=dtype) * 2
    points = torch.rand(B, Q, N, 2, generator=g, dtype=dtype)
    tgt = {k: [] for k in ("labels", "points", "perms", "perm_mask", "dense", "dense_lengths")}
    for b in range(B):
        labels = torch.randint(0, 3, (n[b],), generator=g)
        perms = torch.rand(n[b], K, N, 2, generator=g, dtype=dtype)
        mask = torch.rand(n[b], K, generator=g) > 0.4
        mask[:, 0] = True
        perms[~mask] = -7.0  # padding far away (never chosen when masked)
        tgt["labels"].append(labels)
        tgt["points"].append(perms[:, 0].clone())
        tgt["perms"].append(perms)
        tgt["perm_mask"].append(mask)
        tgt["dense"].append(perms[:, 0].clone())
        tgt["dense_lengths"].append(torch.full((n[b],), N, dtype=torch.long))
    return logits, points, tgt


def reference_cost(recipe, logits, points, labels, perms, mask, size=None):
    """Loop implementation of C[q, g] and the best variant."""
    Q, n = points.shape[0], labels.shape[0]
    C = torch.zeros(Q, n, dtype=torch.float64)
    best = torch.zeros(Q, n, dtype=torch.long)
    a, gm, eps = recipe.focal_alpha, recipe.focal_gamma, 1e-12
    for q in range(Q):
        for j in range(n):
            p = torch.sigmoid(logits[q, labels[j]]).item()
            cls = -a * (1 - p) ** gm * math.log(p + eps) + (1 - a) * p ** gm * math.log(1 - p + eps)
            l1s = [(points[q] - perms[j, k]).abs().sum().item() if mask[j, k] else math.inf
                   for k in range(perms.shape[1])]
            kbest = min(range(len(l1s)), key=lambda k: l1s[k])
            c = recipe.match_cls_weight * cls + recipe.match_l1_weight * l1s[kbest]
            if recipe.match_dice_weight:
                H, W = size
                sc = torch.tensor([W, H], dtype=points.dtype)
                lab = torch.tensor([int(labels[j])])
                pm = dense_render((points[q] * sc)[None], lab, size)[0]
                gmask = dense_render((perms[j, 0] * sc)[None], lab, size)[0]
                c += recipe.match_dice_weight * (1 - (2 * (pm * gmask).sum() + 1) / (pm.sum() + gmask.sum() + 1)).item()
            C[q, j] = c
            best[q, j] = kbest
    return C, best


def brute_force(C):
    """Minimum total cost over all injective assignments (rows >= cols or cols >= rows)."""
    Q, n = C.shape
    best = math.inf
    if Q >= n:
        for rows in itertools.permutations(range(Q), n):
            best = min(best, sum(C[r, j].item() for j, r in enumerate(rows)))
    else:
        for cols in itertools.permutations(range(n), Q):
            best = min(best, sum(C[i, c].item() for i, c in enumerate(cols)))
    return best


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("name", ["maptr", "mapvr"])
def test_matcher_vs_brute_force(seed, name):
    recipe = get_recipe(name, match_render_size=(16, 8))
    n = [(3, 2), (5, 1), (0, 4), (2, 6)][seed % 4]
    logits, points, tgt = random_case(seed, Q=5, n=n)
    matcher = HungarianMatcher(recipe, renderer=dense_render)
    costs = matcher.cost_matrices(logits, points, tgt)
    result = matcher(logits, points, tgt)  # pruned rendering (the default): same optimum
    for b in range(2):
        C_ref, best_ref = reference_cost(recipe, logits[b], points[b], tgt["labels"][b], tgt["perms"][b],
                                         tgt["perm_mask"][b], recipe.match_render_size)
        C, best = costs[b]
        torch.testing.assert_close(C, C_ref, rtol=1e-9, atol=1e-9)
        assert torch.equal(best, best_ref)
        pred_idx, gt_idx, perm_idx = result[b]
        assert len(pred_idx) == min(5, n[b]) == len(set(pred_idx.tolist())) == len(set(gt_idx.tolist()))
        assert torch.equal(perm_idx, best_ref[pred_idx, gt_idx])
        if n[b]:
            total = C_ref[pred_idx, gt_idx].sum().item()
            assert total == pytest.approx(brute_force(C_ref), abs=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_dice_pruning_is_exact(seed):
    """Many queries, most far from every ground truth: pruning renders fewer predictions and
    the assignment still minimizes the exact cost (brute force over the full matrix)."""
    recipe = get_recipe("mapvr", match_render_size=(16, 8))
    g = torch.Generator().manual_seed(100 + seed)
    logits, points, tgt = random_case(100 + seed, B=1, Q=12, n=(3,), N=20, K=2)
    # queries 0..2 near the ground truths (in a random order), the others random
    near = torch.randperm(3, generator=g)
    points[0, :3] = tgt["perms"][0][near, 0] + 0.03 * torch.randn(3, 20, 2, generator=g, dtype=torch.float64)
    calls = []

    def counting(pts, labels, size, **kw):
        calls.append(pts.shape[0])
        return dense_render(pts, labels, size, **kw)

    matcher = HungarianMatcher(recipe, renderer=counting)
    gt_masks, _ = __import__("geomap.model._targets", fromlist=["render_targets"]).render_targets(
        tgt, recipe.match_render_size, recipe, DEFAULT_CLASSES, dense_render, torch.float64, torch.device("cpu"))
    (pred_idx, gt_idx, _), = matcher(logits, points, tgt, gt_masks=gt_masks)
    rendered_pruned = sum(calls)
    calls.clear()
    full, _ = matcher.cost_matrices(logits, points, tgt, gt_masks=gt_masks)[0]
    assert rendered_pruned < sum(calls)
    assert full[pred_idx, gt_idx].sum().item() == pytest.approx(brute_force(full), abs=1e-9)


def test_points_cost_permutation_invariance():
    g = torch.Generator().manual_seed(1)
    pts = torch.rand(6, 5, 2, generator=g, dtype=torch.float64)
    perms = torch.rand(3, 4, 5, 2, generator=g, dtype=torch.float64)
    mask = torch.tensor([[True, True, False, False], [True, True, True, True], [True, False, False, False]])
    c, k = points_cost(pts, perms, mask)
    # shuffling the variants (and their mask) changes the index, not the cost; the variant is the same
    order = torch.tensor([2, 0, 3, 1])
    c2, k2 = points_cost(pts, perms[:, order], mask[:, order])
    torch.testing.assert_close(c, c2)
    for q in range(6):
        for j in range(3):
            assert torch.equal(perms[j, k[q, j]], perms[:, order][j, k2[q, j]])
    # a line GT given with its reversed order first: same cost
    line = torch.rand(1, 5, 2, generator=g, dtype=torch.float64)
    both = torch.stack([line[0], line[0].flip(0)])[None]
    cf, _ = points_cost(pts, both, torch.ones(1, 2, dtype=torch.bool))
    cr, _ = points_cost(pts, both.flip(1), torch.ones(1, 2, dtype=torch.bool))
    torch.testing.assert_close(cf, cr)
    # the cost is a SUM over points and coordinates (MapTR's cdist p=1)
    assert c[0, 1].item() == pytest.approx(min((pts[0] - perms[1, i]).abs().sum().item() for i in range(4)))


def test_perm_mask_respected():
    pred = torch.tensor([[[0.0, 0.0], [1.0, 1.0]]], dtype=torch.float64)
    perms = torch.stack([pred[0] + 0.3, pred[0]])[None]        # variant 1 equals the prediction ...
    mask = torch.tensor([[True, False]])                        # ... but it is padding
    c, k = points_cost(pred, perms, mask)
    assert k.item() == 0 and c.item() == pytest.approx(1.2)


def test_focal_cost_hand_value():
    logits = torch.tensor([[0.0, 2.0, -1.0]], dtype=torch.float64)
    c = focal_cost(logits, torch.tensor([1, 2]))
    p1, p2 = 1 / (1 + math.exp(-2.0)), 1 / (1 + math.exp(1.0))
    e1 = -0.25 * (1 - p1) ** 2 * math.log(p1) + 0.75 * p1 ** 2 * math.log(1 - p1)
    e2 = -0.25 * (1 - p2) ** 2 * math.log(p2) + 0.75 * p2 ** 2 * math.log(1 - p2)
    torch.testing.assert_close(c, torch.tensor([[e1, e2]], dtype=torch.float64))


def test_dice_cost_uses_gt_geometry():
    """A prediction identical to a ped_crossing GT: rendered as a polygon (filled) it has a
    small dice cost, rendered as a line it would not."""
    size = (24, 12)
    ring = torch.tensor([[0.2, 0.2], [0.8, 0.2], [0.8, 0.8], [0.2, 0.8], [0.2, 0.2]], dtype=torch.float64)
    tgt = {"labels": [torch.tensor([1])], "points": [ring[None]], "perms": [ring[None, None]],
           "perm_mask": [torch.tensor([[True]])], "dense": [ring[None]], "dense_lengths": [torch.tensor([5])]}
    recipe = get_recipe("mapvr", match_render_size=size).replace(match_cls_weight=0.0, match_l1_weight=0.0)
    matcher = HungarianMatcher(recipe, renderer=dense_render)
    C, _ = matcher.cost_matrices(torch.zeros(1, 1, 3, dtype=torch.float64), ring[None, None], tgt)[0]
    sc = torch.tensor([12.0, 24.0], dtype=torch.float64)
    poly = dense_render((ring * sc)[None], torch.tensor([1]), size).flatten(1)
    as_line = dense_render((ring * sc)[None], torch.tensor([0]), size).flatten(1)
    assert C.item() == pytest.approx(10 * dice_cost(poly, poly).item(), rel=1e-9)
    assert dice_cost(as_line, poly).item() > dice_cost(poly, poly).item() + 0.05


def test_matcher_with_real_renderer(device):
    from geomap.render.soft import render_elements

    recipe = get_recipe("mapvr", match_render_size=(32, 16))
    logits, points, tgt = random_case(11, Q=6, n=(3, 4))
    ref = HungarianMatcher(recipe, renderer=dense_render).cost_matrices(logits, points, tgt)
    on = {k: [t.to(device) for t in v] for k, v in tgt.items()}
    fast = HungarianMatcher(recipe, renderer=render_elements).cost_matrices(logits.to(device), points.to(device), on)
    for (cf, bf), (cr, br) in zip(fast, ref):
        torch.testing.assert_close(cf.cpu(), cr, rtol=1e-7, atol=1e-7)
        assert torch.equal(bf.cpu(), br)


def test_on_real_geometry():
    """Argoverse 2 ground truth through geomap.data, matched to a noisy copy of itself."""
    data = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "av2"
    if not data.exists():
        pytest.skip(f"real data not found at {data}")
    from geomap.data import MapDataset, av2_frames, collate_maps
    logs = sorted(p for p in data.iterdir() if p.is_dir())
    frames = None
    for log in logs:
        try:
            frames = av2_frames(log, rate=1.0)
        except Exception:  # noqa: BLE001  (not a log folder)
            continue
        if len(frames):
            break
    if not frames:
        pytest.skip("no readable Argoverse 2 log")
    batch = collate_maps([MapDataset(frames)[0]])
    n = batch["labels"][0].shape[0]
    if n == 0:
        pytest.skip("first frame has no elements")
    g = torch.Generator().manual_seed(0)
    order = torch.randperm(n, generator=g)
    Q = n + 3
    points = torch.rand(1, Q, batch["points"][0].shape[1], 2, generator=g)
    points[0, 3:] = batch["points"][0][order] + 0.002 * torch.randn(n, points.shape[2], 2, generator=g)
    logits = torch.zeros(1, Q, 3)
    (pred_idx, gt_idx, _), = HungarianMatcher(get_recipe("maptr"))(logits, points, batch)
    expected = {int(q) + 3: int(order[q]) for q in range(n)}
    assert dict(zip(pred_idx.tolist(), gt_idx.tolist())) == expected


class TestExceptions:
    def test_bad_recipe(self):
        with pytest.raises(TypeError, match="recipe"):
            HungarianMatcher({"cls": 2})

    def test_bad_classes(self):
        with pytest.raises(TypeError, match="classes"):
            HungarianMatcher(get_recipe("maptr"), classes=["divider"])

    def test_all_variants_masked(self):
        logits, points, tgt = random_case(0)
        tgt["perm_mask"][0][1] = False
        with pytest.raises(ValueError, match="perm_mask"):
            HungarianMatcher(get_recipe("maptr"))(logits, points, tgt)


def _local_scene(seed, B=2, Q=14, n=4, N=20):
    """Short smooth predictions and ground truths scattered over the canvas (as after training)."""
    g = torch.Generator().manual_seed(seed)
    tgt = {k: [] for k in ("labels", "points", "perms", "perm_mask", "dense", "dense_lengths")}
    t = torch.linspace(0, 1, N, dtype=torch.float64)[:, None]

    def element(lab):
        c = torch.rand(2, generator=g, dtype=torch.float64) * 0.8 + 0.1
        if DEFAULT_CLASSES.is_polygon(lab):
            ang = torch.linspace(0, 2 * math.pi, N, dtype=torch.float64)
            return c + 0.06 * torch.stack([ang.cos(), ang.sin()], -1)
        d = (torch.rand(2, generator=g, dtype=torch.float64) - 0.5) * 0.3
        return c + t * d

    points = torch.zeros(B, Q, N, 2, dtype=torch.float64)
    for b in range(B):
        labels = torch.randint(0, 3, (n,), generator=g)
        pts = torch.stack([element(int(lab)) for lab in labels])
        tgt["labels"].append(labels)
        tgt["points"].append(pts)
        tgt["perms"].append(torch.stack([pts, pts.flip(1)], 1))
        tgt["perm_mask"].append(torch.ones(n, 2, dtype=torch.bool))
        tgt["dense"].append(pts.clone())
        tgt["dense_lengths"].append(torch.full((n,), N, dtype=torch.long))
        for q in range(Q):
            lab = int(torch.randint(0, 3, (1,), generator=g))
            points[b, q] = element(lab) if q >= n else pts[q] + 0.01 * torch.randn(N, 2, generator=g, dtype=torch.float64)
    logits = torch.randn(B, Q, 3, generator=g, dtype=torch.float64)
    return logits, points, tgt


@pytest.mark.parametrize("seed", range(3))
def test_pruning_with_real_renderer_is_exact(seed):
    from geomap.model._targets import render_targets
    from geomap.render.soft import render_elements

    recipe = get_recipe("mapvr", match_render_size=(64, 32))
    logits, points, tgt = _local_scene(seed)
    calls = []

    def counting(pts, labels, size, **kw):
        calls.append(pts.shape[0])
        return render_elements(pts, labels, size, **kw)

    matcher = HungarianMatcher(recipe, renderer=render_elements)
    matcher.renderer = counting  # keep the reach of the real renderer, count its calls
    gt_masks, offsets = render_targets(tgt, recipe.match_render_size, recipe, DEFAULT_CLASSES, render_elements,
                                       torch.float64, torch.device("cpu"))
    result = matcher(logits, points, tgt, gt_masks=gt_masks)
    pruned = sum(calls)
    calls.clear()
    full = matcher.cost_matrices(logits, points, tgt, gt_masks=gt_masks)
    assert pruned < sum(calls)
    _, cheap, _, polys = matcher._cheap(logits, points, tgt)
    spans = [slice(offsets[b], offsets[b + 1]) for b in range(len(offsets) - 1)]
    lower = matcher._dice_lower_bounds(points, gt_masks, spans, polys)
    for b, ((pred_idx, gt_idx, _), (C, _)) in enumerate(zip(result, full)):
        from scipy.optimize import linear_sum_assignment
        r, c = linear_sum_assignment(C.numpy())
        assert C[pred_idx, gt_idx].sum().item() == pytest.approx(C[r, c].sum().item(), abs=1e-9)
        # the no-render lower bound never exceeds the exact dice cost, and is used somewhere
        exact_dice = (C - cheap[b]) / recipe.match_dice_weight
        assert bool((lower[b] <= exact_dice + 1e-12).all()) and bool((lower[b] > 0).any())


@pytest.mark.parametrize("pruning", [True, False])
def test_match_layers_equals_layer_by_layer(pruning):
    from geomap.render.soft import render_elements

    recipe = get_recipe("mapvr", match_render_size=(64, 32), match_dice_pruning=pruning)
    logits, points, tgt = _local_scene(4)
    g = torch.Generator().manual_seed(9)
    logits_l = [logits + torch.randn(logits.shape, generator=g, dtype=logits.dtype) for _ in range(3)]
    points_l = [points + 0.03 * torch.randn(points.shape, generator=g, dtype=points.dtype) for _ in range(3)]
    matcher = HungarianMatcher(recipe, renderer=render_elements)
    for gt_masks in (None, "rendered"):
        if gt_masks is not None:
            from geomap.model._targets import render_targets
            gt_masks, _ = render_targets(tgt, recipe.match_render_size, recipe, DEFAULT_CLASSES, render_elements,
                                         torch.float64, torch.device("cpu"))
        together = matcher.match_layers(logits_l, points_l, tgt, gt_masks=gt_masks)
        assert len(together) == 3
        for lg, pt, res in zip(logits_l, points_l, together):
            alone = matcher(lg, pt, tgt, gt_masks=gt_masks)
            for a, b in zip(res, alone):
                assert [x.tolist() for x in a] == [x.tolist() for x in b]
    with pytest.raises(ValueError, match="logits, points"):
        matcher.match_layers(logits_l, points_l[:2], tgt)
    with pytest.raises(ValueError, match="every layer"):
        matcher.match_layers(logits_l, [points_l[0], points_l[1][:, :, :-1], points_l[2]],
                             tgt)


def test_mass_lower_bound_against_brute_force():
    """The dice lower bound from the ground truth's mass inside a prediction's support, against
    the support and mass computed pixel by pixel."""
    from geomap.model._targets import render_targets
    from geomap.render.soft import REACH, render_elements

    recipe = get_recipe("mapvr", match_render_size=(64, 32))
    logits, points, tgt = _local_scene(1)
    H, W = recipe.match_render_size
    matcher = HungarianMatcher(recipe, renderer=render_elements)
    gt_masks, offsets = render_targets(tgt, recipe.match_render_size, recipe, DEFAULT_CLASSES, render_elements,
                                       torch.float64, torch.device("cpu"))
    _, _, _, polys = matcher._cheap(logits, points, tgt)
    spans = [slice(offsets[b], offsets[b + 1]) for b in range(len(offsets) - 1)]
    lower = matcher._dice_lower_bounds(points, gt_masks, spans, polys)
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float64) + 0.5, torch.arange(W, dtype=torch.float64) + 0.5,
                            indexing="ij")
    strict = 0
    for b, sl in enumerate(spans):
        for q in range(points.shape[1]):
            px = points[b, q] * torch.tensor([W, H], dtype=torch.float64)
            for j in range(sl.stop - sl.start):
                is_poly = bool(polys[b][j])
                tau = recipe.tau_polygon if is_poly else recipe.tau_line
                r = math.sqrt(REACH * tau) + 1.0
                def in_box(lo, hi):
                    return (xs >= lo[0] - r) & (xs <= hi[0] + r) & (ys >= lo[1] - r) & (ys <= hi[1] + r)
                whole = in_box(px.min(0).values, px.max(0).values)
                g = gt_masks[sl.start + j].view(H, W)
                m = float(g[whole].sum())
                if not is_poly:
                    m = min(m, sum(float(g[in_box(torch.minimum(px[s], px[s + 1]), torch.maximum(px[s], px[s + 1]))].sum())
                                   for s in range(px.shape[0] - 1)))
                S = float(g.sum())
                m = min(m, S)
                expected = max(0.0, (S - m) / (m + S + 1) - 1e-12)
                assert float(lower[b][q, j]) == pytest.approx(expected, abs=1e-9)
                strict += 0 < expected < S / (S + 1) - 1e-6  # strictly between "overlaps" and "disjoint"
    assert strict > 0
