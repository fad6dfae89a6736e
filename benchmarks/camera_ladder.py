"""The camera ladder: where a camera map model loses the information that its input carries.

One table, one rung per input, everything else equal (the same synthetic frames and samples, the
tiny decoder of ``configs/camera_cpu.yaml``, the mapvr recipe, the same steps, batch, learning rate
and validation frames):

- ``floor``: the input-blind control (``model.blind``: the painted raster zeroed before the first
  layer): what the map prior alone scores; every rung must beat it to show that it reads its input;
- ``raster``: the painted BEV raster (the input the recipe comparison uses);
- ``lift_<world>``: the camera images lifted by the fixed flat-ground IPM into a BEV image, read by
  the raster path (no learned image features);
- ``ipm_<world>``: learned image features (backbone + neck) lifted by the same fixed IPM;
- ``gkt_<world>``: learned image features lifted by GKT (learned attention around each BEV cell's
  projected pillar);

(``ipm_<world>_s4`` / ``gkt_<world>_s4``: the same with the image features at stride 4 instead of 16),
(``lift_look`` / ``lift_relief``: the rich world's appearance on flat ground / its relief with the
plain appearance), (``gkt_<world>_pix``: GKT at stride 4 plus the images' own pixels lifted by the
fixed IPM at the lift rungs' 128 x 64 and read by a BEV-raster stem, ``model.lifting.pixel_grid``), with ``<world>`` ``flat`` (flat ground, plain appearance) or ``rich`` (``data.relief=1``: grades,
hills, a road crown; ``Appearance.rich()``: poles, facades, vegetation, sun and shadows, fog,
texture). Rig jitter and the resize / crop augmentation of ``camera_cpu.yaml`` are kept in every
camera rung. The camera and lift rungs read their training samples from folders that
``geomap data render`` writes once (``--rendered``; rendered here first if absent), so the
rungs' step times are the network's; validation frames are rendered on the fly.

Per rung: AP_raster, AP_Chamfer (mean and per class), polyline jaggedness, step time, wall time,
the learning curves, the input-dependence probe (share of the BEV features' and the predictions'
variance that differs between 4 fixed validation samples) and the predictions on validation
frame 0 (one BEV picture, every rung side by side).

    python benchmarks/camera_ladder.py [--steps 2000] [--jobs 2] [--rungs gkt_rich floor ...]
    python benchmarks/camera_ladder.py --aggregate
    python benchmarks/camera_ladder.py --quick          # 3 steps each, a smoke run

Writes ``camera_ladder.{md,json}`` (``rungs.<name>.{ap_raster,ap_chamfer}.{mean,<class>}``,
``.world``), ``camera_ladder_curves.png`` and ``camera_ladder_bev.png`` under ``--out``
(a hand-written ``## Analysis`` section of the markdown file is kept).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))  # this checkout's geomap (a worktree's), not the one installed in the environment
from _machine import cpu_name  # noqa: E402
from train_compare import _keep_analysis, first_frame_record, load_same_budget, run_named, save_first_frames  # noqa: E402

WORLDS = {
    "flat": ["data.relief=0.0"],
    # the rich world's two halves apart: its look on flat ground, its ground with the plain look
    "look": ["data.relief=0.0", "data.appearance.poles=20.0", "data.appearance.facades=true",
             "data.appearance.vegetation=6.0", "data.appearance.lighting=1.0", "data.appearance.fog=0.004",
             "data.appearance.texture=0.5"],
    "relief": ["data.relief=1.0"],
    "rich": ["data.relief=1.0", "data.appearance.poles=20.0", "data.appearance.facades=true",
             "data.appearance.vegetation=6.0", "data.appearance.lighting=1.0", "data.appearance.fog=0.004",
             "data.appearance.texture=0.5"],  # Appearance.rich()
}
# name: (world or None, data.input, extra overrides, what the rung adds)
RUNGS = {
    "gkt_rich": ("rich", "camera", ["model.lifting.kind=gkt"], "learned features, GKT lifting"),
    "gkt_flat": ("flat", "camera", ["model.lifting.kind=gkt"], "learned features, GKT lifting"),
    "ipm_rich": ("rich", "camera", ["model.lifting.kind=ipm"], "learned features, fixed IPM"),
    "ipm_flat": ("flat", "camera", ["model.lifting.kind=ipm"], "learned features, fixed IPM"),
    "lift_rich": ("rich", "lift", [], "images lifted by the fixed IPM, raster path"),
    "lift_flat": ("flat", "lift", [], "images lifted by the fixed IPM, raster path"),
    "gkt_rich_s4": ("rich", "camera", ["model.lifting.kind=gkt", "model.backbone.neck_stride=4"],
                    "learned features at stride 4, GKT lifting"),
    "ipm_rich_s4": ("rich", "camera", ["model.lifting.kind=ipm", "model.backbone.neck_stride=4"],
                    "learned features at stride 4, fixed IPM"),
    "gkt_flat_s4": ("flat", "camera", ["model.lifting.kind=gkt", "model.backbone.neck_stride=4"],
                    "learned features at stride 4, GKT lifting"),
    "ipm_flat_s4": ("flat", "camera", ["model.lifting.kind=ipm", "model.backbone.neck_stride=4"],
                    "learned features at stride 4, fixed IPM"),
    # GKT at stride 4 plus the pixels' own fixed lift at the lift rungs' 128 x 64 (model.lifting.pixel_grid)
    "gkt_flat_pix": ("flat", "camera", ["model.lifting.kind=gkt", "model.backbone.neck_stride=4",
                                        "model.lifting.pixel_grid=[128,64]"],
                     "GKT of stride-4 features + the pixels lifted at 128 x 64"),
    "gkt_rich_pix": ("rich", "camera", ["model.lifting.kind=gkt", "model.backbone.neck_stride=4",
                                        "model.lifting.pixel_grid=[128,64]"],
                     "GKT of stride-4 features + the pixels lifted at 128 x 64"),
    # the same with the pixels lifted onto the true ground (the relief's heights: an oracle)
    "gkt_rich_pixz": ("rich", "camera", ["model.lifting.kind=gkt", "model.backbone.neck_stride=4",
                                         "model.lifting.pixel_grid=[128,64]", "model.lifting.pixel_surface=truth"],
                      "GKT of stride-4 features + the pixels lifted onto the true ground at 128 x 64"),
    # ... onto the ground that the network predicts (its height supervised by the relief's)
    "gkt_rich_pixh": ("rich", "camera", ["model.lifting.kind=gkt", "model.backbone.neck_stride=4",
                                         "model.lifting.pixel_grid=[128,64]", "model.lifting.pixel_surface=learned",
                                         "recipe.height_weight=5.0"],
                      "GKT of stride-4 features + the pixels lifted onto the predicted ground at 128 x 64"),
    # ... onto the ground measured from a LiDAR sweep of the same scene (geomap.bev.ground_from_points)
    "gkt_rich_pixl": ("rich", "camera", ["model.lifting.kind=gkt", "model.backbone.neck_stride=4",
                                         "model.lifting.pixel_grid=[128,64]", "model.lifting.pixel_surface=lidar"],
                      "GKT of stride-4 features + the pixels lifted onto the LiDAR-measured ground at 128 x 64"),
    # ... and the same with the learned features lifted by the fixed IPM instead of GKT (GKT vs IPM, paired)
    "ipm_rich_pixl": ("rich", "camera", ["model.lifting.kind=ipm", "model.backbone.neck_stride=4",
                                         "model.lifting.pixel_grid=[128,64]", "model.lifting.pixel_surface=lidar"],
                      "IPM of stride-4 features + the pixels lifted onto the LiDAR-measured ground at 128 x 64"),
    # C & L: the same camera branch (onto the LiDAR-measured ground) fused with the LiDAR's pillars;
    # and L: the pillars alone (fusion_cpu.yaml's pillar grid)
    "cl_rich_pixl": ("rich", "fusion", ["model.lifting.kind=gkt", "model.backbone.neck_stride=4",
                                        "model.lifting.pixel_grid=[128,64]", "model.lifting.pixel_surface=lidar",
                                        "model.pillar_size=[0.3,0.3]", "model.pc_z_range=[-5.0,3.0]"],
                     "C & L: gkt_rich_pixl's camera branch + LiDAR pillars (ConvFuser)"),
    "lidar_rich": ("rich", "lidar", ["model.pillar_size=[0.3,0.3]", "model.pc_z_range=[-5.0,3.0]"],
                   "L: LiDAR pillars alone"),
    # ... onto the true ground, contrast-normalized (model.lifting.pixel_contrast, sigma 2 cells)
    "gkt_rich_pixzc": ("rich", "camera", ["model.lifting.kind=gkt", "model.backbone.neck_stride=4",
                                          "model.lifting.pixel_grid=[128,64]", "model.lifting.pixel_surface=truth",
                                          "model.lifting.pixel_contrast=2.0"],
                       "GKT of stride-4 features + the pixels lifted onto the true ground, contrast-normalized"),
    "gkt_rich_pixc": ("rich", "camera", ["model.lifting.kind=gkt", "model.backbone.neck_stride=4",
                                         "model.lifting.pixel_grid=[128,64]", "model.lifting.pixel_contrast=2.0"],
                      "GKT of stride-4 features + the pixels lifted at 128 x 64, contrast-normalized"),
    "lift_look": ("look", "lift", [], "images lifted by the fixed IPM, raster path"),
    "lift_relief": ("relief", "lift", [], "images lifted by the fixed IPM, raster path"),
    "raster": (None, "raster", [], "the painted BEV raster"),
    "floor": (None, "raster", ["model.blind=true"], "input zeroed: the map prior alone"),
}
ORDER = ["floor", "raster", "lift_flat", "lift_look", "lift_relief", "lift_rich", "ipm_flat", "ipm_rich", "gkt_flat", "gkt_rich", "ipm_flat_s4",
         "ipm_rich_s4", "gkt_flat_s4", "gkt_rich_s4", "gkt_flat_pix", "gkt_rich_pix", "gkt_rich_pixz", "gkt_rich_pixl", "ipm_rich_pixl", "gkt_rich_pixh", "gkt_rich_pixc", "gkt_rich_pixzc", "lidar_rich", "cl_rich_pixl"]
DEFAULT_RUNGS = ["gkt_rich", "gkt_flat", "ipm_rich", "ipm_flat", "lift_rich", "lift_flat", "raster", "floor"]
CLASSES = ("divider", "ped_crossing", "boundary")
BUDGET_KEYS = ("steps", "train_frames", "val_frames", "seed", "set", "recipe")


def rendered_folder(args, name: str) -> Path | None:
    """The rendered-samples folder a rung trains from (camera and lift rungs), or None."""
    world, inp, extra, _ = RUNGS[name]
    ground = "_lidarground" if "model.lifting.pixel_surface=lidar" in extra else ""  # its samples store that ground
    return None if inp == "raster" else Path(args.rendered) / f"{world}_{inp}{ground}_{args.train_frames}"


def rung_config(name: str, args, *, rendered: bool = True):
    """The training config of one rung (``configs/camera_cpu.yaml`` plus the rung's overrides)."""
    from geomap.engine.config import load_config

    world, inp, extra, _ = RUNGS[name]
    over = [f"data.input={inp}", f"recipe.name={args.recipe}", f"train.steps={args.steps}",
            f"train.val_every={args.val_every}", f"train.ckpt_every={args.steps}", f"seed={args.seed}",
            f"data.train_frames={args.train_frames}", f"data.val_frames={args.val_frames}",
            f"out_dir={Path(args.runs) / name}", f"name=ladder_{name}"] + WORLDS.get(world, []) + extra
    folder = rendered_folder(args, name)
    if rendered and folder is not None:
        over.append(f"data.rendered={folder}")
    return load_config(ROOT / "configs" / "camera_cpu.yaml", over + list(args.set))


def render_inputs(args, names) -> None:
    """Render (or resume) the training samples of every camera / lift rung in ``names``."""
    from geomap.cli.render_cmd import render_config

    done = set()
    for name in names:
        folder = rendered_folder(args, name)
        if folder is None or folder in done:
            continue
        done.add(folder)
        t0 = time.perf_counter()
        render_config(rung_config(name, args, rendered=False), folder, args.train_frames, workers=args.jobs,
                      progress=not args.quiet)
        print(f"rendered {folder} ({time.perf_counter() - t0:.0f} s)", flush=True)


def probe_curve(records) -> list:
    """``[(step, bev, logits, points)]``: the input-dependence probe of the validation records."""
    return [(r["step"], *(r["input_dependence"][k] for k in ("bev", "logits", "points")))
            for r in records if r.get("kind") == "val" and "input_dependence" in r]


def fill_probe_from_logs(runs: list[dict], runs_dir: Path) -> None:
    """Records written before the points' probe was kept (``(step, bev, logits)``): read the whole
    probe from the rung's training log (``<runs_dir>/<rung>/log.jsonl``) when it is there."""
    for r in runs:
        log = Path(runs_dir) / r["rung"] / "log.jsonl"
        if r["probe"] and len(r["probe"][0]) < 4 and log.exists():
            r["probe"] = probe_curve(json.loads(line) for line in log.read_text().splitlines() if line.strip())


def run_rung(name: str, args) -> dict:
    """Train one rung; its metrics, curves, probe, step times and budget (JSON-able)."""
    import numpy as np

    from geomap.engine.train import Trainer

    world, inp, _, what = RUNGS[name]
    cfg = rung_config(name, args)
    t0 = time.perf_counter()
    tr = Trainer(cfg, progress=not args.quiet)
    if tr.log_path.exists():
        tr.log_path.unlink()
    res = tr.fit(curves=False)
    wall = time.perf_counter() - t0
    train = [r for r in tr.history if r["kind"] == "train"]
    val = [r for r in tr.history if r["kind"] == "val"]
    last = res["last_val"]
    per = lambda m: {"mean": last[m]["mean"], **{c: last[m].get(c) for c in CLASSES}}  # noqa: E731
    return {
        "rung": name, "world": world or "-", "input": inp, "what": what, "wall_s": wall,
        "params": sum(p.numel() for p in tr.net.parameters()),
        "ap_raster": per("ap_raster"), "ap_chamfer": per("ap_chamfer"),
        "median_step_s": float(np.median([r["step_time_s"] for r in train])),
        "median_data_s": float(np.median([r["data_time_s"] for r in train])),
        "loss": [(r["step"], r["loss"]) for r in train],
        "val": [(r["step"], r["ap_raster"]["mean"], r["ap_chamfer"]["mean"]) for r in val],
        "probe": probe_curve(val),
        "jaggedness": last["quality"]["pred"]["jaggedness"], **first_frame_record(tr),
        "budget": {"steps": args.steps, "batch": cfg.train.batch_size, "train_frames": args.train_frames,
                   "val_frames": args.val_frames, "seed": args.seed, "set": list(args.set), "recipe": args.recipe},
        "command": args.command, "machine": args.machine,
    }


LADDER_TITLE = ("camera ladder: solid = flat world (or none), dashed = rich non-flat world, dotted = rich look on flat "
                "ground, dash-dot = relief with the plain look; floor = input zeroed")


def machine_line() -> str:
    """The CPU, its cores, the torch threads and the Python version (the results' machine)."""
    return (f"{cpu_name()}, {os.cpu_count()} cores, torch threads {os.environ.get('OMP_NUM_THREADS', '?')}, "
            f"Python {platform.python_version()}")


def plot(results: dict, path: Path, title: str = LADDER_TITLE) -> Path:
    """Loss, AP_raster, AP_Chamfer and the BEV probe of every rung over the steps."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 5, figsize=(23, 4.2))
    for i, (name, r) in enumerate(results.items()):
        style = {"label": name, "ls": {"rich": "--", "look": ":", "relief": "-."}.get(r["world"], "-"),
                 "color": plt.cm.tab20(i % 20)}
        s, loss = zip(*r["loss"])
        k = max(1, len(loss) // 100)  # a running mean over ~1 % of the run
        ax[0].plot(s[k - 1:], np.convolve(loss, np.ones(k) / k, "valid"), lw=1, **style)
        if r["val"]:
            vs, ra, ch = zip(*r["val"])
            ax[1].plot(vs, ra, marker="o", ms=3, **style)
            ax[2].plot(vs, ch, marker="o", ms=3, **style)
        if r["probe"]:
            ps, pb = [t[0] for t in r["probe"]], [t[1] for t in r["probe"]]
            ax[3].plot(ps, pb, marker="o", ms=3, **style)
            if len(r["probe"][0]) > 3:
                ax[4].plot(ps, [t[3] for t in r["probe"]], marker="o", ms=3, **style)
    titles = ("training loss (running mean)", "AP_raster (points, mean of classes)",
              "AP_Chamfer (points, mean of classes)", "input dependence of the BEV features",
              "input dependence of the predicted points")
    for a, t in zip(ax, titles):
        a.set(title=t, xlabel="step")
        a.legend(fontsize=7)
    ax[3].set_yscale("log")
    ax[4].set_yscale("log")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _row(name: str, r: dict, floor: float | None) -> str:
    ch, ra = r["ap_chamfer"], r["ap_raster"]
    above = "-" if floor is None or name == "floor" else f"{ch['mean'] - floor:+.1f}"
    probe = " / ".join(f"{v:.3f}" for v in r["probe"][-1][1:]) if r["probe"] else "-"
    cls = " | ".join(f"{(ra.get(c) or 0):.1f} / {(ch.get(c) or 0):.1f}" for c in CLASSES)
    jag = "-" if r["jaggedness"] is None else f"{r['jaggedness']:.3f}"
    return (f"| {name} | {r['world']} | {r['what']} | {ra['mean']:.1f} | {ch['mean']:.1f} | {above} | {cls} | "
            f"{jag} | {probe} | {r['median_step_s']:.3f} | {r['wall_s']:.0f} |")


def write_outputs(runs: list[dict], out: Path, stem: str) -> list[Path]:
    """The ladder's table (markdown, JSON), curves and BEV picture from the per-rung results."""
    if not runs:
        raise ValueError("runs: expected at least one finished rung, got none")
    results = {r["rung"]: r for r in sorted(runs, key=lambda r: ORDER.index(r["rung"]))}
    first = next(iter(results.values()))
    b = first["budget"]
    floor = results["floor"]["ap_chamfer"]["mean"] if "floor" in results else None
    out.mkdir(parents=True, exist_ok=True)
    summary = {n: {k: r[k] for k in ("world", "input", "what", "ap_raster", "ap_chamfer", "jaggedness",
                                      "median_step_s", "wall_s", "probe", "val")} for n, r in results.items()}
    (out / f"{stem}.json").write_text(json.dumps({"command": first["command"], "machine": first["machine"],
                                                  "budget": b, "floor": floor, "rungs": summary}, indent=1))
    paths = [out / f"{stem}.md", out / f"{stem}.json", plot(results, out / f"{stem}_curves.png")]
    paths.append(save_first_frames(list(results.values()), out / f"{stem}_bev.png", list(results), columns=6))
    lines = [f"# Camera ladder ({'quick smoke run' if stem.endswith('quick') else 'CPU run'})", "",
             f"`{first['command']}` on {first['machine']}; {b['steps']} steps x batch {b.get('batch', 2)} per rung, seed {b['seed']}, "
             f"recipe {b['recipe']}, {b['train_frames']} training frames, {b['val_frames']} validation frames; "
             f"`configs/camera_cpu.yaml`'s model and schedule{', overrides ' + ' '.join(b['set']) if b['set'] else ''}.",
             "", "| rung | world | input | AP_raster | AP_Chamfer | above floor | " + " | ".join(
                 f"{c} (R / C)" for c in CLASSES) + " | jaggedness | probe: BEV / logits / points | step s | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    lines += [_row(n, r, floor) for n, r in results.items()]
    lines += ["", f"AP in points (0-100) on the synthetic validation set; R / C = AP_raster / AP_Chamfer. Probe = "
              "input dependence at the last validation of the decoder's input BEV, the last layer's class logits "
              "and its points (share of the variance that differs between 4 fixed validation samples; 0: the "
              "same output whatever the frame; the painted raster's is the reference). Curves: "
              f"`{stem}_curves.png`; predictions (score >= 0.3) over the ground truth of validation frame 0: "
              f"`{stem}_bev.png`. Step = median seconds per training step (one thread).", ""]
    _keep_analysis(out / f"{stem}.md", lines)
    return paths


def _child_argv(args, name: str) -> list[str]:
    argv = [sys.executable, __file__, "--rungs", name, "--jobs", "1", "--no-render"]
    for flag in ("steps", "val_every", "train_frames", "val_frames", "seed", "recipe", "out", "runs", "rendered"):
        argv += [f"--{flag.replace('_', '-')}", str(getattr(args, flag))]
    return argv + [a for s in args.set for a in ("--set", s)] + [f for f in ("--quick", "--quiet") if
                                                                 getattr(args, f[2:])]


def _parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--val-every", type=int, default=250)
    ap.add_argument("--train-frames", type=int, default=512)
    ap.add_argument("--val-frames", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--recipe", choices=("maptr", "mapvr"), default="mapvr")
    ap.add_argument("--rungs", nargs="+", default=DEFAULT_RUNGS, choices=list(RUNGS),
                    help="rungs to train (default: the eight of the ladder; also ipm_flat_s4, ipm_rich_s4, gkt_flat_s4, "
                         "gkt_rich_s4: the backbone's neck at stride 4 instead of 16; lift_look, lift_relief: the rich world's "
                         "appearance on flat ground, its relief with the plain appearance; gkt_flat_pix, gkt_rich_pix: GKT at "
                         "stride 4 plus the pixels lifted at 128 x 64, model.lifting.pixel_grid; gkt_rich_pixz / pixl / pixh: "
                         "onto the true / the LiDAR-measured / the learned ground)")
    ap.add_argument("--jobs", type=int, default=1, help="rungs at once (separate processes, one thread each)")
    ap.add_argument("--aggregate", action="store_true", help="only aggregate the per-rung files")
    ap.add_argument("--no-render", action="store_true", help="do not render missing sample folders first")
    ap.add_argument("--quick", action="store_true", help="3 steps each, 8 frames, for a smoke run")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="extra config override for every rung")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--runs", default=str(ROOT / "runs" / "camera_ladder"), help="training logs and checkpoints")
    ap.add_argument("--rendered", default=str(ROOT / "runs" / "rendered"), help="rendered training samples")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.val_every, args.train_frames, args.val_frames = 3, 3, 4, 2
    return args


def main(argv=None) -> int:
    args = _parse(argv)
    stem = "camera_ladder_quick" if args.quick else "camera_ladder"
    folder = Path(args.out) / f"{stem}_runs"
    args.command = "python benchmarks/camera_ladder.py " + " ".join(argv if argv is not None else sys.argv[1:])
    args.machine = machine_line()
    code = 0
    if not args.aggregate:
        if not args.no_render:
            render_inputs(args, args.rungs)
        code = run_named(args.rungs, args.jobs, lambda n: _child_argv(args, n), lambda n: run_rung(n, args),
                         folder, args.seed)
    runs = load_same_budget(folder, BUDGET_KEYS)
    fill_probe_from_logs(runs, Path(args.runs))
    for p in write_outputs(runs, Path(args.out), stem):
        print(f"written {p}")
    return code


if __name__ == "__main__":
    sys.exit(main())
