"""AP_Chamfer: the fast metric against the slow spec reference, bit-exact resampling, quirk cases."""
from __future__ import annotations

import numpy as np
import pytest
import shapely

from geomap.classes import ClassTable
from geomap.data import MapFrame
from geomap.metrics import ChamferConfig, ChamferEvaluator, ap_chamfer, chamfer_scores, resample_polylines
from geomap.metrics.chamfer import _buffers, _chamfer_blocked, _chamfer_exact, _chunks, _prefilter_sure
from tests.metrics import gen
from tests.metrics import reference as ref


def vline(x, y0=0.0, y1=10.0, score=None, cls=0, n=2):
    pts = np.stack([np.full(n, x), np.linspace(y0, y1, n)], 1).tolist()
    return {"class": cls, "pts": pts} if score is None else {"class": cls, "pts": pts, "score": score}


def assert_same(a, b, tol=1e-9):
    assert list(a) == list(b)
    for k in a:
        assert a[k] == pytest.approx(b[k], abs=tol), k


class TestResample:
    def test_bit_exact_with_shapely(self):
        rng = np.random.default_rng(0)
        lines = []
        for _ in range(600):
            n = int(rng.integers(2, 40))
            p = np.cumsum(rng.normal(size=(n, 2)) * rng.choice([1e-3, 0.5, 10.0]), 0) + rng.uniform(-20, 20, 2)
            if rng.random() < 0.3:  # repeated points (zero-length segments)
                k = int(rng.integers(1, n))
                p[k] = p[k - 1]
            if rng.random() < 0.03:  # zero-length line
                p[:] = p[0]
            lines.append(p)
        got = resample_polylines(lines)
        for p, r in zip(lines, got):
            np.testing.assert_array_equal(r, ref.resample(p))  # bit for bit

    def test_padded_and_num(self):
        p = np.array([[[0.0, 0.0], [4.0, 0.0], [9.0, 9.0]], [[1.0, 1.0], [1.0, 3.0], [0.0, 0.0]]])
        r = resample_polylines(p, lengths=np.array([3, 2]), num=7)
        np.testing.assert_array_equal(r[0], ref.resample(p[0], 7))
        np.testing.assert_array_equal(r[1], ref.resample(p[1, :2], 7))

    def test_errors(self):
        with pytest.raises(ValueError, match="lengths"):
            resample_polylines(np.zeros((2, 3, 2)), lengths=np.array([1, 3]))
        with pytest.raises(ValueError, match=r"\(N, P, 2\)"):
            resample_polylines(np.zeros((2, 3)))


