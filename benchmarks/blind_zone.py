"""Where the sensors cannot see: the phantom crossing around the ego car.

Every camera, LiDAR and C & L model of ``camera_compare_10500.md`` / ``fusion_60min.md`` draws,
on some validation frames, a pedestrian crossing around the ego car where the frame has none
(seed 0's X junction, the first validation frame). The six cameras of the rig do not see the
ground next to the car: below the lowest image row of each view lies a ring of road up to about
6 m ahead and 3 m behind that no pixel shows (the LiDAR's lowest beam, 30.7 degrees down from
1.84 m, misses the ground closer than about 3.1 m). Whatever a model draws there comes from what
it learned of the world, not from the frame. This script measures that reading:

- the **blind zone**: the canvas cells (0.25 m) of flat ground that no camera of the run's rig
  projects into (:meth:`geomap.bev.CameraRig.project` at the run's image size), and two control
  regions of the same shape moved 11 m ahead and 11 m behind (in view of the cameras);
- the **prior**: how often a training frame of the run's world has a crossing in each region
  (overlap > 1 m^2), per layout (straight, curve, T, X);
- per trained run, on ``--frames`` validation frames of its world (inputs built as its
  validation builds them): how often it draws a crossing (score >= 0.3, the BEV pictures'
  threshold) in each region, **when the frame has none there** (false alarms) and when it has
  one (hits). A false-alarm rate that is high in the blind zone and low in the controls says
  the model fills the blind ring with the prior.

The first ``val_frames`` frames are the run's own validation frames: their AP_Chamfer is checked
against the last validation row of the run's ``log.jsonl`` (the inputs are the run's).

Usage::

    python benchmarks/blind_zone.py --run gkt_mapvr=RUNS/gkt_rich_pixl/last.pt \\
        --run lidar=RUNS_L/lidar_rich/last.pt --frames 128 --out benchmarks/results

``--run NAME=CHECKPOINT`` may repeat a NAME (one checkpoint per seed: rows pool over them).
Writes ``<stem>.md``, ``<stem>.json`` and ``<stem>.png`` under ``--out``.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))
from _machine import cpu_name  # noqa: E402
from rescore import predict_validation, split_pair  # noqa: E402
from train_compare import _keep_analysis  # noqa: E402

CELL = 0.25  # m, the grid of the zones and of the coverage maps
SCORE = 0.3  # the BEV pictures' score threshold
MIN_OVERLAP = 1.0  # m^2: a crossing "in" a region overlaps it by more than this
SHIFT = 11.0  # m: the control regions, the blind zone's shape moved ahead / behind
REGIONS = ("blind", "ahead", "behind")
LAYOUTS = ("straight", "curve", "T", "X")


def cell_centres(canvas, cell: float = CELL) -> tuple[np.ndarray, np.ndarray]:
    """``(X, Y)`` grids of the cell centres (m, ego frame) covering ``canvas``'s range.

    Example:
        >>> from geomap.render import Canvas
        >>> x, y = cell_centres(Canvas(), 0.25)
        >>> x.shape, float(x[0, 0]), float(y[0, 0])
        ((240, 120), -14.875, -29.875)
    """
    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    xs = np.arange(x0, x1, cell) + cell / 2
    ys = np.arange(y0, y1, cell) + cell / 2
    return np.meshgrid(xs, ys)


def camera_blind_mask(rig, canvas, cell: float = CELL) -> np.ndarray:
    """``(H, W)`` bool: the cells of flat ground (z = 0) that no camera of ``rig`` sees.

    Example:
        >>> from geomap.bev import CameraRig
        >>> from geomap.render import Canvas
        >>> m = camera_blind_mask(CameraRig.nuscenes((64, 112)), Canvas())
        >>> bool(m[120, 60]), bool(m[200, 60])   # at the ego origin / 20 m ahead
        (True, False)
    """
    import torch

    x, y = cell_centres(canvas, cell)
    pts = torch.tensor(np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1), dtype=torch.float64)
    _, ok = rig.to(dtype=torch.float64).project(pts)
    return ~ok.any(0).numpy().reshape(x.shape)


def blind_polygon(mask: np.ndarray, canvas, cell: float = CELL):
    """The largest connected region of ``mask`` as a shapely polygon (the union of its cells).

    Example:
        >>> from geomap.render import Canvas
        >>> m = np.zeros((240, 120), bool); m[118:122, 58:62] = True
        >>> blind_polygon(m, Canvas()).area
        1.0
    """
    from shapely import box, ops

    x, y = cell_centres(canvas, cell)
    cells = [box(a - cell / 2, b - cell / 2, a + cell / 2, b + cell / 2) for a, b in zip(x[mask], y[mask])]
    if not cells:
        raise ValueError("mask: expected at least one blind cell, got none")
    u = ops.unary_union(cells)
    return max(getattr(u, "geoms", [u]), key=lambda g: g.area)


def regions(zone) -> dict:
    """The blind zone and its two controls, moved ``SHIFT`` m ahead and behind.

    Example:
        >>> from shapely import box
        >>> r = regions(box(-1, -1, 1, 1))
        >>> [tuple(round(v) for v in r[k].bounds) for k in REGIONS]
        [(-1, -1, 1, 1), (-1, 10, 1, 12), (-1, -12, 1, -10)]
    """
    from shapely import affinity

    return {"blind": zone, "ahead": affinity.translate(zone, 0.0, SHIFT),
            "behind": affinity.translate(zone, 0.0, -SHIFT)}


def crossings_in(polygons, region) -> bool:
    """Whether any of ``polygons`` (``(N, 2)`` rings, m) overlaps ``region`` by > ``MIN_OVERLAP``.

    Degenerate rings (fewer than 3 points, zero area) overlap nothing.

    Example:
        >>> from shapely import box
        >>> ring = np.array([[-3.0, -1.0], [3.0, -1.0], [3.0, 2.0], [-3.0, 2.0]])
        >>> crossings_in([ring], box(-1, -1, 1, 1)), crossings_in([ring + 20], box(-1, -1, 1, 1))
        (True, False)
    """
    from shapely import Polygon, make_valid

    for p in polygons:
        p = np.asarray(p, dtype=float)
        if len(p) < 3:
            continue
        poly = make_valid(Polygon(p))
        if poly.area > 0 and poly.intersection(region).area > MIN_OVERLAP:
            return True
    return False


def coverage(polygons, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: the cells whose centre lies inside any of ``polygons``.

    Example:
        >>> x, y = np.meshgrid(np.arange(4) + 0.5, np.arange(4) + 0.5)
        >>> int(coverage([np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])], x, y).sum())
        4
    """
    import shapely
    from shapely import Polygon, make_valid

    out = np.zeros(x.shape, bool)
    for p in polygons:
        p = np.asarray(p, dtype=float)
        if len(p) >= 3:
            out |= shapely.contains_xy(make_valid(Polygon(p)), x, y)
    return out


