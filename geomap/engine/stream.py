"""The training sample stream: a pure function of (seed, step), so resume is exact.

Sample counter ``k`` (0, 1, 2, ... over the whole run) maps to epoch ``k // n`` and position
``k % n`` of that epoch's permutation (``torch.randperm(n)`` seeded by ``seed + epoch``, the
same shuffle as :class:`torch.utils.data.DistributedSampler`). Step ``s`` on rank ``r`` of
``world`` processes uses counters ``(s * world + r) * B + i``: ranks see disjoint shards of
one global shuffle, as DistributedSampler would give them, and the stream restarts at any
step without replaying the data loader. The input noise of a sample is seeded by its ``k``.
"""
from __future__ import annotations

import torch
from torch.utils.data import Dataset, Sampler

from .inputs import InputBuilder, sample_seed

__all__ = ["StepBatchSampler", "TrainSamples", "collate_train"]


class StepBatchSampler(Sampler):
    """Yields, for each step from ``start_step`` to ``steps``, the batch's ``(k, index)`` pairs.

    Args:
        n: number of frames in the dataset.
        batch_size: samples per step and rank.
        steps: total number of steps of the run.
        seed: the run seed (shuffle of each epoch).
        start_step: first step to yield (a resumed run).
        rank: this process's rank; world: the number of processes.

    Example:
        >>> s = StepBatchSampler(4, 2, steps=3, seed=0)
        >>> [[i for _, i in b] for b in s]  # 3 steps of 2 samples over 4 frames
        [[0, 1], [3, 2], [1, 3]]
        >>> [[i for _, i in b] for b in StepBatchSampler(4, 2, steps=3, seed=0, start_step=2)]
        [[1, 3]]
    """

    def __init__(self, n: int, batch_size: int, steps: int, seed: int = 0, start_step: int = 0,
                 rank: int = 0, world: int = 1):
        if n <= 0:
            raise ValueError(f"n: expected a dataset of at least one frame, got {n}")
        self.n, self.batch_size, self.steps, self.seed = int(n), int(batch_size), int(steps), int(seed)
        self.start_step, self.rank, self.world = int(start_step), int(rank), int(world)
        self._perm_epoch, self._perm = None, None

    def _index(self, k: int) -> int:
        epoch = k // self.n
        if epoch != self._perm_epoch:
            g = torch.Generator().manual_seed(self.seed + epoch)
            self._perm, self._perm_epoch = torch.randperm(self.n, generator=g).tolist(), epoch
        return self._perm[k % self.n]

    def batch(self, step: int) -> list[tuple[int, int]]:
        """The ``(k, index)`` pairs of ``step`` on this rank."""
        base = (step * self.world + self.rank) * self.batch_size
        return [(k, self._index(k)) for k in range(base, base + self.batch_size)]

    def __iter__(self):
        for step in range(self.start_step, self.steps):
            yield self.batch(step)

    def __len__(self) -> int:
        return max(0, self.steps - self.start_step)


class TrainSamples(Dataset):
    """A map dataset whose items also carry the network input, seeded by the counter ``k``.

    Args:
        dataset: a :class:`geomap.data.MapDataset` (items are dicts with ``"frame"``).
        builder: the :class:`~geomap.engine.inputs.InputBuilder`.
        seed: the run seed.
        inputs: optional prebuilt inputs, ``inputs[i]`` the input of frame ``i`` whatever ``k``
            (a :class:`geomap.data.rendered.RenderedDataset`).

    ``samples[(k, i)]`` is ``dataset[i]`` plus ``"input"`` built with seed
    ``sample_seed(seed, k)`` (or ``inputs[i]``); ``samples[i]`` (an int) uses ``k = i`` (validation).
    """

    def __init__(self, dataset, builder: InputBuilder, seed: int = 0, inputs=None):
        self.dataset, self.builder, self.seed, self.inputs = dataset, builder, int(seed), inputs

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key):
        k, i = key if isinstance(key, tuple) else (key, key)
        get = getattr(self.dataset, "get", None)  # MapDataset: a fresh draw of random variants per k
        item = dict(get(i, seed=sample_seed(self.seed, k)) if get is not None else self.dataset[i])
        item["input"] = self.builder.sample(item["frame"], sample_seed(self.seed, k)) if self.inputs is None \
            else self.inputs[i]
        return item


def collate_train(items: list[dict]) -> tuple[dict, dict]:
    """``(inputs, targets)``: stacked input tensors and :func:`geomap.data.collate_maps` targets."""
    from geomap.data import collate_maps

    inputs = InputBuilder.collate([it["input"] for it in items])
    targets = collate_maps([{k: v for k, v in it.items() if k != "input"} for it in items])
    return inputs, targets
