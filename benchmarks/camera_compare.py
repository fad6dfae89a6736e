"""Camera input: IPM vs GKT lifting (mapvr recipe), and maptr vs mapvr (GKT), on the non-flat world.

Every variant trains the same tiny camera network of ``configs/camera_cpu.yaml`` (six synthetic
64 x 112 views of a world with grades, hills and a crowned road, per-sample rig jitter, resize
augmentation) from the same seed and sample stream for the same steps, then is scored with
AP_raster and AP_Chamfer on the same held-out synthetic frames (no augmentation). Learning
curves (loss and validation APs) and the step time split into data (waiting for the batch),
criterion (matching and losses, forward and backward, timed by ``_timing.TimedCriterion``) and
network (the rest: network forward and backward, optimizer) are recorded.

Each variant writes its own file (``<out>/camera_runs/<variant>_seed<seed>.json``) as it ends,
so that a study can run over several sessions and be aggregated from what has finished;
``--jobs 2`` runs two variants at once (separate processes, one thread each).

    python benchmarks/camera_compare.py [--steps 150] [--val-every 50] [--jobs 2] [--quick]
    python benchmarks/camera_compare.py --aggregate

Writes ``benchmarks/results/camera_compare.{md,json}``, ``camera_compare_curves.png`` and
``camera_compare_bev.png`` (every variant's predictions on one validation frame over its ground
truth), with each variant's polyline jaggedness (a
hand-written ``## Analysis`` section of the markdown file is kept). At CPU scale this is a run of
one seed: the numbers say what its budget gives, nothing more.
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
from _machine import cpu_name  # noqa: E402
from train_compare import (_keep_analysis, first_frame_record, load_same_budget, run_named,  # noqa: E402
                           save_first_frames)

VARIANTS = {  # name: (lifting kind, recipe)
    "ipm_mapvr": ("ipm", "mapvr"),
    "gkt_mapvr": ("gkt", "mapvr"),
    "gkt_maptr": ("gkt", "maptr"),
}
BUDGET_KEYS = ("steps", "train_frames", "val_frames", "seed", "set")


def _sync(device):
    import torch

    return (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else (lambda: None)


def run_variant(name, args):
    """Train one variant; its APs, curves, step-time split and budget (JSON-able)."""
    import numpy as np
    from _timing import TimedCriterion

    from geomap.engine.config import load_config
    from geomap.engine.train import Trainer

    kind, recipe = VARIANTS[name]
    over = [f"model.lifting.kind={kind}", f"train.recipe={recipe}", f"train.steps={args.steps}",
            f"train.val_every={args.val_every}", f"train.ckpt_every={args.steps}", f"seed={args.seed}",
            f"data.train_frames={args.train_frames}", f"data.val_frames={args.val_frames}",
            f"out_dir={Path(args.runs) / name}", f"name={name}"]
    cfg = load_config(ROOT / "configs" / "camera_cpu.yaml", over + list(args.set))
    t0 = time.perf_counter()
    tr = Trainer(cfg, progress=False)
    if tr.log_path.exists():
        tr.log_path.unlink()
    timed = tr.criterion = TimedCriterion(tr.criterion, sync=_sync(tr.device))
    res = tr.fit(curves=False)
    wall = time.perf_counter() - t0
    train = [r for r in tr.history if r["kind"] == "train"]
    if len(timed.times) != len(train):
        raise RuntimeError(f"{name}: {len(timed.times)} criterion calls for {len(train)} training steps")
    split = [{"step": r["step"], "data_s": r["data_time_s"], "criterion_s": c, "network_s": r["step_time_s"] - c}
             for r, c in zip(train, timed.times)]
    val = [r for r in tr.history if r["kind"] == "val"]
    last = res["last_val"]
    return {
        "variant": name, "lifting": kind, "recipe": recipe, "wall_s": wall,
        "params": sum(p.numel() for p in tr.net.parameters()),
        "ap_raster": last["ap_raster"], "ap_chamfer": last["ap_chamfer"],
        "median_step_s": float(np.median([r["step_time_s"] for r in train])),
        "median_data_s": float(np.median([r["data_time_s"] for r in train])),
        "median_network_s": float(np.median([t["network_s"] for t in split])),
        "median_criterion_s": float(np.median([t["criterion_s"] for t in split])),
        "time_split": split,
        "loss": [(r["step"], r["loss"]) for r in train],
        "val": [(r["step"], r["ap_raster"]["mean"], r["ap_chamfer"]["mean"]) for r in val],
        "budget": {"steps": args.steps, "train_frames": args.train_frames, "val_frames": args.val_frames,
                   "seed": args.seed, "set": list(args.set)},
        "jaggedness": last["quality"]["pred"]["jaggedness"], **first_frame_record(tr),
        "command": args.command, "machine": args.machine,
    }


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    for name, r in results.items():
        s, l = zip(*r["loss"])
        ax[0].plot(s, l, label=name, lw=1)
        if r["val"]:
            vs, ra, ch = zip(*r["val"])
            ax[1].plot(vs, ra, "-o", label=name)
            ax[2].plot(vs, ch, "-o", label=name)
    for a, t in zip(ax, ("training loss (own recipe's scale)", "AP_raster (mean)", "AP_Chamfer (mean)")):
        a.set(title=t, xlabel="step")
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_outputs(runs: list[dict], out: Path, stem: str) -> list[Path]:
    """The study's table (markdown, JSON) and curves from the per-variant results."""
    if not runs:
        raise ValueError("runs: expected at least one finished variant, got none")
    results = {r["variant"]: r for r in sorted(runs, key=lambda r: list(VARIANTS).index(r["variant"]))}
    first = next(iter(results.values()))
    b, cmd, machine = first["budget"], first["command"], first["machine"]
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json.dumps({"command": cmd, "machine": machine, "steps": b["steps"],
                                                 "budget": b, "results": results}, indent=1))
    plot(results, out / f"{stem}_curves.png")
    bev = None
    if all("pred0" in r for r in results.values()):  # older files have no predictions
        bev = save_first_frames(list(results.values()), out / f"{stem}_bev.png", list(results))
    lines = [f"# Camera input study ({'quick smoke run' if stem.endswith('quick') else 'CPU run'})", "",
             f"`{cmd}` on {machine}; {b['steps']} steps x batch 2 per variant, one seed ({b['seed']}), "
             f"{b['train_frames']} training frames, {b['val_frames']} validation frames; `configs/camera_cpu.yaml` "
             f"(non-flat world, rig jitter, resize augmentation){', overrides ' + ' '.join(b['set']) if b['set'] else ''}.",
             "", "| variant | lifting | recipe | params | AP_raster | AP_Chamfer | data s | network s | criterion s "
             "| step (net + crit) s | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        lines.append(f"| {name} | {r['lifting']} | {r['recipe']} | {r['params']:,} | {r['ap_raster']['mean']:.2f} | "
                     f"{r['ap_chamfer']['mean']:.2f} | {r['median_data_s']:.3f} | {r['median_network_s']:.3f} | "
                     f"{r['median_criterion_s']:.3f} | {r['median_step_s']:.3f} | {r['wall_s']:.0f} |")
    lines += ["", "Per class (AP_raster / AP_Chamfer):", ""]
    for name, r in results.items():
        per = ", ".join(f"{c} {r['ap_raster'].get(c, 0):.1f} / {r['ap_chamfer'].get(c, 0):.1f}"
                        for c in ("divider", "ped_crossing", "boundary"))
        lines.append(f"- {name}: {per}")
    pictures = f"; predictions (score >= 0.3) over the ground truth of validation frame 0: `{bev.name}`" if bev else ""
    jag = ", ".join(f"{n} {r['jaggedness']:.3f}" if r.get("jaggedness") is not None else f"{n} -"
                    for n, r in results.items())
    lines += ["", f"Curves: `{stem}_curves.png`{pictures}. Polyline jaggedness (share of interior points turning "
              f"by more than 90 degrees, predictions scoring >= 0.3): {jag}. Times are per-step medians over the run: "
              "data = waiting for the batch; criterion = matching + losses, forward and backward on detached outputs; "
              "network = the rest of the step (network forward and backward, optimizer).", ""]
    _keep_analysis(out / f"{stem}.md", lines)
    return [out / f"{stem}.md", out / f"{stem}.json", out / f"{stem}_curves.png"] + ([bev] if bev else [])


