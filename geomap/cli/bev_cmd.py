"""``geomap views`` and ``geomap export3d``: camera views of a frame's map, and its 3D scene.

- ``geomap views --seed S --out DIR`` (a synthetic-world frame) or
  ``geomap views --frames F.json --frame K --out DIR`` (a toolkit frames file): writes
  ``cam_<NAME>.png`` per camera, ``bev_painted.png``, ``bev_lifted.png``, ``coverage.png``
  (BEV PNGs with forward up) and ``overview.png`` (all of them in one figure); and the
  synthetic LiDAR sweep of the same scene: ``lidar_bev.png`` (points by intensity, forward up)
  and ``lidar_<NAME>.png`` per camera (the points projected into its image, by depth).
- ``geomap export3d FRAMES.json --frame K --out K.glb [--ground-height NPY --sim2 JSON]``:
  the frame's map as a glb (lines as ribbons, polygons triangulated), on the ground plane or on
  the Argoverse 2 ground-height surface.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import add_command
from ._values import check_index, int_range

NUSCENES_LAYOUT = ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT")


def register(subparsers) -> None:
    p = add_command(subparsers, "views")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--seed", type=int_range(0), help="a synthetic-world frame (geomap.data.synthetic_frame)")
    src.add_argument("--frames", type=Path, help="a toolkit frames JSON file (list of frames)")
    p.add_argument("--frame", type=int, default=0, help="frame index in --frames (default 0)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--rig", default="nuscenes",
                   help="'nuscenes' (default) or an Argoverse 2 log / calibration folder (ring cameras)")
    p.add_argument("--image-size", type=int, nargs=2, metavar=("H", "W"), default=(448, 800),
                   help="camera image size in pixels (default 448 800)")
    p.add_argument("--canvas-size", type=int, nargs=2, metavar=("H", "W"), default=(600, 300),
                   help="BEV texture and lifting grid over the default 60 m x 30 m range (default 0.1 m cells)")
    p.add_argument("--view-seed", type=int, default=None, help="painting/photometry seed (default: --seed or 0)")
    p.add_argument("--no-occluders", action="store_true", help="no vehicle boxes")
    p.add_argument("--relief", type=float, default=0.0, help="strength of the non-flat ground (default 0: flat)")
    p.add_argument("--appearance", nargs="+", default=None, metavar="KEY=VALUE",
                   help="the roadside world and weather: 'rich' and/or fields of geomap.sim.Appearance, "
                        "e.g. --appearance rich fog=0.01 wet=0.5 (default: none)")
    p.add_argument("--no-lidar", action="store_true", help="no LiDAR sweep PNGs")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_views)

    e = add_command(subparsers, "export3d")
    e.add_argument("frames", type=Path, help="toolkit frames JSON file")
    e.add_argument("--frame", type=int, default=0, help="frame index (default 0)")
    e.add_argument("--out", type=Path, required=True, help="output .glb")
    e.add_argument("--ground-height", type=Path, default=None, help="AV2 map/*_ground_height_surface____*.npy")
    e.add_argument("--sim2", type=Path, default=None, help="AV2 map/*___img_Sim2_city.json (with --ground-height)")
    e.add_argument("--quiet", action="store_true", help="no summary line")
    e.set_defaults(func=run_export3d)


def _read_frame(path: Path, index: int):
    from geomap._io import read_frames

    frames = read_frames(path)
    check_index(index, len(frames), "--frame", path)
    return frames[index]


def _rig(spec, image_size):
    from geomap.bev import CameraRig

    if spec == "nuscenes":
        return CameraRig.nuscenes(tuple(image_size))
    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(f"--rig: expected 'nuscenes' or an Argoverse 2 log/calibration folder, got {spec!r}")
    return CameraRig.from_av2(path, image_size=tuple(image_size))


def _to_u8(img) -> np.ndarray:
    """(3, H, W) float [0, 1] tensor -> (H, W, 3) uint8 RGB."""
    a = img.detach().cpu().float().clamp(0, 1).permute(1, 2, 0).numpy()
    return (a * 255 + 0.5).astype(np.uint8)


def _write_png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    from geomap._io import atomic_path

    if rgb.ndim == 3:
        rgb = rgb[..., ::-1]
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb)):
            raise OSError(f"--out: could not write {str(path)!r}")


def parse_appearance(tokens):
    """``--appearance`` tokens -> :class:`geomap.sim.Appearance` (``None``: None).

    ``rich`` starts from :meth:`Appearance.rich`; ``KEY=VALUE`` sets a field (``facades`` takes
    true / false, the others numbers).

    Example:
        >>> parse_appearance(["rich", "fog=0.02"]).fog, parse_appearance(["facades=true"]).facades
        (0.02, True)
    """
    from dataclasses import fields, replace

    from geomap.sim import Appearance

    if tokens is None:
        return None
    out, names = Appearance(), [f.name for f in fields(Appearance)]
    for tok in tokens:
        if tok == "rich":
            out = Appearance.rich()
            continue
        key, eq, value = tok.partition("=")
        if not eq or key not in names:
            raise ValueError(f"--appearance: expected 'rich' or KEY=VALUE with KEY in {names}, got {tok!r}")
        if key == "facades":
            if value.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"--appearance: facades expects true or false, got {value!r}")
            out = replace(out, facades=value.lower() in ("true", "1"))
        else:
            try:
                out = replace(out, **{key: float(value)})
            except ValueError as e:
                raise ValueError(f"--appearance: {key}: expected a number, got {value!r} ({e})") from None
    return out


def run_views(args) -> int:
    import torch
    from tqdm import tqdm

    from geomap.bev import lift_to_bev
    from geomap.sim import render_views
    from geomap.render.canvas import Canvas

    out = Path(args.out)
    for name, size in (("--image-size", args.image_size), ("--canvas-size", args.canvas_size)):
        if min(size) < 1:
            raise ValueError(f"{name}: expected positive H W, got {size[0]} {size[1]}")
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out: {out} exists and is not a folder")
    if args.frames is not None:
        from geomap._io import check_not_input

        check_not_input(out, [args.frames])
    canvas = Canvas(height=args.canvas_size[0], width=args.canvas_size[1])
    steps = tqdm(total=4, desc="views", disable=args.quiet, unit="step")
    if args.seed is not None:
        from geomap.data import synthetic_frame

        frame = synthetic_frame(args.seed)
        name = f"synthetic seed {args.seed}"
    else:
        frame = _read_frame(args.frames, args.frame)
        name = f"{args.frames.name} frame {args.frame}"
    view_seed = args.view_seed if args.view_seed is not None else (args.seed or 0)
    rig = _rig(args.rig, args.image_size)
    steps.update()
    appearance = parse_appearance(args.appearance)
    scene = _views_scene(args, frame, canvas, view_seed, appearance, rig)
    with torch.no_grad():
        views = render_views(scene, rig)
        steps.update()
        bev, cov = lift_to_bev(views["images"], rig, canvas)
    steps.update()
    out.mkdir(parents=True, exist_ok=True)
    cams = [_to_u8(views["images"][i]) for i in range(len(rig))]
    for n, im in zip(rig.names, cams):
        _write_png(out / f"cam_{n}.png", im)
    painted = _to_u8(views["bev_texture"])[::-1]  # forward (y_max) up
    lifted = _to_u8(bev)[::-1]
    coverage = (cov[0].cpu().numpy()[::-1] * 255).astype(np.uint8)
    _write_png(out / "bev_painted.png", painted)
    _write_png(out / "bev_lifted.png", lifted)
    _write_png(out / "coverage.png", coverage)
    _coverage_plot(out / "coverage_plot.png", cov[0].cpu().numpy(), canvas, name)
    _overview(out / "overview.png", rig, cams, painted, lifted, coverage, canvas, name)
    n_lidar = 0 if args.no_lidar else _lidar_pngs(out, scene, rig, canvas, cams, name)
    steps.update()
    steps.close()
    print(f"{name}: {len(rig)} cameras {rig.image_size[0]}x{rig.image_size[1]}, "  # --quiet: only the bar
          f"coverage {float(cov.mean()):.1%} of the canvas, wrote {len(rig) + 5 + n_lidar} PNGs to {out} "
          f"(*_plot.png and overview.png with axes in metres and legends; the other BEV PNGs one pixel per cell)")


def _bev_axes(ax, canvas, title: str) -> None:
    """Metres on both axes, forward up, the ego marked, a title."""
    ax.plot([0], [0], marker="^", color="tab:red", mec="w", ms=8, ls="none", label="ego (forward up)")
    ax.set_xlim(*canvas.x_range)
    ax.set_ylim(*canvas.y_range)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("y (m, forward)")
    ax.set_title(title, fontsize=8)


def _save_plot(fig, path) -> None:
    import matplotlib.pyplot as plt

    from geomap._io import save_figure

    try:
        fig.tight_layout()
        save_figure(fig, path, dpi=100)
    finally:
        plt.close(fig)


def _coverage_plot(path, cov: np.ndarray, canvas, title: str) -> None:
    """Which BEV cells at least one camera sees (``cov`` ``(H, W)`` in {0, 1}, row 0 at y_min),
    in metres, with a legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    fig, ax = plt.subplots(figsize=(3.6, 6.4))
    ax.imshow(cov, origin="lower", extent=canvas.extent, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
    _bev_axes(ax, canvas, f"{title}\ncamera coverage: {float(cov.mean()):.1%} of the canvas")
    handles = [Patch(facecolor="white", edgecolor="0.5", label="seen by >= 1 camera"),
               Patch(facecolor="black", label="seen by none")] + ax.get_legend_handles_labels()[0]
    ax.legend(handles=handles, loc="upper right", fontsize=6)
    _save_plot(fig, path)


def _lidar_plot(path, pts: np.ndarray, canvas, title: str) -> None:
    """A sweep's points in BEV (metres), coloured by intensity, with a colour bar and a legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.2, 6.4))
    ax.set_facecolor("black")
    inside = ((pts[:, 0] >= canvas.x_range[0]) & (pts[:, 0] <= canvas.x_range[1])
              & (pts[:, 1] >= canvas.y_range[0]) & (pts[:, 1] <= canvas.y_range[1]))
    from matplotlib.lines import Line2D

    sc = ax.scatter(pts[inside, 0], pts[inside, 1], c=pts[inside, 3], s=0.6, cmap="turbo", vmin=0, vmax=127.5,
                    linewidths=0)
    _bev_axes(ax, canvas, f"{title}\nLiDAR sweep, coloured by intensity")
    fig.colorbar(sc, ax=ax, fraction=0.06, pad=0.02).set_label("intensity (paint returns brighter)", fontsize=7)
    handles = [Line2D([], [], marker="o", color="tab:cyan", ms=3, ls="none",
                      label=f"LiDAR return ({int(inside.sum())} in range)")] + ax.get_legend_handles_labels()[0]
    ax.legend(handles=handles, loc="upper right", fontsize=6)
    _save_plot(fig, path)


def _views_scene(args, frame, canvas, seed: int, appearance, rig):
    """The one synthetic world that ``geomap views`` shows to the cameras and to the LiDAR:
    with the LiDAR on, the LiDAR config's scene (:func:`geomap.sim.frame_scene`: its poles
    unless the appearance has its own), as a fusion sample sees it; else the cameras' own."""
    from geomap.sim import LidarConfig, frame_scene, make_scene

    if args.no_lidar:
        return make_scene(frame, canvas=canvas, seed=seed, occluders=not args.no_occluders, relief=args.relief,
                          appearance=appearance, dtype=rig.dtype)
    return frame_scene(frame, LidarConfig(num_vehicles=None if not args.no_occluders else 0), canvas=canvas, seed=seed, relief=args.relief,
                       appearance=appearance)


