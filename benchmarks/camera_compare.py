"""Camera input: IPM vs GKT lifting (mapvr recipe), and maptr vs mapvr (GKT), on the non-flat world.

Every variant trains the same tiny camera network of ``configs/camera_cpu.yaml`` (six synthetic
64 x 112 views of a world with grades, hills and a crowned road, per-sample rig jitter, resize
augmentation) from the same seed and sample stream for the same steps, then is scored with
AP_raster and AP_Chamfer on the same held-out synthetic frames (no augmentation). Learning
curves (loss and validation APs) and the step time split into data (waiting for the batch),
criterion (matching and losses, forward and backward, timed by ``_timing.TimedCriterion``) and
network (the rest: network forward and backward, optimizer) are recorded.

    python benchmarks/camera_compare.py [--steps 150] [--val-every 50] [--quick]

Writes ``benchmarks/results/camera_compare.{md,json}`` and ``camera_compare_curves.png``. At CPU
scale this is a short run of one seed: the numbers say what this budget gives, nothing more.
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
VARIANTS = {  # name: (lifting kind, recipe)
    "ipm_mapvr": ("ipm", "mapvr"),
    "gkt_mapvr": ("gkt", "mapvr"),
    "gkt_maptr": ("gkt", "maptr"),
}


def _sync(device):
    import torch

    return (lambda: torch.cuda.synchronize(device)) if device.type == "cuda" else (lambda: None)


def run_variant(name, args):
    import numpy as np
    from _timing import TimedCriterion

    from geomap.engine.config import load_config
    from geomap.engine.train import Trainer

    kind, recipe = VARIANTS[name]
    over = [f"model.lifting.kind={kind}", f"train.recipe={recipe}", f"train.steps={args.steps}",
            f"train.val_every={args.val_every}", f"train.ckpt_every={args.steps}", f"seed={args.seed}",
            f"data.train_frames={args.train_frames}", f"data.val_frames={args.val_frames}",
            f"out_dir={ROOT / 'runs' / 'camera_compare' / name}", f"name={name}"]
    cfg = load_config(ROOT / "configs" / "camera_cpu.yaml", over + list(args.set))
    t0 = time.perf_counter()
    tr = Trainer(cfg, progress=False)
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
        "lifting": kind, "recipe": recipe, "wall_s": wall,
        "params": sum(p.numel() for p in tr.net.parameters()),
        "ap_raster": last["ap_raster"], "ap_chamfer": last["ap_chamfer"],
        "median_step_s": float(np.median([r["step_time_s"] for r in train])),
        "median_data_s": float(np.median([r["data_time_s"] for r in train])),
        "median_network_s": float(np.median([t["network_s"] for t in split])),
        "median_criterion_s": float(np.median([t["criterion_s"] for t in split])),
        "time_split": split,
        "loss": [(r["step"], r["loss"]) for r in train],
        "val": [(r["step"], r["ap_raster"]["mean"], r["ap_chamfer"]["mean"]) for r in val],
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


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--val-every", type=int, default=50)
    ap.add_argument("--train-frames", type=int, default=256)
    ap.add_argument("--val-frames", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="3 steps each, for a smoke run")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="extra config override for every variant (e.g. data.appearance.poles=20)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = ap.parse_args()
    if args.quick:
        args.steps, args.val_every, args.train_frames, args.val_frames = 3, 3, 8, 4
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _machine import cpu_name

    results = {name: run_variant(name, args) for name in VARIANTS}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "camera_compare_quick" if args.quick else "camera_compare"
    machine = f"{cpu_name()}, {os.cpu_count()} cores, torch threads {os.environ.get('OMP_NUM_THREADS', '?')}"
    cmd = "python benchmarks/camera_compare.py " + " ".join(sys.argv[1:])
    (out / f"{stem}.json").write_text(json.dumps({"command": cmd, "machine": machine, "steps": args.steps,
                                                 "results": results}, indent=1))
    plot(results, out / f"{stem}_curves.png")
    lines = [f"# Camera input study ({'quick smoke run' if args.quick else 'short CPU run'})", "",
             f"`{cmd}` on {machine}, {platform.python_version()}; {args.steps} steps x batch 2 per variant, "
             f"one seed ({args.seed}), {args.train_frames} training frames, {args.val_frames} validation frames; "
             "`configs/camera_cpu.yaml` (non-flat world, rig jitter, resize augmentation).", "",
             "| variant | lifting | recipe | params | AP_raster | AP_Chamfer | data s | network s | criterion s "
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
    lines += ["", f"Curves: `{stem}_curves.png`. Times are per-step medians over the run (shared 2-core machine): "
              "data = waiting for the batch; criterion = matching + losses, forward and backward on detached "
              "outputs; network = the rest of the step (network forward and backward, optimizer)."]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
