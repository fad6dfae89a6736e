"""Polyline quality (jaggedness, spacing CV) on hand-made lines with known answers."""
import math

import numpy as np
import pytest

from geomap.data import MapElement, MapFrame
from geomap.metrics import jaggedness, polyline_quality, spacing_cv, turning_angles


def test_turning_angles_known():
    # straight, 90 left, 135 right, reversal
    pts = [[0, 0], [1, 0], [2, 0], [2, 1], [3, 0], [2, 0]]
    np.testing.assert_allclose(turning_angles(pts), [0.0, 90.0, 135.0, 135.0], atol=1e-12)
    assert turning_angles([[0, 0], [1, 0], [0, 0]]).tolist() == [180.0]
    assert turning_angles([[0, 0], [1, 0]]).size == 0


def test_zigzag_and_straight():
    n = 20
    straight = np.stack([np.zeros(n), np.linspace(-10, 10, n)], 1)
    assert jaggedness(straight) == 0.0 and spacing_cv(straight) == pytest.approx(0.0, abs=1e-12)
    # back-and-forth along a line: every interior point reverses (turn 180 > 90)
    back = np.stack([np.zeros(n), np.where(np.arange(n) % 2, 1.0, 0.0) + 0.01 * np.arange(n)], 1)
    assert jaggedness(back) == 1.0
    # a gentle sideways zig-zag (+-0.2 m every 1 m): turns about 43.6 deg, not jagged at 90
    side = np.stack([np.where(np.arange(n) % 2, 0.2, -0.2), np.arange(n, dtype=float)], 1)
    assert jaggedness(side) == 0.0 and jaggedness(side, max_turn=40.0) == 1.0
    np.testing.assert_allclose(turning_angles(side), 2 * math.degrees(math.atan(0.4)), atol=1e-9)


def test_spacing_cv_known():
    # lengths 1, 1, 2, 4: mean 2, population std sqrt(1.5)
    pts = [[0, 0], [1, 0], [2, 0], [4, 0], [8, 0]]
    assert spacing_cv(pts) == pytest.approx(math.sqrt(1.5) / 2, rel=1e-12)
    # repeated points are dropped, not zero-length segments
    assert spacing_cv([[0, 0], [1, 0], [1, 0], [2, 0]]) == 0.0
    assert math.isnan(spacing_cv([[1, 1], [1, 1]])) and math.isnan(jaggedness([[0, 0], [1, 0]]))


def test_polyline_quality_frames():
    line = [[0.0, -10.0], [0.0, 10.0]]
    # one jagged prediction (all 4 of its interior points reverse), one straight, one below 0.3
    jag = [[0, 0], [0, 2], [0, 1], [0, 3], [0, 2.5], [0, 4]]
    dt = [MapElement(0, jag, 0.9), MapElement(0, [[1, 0], [1, 1], [1, 2]], 0.5),
          MapElement(0, [[5, 0], [5, 1], [5, 0]], 0.29)]
    f = MapFrame(gt=[MapElement(0, line)], dt=dt)
    q = polyline_quality([f])
    # pooled over interior points: 4 reversals of the jagged one + 0 of the straight one, 4 + 1 points
    assert q["pred"]["elements"] == 2 and q["pred"]["jaggedness"] == pytest.approx(4 / 5)
    lengths = np.array([2, 1, 2, 0.5, 1.5])
    assert q["pred"]["spacing_cv"] == pytest.approx((lengths.std() / lengths.mean() + 0.0) / 2)
    # the ground truth is resampled to the predictions' most common point count (here 6 and 3: tie
    # resolved to one of them) and is straight: the floor is 0
    assert q["gt"]["elements"] == 1 and q["gt"]["jaggedness"] == 0.0 and q["gt"]["spacing_cv"] < 1e-12
    assert polyline_quality([f], score_threshold=0.2)["pred"]["elements"] == 3
    assert polyline_quality([f], gt_points=0)["gt"]["elements"] == 1


def test_polyline_quality_per_class():
    """A square crossing (four 90-degree corners: none counts) and a reversing boundary."""
    square = [[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]]
    back = [[5, 0], [5, 2], [5, 1]]
    f = MapFrame(gt=[MapElement(1, square)], dt=[MapElement(1, square, 0.9), MapElement(2, back, 0.8)])
    q = polyline_quality([f])
    per = q["pred"]["per_class"]
    assert per["ped_crossing"]["jaggedness"] == 0.0 and per["ped_crossing"]["elements"] == 1
    assert per["boundary"]["jaggedness"] == 1.0 and per["boundary"]["elements"] == 1
    assert per["divider"]["elements"] == 0 and np.isnan(per["divider"]["jaggedness"])
    assert q["pred"]["jaggedness"] == pytest.approx(1 / 4)  # pooled: 1 reversal over 3 + 1 interior points
    assert q["gt"]["per_class"]["ped_crossing"]["elements"] == 1


