"""How much of the map the lifted camera images themselves carry, world by world (no training).

The ladder's lift rungs feed the camera views, lifted onto flat ground by the fixed IPM, to the
raster path; on the flat world that maps (AP_Chamfer 13.7), on the rich world's halves (its look on
flat ground, its relief with the plain look) it does not (4.0 / 3.7). ``pix_rich`` / ``pixz_rich``:
the rich camera rung's own images lifted here onto the flat ground / onto the true ground (the
relief's heights, ``FeatureLifter(surface=)``): what a lift that knows the ground gives back;
``pixl_rich``: onto the ground measured from a LiDAR sweep of the same scene
(:func:`geomap.bev.ground_from_points`). That is either information the
lift loses (the relief moves the markings off their flat-ground cells; facades, shadows and fog
cover them) or learning that the network does not do with information that is there. This
script measures the first without any network: the BEV readout
(:mod:`geomap.engine.readout`) fitted on hand-made features of the lifted image itself, at the
decoder's BEV grid: the image area-resized to the grid and to twice the grid (the latter folded
into 4 channels per cell), each with its 3 x 3 neighbourhood (135 features per cell). The same
readout on the painted raster is the ceiling; on zeroed features the per-cell prior, the floor.

    python benchmarks/lift_readout.py [--worlds flat look relief rich] [--train-samples 256] [--val-frames 64]
    python benchmarks/lift_readout.py --quick
    python benchmarks/lift_readout.py --picture --rendered RENDERED   # lift_readout_ground.png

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
CAMERA_INPUTS = {"pix_rich": ("gkt_rich_pixz", "flat"), "pixz_rich": ("gkt_rich_pixz", "truth"),
                 "pixl_rich": ("gkt_rich_pixl", "lidar")}  # lidar: the ground measured from a sweep (ground_from_points)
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


def contrast_normalized(image, sigma: float):
    """:func:`geomap.model.contrast.local_contrast` of a lifted image over its seen cells (not all
    zero); ``sigma`` 0: the image unchanged."""
    if not sigma:
        return image
    from geomap.model.contrast import local_contrast

    return local_contrast(image, (image.abs().sum(1, keepdim=True) > 0).to(image.dtype), sigma=sigma)


def collect_inputs(samples, indices, classes, grid, lifter=None, surface=False, contrast=0.0):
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
        feats.append(lift_features(contrast_normalized(lifted(inputs, lifter, surface), contrast), grid))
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
        surface = CAMERA_INPUTS[name][1] in ("truth", "lidar")  # onto the samples' ground_height
    n = min(args.train_samples, len(tr.train_set))
    train_f, train_m = collect_inputs(tr.train_set, range(n), tr.classes, grid, lifter, surface, args.contrast)
    val_set = TrainSamples(MapDataset(tr.val_frames, canvas=tr.canvas, classes=tr.classes,
                                      num_points=tr.model_cfg.num_points, seed=cfg.seed),
                           tr.builder.without_augmentation(), seed=cfg.seed + VAL_SEED_OFFSET)
    val_f, val_m = collect_inputs(val_set, range(len(val_set)), tr.classes, grid, lifter, surface, args.contrast)
    torch.manual_seed(0)
    res = readout_scores(train_f, train_m, val_f, val_m, steps=args.steps)
    names = list(tr.classes.names)
    return {"readout_ap": {"mean": 100 * res["mean_ap"], **{k: 100 * v for k, v in zip(names, res["ap"])}},
            "prior_ap": {"mean": 100 * res["mean_prior_ap"], **{k: 100 * v for k, v in zip(names, res["prior_ap"])}},
            "train_samples": n, "val_frames": len(val_set), "bev_size": list(grid), "features": int(train_f.shape[1]),
            "input": cfg.data.input, "wall_s": time.perf_counter() - t0}


def draw_ground(args, path: Path, frames=(0, 1, 2)) -> Path:
    """The rich camera rung's images of a few training samples lifted onto the flat ground and
    onto the true ground, the ground truth's outline over both, and the true ground's height."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from camera_ladder import rung_config
    from geomap.bev import FeatureLifter
    from geomap.engine.stream import collate_train
    from geomap.engine.train import Trainer
    from geomap.model._targets import bev_seg_targets
    from geomap.render.canvas import Canvas

    cfg = rung_config("gkt_rich_pixz", _ladder_args(args), rendered=args.rendered is not None)
    tr = Trainer(cfg, progress=False)
    lifter = FeatureLifter(Canvas(cfg.data.x_range, cfg.data.y_range, *LIFT_GRID))
    fig, axes = plt.subplots(len(frames), 3, figsize=(7.5, 3.6 * len(frames)), squeeze=False)
    x0, x1 = cfg.data.x_range
    y0, y1 = cfg.data.y_range
    ext = (x0, x1, y0, y1)
    for row, i in zip(axes, frames):
        inputs, targets = collate_train([tr.train_set[(i, i)]])
        gt = bev_seg_targets(targets, LIFT_GRID, tr.classes)[0].amax(0).numpy()
        for ax, surface, title in ((row[0], False, "lifted onto the flat ground"),
                                   (row[1], True, "lifted onto the true ground")):
            im = lifted(inputs, lifter, surface)[0].permute(1, 2, 0)
            im = ((im - im.min()) / (im.max() - im.min()).clamp_min(1e-6)).numpy()
            ax.imshow(im, origin="lower", extent=ext, aspect="equal")
            ax.contour(gt, levels=[0.5], colors="red", linewidths=0.6, origin="lower", extent=ext)
            ax.set_title(f"sample {i}: {title}", fontsize=8)
        h = inputs["ground_height"][0].numpy()
        lim = float(abs(h).max())
        m = row[2].imshow(h, origin="lower", extent=ext, cmap="coolwarm", vmin=-lim, vmax=lim)
        row[2].set_title("true ground height (m)", fontsize=8)
        fig.colorbar(m, ax=row[2], fraction=0.05)
    for ax in axes.flat:
        ax.tick_params(labelsize=6)
    fig.suptitle("Rich world: the flat-ground lift moves the far markings off the ground truth (red)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=60)
    plt.close(fig)
    return path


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
                    help="inputs: raster, lift_<world> (the lift rungs' samples), pix_rich / pixz_rich / pixl_rich "
                         "(the camera rung's images lifted onto the flat / the true / the LiDAR-measured ground)")
    ap.add_argument("--train-samples", type=int, default=256)
    ap.add_argument("--train-frames", type=int, default=512, help="the rendered folders' size (their names)")
    ap.add_argument("--val-frames", type=int, default=64)
    ap.add_argument("--steps", type=int, default=300, help="readout fitting steps")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rendered", default=None, help="the ladder's rendered folders (default: render on the fly)")
    ap.add_argument("--quick", action="store_true", help="8 training samples, 4 validation frames, 30 steps")
    ap.add_argument("--contrast", type=float, default=0.0, metavar="SIGMA",
                    help="local contrast normalization of the lifted images first (Gaussian sigma in lifted "
                         "pixels; 0: off), geomap.model.contrast.local_contrast")
    ap.add_argument("--picture", action="store_true",
                    help="only draw lift_readout_ground.png: rich camera samples lifted onto the flat and the true ground")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    if args.quick:
        args.train_samples, args.val_frames, args.steps, args.train_frames = 8, 4, 30, 8
    if args.picture:
        args.out.mkdir(parents=True, exist_ok=True)
        print(f"written {draw_ground(args, args.out / 'lift_readout_ground.png')}")
        return 0
    from tqdm import tqdm

    results = {}
    for name in tqdm(args.worlds, desc="lift readout", unit="input"):
        results[name] = readout_world(name, args)
    command = "python benchmarks/lift_readout.py " + " ".join(sys.argv[1:] if argv is None else argv)
    machine = f"{cpu_name()}, torch threads {args.threads}, Python {platform.python_version()}"
    args.out.mkdir(parents=True, exist_ok=True)
    stem = ("lift_readout_quick" if args.quick else "lift_readout") + (f"_lcn{args.contrast:g}" if args.contrast else "")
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