def frame_crossings(frame, class_id: int, *, predicted: bool) -> list[np.ndarray]:
    """The frame's crossing rings: its ground truth, or its predictions scoring >= ``SCORE``."""
    if predicted:
        return [e.points for e in frame.dt if e.class_id == class_id and e.score >= SCORE]
    return [e.points for e in frame.gt if e.class_id == class_id]


def prior(world, n: int, regs: dict, class_id: int, x, y) -> dict:
    """Share of the first ``n`` frames of ``world`` with a crossing in each region, per layout,
    and the per-cell crossing frequency (``(H, W)`` float)."""
    counts = {lay: {r: 0 for r in REGIONS} for lay in (*LAYOUTS, "all")}
    totals = {lay: 0 for lay in (*LAYOUTS, "all")}
    freq = np.zeros(x.shape)
    for i in range(n):
        f = world[i]
        rings = frame_crossings(f, class_id, predicted=False)
        lay = f.meta.get("layout", "")
        for key in {lay, "all"} & set(totals):
            totals[key] += 1
            for r in REGIONS:
                counts[key][r] += crossings_in(rings, regs[r])
        freq += coverage(rings, x, y)
    return {"frames": n, "share": {lay: {r: counts[lay][r] / max(totals[lay], 1) for r in REGIONS}
                                   for lay in totals}, "layout_frames": totals}, freq / max(n, 1)


