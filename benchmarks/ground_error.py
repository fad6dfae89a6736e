"""How well a learned-ground camera run predicts the ground (``model.lifting.pixel_surface=learned``).

The run's network predicts each BEV cell's ground height (``outputs["ground_height"]``); this
script scores it on the run's own validation frames against the synthetic world's relief (the
input ``ground_height`` resampled to the prediction's grid) as the mean absolute error in metres,
next to the flat-ground guess (height 0 everywhere: the mean absolute height).

    python benchmarks/ground_error.py RUN/last.pt [RUN2/last.pt ...] [--val-frames 32]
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--val-frames", type=int, default=32)
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    for path in args.checkpoints:
        err, flat = run_error(path, args.val_frames)
        print(f"{path}: validation MAE of the predicted ground {err:.3f} m, the flat guess {flat:.3f} m "
              f"({args.val_frames} frames)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
