"""Camera (C) vs LiDAR (L) vs camera + LiDAR (C & L), each with ``maptr`` and ``mapvr``.

Every run trains the same tiny network (``configs/fusion_cpu.yaml`` with the overrides below)
from the same seed, on the same synthetic-world frames and sample stream, for the same number
of steps; only ``data.input`` (``camera`` | ``lidar`` | ``fusion``) and ``train.recipe``
change. The camera input is six synthetic 96 x 160 views, the LiDAR input a synthetic 32-beam
sweep of the same scene (same vehicles). All runs are scored with AP_raster and AP_Chamfer per
class on the same held-out synthetic frames; validation every ``--val-every`` steps gives the
curves. Runs are sequential (one training process at a time).

    python benchmarks/fusion_compare.py [--steps 300] [--batch 2] [--quick]

Writes ``benchmarks/results/fusion_compare.{md,json}``, ``fusion_compare_curves.png`` and
``fusion_compare_bev.png`` (the predictions of every run on one validation frame).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

if __package__:  # imported as benchmarks.fusion_compare (by the tests)
    from ._machine import cpu_name
    from .train_compare import CLASSES, add_run_arguments, fit_fresh
else:  # run as a script: its own folder is on sys.path
    from _machine import cpu_name
    from train_compare import CLASSES, add_run_arguments, fit_fresh

ROOT = Path(__file__).resolve().parents[1]
LABEL = {"camera": "C", "lidar": "L", "fusion": "C & L"}


def _fmt(d):
    """``div / ped / bdry / **mean**`` of one metric's per-class figures (n/a where absent)."""
    return " / ".join(f"{d[c]:.1f}" if d.get(c, -100) >= 0 else "n/a" for c in CLASSES) + f" / **{d['mean']:.1f}**"


def run_one(inp: str, recipe: str, args) -> dict:
    from geomap.engine.config import load_config

    name = f"{inp}_{recipe}"
    over = [f"data.input={inp}", f"recipe.name={recipe}", f"train.steps={args.steps}",
            f"train.batch_size={args.batch}", f"train.val_every={args.val_every}", f"train.ckpt_every={args.steps}",
            f"seed={args.seed}", f"data.train_frames={args.train_frames}", f"data.val_frames={args.val_frames}",
            f"train.warmup_steps={max(1, args.steps // 20)}", f"out_dir={args.runs / name}", f"name={name}",
            f"train.lr={args.lr}", f"model.num_queries={args.queries}"]
    cfg = load_config(ROOT / "configs" / "fusion_cpu.yaml", over)
    tr, result, wall = fit_fresh(cfg, quiet=args.quiet)
    preds = tr.predict(tr.val_frames[:1])
    train_recs = [r for r in tr.history if r["kind"] == "train"]
    return {"input": inp, "recipe": recipe, "metrics": {k: result["last_val"][k] for k in ("ap_raster", "ap_chamfer")},
            "step_time_s": result["step_time_s"], "wall_s": wall,
            "params": sum(p.numel() for p in tr.net.parameters()),
            "final_loss": train_recs[-1]["loss"] if train_recs else None,
            "log": str(tr.log_path), "pred0": preds[0], "canvas": tr.canvas}


def write_outputs(results: dict, args, out: Path) -> None:
    from geomap.engine.viz import plot_learning_curves, save_bev

    out.mkdir(parents=True, exist_ok=True)
    keep = ("input", "recipe", "metrics", "step_time_s", "wall_s", "params", "final_loss")
    payload = {"command": args.command, "machine": args.machine, "seed": args.seed, "steps": args.steps,
               "batch_size": args.batch, "lr": args.lr, "queries": args.queries, "val_frames": args.val_frames,
               "units": "AP in points (0-100); per class and mean",
               "runs": {k: {f: v[f] for f in keep} for k, v in results.items()}}
    (out / "fusion_compare.json").write_text(json.dumps(payload, indent=1))
    plot_learning_curves({f"{LABEL[r['input']]} {r['recipe']}": r["log"] for r in results.values()},
                         out / "fusion_compare_curves.png",
                         title=f"C / L / C & L x maptr / mapvr, {args.steps} steps x batch {args.batch}")
    runs = list(results.values())
    save_bev([r["pred0"] for r in runs], out / "fusion_compare_bev.png", runs[0]["canvas"], score_threshold=0.3,
             titles=[f"{LABEL[r['input']]} {r['recipe']}" for r in runs])
    lines = ["# C vs L vs C & L, maptr vs mapvr (fusion_compare.py)", "",
             f"Command: `{args.command}`", "", f"Machine: {args.machine}.", "",
             f"Budget per run: {args.steps} steps x batch {args.batch} = {args.steps * args.batch} samples from "
             f"{args.train_frames} synthetic frames, seed {args.seed}, lr {args.lr}; tiny model "
             f"(`configs/fusion_cpu.yaml`, {args.queries} instance queries x 20 points); camera: 6 synthetic "
             f"views 96 x 160; LiDAR: synthetic 32-beam sweep, 0.3 m pillars. Validation: {args.val_frames} "
             f"held-out synthetic frames.", "",
             "AP in points (0-100), `divider / ped_crossing / boundary / **mean**`:", "",
             "| input | recipe | AP_raster | AP_Chamfer | parameters | median step (s) | wall (s) |",
             "|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {LABEL[r['input']]} | {r['recipe']} | {_fmt(r['metrics']['ap_raster'])} | "
                     f"{_fmt(r['metrics']['ap_chamfer'])} | {r['params']:,} | {r['step_time_s']:.3f} | "
                     f"{r['wall_s']:.0f} |")
    lines += ["", "Curves: `fusion_compare_curves.png`; predictions on validation frame 0: `fusion_compare_bev.png`.",
              "The paper (nuScenes, 24 epochs): fusion raises both metrics, and MapVR keeps its AP_raster gain "
              "with LiDAR.", ""]
    (out / "fusion_compare.md").write_text("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(ap, steps=300, batch=2, train_frames=512, val_frames=32, runs="fusion_compare",
                      quick="a smoke run: 6 steps, 4 val frames")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--inputs", nargs="+", default=["camera", "lidar", "fusion"], choices=list(LABEL))
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.val_frames, args.val_every, args.train_frames = 6, 4, 3, 16
    args.command = "python benchmarks/fusion_compare.py " + " ".join(argv if argv is not None else sys.argv[1:])
    import torch

    torch.set_num_threads(args.threads)
    args.machine = (f"{cpu_name()} ({platform.machine()}, {os.cpu_count()} cores visible, shared with other "
                    f"jobs during the run: times are noisy), torch {torch.__version__}, CPU, {args.threads} thread(s)")
    results = {}
    for inp in args.inputs:
        for recipe in args.recipes:
            results[f"{inp}_{recipe}"] = r = run_one(inp, recipe, args)
            write_outputs(results, args, args.out)  # partial results survive an interruption
            print(json.dumps({k: r[k] for k in ("input", "recipe", "metrics", "step_time_s", "wall_s")}))
    print((args.out / "fusion_compare.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
