"""``geomap data``: write ground-truth frame files and plot them.

- ``geomap data av2 LOG_DIR --out F.json [--rate HZ] [--virtual N] [--seed S]``
- ``geomap data synthetic --frames N [--seed S] [--split train|val] --out F.json``
- ``geomap data nuscenes MAP.json --poses POSES.json --out F.json [--extended]``
- ``geomap data nuscenes DATAROOT --version v1.0-mini --split val --out F.json [--extended]
  [--lidar-sweeps K]`` (keyframes with their six cameras: ``meta["camera_sample"]`` holds image
  paths and calibration, and the ``LIDAR_TOP`` key frame with the ``K - 1`` sweeps before it)
- ``geomap data av2-sensor LOG_DIR --out F.json [--rate HZ] [--tolerance-ms MS] [--lidar-tolerance-ms MS]``
- ``geomap data show F.json --frame K --out K.png``
- ``geomap data render --config CONFIG --frames N --out DIR`` (:mod:`geomap.cli.render_cmd`)

Output files use the AP_raster toolkit layout (a JSON list of ``{"gt", "dt": [],
"sample_token", "ego_pose", "meta"}``), written atomically; progress bars go to stderr
(``--quiet`` hides them, and only them).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .._io import FileFormatError, read_json
from . import add_command
from ._values import check_index, int_range

__all__ = ["register", "MAX_FRAMES", "MAX_RATE_HZ"]

MAX_FRAMES = 1_000_000
"""The most frames one command writes (``--frames``, ``--virtual``)."""
MAX_RATE_HZ = 1000.0
"""The highest ``--rate`` (the sensors log at 10 to 20 Hz)."""


def _canvas(args):
    from ..render.canvas import Canvas
    return Canvas(x_range=tuple(args.x_range), y_range=tuple(args.y_range))


def _add_range(p):
    p.add_argument("--x-range", type=float, nargs=2, default=(-15.0, 15.0), metavar=("MIN", "MAX"),
                   help="lateral range in metres (default -15 15)")
    p.add_argument("--y-range", type=float, nargs=2, default=(-30.0, 30.0), metavar=("MIN", "MAX"),
                   help="longitudinal range in metres (default -30 30)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _write(frames, args, source: str, inputs=()) -> int:
    """Write the frames (atomically) and say so; ``--quiet`` hides only progress bars."""
    from .._io import write_frames

    frames = list(frames)
    if not frames:
        raise ValueError(f"{source}: no frames to write ({_why_empty(args)}); nothing written to {args.out}")
    n = write_frames(frames, args.out)
    counts = {}
    for f in frames:
        for e in f.gt:
            counts[e.class_id] = counts.get(e.class_id, 0) + 1
    print(f"wrote {n} frames to {args.out} (elements per class id: {dict(sorted(counts.items()))})")
    return 0


def _why_empty(args) -> str:
    if hasattr(args, "virtual"):
        return f"--rate {args.rate} and --virtual {args.virtual} select no pose of the log"
    return "the input selects none"


def _check(args, inputs, folders=()) -> None:
    """Values that enter here: checked before any work; the output may not be an input file nor
    lie inside a dataset folder read (``folders``)."""
    from .._io import check_not_input

    check_not_input(args.out, inputs, folders=folders)
    if Path(args.out).is_dir():
        raise IsADirectoryError(f"--out: {args.out} is a folder (expected a file path)")
    for k in ("x_range", "y_range"):
        lo, hi = getattr(args, k)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"--{k.replace('_', '-')}: expected finite MIN < MAX, got {lo} {hi}")


def _av2(args) -> int:
    from ..data.av2 import av2_frames, load_av2_log
    if not (math.isfinite(args.rate) and 0 <= args.rate <= MAX_RATE_HZ):
        raise ValueError(f"--rate: expected a number of frames per second in [0, {MAX_RATE_HZ:g}], got {args.rate}")
    if not 0 <= args.virtual <= MAX_FRAMES:
        raise ValueError(f"--virtual: expected an integer in [0, {MAX_FRAMES}], got {args.virtual}")
    if args.rate == 0 and args.virtual == 0:
        raise ValueError("--rate: 0 (no logged poses) needs --virtual N > 0, else no frames are written")
    if args.seed < 0:
        raise ValueError(f"--seed: expected an integer >= 0, got {args.seed}")
    _check(args, [], [args.log_dir])
    log = load_av2_log(args.log_dir)
    frames = av2_frames(log, rate=args.rate, virtual=args.virtual, seed=args.seed, canvas=_canvas(args),
                        progress=not args.quiet)
    return _write(frames, args, f"Argoverse 2 log {args.log_dir}")


def _synthetic(args) -> int:
    from ..data.synthetic import SyntheticWorld
    if args.seed < 0:
        raise ValueError(f"--seed: expected an integer >= 0, got {args.seed}")
    if not 0.0 <= args.real_fraction <= 1.0:
        raise ValueError(f"--real-fraction: expected a value in [0, 1], got {args.real_fraction}")
    _check(args, [], args.real_map or ())
    world = SyntheticWorld(args.split, seed=args.seed, canvas=_canvas(args), length=args.frames,
                           real_maps=args.real_map or (), real_fraction=args.real_fraction)
    it = range(len(world))
    if not args.quiet:
        from tqdm import tqdm
        it = tqdm(it, desc="synthetic", unit="frame", file=sys.stderr)
    return _write([world[i] for i in it], args, "synthetic")


def _classes(args):
    from ..classes import ClassTable
    return ClassTable.nuscenes_extended() if getattr(args, "extended", False) else ClassTable.default()


def _write_samples(samples, args, extra: str = "") -> int:
    _write([s.to_frame() for s in samples], args, args.map_json if hasattr(args, "map_json") else args.log_dir)
    if extra:
        print(extra)
    return 0


def _lidar_summary(samples) -> str:
    """One line on the samples' LiDAR records: how many carry one and how many sweeps each."""
    counts = [len(s.lidar["sweeps"]) for s in samples if s.lidar is not None]
    if not counts:
        return f"LiDAR: none of the {len(samples)} samples carries a sweep record"
    return (f"LiDAR: {len(counts)} of {len(samples)} samples carry a sweep record, {min(counts)} to "
            f"{max(counts)} sweeps each ({sum(counts)} sweep files in all)")


