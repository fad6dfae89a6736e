"""AP_raster: the fast metric against the slow spec reference, and hand-computed quirk cases."""
from __future__ import annotations

import numpy as np
import pytest

from geomap.classes import ClassTable
from geomap.data import MapElement, MapFrame
from geomap.metrics import RasterConfig, RasterEvaluator, ap_raster, raster_summary
from tests.metrics import gen
from tests.metrics import reference as ref


PX = 0.125


def vline(col, score=None, cls=0, y0=-10.0, y1=10.0):
    """A vertical line at an exact pixel column of the 480 x 240 canvas."""
    x = -15.0 + col * PX
    pts = [[x, y0], [x, y1]]
    return {"class": cls, "pts": pts} if score is None else {"class": cls, "pts": pts, "score": score}


def assert_same(a, b, tol=1e-9):
    assert list(a) == list(b)
    for fam in a:
        assert list(a[fam]) == list(b[fam]), fam
        for k in a[fam]:
            assert a[fam][k] == pytest.approx(b[fam][k], abs=tol), (fam, k)


class TestAgainstReference:
    @pytest.mark.parametrize("seed", [0, 1, 2])
    def test_generated_frames(self, seed):
        frames = gen.add_single_point_gts(gen.make_frames(seed, 10, many=(seed == 1)), seed)
        assert_same(ap_raster(frames), ref.ap_raster_reference(frames))

    def test_mapframe_input_and_workers(self):
        frames = gen.make_frames(7, 8)
        mf = [MapFrame.from_toolkit(f, i) for i, f in enumerate(frames)]
        a = ap_raster(mf)
        assert_same(a, ref.ap_raster_reference(frames))
        assert_same(ap_raster(iter(frames), workers=2), a, tol=0)

    def test_extended_classes(self):
        table = ClassTable.default().extended({3: ("stop_line", "line"), 4: ("carpark", "polygon")})
        frames = gen.make_frames(11, 8, classes=(0, 1, 2, 3, 4))
        for fr in frames:  # class 4 is a polygon: give it rings
            for e in fr["gt"] + fr["dt"]:
                if e["class"] == 4:
                    e["pts"] = gen._crossing(np.random.default_rng(len(e["pts"]))).tolist()
        a = ap_raster(frames, RasterConfig(classes=table))
        b = ref.ap_raster_reference(frames, line_classes={"divider": 0, "boundary": 2, "stop_line": 3},
                                    polygon_classes={"ped_crossing": 1, "carpark": 4})
        assert_same(a, b)
        assert "AP,0.25:0.50,stop_line,100" in a["line"] and "Frame mIoU,carpark" in a["polygon"]

    def test_other_canvas_and_thresholds(self):
        frames = gen.make_frames(5, 6)
        cfg = RasterConfig(height=200, width=100, dilation_line=3, dilation_polygon=1,
                           iou_thresholds_line=(0.3, 0.5), iou_thresholds_polygon=(0.5, 0.9))
        a = ap_raster(frames, cfg)
        # the reference takes one dilation for both families: check each family against its run
        bl = ref.ap_raster_reference(frames, height=200, width=100, dil=3, line_thrs=np.array([0.3, 0.5]),
                                     poly_thrs=np.array([0.5, 0.9]))
        bp = ref.ap_raster_reference(frames, height=200, width=100, dil=1, line_thrs=np.array([0.3, 0.5]),
                                     poly_thrs=np.array([0.5, 0.9]))
        assert_same({"line": a["line"]}, {"line": bl["line"]})
        assert_same({"polygon": a["polygon"]}, {"polygon": bp["polygon"]})


