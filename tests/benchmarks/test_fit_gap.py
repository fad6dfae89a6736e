"""benchmarks/fit_gap.py: a tiny trained run scored on its training inputs, new inputs and new frames."""
from __future__ import annotations

import json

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


def test_the_three_splits_against_the_trainer_by_hand(fit_gap, tiny_run, tmp_path):
    from geomap.engine.inputs import sample_seed

    root, tr = tiny_run
    assert fit_gap.main(["--runs", str(root), "--frames", "2", "--out", str(tmp_path), "--stem", "g"]) == 0
    out = json.loads((tmp_path / "g.json").read_text())["runs"]["tiny"]
    assert out["frames"] == 2 and out["step"] == 6 and out["train_frames"] == 4
    # val: the run's own validation at its last step (2 validation frames, the same seed)
    last = [r for r in tr.history if r["kind"] == "val"][-1]
    for m in ("ap_chamfer", "ap_raster"):
        assert out["val"][m]["mean"] == pytest.approx(last[m]["mean"], abs=1e-9)
    # train_seen: items 0 and 1 as they were trained (input of item i at the training seed of k = i)
    frames = list(tr.train_frames[:2])
    seen = [tr.builder.sample(f, sample_seed(tr.cfg.seed, i)) for i, f in enumerate(frames)]
    ref_seen = tr.validate(frames, inputs=seen)
    ref_fresh = tr.validate(frames)
    for m in ("ap_chamfer", "ap_raster"):
        assert out["train_seen"][m]["mean"] == pytest.approx(ref_seen[m]["mean"], abs=1e-9)
        assert out["train_fresh"][m]["mean"] == pytest.approx(ref_fresh[m]["mean"], abs=1e-9)
    # per layout: the frames of each layout scored on their own, counts adding up to the split's
    from geomap.engine.train import evaluate_frames

    for split, frames_of in (("val", list(tr.val_frames[:2])), ("train_fresh", frames)):
        groups, preds = out["by_layout"][split], tr.predict(frames_of)
        assert sum(g["frames"] for g in groups.values()) == 2
        for layout, g in groups.items():
            subset = [p for p in preds if p.meta["layout"] == layout]  # the split's predictions of that layout
            ref = evaluate_frames(subset, ("raster", "chamfer"), canvas=tr.canvas, classes=tr.classes)
            assert g["frames"] == len(subset) and g["ap_chamfer"] == pytest.approx(ref["ap_chamfer"]["mean"], abs=1e-9)
    md = (tmp_path / "g.md").read_text()
    assert "| tiny | 6 | 2 |" in md
    assert (tmp_path / "g_bev.png").stat().st_size > 1000


def test_bad_arguments_are_refused(fit_gap, tmp_path):
    with pytest.raises(SystemExit):
        fit_gap.main(["--runs", str(tmp_path), "--frames", "0"])
    with pytest.raises(SystemExit):
        fit_gap.main(["--runs", str(tmp_path)])  # no run there