def _nuscenes(args) -> int:
    if args.poses is None:  # a dataroot: the keyframes of a split with their six cameras
        from ..data.nuscenes_samples import nuscenes_samples
        _check(args, [], [args.map_json])
        samples = nuscenes_samples(args.map_json, args.version, args.split, canvas=_canvas(args),
                                   classes=_classes(args), progress=not args.quiet, lidar_sweeps=args.lidar_sweeps)
        return _write_samples(samples, args, _lidar_summary(samples))
    if args.lidar_sweeps != 1:
        raise ValueError(f"--lidar-sweeps: only with a DATAROOT (camera samples), not with MAP.json --poses "
                         f"(got --lidar-sweeps {args.lidar_sweeps})")
    from ..data.nuscenes import load_nuscenes_map, nuscenes_frames
    _check(args, [args.map_json, args.poses])
    path = Path(args.poses)
    poses = read_json(path, "--poses file")
    if not isinstance(poses, list):
        raise FileFormatError(f"{path}: expected a JSON list of poses ({{token, translation, rotation}} or "
                              f"{{token, ego_pose}}), got {type(poses).__name__}")
    if not poses:
        raise FileFormatError(f"{path}: no poses (an empty list)")
    frames = nuscenes_frames(load_nuscenes_map(args.map_json), poses, canvas=_canvas(args), classes=_classes(args),
                             progress=not args.quiet, where=str(path))
    return _write(frames, args, f"nuScenes map {args.map_json}")


def _av2_sensor(args) -> int:
    from ..data.av2_sensor import av2_sensor_samples
    for flag, v in (("--tolerance-ms", args.tolerance_ms), ("--lidar-tolerance-ms", args.lidar_tolerance_ms)):
        if not (math.isfinite(v) and 0 <= v <= 10_000):
            raise ValueError(f"{flag}: expected a number of milliseconds in [0, 10000], got {v}")
    if not (math.isfinite(args.rate) and 0 <= args.rate <= MAX_RATE_HZ):
        raise ValueError(f"--rate: expected a number of samples per second in [0, {MAX_RATE_HZ:g}], got {args.rate}")
    _check(args, [], [args.log_dir])
    res = av2_sensor_samples(args.log_dir, rate=args.rate, tolerance_ms=args.tolerance_ms, canvas=_canvas(args),
                             progress=not args.quiet, lidar_tolerance_ms=args.lidar_tolerance_ms)
    return _write_samples(res.samples, args, f"skipped {len(res.skipped)} reference images (cameras or pose "
                                             f"beyond {args.tolerance_ms} ms, or no LiDAR sweep within "
                                             f"{args.lidar_tolerance_ms} ms)\n{_lidar_summary(res.samples)}")


def _show(args) -> int:
    from .._io import read_frames
    from ..data.plot import plot_frame
    _check(args, [args.frames_json])
    frames = read_frames(args.frames_json)
    check_index(args.frame, len(frames), "--frame", args.frames_json)
    plot_frame(frames[args.frame], args.out, canvas=_canvas(args))
    print(f"wrote {args.out}")
    return 0


