"""The input-dependence probe: does the network's output still depend on its input?

A network that collapses (a BEV encoder whose features are the same for every sample, a
decoder that predicts the mean map) can keep a falling loss for a long time. The probe runs a
fixed set of ``S`` samples through the network at each validation and reports, for the BEV
features at the decoder input and for the predictions, the share of their variance that
differs between the samples (:func:`input_dependence`): near 0 means the output no longer
depends on the input.

Example:
    >>> common = torch.randn(1, 64).expand(4, 64)
    >>> input_dependence(common), round(input_dependence(torch.randn(4, 10000, generator=torch.Generator().manual_seed(0))), 2)
    (0.0, 1.0)
"""
from __future__ import annotations

import torch

__all__ = ["input_dependence", "probe_network"]


def input_dependence(x: torch.Tensor) -> float:
    """The share of a tensor's variance that differs between its ``S`` samples (dim 0).

    With ``x`` flattened to ``(S, D)``, ``mu_e`` the mean of element ``e`` over the samples,
    ``V = mean_e var_s(x[:, e])`` (unbiased) the between-sample variance and
    ``C = max(0, var_e(mu_e) - V / S)`` the variance of the pattern common to all samples
    (``var_e(mu_e)`` over the elements, less the part of ``mu_e``'s spread that the sample
    differences leave in a mean of ``S``), the share is ``V / (V + C)`` in ``[0, 1]``:
    0 for identical samples (and for a constant tensor), about 1 for samples with nothing in
    common (independent noise, or one offset per sample), ``s / (s + c)`` for a common pattern
    of variance ``c`` plus independent per-sample parts of variance ``s``.

    Args:
        x: ``(S, ...)`` float tensor, ``S >= 2`` samples; finite.

    Returns:
        The share (a Python float).

    Example:
        >>> input_dependence(torch.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]]))
        0.0
        >>> input_dependence(torch.tensor([[0.0, 0.0], [2.0, 2.0]]))  # one offset per sample, no common pattern
        1.0
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"x: expected a torch.Tensor, got {type(x).__name__}")
    if x.dim() < 2 or x.shape[0] < 2 or x[0].numel() == 0:
        raise ValueError(f"x: expected shape (S, ...) with S >= 2 samples of at least one element, got "
                         f"shape {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"x: expected a floating-point tensor, got dtype {x.dtype}")
    x = x.detach().reshape(x.shape[0], -1).to(torch.float64)
    if not bool(torch.isfinite(x).all()):
        raise ValueError("x: expected finite values, got NaN or inf")
    s = x.shape[0]
    between = float(x.var(dim=0, unbiased=True).mean())
    common = max(0.0, float(x.mean(dim=0).var(unbiased=False)) - between / s)
    if between <= 0.0:
        return 0.0
    return between / (between + common)


@torch.no_grad()
def probe_network(net, inputs: dict) -> dict:
    """:func:`input_dependence` of a :class:`geomap.model.MapVRNet`'s BEV features at the decoder
    input and of its last decoder layer's class logits and points, on a batch of fixed samples.

    Args:
        net: the network (run in eval mode; its training mode is restored).
        inputs: a collated input batch of ``S >= 2`` samples on the network's device.

    Returns:
        ``{"bev": share, "logits": share, "points": share}``.

    Example:
        >>> from geomap.model import MapVRNet, ModelConfig
        >>> net = MapVRNet(ModelConfig.tiny())
        >>> r = probe_network(net, {"bev": torch.rand(2, 3, 128, 64, generator=torch.Generator().manual_seed(0))})
        >>> sorted(r), all(0.0 <= v <= 1.0 for v in r.values())
        (['bev', 'logits', 'points'], True)
    """
    was_training = net.training
    net.eval()
    try:
        bev = net.bev_features(inputs)
        logits, points = net.decoder(bev)
    finally:
        net.train(was_training)
    return {"bev": input_dependence(bev.float()), "logits": input_dependence(logits[-1].float()),
            "points": input_dependence(points[-1].float())}
