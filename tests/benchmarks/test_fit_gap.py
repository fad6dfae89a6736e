"""benchmarks/fit_gap.py: a tiny trained run scored on its training inputs, new inputs and new frames."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tests.benchmarks.test_bev_readout import load_script
from tests.engine.conftest import tiny_overrides


@pytest.fixture(scope="module")
def fit_gap():
    return load_script("fit_gap")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A 6-step tiny raster run (train frames 4, val frames 2) with its checkpoint and log."""
    from geomap.engine.config import TrainConfig
    from geomap.engine.train import Trainer

    root = tmp_path_factory.mktemp("fitgap")
    cfg = TrainConfig.from_dict({}, tiny_overrides(root, name="tiny", steps=6) + ["train.val_every=6"])
    tr = Trainer(cfg, progress=False)
    tr.fit(curves=False)
    tr.save(root / "tiny" / "last.pt")
    return root, tr


def _same_detections(a, b):
    assert len(a) == len(b)
    for fa, fb in zip(a, b):
        assert len(fa.dt) == len(fb.dt) > 0
        for ea, eb in zip(fa.dt, fb.dt):
            assert ea.class_id == eb.class_id and ea.score == eb.score
            np.testing.assert_array_equal(ea.points, eb.points)


def test_each_split_predicts_from_the_inputs_it_names(fit_gap, tiny_run):
    """seen: item i's training input (training builder, training seed of k = i); fresh: the same
    frames through the evaluation builder; val: the run's own validation predictions."""
    from geomap.engine.inputs import sample_seed
    from geomap.engine.predict import predict_frames

    _, tr = tiny_run
    got = fit_gap.split_predictions(tr, 2)
    frames = list(tr.train_frames[:2])
    seen = [tr.builder.sample(f, sample_seed(tr.cfg.seed, i)) for i, f in enumerate(frames)]
    ev = tr.builder.without_augmentation()
    kw = dict(batch_size=tr.cfg.train.batch_size, max_det=tr.cfg.eval.max_det,
              score_threshold=tr.cfg.eval.score_threshold)
    _same_detections(got["train_seen"], predict_frames(tr.net, frames, ev, tr.canvas, inputs=seen, **kw))
    _same_detections(got["train_fresh"], tr.predict(frames))
    _same_detections(got["val"], tr.predict())
    # the seen and fresh inputs differ (the noise of the raster input): the splits are not one
    assert any(ea.score != eb.score for a, b in zip(got["train_seen"], got["train_fresh"])
               for ea, eb in zip(a.dt, b.dt))


def test_layouts_are_scored_on_their_own_frames(fit_gap, tiny_run):
    """Perfect predictions on the straight roads, none on the junctions: 100 and 0 by layout."""
    from geomap.data import MapElement, MapFrame

    _, tr = tiny_run

    def frame(layout, perfect):
        gt = [MapElement(0, [[-2.0, -20.0], [-2.0, 20.0]]), MapElement(2, [[6.0, -25.0], [6.0, 25.0]]),
              MapElement(1, [[-8.0, 10.0], [4.0, 10.0], [4.0, 14.0], [-8.0, 14.0], [-8.0, 10.0]])]  # every class
        dt = [MapElement(e.class_id, e.points, score=0.9) for e in gt] if perfect else []
        return MapFrame(gt=gt, dt=dt, meta={"layout": layout})

    preds = [frame("straight", True), frame("X", False), frame("straight", True)]
    got = fit_gap.by_layout(preds, tr)
    assert got == {"straight": {"frames": 2, "ap_chamfer": 100.0}, "X": {"frames": 1, "ap_chamfer": 0.0}}
    whole = fit_gap.scores(preds, tr)["ap_chamfer"]["mean"]
    assert 0.0 < whole < 100.0  # the split's own score mixes them


def test_the_command_writes_the_table_the_json_and_the_picture(fit_gap, tiny_run, tmp_path):
    root, tr = tiny_run
    assert fit_gap.main(["--runs", str(root), "--frames", "2", "--out", str(tmp_path), "--stem", "g"]) == 0
    out = json.loads((tmp_path / "g.json").read_text())["runs"]["tiny"]
    assert out["frames"] == 2 and out["step"] == 6 and out["train_frames"] == 4
    last = [r for r in tr.history if r["kind"] == "val"][-1]  # the val split is the run's validation
    assert out["val"]["ap_chamfer"]["mean"] == pytest.approx(last["ap_chamfer"]["mean"], abs=1e-9)
    assert sum(g["frames"] for g in out["by_layout"]["val"].values()) == 2
    assert "| tiny | 6 | 2 |" in (tmp_path / "g.md").read_text()
    assert (tmp_path / "g_bev.png").stat().st_size > 1000


def test_bad_arguments_are_refused(fit_gap, tmp_path):
    with pytest.raises(SystemExit):
        fit_gap.main(["--runs", str(tmp_path), "--frames", "0"])
    with pytest.raises(SystemExit):
        fit_gap.main(["--runs", str(tmp_path)])  # no run there
