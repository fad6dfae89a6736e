"""benchmarks/camera_compare.py: per-variant files, aggregation and the table (no training)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import camera_compare  # noqa: E402


def _variant(name, ap=10.0, steps=4):
    lifting, recipe = camera_compare.VARIANTS[name]
    per = {"divider": ap, "ped_crossing": 0.0, "boundary": ap / 2, "mean": ap / 2}
    return {"variant": name, "lifting": lifting, "recipe": recipe, "wall_s": 9.0, "params": 4321,
            "ap_raster": per, "ap_chamfer": per, "median_step_s": 1.25, "median_data_s": 0.5,
            "median_network_s": 1.0, "median_criterion_s": 0.25, "time_split": [],
            "loss": [(s, 3.0 / s) for s in range(1, steps + 1)], "val": [(steps, ap, ap)],
            "budget": {"steps": steps, "train_frames": 8, "val_frames": 2, "seed": 0, "set": []},
            "command": "python benchmarks/camera_compare.py --steps 4", "machine": "test"}


def _write(folder, r):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{r['variant']}_seed0.json").write_text(json.dumps(r))


def test_aggregates_the_variants_in_their_order_and_keeps_the_analysis(tmp_path):
    runs = tmp_path / "camera_runs"
    _write(runs, _variant("gkt_maptr", 20.0))
    _write(runs, _variant("ipm_mapvr", 10.0))
    (tmp_path / "camera_compare.md").write_text("old\n\n## Analysis\n\nby hand\n")
    written = camera_compare.write_outputs(camera_compare.load_same_budget(runs, camera_compare.BUDGET_KEYS),
                                           tmp_path, "camera_compare")
    assert all(p.exists() for p in written)
    md = (tmp_path / "camera_compare.md").read_text()
    rows = [ln for ln in md.splitlines() if ln.startswith("| ipm_mapvr") or ln.startswith("| gkt_maptr")]
    assert rows[0].startswith("| ipm_mapvr | ipm | mapvr | 4,321 | 5.00 | 5.00 | 0.500 | 1.000 | 0.250 | 1.250 | 9 |")
    assert rows[1].startswith("| gkt_maptr")
    assert "4 steps x batch 2" in md and md.rstrip().endswith("by hand")
    assert json.loads((tmp_path / "camera_compare.json").read_text())["results"]["gkt_maptr"]["ap_raster"]["divider"] == 20.0


def test_variants_of_different_budgets_are_refused(tmp_path):
    runs = tmp_path / "camera_runs"
    _write(runs, _variant("gkt_maptr", steps=4))
    _write(runs, _variant("gkt_mapvr", steps=6))
    with pytest.raises(ValueError, match="budgets differ"):
        camera_compare.load_same_budget(runs, camera_compare.BUDGET_KEYS)
    with pytest.raises(ValueError, match="at least one finished variant"):
        camera_compare.write_outputs([], tmp_path, "camera_compare")


def test_children_run_one_variant_each_with_the_overrides():
    import argparse

    args = argparse.Namespace(steps=10, val_every=5, train_frames=8, val_frames=2, seed=1, out="o", runs="r",
                              set=["data.relief=0.5"], quick=False)
    argv = camera_compare._child_argv(args, "gkt_mapvr")
    assert argv[argv.index("--variants") + 1] == "gkt_mapvr" and argv[argv.index("--jobs") + 1] == "1"
    assert argv[argv.index("--set") + 1] == "data.relief=0.5" and "--quick" not in argv


def test_runs_as_a_script():
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "camera_compare.py"), "--help"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "--jobs" in res.stdout and "--aggregate" in res.stdout and "--set" in res.stdout


def test_aggregate_only_rebuilds_the_outputs_from_the_files(tmp_path):
    _write(tmp_path / "camera_runs", _variant("gkt_mapvr", 8.0))
    assert camera_compare.main(["--aggregate", "--out", str(tmp_path)]) == 0
    assert "| gkt_mapvr | gkt | mapvr |" in (tmp_path / "camera_compare.md").read_text()


def test_bev_picture_and_jaggedness_when_the_files_have_them(tmp_path):
    frame = {"gt": [{"class": 0, "pts": [[0.0, -10.0], [0.0, 10.0]]}],
             "dt": [{"class": 0, "pts": [[0.5, -10.0], [0.5, 10.0]], "score": 0.9}]}
    canvas = {"x_range": [-15.0, 15.0], "y_range": [-30.0, 30.0], "height": 200, "width": 100}
    for name, jag in (("ipm_mapvr", 0.125), ("gkt_mapvr", 0.0625)):
        _write(tmp_path / "camera_runs", {**_variant(name), "pred0": frame, "canvas": canvas, "jaggedness": jag})
    assert camera_compare.main(["--aggregate", "--out", str(tmp_path)]) == 0
    md = (tmp_path / "camera_compare.md").read_text()
    assert (tmp_path / "camera_compare_bev.png").stat().st_size > 1000 and "`camera_compare_bev.png`" in md
    assert "ipm_mapvr 0.125, gkt_mapvr 0.062" in md


def test_older_files_without_predictions_get_no_bev_picture(tmp_path):
    _write(tmp_path / "camera_runs", _variant("gkt_mapvr", 8.0))
    assert camera_compare.main(["--aggregate", "--out", str(tmp_path)]) == 0
    assert not (tmp_path / "camera_compare_bev.png").exists()
    assert "gkt_mapvr -" in (tmp_path / "camera_compare.md").read_text()
