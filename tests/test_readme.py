"""The README's Python examples run as written (one namespace, in order) and give the values
derived by hand below."""
import math
import re
from pathlib import Path

import pytest
import torch

README = Path(__file__).resolve().parents[1] / "README.md"


def _point_segment_d2(c, a, b):
    t = torch.clamp(torch.dot(c - a, b - a) / torch.dot(b - a, b - a), 0, 1)
    return float(((a + t * (b - a) - c) ** 2).sum())


def test_readme_python_blocks_run():
    if not README.exists():
        pytest.skip("README.md not found next to the tests (installed copy)")
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) >= 5
    ns: dict = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), ns)

    # render: the line is a ridge exp(-D^2/2) through its points; the ring's interior saturates
    assert ns["mask"].shape == (256, 128) and ns["both"].shape == (2, 256, 128)
    pts = ns["line_px"].detach().double()
    mask = ns["mask"].detach()
    for i, j in [(128, 46), (100, 45), (60, 43)]:      # pixels near the line: value = exp(-D^2 / 2)
        c = torch.tensor([j + 0.5, i + 0.5], dtype=torch.float64)
        d2 = min(_point_segment_d2(c, a, b) for a, b in zip(pts[:-1], pts[1:]))
        assert math.exp(-d2 / 2.0) > 0.1
        assert float(mask[i, j]) == pytest.approx(math.exp(-d2 / 2.0), abs=1e-5)
    assert float(mask[128, 100]) == 0.0                  # 53 px away: beyond the reach
    assert float(ns["area"].max()) > 0.99 and ns["line_m"].grad is not None
    assert int(ns["hard"].sum()) > 0

    # metrics, by hand: the divider prediction is 0.1 m = 0.8 px left -> rounded 1 px; two
    # dilated (5 px wide) vertical lines 1 px apart have IoU 4/6 >= 0.50, every line threshold
    # matches -> AP 1. The crossing moves one corner by 0.2 m -> AP 1. No boundary at all:
    # -1 (absent) in AP_raster, AP 0 in AP_Chamfer, so its mAP is 2/3.
    r = ns["r"]
    assert r["line"]["AP,0.25:0.50,divider,100"] == pytest.approx(1.0)
    assert r["line"]["AP,0.25:0.50,boundary,100"] == -1
    assert ns["raster_summary"](r)["mean"] == pytest.approx(1.0)
    chamfer = ns["ap_chamfer"]([ns["MapFrame"](gt=ns["gt"], dt=ns["dt"])])
    assert chamfer["mAP"] == pytest.approx(2 / 3) and chamfer["boundary"] == 0.0

    # data: resampling by arc length of a 10 m segment into 5 points
    assert ns["resample_polyline"]([[0, 0], [10, 0]], n=5)[:, 0].tolist() == [0.0, 2.5, 5.0, 7.5, 10.0]
    assert ns["batch"]["points"][0].shape[1:] == (20, 2)

    # bev and model
    assert ns["rig"].names[0] == "CAM_FRONT" and ns["views"]["images"].shape == (6, 3, 90, 160)
    assert ns["bev"].shape == (3, 120, 60)
    assert ns["out"]["points"][-1].shape == (2, 50, 20, 2)
    assert torch.isfinite(ns["loss"]) and {"focal", "l1", "dice"} <= set(ns["terms"])
