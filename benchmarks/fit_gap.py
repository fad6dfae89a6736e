"""Under- or over-fitting? A trained run scored on its own training frames and on new frames.

For every trained run given (the camera ladder's ``--runs`` layout), the checkpoint is scored
three ways, on the same number of frames each:

- ``train_seen``: the first training frames with the very inputs the run trained on (read back
  from its rendered folder, or built with the training seed of item ``i``);
- ``train_fresh``: the same frames (the same maps) with inputs built anew by the evaluation
  builder (the validation seed: another draw of the sensor noise and of the random appearance,
  no augmentation);
- ``val``: as many validation frames (new maps, new inputs), as the run's own validation.

Reading the table: ``train_seen`` far above ``val`` is over-fitting (more frames or more
augmentation would pay); ``train_seen`` near ``val`` with both low is under-fitting (the
information is not in the input, or the model does not learn it: capacity, optimization,
steps); ``train_seen`` above ``train_fresh`` means the inputs themselves (not only the maps)
were learned by heart.

    python benchmarks/fit_gap.py --runs RUNS [--names gkt_rich_pixl ...] [--frames 64] \\
        [--out benchmarks/results] [--stem fit_gap]

Writes ``<stem>.{md,json}`` (``runs.<name>.<split>.{ap_chamfer,ap_raster}.{mean,<class>}``,
``runs.<name>.by_layout.<split>.<layout>.{frames,ap_chamfer}``: the same per scene layout) and
``<stem>_bev.png`` (the first frame of each split per run: ground truth and predictions); a
hand-written ``## Analysis`` section of the markdown is kept.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))  # this checkout's geomap (a worktree's), not the one installed in the environment
from _machine import cpu_name  # noqa: E402
from bev_readout import run_names, trainer_of  # noqa: E402
from train_compare import _keep_analysis  # noqa: E402

SPLITS = ("train_seen", "train_fresh", "val")
CLASSES = ("divider", "ped_crossing", "boundary")


def scores(preds, tr, metrics=("ap_chamfer", "ap_raster")) -> dict:
    """``{metric: {"mean", <class>}}`` (points 0-100) of predicted frames, for ``metrics``
    among AP_Chamfer and AP_raster (only those are computed)."""
    from geomap.engine.train import evaluate_frames

    res = evaluate_frames(preds, tuple(m.removeprefix("ap_") for m in metrics), canvas=tr.canvas,
                          classes=tr.classes, workers=tr.cfg.eval.workers)
    return {m: {"mean": res[m]["mean"], **{c: res[m].get(c) for c in CLASSES}} for m in metrics}


def split_predictions(tr, n: int) -> dict:
    """``{split: predicted frames}`` of the three splits (module docstring), ``n`` frames each."""
    train = list(tr.train_frames[:n])
    seen_inputs = [tr.train_set[i]["input"] for i in range(n)]  # item i as trained (its rendered sample)
    return {"train_seen": tr.predict(train, inputs=seen_inputs),
            "train_fresh": tr.predict(train),
            "val": tr.predict(list(tr.val_frames[:n]))}


def fit_gap_run(run: Path, frames: int) -> dict:
    """The three scores of one run (see the module docstring) and the predicted frames of each."""
    t0 = time.perf_counter()
    tr = trainer_of(run, frames)
    n = min(frames, len(tr.train_frames))
    preds = split_predictions(tr, n)
    out = {split: scores(p, tr) for split, p in preds.items()}
    out["by_layout"] = {split: by_layout(p, tr) for split, p in preds.items()}
    out.update(step=_last_step(run), frames=n, input=tr.cfg.data.input, rendered=tr.cfg.data.rendered,
               train_frames=len(tr.train_frames), wall_s=time.perf_counter() - t0,
               _frames={k: v[0] for k, v in preds.items()}, _canvas=tr.canvas, _classes=tr.classes)
    return out


def by_layout(preds, tr) -> dict:
    """``{layout: {"frames", "ap_chamfer"}}``: the mean AP_Chamfer of the frames of each scene
    layout (the synthetic world's ``meta["layout"]``: straight, curve, T, X), in the order met."""
    groups: dict = {}
    for f in preds:
        groups.setdefault(str((f.meta or {}).get("layout", "unknown")), []).append(f)
    return {k: {"frames": len(v), "ap_chamfer": scores(v, tr, ("ap_chamfer",))["ap_chamfer"]["mean"]}
            for k, v in groups.items()}


def _last_step(run: Path):
    log = run / "log.jsonl"
    if not log.exists():
        return None
    steps = [json.loads(line).get("step") for line in log.read_text().splitlines() if line.strip()]
    return max((s for s in steps if s is not None), default=None)


def table(results: dict) -> list[str]:
    lines = ["| run | step | frames | AP_Chamfer train (seen inputs) / train (fresh inputs) / val | "
             "seen - val | AP_raster seen / fresh / val | AP_Chamfer per class, seen -> val ("
             + " / ".join(CLASSES) + ") |", "|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        c = {s: r[s]["ap_chamfer"] for s in SPLITS}
        a = {s: r[s]["ap_raster"]["mean"] for s in SPLITS}
        per = " / ".join(f"{c['train_seen'][k]:.1f} -> {c['val'][k]:.1f}" for k in CLASSES)
        lines.append(f"| {name} | {r['step']} | {r['frames']} | "
                     + " / ".join(f"{c[s]['mean']:.1f}" for s in SPLITS)
                     + f" | {c['train_seen']['mean'] - c['val']['mean']:+.1f} | "
                     + " / ".join(f"{a[s]:.1f}" for s in SPLITS) + f" | {per} |")
    layouts = sorted({k for r in results.values() for s in SPLITS for k in r.get("by_layout", {}).get(s, {})})
    if layouts:
        lines += ["", "AP_Chamfer by scene layout (frames in brackets), seen / fresh / val:", "",
                  "| run | " + " | ".join(layouts) + " |", "|---|" + "---|" * len(layouts)]
        for name, r in results.items():
            cells = []
            for k in layouts:
                got = [r["by_layout"][s].get(k) for s in SPLITS]
                cells.append(" / ".join("-" if g is None else f"{g['ap_chamfer']:.1f} ({g['frames']})" for g in got))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def draw(results: dict, path: Path) -> Path:
    """The first frame of each split per run (rows: runs; columns: splits)."""
    from geomap.engine.viz import save_bev

    frames, titles = [], []
    canvas = classes = None
    for name, r in results.items():
        canvas, classes = r["_canvas"], r["_classes"]
        for s in SPLITS:
            frames.append(r["_frames"][s])
            titles.append(f"{name}: {s.replace('_', ' ')} frame 0")
    return save_bev(frames, path, canvas, classes=classes, titles=titles, columns=len(SPLITS))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=Path, required=True, help="folder of run folders (RUNS/<name>/last.pt)")
    ap.add_argument("--names", nargs="+", help="run names (default: every folder of --runs with a last.pt)")
    ap.add_argument("--frames", type=int, default=64, help="frames per split (default 64)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--stem", default="fit_gap")
    args = ap.parse_args(argv)
    if args.frames < 1:
        ap.error(f"--frames: expected an integer >= 1, got {args.frames}")
    names = run_names(ap, args.runs, args.names)
    results = {n: fit_gap_run(args.runs / n, args.frames) for n in names}
    command = "python benchmarks/fit_gap.py " + " ".join(sys.argv[1:] if argv is None else argv)
    machine = f"{cpu_name()}, torch threads 1, Python {platform.python_version()}"
    args.out.mkdir(parents=True, exist_ok=True)
    png = draw(results, args.out / f"{args.stem}_bev.png")
    public = {n: {k: v for k, v in r.items() if not k.startswith("_")} for n, r in results.items()}
    (args.out / f"{args.stem}.json").write_text(json.dumps({"command": command, "machine": machine, "runs": public},
                                                           indent=1))
    lines = ["# Fit gap: a run on its own training frames and on new ones", "", f"`{command}`", "",
             f"Machine: {machine}. AP in points (0-100), mean over classes; `seen` = the training frames with "
             "the inputs the run trained on, `fresh` = the same frames with new inputs (validation seed, no "
             f"augmentation), `val` = validation frames. BEV pictures: `{png.name}`.", ""] + table(results)
    _keep_analysis(args.out / f"{args.stem}.md", lines)
    print("\n".join(table(results)))
    print(f"written {args.out / (args.stem + '.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
