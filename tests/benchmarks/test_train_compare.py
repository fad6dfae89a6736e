"""benchmarks/train_compare.py: per-seed run files aggregated into the results layout."""
from __future__ import annotations

import json
import math

import pytest

from benchmarks.train_compare import aggregate_runs, write_aggregates


def _run(recipe, seed, raster, chamfer, jag, tag="compare"):
    per = lambda m: {"divider": m + 1, "ped_crossing": m - 2, "boundary": m + 1, "mean": m}  # noqa: E731
    q = {"pred": {"jaggedness": jag, "spacing_cv": 0.1, "elements": 5},
         "gt": {"jaggedness": 0.0, "spacing_cv": 0.01, "elements": 4}}
    return {"recipe": recipe, "seed": seed, "tag": tag, "overrides": [], "command": "cmd", "machine": "m",
            "synthetic": {"ap_raster": per(raster), "ap_chamfer": per(chamfer)}, "av2": None,
            "quality": {"synthetic": q}, "step_time_s": 0.5, "budget": {"steps": 10, "batch_size": 2, "samples": 20, "train_frames": 8,
                                                                  "val_frames": 4, "queries": 5, "lr": 1e-3}}


def test_aggregate_layout_and_paired_difference():
    runs = [_run("maptr", 0, 10.0, 50.0, 0.02), _run("maptr", 1, 12.0, 52.0, 0.04), _run("maptr", 2, 14.0, 51.0, 0.03),
            _run("mapvr", 0, 15.0, 49.0, 0.05), _run("mapvr", 1, 16.0, 53.0, 0.01), _run("mapvr", 2, 20.0, 51.0, 0.03)]
    agg = aggregate_runs(runs)
    r = agg["recipes"]["maptr"]["synthetic"]["ap_raster"]
    assert r["mean"] == pytest.approx(12.0) and r["std"] == pytest.approx(2.0)  # sample std (n - 1)
    assert r["seeds"] == [10.0, 12.0, 14.0] and r["divider"] == pytest.approx(13.0)
    d = agg["difference"]["synthetic"]["ap_raster"]
    assert d["seeds"] == [5.0, 4.0, 6.0] and d["mean"] == pytest.approx(5.0) and d["std"] == pytest.approx(1.0)
    assert agg["difference"]["synthetic"]["ap_chamfer"]["seeds"] == [-1.0, 1.0, 0.0]
    j = agg["recipes"]["mapvr"]["jaggedness"]["synthetic"]
    assert j["mean"] == pytest.approx(0.03) and j["gt"] == 0.0
    assert agg["recipes"]["mapvr"]["step_time_s"]["mean"] == 0.5 and "av2" not in agg["recipes"]["mapvr"]
    assert agg["difference"]["paired_seeds"] == [0, 1, 2]


def test_late_change_over_the_last_fifth():
    from benchmarks.train_compare import _late_change

    run = dict(_run("maptr", 0, 1.0, 1.0, 0.0), curve=[{"step": s, "ap_chamfer": v, "ap_raster": 0.0}
                                                        for s, v in ((2, 1.0), (8, 5.0), (9, 6.0), (10, 6.5))])
    assert _late_change(run, "ap_chamfer") == pytest.approx(1.5)  # steps 8 -> 10 of 10
    assert _late_change(dict(run, curve=run["curve"][:2]), "ap_chamfer") is None
    agg = aggregate_runs([run])
    assert agg["recipes"]["maptr"]["last_20pct_change"]["ap_chamfer"]["mean"] == pytest.approx(1.5)


