"""AP_Chamfer's compiled loops against the NumPy functions they replace: bit for bit, edge cases included."""
from __future__ import annotations

import numpy as np
import pytest

from geomap.metrics import ChamferConfig, ChamferEvaluator, ap_chamfer, resample_polylines
from geomap.metrics import chamfer
from geomap.metrics import _chamfer_kernels as K
from tests.metrics import gen


def _polylines(seed, count=600):
    """Random polylines with repeated points, zero-length lines, 2-point lines, rounded coordinates."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        n = int(rng.integers(2, 25))
        p = np.cumsum(rng.normal(size=(n, 2)) * rng.choice([0.01, 1.0, 8.0]), 0) + rng.normal(size=2) * 20
        if rng.random() < 0.3:
            p[rng.integers(0, n)] = p[rng.integers(0, n)]  # a repeated point (zero-length segments)
        if rng.random() < 0.05:
            p[:] = p[0]  # a zero-length line
        out.append(np.round(p, 2))
    return out


def _flat(polys):
    lens = np.array([len(p) for p in polys], np.int64)
    return np.concatenate(polys), np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64), lens


@pytest.mark.parametrize("num", [2, 7, 100])
def test_resample_rows_equals_resample_polylines(num):
    polys = _polylines(0)
    pts, start, lens = _flat(polys)
    rows = np.arange(len(polys))[::-1].copy()  # any order of rows
    got = K.resample_rows(pts, start, lens, rows, num)
    np.testing.assert_array_equal(got, resample_polylines([polys[k] for k in rows], num=num))


def test_resample_rows_hand_made():
    pts = np.array([[0.0, 0.0], [0.0, 0.0], [3.0, 0.0], [5.0, 5.0], [5.0, 5.0]])
    got = K.resample_rows(pts, np.array([0, 3]), np.array([3, 2]), np.array([0, 1]), 4)
    assert got[0].tolist() == [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]  # the repeated start point
    assert got[1].tolist() == [[5.0, 5.0]] * 4  # a zero-length line: its point, everywhere


def test_raw_boxes():
    polys = _polylines(1)
    pts, start, lens = _flat(polys)
    want = np.array([[p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()] for p in polys])
    np.testing.assert_array_equal(K.raw_boxes(pts, start, lens), want)
    # the NumPy path, on instances with gaps between them (dropped short ones) and the last one at the end
    keep = np.arange(len(polys)) % 3 != 1
    keep[-1] = True
    inst = chamfer._Instances(pts, None, start[keep], lens[keep], None, None, None, None)
    np.testing.assert_array_equal(inst.boxes(), want[keep])


@pytest.mark.parametrize("n", [100, 37, 3])
def test_chunks_equal_numpy(n):
    R = resample_polylines(_polylines(2, 200), num=n)
    got = chamfer._chunks(R, K)
    want = chamfer._chunks(R, None)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype == np.float32
        np.testing.assert_array_equal(g, w)


@pytest.mark.parametrize("n", [100, 37])
def test_pair_bounds_and_minima(n):
    rng = np.random.default_rng(3)
    R = resample_polylines(_polylines(3, 400), num=n)
    ii, jj = rng.integers(0, len(R), 3000), rng.integers(0, len(R), 3000)
    ii[:50] = jj[:50]  # identical lines: distance 0
    Pc, Pr = K.chunks(R)
    exact, mins = np.empty(len(ii)), np.empty((len(ii), n))
    chamfer._chamfer_exact(R[ii], R[jj], exact, mins)  # the dense formula (cdist's arithmetic)
    lb = K.pair_lower_bounds(Pc, Pr, Pc, Pr, ii, jj)
    assert np.all(lb <= -exact + 1e-9)  # a lower bound of the Chamfer distance
    assert np.all(lb[:50] == 0.0)
    rows, cols = K.pair_minima(R, R, Pc, Pr, Pc, Pr, ii, jj)
    ab, ba = np.sqrt(rows), np.sqrt(cols)
    np.testing.assert_array_equal(-(ba.mean(-1) + ab.mean(-1)) / 2, exact)  # bit for bit
    np.testing.assert_array_equal(ab, mins)


def test_prefilter_kernel_equals_numpy():
    rng = np.random.default_rng(4)
    polys = _polylines(4, 300)
    R = resample_polylines(polys)
    G = resample_polylines([p + rng.normal(size=p.shape) * rng.choice([0.1, 1.0]) for p in polys])
    ii, jj = rng.integers(0, len(R), 2000), rng.integers(0, len(G), 2000)
    ii[:1000] = jj[:1000]  # near pairs, where the test decides
    mins = np.empty((len(ii), 100))
    chamfer._chamfer_exact(R[ii], G[jj], np.empty(len(ii)), mins)
    got = chamfer._prefilter_sure(R, G, ii, jj, mins, 2.0, kern=K)
    want = chamfer._prefilter_sure(R, G, ii, jj, mins, 2.0, kern=None)
    assert want.sum() > 200
    np.testing.assert_array_equal(got, want)  # (the kernel's lengths are summed in order: equal here)
    # a length within 1e-9 of the minimum counts as too short in the kernel (never a false "surely")
    line = resample_polylines([np.array([[0.0, 0.0], [5.0, 0.0]]), np.array([[0.0, 0.5], [5.0, 0.5]])])
    idx0, idx1 = np.array([0]), np.array([1])
    near = np.full((1, 100), 0.5)
    assert not chamfer._prefilter_sure(line, line, idx0, idx1, near, 2.0, kern=K)[0]
    assert chamfer._prefilter_sure(line, line, idx0, idx1, near, 2.0, min_len=4.9, kern=K)[0]


def test_match_groups_equals_match_group():
    rng = np.random.default_rng(6)
    thresholds = (0.5, 1.0, 1.5)
    groups = []
    for _ in range(300):
        d, ng = int(rng.integers(0, 30)), int(rng.integers(0, 6))
        scores = rng.choice([0.1, 0.5, 0.9], d) if rng.random() < 0.3 else rng.random(d)  # ties too
        best = np.where(rng.random(d) < 0.2, -np.inf, -rng.random(d) * 2)
        arg = rng.integers(0, max(ng, 1), d)
        groups.append((scores, best, arg, ng))
    start = np.concatenate([[0], np.cumsum([len(g[0]) for g in groups])]).astype(np.int64)
    scores = np.concatenate([g[0] for g in groups])
    order = np.concatenate([s + np.argsort(-g[0]) for s, g in zip(start, groups)]).astype(np.int64)
    tp, fp = K.match_groups(np.concatenate([g[1] for g in groups]), np.concatenate([g[2] for g in groups]),
                            order, start, np.array([g[3] for g in groups], np.int64), np.array(thresholds))
    assert len(scores) == tp.shape[1]
    for k, (sc, best, arg, ng) in enumerate(groups):
        want_tp, want_fp = chamfer._match_group(sc, best, arg, ng, thresholds)
        np.testing.assert_array_equal(tp[:, start[k]:start[k + 1]], want_tp)
        np.testing.assert_array_equal(fp[:, start[k]:start[k + 1]], want_fp)


@pytest.mark.parametrize("seed", [0, 1])
def test_metric_equal_without_kernels(seed):
    """The whole metric (every threshold and class) is the same number with and without numba."""
    frames = gen.make_frames(seed, 24, many=(seed == 1))
    cfg = ChamferConfig(skip_short_gt=True)
    fast = ap_chamfer(frames, evaluator=ChamferEvaluator(cfg, kernels=True))
    assert ap_chamfer(frames, evaluator=ChamferEvaluator(cfg, kernels=False)) == fast
    assert ap_chamfer(frames, cfg) == fast  # 24 frames: the NumPy path by default


def test_kernels_chosen_by_size(monkeypatch):
    calls = []
    monkeypatch.setattr(chamfer, "_load_kernels", lambda: calls.append(1) or K)
    frames = gen.make_frames(0, 4)
    ap_chamfer(frames)
    assert not calls  # below KERNEL_MIN_FRAMES
    monkeypatch.setattr(chamfer, "KERNEL_MIN_FRAMES", 4)
    ap_chamfer(frames)
    assert calls
    ap_chamfer(iter(frames[:2]))  # a stream of unknown length: the kernels
    assert len(calls) == 2
    for bad in ("yes", 1, 0):
        with pytest.raises(TypeError, match="kernels"):
            ChamferEvaluator(kernels=bad)