def test_exceptions():
    with pytest.raises(ValueError, match=r"points: expected an array of shape \(P, 2\)"):
        turning_angles([1, 2, 3])
    with pytest.raises(ValueError, match="points: expected finite"):
        spacing_cv([[0, 0], [np.nan, 1]])
    with pytest.raises(ValueError, match="max_turn: expected degrees in"):
        polyline_quality([], max_turn=180)
    with pytest.raises(TypeError, match="score_threshold: expected a number"):
        polyline_quality([], score_threshold="0.3")
    q = polyline_quality([])
    assert math.isnan(q["pred"]["jaggedness"]) and q["gt"]["elements"] == 0


def test_eval_cli_prints_quality(tmp_path, capsys):
    import json

    from geomap.cli import main

    f = {"gt": [{"class": 0, "pts": [[0.0, -10.0], [0.0, 10.0]]}],
         "dt": [{"class": 0, "pts": [[0, 0], [0, 2], [0, 1], [0, 3]], "score": 0.9}]}
    p = tmp_path / "f.json"
    p.write_text(json.dumps([f]))
    assert main(["eval", "chamfer", str(p), "--quiet"]) == 0
    line = [s for s in capsys.readouterr().out.splitlines() if s.startswith("polyline quality")]
    assert line and "jaggedness 1.000 / 0.000" in line[0]


def test_batched_figures_equal_the_per_element_loop():
    # polyline_quality computes all elements of a point count at once; the scalar functions are the reference
    rng = np.random.default_rng(0)
    frames, preds = [], []
    for _ in range(12):
        dt = []
        for _ in range(rng.integers(0, 9)):
            n = int(rng.choice([1, 2, 3, 5, 20]))
            p = rng.normal(size=(n, 2)).round(1)  # rounding makes repeated points
            if n > 3 and rng.random() < 0.5:
                p[1:3] = p[1]  # a zero-length segment
            if rng.random() < 0.1:
                p[:] = p[0]  # all points equal
            s = float(rng.random())
            dt.append({"class": int(rng.integers(0, 3)), "pts": p.tolist(), "score": s})
            if s >= 0.3:
                preds.append(p)
        frames.append({"gt": [], "dt": dt})
    q = polyline_quality(frames, gt_points=0)
    turns = [turning_angles(p) for p in preds]
    n = sum(t.size for t in turns)
    cvs = [c for c in (spacing_cv(p) for p in preds) if not math.isnan(c)]
    assert q["pred"]["elements"] == len(preds)
    assert q["pred"]["jaggedness"] == pytest.approx(sum(int((t > 90).sum()) for t in turns) / n, abs=1e-15)
    assert q["pred"]["spacing_cv"] == pytest.approx(float(np.mean(cvs)), rel=1e-12)


def test_batched_resampling_equals_np_interp():
    from geomap.metrics.quality import _resample_many

    def _resample(p, n):  # the reference: np.interp per polyline, zero-length segments dropped
        seg = np.hypot(*np.diff(p, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        if cum[-1] <= 0:
            return np.repeat(p[:1], n, axis=0)
        keep = np.concatenate([[True], seg > 0])
        t = np.linspace(0.0, cum[-1], n)
        return np.stack([np.interp(t, cum[keep], p[keep, 0]), np.interp(t, cum[keep], p[keep, 1])], axis=1)

    rng = np.random.default_rng(1)
    lines = []
    for n in (2, 2, 3, 7, 7, 7, 40):
        p = rng.normal(size=(n, 2)).round(1)
        if n > 3:
            p[2] = p[1]  # zero-length segment
        lines.append(p)
    lines.append(np.ones((4, 2)))  # all points equal
    lines.append(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]]))  # zero-length last segment
    lens = np.array([len(p) for p in lines])
    flat, start = np.concatenate(lines), np.concatenate([[0], np.cumsum(lens)[:-1]])
    for n in (2, 5, 20):
        for got, p in zip(_resample_many(flat, start, lens, n), lines):
            np.testing.assert_allclose(got, _resample(p, n), rtol=0, atol=1e-12)
