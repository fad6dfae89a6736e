"""benchmarks/fusion_compare.py: importable, its table formatter and its shared training helper."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks import fusion_compare, train_compare

ROOT = Path(__file__).resolve().parents[2]


def test_table_cells_name_each_class_and_the_mean():
    d = {"divider": 12.34, "ped_crossing": -1.0, "boundary": 5.0, "mean": 8.67}
    assert fusion_compare._fmt(d) == "12.3 / n/a / 5.0 / **8.7**"


def test_shares_the_training_helper_of_train_compare():
    assert fusion_compare.fit_fresh is train_compare.fit_fresh


def test_runs_as_a_script():
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "fusion_compare.py"), "--help"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "--inputs" in res.stdout


def _run(inp, recipe, ap=10.0, steps=4):
    """A per-run result as ``run_one`` writes it (hand-made, no training)."""
    per = {"divider": ap, "ped_crossing": ap / 2, "boundary": 0.0, "mean": ap / 2}
    return {"input": inp, "recipe": recipe, "metrics": {"ap_raster": per, "ap_chamfer": per},
            "step_time_s": 0.5, "wall_s": 3.0, "params": 1234, "final_loss": 1.5,
            "budget": {"steps": steps, "batch_size": 2, "lr": 1e-3, "queries": 4, "train_frames": 8,
                       "val_frames": 2, "seed": 0},
            "records": [{"kind": "train", "step": s, "loss": 2.0 / s} for s in range(1, steps + 1)]
            + [{"kind": "val", "step": steps, "ap_raster": {"mean": ap}, "ap_chamfer": {"mean": ap}}],
            "pred0": {"gt": [{"class": 0, "pts": [[0.0, -5.0], [0.0, 5.0]]}],
                      "dt": [{"class": 0, "pts": [[0.5, -5.0], [0.5, 5.0]], "score": 0.9}]},
            "canvas": {"x_range": [-15.0, 15.0], "y_range": [-30.0, 30.0], "height": 256, "width": 128},
            "command": "python benchmarks/fusion_compare.py --steps 4", "machine": "test"}


def _write(tmp_path, run):
    p = fusion_compare.run_path(tmp_path, run["input"], run["recipe"], run["budget"]["seed"])
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(run))


@pytest.mark.slow
def test_aggregates_the_per_run_files_in_input_order(tmp_path):
    for inp, rc, ap in (("fusion", "maptr", 30.0), ("camera", "mapvr", 20.0), ("lidar", "maptr", 10.0)):
        _write(tmp_path, _run(inp, rc, ap))
    runs = fusion_compare.load_runs(tmp_path)
    assert [(r["input"], r["recipe"]) for r in runs] == [("camera", "mapvr"), ("lidar", "maptr"), ("fusion", "maptr")]
    (tmp_path / "fusion_compare.md").write_text("old table\n\n## Analysis\n\nkept by hand\n")
    written = fusion_compare.write_outputs(runs, tmp_path)
    assert all(p.exists() for p in written)
    md = (tmp_path / "fusion_compare.md").read_text()
    assert "| C & L | maptr | 30.0 / 15.0 / 0.0 / **15.0** |" in md
    assert "4 steps x batch 2 = 8 samples" in md
    assert md.rstrip().endswith("kept by hand") and "old table" not in md
    payload = json.loads((tmp_path / "fusion_compare.json").read_text())
    assert payload["runs"]["camera_mapvr"]["metrics"]["ap_raster"]["divider"] == 20.0
    assert payload["steps"] == 4


def test_runs_of_different_budgets_are_refused(tmp_path):
    _write(tmp_path, _run("camera", "maptr", steps=4))
    _write(tmp_path, _run("lidar", "maptr", steps=8))
    with pytest.raises(ValueError, match="budgets differ"):
        fusion_compare.load_runs(tmp_path)


def test_runs_with_other_overrides_are_refused(tmp_path):
    _write(tmp_path, _run("lidar", "maptr"))
    assert len(fusion_compare.load_runs(tmp_path)) == 1
    unit = _run("lidar", "mapvr")
    unit["budget"]["set"] = ["model.pillar_features=unit"]
    _write(tmp_path, unit)
    with pytest.raises(ValueError, match="budgets differ"):
        fusion_compare.load_runs(tmp_path)


def test_no_finished_run_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="at least one finished run"):
        fusion_compare.write_outputs(fusion_compare.load_runs(tmp_path), tmp_path)


def test_children_get_one_input_and_recipe_each(tmp_path):
    args = argparse.Namespace(seed=3, steps=10, batch=2, lr=1e-3, queries=4, train_frames=8, val_frames=2,
                              val_every=5, threads=1, runs=tmp_path / "r", out=tmp_path / "o", quiet=True,
                              set=["model.pillar_features=unit", "train.lr=0.001"])
    argv = fusion_compare._child_argv(args, "lidar", "mapvr")
    assert argv[argv.index("--inputs") + 1] == "lidar" and argv[argv.index("--recipes") + 1] == "mapvr"
    assert argv[argv.index("--jobs") + 1] == "1" and argv[argv.index("--seed") + 1] == "3"
    assert "--quiet" in argv
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    assert sets == ["model.pillar_features=unit", "train.lr=0.001"]  # every child gets the overrides


def test_aggregate_only_rebuilds_the_outputs_from_the_files(tmp_path):
    _write(tmp_path, _run("lidar", "mapvr", 12.0))
    assert fusion_compare.main(["--aggregate", "--out", str(tmp_path)]) == 0
    assert "| L | mapvr | 12.0 / 6.0 / 0.0 / **6.0** |" in (tmp_path / "fusion_compare.md").read_text()
