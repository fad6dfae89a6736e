"""``geomap train``, ``geomap predict``, ``geomap viz``: the training engine's commands.

- ``geomap train --config configs/quick_cpu.yaml [--set train.steps=50 ...] [--resume C]``
- ``geomap predict --checkpoint runs/x/last.pt [--data val|synthetic|FRAMES.json|AV2_LOG]
  --out P.json [--maptr-layout]``: predictions with their ground truth (toolkit layout), which
  ``geomap eval all P.json`` scores.
- ``geomap viz P.json --out DIR [--frame K ...] [--cameras]``: BEV overlays (and camera views
  with projected vectors); ``geomap viz --log runs/x/log.jsonl --out curves.png``.
"""
from __future__ import annotations

import json
from pathlib import Path

from . import add_command
from ._values import check_index, int_range


def register(subparsers) -> None:
    """Add ``train``, ``predict`` and ``viz`` to the ``geomap`` dispatcher."""
    p = add_command(subparsers, "train")
    p.add_argument("--config", required=True, help="YAML config (see configs/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set train.steps=100 (repeatable)")
    p.add_argument("--resume", default=None, help="continue exactly from a checkpoint")
    p.add_argument("--force", action="store_true",
                   help="train into an out_dir that holds an earlier run, replacing its last.pt, log.jsonl, "
                        "config.yaml and curves.png: they are moved to out_dir/.replaced_run and deleted once the "
                        "new run writes its first checkpoint (put back if it fails before)")
    p.add_argument("--allow-changes", action="store_true",
                   help="with --resume: continue although seed, recipe, data or schedule differ (not exact)")
    p.add_argument("--out-dir", default=None, help="output folder (default: the config's out_dir)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)

    p = add_command(subparsers, "predict")
    p.add_argument("--checkpoint", required=True, help="a checkpoint written by geomap train")
    p.add_argument("--data", default="val",
                   help="'val' (the run's validation frames), 'synthetic', a toolkit FRAMES.json, or an AV2 log dir")
    p.add_argument("--frames", type=int, default=None, help="number of frames (synthetic/AV2; default: the config's)")
    p.add_argument("--out", required=True, help="output predictions JSON")
    p.add_argument("--maptr-layout", action="store_true",
                   help="write MapTR's submission layout instead (ground truth to <stem>_gt.json)")
    p.add_argument("--device", default=None, help="cpu / cuda (default: the config's)")
    p.add_argument("--batch-size", type=int_range(1, 4096), default=4, help="frames per forward pass")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_predict)

    p = add_command(subparsers, "viz")
    p.add_argument("predictions", nargs="?", default=None, help="a predictions JSON (toolkit layout)")
    p.add_argument("--out", required=True, help="output folder (frames) or PNG (with --log)")
    p.add_argument("--frame", type=int, action="append", default=None, help="frame index (repeatable; default 0)")
    p.add_argument("--cameras", action="store_true", help="also draw synthetic camera views with projected vectors")
    p.add_argument("--checkpoint", default=None,
                   help="with --cameras: the run that predicted them (predict --data val); its views are drawn as "
                        "its model saw them (world, appearance, relief, image size) instead of a default re-render")
    p.add_argument("--score", type=float, default=0.3, help="draw predictions scoring at least this")
    p.add_argument("--log", action="append", default=None, metavar="[LABEL=]LOG",
                   help="plot learning curves of training logs (log.jsonl) instead")
    p.set_defaults(func=_viz)


def _train(args) -> int:
    from geomap.engine.config import load_config
    from geomap.engine.train import train

    overrides = list(args.overrides)
    if args.out_dir:
        overrides.append(f"out_dir={args.out_dir}")
    cfg = load_config(args.config, overrides)
    if args.resume is not None and not Path(args.resume).is_file():
        raise FileNotFoundError(f"--resume: no such checkpoint file {args.resume!r}")
    # every check (out_dir, data, checkpoint) runs inside train() before its first write
    result = train(cfg, resume=args.resume, progress=not args.quiet, force=args.force,
                   allow_changes=args.allow_changes, write_config=True)
    val = result.get("last_val") or {}
    summary = {"step": result["step"], "checkpoint": result["checkpoint"], "step_time_s": result["step_time_s"],
               **({"ap_unit": "points (0-100)"} if val else {}),
               **{k: val[k] for k in ("ap_raster", "ap_chamfer") if k in val}}
    print(json.dumps(summary, indent=1))
    return 0


def _load_frames(spec: str, cfg, n):
    from geomap._io import read_frames

    path = Path(spec)
    if path.is_file():
        frames = read_frames(path)
        return frames[:n] if n else frames
    if path.is_dir():
        from geomap.data import av2_frames

        return list(av2_frames(path, virtual=n or cfg.data.val_frames, seed=cfg.seed + 1, canvas=cfg.canvas()))[
            : n or cfg.data.val_frames]
    if spec == "synthetic":
        from geomap.data import SyntheticWorld

        return SyntheticWorld(split="val", seed=cfg.seed, canvas=cfg.canvas(), length=n or cfg.data.val_frames)
    raise FileNotFoundError(f"--data: expected 'val', 'synthetic', a frames JSON or an AV2 log folder, got {spec!r}")


