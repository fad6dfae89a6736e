"""benchmarks/camera_seeds.py: per-seed ladder records aggregated, paired, and refused when mixed."""
from __future__ import annotations

import json

import pytest

from tests.benchmarks.test_bev_readout import load_script


@pytest.fixture(scope="module")
def cs():
    return load_script("camera_seeds")


def _record(path, rung, seed, chamfer, raster=1.0, steps=100, extra=()):
    aps = lambda m: {"mean": m, "divider": 2 * m, "ped_crossing": 0.0, "boundary": m}  # noqa: E731
    r = {"rung": rung, "world": "rich", "what": "x", "ap_chamfer": aps(chamfer), "ap_raster": aps(raster),
         "budget": {"steps": steps, "train_frames": 8, "val_frames": 2, "seed": seed, "set": list(extra),
                    "recipe": "mapvr"},
         "val": [[50, raster / 2, chamfer / 2], [100, raster, chamfer]], "wall_s": 10.0}
    path.write_text(json.dumps(r))
    return str(path)


def test_means_spreads_and_paired_differences_by_hand(cs, tmp_path):
    a = [_record(tmp_path / f"a{s}.json", "ra", s, c) for s, c in ((0, 4.0), (1, 6.0), (2, 8.0))]
    b = [_record(tmp_path / f"b{s}.json", "rb", s, c, raster=r) for s, c, r in ((0, 5.0, 2.0), (1, 9.0, 5.0))]
    floor = tmp_path / "floor.json"
    floor.write_text(json.dumps({"rungs": {"floor": {"ap_chamfer": {"mean": 1.5}}}}))
    assert cs.main(["--variant", f"a={a[0]}", *a[1:], "--variant", f"b={b[0]}", b[1], "--baseline", "a",
                    "--floor", str(floor), "--out", str(tmp_path), "--stem", "t"]) == 0
    out = json.loads((tmp_path / "t.json").read_text())
    ra, rb = out["results"]["a"], out["results"]["b"]
    assert ra["ap_chamfer"]["mean"] == 6.0 and ra["ap_chamfer"]["std"] == 2.0  # sample std of 4, 6, 8
    assert ra["ap_chamfer"]["divider"] == 12.0 and ra["ap_chamfer"]["seeds"] == {"0": 4.0, "1": 6.0, "2": 8.0}
    p = rb["paired"]["ap_chamfer"]  # over the common seeds 0 and 1: +1 and +3
    assert p["seeds"] == {"0": 1.0, "1": 3.0} and p["mean"] == 2.0 and abs(p["std"] - 2 ** 0.5) < 1e-12
    q = rb["paired"]["ap_raster"]  # AP_raster 2 and 5 against 1 and 1: +1 and +4
    assert q["seeds"] == {"0": 1.0, "1": 4.0} and q["mean"] == 2.5 and abs(q["std"] - 4.5 ** 0.5) < 1e-12
    assert out["floor"] == 1.5 and out["budget"]["a"]["steps"] == 100
    md = (tmp_path / "t.md").read_text()
    assert "| a | 3 | 6.0 +- 2.0 | 4.0 / 6.0 / 8.0 |" in md and "+2.0 +- 1.4 (+1.0 / +3.0) | +2.5 +- 2.1 (+1.0 / +4.0) |" in md
    assert (tmp_path / "t_curves.png").stat().st_size > 1000
    # one seed: its value without a spread (a std of one value is not a spread)
    assert cs.main(["--variant", f"a={a[0]}", "--variant", f"b={b[0]}", "--baseline", "a",
                    "--out", str(tmp_path), "--stem", "one"]) == 0
    md = (tmp_path / "one.md").read_text()
    assert md.startswith("# Camera variants over seeds\n")  # the default heading
    assert "| b | 1 | 5.0 | 5.0 |" in md and "| 2.0 | +1.0 (+1.0) | +1.0 (+1.0) |" in md and "+-" not in md.split("|---|")[-1]


def test_records_of_two_budgets_or_a_repeated_seed_are_refused(cs, tmp_path):
    r0 = _record(tmp_path / "r0.json", "ra", 0, 4.0)
    r1 = _record(tmp_path / "r1.json", "ra", 1, 4.0, steps=200)
    with pytest.raises(ValueError, match="seed 1 has steps=200.*not one budget"):
        cs.load_variant("a", [r0, r1])
    with pytest.raises(ValueError, match="two records of seed 0"):
        cs.load_variant("a", [r0, r0])
    r2 = _record(tmp_path / "r2.json", "rb", 2, 4.0)
    with pytest.raises(ValueError, match="records of rungs"):
        cs.load_variant("a", [r0, r2])
    assert cs.mean_std([3.0]) == (3.0, 0.0)


def test_title_names_the_markdown_heading_and_an_empty_one_is_refused(cs, tmp_path, capsys):
    a = _record(tmp_path / "a0.json", "ra", 0, 4.0)
    assert cs.main(["--variant", f"a={a}", "--out", str(tmp_path), "--stem", "t", "--title", "C, L and C & L"]) == 0
    md = (tmp_path / "t.md").read_text()
    assert md.startswith("# C, L and C & L\n") and "Camera variants" not in md
    with pytest.raises(SystemExit):
        cs.main(["--variant", f"a={a}", "--out", str(tmp_path), "--stem", "u", "--title", " "])
    assert "--title: expected a non-empty heading" in capsys.readouterr().err
