"""Local contrast normalization against a per-pixel loop over the neighbourhood."""
from __future__ import annotations

import math

import pytest
import torch

from geomap.model.contrast import gaussian_kernel1d, local_contrast


def reference(x, mask, sigma, eps):
    """Per pixel: the Gaussian-weighted (over seen pixels) mean and variance of its window."""
    B, C, H, W = x.shape
    r = max(1, math.ceil(3 * sigma))
    means = torch.zeros_like(x)
    for b in range(B):
        for i in range(H):
            for j in range(W):
                if mask[b, 0, i, j] == 0:
                    continue
                num = torch.zeros(C, dtype=x.dtype)
                den = 0.0
                for di in range(-r, r + 1):
                    for dj in range(-r, r + 1):
                        ii, jj = i + di, j + dj
                        if 0 <= ii < H and 0 <= jj < W:
                            g = math.exp(-0.5 * (di * di + dj * dj) / sigma ** 2) * float(mask[b, 0, ii, jj])
                            num += g * x[b, :, ii, jj]
                            den += g
                means[b, :, i, j] = num / den
    # second pass: the variance weighs every window pixel's deviation from its own mean
    res = torch.zeros_like(x)
    for b in range(B):
        for i in range(H):
            for j in range(W):
                if mask[b, 0, i, j] == 0:
                    continue
                num = torch.zeros(C, dtype=x.dtype)
                den = 0.0
                for di in range(-r, r + 1):
                    for dj in range(-r, r + 1):
                        ii, jj = i + di, j + dj
                        if 0 <= ii < H and 0 <= jj < W:
                            g = math.exp(-0.5 * (di * di + dj * dj) / sigma ** 2) * float(mask[b, 0, ii, jj])
                            num += g * (x[b, :, ii, jj] - means[b, :, ii, jj]) ** 2
                            den += g
                res[b, :, i, j] = (x[b, :, i, j] - means[b, :, i, j]) / torch.sqrt(num / den + eps)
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
