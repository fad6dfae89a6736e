"""CPU cost of one camera training step: where it goes, and whether channels-last memory pays.

Two trainers of the camera ladder's ``gkt_rich_s4`` rung (``configs/camera_cpu.yaml``: GKT, image
features at stride 4, mapvr, batch 2, rich non-flat world) step in turn on the same samples (one
step of each, so that both see the same load of a shared machine), one process, one thread: the
plain NCHW network and the same network with its convolution weights in channels-last memory
(``net.to(memory_format=torch.channels_last)``; PyTorch then runs each convolution channels-last).
Per variant the median CPU time of the process per step (less sensitive to other jobs than wall
time), the median wall time, and the peak resident memory of the process; then the operators
that take the step's CPU time (``torch.profiler``, 5 steps of the NCHW trainer).

    python benchmarks/camera_step_speed.py [--steps 30] [--rendered DIR] [--out benchmarks/results]
    python benchmarks/camera_step_speed.py --variants NCHW compiled   # torch.compile: camera_step_speed_compiled.md

``--rendered``: a folder of ``geomap data render`` for the rich world (the camera ladder's
``rich_camera_<N>``); without it the views are rendered on the fly (the step times are the
network's either way: data loading is outside the timed step). Writes ``camera_step_speed.md``.
"""
from __future__ import annotations

import argparse
import platform
import resource
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))
from _machine import cpu_name  # noqa: E402
from camera_ladder import WORLDS  # noqa: E402

VARIANTS = ("NCHW", "channels-last", "compiled")
OVERRIDES = ["data.input=camera", "recipe.name=mapvr", "model.lifting.kind=gkt", "model.backbone.neck_stride=4",
             "data.val_frames=2"] + WORLDS["rich"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--rendered", type=Path, help="rendered rich-world folder (its frame count is used)")
    ap.add_argument("--frames", type=int, default=512, help="training frames (the rendered folder's count)")
    ap.add_argument("--variants", nargs="+", default=["NCHW", "channels-last"], choices=list(VARIANTS),
                    help="NCHW (the baseline, always run), channels-last, compiled (torch.compile of the network, "
                         "inductor's C++ backend on CPU; its compile time is in the first, uncounted steps)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    if args.steps < 8:
        ap.error(f"--steps: expected at least 8 (the first 5 are not counted), got {args.steps}")
    import torch
    from torch.profiler import ProfilerActivity, profile

    from geomap.engine.config import load_config
    from geomap.engine.stream import StepBatchSampler, collate_train
    from geomap.engine.train import Trainer

    torch.set_num_threads(1)
    over = OVERRIDES + [f"data.train_frames={args.frames}", "out_dir=/tmp/geomap_camera_step_speed"]
    if args.rendered:
        over.append(f"data.rendered={args.rendered}")
    trainers, loaders, rss = {}, {}, {}
    for name in ["NCHW"] + [v for v in args.variants if v != "NCHW"]:
        tr = Trainer(load_config(ROOT / "configs" / "camera_cpu.yaml", over), progress=False)
        if name == "channels-last":
            tr.net.to(memory_format=torch.channels_last)
        elif name == "compiled":
            tr.model = torch.compile(tr.net)  # the trainer steps self.model; parameters and optimizer unchanged
        trainers[name] = tr
        sampler = StepBatchSampler(len(tr.train_set), tr.cfg.train.batch_size, args.steps + 5, seed=0)
        loaders[name] = iter(torch.utils.data.DataLoader(tr.train_set, batch_sampler=sampler, collate_fn=collate_train))
    cpu, wall = {n: [] for n in trainers}, {n: [] for n in trainers}
    from tqdm import tqdm

    for _ in tqdm(range(args.steps), desc="steps", unit="step"):
        for name, tr in trainers.items():
            inputs, targets = next(loaders[name])
            c0, w0 = time.process_time(), time.perf_counter()
            tr.train_step(inputs, targets)
            cpu[name].append(time.process_time() - c0)
            wall[name].append(time.perf_counter() - w0)
            rss[name] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    med = {n: statistics.median(cpu[n][5:]) for n in trainers}
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(5):
            inputs, targets = next(loaders["NCHW"])
            trainers["NCHW"].train_step(inputs, targets)
    ops = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in ops)
    cmd = "python benchmarks/camera_step_speed.py " + " ".join(sys.argv[1:] if argv is None else argv)
    machine = f"{cpu_name()}, torch {torch.__version__}, 1 thread, Python {platform.python_version()}"
    lines = [f"# Camera training step on CPU: {' / '.join(trainers)} and where the time goes", "",
             f"`{cmd}` on {machine}; the camera ladder's `gkt_rich_s4` rung: six 64 x 112 views, batch 2, "
             f"GKT, features at stride 4, mapvr; {args.steps} steps of each variant, interleaved, medians after "
             f"the first 5.", "",
             "| variant | median CPU s / step | median wall s / step | x NCHW (CPU) | peak RSS of the process (MiB) |",
             "|---|---|---|---|---|"]
    for n in trainers:
        lines.append(f"| {n} | {med[n]:.4f} | {statistics.median(wall[n][5:]):.4f} | {med[n] / med['NCHW']:.3f} | "
                     f"{rss[n]:.0f} |")
    lines += ["", "Peak RSS is the process's high-water mark after that variant's steps (both trainers live in "
              "the one process).", "", "Operators by self CPU time (5 NCHW steps):", "",
              "| operator | self CPU share | calls per step |", "|---|---|---|"]
    for e in ops[:15]:
        lines.append(f"| `{e.key[:60]}` | {100 * e.self_cpu_time_total / total:.1f} % | {e.count / 5:.0f} |")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / ("camera_step_speed_compiled.md" if "compiled" in args.variants else "camera_step_speed.md")
    from train_compare import _keep_analysis

    _keep_analysis(path, lines)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
