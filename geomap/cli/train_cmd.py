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


def register(subparsers) -> None:
    """Add ``train``, ``predict`` and ``viz`` to the ``geomap`` dispatcher."""
    p = subparsers.add_parser("train", help="train a MapTR/MapVR model from a YAML config")
    p.add_argument("--config", required=True, help="YAML config (see configs/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set train.steps=100 (repeatable)")
    p.add_argument("--resume", default=None, help="continue exactly from a checkpoint")
    p.add_argument("--out-dir", default=None, help="output folder (default: the config's out_dir)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)

    p = subparsers.add_parser("predict", help="predict map elements with a trained checkpoint")
    p.add_argument("--checkpoint", required=True, help="a checkpoint written by geomap train")
    p.add_argument("--data", default="val",
                   help="'val' (the run's validation frames), 'synthetic', a toolkit FRAMES.json, or an AV2 log dir")
    p.add_argument("--frames", type=int, default=None, help="number of frames (synthetic/AV2; default: the config's)")
    p.add_argument("--out", required=True, help="output predictions JSON")
    p.add_argument("--maptr-layout", action="store_true",
                   help="write MapTR's submission layout instead (ground truth to <stem>_gt.json)")
    p.add_argument("--device", default=None, help="cpu / cuda (default: the config's)")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_predict)

    p = subparsers.add_parser("viz", help="draw predictions and ground truth (BEV, cameras) or learning curves")
    p.add_argument("predictions", nargs="?", default=None, help="a predictions JSON (toolkit layout)")
    p.add_argument("--out", required=True, help="output folder (frames) or PNG (with --log)")
    p.add_argument("--frame", type=int, action="append", default=None, help="frame index (repeatable; default 0)")
    p.add_argument("--cameras", action="store_true", help="also draw synthetic camera views with projected vectors")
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
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    import yaml

    (out / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    result = train(cfg, resume=args.resume, progress=not args.quiet)
    val = result.get("last_val") or {}
    summary = {"step": result["step"], "checkpoint": result["checkpoint"], "step_time_s": result["step_time_s"],
               **{k: val[k] for k in ("ap_raster", "ap_chamfer") if k in val}}
    print(json.dumps(summary, indent=1))
    return 0


def _load_frames(spec: str, cfg, n):
    from geomap.engine.train import read_frames_json

    path = Path(spec)
    if path.is_file():
        frames = read_frames_json(path)
        return frames[:n] if n else frames
    if path.is_dir():
        from geomap.data import av2_frames

        return list(av2_frames(path, virtual=n or cfg.data.val_frames, seed=cfg.seed + 1, canvas=cfg.canvas()))[
            : n or cfg.data.val_frames]
    if spec == "synthetic":
        from geomap.data import SyntheticWorld

        return SyntheticWorld(split="val", seed=cfg.seed, canvas=cfg.canvas(), length=n or cfg.data.val_frames)
    raise FileNotFoundError(f"--data: expected 'val', 'synthetic', a frames JSON or an AV2 log folder, got {spec!r}")


def _predict(args) -> int:
    import torch

    from geomap.engine.inputs import InputBuilder
    from geomap.engine.predict import load_model, predict_frames, write_predictions
    from geomap.engine.train import VAL_SEED_OFFSET, build_frames

    net, cfg = load_model(args.checkpoint)
    device = torch.device(args.device) if args.device else cfg.resolved_device()
    net.to(device)
    if args.data == "val":
        frames = build_frames(cfg, "val")
        if args.frames:
            frames = [frames[i] for i in range(min(args.frames, len(frames)))]
    else:
        frames = _load_frames(args.data, cfg, args.frames)
    canvas = cfg.canvas()
    builder = InputBuilder(cfg.data.input, canvas, noise=cfg.data.noise, image_size=cfg.data.image_size,
                           classes=cfg.class_table(), lidar=cfg.lidar_config())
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
    from geomap.engine.viz import plot_learning_curves, save_bev

    if args.log:
        runs = {}
        for item in args.log:
            label, _, path = item.rpartition("=")
            runs[label or Path(path).parent.name] = path
        out = plot_learning_curves(runs, args.out)
        print(f"wrote {out}")
        return 0
    if not args.predictions:
        raise ValueError("viz: expected a predictions JSON (or --log LOG)")
    from geomap.data import MapFrame
    from geomap.render import Canvas

    path = Path(args.predictions)
    if not path.is_file():
        raise FileNotFoundError(f"predictions: no such file {str(path)!r}")
    data = json.loads(path.read_text())
    if not isinstance(data, list) or not data:
        raise ValueError(f"predictions {str(path)!r}: expected a non-empty JSON list of toolkit frames")
    indices = args.frame or [0]
    for k in indices:
        if not 0 <= k < len(data):
            raise ValueError(f"--frame: expected an index in [0, {len(data) - 1}], got {k}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    canvas = Canvas()
    for k in indices:
        frame = MapFrame.from_toolkit(data[k], k)
        png = save_bev(frame, out / f"frame_{k:04d}_bev.png", canvas, score_threshold=args.score,
                       titles=[frame.sample_token or f"frame {k}"])
        print(f"wrote {png}")
        if args.cameras:
            from geomap.bev import CameraRig
            from geomap.engine.viz import draw_camera_views

            rig = CameraRig.nuscenes(image_size=(180, 320))
            png = draw_camera_views(frame, rig, canvas, out / f"frame_{k:04d}_cameras.png", seed=k,
                                    score_threshold=args.score)
            print(f"wrote {png}")
    return 0
