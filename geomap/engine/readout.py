"""The BEV readout: how much of the map a trained network's BEV features carry.

A map model can fail in two places: its BEV features do not hold the map (the information is
lost in the image path or the lifting), or they hold it and the decoder does not turn it into
vectors (the learning of the head is lost). AP of the vectors cannot tell the two apart. The
readout can: with the network frozen, a per-pixel linear classifier (a ``1 x 1`` convolution
of the standardized BEV features plus one bias per class and BEV cell, the map prior) is fitted
to the ground truth's BEV masks (:func:`geomap.model._targets.bev_seg_targets`: lines one cell
wide, polygons filled) on training samples, and scored on validation samples by the per-pixel
average precision of each class (:func:`pixel_ap`). An input-blind network's features are the
same for every sample: its readout is the per-cell prior alone, the floor of this measure.

Example:
    >>> g = torch.Generator().manual_seed(0)
    >>> masks = (torch.rand(64, 1, 4, 6, generator=g) < 0.3).float()
    >>> feats = torch.cat([masks * 2 - 1, torch.randn(64, 3, 4, 6, generator=g)], 1)  # channel 0 is the map
    >>> r = fit_readout(feats[:48], masks[:48], steps=200)
    >>> float(pixel_ap(r(feats[48:]), masks[48:])[0])
    1.0
"""
from __future__ import annotations

import torch
from torch import nn

__all__ = ["BevReadout", "fit_readout", "pixel_ap", "collect_bev", "readout_scores"]


class BevReadout(nn.Module):
    """``logits[n, c, y, x] = w_c . (f[n, :, y, x] - mean) / std + b[c, y, x]``.

    Args:
        channels: ``D``, the feature channels.
        classes: ``C``.
        size: ``(H, W)``, the BEV grid (one bias per class and cell: the prior).
        mean, std: ``(D,)`` per-channel statistics of the training features.
    """

    def __init__(self, channels: int, classes: int, size, mean: torch.Tensor, std: torch.Tensor):
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(classes, channels))
        self.bias = nn.Parameter(torch.zeros(classes, *size))
        self.register_buffer("mean", mean.reshape(1, -1, 1, 1).clone())
        self.register_buffer("std", std.reshape(1, -1, 1, 1).clone())

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """``(N, C, H, W)`` logits of ``(N, D, H, W)`` features."""
        z = (feats - self.mean) / self.std
        return torch.einsum("ndhw,cd->nchw", z, self.weight) + self.bias


def _check(feats, masks, what: str = "feats"):
    if not isinstance(feats, torch.Tensor) or feats.dim() != 4:
        raise ValueError(f"{what}: expected a tensor of shape (N, D, H, W), got "
                         f"{tuple(feats.shape) if isinstance(feats, torch.Tensor) else type(feats).__name__}")
    if not isinstance(masks, torch.Tensor) or masks.dim() != 4 or masks.shape[0] != feats.shape[0] \
            or masks.shape[2:] != feats.shape[2:]:
        raise ValueError(f"masks: expected shape ({feats.shape[0]}, C, {feats.shape[2]}, {feats.shape[3]}), got "
                         f"{tuple(masks.shape) if isinstance(masks, torch.Tensor) else type(masks).__name__}")
    if not torch.isfinite(feats).all():
        raise ValueError(f"{what}: has non-finite values")


def fit_readout(feats: torch.Tensor, masks: torch.Tensor, *, steps: int = 300, lr: float = 0.05,
                weight_decay: float = 1e-4) -> BevReadout:
    """Fit a :class:`BevReadout` to binary masks by full-batch Adam on the mean binary
    cross-entropy (plus ``weight_decay`` times the squared weights; the biases are free).

    Args:
        feats: ``(N, D, H, W)`` BEV features of the training samples (detached).
        masks: ``(N, C, H, W)`` 0 / 1 ground-truth masks.
        steps: optimizer steps (deterministic: zero initial weights, full batch).
        lr: Adam's learning rate.
        weight_decay: L2 penalty on the weights.

    Returns:
        The fitted readout (eval mode, no gradients needed to use it).

    Raises:
        ValueError: shapes that do not match, non-finite features, ``steps < 1``.

    Example:
        >>> f, m = torch.zeros(4, 2, 3, 3), torch.zeros(4, 1, 3, 3)
        >>> m[:, :, 1] = 1  # the same mask in every sample: the prior alone fits it
        >>> r = fit_readout(f, m, steps=100)
        >>> bool((r(f)[:, :, 1] > 0).all() and (r(f)[:, :, 0] < 0).all())
        True
    """
    _check(feats, masks)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps: expected an integer >= 1, got {steps!r}")
    feats, masks = feats.detach().float(), masks.detach().float()
    mean = feats.mean(dim=(0, 2, 3))
    std = feats.std(dim=(0, 2, 3)).clamp_min(1e-6)  # a constant channel (the blind network) stays 0
    r = BevReadout(feats.shape[1], masks.shape[1], feats.shape[2:], mean, std)
    opt = torch.optim.Adam(r.parameters(), lr=lr)
    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        loss = nn.functional.binary_cross_entropy_with_logits(r(feats), masks) + weight_decay * r.weight.square().sum()
        loss.backward()
        opt.step()
    return r.eval().requires_grad_(False)