class TestQuirks:
    def test_round_half_to_even(self):
        # gt at column 120.5 -> 120, prediction at 121.5 -> 122 (half up would give 121 and 122):
        # dilated 5 px wide they share 3 of 7 columns, IoU 3/7 = 0.4286: matched at 0.25..0.40 only
        f = {"gt": [vline(120.5)], "dt": [vline(121.5, 0.9)]}
        r = ap_raster([f])["line"]
        assert r["AP,0.25:0.50,divider,100"] == pytest.approx(4 / 6)
        # precision is tp / (tp + fp + eps): a perfect point is 1 - 1.1e-16, as in the toolkit
        assert r["AP,0.25,divider,100"] == pytest.approx(1.0, abs=1e-15) and r["AP,0.50,divider,100"] == 0.0
        assert r["Frame mIoU,divider"] == pytest.approx(3 / 7)

    def test_ties_go_to_the_later_ground_truth(self):
        # A at column 100, B at 104; p1 at 102 has IoU 3/7 with both (tie): the toolkit's `<`
        # gives it B (the later), so p2 (= A) still finds A: recall 1 at 0.25..0.40, 1/2 above.
        f = {"gt": [vline(100), vline(104)], "dt": [vline(102, 0.9), vline(100, 0.8)]}
        r = ap_raster([f])["line"]
        assert r["AR,0.25:0.50,divider,100"] == pytest.approx((4 * 1 + 2 * 0.5) / 6)

    def test_sampling_stops_at_the_last_recall(self):
        # 2 ground truths, 1 correct prediction: precision 1 on recall points 0..0.50 (51 of
        # 101), 0 on the rest
        f = {"gt": [vline(40), vline(200)], "dt": [vline(40, 0.7)]}
        r = ap_raster([f])["line"]
        assert r["AP,0.25:0.50,divider,100"] == pytest.approx(51 / 101)
        assert r["AR,0.25:0.50,divider,100"] == pytest.approx(0.5)

    def test_score_floor_and_short_predictions(self):
        f = {"gt": [vline(40)], "dt": [vline(40, 0.0499), {"class": 0, "pts": [[0.0, 0.0]], "score": 0.9}]}
        r = ap_raster([f])["line"]
        assert r["AP,0.25:0.50,divider,100"] == 0.0
        f["dt"].append(vline(40, 0.05))  # exactly at the floor: kept
        assert ap_raster([f])["line"]["AP,0.25:0.50,divider,100"] == pytest.approx(1.0)

    def test_single_point_ground_truth_opencv(self):
        # a 1-point line draws nothing in OpenCV (so it can never be matched); a 1-point polygon
        # is a dot (5 x 5 after dilation), matched by a 2-point degenerate prediction
        pt = [[0.0, 0.0]]
        line = ap_raster([{"gt": [{"class": 0, "pts": pt}], "dt": [{"class": 0, "pts": pt * 2, "score": 0.9}]}])
        poly = ap_raster([{"gt": [{"class": 1, "pts": pt}], "dt": [{"class": 1, "pts": pt * 2, "score": 0.9}]}])
        assert line["line"]["AP,0.25:0.50,divider,100"] == 0.0
        assert poly["polygon"]["AP,0.50:0.75,ped_crossing,100"] == pytest.approx(1.0)

    def test_absent_classes_and_pooled_all(self):
        r = ap_raster([{"gt": [vline(40)], "dt": [vline(40, 0.9)]}])
        assert r["line"]["AP,0.25:0.50,boundary,100"] == -1 and r["line"]["Frame mIoU,boundary"] == -1
        assert r["line"]["AP,0.25:0.50,all,100"] == pytest.approx(1.0)  # -1 entries excluded
        assert r["polygon"]["AP,0.50:0.75,ped_crossing,100"] == -1
        # both present: "all" pools the classes (equal to their mean)
        f = {"gt": [vline(40), vline(200, cls=2)], "dt": [vline(40, 0.9), vline(120, 0.8, cls=2)]}
        r = ap_raster([f])["line"]
        assert r["AP,0.25:0.50,divider,100"] == pytest.approx(1.0) and r["AP,0.25:0.50,boundary,100"] == 0.0
        assert r["AP,0.25:0.50,all,100"] == pytest.approx(0.5)

    def test_frame_miou_counts_frames_with_either_side(self):
        frames = [{"gt": [vline(120)], "dt": [vline(122, 0.9)]},  # 3/7
                  {"gt": [vline(60)], "dt": []},                   # gt only: 0
                  {"gt": [], "dt": []}]                            # neither: not counted
        r = ap_raster(frames)["line"]
        assert r["Frame mIoU,divider"] == pytest.approx((3 / 7 + 0) / 2)

    def test_max_det_cut_is_stable(self):
        # 101 equal-score predictions: the stable sort keeps file order, the 101st (the only one
        # that matches) is cut at maxDet 100
        dts = [vline(10, 0.5) for _ in range(100)] + [vline(200, 0.5)]
        r = ap_raster([{"gt": [vline(200)], "dt": dts}])["line"]
        assert r["AR,0.25:0.50,divider,100"] == 0.0

    def test_layout_and_summary(self):
        r = ap_raster([{"gt": [vline(40), vline(100, cls=2)], "dt": [vline(40, 0.9)]}])
        assert list(r) == ["line", "polygon"]
        assert list(r["line"])[:3] == ["AP,0.25:0.50,all,100", "AP,0.25:0.50,divider,100", "AP,0.25:0.50,boundary,100"]
        assert list(r["polygon"]) == ["AP,0.50:0.75,ped_crossing,100", "AP,0.50,ped_crossing,100",
                                      "AP,0.75,ped_crossing,100", "AR,0.50:0.75,ped_crossing,1",
                                      "AR,0.50:0.75,ped_crossing,10", "AR,0.50:0.75,ped_crossing,100",
                                      "Frame mIoU,ped_crossing"]
        s = raster_summary(r)
        assert list(s) == ["divider", "boundary", "mean"]
        assert s["divider"] == pytest.approx(1.0) and s["boundary"] == 0.0 and s["mean"] == pytest.approx(0.5)

    def test_evaluator_curves(self):
        ev = RasterEvaluator()
        ap_raster([{"gt": [vline(40)], "dt": [vline(40, 0.9)]}], evaluator=ev)
        rec, prec, thr = ev.curves()["line"]["divider"]
        assert rec.shape == (101,) and prec.shape == (6, 101) and np.allclose(prec, 1.0)


