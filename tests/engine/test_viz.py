"""Pictures: ground densification for projected lines, camera views, learning curves."""
import numpy as np
import pytest

from geomap.data.elements import MapElement, MapFrame
from geomap.engine.viz import _densify, draw_bev, plot_learning_curves, read_log, save_bev
from geomap.render import Canvas


def test_densify_inserts_points_on_the_segments():
    p = np.array([[0.0, 0.0], [0.0, 2.0], [1.5, 2.0]])
    d = _densify(p, step=0.5)
    # 4 steps along the first segment, 3 along the second, first point kept
    assert len(d) == 1 + 4 + 3
    np.testing.assert_allclose(d[:5, 1], [0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_allclose(d[-1], [1.5, 2.0])
    assert np.allclose(np.linalg.norm(np.diff(d, axis=0), axis=1), 0.5)


def test_bev_draws_gt_and_scored_predictions(tmp_path):
    f = MapFrame(gt=[MapElement(0, [[0, -10], [0, 10]])],
                 dt=[MapElement(0, [[1, -10], [1, 10]], 0.9), MapElement(2, [[5, 0], [6, 1]], 0.1)])
    ax = draw_bev(f, Canvas(), score_threshold=0.3)
    xs = sorted(tuple(line.get_xdata()) for line in ax.lines)
    assert xs == [(0.0,), (0.0, 0.0), (1.0, 1.0)]  # ego marker, gt, the prediction above 0.3
    p = save_bev([f, f], tmp_path / "b.png", Canvas())
    assert p.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="frames: expected at least one frame"):
        save_bev([], tmp_path / "x.png", Canvas())


def test_camera_views(tmp_path):
    from geomap import bev
    from geomap.engine.viz import draw_camera_views

    rig = bev.CameraRig.nuscenes(image_size=(36, 64))
    f = MapFrame(gt=[MapElement(0, [[1.5, 2.0], [1.5, 25.0]])], dt=[MapElement(0, [[-1.5, 2.0], [-1.5, 25.0]], 0.8)])
    p = draw_camera_views(f, rig, Canvas(), tmp_path / "v.png")
    assert p.stat().st_size > 1000


def test_curves_from_log(tmp_path):
    import json

    log = tmp_path / "log.jsonl"
    recs = [{"kind": "train", "step": s, "loss": 10.0 / s} for s in range(1, 40)]
    recs += [{"kind": "val", "step": s, "ap_raster": {"divider": s / 10, "mean": s / 20},
              "ap_chamfer": {"divider": s / 5, "mean": s / 10}} for s in (10, 20, 30)]
    log.write_text("\n".join(json.dumps(r) for r in recs))
    assert read_log(log) == recs
    out = plot_learning_curves({"a": log, "b": recs}, tmp_path / "c.png", title="t")
    assert out.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(FileNotFoundError, match="log: no such file"):
        read_log(tmp_path / "none.jsonl")