class TestScores:
    def test_exact_chamfer_equals_cdist(self):
        rng = np.random.default_rng(1)
        P = rng.normal(size=(20, 100, 2)) * 5
        G = P + rng.normal(size=(20, 100, 2))
        sc = np.empty(20)
        _chamfer_exact(P, G, sc)
        from scipy.spatial import distance
        for k in range(20):
            d = distance.cdist(P[k], G[k], "euclidean")
            assert sc[k] == -(d.min(-2).mean() + d.min(-1).mean()) / 2  # bit for bit

    def test_blocked_kernel_is_bit_exact(self):
        """Skipping distance blocks that cannot hold a minimum changes no bit of the result."""
        rng = np.random.default_rng(5)
        raw_p, raw_g = [], []
        for _ in range(400):
            g = np.cumsum(rng.normal(size=(int(rng.integers(2, 15)), 2)) * rng.choice([0.1, 1.0, 4.0]), 0)
            p = g[:: rng.choice([1, -1])] + rng.normal(size=(1, 2)) * rng.choice([0.1, 1.0, 3.0, 10.0])
            raw_p.append(p + rng.normal(size=p.shape) * rng.choice([0.05, 0.5, 2.0]))
            raw_g.append(g)
        P, G = resample_polylines(raw_p), resample_polylines(raw_g)
        a, am = np.empty(len(P)), np.empty((len(P), 100))
        b, bm = np.empty(len(P)), np.empty((len(P), 100))
        _chamfer_exact(P, G, a, am)
        Pc, Pr = _chunks(P)
        Gc, Gr = _chunks(G)
        _chamfer_blocked(P, G, Pc, Pr, Gc, Gr, b, bm)
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(am, bm)

    def test_full_score_matrix(self):
        a = resample_polylines([np.array([[0.0, 0.0], [0.0, 10.0]])])
        b = resample_polylines([np.array([[0.5, 0.0], [0.5, 10.0]]), np.array([[9.0, 0.0], [9.0, 10.0]])])
        s = chamfer_scores(a, b)
        assert s[0, 0] == pytest.approx(-0.5) and s[0, 1] == -100.0  # 9 m apart: buffers miss

    def test_surely_true_prefilter_is_sound(self):
        """Whenever the fast test says the buffers intersect, shapely agrees (adversarial pairs)."""
        rng = np.random.default_rng(2)
        raw_p, raw_g = [], []
        for _ in range(1500):
            g = np.cumsum(rng.normal(size=(int(rng.integers(2, 12)), 2)) * rng.choice([0.3, 1.5, 4.0]), 0)
            p = g[:: rng.choice([1, -1])] + rng.normal(size=(1, 2)) * rng.choice([0.5, 2.0, 3.5]) \
                + rng.normal(size=g.shape) * 0.3
            raw_p.append(p)
            raw_g.append(g)
        P, G = resample_polylines(raw_p), resample_polylines(raw_g)
        sc = np.empty(len(P))
        mins = np.empty((len(P), 100))
        _chamfer_exact(P, G, sc, mins)
        idx = np.arange(len(P))
        sure = _prefilter_sure(P, G, idx, idx, mins, 2.0)
        truth = shapely.intersects(_buffers(P, 2.0), _buffers(G, 2.0))
        assert sure.sum() > 300  # the test does decide most near pairs
        assert not np.any(sure & ~truth)


class TestAgainstReference:
    @pytest.mark.parametrize("seed", [0, 1, 2])
    def test_generated_frames(self, seed):
        frames = gen.make_frames(seed, 10, many=(seed == 1))
        assert_same(ap_chamfer(frames), ref.ap_chamfer_reference(frames), tol=0)

    @pytest.mark.slow
    def test_mapframes_workers_and_chunks(self):
        frames = gen.make_frames(9, 40)
        mf = [MapFrame.from_toolkit(f, i) for i, f in enumerate(frames)]
        a = ap_chamfer(mf)
        assert_same(a, ref.ap_chamfer_reference(frames), tol=0)
        assert_same(ap_chamfer(iter(frames), workers=2), a, tol=0)

    def test_dense_path_for_huge_thresholds(self):
        frames = gen.make_frames(4, 6)
        cfg = ChamferConfig(thresholds=(0.5, 150.0))
        assert_same(ap_chamfer(frames, cfg), ref.ap_chamfer_reference(frames, thresholds=(0.5, 150.0)), tol=0)

    def test_extended_classes(self):
        table = ClassTable.default().extended({3: ("stop_line", "line")})
        frames = gen.make_frames(6, 8, classes=(0, 1, 2, 3))
        a = ap_chamfer(frames, ChamferConfig(classes=table))
        b = ref.ap_chamfer_reference(frames, class_names=("divider", "ped_crossing", "boundary", "stop_line"))
        assert_same(a, b, tol=0)


