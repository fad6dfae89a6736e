"""benchmarks/_timing.py: the criterion timing wrapper keeps the loss and the gradients exact."""
from __future__ import annotations

import torch

from benchmarks._timing import TimedCriterion
from geomap.model import SetCriterion, get_recipe


def _case(seed=0):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(2, 4, 2, generator=g)
    tgt = {"labels": [torch.tensor([0, 2])], "points": [p], "perms": [p[:, None]],
           "perm_mask": [torch.tensor([[True], [True]])]}
    net = torch.nn.Linear(5, 3 + 8)
    torch.manual_seed(seed)
    x = torch.randn(1, 6, 5, generator=g)
    return net, x, tgt


def _outputs(net, x):
    y = net(x)
    pts = torch.sigmoid(y[..., 3:]).reshape(1, 6, 4, 2)
    return {"logits": [y[..., :3], y[..., :3] * 0.5], "points": [pts, pts.flip(-2)]}


def test_same_loss_and_gradients_as_the_plain_criterion():
    for recipe in ("maptr", "mapvr"):
        crit = SetCriterion(get_recipe(recipe))
        net, x, tgt = _case()
        loss, terms = crit(_outputs(net, x), tgt)
        loss.backward()
        ref = [p.grad.clone() for p in net.parameters()]
        net.zero_grad()
        timed = TimedCriterion(crit)
        loss2, terms2 = timed(_outputs(net, x), tgt)
        loss2.backward()
        assert torch.allclose(loss, loss2, rtol=1e-6)
        assert set(terms) == set(terms2)
        for a, p in zip(ref, net.parameters()):
            assert torch.allclose(a, p.grad, rtol=1e-5, atol=1e-7), recipe
        assert len(timed.times) == 1 and timed.times[0] > 0
        assert timed.recipe is crit.recipe  # attributes pass through