def pixel_ap(scores: torch.Tensor, masks: torch.Tensor) -> torch.Tensor:
    """Per-class average precision of per-pixel scores against binary masks.

    All pixels of all samples of a class are ranked by score (ties broken by position, the
    order of a stable sort); AP is the mean over the positive pixels of the precision at
    each one's rank (the area under the uninterpolated precision-recall curve). A class with
    no positive pixel gets NaN.

    Args:
        scores: ``(N, C, H, W)`` scores (logits or probabilities).
        masks: ``(N, C, H, W)`` 0 / 1.

    Returns:
        ``(C,)`` float64 AP in ``[0, 1]``.

    Example:
        >>> s = torch.tensor([0.9, 0.8, 0.7]).view(1, 1, 1, 3)
        >>> m = torch.tensor([1.0, 0.0, 1.0]).view(1, 1, 1, 3)
        >>> round(float(pixel_ap(s, m)[0]), 4)   # (1/1 + 2/3) / 2
        0.8333
    """
    if not isinstance(scores, torch.Tensor) or not isinstance(masks, torch.Tensor) or scores.dim() != 4 \
            or scores.shape != masks.shape:
        raise ValueError(f"scores, masks: expected two tensors of the same shape (N, C, H, W), got "
                         f"{tuple(getattr(scores, 'shape', ()))} and {tuple(getattr(masks, 'shape', ()))}")
    out = torch.full((scores.shape[1],), float("nan"), dtype=torch.float64)
    for c in range(scores.shape[1]):
        s, m = scores[:, c].reshape(-1).double(), masks[:, c].reshape(-1) > 0.5
        if not m.any():
            continue
        order = torch.sort(-s, stable=True).indices
        hit = m[order].double()
        tp = hit.cumsum(0)
        precision = tp / torch.arange(1, len(hit) + 1, dtype=torch.float64)
        out[c] = (precision * hit).sum() / hit.sum()
    return out


@torch.no_grad()
def collect_bev(net, samples, indices, classes, *, batch_size: int = 8):
    """BEV features and ground-truth masks of items of a sample set.

    Args:
        net: the map network (``bev_features(inputs)``), run in eval mode.
        samples: a :class:`~geomap.engine.stream.TrainSamples` (``samples[i]`` or
            ``samples[(k, i)]``).
        indices: the keys to read.
        classes: the run's :class:`~geomap.classes.ClassTable` (geometry per class).
        batch_size: samples per forward pass.

    The masks are drawn at the features' own grid.

    Returns:
        ``(feats (N, D, Hb, Wb) float32, masks (N, C, Hb, Wb))``.
    """
    from geomap.model._targets import bev_seg_targets

    from .inputs import to_device
    from .stream import collate_train

    was_training = net.training
    net.eval()
    device = next(net.parameters()).device
    feats, masks = [], []
    keys = list(indices)
    for lo in range(0, len(keys), batch_size):
        inputs, targets = collate_train([samples[k] for k in keys[lo:lo + batch_size]])
        f = net.bev_features(to_device(inputs, device)).float().cpu()
        feats.append(f)
        masks.append(bev_seg_targets(targets, f.shape[-2:], classes))
    net.train(was_training)
    return torch.cat(feats), torch.cat(masks)


def readout_scores(train_feats, train_masks, val_feats, val_masks, *, steps: int = 300) -> dict:
    """Fit the readout on the training features and score it on the validation ones, with and
    without the features (the prior alone: the same fit on zeroed features).

    Args:
        train_feats, train_masks: ``(N, D, H, W)`` features and ``(N, C, H, W)`` masks to fit on.
        val_feats, val_masks: ``(M, D, H, W)`` and ``(M, C, H, W)`` to score on.
        steps: :func:`fit_readout`'s steps (both fits).

    Returns:
        ``{"ap", "prior_ap"}``: ``C`` per-class per-pixel APs in ``[0, 1]`` (NaN: no positives),
        ``{"mean_ap", "mean_prior_ap"}``: their means over the classes with positives,
        ``"val_prob"``: the fitted readout's ``(M, C, H, W)`` probabilities on the validation features.

    Example:
        >>> g = torch.Generator().manual_seed(1)
        >>> m = (torch.rand(40, 2, 3, 5, generator=g) < 0.4).float()
        >>> f = m * 2 - 1 + 0.1 * torch.randn(40, 2, 3, 5, generator=g)
        >>> res = readout_scores(f[:30], m[:30], f[30:], m[30:], steps=150)
        >>> res["mean_ap"] > 0.95 > res["mean_prior_ap"]
        True
    """
    _check(val_feats, val_masks, "val_feats")
    r = fit_readout(train_feats, train_masks, steps=steps)
    prior = fit_readout(torch.zeros_like(train_feats[:, :1]), train_masks, steps=steps)
    logits = r(val_feats.float())
    ap = pixel_ap(logits, val_masks)
    prior_ap = pixel_ap(prior(torch.zeros_like(val_feats[:, :1]).float()), val_masks)
    return {"ap": [float(v) for v in ap], "prior_ap": [float(v) for v in prior_ap],
            "mean_ap": float(ap.nanmean()), "mean_prior_ap": float(prior_ap.nanmean()),
            "val_prob": torch.sigmoid(logits)}
