"""Camera (C) vs LiDAR (L) vs camera + LiDAR (C & L), each with ``maptr`` and ``mapvr``.

Every run trains the same tiny network (``configs/fusion_cpu.yaml`` with the overrides below)
from the same seed, on the same synthetic-world frames and sample stream, for the same number
of steps; only ``data.input`` (``camera`` | ``lidar`` | ``fusion``) and ``train.recipe``
change. The camera input is six synthetic 96 x 160 views, the LiDAR input a synthetic 32-beam
sweep of the same scene (same vehicles). All runs are scored with AP_raster and AP_Chamfer per
class on the same held-out synthetic frames; validation every ``--val-every`` steps gives the
curves.

Each run writes its own file (``<out>/fusion_runs/<input>_<recipe>_seed<seed>.json``) as it
ends, so a study can run over several sessions and be aggregated from whatever has finished;
``--jobs 2`` runs two of them at once (separate processes, one thread each).

    python benchmarks/fusion_compare.py [--steps 300] [--batch 2] [--jobs 2] [--quick] [--set KEY=VALUE ...]
    python benchmarks/fusion_compare.py --aggregate

Writes ``benchmarks/results/fusion_compare.{md,json}``, ``fusion_compare_curves.png`` and
``fusion_compare_bev.png`` (the predictions of every run on one validation frame). A
hand-written ``## Analysis`` section of the markdown file is kept when it is rewritten.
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
    from .train_compare import (CLASSES, _keep_analysis, add_run_arguments, first_frame_record, fit_fresh,
                                load_same_budget, run_children, save_first_frames)
else:  # run as a script: its own folder is on sys.path
    from _machine import cpu_name
    from train_compare import (CLASSES, _keep_analysis, add_run_arguments, first_frame_record, fit_fresh,
                               load_same_budget, run_children, save_first_frames)

ROOT = Path(__file__).resolve().parents[1]
LABEL = {"camera": "C", "lidar": "L", "fusion": "C & L"}
BUDGET_KEYS = ("steps", "batch_size", "lr", "queries", "train_frames", "val_frames", "seed", "set")


def _fmt(d):
    """``div / ped / bdry / **mean**`` of one metric's per-class figures (n/a where absent)."""
    return " / ".join(f"{d[c]:.1f}" if d.get(c, -100) >= 0 else "n/a" for c in CLASSES) + f" / **{d['mean']:.1f}**"


def run_path(out: Path, inp: str, recipe: str, seed: int) -> Path:
    """The per-run result file of one input and recipe."""
    return Path(out) / "fusion_runs" / f"{inp}_{recipe}_seed{seed}.json"


def run_one(inp: str, recipe: str, args) -> dict:
    """Train one input / recipe pair; its metrics, curves, step time, budget and one predicted frame."""
    from geomap.engine.config import load_config

    name = f"{inp}_{recipe}"
    over = [f"data.input={inp}", f"recipe.name={recipe}", f"train.steps={args.steps}",
            f"train.batch_size={args.batch}", f"train.val_every={args.val_every}", f"train.ckpt_every={args.steps}",
            f"seed={args.seed}", f"data.train_frames={args.train_frames}", f"data.val_frames={args.val_frames}",
            f"train.warmup_steps={max(1, args.steps // 20)}", f"out_dir={args.runs / name}", f"name={name}",
            f"train.lr={args.lr}", f"model.num_queries={args.queries}", *args.set]
    cfg = load_config(ROOT / "configs" / "fusion_cpu.yaml", over)
    tr, result, wall = fit_fresh(cfg, quiet=args.quiet)
    train_recs = [{"kind": "train", "step": r["step"], "loss": r["loss"]} for r in tr.history if r["kind"] == "train"]
    records = train_recs + [{"kind": "val", "step": r["step"], **{k: {"mean": r[k]["mean"]} for k in ("ap_raster",
                                                                                               "ap_chamfer")}}
                            for r in tr.history if r["kind"] == "val"]
    return {"input": inp, "recipe": recipe, "metrics": {k: result["last_val"][k] for k in ("ap_raster", "ap_chamfer")},
            "step_time_s": result["step_time_s"], "wall_s": wall,
            "params": sum(p.numel() for p in tr.net.parameters()),
            "final_loss": train_recs[-1]["loss"] if train_recs else None,
            "budget": {"steps": args.steps, "batch_size": args.batch, "lr": args.lr, "queries": args.queries,
                       "train_frames": args.train_frames, "val_frames": args.val_frames, "seed": args.seed,
                       **({"set": list(args.set)} if args.set else {})},
            "records": records, **first_frame_record(tr),
            "command": args.command, "machine": args.machine}


def load_runs(out: Path) -> list[dict]:
    """Every per-run file under ``out/fusion_runs``, in input (C, L, C & L) then recipe order.

    Raises:
        ValueError: when the runs' budgets (steps, batch, lr, queries, frames, seed) differ.
    """
    runs = load_same_budget(Path(out) / "fusion_runs", BUDGET_KEYS)
    return sorted(runs, key=lambda r: (list(LABEL).index(r["input"]), r["recipe"]))


