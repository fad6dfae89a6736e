"""Train ``maptr`` and ``mapvr`` with the same model, data, seed and budget; compare both metrics.

Both recipes train the same tiny network (``configs/quick_cpu.yaml`` with the overrides below)
on the same synthetic-world frames with the noisy BEV-raster input, for the same number of
steps and samples, from the same seed (same initial weights, same sample stream). Both are then
scored with AP_raster and AP_Chamfer per class on the same validation frames:

- ``synthetic``: held-out synthetic-world frames (disjoint seeds);
- ``av2``: real Argoverse 2 map geometry (``geomap.data.av2_frames`` with virtual ego poses along
  the lanes of the shipped log), painted as the same noisy BEV raster (a geometry shift: the
  network never saw real map layouts).

Validation runs every ``--val-every`` steps on the synthetic frames for the learning curves.

    python benchmarks/train_compare.py [--steps 1000] [--batch 4] [--quick]

Writes ``benchmarks/results/train_compare.{md,json}`` and ``train_compare_curves.png`` (plus
one curve PNG per recipe).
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
AV2_LOG = ROOT / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
CLASSES = ("divider", "ped_crossing", "boundary")


def run_recipe(recipe: str, args, av2_frames_list):
    from geomap.engine.config import load_config
    from geomap.engine.train import Trainer, evaluate_frames

    over = [f"recipe.name={recipe}", f"train.steps={args.steps}", f"train.batch_size={args.batch}",
            f"train.val_every={args.val_every}", f"train.ckpt_every={args.steps}", f"seed={args.seed}",
            f"data.train_frames={args.train_frames}", f"data.val_frames={args.val_frames}",
            f"train.warmup_steps={max(1, args.steps // 20)}", f"out_dir={args.runs / recipe}", f"name={recipe}",
            f"train.lr={args.lr}", f"model.num_queries={args.queries}"]
    cfg = load_config(ROOT / "configs" / "quick_cpu.yaml", over)
    tr = Trainer(cfg, progress=not args.quiet)
    if tr.log_path.exists():
        tr.log_path.unlink()  # a fresh run: the log is not appended to an old one
    t0 = time.perf_counter()
    result = tr.fit()
    wall = time.perf_counter() - t0
    synthetic = {k: result["last_val"][k] for k in ("ap_raster", "ap_chamfer")}
    av2 = None
    if av2_frames_list:
        preds = tr.predict(av2_frames_list)
        av2 = evaluate_frames(preds, ("raster", "chamfer"), canvas=tr.canvas, classes=tr.classes)
    train_recs = [r for r in tr.history if r["kind"] == "train"]
    return {
        "recipe": recipe,
        "synthetic": synthetic,
        "av2": av2,
        "step_time_s": result["step_time_s"],
        "wall_s": wall,
        "budget": {"steps": cfg.train.steps, "batch_size": cfg.train.batch_size,
                   "samples": cfg.train.steps * cfg.train.batch_size, "train_frames": cfg.data.train_frames},
        "final_loss": train_recs[-1]["loss"] if train_recs else None,
        "log": str(tr.log_path),
        "curves": str(tr.out_dir / "curves.png"),
    }


def _fmt(d):
    return " / ".join(f"{d[c]:.1f}" if d.get(c, -100) >= 0 else "n/a" for c in CLASSES) + f" / **{d['mean']:.1f}**"


def write_outputs(results: dict, args, av2_info: str, out: Path) -> None:
    from geomap.engine.viz import plot_learning_curves

    out.mkdir(parents=True, exist_ok=True)
    payload = {"command": args.command, "machine": args.machine, "seed": args.seed, "queries": args.queries,
               "lr": args.lr,
               "val_frames": {"synthetic": args.val_frames, "av2": av2_info},
               "units": "AP in points (0-100); per class and mean",
               "recipes": {r: {k: v for k, v in res.items() if k not in ("log", "curves")}
                           for r, res in results.items()}}
    (out / "train_compare.json").write_text(json.dumps(payload, indent=1))
    runs = {r: res["log"] for r, res in results.items()}
    plot_learning_curves(runs, out / "train_compare_curves.png",
                         title=f"maptr vs mapvr, same model/data/seed, {args.steps} steps x batch {args.batch}")
    for r, res in results.items():
        src = Path(res["curves"])
        if src.exists():
            (out / f"train_compare_{r}_curves.png").write_bytes(src.read_bytes())
    lines = ["# maptr vs mapvr: same model, data, seed and budget (train_compare.py)", "",
             f"Command: `{args.command}`", "",
             f"Machine: {args.machine}. Shared with other engineers' jobs during the run: times are noisy.", "",
             f"Budget per recipe: {args.steps} steps x batch {args.batch} = {args.steps * args.batch} samples "
             f"from {args.train_frames} synthetic frames; tiny model (`configs/quick_cpu.yaml`, "
             f"{args.queries} instance queries x 20 points), noisy "
             f"BEV-raster input at 128 x 64 px (H x W), seed {args.seed}, lr {args.lr}.", "",
             "AP in points (0-100), `divider / ped_crossing / boundary / **mean**`:", "",
             "| recipe | val set | AP_raster | AP_Chamfer | median step (s) | wall (s) |", "|---|---|---|---|---|---|"]
    for r, res in results.items():
        lines.append(f"| {r} | synthetic ({args.val_frames} frames) | {_fmt(res['synthetic']['ap_raster'])} | "
                     f"{_fmt(res['synthetic']['ap_chamfer'])} | {res['step_time_s']:.3f} | {res['wall_s']:.0f} |")
        if res["av2"]:
            lines.append(f"| {r} | Argoverse 2 geometry ({av2_info}) | {_fmt(res['av2']['ap_raster'])} | "
                         f"{_fmt(res['av2']['ap_chamfer'])} | | |")
    if set(results) == {"maptr", "mapvr"}:
        a, b = results["maptr"], results["mapvr"]
        lines += ["", "Difference mapvr - maptr (points):", ""]
        for split in ("synthetic", "av2"):
            if a[split] and b[split]:
                dr = b[split]["ap_raster"]["mean"] - a[split]["ap_raster"]["mean"]
                dc = b[split]["ap_chamfer"]["mean"] - a[split]["ap_chamfer"]["mean"]
                lines.append(f"- {split}: AP_raster {dr:+.1f}, AP_Chamfer {dc:+.1f}; step time x"
                             f"{b['step_time_s'] / a['step_time_s']:.2f}")
    lines += ["", "Curves: `train_compare_curves.png` (loss and synthetic-val metrics vs step, both recipes).",
              "The paper (nuScenes, ResNet-50, 24 epochs): AP_raster 24.3 -> 31.2, AP_Chamfer 50.3 -> 51.2.", ""]
    (out / "train_compare.md").write_text("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--queries", type=int, default=30,
                    help="instance queries (synthetic frames hold about 5-20 elements; 50 in MapTR)")
    ap.add_argument("--train-frames", type=int, default=2048)
    ap.add_argument("--val-frames", type=int, default=64)
    ap.add_argument("--av2-frames", type=int, default=48)
    ap.add_argument("--val-every", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--recipes", nargs="+", default=["maptr", "mapvr"], choices=["maptr", "mapvr"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="a smoke run: 12 steps, 8 val frames")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--runs", type=Path, default=ROOT / "runs" / "train_compare")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.val_frames, args.av2_frames, args.val_every, args.train_frames = 12, 8, 8, 6, 64
    args.command = "python benchmarks/train_compare.py " + " ".join(argv if argv is not None else sys.argv[1:])
    import torch

    torch.set_num_threads(args.threads)
    args.machine = (f"{platform.machine()}, {os.cpu_count()} CPU cores visible, torch {torch.__version__}, "
                    f"CPU, {args.threads} thread(s)")
    av2_list, av2_info = None, "absent"
    if args.av2_frames > 0 and AV2_LOG.exists():
        from geomap.data import av2_frames
        from geomap.render import Canvas

        # the logged drive at 2 Hz plus --av2-frames virtual poses along the map's lanes
        av2_list = list(av2_frames(AV2_LOG, virtual=args.av2_frames, seed=args.seed, canvas=Canvas()))
        av2_info = (f"{len(av2_list)} frames: logged drive at 2 Hz + {args.av2_frames} virtual poses, "
                    f"log {AV2_LOG.name[:8]}")
    elif args.av2_frames > 0:
        print(f"Argoverse 2 log not found at {AV2_LOG}: the real-geometry evaluation is skipped", file=sys.stderr)
    results = {}
    for recipe in args.recipes:
        results[recipe] = run_recipe(recipe, args, av2_list)
        write_outputs(results, args, av2_info, args.out)  # partial results survive an interruption
        print(json.dumps({k: results[recipe][k] for k in ("synthetic", "av2", "step_time_s", "wall_s")}, indent=1))
    print((args.out / "train_compare.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