def register(subparsers) -> None:
    """Add ``geomap data {av2,av2-sensor,synthetic,nuscenes,show,render}``."""
    data = add_command(subparsers, "data",
                       description="Write ground-truth frame files (toolkit JSON layout) and plot them.")
    sub = data.add_subparsers(dest="data_command", metavar="SOURCE", required=True)

    p = sub.add_parser("av2", help="frames of an Argoverse 2 log folder (logged poses + virtual poses)")
    p.add_argument("log_dir", help="log folder (map/log_map_archive_*.json + city_SE3_egovehicle.feather, "
                                   "or a forecasting scenario folder)")
    p.add_argument("--out", required=True, help="output JSON (toolkit layout)")
    p.add_argument("--rate", type=float, default=2.0, help="frames per second along the trajectory (default 2)")
    p.add_argument("--virtual", type=int, default=0, help="extra frames at virtual poses along the lanes")
    p.add_argument("--seed", type=int, default=0, help="seed of the virtual poses")
    _add_range(p)
    p.set_defaults(func=_av2)

    p = sub.add_parser("synthetic", help="frames of the procedural synthetic world")
    p.add_argument("--frames", type=int_range(1, MAX_FRAMES), required=True, help=f"number of frames (1 to {MAX_FRAMES})")
    p.add_argument("--seed", type=int, default=0, help="world seed")
    p.add_argument("--split", choices=("train", "val"), default="train",
                   help="the world's seed range (train and val frames are disjoint)")
    p.add_argument("--real-map", action="append", metavar="LOG_DIR",
                   help="mix in real Argoverse 2 map frames from this log folder (repeatable)")
    p.add_argument("--real-fraction", type=float, default=0.5, help="share of real-map frames with --real-map")
    p.add_argument("--out", required=True, help="output JSON (toolkit layout)")
    _add_range(p)
    p.set_defaults(func=_synthetic)

    p = sub.add_parser("nuscenes", help="camera samples of a nuScenes split (DATAROOT), or map frames of a map "
                                         "expansion JSON at given poses (MAP.json --poses)")
    p.add_argument("map_json", metavar="DATAROOT|MAP.json",
                   help="the nuScenes root (<version>/*.json, samples/, maps/expansion/), or with --poses "
                        "maps/expansion/<location>.json")
    p.add_argument("--poses", default=None,
                   help="with MAP.json: JSON list of {token, translation, rotation (w x y z)} or {token, ego_pose}")
    p.add_argument("--version", default="v1.0-mini", help="table folder of DATAROOT (default v1.0-mini)")
    p.add_argument("--split", default="val", choices=("train", "val", "mini_train", "mini_val", "all"),
                   help="MapTR's split by scene name (train/val of v1.0-mini are mini_train/mini_val)")
    p.add_argument("--extended", action="store_true",
                   help="nuScenes Map (extended) classes: + stop_line, intersection, carpark_area (ids 3-5)")
    p.add_argument("--lidar-sweeps", type=int_range(0, 64), default=1, metavar="K",
                   help="with DATAROOT: LIDAR_TOP sweeps in each sample's record, the key frame and the K - 1 "
                        "before it (fewer where the chain ends; 0: no LiDAR record; default 1)")
    p.add_argument("--out", required=True, help="output JSON (toolkit layout)")
    _add_range(p)
    p.set_defaults(func=_nuscenes)

    p = sub.add_parser("av2-sensor", help="camera samples of an Argoverse 2 sensor log (ring cameras synchronised)")
    p.add_argument("log_dir", help="log folder (sensors/cameras/ring_*/, calibration/, city_SE3_egovehicle.feather, "
                                   "map/)")
    p.add_argument("--out", required=True, help="output JSON (toolkit layout)")
    p.add_argument("--rate", type=float, default=2.0, help="samples per second of the reference camera (0: all)")
    p.add_argument("--tolerance-ms", type=float, default=25.0,
                   help="largest camera/pose time offset to the reference camera (default 25 ms)")
    p.add_argument("--lidar-tolerance-ms", type=float, default=50.0,
                   help="logs with sensors/lidar: largest offset of the nearest sweep to the reference camera "
                        "(default 50 ms; a sample without one is skipped)")
    _add_range(p)
    p.set_defaults(func=_av2_sensor)

    p = sub.add_parser("show", help="BEV plot of one frame of a frames file (PNG)")
    p.add_argument("frames_json", help="a frames JSON (toolkit layout: ground truth, and predictions if any)")
    p.add_argument("--frame", type=int, default=0, help="frame index")
    p.add_argument("--out", required=True, help="output PNG")
    _add_range(p)
    p.set_defaults(func=_show)

    from .render_cmd import add_render_parser

    add_render_parser(sub)
