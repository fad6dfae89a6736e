"""Score trained runs again on a larger validation set: the ladder's records, rescored.

A ladder run validates on 16 frames (``--val-frames``): enough to follow a curve, not to rank two
variants whose difference is a few points (at 16 frames the three seeds of the camera config read
33.2 / 41.2 / 32.6 AP_Chamfer; the spread is mostly the frames'). This script reloads each run's
final checkpoint, predicts the first ``--frames`` validation frames of its world (the run's own
16 first, then the same stream on; inputs built as its validation builds them, so the 16 reproduce
the record's AP to the last digit, which is checked), and writes a copy of the run's record whose
``ap_chamfer``, ``ap_raster`` and ``jaggedness`` are those of the larger set, ``budget.val_frames`` its
size, and ``rescored`` what was done. ``benchmarks/camera_seeds.py`` then aggregates the copies as
it does the records (means, spreads, paired differences).

Usage::

    python benchmarks/rescore.py --run RECORD=CHECKPOINT [--run ...] --frames 96 --out DIR
    python benchmarks/camera_seeds.py --variant a=DIR/<record>_val96.json ... --stem ..._val96

Writes ``<out>/<record stem>_val<frames>.json`` per run.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))
from _machine import cpu_name  # noqa: E402

TOLERANCE = 1e-6  # points: the record's AP against its own frames' AP recomputed here


def _inputs_key(cfg, n: int) -> str:
    """What a run's validation inputs depend on: its data section (less the training folder and
    sizes), world seed, pixel surface and the number of frames."""
    data = {k: v for k, v in cfg.to_dict()["data"].items() if k not in ("rendered", "train_frames", "val_frames")}
    return json.dumps([data, cfg.seed, cfg.model_config().lifting.pixel_surface, n], sort_keys=True, default=str)


def predict_validation(ckpt: Path, n_frames: int, cache: dict | None = None):
    """The predictions of one checkpoint on the first ``max(n_frames, data.val_frames)``
    validation frames of its world.

    The inputs are the run's validation samples (:class:`~geomap.engine.inputs.InputBuilder`
    of its config without augmentation, frame ``i``'s seed ``sample_seed(seed + VAL_SEED_OFFSET, i)``),
    so its own ``data.val_frames`` first frames are the ones it was scored on. ``cache`` (a dict)
    keeps frames and inputs between runs that see the same samples (the recipes and liftings of
    one world seed): one render for all.

    Returns:
        ``(cfg, predicted frames)``.
    """
    from geomap.engine.config import TrainConfig
    from geomap.engine.inputs import InputBuilder, sample_seed
    from geomap.engine.predict import load_model, predict_frames
    from geomap.engine.train import VAL_SEED_OFFSET, build_frames

    net, cfg = load_model(ckpt)
    n = max(int(n_frames), cfg.data.val_frames)
    builder = InputBuilder.from_config(cfg).without_augmentation()
    cache = {} if cache is None else cache
    key = _inputs_key(cfg, n)
    if key not in cache:
        frames = build_frames(TrainConfig.from_dict(cfg.to_dict(), [f"data.val_frames={n}"]), "val")
        seed = cfg.seed + VAL_SEED_OFFSET  # the samples predict_frames (the run's validation) builds
        cache[key] = frames, [builder.sample(f, sample_seed(seed, i)) for i, f in enumerate(frames)]
    frames, inputs = cache[key]
    preds = predict_frames(net, frames, builder, cfg.canvas(), batch_size=cfg.train.batch_size,
                           max_det=cfg.eval.max_det, score_threshold=cfg.eval.score_threshold, inputs=inputs)
    return cfg, preds


def rescore(record: dict, ckpt: Path, n_frames: int, cache: dict | None = None) -> dict:
    """A copy of a ladder ``record`` scored on ``n_frames`` validation frames by its checkpoint.

    Raises:
        ValueError: the checkpoint is not the record's run (its own frames' AP differs from the
            record's by more than ``TOLERANCE`` points, or its seed differs).
    """
    from geomap.engine.train import evaluate_frames
    from geomap.metrics.quality import polyline_quality

    cfg, preds = predict_validation(ckpt, n_frames, cache)
    own = cfg.data.val_frames
    seed = int(record["budget"]["seed"])
    if cfg.seed != seed:
        raise ValueError(f"checkpoint {ckpt}: seed {cfg.seed}, the record's is {seed}")
    kw = {"canvas": cfg.canvas(), "classes": cfg.class_table()}
    check = float(evaluate_frames(preds[:own], ("chamfer",), **kw)["ap_chamfer"]["mean"])
    if abs(check - float(record["ap_chamfer"]["mean"])) > TOLERANCE:
        raise ValueError(f"checkpoint {ckpt}: its {own} validation frames score AP_Chamfer {check:.6f}, the record "
                         f"{float(record['ap_chamfer']['mean']):.6f}: not the record's run")
    n = max(int(n_frames), own)
    res = evaluate_frames(preds[:n], ("raster", "chamfer"), **kw)
    quality = polyline_quality(preds[:n], classes=cfg.class_table())
    out = dict(record)
    out["ap_chamfer"], out["ap_raster"] = res["ap_chamfer"], res["ap_raster"]
    out["jaggedness"] = quality["pred"]["jaggedness"]
    out["budget"] = {**record["budget"], "val_frames": n}
    out["rescored"] = {"frames": n, "checkpoint": str(ckpt), "own_frames": own,
                       "own": {"ap_chamfer": record["ap_chamfer"], "ap_raster": record["ap_raster"],
                               "jaggedness": record.get("jaggedness")},
                       "note": "ap_chamfer, ap_raster, jaggedness on the larger set; val (the curve) is the run's own"}
    return out


def split_pair(ap, item: str, flag: str, left: str, files=(False, True)) -> tuple[str, Path]:
    """``LEFT=PATH`` of a repeated flag, or ``ap.error`` naming the flag; ``files`` says which
    sides must be existing files.

    Example:
        >>> split_pair(None, "a=" + __file__, "--run", "NAME")[0]
        'a'
    """
    a, sep, b = item.partition("=")
    if not sep or not a or not b:
        ap.error(f"{flag}: expected {left}=PATH, got {item!r}")
    for side, must in zip((a, b), files):
        if must and not Path(side).is_file():
            ap.error(f"{flag} {item}: no such file {side!r}")
    return a, Path(b)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", action="append", required=True, metavar="RECORD=CHECKPOINT",
                    help="a ladder record (its per-seed JSON) and the last.pt of its run")
    ap.add_argument("--frames", type=int, default=96, help="validation frames (>= the run's own)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if not 1 <= args.frames <= 100_000:
        ap.error(f"--frames: expected an integer in [1, 100000], got {args.frames}")
    pairs = []
    for item in args.run:
        rec, ckpt = split_pair(ap, item, "--run", "RECORD", files=(True, True))
        pairs.append((Path(rec), ckpt))
    import torch
    from tqdm import tqdm

    torch.set_num_threads(1)
    command = "python benchmarks/rescore.py " + shlex.join(argv if argv is not None else sys.argv[1:])
    machine = f"{cpu_name()}, {os.cpu_count()} CPU cores visible, torch {torch.__version__}, 1 thread"
    args.out.mkdir(parents=True, exist_ok=True)
    cache = {}
    for rec, ckpt in tqdm(pairs, desc="rescore", unit="run"):
        t0 = time.perf_counter()
        try:
            out = rescore(json.loads(rec.read_text()), ckpt, args.frames, cache)
        except (ValueError, KeyError) as e:
            ap.error(f"--run {rec}={ckpt}: {e}")
        out["rescored"].update(command=command, machine=machine, seconds=time.perf_counter() - t0)
        path = args.out / f"{rec.stem}_val{out['rescored']['frames']}.json"
        path.write_text(json.dumps(out) + "\n")
        print(f"written {path}: AP_Chamfer {out['rescored']['own']['ap_chamfer']['mean']:.1f} on "
              f"{out['rescored']['own_frames']} frames -> {out['ap_chamfer']['mean']:.1f} on {out['rescored']['frames']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
