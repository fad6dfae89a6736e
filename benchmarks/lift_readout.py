"""How much of the map the lifted camera images themselves carry, world by world (no training).

The ladder's lift rungs feed the camera views, lifted onto flat ground by the fixed IPM, to the
raster path; on the flat world that maps (AP_Chamfer 13.7), on the rich world's halves (its look on
flat ground, its relief with the plain look) it does not (4.0 / 3.7). ``pix_rich`` / ``pixz_rich``:
the rich camera rung's own images lifted here onto the flat ground / onto the true ground (the
relief's heights, ``FeatureLifter(surface=)``): what a lift that knows the ground gives back. That is either information the
lift loses (the relief moves the markings off their flat-ground cells; facades, shadows and fog
cover them) or learning that the network does not do with information that is there. This
script measures the first without any network: the BEV readout
(:mod:`geomap.engine.readout`) fitted on hand-made features of the lifted image itself, at the
decoder's BEV grid: the image area-resized to the grid and to twice the grid (the latter folded
into 4 channels per cell), each with its 3 x 3 neighbourhood (135 features per cell). The same
readout on the painted raster is the ceiling; on zeroed features the per-cell prior, the floor.

    python benchmarks/lift_readout.py [--worlds flat look relief rich] [--train-samples 256] [--val-frames 64]
    python benchmarks/lift_readout.py --quick

Writes ``lift_readout.{md,json}`` under ``--out`` (a hand-written ``## Analysis`` section is kept).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))  # this checkout's geomap (a worktree's), not the one installed in the environment
from _machine import cpu_name  # noqa: E402

WORLD_NAMES = ("flat", "look", "relief", "rich")
# the camera rungs' images (their rendered folders, with the training resize / crop), lifted here:
# name -> (the ladder rung whose samples they are, the ground they are lifted onto)
CAMERA_INPUTS = {"pix_rich": ("gkt_rich_pixz", "flat"), "pixz_rich": ("gkt_rich_pixz", "truth")}
LIFT_GRID = (128, 64)
ALL_INPUTS = ["raster", *WORLD_NAMES, *CAMERA_INPUTS]


def lift_features(image, grid):
    """Hand-made per-cell features of a lifted BEV image.

    Args:
        image: ``(N, 3, H, W)`` the lifted views (or any ``(N, K, H, W)`` BEV input).
        grid: ``(Hb, Wb)`` the BEV grid to read out at.

    Returns:
        ``(N, 9 K + 36 K, Hb, Wb)``: the image area-resized to the grid, and to twice the grid
        folded into 4 channels per cell, each with its 3 x 3 neighbourhood (zero padded).

    Example:
        >>> import torch
        >>> lift_features(torch.rand(2, 3, 128, 64), (50, 25)).shape
        torch.Size([2, 135, 50, 25])
    """
    import torch
    from torch.nn import functional as F

    hb, wb = grid
    coarse = F.interpolate(image, size=(hb, wb), mode="area")
    fine = F.pixel_unshuffle(F.interpolate(image, size=(2 * hb, 2 * wb), mode="area"), 2)
    return torch.cat([F.unfold(x, 3, padding=1).view(x.shape[0], -1, hb, wb) for x in (coarse, fine)], 1)


def lifted(inputs: dict, lifter=None, surface: bool = False):
    """The BEV image of a batch: the lift / raster rungs' ``bev`` input, or (camera inputs) the
    images lifted by ``lifter`` (:class:`geomap.bev.FeatureLifter`) onto the flat ground or, with
    ``surface``, onto the true ground ``inputs["ground_height"]``."""
    if lifter is None:
        return inputs["bev"].float()
    im = inputs["images"].float()
    return lifter(im, inputs["intrinsics"], inputs["cam_to_ego"], tuple(im.shape[-2:]),
                  surface=inputs["ground_height"] if surface else None)[0]


def collect_inputs(samples, indices, classes, grid, lifter=None, surface=False):
    """``(features, masks)`` of sample-set items: :func:`lift_features` of their BEV image
    (:func:`lifted`) and the ground truth's BEV masks at ``grid``
    (:func:`geomap.model._targets.bev_seg_targets`)."""
    import torch

    from geomap.engine.stream import collate_train
    from geomap.model._targets import bev_seg_targets

    feats, masks = [], []
    keys = list(indices)
    for lo in range(0, len(keys), 16):
        inputs, targets = collate_train([samples[k] for k in keys[lo:lo + 16]])
        feats.append(lift_features(lifted(inputs, lifter, surface), grid))
        masks.append(bev_seg_targets(targets, grid, classes))
    return torch.cat(feats), torch.cat(masks)


def readout_world(name: str, args) -> dict:
    """The readout of one lift rung's input (``lift_<world>``; ``raster``: the painted raster)."""
    import torch

    from camera_ladder import rung_config
    from geomap.data import MapDataset
    from geomap.engine.config import TrainConfig
    from geomap.engine.readout import readout_scores
    from geomap.engine.stream import collate_train
    from geomap.engine.stream import TrainSamples
    from geomap.engine.train import VAL_SEED_OFFSET, Trainer

    t0 = time.perf_counter()
    rung = CAMERA_INPUTS.get(name, (name if name == "raster" else f"lift_{name}", None))[0]
    cfg = rung_config(rung, _ladder_args(args), rendered=args.rendered is not None)
    cfg = TrainConfig.from_dict(cfg.to_dict(), ["data.workers=0"])
    tr = Trainer(cfg, progress=False)
    tr.net.eval()
    with torch.no_grad():  # the decoder's BEV grid
        grid = tuple(tr.net.bev_features(collate_train([tr.train_set[0]])[0]).shape[-2:])
    lifter, surface = None, False
    if name in CAMERA_INPUTS:  # the camera rung's own images, lifted here at the lift rungs' 128 x 64
        from geomap.bev import FeatureLifter
        from geomap.render.canvas import Canvas

        lifter = FeatureLifter(Canvas(cfg.data.x_range, cfg.data.y_range, *LIFT_GRID))
        surface = CAMERA_INPUTS[name][1] == "truth"
    n = min(args.train_samples, len(tr.train_set))
    train_f, train_m = collect_inputs(tr.train_set, range(n), tr.classes, grid, lifter, surface)
    val_set = TrainSamples(MapDataset(tr.val_frames, canvas=tr.canvas, classes=tr.classes,
                                      num_points=tr.model_cfg.num_points, seed=cfg.seed),
                           tr.builder.without_augmentation(), seed=cfg.seed + VAL_SEED_OFFSET)
    val_f, val_m = collect_inputs(val_set, range(len(val_set)), tr.classes, grid, lifter, surface)
    torch.manual_seed(0)
    res = readout_scores(train_f, train_m, val_f, val_m, steps=args.steps)
    names = list(tr.classes.names)
    return {"readout_ap": {"mean": 100 * res["mean_ap"], **{k: 100 * v for k, v in zip(names, res["ap"])}},
            "prior_ap": {"mean": 100 * res["mean_prior_ap"], **{k: 100 * v for k, v in zip(names, res["prior_ap"])}},
            "train_samples": n, "val_frames": len(val_set), "bev_size": list(grid), "features": int(train_f.shape[1]),
            "input": cfg.data.input, "wall_s": time.perf_counter() - t0}