def score_predictions(preds, regs: dict, class_id: int, x, y) -> tuple[dict, np.ndarray]:
    """Per region: frames with a ground-truth crossing there, predicted ones, false alarms (a
    predicted crossing where the frame has none) and hits; plus the per-cell frequency of
    predicted crossing cover where no ground-truth crossing lies (``(H, W)`` float)."""
    out = {r: {"gt": 0, "no_gt": 0, "false_alarm": 0, "hit": 0} for r in REGIONS}
    phantom = np.zeros(x.shape)
    for f in preds:
        gt, dt = frame_crossings(f, class_id, predicted=False), frame_crossings(f, class_id, predicted=True)
        for r in REGIONS:
            g, d = crossings_in(gt, regs[r]), crossings_in(dt, regs[r])
            out[r]["gt" if g else "no_gt"] += 1
            out[r]["hit" if g else "false_alarm"] += d
        phantom += coverage(dt, x, y) & ~coverage(gt, x, y)
    for r in REGIONS:
        o = out[r]
        o["false_alarm_rate"] = o["false_alarm"] / o["no_gt"] if o["no_gt"] else None
        o["hit_rate"] = o["hit"] / o["gt"] if o["gt"] else None
    return out, phantom / max(len(preds), 1)


def repo_path(path: Path) -> str:
    """``path`` relative to the repository when inside it (relative paths read from the working
    directory), else as given.

    Example:
        >>> repo_path(ROOT / "benchmarks" / "results" / "x.png"), repo_path(Path("/elsewhere/x.png"))
        ('benchmarks/results/x.png', '/elsewhere/x.png')
    """
    full = Path(path).resolve()
    return str(full.relative_to(ROOT.resolve())) if full.is_relative_to(ROOT.resolve()) else str(path)


def _val_ap(log: Path) -> float | None:
    """AP_Chamfer (mean, points) of the last validation row of a run's ``log.jsonl``."""
    if not log.exists():
        return None
    rows = [json.loads(line) for line in log.read_text().splitlines() if '"kind": "val"' in line]
    return float(rows[-1]["ap_chamfer"]["mean"]) if rows else None


def run_one(ckpt: Path, n_frames: int, regs: dict, x, y, cache: dict):
    """Predict ``n_frames`` validation frames of one checkpoint's world; check the run's AP.
    ``cache`` keeps the frames and inputs of runs that see the same samples (one render for the
    recipes and liftings of one seed; :func:`rescore.predict_validation`)."""
    from geomap.engine.train import evaluate_frames

    cfg, preds = predict_validation(ckpt, n_frames, cache)
    own = cfg.data.val_frames
    check = evaluate_frames(preds[:own], ("chamfer",), canvas=cfg.canvas(), classes=cfg.class_table())
    logged = _val_ap(ckpt.parent / "log.jsonl")
    cid = cfg.class_table().id_of("ped_crossing")
    scores, phantom = score_predictions(preds[:n_frames], regs, cid, x, y)
    # both metrics on all the frames studied: a validation set n_frames / own times the run's
    every = evaluate_frames(preds[:n_frames], ("raster", "chamfer"), canvas=cfg.canvas(), classes=cfg.class_table())
    return cfg, {"checkpoint": str(ckpt), "seed": cfg.seed, "input": cfg.data.input,
                 "ap_check": {"frames": own, "recomputed": float(check["ap_chamfer"]["mean"]), "logged": logged},
                 "ap": {"frames": n_frames, "ap_chamfer": every["ap_chamfer"], "ap_raster": every["ap_raster"]},
                 "regions": scores}, phantom


def _pct(v):
    return "-" if v is None else f"{100 * v:.0f} %"