def test_write_aggregates(tmp_path):
    runs_dir = tmp_path / "train_runs"
    for tag, rec in (("compare", _run("maptr", 0, 10.0, 50.0, 0.0)), ("compare", _run("mapvr", 0, 13.0, 50.5, 0.0)),
                     ("dice5", _run("mapvr", 0, 11.0, 52.0, 0.1, "dice5"))):
        p = runs_dir / tag / f"{rec['recipe']}_seed0.json"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(rec))
    (tmp_path / "train_compare.md").write_text("old table\n## Analysis\nkept by hand\n")
    written = write_aggregates(tmp_path, runs_dir)
    assert {p.name for p in written} == {"train_compare.json", "train_compare.md", "train_ablations.json",
                                         "train_ablations.md"}
    md = (tmp_path / "train_compare.md").read_text()
    assert "old table" not in md and md.endswith("## Analysis\nkept by hand\n") and "+3.0" in md
    abl = json.loads((tmp_path / "train_ablations.json").read_text())["ablations"]
    assert abl["dice5"]["recipes"]["mapvr"]["synthetic"]["ap_chamfer"]["mean"] == 52.0
    assert math.isclose(abl["dice5"]["recipes"]["mapvr"]["jaggedness"]["synthetic"]["mean"], 0.1)
    # with curves, the ablations' figure (one colour per recipe and tag) is drawn too
    curve = [{"step": s, "ap_chamfer": 1.0 * s, "ap_raster": 0.5 * s, "jaggedness": 0.1} for s in (1, 2)]
    for p in runs_dir.glob("*/*.json"):
        p.write_text(json.dumps(dict(json.loads(p.read_text()), curve=curve)))
    written = write_aggregates(tmp_path, runs_dir)
    assert (tmp_path / "train_ablations_curves.png").read_bytes()[:4] == b"\x89PNG"
    assert tmp_path / "train_ablations_curves.png" in written


@pytest.mark.slow
def test_bev_picture_of_the_lowest_paired_seed(tmp_path):
    from geomap.data import MapElement, MapFrame
    from benchmarks.train_compare import draw_compare_bev

    frame = MapFrame(gt=[MapElement(0, [[0, -10], [0, 10]])],
                     dt=[MapElement(0, [[0.5, -10], [0.5, 10]], score=0.9)]).to_toolkit()
    runs = [dict(_run(rc, s, 1.0, 1.0, 0.0), bev_frames=[frame] * 2) for rc in ("maptr", "mapvr") for s in (1, 2)]
    runs.append(dict(_run("maptr", 0, 1.0, 1.0, 0.0), bev_frames=[frame]))  # seed 0 lacks mapvr: not drawn
    from benchmarks.train_compare import draw_compare_curves

    curve = [{"step": 1, "ap_raster": 1.0, "ap_chamfer": 2.0, "jaggedness": 0.1},
             {"step": 2, "ap_raster": 2.0, "ap_chamfer": 3.0, "jaggedness": 0.1}]
    assert draw_compare_curves([dict(r, curve=curve) for r in runs], tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    assert draw_compare_curves(runs, tmp_path / "none_c.png") is None
    path = draw_compare_bev(runs, tmp_path / "bev.png")
    assert path.read_bytes()[:4] == b"\x89PNG"
    assert draw_compare_bev(runs[-1:], tmp_path / "none.png") is None and not (tmp_path / "none.png").exists()


def test_decay_frac_reaches_the_runs_schedule(monkeypatch, tmp_path):
    import benchmarks.train_compare as tc

    seen = {}

    def fake_fit(cfg, quiet):
        seen["train"] = cfg.train
        raise RuntimeError("stop")

    monkeypatch.setattr(tc, "fit_fresh", fake_fit)
    for argv, want in (([], 0.8), (["--decay-frac", "1.0"], 1.0)):
        args = tc._parse(["--quick", "--runs", str(tmp_path), *argv])
        args.machine = "m"
        with pytest.raises(RuntimeError, match="stop"):
            tc.run_one("maptr", 0, args, [])
        assert seen["train"].decay_frac == want
    assert tc._schedule({"decay_frac": 0.8, "steps": 5000, "min_lr_ratio": 1e-3}).startswith(
        ", cosine to 0.001 x lr at step 4000")
    assert tc._schedule({"steps": 10}) == ""  # runs from before the option: a cosine to the end
