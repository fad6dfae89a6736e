"""benchmarks/camera_ladder.py: the rungs' configs, aggregation and the table (no training)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import camera_ladder  # noqa: E402


def _args(tmp_path, **kw):
    args = camera_ladder._parse(["--out", str(tmp_path / "out"), "--runs", str(tmp_path / "runs"),
                                 "--rendered", str(tmp_path / "rendered")])
    for k, v in kw.items():
        setattr(args, k, v)
    return args


def _rung(name, ap, floor=False):
    world, inp, _, what = camera_ladder.RUNGS[name]
    per = {"mean": ap, "divider": ap * 2, "ped_crossing": 0.0, "boundary": ap}
    s = [(0, 1.0)] if floor else [(250, 0.2)]
    return {"rung": name, "world": world or "-", "input": inp, "what": what, "wall_s": 12.0, "params": 10,
            "ap_raster": per, "ap_chamfer": per, "median_step_s": 0.25, "median_data_s": 0.01,
            "loss": [(i, 1.0 / i) for i in range(1, 9)], "val": [(8, ap, ap)],
            "probe": [(8, 0.0 if floor else 0.2, 0.1, 0.05)], "jaggedness": 0.05,
            "pred0": {"pred": [], "gt": []},
            "canvas": {"x_range": [-15, 15], "y_range": [-30, 30], "height": 100, "width": 50},
            "budget": {"steps": 8, "train_frames": 4, "val_frames": 2, "seed": 0, "set": [], "recipe": "mapvr"},
            "command": "python benchmarks/camera_ladder.py --steps 8", "machine": "test"}


def test_each_rung_config_is_the_ladder_it_claims(tmp_path):
    args = _args(tmp_path)
    cfgs = {n: camera_ladder.rung_config(n, args) for n in camera_ladder.RUNGS}
    for name, cfg in cfgs.items():
        world, inp, _, _ = camera_ladder.RUNGS[name]
        assert cfg.data.input == inp and cfg.recipe.name == "mapvr" and cfg.train.steps == 2000
        assert cfg.data.train_frames == 512 and cfg.model.bev_size is None  # camera_cpu's 50 x 25 BEV everywhere
        mc = cfg.model_config()
        assert mc.blind == (name == "floor")
        if world == "rich":
            assert cfg.data.relief == 1.0 and cfg.appearance_config() == camera_ladder_rich()
        elif world == "look":
            assert cfg.data.relief == 0.0 and cfg.appearance_config() == camera_ladder_rich()
        elif world == "relief":
            assert cfg.data.relief == 1.0 and cfg.appearance_config() == type(camera_ladder_rich())()
        elif world == "flat":
            assert cfg.data.relief == 0.0 and cfg.appearance_config() == type(camera_ladder_rich())()
        assert (cfg.data.rendered is None) == (inp == "raster")
        if cfg.data.rendered:  # the measured ground's rung: its own samples, which store that ground
            ground = "_lidarground" if mc.lifting.pixel_surface == "lidar" else ""
            assert cfg.data.rendered == str(tmp_path / "rendered" / f"{world}_{inp}{ground}_512")
    assert cfgs["gkt_rich"].model_config().lifting.kind == "gkt"
    assert cfgs["ipm_flat"].model_config().lifting.kind == "ipm"
    assert cfgs["gkt_rich_s4"].model_config().backbone.neck_stride == 4
    assert cfgs["gkt_rich"].model_config().backbone.neck_stride == 16
    # one folder for every rung of a world and an input: ipm and gkt train on the same samples
    assert cfgs["ipm_rich"].data.rendered == cfgs["gkt_rich"].data.rendered == cfgs["gkt_rich_s4"].data.rendered
    assert cfgs["gkt_rich_pixl"].model_config().lifting.pixel_surface == "lidar"
    assert cfgs["gkt_rich_pixl"].data.rendered != cfgs["gkt_rich_pixz"].data.rendered
    # GKT vs IPM on the measured ground: the same samples, only the learned features' lifting differs
    assert cfgs["ipm_rich_pixl"].data.rendered == cfgs["gkt_rich_pixl"].data.rendered
    assert cfgs["ipm_rich_pixl"].model_config().lifting.kind == "ipm"
    assert cfgs["ipm_rich_pixl"].model_config().lifting.pixel_surface == "lidar"


def camera_ladder_rich():
    from geomap.sim import Appearance

    return Appearance.rich()


def test_the_lidarground_config_is_the_60_minute_rung(tmp_path):
    """configs/camera_lidarground_cpu.yaml is gkt_rich_pixl + the BEV segmentation loss 5 + 50 queries
    + twice the learning rate at the 60-minute budget (10,500 steps, 2,048 frames): the config a user runs is the one measured."""
    from geomap.engine.config import load_config

    args = camera_ladder._parse(["--rungs", "gkt_rich_pixl", "--steps", "10500", "--val-every", "500",
                                 "--train-frames", "2048", "--rendered", str(tmp_path / "r"), "--runs", str(tmp_path),
                                 "--out", str(tmp_path), "--set", "model.aux_seg=true", "--set", "recipe.seg_weight=5.0",
                                 "--set", "model.num_queries=50", "--set", "train.lr=1.2e-3"])
    rung = camera_ladder.rung_config("gkt_rich_pixl", args, rendered=False).to_dict()
    shipped = load_config(ROOT / "configs" / "camera_lidarground_cpu.yaml", []).to_dict()
    for d in (rung, shipped):  # where it writes, its name and how often it saves: not the model or the data
        for k in ("name", "out_dir"):
            d.pop(k)
        d["train"].pop("ckpt_every")
    assert shipped == rung


def test_table_orders_the_rungs_and_measures_them_from_the_floor(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    for r in (_rung("gkt_rich", 9.0), _rung("floor", 2.5, floor=True), _rung("raster", 30.0)):
        (runs / f"{r['rung']}_seed0.json").write_text(json.dumps(r))
    (tmp_path / "camera_ladder.md").write_text("old\n\n## Analysis\n\nby hand\n")
    written = camera_ladder.write_outputs(camera_ladder.load_same_budget(runs, camera_ladder.BUDGET_KEYS),
                                          tmp_path, "camera_ladder")
    assert all(p.exists() and p.stat().st_size > 0 for p in written)
    md = (tmp_path / "camera_ladder.md").read_text()
    rows = [ln for ln in md.splitlines() if ln.startswith("| ") and not ln.startswith("| rung")]
    assert [r.split(" | ")[0] for r in rows] == ["| floor", "| raster", "| gkt_rich"]
    assert "| 9.0 | 9.0 | +6.5 | 18.0 / 18.0 | 0.0 / 0.0 | 9.0 / 9.0 | 0.050 | 0.200 / 0.100 / 0.050 |" in rows[2]
    assert md.rstrip().endswith("by hand")
    d = json.loads((tmp_path / "camera_ladder.json").read_text())
    assert d["floor"] == 2.5 and d["rungs"]["gkt_rich"]["ap_chamfer"]["mean"] == 9.0
    assert d["rungs"]["gkt_rich"]["world"] == "rich" and d["rungs"]["raster"]["world"] == "-"


def test_an_older_record_gets_its_whole_probe_from_the_training_log(tmp_path):
    r = _rung("gkt_rich", 3.0)
    r["probe"] = [(8, 0.2, 0.1)]  # written before the points' probe was kept
    log = tmp_path / "gkt_rich" / "log.jsonl"
    log.parent.mkdir()
    recs = [{"kind": "train", "step": 8}, {"kind": "val", "step": 8,
                                           "input_dependence": {"bev": 0.2, "logits": 0.1, "points": 0.007}}]
    log.write_text("\n".join(json.dumps(x) for x in recs) + "\n")
    camera_ladder.fill_probe_from_logs([r], tmp_path)
    assert r["probe"] == [(8, 0.2, 0.1, 0.007)]


def test_rungs_of_different_budgets_are_refused(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    a, b = _rung("floor", 1.0), _rung("raster", 2.0)
    b["budget"]["steps"] = 9
    for r in (a, b):
        (runs / f"{r['rung']}_seed0.json").write_text(json.dumps(r))
    with pytest.raises(ValueError, match="budgets differ"):
        camera_ladder.load_same_budget(runs, camera_ladder.BUDGET_KEYS)
    with pytest.raises(ValueError, match="at least one finished rung"):
        camera_ladder.write_outputs([], tmp_path, "camera_ladder")


def test_children_get_one_rung_each_and_the_budget(tmp_path):
    args = _args(tmp_path, steps=7, set=["train.lr=1e-3"], quick=False, quiet=True)
    argv = camera_ladder._child_argv(args, "ipm_rich")
    assert argv[argv.index("--rungs") + 1] == "ipm_rich" and "--no-render" in argv
    assert argv[argv.index("--steps") + 1] == "7" and argv[argv.index("--set") + 1] == "train.lr=1e-3"
    assert "--quiet" in argv and "--quick" not in argv


def test_run_named_writes_each_result_as_it_ends_or_hands_them_to_children(tmp_path, monkeypatch):
    import train_compare

    done = []

    def run(name):
        if name == "b":
            assert (tmp_path / "runs" / "a_seed3.json").exists()  # a's file is on disk before b starts
        done.append(name)
        return {"name": name}

    assert train_compare.run_named(["a", "b"], 1, None, run, tmp_path / "runs", 3) == 0
    assert done == ["a", "b"] and json.loads((tmp_path / "runs" / "b_seed3.json").read_text()) == {"name": "b"}
    calls = []
    monkeypatch.setattr(train_compare, "run_children", lambda argvs, jobs, threads: calls.append((argvs, jobs, threads)) or 5)
    assert train_compare.run_named(["a", "b"], 2, lambda n: ["child", n], run, tmp_path / "x", 0) == 5
    assert calls == [([["child", "a"], ["child", "b"]], 2, 1)] and not (tmp_path / "x").exists()


def test_the_table_heading_says_the_batch_the_rungs_ran_with(tmp_path):
    runs = tmp_path / "runs"
    runs.mkdir()
    r = _rung("gkt_rich", 9.0)
    r["budget"]["batch"] = 1  # `--set train.batch_size=1`: the record says so, the heading follows it
    (runs / "gkt_rich_seed0.json").write_text(json.dumps(r))
    camera_ladder.write_outputs(camera_ladder.load_same_budget(runs, camera_ladder.BUDGET_KEYS), tmp_path, "ladder")
    assert "8 steps x batch 1 per rung" in (tmp_path / "ladder.md").read_text()
    del r["budget"]["batch"]  # a record written before the batch was kept: the ladder's batch, 2
    (runs / "gkt_rich_seed0.json").write_text(json.dumps(r))
    camera_ladder.write_outputs(camera_ladder.load_same_budget(runs, camera_ladder.BUDGET_KEYS), tmp_path, "ladder")
    assert "8 steps x batch 2 per rung" in (tmp_path / "ladder.md").read_text()
