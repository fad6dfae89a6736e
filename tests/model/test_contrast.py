"""Local contrast normalization against a per-pixel loop over the neighbourhood."""
from __future__ import annotations

import math

import pytest
import torch

from geomap.model.contrast import gaussian_kernel1d, local_contrast


def _window(H, W, i, j, r, sigma, mask_b):
    """``(weight, ii, jj)`` of the Gaussian window around ``(i, j)``: seen pixels inside the image."""
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            ii, jj = i + di, j + dj
            if 0 <= ii < H and 0 <= jj < W:
                yield math.exp(-0.5 * (di * di + dj * dj) / sigma ** 2) * float(mask_b[0, ii, jj]), ii, jj


def reference(x, mask, sigma, eps):
    """Per pixel: the Gaussian-weighted (over seen pixels) mean of its window, then the weighted
    mean of every window pixel's squared deviation from its own mean."""
    B, C, H, W = x.shape
    r = max(1, math.ceil(3 * sigma))
    seen = [(b, i, j) for b in range(B) for i in range(H) for j in range(W) if mask[b, 0, i, j] != 0]
    means, res = torch.zeros_like(x), torch.zeros_like(x)
    for b, i, j in seen:
        win = list(_window(H, W, i, j, r, sigma, mask[b]))
        means[b, :, i, j] = sum(g * x[b, :, ii, jj] for g, ii, jj in win) / sum(g for g, _, _ in win)
    for b, i, j in seen:
        win = list(_window(H, W, i, j, r, sigma, mask[b]))
        var = sum(g * (x[b, :, ii, jj] - means[b, :, ii, jj]) ** 2 for g, ii, jj in win) / sum(g for g, _, _ in win)
        res[b, :, i, j] = (x[b, :, i, j] - means[b, :, i, j]) / torch.sqrt(var + eps)
    return res


def test_against_the_loop_with_unseen_pixels():
    torch.manual_seed(0)
    x = torch.rand(2, 3, 9, 7, dtype=torch.float64)
    mask = (torch.rand(2, 1, 9, 7) > 0.3).double()
    got = local_contrast(x, mask, sigma=1.0, eps=1e-2)
    torch.testing.assert_close(got, reference(x, mask, 1.0, 1e-2), atol=1e-10, rtol=0)
    assert float(got[mask.expand_as(got) == 0].abs().max()) == 0.0


def test_invariant_to_light_and_gradcheck():
    torch.manual_seed(1)
    x = torch.rand(1, 2, 12, 8, dtype=torch.float64)
    mask = torch.ones(1, 1, 12, 8, dtype=torch.float64)
    a = local_contrast(x, mask, sigma=1.5, eps=1e-9)
    b = local_contrast(3.0 * x + 0.7, mask, sigma=1.5, eps=1e-9)  # brighter, higher contrast
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
    x.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: local_contrast(t, mask[:, :, :6, :5], sigma=1.0),
                                    (x[:, :, :6, :5].detach().requires_grad_(True),))


def test_kernel_and_errors():
    k = gaussian_kernel1d(2.0, torch.float64)
    assert k.numel() == 13 and abs(float(k.sum()) - 1) < 1e-12 and float(k[6]) == float(k.max())
    with pytest.raises(ValueError, match="sigma"):
        gaussian_kernel1d(0.0)
    with pytest.raises(ValueError, match=r"mask: expected shape \(1, 1, 4, 4\)"):
        local_contrast(torch.rand(1, 3, 4, 4), torch.ones(1, 3, 4, 4))
    with pytest.raises(ValueError, match=r"x: expected a tensor \(B, C, H, W\)"):
        local_contrast(torch.rand(3, 4, 4), torch.ones(1, 1, 4, 4))
    with pytest.raises(ValueError, match="eps"):
        local_contrast(torch.rand(1, 1, 4, 4), torch.ones(1, 1, 4, 4), eps=0)
