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

__all__ = ["StepBatchSampler", "TrainSamples", "collate_train", "dense_truth", "DENSE_KEYS"]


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

        truth_stride: with a feature stride, items also carry the dense camera targets at that
            stride (:func:`dense_truth`): ``"pv_seg"``, ``"depth"`` and ``"dense_valid"``.

    ``samples[(k, i)]`` is ``dataset[i]`` plus ``"input"`` built with seed
    ``sample_seed(seed, k)`` (or ``inputs[i]``); ``samples[i]`` (an int) uses ``k = i`` (validation).
    """

    def __init__(self, dataset, builder: InputBuilder, seed: int = 0, inputs=None, truth_stride: int | None = None):
        self.dataset, self.builder, self.seed, self.inputs = dataset, builder, int(seed), inputs
        self.truth_stride = truth_stride

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key):
        k, i = key if isinstance(key, tuple) else (key, key)
        get = getattr(self.dataset, "get", None)  # MapDataset: a fresh draw of random variants per k
        item = dict(get(i, seed=sample_seed(self.seed, k)) if get is not None else self.dataset[i])
        if self.truth_stride is not None:
            source = (self.inputs, i) if self.inputs is not None else None
            item["input"], dense = dense_truth(self.builder, item["frame"], sample_seed(self.seed, k),
                                               self.truth_stride, rendered=source)
            item.update(dense)
            return item
        item["input"] = self.builder.sample(item["frame"], sample_seed(self.seed, k)) if self.inputs is None \
            else with_ground_height(self.builder, item["frame"], self.inputs, i, self.inputs[i])
        return item


def with_ground_height(builder: InputBuilder, frame, rendered, i: int, inputs: dict) -> dict:
    """A rendered sample's inputs plus ``ground_height`` when the builder asks for it: the
    true relief recomputed from the sample's seed (:meth:`InputBuilder.ground_heights`), or the
    LiDAR-measured ground (``ground_source='lidar'``) that the render stored, or measured here
    from the stored sweep (:meth:`InputBuilder.lidar_ground`)."""
    if not builder.ground_height or "images" not in inputs:
        return inputs
    if builder.ground_source == "lidar":
        if "ground_height" in inputs:
            return inputs
        if "points" not in inputs:
            raise ValueError(f"rendered: sample {i} has neither a stored 'ground_height' nor LiDAR 'points' to "
                             f"measure the ground from (ground_source 'lidar'); render the folder with the config "
                             f"of model.lifting.pixel_surface=lidar")
        return {**inputs, "ground_height": builder.lidar_ground(inputs["points"])}
    return {**inputs, "ground_height": builder.ground_heights(frame, rendered.seed(i))}


def dense_truth(builder: InputBuilder, frame, seed: int, stride: int, *, rendered=None) -> tuple[dict, dict]:
    """One sample's inputs and its dense camera targets at the feature ``stride``.

    The perspective-view masks and depth of the synthetic views (rendered now, or read from a
    rendered folder with the truth it stored) go through the images' training resize + crop
    (recomputed from the sample's seed, :meth:`InputBuilder.augmentation`;
    :func:`geomap.data.rendered.crop_truth`), then to the feature grid
    (:func:`geomap.model.dense.pv_seg_targets`, :func:`~geomap.model.dense.cell_min_depth`). A
    real camera sample (no rendered views) gets its truth projected with its own calibration
    (:func:`geomap.data.rendered.real_view_truth`: its map on the flat ground, its LiDAR sweep's
    depth where it has one). A sample without camera truth at all gets empty targets and
    ``dense_valid`` False: its dense losses are masked out.

    Args:
        builder: the run's :class:`InputBuilder` (camera or fusion option).
        frame: the sample's frame.
        seed: its sample seed (ignored with ``rendered``: the render's seed is used).
        stride: the feature stride (``model.backbone.neck_stride``).
        rendered: ``(RenderedDataset, index)`` to read the sample from, or ``None``.

    Returns:
        ``(inputs, {"pv_seg": (C, K, h', w') bool, "depth": (C, h', w') float32 (inf: none),
        "dense_valid": bool tensor ()})``.

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> from geomap.render import Canvas
        >>> b = InputBuilder("camera", Canvas().resized(32, 16), image_size=(32, 56))
        >>> x, t = dense_truth(b, MapFrame(gt=[MapElement(0, [[0.0, -30.0], [0.0, 30.0]])]), 1, 16)
        >>> t["pv_seg"].shape, t["depth"].shape, bool(t["dense_valid"]), bool(t["pv_seg"][0, 0].any())
        (torch.Size([6, 3, 2, 4]), torch.Size([6, 2, 4]), True, True)
    """
    from geomap.data.rendered import crop_truth, view_truth
    from geomap.model.dense import cell_min_depth, pv_seg_targets

    truth, crop = None, None
    if rendered is not None:
        ds, i = rendered
        rec = ds.get(i, truth=True)
        inputs = with_ground_height(builder, frame, ds, i, {k: v for k, v in rec.items() if k not in ("depth", "pv_mask")})
        if "pv_mask" in rec:
            truth, crop = {"depth": rec["depth"], "pv_mask": rec["pv_mask"]}, builder.augmentation(ds.seed(i))[1]
    else:
        views: dict = {}
        inputs = builder.sample(frame, seed, views=views)
        if views:
            truth, crop = view_truth(builder, frame, views), views.get("crop")
    if "images" not in inputs:
        raise ValueError(f"builder: dense camera targets need camera images (option 'camera' or 'fusion'), "
                         f"got option {builder.option!r}")
    C, _, h, w = inputs["images"].shape
    if truth is None:  # a real sample: no rendered truth, masked out of the dense losses
        hc, wc = -(-h // stride), -(-w // stride)
        return inputs, {"pv_seg": torch.zeros(C, len(builder.classes.ids), hc, wc, dtype=torch.bool),
                        "depth": torch.full((C, hc, wc), float("inf")), "dense_valid": torch.tensor(False)}
    truth = crop_truth(truth, crop, (h, w))
    return inputs, {"pv_seg": pv_seg_targets(truth["pv_mask"], stride),
                    "depth": cell_min_depth(truth["depth"][:, 0], stride), "dense_valid": torch.tensor(True)}


def collate_train(items: list[dict]) -> tuple[dict, dict]:
    """``(inputs, targets)``: stacked input tensors and :func:`geomap.data.collate_maps` targets
    (plus the stacked dense camera targets :data:`DENSE_KEYS`, when the items have them, and
    the inputs' ``ground_height``, when they have it)."""
    from geomap.data import collate_maps

    inputs = InputBuilder.collate([it["input"] for it in items])
    targets = collate_maps([{k: v for k, v in it.items() if k not in ("input",) + DENSE_KEYS} for it in items])
    for key in DENSE_KEYS:  # the dense camera targets (TrainSamples with truth_stride), stacked
        if key in items[0]:
            targets[key] = torch.stack([it[key] for it in items])
    if "ground_height" in inputs:  # the true ground: an input of the oracle lift, a target of the learned one
        targets["ground_height"] = inputs["ground_height"]
    return inputs, targets


DENSE_KEYS = ("pv_seg", "depth", "dense_valid")
"""The dense camera targets of a training item / batch (:func:`dense_truth`)."""
