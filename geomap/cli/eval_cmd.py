"""``geomap eval raster|chamfer|all``: the public evaluators' numbers, fast.

    geomap eval raster FRAMES.json [--out RESULTS.json]
    geomap eval chamfer FRAMES.json [--out RESULTS.json] [--skip-short-gt]
    geomap eval all FRAMES.json [--out RESULTS.json] [--classes nuscenes_extended]
    geomap eval chamfer --pred nuscmap_results.json --gt gt_map.json

``FRAMES.json`` is the AP_raster toolkit layout; ``--pred/--gt`` read MapTR's submission and
ground-truth files instead (paired by sample token). ``raster`` writes exactly the toolkit's
``{"line": {...}, "polygon": {...}}``, ``chamfer`` writes ``{"divider": ap, ..., "mAP": m}``,
``all`` writes ``{"raster": ..., "chamfer": ...}``. Every command also prints the polyline
quality (:func:`geomap.metrics.polyline_quality`: jaggedness and spacing CV of the predictions
scoring >= 0.3, and of the ground truth as the floor). The printed tables give AP in points
(0-100, as the papers and the training logs); the ``--out`` JSON keeps the evaluators' own
fractions (0-1), the layout the public toolkit and MapTR write.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from . import add_command
from ._values import int_range

__all__ = ["register"]


# AP_raster's compute is most of its run: on 6,019 frames a second process took it from 19.9 to 13.6 s
# (benchmarks/results/metric_speed.md, 2 cores); AP_Chamfer's parse and packing stay in the parent, a
# second process gave it nothing (8.41 vs 8.48 s). Below this many frames the pool's start costs more.
RASTER_WORKERS_MIN_FRAMES = 1000


def raster_workers(n_frames: int, cpus: int | None = None) -> int:
    """``geomap eval``'s default worker count for AP_raster: 2 from ``RASTER_WORKERS_MIN_FRAMES``
    frames on, where the machine has 2 or more CPU cores; else 1.

    Example:
        >>> raster_workers(6019, cpus=2), raster_workers(6019, cpus=1), raster_workers(500, cpus=8)
        (2, 1, 1)
    """
    import os

    cpus = os.cpu_count() if cpus is None else cpus
    return 2 if n_frames >= RASTER_WORKERS_MIN_FRAMES and (cpus or 1) >= 2 else 1


def _frames(args):
    """The frames of FRAMES.json packed once (metrics and quality share them), or MapTR's files' frames."""
    from ..classes import ClassTable
    from ..metrics.io import load_maptr, read_packed

    if args.pred or args.gt:
        if not (args.pred and args.gt):
            raise ValueError("--pred and --gt: give both (MapTR's submission and ground-truth files)")
        if args.frames:
            raise ValueError("FRAMES.json: give either FRAMES.json or --pred/--gt, not both")
        return load_maptr(args.pred, args.gt)
    if not args.frames:
        raise ValueError("FRAMES.json: missing (or give --pred RESULTS.json --gt GT.json)")
    return read_packed(args.frames, ClassTable.named(args.classes))


def _run(args):
    import gc

    from .._io import check_not_input, write_json

    which = args.metric
    if not 0.0 <= args.quality_score <= 1.0:  # NaN included
        raise ValueError(f"--quality-score: expected a score in [0, 1], got {args.quality_score}")
    inputs = (args.frames, args.pred, args.gt)
    check_not_input(args.out, inputs)
    check_not_input(args.plot, inputs, "--plot")
    if args.plot is not None and Path(args.plot).exists() and not Path(args.plot).is_dir():
        raise NotADirectoryError(f"--plot: {args.plot} exists and is not a folder")
    if args.out is not None and Path(args.out).is_dir():
        raise IsADirectoryError(f"--out: {args.out} is a folder (expected a file path)")
    frames = _frames(args)
    gc.freeze()  # the frames live until exit: keep them out of the collector's passes
    try:
        out, rev, cev = _metrics(args, which, frames)
        quality = _quality(args, frames)
    except ValueError as e:  # a frame the metric refuses: name the file it came from
        raise ValueError(f"{args.frames or args.pred}: {e}") from None
    _print(out)
    print(quality)
    result = out[which] if which != "all" else out
    if args.out:
        write_json(result, args.out)
        print(f"written {args.out}")
    if args.plot:
        from ..metrics.plots import plot_pr_curves

        paths = plot_pr_curves(raster=rev, chamfer=cev, out_dir=args.plot)
        print(f"{len(paths)} PR curve(s) written to {args.plot}")
    return 0


def _metrics(args, which, frames):
    from ..classes import ClassTable

    progress = not args.quiet
    classes = ClassTable.named(args.classes)
    out = {}
    rev = cev = None
    if which in ("raster", "all"):  # each metric's modules only when it runs (AP_raster needs no shapely)
        from ..metrics.config import RasterConfig
        from ..metrics.raster import RasterEvaluator, ap_raster

        rev = RasterEvaluator(RasterConfig(classes=classes))
        workers = args.workers if args.workers is not None else raster_workers(len(frames))
        out["raster"] = ap_raster(frames, progress=progress, workers=workers, evaluator=rev)
    if which in ("chamfer", "all"):
        from ..metrics.chamfer import ChamferConfig, ChamferEvaluator, ap_chamfer

        cev = ChamferEvaluator(ChamferConfig(skip_short_gt=args.skip_short_gt, classes=classes))
        out["chamfer"] = ap_chamfer(frames, progress=progress, workers=args.workers or 1, evaluator=cev)
    return out, rev, cev


def _quality(args, frames) -> str:
    """The polyline-quality line: jaggedness and spacing CV of predictions and ground truth."""
    from ..classes import ClassTable
    from ..metrics.quality import format_quality, polyline_quality

    q = polyline_quality(frames, score_threshold=args.quality_score, classes=ClassTable.named(args.classes))
    return format_quality(q)


def _print(out) -> None:
    from ..metrics.raster import raster_summary
    from ..metrics.report import chamfer_table, raster_table, summary_line

    if "raster" in out:
        print(raster_table(out["raster"]))
        print(summary_line("AP_raster (paper)", raster_summary(out["raster"])))
    if "chamfer" in out:
        if "raster" in out:
            print()
        print(chamfer_table(out["chamfer"]))


def register(subparsers) -> None:
    """Add ``geomap eval raster|chamfer|all`` to the dispatcher."""
    p = add_command(subparsers, "eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="metric", metavar="METRIC", required=True)
    for name, desc in (("raster", "AP_raster (MapVR toolkit)"), ("chamfer", "AP_Chamfer (MapTR)"),
                       ("all", "both metrics")):
        q = sub.add_parser(name, help=desc, description=desc)
        q.add_argument("frames", nargs="?", metavar="FRAMES.json", help="toolkit layout [{'gt': [...], 'dt': [...]}]")
        q.add_argument("--pred", metavar="RESULTS.json", help="MapTR submission file (with --gt)")
        q.add_argument("--gt", metavar="GT.json", help="MapTR ground-truth file (with --pred)")
        q.add_argument("--out", metavar="RESULTS.json", help="write the results as JSON")
        q.add_argument("--plot", metavar="DIR", help="write precision-recall curves per class as PNG")
        q.add_argument("--workers", type=int_range(1, 256), default=None,
                       help=f"worker processes (default: 2 for AP_raster on >= {RASTER_WORKERS_MIN_FRAMES} frames "
                            "with >= 2 CPU cores, else 1)")
        q.add_argument("--classes", default="default", choices=("default", "nuscenes_extended"),
                       help="class table (default: MapTR's 3 classes; nuscenes_extended adds stop_line, "
                            "intersection, carpark_area)")
        q.add_argument("--quiet", action="store_true", help="no progress bar")
        q.add_argument("--quality-score", type=float, default=0.3, metavar="S",
                       help="polyline quality (jaggedness, spacing CV) of predictions scoring >= S (default 0.3)")
        if name != "raster":
            q.add_argument("--skip-short-gt", action="store_true",
                           help="skip ground truths with < 2 points (default: error, as MapTR crashes)")
        else:
            q.set_defaults(skip_short_gt=False)
        q.set_defaults(func=_run)