def write_outputs(runs: list[dict], out: Path) -> list[Path]:
    """The study's table (markdown and JSON), curves and BEV picture from the per-run results."""
    from geomap.engine.viz import plot_learning_curves

    if not runs:
        raise ValueError("runs: expected at least one finished run, got none")
    out.mkdir(parents=True, exist_ok=True)
    b = runs[0]["budget"]
    keep = ("input", "recipe", "metrics", "step_time_s", "wall_s", "params", "final_loss")
    payload = {"command": runs[0]["command"], "machine": runs[0]["machine"], **b,
               "units": "AP in points (0-100); per class and mean",
               "runs": {f"{r['input']}_{r['recipe']}": {f: r[f] for f in keep} for r in runs}}
    (out / "fusion_compare.json").write_text(json.dumps(payload, indent=1))
    label = lambda r: f"{LABEL[r['input']]} {r['recipe']}"  # noqa: E731
    plot_learning_curves({label(r): r["records"] for r in runs}, out / "fusion_compare_curves.png",
                         title=f"C / L / C & L x maptr / mapvr, {b['steps']} steps x batch {b['batch_size']}")
    save_first_frames(runs, out / "fusion_compare_bev.png", [label(r) for r in runs])
    lines = ["# C vs L vs C & L, maptr vs mapvr (fusion_compare.py)", "",
             f"Command: `{runs[0]['command']}`", "", f"Machine: {runs[0]['machine']}.", "",
             f"Budget per run: {b['steps']} steps x batch {b['batch_size']} = {b['steps'] * b['batch_size']} samples "
             f"from {b['train_frames']} synthetic frames, seed {b['seed']}, lr {b['lr']}; tiny model "
             f"(`configs/fusion_cpu.yaml`, {b['queries']} instance queries x 20 points); camera: 6 synthetic "
             f"views 96 x 160; LiDAR: synthetic 32-beam sweep, 0.3 m pillars. Validation: {b['val_frames']} "
             f"held-out synthetic frames." + (f" Overrides: `{' '.join(b['set'])}`." if b.get("set") else ""), "",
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
    _keep_analysis(out / "fusion_compare.md", lines)
    return [out / f"fusion_compare.{ext}" for ext in ("md", "json")] + \
        [out / "fusion_compare_curves.png", out / "fusion_compare_bev.png"]


def _child_argv(args, inp: str, recipe: str) -> list[str]:
    argv = [sys.executable, __file__, "--inputs", inp, "--recipes", recipe, "--jobs", "1", "--seed", str(args.seed),
            "--steps", str(args.steps), "--batch", str(args.batch), "--lr", str(args.lr), "--queries",
            str(args.queries), "--train-frames", str(args.train_frames), "--val-frames", str(args.val_frames),
            "--val-every", str(args.val_every), "--threads", str(args.threads), "--runs", str(args.runs),
            "--out", str(args.out)]
    argv += [a for kv in args.set for a in ("--set", kv)]
    return argv + (["--quiet"] if args.quiet else [])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(ap, steps=300, batch=2, train_frames=512, val_frames=32, runs="fusion_compare",
                      quick="a smoke run: 6 steps, 4 val frames")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--inputs", nargs="+", default=["camera", "lidar", "fusion"], choices=list(LABEL))
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (separate processes, one thread each)")
    ap.add_argument("--aggregate", action="store_true", help="only aggregate the per-run files")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a config override for every run (e.g. model.pillar_features=unit); recorded in the budget")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.val_frames, args.val_every, args.train_frames = 6, 4, 3, 16
    args.command = "python benchmarks/fusion_compare.py " + " ".join(argv if argv is not None else sys.argv[1:])
    pairs = [(inp, recipe) for inp in args.inputs for recipe in args.recipes]
    code = 0
    if not args.aggregate and args.jobs > 1 and len(pairs) > 1:
        code = run_children([_child_argv(args, *p) for p in pairs], args.jobs, args.threads)
    elif not args.aggregate:
        import torch

        torch.set_num_threads(args.threads)
        args.machine = (f"{cpu_name()} ({platform.machine()}, {os.cpu_count()} cores visible), torch "
                        f"{torch.__version__}, CPU, {args.threads} thread(s)")
        for inp, recipe in pairs:
            r = run_one(inp, recipe, args)
            path = run_path(args.out, inp, recipe, args.seed)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(r))  # each run survives an interruption of the next
            print(json.dumps({k: r[k] for k in ("input", "recipe", "metrics", "step_time_s", "wall_s")}))
    for p in write_outputs(load_runs(args.out), args.out):
        print(f"written {p}")
    return code


if __name__ == "__main__":
    sys.exit(main())
