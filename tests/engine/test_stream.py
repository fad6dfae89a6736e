"""The deterministic sample stream behind exact resume and rank sharding."""
import pytest
import torch

from geomap.engine.stream import StepBatchSampler


def test_each_epoch_is_a_permutation_seeded_like_distributed_sampler():
    n, b = 10, 5
    s = StepBatchSampler(n, b, steps=6, seed=7)
    flat = [i for batch in s for _, i in batch]
    for e in range(3):
        epoch = flat[e * n:(e + 1) * n]
        assert sorted(epoch) == list(range(n))
        assert epoch == torch.randperm(n, generator=torch.Generator().manual_seed(7 + e)).tolist()
    ks = [k for batch in s for k, _ in batch]
    assert ks == list(range(30))


def test_resume_yields_the_suffix():
    full = list(StepBatchSampler(7, 3, steps=9, seed=1))
    tail = list(StepBatchSampler(7, 3, steps=9, seed=1, start_step=4))
    assert tail == full[4:] and len(StepBatchSampler(7, 3, steps=9, start_step=4)) == 5


def test_ranks_are_disjoint_shards_of_one_stream():
    single = [pair for batch in StepBatchSampler(8, 2, steps=4, seed=0) for pair in batch]
    r0 = list(StepBatchSampler(8, 2, steps=2, seed=0, rank=0, world=2))
    r1 = list(StepBatchSampler(8, 2, steps=2, seed=0, rank=1, world=2))
    merged = [pair for a, b in zip(r0, r1) for pair in a + b]
    assert merged == single


def test_exception():
    with pytest.raises(ValueError, match="n: expected a dataset of at least one frame"):
        StepBatchSampler(0, 2, steps=3)