def _lidar_pngs(out, scene, rig, canvas, cams, title: str = "") -> int:
    """The scene's synthetic sweep in BEV (intensity; one pixel per cell and a plot in metres) and in
    every camera (depth): the same :class:`~geomap.sim.Scene` the cameras saw; returns the PNG count."""
    import cv2
    import torch

    from geomap.sim import simulate_sweep

    pts = simulate_sweep(scene)  # sensor noise seeded by the scene's seed
    h, w = canvas.size
    uv = np.floor(canvas.to_pixels(pts[:, :2].astype(np.float64))).astype(np.int64)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1]  # RGB
    bev = np.zeros((h, w, 3), np.uint8)
    bev[uv[ok, 1], uv[ok, 0]] = lut[np.clip(pts[ok, 3] * 2.0, 0, 255).astype(np.uint8)]
    _write_png(out / "lidar_bev.png", bev[::-1])
    _lidar_plot(out / "lidar_bev_plot.png", pts, canvas, title)
    puv, valid = rig.project(torch.as_tensor(pts[:, :3], dtype=rig.dtype))
    depth = np.linalg.norm(pts[:, :3] - rig.centres.cpu().numpy()[:, None], axis=-1)  # (C, N)
    for c, name in enumerate(rig.names):
        img = cams[c].copy()
        sel = valid[c].cpu().numpy()
        for (u, v), d in zip(puv[c][sel].cpu().numpy(), depth[c][sel]):
            colour = tuple(int(x) for x in lut[int(np.clip(255 * (1 - d / 50.0), 0, 255))])
            cv2.circle(img, (int(round(u)), int(round(v))), 1, colour, -1)
        _write_png(out / f"lidar_{name}.png", img)
    return len(rig) + 2


