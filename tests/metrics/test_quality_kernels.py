"""The compiled polyline-quality loops against the NumPy functions (the reference)."""
import numpy as np
import pytest

from geomap.metrics import quality
from geomap.metrics.quality import _element_stats, _resample_many, polyline_quality

qk = pytest.importorskip("geomap.metrics._quality_kernels")


def _polylines(rng, n=400):
    """Flat points of ``n`` random polylines with the degenerate cases: 0, 1 and 2 points,
    repeated points, zero-length elements, exact reversals, integer coordinates."""
    parts, lengths = [], []
    for k in range(n):
        L = int(rng.integers(0, 22))
        p = np.cumsum(rng.normal(size=(L, 2)), axis=0)
        if k % 5 == 0 and L > 2:
            p[1] = p[0]                     # a repeated point
        if k % 7 == 0 and L > 3:
            p[3] = p[1]                     # straight back
        if k % 11 == 0:
            p[:] = p[:1] if L else p         # zero length
        if k % 13 == 0:
            p = np.round(p)                  # integers: many ties
        parts.append(p)
        lengths.append(L)
    length = np.array(lengths, np.int64)
    start = np.concatenate([[0], np.cumsum(length)[:-1]]).astype(np.int64)
    return np.concatenate(parts).reshape(-1, 2), start, length


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("max_turn", [90.0, 30.0, 150.0])
def test_element_stats_equal_numpy(seed, max_turn):
    pts, start, length = _polylines(np.random.default_rng(seed))
    t_ref, j_ref, cv_ref = _element_stats(pts, start, length, max_turn)
    t, j, cv = qk.element_stats(pts, start, length, max_turn)
    np.testing.assert_array_equal(t, t_ref)
    np.testing.assert_array_equal(j, j_ref)
    np.testing.assert_allclose(cv, cv_ref, rtol=1e-12, atol=1e-15)  # NumPy sums pairwise
    assert np.array_equal(np.isnan(cv), np.isnan(cv_ref)) and np.isnan(cv_ref).any()


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("n", [2, 3, 20])
def test_resample_bit_equal_numpy(seed, n):
    pts, start, length = _polylines(np.random.default_rng(seed))
    keep = length >= 2
    ref = _resample_many(pts, start[keep], length[keep], n)
    got = qk.resample_many(pts, start[keep], length[keep], np.linspace(0.0, 1.0, n))
    np.testing.assert_array_equal(got, ref)


def test_hand_made_zigzag():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    turns, jagged, cv = qk.element_stats(pts, np.array([0]), np.array([6]), 90.0)
    # segments (1,0) (-1,0) (1,0) [zero dropped] (0,1): turns 180, 180, 90 -> 2 of 3 beyond 90
    assert (turns[0], jagged[0], cv[0]) == (3, 2, 0.0)


def test_polyline_quality_same_either_way(monkeypatch):
    from tests.metrics import gen

    frames = gen.make_frames(40, 6, many=True)
    monkeypatch.setattr(quality, "KERNEL_MIN_ELEMENTS", 0)
    fast = polyline_quality(frames)
    monkeypatch.setattr(quality, "KERNEL_MIN_ELEMENTS", 10 ** 9)
    slow = polyline_quality(frames)
    assert fast["pred"]["elements"] == slow["pred"]["elements"] > 100
    for side in ("pred", "gt"):
        assert fast[side]["jaggedness"] == slow[side]["jaggedness"]
        assert fast[side]["spacing_cv"] == pytest.approx(slow[side]["spacing_cv"], rel=1e-12)
        for name, v in fast[side]["per_class"].items():
            assert v["elements"] == slow[side]["per_class"][name]["elements"]
