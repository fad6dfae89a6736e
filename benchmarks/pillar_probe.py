"""What the LiDAR pillar features see at initialisation: position, or the sweep's content?

A probe of ``PillarEncoder.scatter`` (the pillar feature net's output grid, before the BEV
backbone) on synthetic sweeps of ``configs/lidar_cpu.yaml``'s world, for each
``pillar_features`` scale (``metres``: PointPillars' decorated points; ``unit``: positions in
``[-1, 1]``, offsets in pillar widths). Each input change is applied to every point of the
sweep, and the table gives the relative change of the features over the occupied pillars,
``||F(changed) - F|| / ||F||``, mean over ``--frames`` sweeps and ``--inits`` random
initialisations:

- ``intensity -> 0``: the paint's signal (markings return brighter) removed;
- ``intensity inverted`` (``255 - i``);
- ``z + 0.15 m``: the whole cloud raised by a curb's height.

A change that the features barely register is one that the network must first learn to see.

    python benchmarks/pillar_probe.py [--frames 3] [--inits 3] [--out benchmarks/results/pillar_probe.md]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
from _machine import cpu_name  # noqa: E402  (run as a script: its own folder is on sys.path)

CHANGES = {
    "intensity -> 0": lambda p: _with_column(p, 3, torch.zeros_like(p[..., 3])),
    "intensity inverted": lambda p: _with_column(p, 3, 255.0 - p[..., 3]),
    "z + 0.15 m": lambda p: _with_column(p, 2, p[..., 2] + 0.15),
}


def _with_column(points: torch.Tensor, col: int, values: torch.Tensor) -> torch.Tensor:
    out = points.clone()
    out[..., col] = values
    return out


def sweeps(frames: int):
    """``frames`` synthetic sweeps ``(1, N, 5)`` of ``configs/lidar_cpu.yaml``'s training world."""
    from geomap.engine.config import load_config
    from geomap.engine.inputs import InputBuilder
    from geomap.engine.train import build_frames

    cfg = load_config(ROOT / "configs" / "lidar_cpu.yaml", [f"data.train_frames={frames}"])
    builder = InputBuilder("lidar", cfg.canvas(), classes=cfg.class_table(), lidar=cfg.lidar_config())
    return cfg, [builder.sample(f, k)["points"][None].float() for k, f in enumerate(build_frames(cfg, "train"))]


def sensitivity(encoder, points: torch.Tensor) -> dict:
    """Relative feature change ``{change: float}`` of one sweep ``(1, N, D)``."""
    n = torch.tensor([points.shape[1]])
    with torch.no_grad():
        base = encoder.scatter(points, n)
        occupied = base.abs().sum(1) > 0
        ref = base[:, :, occupied[0]]
        return {name: float((encoder.scatter(change(points), n)[:, :, occupied[0]] - ref).norm() / ref.norm())
                for name, change in CHANGES.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--inits", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "pillar_probe.md")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from geomap.model.pillars import PILLAR_FEATURES, PillarEncoder

    cfg, clouds = sweeps(args.frames)
    m = cfg.model_config()
    rows = []
    for features in PILLAR_FEATURES:
        vals = []
        for init in range(args.inits):
            torch.manual_seed(init)
            enc = PillarEncoder(m.x_range, m.y_range, m.pc_z_range, m.pillar_size, pillar_channels=m.pillar_channels,
                                bev_size=m.bev_size, features=features)
            vals += [sensitivity(enc, p) for p in clouds]
        rows.append((features, {k: float(np.mean([v[k] for v in vals])) for k in CHANGES}))
    points = [p.shape[1] for p in clouds]
    cmd = "python benchmarks/pillar_probe.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = ["# Pillar features at initialisation (pillar_probe.py)", "",
             f"Command: `{cmd.strip()}`; machine: {cpu_name()}, 1 thread, torch {torch.__version__}.", "",
             f"{len(clouds)} synthetic sweeps of `configs/lidar_cpu.yaml` ({min(points)}-{max(points)} points), "
             f"pillars {m.pillar_size[0]} m, {args.inits} initialisations each. Relative change of the pillar "
             "features over the occupied pillars:", "",
             "| pillar_features | " + " | ".join(CHANGES) + " |", "|---|" + "---|" * len(CHANGES)]
    lines += [f"| {f} | " + " | ".join(f"{100 * v[k]:.1f} %" for k in CHANGES) + " |" for f, v in rows]
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
