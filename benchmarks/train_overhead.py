"""Training-step and inference cost of the ``mapvr`` recipe against ``maptr``.

Same network (``ModelConfig.tiny()`` unless ``--model``; ``--queries``/``--layers`` resize it),
same batch (``--batch`` synthetic frames, noisy BEV-raster input), same optimiser; the only
difference is the criterion (MapVR: rendered dice in the matching cost at 128 x 64 and in the
loss at 256 x 128, self-direction). Each measurement runs in a fresh subprocess (so peak RSS is
per recipe), recipes alternate over ``--rounds`` rounds to spread the machine's contention over
both, and the table shows medians. Besides whole steps it times the criterion on its own,
forward + backward to the network outputs (``--crit-repeats`` times per step): the network's
share is identical for both recipes, so their difference is the recipe's cost without the
network's timing noise.

    python benchmarks/train_overhead.py [--steps 10] [--rounds 2] [--batch 4] [--device cpu]
        [--model tiny|maptr_tiny] [--queries 50] [--layers 6] [--checkpoint last.pt]

Writes ``benchmarks/results/train_overhead.md`` (``--out``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _timing import criterion_backward_times

ROOT = Path(__file__).resolve().parents[1]


def worker(args) -> dict:
    import torch

    torch.set_num_threads(args.threads)
    from geomap.data import MapDataset, SyntheticWorld
    from geomap.engine.inputs import InputBuilder
    from geomap.engine.stream import TrainSamples, collate_train
    from geomap.engine.train import Trainer
    from geomap.engine.config import TrainConfig

    over = [f"recipe.name={args.worker}", f"device={args.device}", "out_dir=/tmp/geomap_overhead",
            f"train.batch_size={args.batch}", "train.steps=1000", f"data.train_frames={args.batch}",
            f"model.preset={args.model}", f"model.num_queries={args.queries}"]
    if args.layers:
        over.append(f"model.num_decoder_layers={args.layers}")
    if args.model == "maptr_tiny":
        over.append("data.input_size=[200, 100]")
    cfg = TrainConfig.from_dict({}, over)
    tr = Trainer(cfg, progress=False)
    if args.checkpoint:  # trained weights: predictions are compact, as in most of a run
        from geomap.engine.checkpoint import load_checkpoint

        load_checkpoint(args.checkpoint, model=tr.net)
    items = [tr.train_set[(k, k)] for k in range(args.batch)]
    inputs, targets = collate_train(items)
    sync = (lambda: torch.cuda.synchronize()) if tr.device.type == "cuda" else (lambda: None)
    for _ in range(args.warmup):
        tr.train_step(inputs, targets)
    if tr.device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    step, crit, match, crit_fb = [], [], [], []
    matcher = tr.criterion.matcher

    for _ in range(args.steps):
        # time of the criterion (matching + losses) inside the step, measured around its call
        t_crit = {}

        def timed_criterion(out, tgt, _c=tr.criterion.forward):
            sync()
            t0 = time.perf_counter()
            r = _c(out, tgt)
            sync()
            t_crit["c"] = time.perf_counter() - t0
            return r

        tr.criterion.forward = timed_criterion
        rec = tr.train_step(inputs, targets)
        del tr.criterion.forward
        step.append(rec["step_time_s"])
        crit.append(t_crit["c"])
        # matching alone (all layers), no grad, on the same outputs
        with torch.no_grad():
            out = tr.net({k: v.to(tr.device) for k, v in inputs.items()})
            tg = tr._targets_to_device(targets)
            sync()
            t0 = time.perf_counter()
            matcher.match_layers(list(out["logits"]), list(out["points"]), tg)  # as the criterion does
            sync()
            match.append(time.perf_counter() - t0)
        # the criterion on its own, forward + backward to the network outputs (the outputs are leaves
        # here): the network's forward and backward are the same for both recipes, so this isolates
        # what the recipe adds from the network's timing noise
        crit_fb += criterion_backward_times(tr.criterion, out, tg, args.crit_repeats, sync)
    # inference (what predict runs): forward in eval mode, no grad
    tr.net.eval()
    inf = []
    with torch.no_grad():
        x = {k: v.to(tr.device) for k, v in inputs.items()}
        tr.net(x)
        for _ in range(args.steps):
            sync()
            t0 = time.perf_counter()
            tr.net(x)
            sync()
            inf.append(time.perf_counter() - t0)
    peak = (torch.cuda.max_memory_allocated() / 2 ** 20 if tr.device.type == "cuda"
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return {"recipe": args.worker, "step_s": step, "criterion_s": crit, "match_s": match, "crit_fb_s": crit_fb,
            "infer_s": inf,
            "peak_mb": peak, "params": sum(p.numel() for p in tr.net.parameters()),
            "gt_per_sample": [len(x) for x in targets["labels"]]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10, help="measured steps per round")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds per recipe")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--crit-repeats", type=int, default=3,
                    help="isolated criterion forward + backward timings per measured step")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--model", default="tiny", choices=["tiny", "maptr_tiny"])
    ap.add_argument("--queries", type=int, default=50, help="instance queries (ModelConfig.tiny: 50)")
    ap.add_argument("--layers", type=int, default=0, help="decoder layers (default: the preset's)")
    ap.add_argument("--checkpoint", default="", help="load these weights (same for both recipes); "
                                                     "default: the initial weights of the seed")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "train_overhead.md"))
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print("RESULT " + json.dumps(worker(args)))
        return 0
    runs = {"maptr": [], "mapvr": []}
    load = os.getloadavg()
    for r in range(args.rounds):
        for recipe in ("maptr", "mapvr"):
            cmd = [sys.executable, __file__, "--worker", recipe] + [f"--{k}={getattr(args, k)}" for k in
                                                                   ("steps", "warmup", "batch", "threads", "device",
                                                                    "model", "queries", "layers", "checkpoint")] \
                + [f"--crit-repeats={args.crit_repeats}"]
            env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
            res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
            if res.returncode:
                print(res.stdout, res.stderr, file=sys.stderr)
                return res.returncode
            line = next(ln for ln in res.stdout.splitlines() if ln.startswith("RESULT "))
            runs[recipe].append(json.loads(line[7:]))
            print(f"round {r + 1}/{args.rounds} {recipe}: median step "
                  f"{statistics.median(runs[recipe][-1]['step_s']):.3f} s", flush=True)

    def med(recipe, key):
        return statistics.median([v for run in runs[recipe] for v in run[key]])

    rows = []
    for key, label in (("step_s", "training step (fwd + criterion + bwd + AdamW)"),
                       ("criterion_s", "criterion inside the step (matching + losses, fwd)"),
                       ("match_s", "Hungarian matching alone, all layers (no grad)"),
                       ("crit_fb_s", "criterion alone, forward + backward to the outputs"),
                       ("infer_s", "inference forward (eval, no grad)")):
        a, b = med("maptr", key), med("mapvr", key)
        rows.append(f"| {label} | {a * 1000:.1f} | {b * 1000:.1f} | {b / a:.2f}x | {100 * (b / a - 1):+.1f} % |")
    added = med("mapvr", "crit_fb_s") - med("maptr", "crit_fb_s")
    step_a, step_b = med("maptr", "step_s"), med("mapvr", "step_s")
    verdict = (f"**Overhead of the MapVR terms: {1000 * added:.0f} ms per step = {100 * added / step_a:+.1f} % of the "
               f"maptr step** (the isolated criterion's forward + backward, mapvr minus maptr, over the median maptr "
               f"step of {step_a:.3f} s; target <= +5 %). The whole steps, timed directly, differ by "
               f"{100 * (step_b / step_a - 1):+.1f} %, a figure that includes the machine's noise on the network.")
    peak_a = max(r["peak_mb"] for r in runs["maptr"])
    peak_b = max(r["peak_mb"] for r in runs["mapvr"])
    rows.append(f"| peak memory ({'CUDA allocated' if args.device.startswith('cuda') else 'process max RSS'}, MB) "
                f"| {peak_a:.0f} | {peak_b:.0f} | {peak_b / peak_a:.2f}x | {100 * (peak_b / peak_a - 1):+.1f} % |")
    import torch

    machine = (f"{platform.machine()}, {os.cpu_count()} CPU cores visible, {platform.system()} "
               f"{platform.release()}, Python {platform.python_version()}, torch {torch.__version__}, "
               f"device {args.device}, {args.threads} thread(s)")
    gts = runs["maptr"][0]["gt_per_sample"]
    text = "\n".join([
        "# Training-step overhead of the MapVR recipe (train_overhead.py)",
        "",
        f"Command: `python benchmarks/train_overhead.py --steps {args.steps} --warmup {args.warmup} "
        f"--rounds {args.rounds} --crit-repeats {args.crit_repeats} --threads {args.threads} --batch {args.batch} "
        f"--device {args.device} --model {args.model} --queries {args.queries}"
        + (f" --layers {args.layers}" if args.layers else "")
        + (f" --checkpoint {args.checkpoint}" if args.checkpoint else "") + "`",
        "",
        f"Machine: {machine}; load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1 / 5 / 15 min) when it "
        "started. Medians of alternating fresh-process rounds.",
        "",
        f"Model: ModelConfig.{args.model}(num_queries={args.queries}"
        + (f", num_decoder_layers={args.layers}" if args.layers else "") + ") "
        f"({runs['maptr'][0]['params']:,} parameters, "
        f"{'weights of ' + args.checkpoint if args.checkpoint else 'initial weights'}), batch {args.batch} "
        f"synthetic frames (ground truths per sample: {gts}), noisy BEV-raster input; "
        f"{args.steps} measured steps x {args.rounds} rounds per recipe after {args.warmup} warm-up steps.",
        "",
        "| median time (ms) | maptr | mapvr | ratio | overhead |",
        "|---|---|---|---|---|",
        *rows,
        "",
        verdict,
        "",
        "Target of the issue: the render loss and cost add at most 5 % to a training step; "
        "the paper measures +11 % with a CUDA rasterizer on 8 x A100. Inference runs the same network "
        "for both recipes (the renderer is not used at inference), so its ratio is 1 up to noise.",
        "",
    ])
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
