"""Timing helpers shared by the benchmark scripts (imported as ``_timing``: the scripts run as
``python benchmarks/<name>.py``, which puts this folder on ``sys.path``)."""
from __future__ import annotations

import time


def _leaves(outputs: dict) -> dict:
    """Detached copies of the outputs (tensors or lists of tensors) that require grad."""
    return {k: (v.detach().requires_grad_(True) if hasattr(v, "detach")
                else [t.detach().requires_grad_(True) for t in v]) for k, v in outputs.items()}


def _flat(d: dict) -> list:
    return [t for v in d.values() for t in (v if isinstance(v, (list, tuple)) else [v])]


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
        leaves = _leaves(outputs)
        sync()
        t0 = time.perf_counter()
        loss, _ = criterion(leaves, targets)
        loss.backward()
        sync()
        times.append(time.perf_counter() - t0)
    return times


class TimedCriterion:
    """A criterion wrapper that times the criterion's forward and backward inside a training step.

    Each call runs the criterion on detached leaf copies of the network outputs and
    back-propagates its loss to them (timed, appended to :attr:`times`), then returns
    ``loss + s - s.detach()`` with ``s = sum(outputs * dloss/doutputs)``: the same value, and its
    backward gives the network exactly the criterion's gradient. The rest of the step (network
    forward, the network part of the backward, the optimizer) is then the network time.

    Args:
        criterion: a ``SetCriterion`` (called as ``criterion(outputs, targets)``).
        sync: called before and after the timed part (``torch.cuda.synchronize`` on a GPU).

    Example:
        >>> import torch
        >>> from geomap.model import SetCriterion, get_recipe
        >>> timed, p = TimedCriterion(SetCriterion(get_recipe("maptr"))), torch.rand(1, 4, 2)
        >>> w = torch.zeros(1, 2, 3, requires_grad=True)  # a "network" parameter
        >>> loss, _ = timed({"logits": [w * 1.0], "points": [torch.rand(1, 2, 4, 2)]}, {
        ...     "labels": [torch.tensor([2])], "points": [p], "perms": [p[:, None]], "perm_mask": [torch.tensor([[True]])]})
        >>> loss.backward()
        >>> len(timed.times), w.grad.shape
        (1, torch.Size([1, 2, 3]))
    """

    def __init__(self, criterion, sync=lambda: None):
        self.criterion, self.sync, self.times = criterion, sync, []

    def __call__(self, outputs: dict, targets: dict):
        leaves = _leaves(outputs)
        self.sync()
        t0 = time.perf_counter()
        loss, terms = self.criterion(leaves, targets)
        loss.backward()
        self.sync()
        self.times.append(time.perf_counter() - t0)
        surrogate = loss.new_zeros(())
        for o, leaf in zip(_flat(outputs), _flat(leaves)):
            if leaf.grad is not None and o.requires_grad:
                surrogate = surrogate + (o * leaf.grad).sum()
        return loss.detach() + surrogate - surrogate.detach(), terms

    def __getattr__(self, name):
        return getattr(self.criterion, name)
