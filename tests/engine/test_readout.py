"""The BEV readout (geomap.engine.readout): per-pixel AP against a brute-force definition, the
linear readout's fit on features that do / do not carry the masks, and the collected features
against the network's own ``bev_features``."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from geomap.engine.readout import BevReadout, collect_bev, fit_readout, pixel_ap, readout_scores


def brute_ap(scores: np.ndarray, labels: np.ndarray) -> float:
    """AP by its definition: for each positive, the precision among the items ranked at or
    above it (ranked by score, ties in index order), averaged over the positives."""
    order = sorted(range(len(scores)), key=lambda i: (-scores[i], i))
    rank = {i: r for r, i in enumerate(order)}
    precs = []
    for i in np.flatnonzero(labels):
        above = [j for j in range(len(scores)) if rank[j] <= rank[i]]
        precs.append(sum(labels[j] for j in above) / len(above))
    return float(np.mean(precs))


def test_pixel_ap_hand_cases():
    s = torch.tensor([0.9, 0.8, 0.7, 0.1]).view(1, 1, 1, 4)
    assert float(pixel_ap(s, torch.tensor([1.0, 0, 1, 0]).view(1, 1, 1, 4))[0]) == pytest.approx((1 + 2 / 3) / 2)
    assert float(pixel_ap(s, torch.tensor([0.0, 0, 0, 1]).view(1, 1, 1, 4))[0]) == pytest.approx(0.25)
    assert float(pixel_ap(s, torch.ones(1, 1, 1, 4))[0]) == 1.0
    assert torch.isnan(pixel_ap(s, torch.zeros(1, 1, 1, 4))[0])  # no positive: undefined, not 0


def test_pixel_ap_matches_the_definition_on_random_cases_with_ties():
    g = torch.Generator().manual_seed(3)
    for _ in range(20):
        s = torch.randint(0, 5, (2, 3, 2, 4), generator=g).double()  # many ties
        m = (torch.rand(2, 3, 2, 4, generator=g) < 0.3).double()
        got = pixel_ap(s, m)
        for c in range(3):
            lab = m[:, c].reshape(-1).numpy()
            if lab.sum() == 0:
                assert torch.isnan(got[c])
            else:
                assert float(got[c]) == pytest.approx(brute_ap(s[:, c].reshape(-1).numpy(), lab), abs=1e-12)


def test_pixel_ap_refuses_mismatched_shapes():
    with pytest.raises(ValueError, match="same shape"):
        pixel_ap(torch.zeros(1, 2, 3, 3), torch.zeros(1, 1, 3, 3))


def test_readout_reads_a_channel_that_carries_the_map_and_not_noise():
    g = torch.Generator().manual_seed(0)
    m = (torch.rand(80, 2, 5, 7, generator=g) < 0.2).float()
    noise = torch.randn(80, 4, 5, 7, generator=g)
    informative = torch.cat([noise, 3 * m[:, :1] - 1, 3 * m[:, 1:] - 1], 1)
    res = readout_scores(informative[:60], m[:60], informative[60:], m[60:], steps=300)
    assert res["mean_ap"] > 0.99
    blind = readout_scores(noise[:60], m[:60], noise[60:], m[60:], steps=300)
    # random masks: noise features and the prior both stay near the positive rate (0.2)
    assert blind["mean_ap"] < 0.35 and blind["mean_prior_ap"] < 0.35
    assert res["mean_prior_ap"] == pytest.approx(blind["mean_prior_ap"])  # the prior ignores the features


def test_the_prior_is_the_per_cell_frequency():
    """Constant features: the fitted logits rank the cells by how often they are positive."""
    g = torch.Generator().manual_seed(1)
    p = torch.linspace(0.05, 0.95, 12).view(1, 1, 3, 4)
    m = (torch.rand(400, 1, 3, 4, generator=g) < p).float()
    r = fit_readout(torch.zeros(400, 2, 3, 4), m, steps=400)
    logits = r(torch.zeros(1, 2, 3, 4))[0, 0].reshape(-1)
    freq = m.mean(0)[0].reshape(-1)
    assert torch.allclose(torch.sigmoid(logits), freq, atol=0.03)


def test_fit_readout_is_deterministic_and_checks_its_input():
    f, m = torch.randn(6, 3, 2, 2), (torch.rand(6, 1, 2, 2) < 0.5).float()
    a, b = fit_readout(f, m, steps=20), fit_readout(f, m, steps=20)
    assert torch.equal(a.weight, b.weight) and torch.equal(a.bias, b.bias)
    with pytest.raises(ValueError, match="masks"):
        fit_readout(f, m[:, :, :1])
    with pytest.raises(ValueError, match="feats"):
        fit_readout(f[0], m)
    with pytest.raises(ValueError, match="non-finite"):
        fit_readout(f * float("nan"), m)
    with pytest.raises(ValueError, match="steps"):
        fit_readout(f, m, steps=0)


def test_readout_forward_is_the_written_out_formula():
    r = BevReadout(2, 1, (1, 2), mean=torch.tensor([1.0, -1.0]), std=torch.tensor([2.0, 0.5]))
    with torch.no_grad():
        r.weight.copy_(torch.tensor([[0.5, -1.0]]))
        r.bias.copy_(torch.tensor([[[0.25, -0.25]]]))
    f = torch.tensor([[[[3.0, 1.0]], [[0.0, -2.0]]]])  # (1, 2, 1, 2)
    want = [0.5 * (3 - 1) / 2 - 1.0 * (0 + 1) / 0.5 + 0.25, 0.5 * (1 - 1) / 2 - 1.0 * (-2 + 1) / 0.5 - 0.25]
    assert r(f)[0, 0, 0].tolist() == pytest.approx(want)


def test_collect_bev_gives_the_networks_features_and_the_targets_masks(tmp_path):
    from geomap.engine.config import TrainConfig
    from geomap.engine.stream import collate_train
    from geomap.engine.train import Trainer
    from geomap.model._targets import bev_seg_targets

    cfg = TrainConfig.from_dict({}, ["data.train_frames=5", "data.val_frames=2", "model.preset=tiny",
                                     "model.bev_size=[16,8]", "data.input_size=[64,32]", f"out_dir={tmp_path}"])
    tr = Trainer(cfg, progress=False)
    tr.net.train()
    feats, masks = collect_bev(tr.net, tr.train_set, range(5), tr.classes, batch_size=2)
    assert tr.net.training  # left as it was (features in eval mode)
    inputs, targets = collate_train([tr.train_set[i] for i in range(5)])
    tr.net.eval()
    with torch.no_grad():
        want = tr.net.bev_features(inputs)
    assert feats.shape == want.shape and torch.allclose(feats, want, atol=1e-5)
    assert torch.equal(masks, bev_seg_targets(targets, want.shape[-2:], tr.classes))
    assert masks.sum() > 0
