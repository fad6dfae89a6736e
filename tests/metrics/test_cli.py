"""``geomap eval raster|chamfer|all`` through geomap.cli.main on temporary files."""
from __future__ import annotations

import json

import pytest

from geomap.cli import main
from geomap.data import MapFrame
from geomap.metrics import ap_chamfer, ap_raster, write_maptr
from tests.metrics import gen


@pytest.fixture()
def frames_file(tmp_path):
    frames = gen.make_frames(21, 6)
    p = tmp_path / "frames.json"
    p.write_text(json.dumps(frames))
    return p, frames


def test_raster(tmp_path, frames_file, capsys):
    p, frames = frames_file
    out = tmp_path / "res.json"
    assert main(["eval", "raster", str(p), "--out", str(out), "--quiet"]) == 0
    res = json.loads(out.read_text())
    assert res == json.loads(json.dumps(ap_raster(frames)))
    assert list(res) == ["line", "polygon"] and "AR,0.50:0.75,ped_crossing,10" in res["polygon"]
    text = capsys.readouterr().out
    assert "AP_raster [line]" in text and "divider" in text and "AP_raster (paper)" in text


def test_chamfer_and_all_with_plots(tmp_path, frames_file, capsys):
    p, frames = frames_file
    out = tmp_path / "c.json"
    assert main(["eval", "chamfer", str(p), "--out", str(out), "--quiet"]) == 0
    assert json.loads(out.read_text()) == ap_chamfer(frames)
    out2 = tmp_path / "all.json"
    assert main(["eval", "all", str(p), "--out", str(out2), "--plot", str(tmp_path / "plots"), "--workers", "2",
                 "--quiet"]) == 0
    both = json.loads(out2.read_text())
    assert set(both) == {"raster", "chamfer"} and both["chamfer"] == ap_chamfer(frames)
    pngs = sorted(x.name for x in (tmp_path / "plots").iterdir())
    assert "pr_chamfer_divider.png" in pngs and "pr_raster_ped_crossing.png" in pngs
    assert all((tmp_path / "plots" / n).read_bytes()[:4] == b"\x89PNG" for n in pngs)
    text = capsys.readouterr().out
    assert "AP_Chamfer" in text and "mAP" in text


def test_maptr_files(tmp_path, frames_file):
    _, frames = frames_file
    mf = [MapFrame.from_toolkit(f, i) for i, f in enumerate(frames)]
    for i, f in enumerate(mf):
        f.sample_token = f"s{i}"
    write_maptr(mf, tmp_path / "pred.json", tmp_path / "gt.json")
    out = tmp_path / "c.json"
    assert main(["eval", "chamfer", "--pred", str(tmp_path / "pred.json"), "--gt", str(tmp_path / "gt.json"),
                 "--out", str(out), "--quiet"]) == 0
    assert json.loads(out.read_text()) == ap_chamfer(frames)


def test_errors_are_one_line(tmp_path, frames_file, capsys):
    p, _ = frames_file
    assert main(["eval", "raster", str(tmp_path / "missing.json")]) == 2
    assert main(["eval", "chamfer", "--pred", str(p)]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"gt": [{"class": 0, "pts": [[0, 0]]}], "dt": []}]))
    assert main(["eval", "chamfer", str(bad), "--quiet"]) == 2
    assert main(["eval", "chamfer", str(bad), "--quiet", "--skip-short-gt"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("geomap: error: ") for line in err)
    assert "missing.json" in err[0] and "--pred and --gt" in err[1] and "gt[0]" in err[2]
    assert not (tmp_path / "out.json").exists()