def _device(spec):
    """``--device`` as a ``torch.device`` (``None``: the config's); CUDA must be available."""
    import torch

    if spec is None:
        return None
    try:
        device = torch.device(spec)
    except RuntimeError:
        raise ValueError(f"--device: expected 'cpu' or 'cuda[:i]', got {spec!r}") from None
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"--device: expected 'cpu' or 'cuda[:i]', got {spec!r}")
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device: {spec!r} requested but CUDA is not available (this torch build or machine "
                         f"has no GPU); use --device cpu")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise ValueError(f"--device: {spec!r}: there are {torch.cuda.device_count()} CUDA device(s)")
    return device


def _predict(args) -> int:
    import torch

    from geomap.engine.inputs import InputBuilder
    from geomap.engine.predict import load_model, predict_frames, write_predictions
    from geomap.engine.train import VAL_SEED_OFFSET, build_frames

    from geomap._io import check_not_input

    if args.frames is not None and not 1 <= args.frames <= 1_000_000:
        raise ValueError(f"--frames: expected an integer in [1, 1000000], got {args.frames}")
    if not 1 <= args.batch_size <= 4096:
        raise ValueError(f"--batch-size: expected an integer in [1, 4096], got {args.batch_size}")
    inputs = [args.checkpoint, args.data if Path(args.data).is_file() else None]
    folders = [args.data if Path(args.data).is_dir() else None]
    check_not_input(args.out, inputs, folders=folders)
    if Path(args.out).is_dir():
        raise IsADirectoryError(f"--out: {args.out} is a folder (expected a file path)")
    if args.maptr_layout:
        from geomap.engine.predict import maptr_gt_path

        check_not_input(maptr_gt_path(args.out), inputs, "--out (its ground-truth file)")
    device = _device(args.device)
    net, cfg = load_model(args.checkpoint)
    if args.data == "val":  # the run's own data folders and files
        from geomap.engine.train import data_paths

        files, folders = data_paths(cfg)
        check_not_input(args.out, files, folders=folders)
    device = device or cfg.resolved_device()
    net.to(device)
    if args.data == "val":
        frames = build_frames(cfg, "val")
        if args.frames:
            frames = [frames[i] for i in range(min(args.frames, len(frames)))]
    else:
        frames = _load_frames(args.data, cfg, args.frames)
    if args.frames and len(frames) < args.frames:
        import sys

        print(f"geomap: warning: --frames {args.frames}: {args.data} gives {len(frames)} frames", file=sys.stderr)
    canvas = cfg.canvas()
    # the run's own builder (as its validation): a camera model lifting onto a measured or true ground
    # needs the samples' ground_height, which only the config's builder adds
    builder = InputBuilder.from_config(cfg).without_augmentation()
    preds = predict_frames(net, frames, builder, canvas, batch_size=args.batch_size, max_det=cfg.eval.max_det,
                           score_threshold=cfg.eval.score_threshold, device=device,
                           seed=cfg.seed + VAL_SEED_OFFSET, progress=not args.quiet)
    write_predictions(preds, args.out, maptr_layout=args.maptr_layout, classes=builder.classes)
    if args.maptr_layout:
        from geomap.engine.predict import maptr_gt_path

        print(f"wrote {len(preds)} frames to {args.out} (MapTR layout; ground truth: {maptr_gt_path(args.out)})")
    else:
        print(f"wrote {len(preds)} frames to {args.out}")
    return 0


def _viz(args) -> int:
    from geomap.engine.viz import drawn_line, plot_learning_curves, save_bev

    if args.log:
        runs = {}
        for item in args.log:
            label, _, path = item.rpartition("=")
            runs[label or Path(path).parent.name] = path
        from geomap._io import check_not_input

        check_not_input(args.out, runs.values())
        out = plot_learning_curves(runs, args.out)
        print(f"wrote {out}")
        return 0
    if not args.predictions:
        raise ValueError("viz: expected a predictions JSON (or --log LOG)")
    import math

    from geomap._io import read_frames
    from geomap.render import Canvas

    if not (math.isfinite(args.score) and 0.0 <= args.score <= 1.0):
        raise ValueError(f"--score: expected a score in [0, 1], got {args.score}")
    data = read_frames(args.predictions)
    indices = args.frame or [0]
    for k in indices:
        check_index(k, len(data), "--frame", args.predictions)
    if args.checkpoint and not args.cameras:
        raise ValueError("--checkpoint: draws the run's camera views; expected it with --cameras")
    run_cfg = None
    if args.checkpoint:
        from geomap.engine.predict import load_model

        _, run_cfg = load_model(args.checkpoint)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    canvas = Canvas() if run_cfg is None else run_cfg.canvas()
    for k in indices:
        frame = data[k]
        png = save_bev(frame, out / f"frame_{k:04d}_bev.png", canvas, score_threshold=args.score,
                       titles=[frame.sample_token or f"frame {k}"])
        print(f"wrote {png}: {drawn_line(frame, args.score)}")
        if args.cameras:
            from geomap.bev import CameraRig
            from geomap.engine.viz import draw_camera_views

            if run_cfg is None:
                rig = CameraRig.nuscenes(image_size=(180, 320))
                png = draw_camera_views(frame, rig, canvas, out / f"frame_{k:04d}_cameras.png", seed=k,
                                        score_threshold=args.score,
                                        caption="re-rendered in the default world (flat, plain), not a run's inputs: "
                                                "--checkpoint draws the run's own views")
            else:
                from geomap.engine.views import validation_views

                v = validation_views(run_cfg, k, frame)
                png = draw_camera_views(frame, v["rig"], canvas, out / f"frame_{k:04d}_cameras.png",
                                        images=v["images"], score_threshold=args.score, heights=v["heights"],
                                        caption=v["caption"], classes=run_cfg.class_table())
            print(f"wrote {png}")
    return 0
