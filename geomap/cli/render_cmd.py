"""``geomap data render``: render a config's synthetic sensor samples once into a folder.

- ``geomap data render --config CONFIG --frames N --out DIR [--split train|val] [--set K=V ...]
  [--shard-size S] [--workers W] [--quiet]``

Sample ``i`` is frame ``i`` of the config's synthetic world with seed ``sample_seed(seed, i)``,
built by the run's input builder (camera views, rig, LiDAR sweep as the input option has them)
plus depth and the perspective-view ground truth (:mod:`geomap.data.rendered`). Shards are
written atomically; running the same command again after a kill renders only what is missing.
Train on the folder with ``--set data.rendered=DIR``.
"""
from __future__ import annotations

from pathlib import Path

from ._values import int_range

__all__ = ["add_render_parser", "render_config"]


def render_config(cfg, out, frames: int, *, split: str = "train", shard_size: int = 64, workers: int = 1,
                  progress: bool = True) -> dict:
    """Render ``frames`` samples of a config's ``split`` into ``out`` (resuming); returns the manifest.

    Args:
        cfg: a :class:`geomap.engine.config.TrainConfig` (synthetic source, a sensor input).
        out: the output folder.
        frames: number of samples.
        split: ``"train"`` or ``"val"``.
        shard_size, workers, progress: as :func:`geomap.data.rendered.render_shards`.

    Returns:
        The manifest (a dict).

    Example:
        >>> import tempfile
        >>> from geomap.engine.config import TrainConfig
        >>> cfg = TrainConfig.from_dict({"data": {"input": "camera", "image_size": [16, 28], "input_size": [32, 16]}})
        >>> render_config(cfg, tempfile.mkdtemp(), 2, progress=False)["complete"]
        True
    """
    from geomap.data import SyntheticWorld
    from geomap.data.rendered import config_fingerprint, render_shards
    from geomap.engine.inputs import InputBuilder, sample_seed

    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise ValueError(f"frames: expected an integer >= 1, got {frames!r}")
    source = cfg.data.source if split == "train" else cfg.data.val_source
    fp = config_fingerprint(cfg, split)
    if source != "synthetic" or cfg.data.input == "raster":
        raise ValueError(f"config: `geomap data render` renders synthetic sensor inputs (data.source 'synthetic', "
                         f"data.input lift, camera, lidar or fusion); got source {source!r}, input {cfg.data.input!r}")
    _check_out(cfg, out)
    world = SyntheticWorld(split=split, seed=cfg.seed, canvas=cfg.canvas(), classes=cfg.class_table(), length=frames)
    seeds = [sample_seed(cfg.seed, i) for i in range(frames)]
    return render_shards(out, world, InputBuilder.from_config(cfg), seeds, fp, shard_size=shard_size,
                         workers=workers, progress=progress)


def _check_out(cfg, out) -> None:
    """The output may not be (inside) an input folder of the config."""
    o = Path(out).resolve()
    d = cfg.data
    inputs = [d.dataroot, d.av2_log] + [str(Path(p).parent) for p in (d.train_json, d.val_json) if p]
    for i in inputs:
        if i and (o == Path(i).resolve() or Path(i).resolve() in o.parents):
            raise ValueError(f"--out: {out} is inside the input folder {i} (write elsewhere)")
    if o.exists() and not o.is_dir():
        raise NotADirectoryError(f"--out: {out} exists and is not a folder")


def _render(args) -> int:
    from geomap.engine.config import load_config

    cfg = load_config(args.config, args.overrides)
    if Path(args.out).resolve() == Path(args.config).resolve():
        raise ValueError(f"--out: {args.out} is the config file")
    m = render_config(cfg, args.out, args.frames, split=args.split, shard_size=args.shard_size,
                      workers=args.workers, progress=not args.quiet)
    size = sum(p.stat().st_size for p in Path(args.out).rglob("*.npy"))
    print(f"rendered {m['frames']} {args.split} frames of {cfg.name} ({cfg.data.input}) into {args.out}: "
          f"{len(m['shards'])} shards, {size / 2 ** 20:.1f} MiB; train on it with --set data.rendered={args.out}")
    return 0


def add_render_parser(sub) -> None:
    """Add ``render`` to the ``geomap data`` sub-commands."""
    p = sub.add_parser("render", help="render a config's synthetic sensor samples (views, sweeps, depth, PV ground "
                                      "truth) once into shards that `geomap train` reads with data.rendered")
    p.add_argument("--config", required=True, help="YAML training config (see configs/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value (repeatable), as for geomap train")
    p.add_argument("--frames", type=int_range(1), required=True, help="number of samples (frames 0..N-1)")
    p.add_argument("--out", required=True, help="output folder (new, empty, or a render to resume)")
    p.add_argument("--split", choices=("train", "val"), default="train")
    p.add_argument("--shard-size", type=int_range(1), default=64, help="samples per shard (default 64)")
    p.add_argument("--workers", type=int_range(1), default=1, help="rendering processes (default 1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_render)
