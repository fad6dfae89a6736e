"""Why mapvr's polylines zig-zag: the recipe's losses alone, on free points, measured.

A controlled probe of the training losses without the network: for each trial, a synthetic
frame's ground truth is fixed; one free 20-point polyline per ground truth starts at the
ground truth's resampled points plus Gaussian noise (``--noise`` metres, as an untrained
network's scatter), and Adam minimizes ``SetCriterion(recipe)`` (the real criterion: matching,
L1, rendered dice, direction term, with the recipe's ``line_grad`` and ``gt_render``) over the
points only. After ``--steps`` steps the jaggedness (share of interior points turning by
more than 90 degrees) and spacing CV of the polylines are measured
(:func:`geomap.metrics.polyline_quality`, ground truth as the floor), with the mean distance
of the points to their matched ground truth's points (metres).

Each variant changes one recipe field from ``mapvr`` with the exact line backward, plus
``maptr`` as the reference and ``mapvr`` as it is now (the public line backward).

    python benchmarks/zigzag_probe.py [--trials 8] [--steps 300] [--out benchmarks/results/zigzag_probe.md]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
from _machine import cpu_name

PAPER = {"line_grad": "exact", "dir_mode": "self", "dir_weight": 0.002}  # the paper's terms, exact backward
VARIANTS = {  # each changes a field or two from the paper's mapvr with the exact line backward
    "maptr": ("maptr", {}),
    "mapvr paper exact": ("mapvr", PAPER),
    "mapvr paper public": ("mapvr", {**PAPER, "line_grad": "public"}),
    "mapvr paper exact gt_render=dense": ("mapvr", {**PAPER, "gt_render": "dense"}),
    "mapvr paper exact dice 5": ("mapvr", {**PAPER, "dice_weight": 5.0}),
    "mapvr paper exact dice 0": ("mapvr", {**PAPER, "dice_weight": 0.0}),
    "mapvr paper exact l1 5": ("mapvr", {**PAPER, "l1_weight": 5.0}),
    "mapvr paper exact dir self 0.02": ("mapvr", {**PAPER, "dir_weight": 0.02}),
    "mapvr paper exact dir 0": ("mapvr", {**PAPER, "dir_weight": 0.0}),
    "mapvr paper exact dir gt 0.005": ("mapvr", {**PAPER, "dir_mode": "gt", "dir_weight": 0.005}),
    "mapvr paper exact dir self_half 0.02": ("mapvr", {**PAPER, "dir_mode": "self_half", "dir_weight": 0.02}),
    "mapvr exact (half-angle 0.05)": ("mapvr", {"line_grad": "exact"}),
    "mapvr (the default: public, half-angle 0.05)": ("mapvr", {}),
}


def probe(recipe, frames, steps: int, noise_m: float, lr: float, seed: int) -> dict:
    """Optimize free points under ``recipe`` for every frame; the quality of the result."""
    from geomap.data import MapDataset, MapElement, MapFrame, collate_maps
    from geomap.metrics.quality import polyline_quality
    from geomap.model import SetCriterion
    from geomap.render import Canvas

    canvas = Canvas()
    crit = SetCriterion(recipe, canvas=canvas)
    ds = MapDataset(frames, perm_pattern="v2")
    span = np.array([canvas.x_range[1] - canvas.x_range[0], canvas.y_range[1] - canvas.y_range[0]])
    out_frames, dist = [], []
    gen = torch.Generator().manual_seed(seed)
    for i in range(len(ds)):
        item = ds[i]
        tg = collate_maps([item])
        gt = item["points"].double()                                           # (n, 20, 2) normalized
        n = gt.shape[0]
        start = gt + torch.randn(gt.shape, generator=gen, dtype=torch.float64) * torch.tensor(noise_m / span)
        pts = torch.nn.Parameter(start.clamp(0.0, 1.0).float()[None])
        logits = torch.zeros(1, n, 3)
        logits[0, torch.arange(n), item["labels"]] = 4.0                       # confident, fixed classes
        opt = torch.optim.Adam([pts], lr=lr)
        for _ in range(steps):
            loss, _ = crit({"logits": [logits], "points": [pts]}, tg)
            opt.zero_grad()
            loss.backward()
            opt.step()
            with torch.no_grad():
                pts.clamp_(0.0, 1.0)
        p_m = canvas.denormalize(pts.detach()[0].double().numpy())
        g_m = canvas.denormalize(gt.numpy())
        rows, cols, _ = crit.last_indices[0]
        dist.append(float(np.mean(np.linalg.norm(p_m[rows] - g_m[cols], axis=-1))))  # same order as matched
        out_frames.append(MapFrame(gt=item["frame"].gt, dt=[MapElement(int(item["labels"][k]), p_m[k], 0.9)
                                                             for k in range(n)]))
    q = polyline_quality(out_frames)
    return {"jaggedness": q["pred"]["jaggedness"], "spacing_cv": q["pred"]["spacing_cv"],
            "gt_jaggedness": q["gt"]["jaggedness"], "gt_spacing_cv": q["gt"]["spacing_cv"],
            "point_dist_m": float(np.mean(dist)), "elements": q["pred"]["elements"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=8, help="synthetic frames (each a few elements)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--noise", type=float, default=1.0, help="std (m) of the initial scatter")
    ap.add_argument("--lr", type=float, default=2e-3, help="Adam step on normalized coordinates")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "zigzag_probe.md")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    from geomap.data import SyntheticWorld
    from geomap.model import get_recipe

    frames = [SyntheticWorld(split="val", seed=7, length=args.trials)[i] for i in range(args.trials)]
    rows = {}
    for name in args.variants:
        base, over = VARIANTS[name]
        t0 = time.perf_counter()
        rows[name] = probe(get_recipe(base, **over), frames, args.steps, args.noise, args.lr, seed=0)
        rows[name]["time_s"] = time.perf_counter() - t0
        print(name, json.dumps(rows[name]))
    cmd = "python benchmarks/zigzag_probe.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = ["# Zig-zag probe: the recipes' losses on free points (zigzag_probe.py)", "",
             f"Command: `{cmd}`; machine: {cpu_name()}, 1 thread, torch {torch.__version__}.", "",
             f"{args.trials} synthetic val frames, every ground truth a free 20-point polyline started at its "
             f"points + N(0, {args.noise} m), {args.steps} Adam steps (lr {args.lr}, normalized coordinates) on "
             "SetCriterion alone. Jaggedness: share of interior points turning > 90 deg (ground truth "
             f"{next(iter(rows.values()))['gt_jaggedness']:.3f}); spacing CV of the segment lengths "
             f"(ground truth {next(iter(rows.values()))['gt_spacing_cv']:.3f}); distance: mean |P_i - G_i| (m) to "
             "the matched ground truth's ordered points.", "",
             "| variant | jaggedness | spacing CV | point distance (m) | time (s) |", "|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['jaggedness']:.3f} | {r['spacing_cv']:.3f} | {r['point_dist_m']:.3f} | "
                     f"{r['time_s']:.0f} |")
    lines += ["", "`paper`: the paper's mapvr terms (self-direction `1 - cos` at 0.002), with the exact or the public "
              "kernel's line backward; the rows without it use the `mapvr` default's half-angle self-direction at 0.05."]
    args.out.write_text("\n".join(lines) + "\n")
    (args.out.with_suffix(".json")).write_text(json.dumps({"command": cmd, "rows": rows}, indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