def _child_argv(args, name: str) -> list[str]:
    argv = [sys.executable, __file__, "--variants", name, "--jobs", "1", "--steps", str(args.steps), "--val-every",
            str(args.val_every), "--train-frames", str(args.train_frames), "--val-frames", str(args.val_frames),
            "--seed", str(args.seed), "--out", str(args.out), "--runs", str(args.runs)]
    return argv + [a for s in args.set for a in ("--set", s)] + (["--quick"] if args.quick else [])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--val-every", type=int, default=50)
    ap.add_argument("--train-frames", type=int, default=256)
    ap.add_argument("--val-frames", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--jobs", type=int, default=1, help="variants at once (separate processes, one thread each)")
    ap.add_argument("--aggregate", action="store_true", help="only aggregate the per-variant files")
    ap.add_argument("--quick", action="store_true", help="3 steps each, for a smoke run")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="extra config override for every variant (e.g. data.appearance.poles=20)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    ap.add_argument("--runs", default=str(ROOT / "runs" / "camera_compare"), help="training logs and checkpoints")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.val_every, args.train_frames, args.val_frames = 3, 3, 8, 4
    out = Path(args.out)
    stem = "camera_compare_quick" if args.quick else "camera_compare"
    folder = out / ("camera_runs_quick" if args.quick else "camera_runs")
    args.command = "python benchmarks/camera_compare.py " + " ".join(argv if argv is not None else sys.argv[1:])
    args.machine = (f"{cpu_name()}, {os.cpu_count()} cores, torch threads {os.environ.get('OMP_NUM_THREADS', '?')}, "
                    f"Python {platform.python_version()}")
    code = 0
    if not args.aggregate:
        code = run_named(args.variants, args.jobs, lambda v: _child_argv(args, v), lambda v: run_variant(v, args),
                         folder, args.seed)
    for p in write_outputs(load_same_budget(folder, BUDGET_KEYS), out, stem):
        print(f"written {p}")
    return code


if __name__ == "__main__":
    sys.exit(main())
