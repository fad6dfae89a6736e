"""benchmarks/pillar_probe.py: the relative feature change of an input change (no sweeps simulated)."""
from __future__ import annotations

import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import pillar_probe  # noqa: E402
from geomap.model.pillars import PillarEncoder  # noqa: E402


def test_sensitivity_is_the_relative_change_over_occupied_pillars():
    torch.manual_seed(0)
    enc = PillarEncoder((-15.0, 15.0), (-30.0, 30.0), (-5.0, 3.0), (0.6, 0.6), pillar_channels=8,
                        bev_size=(25, 12), features="unit")
    g = torch.Generator().manual_seed(1)
    pts = torch.rand(1, 200, 5, generator=g) * torch.tensor([28.0, 58.0, 1.0, 0.0, 0.0]) - torch.tensor(
        [14.0, 29.0, 0.0, 0.0, 0.0])
    dark = pillar_probe.sensitivity(enc, pts)
    assert dark["intensity -> 0"] == 0.0  # every intensity is already 0: nothing changes
    assert dark["intensity inverted"] > 0.05 and dark["z + 0.15 m"] > 0.0
    # by hand: the same norm ratio computed here
    n = torch.tensor([200])
    raised = pts.clone()
    raised[..., 2] += 0.15
    with torch.no_grad():
        base = enc.scatter(pts, n)
        occ = base.abs().sum(1)[0] > 0
        want = (enc.scatter(raised, n)[:, :, occ] - base[:, :, occ]).norm() / base[:, :, occ].norm()
    assert abs(dark["z + 0.15 m"] - float(want)) < 1e-6
