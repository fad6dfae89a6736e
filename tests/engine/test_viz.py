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


def test_bev_panels_wrap_into_rows(tmp_path):
    import matplotlib.image as mpimg

    f = MapFrame(gt=[MapElement(0, [[0, -10], [0, 10]])])
    one = mpimg.imread(save_bev([f] * 5, tmp_path / "row.png", Canvas()))
    grid = mpimg.imread(save_bev([f] * 5, tmp_path / "grid.png", Canvas(), columns=3))
    assert grid.shape[1] < one.shape[1] * 0.7 and grid.shape[0] > one.shape[0] * 1.5  # 3 wide, 2 high
    with pytest.raises(ValueError, match="columns: expected a positive integer"):
        save_bev([f], tmp_path / "x.png", Canvas(), columns=0)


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


def test_one_palette_for_viz_and_data_show():
    """geomap viz and geomap data show draw a class in the same colour, ground truth thick and pale,
    predictions thin, and the legend names both styles."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_hex

    from geomap._palette import GT_STYLE, PRED_STYLE, class_colour
    from geomap.data.plot import draw_frame

    f = MapFrame(gt=[MapElement(1, [[0, 0], [4, 0], [4, 3], [0, 0]])], dt=[MapElement(1, [[0, 0.5], [4, 0.5]], 0.9)])
    ax_viz = draw_bev(f, Canvas())
    _, ax_show = plt.subplots()
    draw_frame(ax_show, f)
    blue = "#1f77b4"  # ped_crossing, MapTR's blue
    assert class_colour(1) == blue
    for ax in (ax_viz, ax_show):
        drawn = [(to_hex(line.get_color()), line.get_linewidth(), line.get_alpha()) for line in ax.lines
                 if len(line.get_xdata()) > 1]
        assert (blue, GT_STYLE["lw"], GT_STYLE["alpha"]) in drawn and (blue, PRED_STYLE["lw"], PRED_STYLE["alpha"]) in drawn
    labels = [t.get_text() for t in ax_viz.get_legend().get_texts()]
    assert labels[-2:] == ["ground truth", "prediction"]


def test_threshold_in_title_and_drawn_line():
    from geomap.engine.viz import drawn_line, prediction_counts

    f = MapFrame(gt=[MapElement(0, [[0, -10], [0, 10]])],
                 dt=[MapElement(0, [[1, -10], [1, 10]], 0.25), MapElement(2, [[5, 0], [6, 1]], 0.1)])
    assert prediction_counts(f, 0.3) == (0, 2, 0.25) and prediction_counts(f, 0.2) == (1, 2, 0.25)
    ax = draw_bev(f, Canvas(), score_threshold=0.3, title="frame 0")
    assert ax.get_title() == "frame 0\npredictions with score >= 0.3: 0 of 2"
    assert drawn_line(f, 0.2) == "drew 1 of 2 predictions (best score 0.25, threshold 0.2)"
    assert drawn_line(f, 0.3).endswith("none reaches the threshold, lower it with --score")


def test_curves_colour_each_class(tmp_path, monkeypatch):
    """Each class's validation line has its palette colour, the mean is black."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_hex

    from geomap._palette import class_colour
    from geomap.engine import viz

    seen = {}
    monkeypatch.setattr(viz, "_save", lambda fig, path, rect=None: seen.setdefault("fig", fig) and path)
    recs = [{"kind": "train", "step": 1, "loss": 1.0},
            {"kind": "val", "step": 1, "ap_chamfer": {"divider": 1.0, "ped_crossing": 2.0, "boundary": 3.0, "mean": 2.0}}]
    plot_learning_curves(recs, tmp_path / "c.png")
    ax = seen["fig"].axes[2]
    colours = {line.get_label(): to_hex(line.get_color()) for line in ax.lines}
    assert colours == {"mean": "#000000", "divider": class_colour(0), "ped_crossing": class_colour(1),
                       "boundary": class_colour(2)}
    assert len(set(colours.values())) == 4
    plt.close(seen["fig"])


def test_views_plots_have_metre_axes_and_legends(monkeypatch, tmp_path):
    """geomap views' coverage and LiDAR plots: axes in metres over the canvas, a legend, the data shown."""
    import matplotlib.pyplot as plt

    from geomap.cli import bev_cmd

    figs = []
    monkeypatch.setattr(bev_cmd, "_save_plot", lambda fig, path: figs.append(fig))
    canvas = Canvas(height=20, width=10)
    cov = np.zeros((20, 10))
    cov[10:] = 1.0  # the forward half seen
    bev_cmd._coverage_plot(tmp_path / "c.png", cov, canvas, "t")
    pts = np.array([[0.0, 5.0, 0.0, 10.0], [3.0, -4.0, 0.0, 100.0], [40.0, 0.0, 0.0, 5.0]])  # the last out of range
    bev_cmd._lidar_plot(tmp_path / "l.png", pts, canvas, "t")
    for fig, expected in zip(figs, (["seen by >= 1 camera", "seen by none", "ego (forward up)"],
                                    ["LiDAR return (2 in range)", "ego (forward up)"])):
        ax = fig.axes[0]
        assert ax.get_xlabel() == "x (m, right)" and ax.get_ylabel() == "y (m, forward)"
        assert ax.get_xlim() == (-15.0, 15.0) and ax.get_ylim() == (-30.0, 30.0)
        assert [t.get_text() for t in ax.get_legend().get_texts()] == expected
        plt.close(fig)
    assert "50.0% of the canvas" in figs[0].axes[0].get_title()
    np.testing.assert_array_equal(figs[1].axes[0].collections[0].get_array(), [10.0, 100.0])
