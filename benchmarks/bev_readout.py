"""Where the camera models lose the map: in their BEV features, or in the decoder?

For every trained run given (e.g. the camera ladder's rungs), the network is frozen and a per-pixel
linear readout of its BEV features (the decoder's input) is fitted to the ground truth's BEV masks
on training samples and scored on validation samples (:mod:`geomap.engine.readout`: per-pixel
average precision per class; the readout's per-cell bias alone, fitted the same way, is the
prior). Next to it, the run's own AP_Chamfer / AP_raster from its log. Reading the table:

- features well above the prior and vectors at the floor: the decoder does not use what its input
  holds (learning is lost in the head);
- features at the prior: the map never reached the BEV (information lost in the image path or the
  lifting).

    python benchmarks/bev_readout.py --runs RUNS [--names floor raster gkt_rich ...] \
        [--train-samples 256] [--val-frames 64] [--out benchmarks/results]
    python benchmarks/bev_readout.py --quick --runs RUNS     # 16 / 8 samples, a smoke run

``RUNS/<name>/last.pt`` and ``RUNS/<name>/log.jsonl`` per run (the ladder's ``--runs`` layout).
Writes ``bev_readout.{md,json}`` under ``--out`` (``runs.<name>.{readout_ap,prior_ap}.{mean,<class>}``,
``ap_chamfer``, ``ap_raster``); a hand-written ``## Analysis`` section of the markdown is kept.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))  # this checkout's geomap (a worktree's), not the one installed in the environment
from _machine import cpu_name  # noqa: E402
from train_compare import _keep_analysis  # noqa: E402


def last_val(log: Path) -> dict | None:
    """The last validation record of a training log (``None`` without one)."""
    if not log.is_file():
        return None
    recs = [json.loads(line) for line in log.read_text().splitlines() if '"kind": "val"' in line]
    return recs[-1] if recs else None


def run_names(ap, runs: Path, names) -> list[str]:
    """The run folders to read under ``runs`` (``names``, default every ``<name>/last.pt``),
    each checked to hold a checkpoint (``ap.error`` otherwise)."""
    names = names or sorted(p.parent.name for p in runs.glob("*/last.pt"))
    if not names:
        ap.error(f"--runs: no <name>/last.pt under {runs}")
    missing = [n for n in names if not (runs / n / "last.pt").is_file()]
    if missing:
        ap.error(f"--names: no last.pt for {missing} under {runs}")
    return names


def trainer_of(run: Path, val_frames: int):
    """A :class:`~geomap.engine.train.Trainer` holding the weights of ``run / "last.pt"``
    (its config, ``val_frames`` validation frames, no data workers)."""
    from geomap.engine.config import TrainConfig
    from geomap.engine.predict import load_model
    from geomap.engine.train import Trainer

    net, cfg = load_model(run / "last.pt")
    cfg = TrainConfig.from_dict(cfg.to_dict(), [f"data.val_frames={val_frames}", "data.workers=0"])
    tr = Trainer(cfg, progress=False)
    tr.net.load_state_dict(net.state_dict())
    return tr


def readout_run(run: Path, *, train_samples: int, val_frames: int, steps: int) -> dict:
    """The readout of one run's checkpoint (``run / "last.pt"``): features of ``train_samples``
    training items and ``val_frames`` validation frames (the run's own validation inputs)."""
    import torch

    from geomap.data import MapDataset
    from geomap.engine.readout import collect_bev, readout_scores
    from geomap.engine.stream import TrainSamples
    from geomap.engine.train import VAL_SEED_OFFSET

    t0 = time.perf_counter()
    tr = trainer_of(run, val_frames)
    cfg = tr.cfg
    n = min(train_samples, len(tr.train_set))
    train_f, train_m = collect_bev(tr.net, tr.train_set, range(n), tr.classes)
    val_set = TrainSamples(MapDataset(tr.val_frames, canvas=tr.canvas, classes=tr.classes,
                                      num_points=tr.model_cfg.num_points, seed=cfg.seed),
                           tr.builder.without_augmentation(), seed=cfg.seed + VAL_SEED_OFFSET)
    val_f, val_m = collect_bev(tr.net, val_set, range(len(val_set)), tr.classes)
    torch.manual_seed(0)
    res = readout_scores(train_f, train_m, val_f, val_m, steps=steps)
    first = res["val_prob"][0]  # the picture's frame
    names = list(tr.classes.names)
    out = {"readout_ap": {"mean": 100 * res["mean_ap"], **{k: 100 * v for k, v in zip(names, res["ap"])}},
           "prior_ap": {"mean": 100 * res["mean_prior_ap"], **{k: 100 * v for k, v in zip(names, res["prior_ap"])}},
           "train_samples": n, "val_frames": len(val_set), "bev_size": list(train_f.shape[-2:]),
           "channels": int(train_f.shape[1]), "input": cfg.data.input, "wall_s": time.perf_counter() - t0,
           "_frame0": (first.numpy(), val_m[0].numpy(), names)}
    rec = last_val(run / "log.jsonl")
    if rec is not None:
        out.update(step=rec["step"], ap_chamfer=rec["ap_chamfer"]["mean"], ap_raster=rec["ap_raster"]["mean"])
    return out


def draw(results: dict, path: Path) -> Path:
    """One column per run (the ground truth first), one row per class: the readout's probability
    on validation frame 0, ego at the centre, forward up."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = list(results)
    _, gt, names = results[runs[0]]["_frame0"]
    fig, axes = plt.subplots(len(names), len(runs) + 1, figsize=(1.3 * (len(runs) + 1), 2.4 * len(names)),
                             squeeze=False)
    for r, cname in enumerate(names):
        cols = [("ground truth", gt[r])] + [(n, results[n]["_frame0"][0][r]) for n in runs]
        for c, (title, img) in enumerate(cols):
            ax = axes[r][c]
            ax.imshow(img, cmap="magma", vmin=0, vmax=1, interpolation="nearest", origin="lower")  # as draw_bev: forward up
            ax.set_xticks([]), ax.set_yticks([])
            if r == 0:
                ax.set_title(title, fontsize=7)
            if c == 0:
                ax.set_ylabel(cname, fontsize=8)
    fig.suptitle("BEV readout on validation frame 0: P(class) per BEV cell (0 black, 1 white)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _f(v) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.1f}"


def table(results: dict, classes=("divider", "ped_crossing", "boundary")) -> list[str]:
    """The markdown table of :func:`readout_run` results, keyed by run name.

    >>> r = {"a": {"readout_ap": {"mean": 30.0, "divider": 40.0}, "prior_ap": {"mean": 10.0, "divider": 12.0},
    ...            "ap_chamfer": 5.0, "ap_raster": 1.0}}
    >>> table(r, classes=("divider",))[2]
    '| a | 5.0 | 1.0 | 30.0 | 10.0 | +20.0 | 40.0 / 12.0 |'
    """
    head = ["run", "AP_Chamfer", "AP_raster", "readout AP", "prior AP", "readout - prior"] + \
           [f"{c} (readout / prior)" for c in classes]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, r in results.items():
        ro, pr = r["readout_ap"], r["prior_ap"]
        lines.append(f"| {name} | {_f(r.get('ap_chamfer'))} | {_f(r.get('ap_raster'))} | {_f(ro['mean'])} | "
                     f"{_f(pr['mean'])} | {ro['mean'] - pr['mean']:+.1f} | "
                     + " | ".join(f"{_f(ro.get(c))} / {_f(pr.get(c))}" for c in classes) + " |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=Path, required=True, help="folder of run folders (RUNS/<name>/last.pt)")
    ap.add_argument("--names", nargs="+", help="run names (default: every folder of --runs with a last.pt)")
    ap.add_argument("--train-samples", type=int, default=256)
    ap.add_argument("--val-frames", type=int, default=64)
    ap.add_argument("--steps", type=int, default=300, help="readout fitting steps")
    ap.add_argument("--quick", action="store_true", help="16 training samples, 8 validation frames, 50 steps")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--picture", action="store_true", help="also draw bev_readout.png (validation frame 0)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    if args.quick:
        args.train_samples, args.val_frames, args.steps = 16, 8, 50
    names = run_names(ap, args.runs, args.names)
    from tqdm import tqdm

    results = {}
    for name in tqdm(names, desc="readout", unit="run"):
        results[name] = readout_run(args.runs / name, train_samples=args.train_samples,
                                    val_frames=args.val_frames, steps=args.steps)
    command = "python benchmarks/bev_readout.py " + " ".join(sys.argv[1:] if argv is None else argv)
    machine = f"{cpu_name()}, torch threads {args.threads}, Python {platform.python_version()}"
    args.out.mkdir(parents=True, exist_ok=True)
    if args.picture:
        print(f"written {draw(results, args.out / 'bev_readout.png')}")
    results = {n: {k: v for k, v in r.items() if not k.startswith("_")} for n, r in results.items()}
    (args.out / "bev_readout.json").write_text(json.dumps({"command": command, "machine": machine,
                                                           "runs": results}, indent=1))
    md = args.out / "bev_readout.md"
    lines = ["# BEV readout: how much of the map the BEV features carry", "",
             f"`{command}` on {machine}.", "",
             f"A per-pixel linear readout (standardized BEV features, one bias per class and cell) fitted on "
             f"{args.train_samples} training samples ({args.steps} full-batch Adam steps) and scored on "
             f"{args.val_frames} validation frames: per-pixel AP (points, 0-100) of the ground truth's BEV masks "
             f"(lines one cell wide, crossings filled) at the decoder's BEV grid. Prior AP: the per-cell bias alone. "
             f"AP_Chamfer / AP_raster: the run's last validation (its own log).", ""] + table(results)
    _keep_analysis(md, lines)
    print("\n".join(table(results)))
    print(f"written {md}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
