"""Timing helpers shared by the benchmark scripts (imported as ``_timing``: the scripts run as
``python benchmarks/<name>.py``, which puts this folder on ``sys.path``)."""
from __future__ import annotations

import time


def criterion_backward_times(criterion, outputs: dict, targets: dict, repeats: int, sync) -> list[float]:
    """Seconds of ``repeats`` criterion forward + backward calls on detached copies of ``outputs``.

    The network outputs become leaves, so the time is what the recipe's matching and losses
    cost, without the network's own forward and backward (the same for every recipe).

    Args:
        criterion: a ``SetCriterion``.
        outputs: the network's outputs (lists of tensors per decoder layer, or tensors).
        targets: the collated targets on the outputs' device.
        repeats: how many calls.
        sync: called before and after each timed call (``torch.cuda.synchronize`` on a GPU).

    Returns:
        One wall time per call.

    Example:
        >>> import torch
        >>> from geomap.model import SetCriterion, get_recipe
        >>> p = torch.rand(1, 4, 2)
        >>> tgt = {"labels": [torch.tensor([2])], "points": [p], "perms": [p[:, None]],
        ...        "perm_mask": [torch.tensor([[True]])]}
        >>> out = {"logits": [torch.zeros(1, 2, 3)], "points": [torch.rand(1, 2, 4, 2)]}
        >>> len(criterion_backward_times(SetCriterion(get_recipe("maptr")), out, tgt, 2, lambda: None))
        2
    """
    times = []
    for _ in range(repeats):
        leaves = {k: (v.detach().requires_grad_(True) if hasattr(v, "detach")
                      else [t.detach().requires_grad_(True) for t in v]) for k, v in outputs.items()}
        sync()
        t0 = time.perf_counter()
        loss, _ = criterion(leaves, targets)
        loss.backward()
        sync()
        times.append(time.perf_counter() - t0)
    return times
