"""benchmarks/line_diagnosis.py: nearest-prediction distances against a hand case and a slow
reference, and the end-to-end reload of a trained run reproducing its recorded AP."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import shapely
from scipy.spatial.distance import cdist

from benchmarks.line_diagnosis import FAR, line_table, nearest_distances, turning_deg
from geomap.classes import DEFAULT_CLASSES
from geomap.data import MapElement, MapFrame


def _line(x, y0=0.0, y1=10.0):
    return [[x, y0], [x, y1]]


def test_offsets_thresholds_and_gate_by_hand():
    # five boundaries, one prediction beside each at a known offset (parallel, same length: Chamfer = offset)
    offsets = [0.3, 0.8, 1.2, 3.0, 5.0]
    frames = [MapFrame(gt=[MapElement(2, _line(0.0))], dt=[MapElement(2, _line(o), 0.9)]) for o in offsets]
    g, length, d = nearest_distances(frames, 2)
    # 3 m apart the 2 m buffers still meet (distance 3); 5 m apart they do not (FAR)
    assert g.tolist() == pytest.approx([0.3, 0.8, 1.2, 3.0, FAR]) and d.tolist() == pytest.approx(g.tolist())
    assert length.tolist() == [10.0] * 5
    t = line_table(frames, DEFAULT_CLASSES)["boundary"]
    assert (t["recall@0.5"], t["recall@1.0"], t["recall@1.5"]) == (0.2, 0.4, 0.6)
    assert t["false_alarms@1.5"] == pytest.approx(0.4) and t["gt"] == 5 and t["pred"] == 5
    assert t["recall@1.5 by length"] == {"< 10 m": [0, 0], "10-30 m": [3, 5], ">= 30 m": [0, 0]}
    assert t["recall@1.5 by turning"] == {"< 20 deg": [3, 5], "20-60 deg": [0, 0], "60-120 deg": [0, 0],
                                         ">= 120 deg": [0, 0]}


def test_turning_by_hand():
    assert turning_deg([[0, 0], [0, 5], [5, 5]]) == pytest.approx(90.0)            # a corner
    assert turning_deg([[0, 0], [0, 5], [5, 5], [5, 0]]) == pytest.approx(180.0)    # a U
    assert turning_deg([[0, 0], [1, 1], [2, 0], [3, 1]]) == pytest.approx(180.0)    # zigzag: two turns of 90
    assert turning_deg([[0, 0], [0, 0]]) == 0.0 and turning_deg([[0, 0], [3, 0]]) == 0.0
    assert turning_deg([[0, 0], [-1, 0.01], [-2, -0.01]]) == pytest.approx(np.degrees(np.arctan(0.01) + np.arctan(0.02)), abs=1e-9)  # across +-180 deg
    f = MapFrame(gt=[MapElement(2, [[0.0, 0.0], [0.0, 10.0], [10.0, 10.0]])], dt=[MapElement(2, _line(0.0), 0.9)])
    t = line_table([f], DEFAULT_CLASSES)["boundary"]
    assert t["recall@1.5 by turning"]["60-120 deg"][1] == 1 and t["recall@1.5 by turning"]["< 20 deg"] == [0, 0]


def test_score_threshold_and_class_are_respected():
    f = MapFrame(gt=[MapElement(0, _line(0.0)), MapElement(2, _line(20.0, 0.0, 40.0))],
                 dt=[MapElement(0, _line(0.1), 0.2),     # below 0.3: ignored
                     MapElement(2, _line(0.1), 0.9)])    # another class: not a divider's match
    g, length, d = nearest_distances([f], 0)
    assert g.tolist() == [FAR] and d.size == 0
    g, length, d = nearest_distances([f], 2)
    assert g.tolist() == [FAR] and d.tolist() == [FAR] and length.tolist() == [40.0]
    t = line_table([f], DEFAULT_CLASSES)
    assert t["divider"]["recall@1.5"] == 0.0 and t["divider"]["false_alarms@1.5"] != t["divider"]["false_alarms@1.5"]
    assert t["ped_crossing"]["gt"] == 0 and t["ped_crossing"]["recall@1.5"] != t["ped_crossing"]["recall@1.5"]  # nan


def _slow_nearest(gts, dts):
    """shapely resampling by arc length, cdist, shapely buffers: an independent implementation."""
    rs = lambda p: np.array([shapely.LineString(p).interpolate(t, normalized=True).coords[0]  # noqa: E731
                             for t in np.linspace(0, 1, 100)])
    G, D = [rs(g) for g in gts], [rs(p) for p in dts]
    buf = lambda p: shapely.LineString(p).buffer(2.0, cap_style="flat", join_style="mitre")  # noqa: E731
    M = np.full((len(D), len(G)), FAR)
    for i, p in enumerate(D):
        for j, q in enumerate(G):
            if buf(p).intersects(buf(q)):
                c = cdist(p, q)
                M[i, j] = (c.min(0).mean() + c.min(1).mean()) / 2
    return M.min(0), M.min(1)


def test_random_polylines_against_slow_reference():
    rng = np.random.default_rng(3)
    gts = [np.cumsum(rng.normal(0, 2.0, (rng.integers(2, 6), 2)), axis=0) + rng.uniform(-10, 10, 2) for _ in range(6)]
    dts = [g + rng.normal(0, 0.6, g.shape) for g in gts[:4]] + [rng.uniform(-15, 15, (3, 2)) for _ in range(3)]
    f = MapFrame(gt=[MapElement(0, g) for g in gts], dt=[MapElement(0, p, 0.5) for p in dts])
    g, _, d = nearest_distances([f], 0)
    ref_g, ref_d = _slow_nearest(gts, dts)
    np.testing.assert_allclose(g, ref_g, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(d, ref_d, rtol=1e-9, atol=1e-9)
    assert (g < FAR).sum() >= 4  # the perturbed copies are found


@pytest.mark.slow
def test_reloaded_run_reproduces_its_recorded_ap(tmp_path):
    """A tiny train_compare run, then the diagnosis from its checkpoint: the AP it re-computes from
    the reloaded weights is the record's to the last digit (the same predictions)."""
    import benchmarks.line_diagnosis as ld
    import benchmarks.train_compare as tc

    runs, out = tmp_path / "runs", tmp_path / "out"
    assert tc.main(["--quick", "--recipes", "maptr", "--seeds", "0", "--runs", str(runs), "--out", str(out),
                    "--av2-frames", "0", "--quiet"]) == 0
    # the same run under a second tag, as an ablation's (train_compare.py --tag copy) would be
    shutil.copytree(runs / "compare", runs / "copy")
    shutil.copytree(out / "train_runs" / "compare", out / "train_runs" / "copy")
    assert ld.main(["--runs", str(runs), "--recipes", "maptr", "copy:maptr", "--records", str(out / "train_runs"),
                    "--av2-frames", "0", "--out", str(tmp_path / "diag"), "--stem", "d"]) == 0
    res = json.loads((tmp_path / "diag" / "d.json").read_text())
    check = res["ap_check"]["synthetic"]["maptr"]["0"]
    assert check["record"] is not None and check["ours"] == check["record"]
    assert res["ap_check"]["synthetic"]["copy:maptr"]["0"] == check  # read from the other tag's files
    assert "| copy:maptr | divider |" in (tmp_path / "diag" / "d.md").read_text()
    assert res["aggregate"]["synthetic"]["maptr"]["lines"]["divider"]["gt"] > 0
    md = tmp_path / "diag" / "d.md"
    assert "## synthetic" in md.read_text()
    md.write_text(md.read_text() + "\n## Analysis\n\nby hand\n")
    ld.write_markdown(res, md)  # a re-run rewrites the tables and keeps the analysis
    assert md.read_text().count("## synthetic") == 1 and md.read_text().rstrip().endswith("by hand")
    for bad in (["maptr", "maptr"], ["maptr", "compare:maptr"], ["maptr"], ["maptr", ":maptr"]):
        with pytest.raises(SystemExit):
            ld.main(["--runs", str(runs), "--recipes", *bad, "--av2-frames", "0", "--out", str(tmp_path / "diag")])
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        ld.main(["--runs", str(tmp_path / "none"), "--av2-frames", "0", "--out", str(tmp_path / "diag")])
