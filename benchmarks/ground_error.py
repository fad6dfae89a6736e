"""How well a camera run's ground matches the synthetic world's: learned or measured.

A learned-ground run (``model.lifting.pixel_surface=learned``) predicts each BEV cell's ground
height (``outputs["ground_height"]``); this script scores it on the run's own validation frames
against the synthetic world's relief (the input ``ground_height`` resampled to the prediction's
grid) as the mean absolute error in metres, next to the flat-ground guess (height 0 everywhere:
the mean absolute height). ``--measured``: the same score for the ground measured from a LiDAR
sweep of each validation frame (:func:`geomap.bev.ground_from_points`, the ladder rung
``gkt_rich_pixl``'s input), no run needed.

    python benchmarks/ground_error.py RUN/last.pt [RUN2/last.pt ...] [--val-frames 32]
    python benchmarks/ground_error.py --measured [--seed 0] [--val-frames 32]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's geomap (a worktree's), not the one installed in the environment


def ground_mae(pred, truth) -> tuple[float, float]:
    """``(MAE of pred, MAE of the flat guess)`` in metres: ``pred`` ``(B, Hb, Wb)`` against ``truth``
    ``(B, Hg, Wg)`` bilinearly resampled to the prediction's grid (the same BEV range).

    Example:
        >>> import torch
        >>> ground_mae(torch.zeros(1, 2, 2), torch.ones(1, 4, 4))
        (1.0, 1.0)
    """
    from torch.nn import functional as F

    t = F.interpolate(truth[:, None].float(), size=tuple(pred.shape[1:]), mode="bilinear", align_corners=False)[:, 0]
    return float((pred.float() - t).abs().mean()), float(t.abs().mean())


def run_error(path: Path, val_frames: int) -> tuple[float, float]:
    """:func:`ground_mae` over a run's first ``val_frames`` validation frames (batches of 8)."""
    import torch

    from geomap.data import MapDataset
    from geomap.engine.config import TrainConfig
    from geomap.engine.predict import load_model
    from geomap.engine.stream import TrainSamples, collate_train
    from geomap.engine.train import VAL_SEED_OFFSET, Trainer

    net, cfg = load_model(path)
    if cfg.model_config().lifting.pixel_surface != "learned":
        raise ValueError(f"{path}: not a learned-ground run (model.lifting.pixel_surface="
                         f"{cfg.model_config().lifting.pixel_surface!r})")
    cfg = TrainConfig.from_dict(cfg.to_dict(), [f"data.val_frames={val_frames}", "data.workers=0"])
    tr = Trainer(cfg, progress=False)
    tr.net.load_state_dict(net.state_dict())
    tr.net.eval()
    val = TrainSamples(MapDataset(tr.val_frames, canvas=tr.canvas, classes=tr.classes,
                                  num_points=tr.model_cfg.num_points, seed=cfg.seed),
                       tr.builder.without_augmentation(), seed=cfg.seed + VAL_SEED_OFFSET)
    preds, truths = [], []
    with torch.no_grad():
        for lo in range(0, len(val), 8):
            inputs, _ = collate_train([val[i] for i in range(lo, min(lo + 8, len(val)))])
            preds.append(tr.net(inputs)["ground_height"])
            truths.append(inputs["ground_height"])
    return ground_mae(torch.cat(preds), torch.cat(truths))


def measured_error(seed: int, val_frames: int, rung: str = "gkt_rich_pixl") -> tuple[float, float]:
    """:func:`ground_mae` of the LiDAR-measured ground (the input ``ground_height`` of the ladder
    rung ``rung``, ``model.lifting.pixel_surface=lidar``) over its first ``val_frames``
    validation frames of world seed ``seed``, against the relief."""
    import torch

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from camera_ladder import rung_config
    from geomap.data import MapDataset
    from geomap.engine.inputs import InputBuilder, sample_seed
    from geomap.engine.stream import TrainSamples
    from geomap.engine.train import VAL_SEED_OFFSET, build_frames

    ns = argparse.Namespace(recipe="mapvr", steps=1, val_every=1, seed=seed, train_frames=512, val_frames=val_frames,
                            runs=str(ROOT / "runs" / "ground_error"), set=[], rendered=str(ROOT / "runs" / "rendered"))
    cfg = rung_config(rung, ns, rendered=False)
    if cfg.model_config().lifting.pixel_surface != "lidar":
        raise ValueError(f"rung: {rung!r} does not lift onto the measured ground (pixel_surface="
                         f"{cfg.model_config().lifting.pixel_surface!r})")
    builder = InputBuilder.from_config(cfg).without_augmentation()
    val = TrainSamples(MapDataset(build_frames(cfg, "val")[:val_frames], canvas=cfg.canvas(), classes=cfg.class_table(),
                                  num_points=cfg.model_config().num_points, seed=cfg.seed),
                       builder, seed=cfg.seed + VAL_SEED_OFFSET)  # the validation samples of a run (run_error)
    got, truth = [], []
    for i in range(len(val)):
        item = val[i]
        got.append(item["input"]["ground_height"])
        truth.append(builder.ground_heights(item["frame"], sample_seed(cfg.seed + VAL_SEED_OFFSET, i)))
    return ground_mae(torch.stack(got), torch.stack(truth))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="*", type=Path)
    ap.add_argument("--val-frames", type=int, default=32)
    ap.add_argument("--measured", action="store_true", help="score the LiDAR-measured ground (no run)")
    ap.add_argument("--seed", type=int, default=0, help="the world's seed of --measured")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    if args.measured:
        err, flat = measured_error(args.seed, args.val_frames)
        print(f"seed {args.seed}: validation MAE of the LiDAR-measured ground {err:.3f} m, the flat guess {flat:.3f} m "
              f"({args.val_frames} frames)")
    elif not args.checkpoints:
        ap.error("give run checkpoints or --measured")
    for path in args.checkpoints:
        err, flat = run_error(path, args.val_frames)
        print(f"{path}: validation MAE of the predicted ground {err:.3f} m, the flat guess {flat:.3f} m "
              f"({args.val_frames} frames)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