def write_markdown(res: dict, path: Path) -> None:
    lines = ["# Where the sensors cannot see: crossings in the blind ring around the ego car", "",
             f"`{res['command']}`", "",
             f"Machine: {res['machine']}; {res['wall_s']:.0f} s. Blind zone: the {res['zone']['area_m2']:.1f} m^2 "
             f"of flat ground around the ego car that no camera of the {res['zone']['image_size'][0]} x "
             f"{res['zone']['image_size'][1]} rig sees (from {res['zone']['nearest_m']:.1f} m to "
             f"{res['zone']['farthest_m']:.1f} m from the ego origin; the LiDAR's lowest beam reaches the "
             f"ground at {res['zone']['lidar_blind_m']:.1f} m); the controls are its shape {SHIFT:.0f} m ahead "
             f"and behind. A crossing is in a region when it overlaps it by more than {MIN_OVERLAP:.0f} m^2; "
             f"predictions count at score >= {SCORE}.", "",
             "## The prior: training frames with a crossing in each region", "",
             "| world seed | layout | frames | blind | ahead | behind |", "|---|---|---|---|---|---|"]
    for seed, p in res["prior"].items():
        for lay in (*LAYOUTS, "all"):
            s = p["share"][lay]
            lines.append(f"| {seed} | {lay} | {p['layout_frames'][lay]} | {_pct(s['blind'])} | {_pct(s['ahead'])} "
                         f"| {_pct(s['behind'])} |")
    lines += ["", "## The models: crossings drawn where the validation frame has none (false alarms) "
              "and where it has one (hits)", "",
              "| run | seeds | frames | blind: false alarms | ahead: false alarms | behind: false alarms | "
              "blind: hits | ahead: hits | behind: hits | AP check (recomputed / logged) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in res["runs"].items():
        a = row["pooled"]
        fa = [f"{_pct(a[r]['false_alarm_rate'])} ({a[r]['false_alarm']} / {a[r]['no_gt']})" for r in REGIONS]
        hi = [f"{_pct(a[r]['hit_rate'])} ({a[r]['hit']} / {a[r]['gt']})" for r in REGIONS]
        chk = " ".join(f"{c['ap_check']['recomputed']:.1f} / "
                       + ("-" if c["ap_check"]["logged"] is None else f"{c['ap_check']['logged']:.1f}")
                       for c in row["per_seed"])
        lines.append(f"| {name} | {', '.join(str(c['seed']) for c in row['per_seed'])} | {a['frames']} | "
                     + " | ".join(fa + hi) + f" | {chk} |")
    lines += ["", f"## AP on all {res['frames']} validation frames of each run (its own first "
              f"{res['own_val_frames']} and the frames after them in the same stream)", "",
              "| run | AP_Chamfer per seed | mean | ped_crossing | AP_raster per seed | mean |", "|---|---|---|---|---|---|"]
    for name, row in res["runs"].items():
        ch = [c["ap"]["ap_chamfer"]["mean"] for c in row["per_seed"]]
        cw = [c["ap"]["ap_chamfer"]["ped_crossing"] for c in row["per_seed"]]
        ra = [c["ap"]["ap_raster"]["mean"] for c in row["per_seed"]]
        lines.append(f"| {name} | {' / '.join(f'{v:.1f}' for v in ch)} | {np.mean(ch):.1f} | {np.mean(cw):.1f} | "
                     f"{' / '.join(f'{v:.1f}' for v in ra)} | {np.mean(ra):.1f} |")
    lines += ["", f"Picture: `{Path(res['picture']).name}` (the training crossing frequency, and per run the "
              "share of validation frames in which a predicted crossing covers a cell where the ground truth "
              "has none; the blind zone outlined)."]
    _keep_analysis(path, lines)


def draw(freq: np.ndarray, phantoms: dict, zone, canvas, path: Path) -> None:
    """The training crossing frequency and, per run, the cells of drawn crossings where none lies."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    (x0, x1), (y0, y1) = canvas.x_range, canvas.y_range
    panels = [("training frames:\ncrossing frequency", freq)] + [(f"{k}:\ncrossing drawn, none there", v)
                                                                 for k, v in phantoms.items()]
    fig, axes = plt.subplots(1, len(panels), figsize=(2.3 * len(panels), 4.6), squeeze=False)
    zx, zy = zone.exterior.xy
    top = max(0.02, max(float(img.max()) for _, img in panels))  # one scale for every panel
    for ax, (title, img) in zip(axes[0], panels):
        im = ax.imshow(img, origin="lower", extent=(x0, x1, y0, y1), cmap="magma", vmin=0, vmax=top)
        ax.plot(zx, zy, color="cyan", lw=1.0)
        ax.plot([0], [0], marker="^", color="white", ms=5)
        ax.set_title(title, fontsize=8)
        ax.set_xlabel("x (m, right)", fontsize=7)
        ax.tick_params(labelsize=6)
        fig.colorbar(im, ax=ax, fraction=0.05, pad=0.02).ax.tick_params(labelsize=6)
    axes[0][0].set_ylabel("y (m, forward)", fontsize=7)
    fig.suptitle("Crossings around the ego car (triangle); cyan: the cameras' blind zone", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", action="append", required=True, metavar="NAME=CHECKPOINT",
                    help="a trained run's last.pt; repeat a NAME for its other seeds")
    ap.add_argument("--frames", type=int, default=128, help="validation frames per run")
    ap.add_argument("--prior-frames", type=int, default=2048, help="training frames read for the prior")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--stem", default="blind_zone")
    args = ap.parse_args(argv)
    if args.frames < 1 or args.prior_frames < 1:
        ap.error(f"--frames / --prior-frames: expected >= 1, got {args.frames} / {args.prior_frames}")
    runs = [split_pair(ap, item, "--run", "NAME") for item in args.run]
    import torch
    from tqdm import tqdm

    from geomap.data import SyntheticWorld
    from geomap.engine.inputs import InputBuilder
    from geomap.engine.predict import load_model

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    _, cfg0 = load_model(runs[0][1])
    if cfg0.data.input not in ("camera", "fusion"):
        ap.error(f"--run {runs[0][0]}: the first run gives the camera rig; expected a camera or fusion run, "
                 f"got data.input {cfg0.data.input!r}")
    canvas = cfg0.canvas()
    rig = InputBuilder.from_config(cfg0).rig
    x, y = cell_centres(canvas)
    mask = camera_blind_mask(rig, canvas)
    zone = blind_polygon(mask, canvas)
    regs = regions(zone)
    lid = cfg0.lidar_config()
    dist = np.hypot(x, y)
    res = {"command": "python benchmarks/blind_zone.py " + shlex.join(argv if argv is not None else sys.argv[1:]),
           "machine": f"{cpu_name()}, {os.cpu_count()} CPU cores visible, torch {torch.__version__}, 1 thread",
           "zone": {"area_m2": float(zone.area), "image_size": list(cfg0.data.image_size),
                    "nearest_m": float(dist[~mask].min()), "farthest_m": float(dist[mask].max()),
                    "lidar_blind_m": float(lid.position[2] / np.tan(np.radians(-min(lid.elevation_deg))))},
           "frames": args.frames, "own_val_frames": cfg0.data.val_frames, "prior": {}, "runs": {}}
    cid = cfg0.class_table().id_of("ped_crossing")
    freq_sum, phantoms, cache = np.zeros(x.shape), {}, {}
    for name, ckpt in tqdm(runs, desc="runs", unit="run"):
        cfg, row, phantom = run_one(ckpt, args.frames, regs, x, y, cache)
        cams = cfg.data.input in ("camera", "fusion")
        if (cfg.canvas().x_range, cfg.canvas().y_range) != (canvas.x_range, canvas.y_range) \
                or (cams and tuple(cfg.data.image_size) != tuple(cfg0.data.image_size)):
            ap.error(f"--run {name}={ckpt}: its canvas range / image size differ from the first run's")
        if str(cfg.seed) not in res["prior"]:
            p, f = prior(SyntheticWorld("train", cfg.seed, canvas=canvas, classes=cfg.class_table()),
                         min(args.prior_frames, cfg.data.train_frames), regs, cid, x, y)
            res["prior"][str(cfg.seed)] = p
            freq_sum += f
        entry = res["runs"].setdefault(name, {"per_seed": []})
        entry["per_seed"].append(row)
        phantoms.setdefault(name, []).append(phantom)
    for name, entry in res["runs"].items():
        pooled = {"frames": args.frames * len(entry["per_seed"])}
        for r in REGIONS:
            tot = {k: sum(c["regions"][r][k] for c in entry["per_seed"]) for k in ("gt", "no_gt", "false_alarm", "hit")}
            tot["false_alarm_rate"] = tot["false_alarm"] / tot["no_gt"] if tot["no_gt"] else None
            tot["hit_rate"] = tot["hit"] / tot["gt"] if tot["gt"] else None
            pooled[r] = tot
        entry["pooled"] = pooled
    res["wall_s"] = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    png = args.out / f"{args.stem}.png"
    res["picture"] = repo_path(png)
    draw(freq_sum / max(len(res["prior"]), 1), {k: np.mean(v, 0) for k, v in phantoms.items()}, zone, canvas, png)
    (args.out / f"{args.stem}.json").write_text(json.dumps(res, indent=1) + "\n")
    md = args.out / f"{args.stem}.md"
    write_markdown(res, md)
    for p in (md, args.out / f"{args.stem}.json", png):
        print(f"written {p}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