class TestException:
    def test_unknown_class(self):
        with pytest.raises(ValueError, match=r"frame 1, dt\[0\], field 'class': unknown class id 7"):
            ap_raster([{"gt": [], "dt": []}, {"gt": [], "dt": [{"class": 7, "pts": [[0, 0], [1, 1]], "score": 1}]}])

    def test_nan_and_missing_score(self):
        with pytest.raises(ValueError, match=r"frame 0, gt\[0\]"):
            ap_raster([{"gt": [{"class": 0, "pts": [[0, 0], [np.nan, 1]]}], "dt": []}])
        with pytest.raises(ValueError, match=r"frame 0 \(tok\), dt\[0\]: missing field 'score'"):
            ap_raster([{"sample_token": "tok", "gt": [], "dt": [{"class": 0, "pts": [[0, 0], [1, 1]]}]}])

    def test_bad_config_and_args(self):
        with pytest.raises(ValueError, match="dilation_line"):
            RasterConfig(dilation_line=-1)
        with pytest.raises(ValueError, match="max_dets"):
            RasterConfig(max_dets=(0,))
        with pytest.raises(ValueError, match="workers"):
            ap_raster([], workers=0)
        with pytest.raises(TypeError, match="single frame"):
            ap_raster({"gt": [], "dt": []})
        with pytest.raises(ValueError, match="line_query"):
            ap_raster([{"gt": [vline(40)], "dt": []}], RasterConfig(line_query=(("AP", "all", "nope", 100),)))
        with pytest.raises(ValueError, match=r"gt\[0\]: field 'pts': expected coordinates within \+-1e\+06 m"):
            ap_raster([{"gt": [{"class": 0, "pts": [[0, 0], [1e12, 0]]}], "dt": []}])
        with pytest.raises(ValueError, match="too far off the canvas"):  # 1e6 m at 2048 px/m
            ap_raster([{"gt": [{"class": 0, "pts": [[0, 0], [1e6, 0]]}], "dt": []}],
                      RasterConfig(x_range=(-1.0, 1.0), height=480, width=4096))