def table(results: dict, classes=("divider", "ped_crossing", "boundary")) -> list[str]:
    rows = ["| input | readout AP | prior AP | readout - prior | " + " | ".join(classes) + " |",
            "|---|---|---|---|" + "---|" * len(classes)]
    for name, r in results.items():
        ra, pa = r["readout_ap"], r["prior_ap"]
        cls = " | ".join(f"{ra.get(c, float('nan')):.1f} ({pa.get(c, float('nan')):.1f})" for c in classes)
        label = name if name == "raster" or name in CAMERA_INPUTS else "lift_" + name
        rows.append(f"| {label} | {ra['mean']:.1f} | {pa['mean']:.1f} | "
                    f"{ra['mean'] - pa['mean']:+.1f} | {cls} |")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worlds", nargs="+", default=ALL_INPUTS, choices=ALL_INPUTS,
                    help="inputs: raster, lift_<world> (the lift rungs' samples), pix_rich / pixz_rich (the "
                         "camera rung's images lifted onto the flat / the true ground)")
    ap.add_argument("--train-samples", type=int, default=256)
    ap.add_argument("--train-frames", type=int, default=512, help="the rendered folders' size (their names)")
    ap.add_argument("--val-frames", type=int, default=64)
    ap.add_argument("--steps", type=int, default=300, help="readout fitting steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rendered", default=None, help="the ladder's rendered folders (default: render on the fly)")
    ap.add_argument("--quick", action="store_true", help="8 training samples, 4 validation frames, 30 steps")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    if args.quick:
        args.train_samples, args.val_frames, args.steps, args.train_frames = 8, 4, 30, 8
    from tqdm import tqdm

    results = {}
    for name in tqdm(args.worlds, desc="lift readout", unit="input"):
        results[name] = readout_world(name, args)
    command = "python benchmarks/lift_readout.py " + " ".join(sys.argv[1:] if argv is None else argv)
    machine = f"{cpu_name()}, torch threads {args.threads}, Python {platform.python_version()}"
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "lift_readout_quick" if args.quick else "lift_readout"
    (args.out / f"{stem}.json").write_text(json.dumps({"command": command, "machine": machine,
                                                       "inputs": results}, indent=1))
    from train_compare import _keep_analysis

    lines = ["# Lift readout: how much of the map the lifted camera images carry", "",
             f"`{command}` on {machine}.", "",
             f"The BEV readout (a per-cell linear classifier with one bias per class and cell) fitted on "
             f"{args.train_samples} training samples ({args.steps} full-batch Adam steps) to hand-made features of "
             f"each input (the image area-resized to the decoder's BEV grid and to twice it, 3 x 3 neighbourhoods: "
             f"no learned features), scored on {args.val_frames} validation frames: per-pixel AP (points) of the "
             f"ground truth's BEV masks; per class: readout (prior).", ""] + table(results)
    _keep_analysis(args.out / f"{stem}.md", lines)
    print("\n".join(table(results)))
    print(f"written {args.out / (stem + '.md')}")
    return 0


def _ladder_args(args):
    """The namespace :func:`camera_ladder.rung_config` reads (one training step: only the data matter)."""
    return argparse.Namespace(recipe="mapvr", steps=1, val_every=1, seed=args.seed, train_frames=args.train_frames,
                              val_frames=args.val_frames, runs=str(ROOT / "runs" / "lift_readout"), set=[],
                              rendered=args.rendered or str(ROOT / "runs" / "rendered"))


if __name__ == "__main__":
    raise SystemExit(main())