class TestQuirks:
    def test_best_ground_truth_only(self):
        # p1 takes A; p2's best is A too (covered): a false positive although B is within 1 m
        f = {"gt": [vline(0.0), vline(1.0)], "dt": [vline(0.05, score=0.9), vline(0.4, score=0.8)]}
        r = ap_chamfer([f])
        assert r["divider@0.5"] == r["divider@1.0"] == r["divider@1.5"] == 0.5

    def test_prefilter_unscored_pair(self):
        # chamfer 1.3 m <= 1.5 m, but the flat-capped 2 m buffers of two collinear 0.2 m pieces
        # 1.2 m apart do not intersect: unscored (-100), a false positive
        f = {"gt": [vline(0.0, 0.0, 0.2)], "dt": [vline(0.0, 1.4, 1.6, score=0.9)]}
        P = resample_polylines([np.array(f["dt"][0]["pts"])])
        G = resample_polylines([np.array(f["gt"][0]["pts"])])
        sc = np.empty(1)
        _chamfer_exact(P, G, sc)
        assert sc[0] == pytest.approx(-1.3)
        assert chamfer_scores(P, G)[0, 0] == -100.0
        assert ap_chamfer([f])["divider@1.5"] == 0.0

    def test_prediction_with_exactly_100_points_is_not_resampled(self):
        pts = [[0.3, 0.0]] * 99 + [[0.3, 10.0]]  # 100 points, uneven: used as is by MapTR
        f = {"gt": [vline(0.0)], "dt": [{"class": 0, "pts": pts, "score": 0.9}]}
        r = ap_chamfer([f])
        assert_same(r, ref.ap_chamfer_reference([f]), tol=0)
        G = resample_polylines([np.array(f["gt"][0]["pts"])])[0]
        d = np.sqrt(((G[:, None] - np.array(pts)[None]) ** 2).sum(-1))
        cd = (d.min(0).mean() + d.min(1).mean()) / 2
        assert 1.0 < cd < 1.5
        assert (r["divider@0.5"], r["divider@1.0"], r["divider@1.5"]) == (0.0, 0.0, 1.0)
        clean = ap_chamfer([f], ChamferConfig(resample_exact_length=False))  # resampled: 0.3 m
        assert clean["divider@0.5"] == 1.0

    def test_float32_ap(self):
        # 3 ground truths, predictions TP, FP, TP: AP = 1/3 + 1/3 * 2/3 = 5/9, in float32 as MapTR
        f = {"gt": [vline(0.0), vline(5.0), vline(10.0)],
             "dt": [vline(0.0, score=0.9), vline(20.0, score=0.8), vline(5.0, score=0.7)]}
        r = ap_chamfer([f])
        assert r["divider@0.5"] == float(np.float32(1 / 3) + np.float32(1 / 3) * np.float32(2 / 3))
        assert r["divider@0.5"] != 5 / 9 and r["divider@0.5"] == pytest.approx(5 / 9, abs=1e-7)

    def test_class_without_ground_truth_counts_zero(self):
        r = ap_chamfer([{"gt": [vline(0.0)], "dt": [vline(0.0, score=0.5), vline(3.0, score=0.5, cls=1)]}])
        assert r["divider"] == 1.0 and r["ped_crossing"] == 0.0 and r["boundary"] == 0.0
        assert r["mAP"] == pytest.approx(1 / 3)

    def test_quicksort_accumulation_on_ties(self):
        # 60 frames with one tied-score prediction each, alternating hit / miss
        frames = [{"gt": [vline(0.0)], "dt": [vline(0.0 if i % 3 else 8.0, score=0.5)]} for i in range(60)]
        assert_same(ap_chamfer(frames), ref.ap_chamfer_reference(frames), tol=0)

    def test_curves(self):
        ev = ChamferEvaluator()
        ap_chamfer([{"gt": [vline(0.0)], "dt": [vline(0.1, score=0.5)]}], evaluator=ev)
        (rec, prec, t), *_ = ev.curves()["divider"]
        assert t == 0.5 and rec.tolist() == [1.0] and prec.tolist() == [1.0]


class TestException:
    def test_short_ground_truth(self):
        f = {"sample_token": "s1", "gt": [vline(0.0), {"class": 2, "pts": [[1.0, 1.0]]}], "dt": [vline(0.0, score=0.9)]}
        with pytest.raises(ValueError, match=r"frame 0 \(s1\), gt\[1\], field 'pts'.*skip_short_gt"):
            ap_chamfer([f])
        r = ap_chamfer([f], ChamferConfig(skip_short_gt=True))
        assert r["divider"] == 1.0 and r["boundary"] == 0.0

    def test_bad_input(self):
        with pytest.raises(ValueError, match="unknown class id 9"):
            ap_chamfer([{"gt": [{"class": 9, "pts": [[0, 0], [1, 1]]}], "dt": []}])
        with pytest.raises(ValueError, match="thresholds"):
            ChamferConfig(thresholds=(0.0, 1.0))
        with pytest.raises(ValueError, match="num_samples"):
            ChamferConfig(num_samples=1)
        with pytest.raises(TypeError, match="ChamferConfig"):
            ChamferEvaluator(config="x")
        with pytest.raises(ValueError, match="workers"):
            ap_chamfer([], workers=-1)