def _overview(path, rig, cams, painted, lifted, coverage, canvas, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(rig.names)
    order = [names.index(n) for n in NUSCENES_LAYOUT] if set(NUSCENES_LAYOUT) == set(names) else list(range(len(names)))
    ncols = 3
    nrows = -(-len(order) // ncols)
    fig = plt.figure(figsize=(16, 3.2 * nrows + 6))
    grid = fig.add_gridspec(nrows + 2, 6)
    for k, i in enumerate(order):
        ax = fig.add_subplot(grid[k // ncols, 2 * (k % ncols):2 * (k % ncols) + 2])
        ax.imshow(cams[i])
        ax.set_title(names[i], fontsize=9)
        ax.axis("off")
    ext = canvas.extent
    for j, (img, label) in enumerate(((painted, "painted BEV"), (lifted, "lifted BEV"), (coverage, "coverage (white: seen by >= 1 camera)"))):
        ax = fig.add_subplot(grid[nrows:, 2 * j:2 * j + 2])
        ax.imshow(img, extent=ext, cmap="gray" if img.ndim == 2 else None)  # rows already flipped: forward up
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("x (m, right)")
        ax.set_ylabel("y (m, forward)")
    fig.suptitle(title)
    fig.tight_layout()
    from geomap._io import save_figure

    try:
        save_figure(fig, path, dpi=80)
    finally:
        plt.close(fig)


def run_export3d(args) -> int:
    from geomap.bev import GroundSurface, export_glb

    from geomap._io import check_not_input

    check_not_input(args.out, [args.frames, args.ground_height, args.sim2],
                    folders=[Path(p).parent for p in (args.ground_height, args.sim2) if p is not None])
    frame = _read_frame(args.frames, args.frame)
    ground = None
    if (args.ground_height is None) != (args.sim2 is None):
        raise ValueError("--ground-height and --sim2 go together (the raster and its img <- city transform)")
    if args.ground_height is not None:
        ground = GroundSurface.load(args.ground_height, args.sim2)
    path = export_glb(frame, args.out, ground=ground)
    if not args.quiet:
        print(f"frame {args.frame}: {len(frame.gt)} elements -> {path} "
              f"({'AV2 ground surface' if ground is not None else 'plane z = 0'})")
    return 0
