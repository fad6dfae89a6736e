"""Where two trained runs differ on the lines: recall and false alarms per Chamfer threshold.

``train_compare.py`` reports that mapvr loses AP_Chamfer to maptr on the real Argoverse 2
geometry (-3.8 on every seed) while it gains on the synthetic frames. AP alone does not say
why: a recipe can lose because it misses elements, because it places them a little off, or
because it adds false alarms. This script reloads the runs' final checkpoints (the
``last.pt`` that ``train_compare.py`` writes under ``--runs``), predicts the same validation
frames the comparison scored (synthetic and AV2, the same input noise), checks that it
reproduces the comparison's AP, and then measures, per class and val set:

- AP_Chamfer at each of the protocol's thresholds (0.5 / 1.0 / 1.5 m);
- **recall**: the fraction of ground-truth elements that have a prediction of their class
  (score >= 0.3, the BEV pictures' threshold) within ``t`` metres of Chamfer distance;
- **false alarms**: the fraction of those predictions with no ground truth of their class
  within 1.5 m;
- recall at 1.5 m by ground-truth length (short / medium / long) and by how much the ground truth
  turns (straight, bent, cornered: the sum of its heading changes);

and draws the AV2 frames where the two runs' boundary recall differs most, side by side.

Usage::

    python benchmarks/train_compare.py --seeds 0 --jobs 2 --quiet --runs RUNS --out OUT
    python benchmarks/line_diagnosis.py --runs RUNS --seeds 0 --out benchmarks/results
    # an ablation (train_compare.py --tag l1w5 --recipes mapvr ...) against the comparison's runs:
    python benchmarks/line_diagnosis.py --runs RUNS --recipes maptr mapvr l1w5:mapvr --seeds 0

``--recipes`` names runs as ``RECIPE`` (under ``--tag``) or ``TAG:RECIPE`` (the run of another
``train_compare.py --tag``); each is one row group of the tables, the picture compares the first two.
Writes ``<stem>.md``, ``<stem>.json`` and ``<stem>_bev.png`` under ``--out``.
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))
from _machine import cpu_name  # noqa: E402
from train_compare import _keep_analysis  # noqa: E402

AV2_LOG = ROOT / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
THRESHOLDS = (0.5, 1.0, 1.5)
SCORE = 0.3  # the BEV pictures' score threshold
LENGTH_BINS = ((0.0, 10.0, "< 10 m"), (10.0, 30.0, "10-30 m"), (30.0, float("inf"), ">= 30 m"))
TURN_BINS = ((0.0, 20.0, "< 20 deg"), (20.0, 60.0, "20-60 deg"), (60.0, 120.0, "60-120 deg"),
             (120.0, float("inf"), ">= 120 deg"))
FAR = 100.0  # the distance of "no candidate": MapTR's -100 score for pairs whose 2 m buffers do not meet


def turning_deg(points) -> float:
    """Total turning of a polyline: the sum of the absolute heading changes between its segments,
    in degrees (zero-length segments skipped).

    Example:
        >>> turning_deg([[0, 0], [0, 5], [0, 5], [5, 5]]), turning_deg([[0, 0], [1, 0], [2, 0]])
        (90.0, 0.0)
    """
    d = np.diff(np.asarray(points, np.float64), axis=0)
    d = d[np.hypot(d[:, 0], d[:, 1]) > 1e-9]
    if len(d) < 2:
        return 0.0
    h = np.arctan2(d[:, 1], d[:, 0])
    turn = (np.diff(h) + np.pi) % (2 * np.pi) - np.pi
    return float(np.degrees(np.abs(turn).sum()))


def _class_gts(frame, class_id: int) -> list[np.ndarray]:
    """The frame's ground truths of a class with at least 2 points (what the distances measure)."""
    return [np.asarray(e.points, np.float64) for e in frame.gt if e.class_id == class_id and len(e.points) >= 2]


def nearest_distances(frames, class_id: int, *, score: float = SCORE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Chamfer distance from each ground truth of a class to the nearest prediction of that class
    (and back), MapTR's metric definition (100 resampled points, 2 m buffer gate).

    Args:
        frames: :class:`geomap.data.MapFrame` list with ``gt`` and ``dt``.
        class_id: the class measured.
        score: predictions scoring below it are ignored.

    Returns:
        ``(gt_dist, gt_length, dt_dist)``: per ground truth its distance to the nearest prediction
        (``FAR`` = 100 when none is within the buffer gate) and its length in metres; per prediction
        its distance to the nearest ground truth.

    Example:
        >>> from geomap.data import MapElement, MapFrame
        >>> f = MapFrame(gt=[MapElement(2, [[0.0, 0.0], [0.0, 10.0]]), MapElement(2, [[20.0, 0.0], [20.0, 5.0]])],
        ...              dt=[MapElement(2, [[0.4, 0.0], [0.4, 10.0]], 0.9), MapElement(2, [[9.0, 0.0], [9.0, 1.0]], 0.8)])
        >>> g, length, d = nearest_distances([f], 2)
        >>> g.round(3).tolist(), length.tolist(), d.round(3).tolist()
        ([0.4, 100.0], [10.0, 5.0], [0.4, 100.0])
    """
    from geomap.metrics.chamfer import chamfer_scores, resample_polylines

    gd, gl, dd = [], [], []
    for f in frames:
        gts = _class_gts(f, class_id)
        dts = [np.asarray(e.points, np.float64) for e in f.dt if e.class_id == class_id and e.score >= score
               and len(e.points) >= 2]
        gl += [float(np.linalg.norm(np.diff(g, axis=0), axis=1).sum()) for g in gts]
        if not gts or not dts:
            gd += [FAR] * len(gts)
            dd += [FAR] * len(dts)
            continue
        s = chamfer_scores(resample_polylines(dts), resample_polylines(gts))  # (D, G), -chamfer or -100
        dist = np.minimum(-s, FAR)
        gd += dist.min(axis=0).tolist()
        dd += dist.min(axis=1).tolist()
    return np.asarray(gd), np.asarray(gl), np.asarray(dd)


def line_table(frames, classes) -> dict:
    """Recall per threshold, false alarms at 1.5 m and recall at 1.5 m by length, per class.

    Args:
        frames: predicted :class:`geomap.data.MapFrame` list.
        classes: the class table.

    Returns:
        ``{class name: {"gt", "pred", "recall@t" for t in THRESHOLDS, "false_alarms@1.5",
        "recall@1.5 by length": {bin: [found, total]}, "recall@1.5 by turning": {bin: [found,
        total]}}}`` (fractions 0-1; ``nan`` when empty).

    Example:
        >>> from geomap.classes import DEFAULT_CLASSES
        >>> from geomap.data import MapElement, MapFrame
        >>> f = MapFrame(gt=[MapElement(2, [[0.0, 0.0], [0.0, 10.0]])], dt=[MapElement(2, [[0.7, 0.0], [0.7, 10.0]], 0.9)])
        >>> t = line_table([f], DEFAULT_CLASSES)["boundary"]
        >>> t["recall@0.5"], t["recall@1.0"], t["false_alarms@1.5"]
        (0.0, 1.0, 0.0)
    """
    out = {}
    for cid, name in enumerate(classes.names):
        g, length, d = nearest_distances(frames, cid)
        frac = lambda m: float(m.mean()) if m.size else float("nan")  # noqa: E731
        row = {"gt": int(g.size), "pred": int(d.size)}
        for t in THRESHOLDS:
            row[f"recall@{t}"] = frac(g <= t)
        row["false_alarms@1.5"] = frac(d > 1.5)
        row["recall@1.5 by length"] = {label: [int(((g <= 1.5) & (length >= lo) & (length < hi)).sum()),
                                               int(((length >= lo) & (length < hi)).sum())]
                                       for lo, hi, label in LENGTH_BINS}
        turn = np.asarray([turning_deg(gt) for f in frames for gt in _class_gts(f, cid)])  # aligned with g
        row["recall@1.5 by turning"] = {label: [int(((g <= 1.5) & (turn >= lo) & (turn < hi)).sum()),
                                                int(((turn >= lo) & (turn < hi)).sum())]
                                        for lo, hi, label in TURN_BINS}
        out[name] = row
    return out


def per_threshold_ap(frames, classes) -> tuple[dict, float]:
    """AP_Chamfer (points) per class at each threshold and its mean over thresholds (the metric), and
    the mean over classes (mAP), with the settings of :func:`geomap.engine.train.evaluate_frames`."""
    from geomap.metrics import ChamferConfig, ap_chamfer

    res = ap_chamfer(frames, ChamferConfig(classes=classes, skip_short_gt=True), progress=False)
    out = {}
    for name in classes.names:
        row = {f"@{t}": 100.0 * float(res[f"{name}@{t}"]) for t in THRESHOLDS if f"{name}@{t}" in res}
        row["mean"] = 100.0 * float(res[name])
        out[name] = row
    return out, 100.0 * float(res["mAP"])


def load_run(path: Path):
    """``(net, cfg, builder)`` of a checkpoint written by :class:`geomap.engine.Trainer`."""
    from geomap.engine.inputs import InputBuilder
    from geomap.engine.predict import load_model

    if not path.is_file():
        raise FileNotFoundError(f"--runs: no checkpoint at {path} (run train_compare.py with this --runs first)")
    net, cfg = load_model(path)
    return net, cfg, InputBuilder.from_config(cfg)


def split_run(item: str, tag: str) -> tuple[str, str]:
    """``(tag, recipe)`` of a ``--recipes`` item, ``RECIPE`` (under ``tag``) or ``TAG:RECIPE``.

    Example:
        >>> split_run("l1w5:mapvr", "compare"), split_run("maptr", "compare")
        (('l1w5', 'mapvr'), ('compare', 'maptr'))
    """
    run_tag, _, recipe = item.rpartition(":")
    if not recipe or (":" in item and not run_tag):
        raise ValueError(f"--recipes: expected RECIPE or TAG:RECIPE, got {item!r}")
    return run_tag or tag, recipe


def predict(net, cfg, builder, frames):
    """The run's predictions on ``frames`` exactly as :meth:`Trainer.predict` makes them."""
    from geomap.engine.predict import predict_frames
    from geomap.engine.train import VAL_SEED_OFFSET

    return predict_frames(net, frames, builder.without_augmentation(), cfg.canvas(), batch_size=cfg.train.batch_size,
                          max_det=cfg.eval.max_det, score_threshold=cfg.eval.score_threshold,
                          seed=cfg.seed + VAL_SEED_OFFSET)


def boundary_recall_per_frame(frames, class_id: int) -> np.ndarray:
    """Per frame, the fraction of the class's ground truths found within 1.5 m (``nan`` if none)."""
    out = []
    for f in frames:
        g, _, _ = nearest_distances([f], class_id)
        out.append(float((g <= 1.5).mean()) if g.size else float("nan"))
    return np.asarray(out)


def draw_pairs(preds: dict, recipes, frames_idx, path: Path, title: str) -> Path:
    """One row per recipe, one column per chosen AV2 frame (ground truth wide, predictions thin)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geomap._io import save_figure
    from geomap.engine.viz import draw_bev
    from geomap.render import Canvas

    n = len(frames_idx)
    fig, axes = plt.subplots(len(recipes), n, figsize=(2.8 * n, 5.6 * len(recipes)), squeeze=False)
    for i, rc in enumerate(recipes):
        for j, k in enumerate(frames_idx):
            draw_bev(preds[rc][k], Canvas(), ax=axes[i, j], title=f"{rc}: AV2 frame {k}")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out = save_figure(fig, path, dpi=100)
    plt.close(fig)
    return out


def _fmt(v):
    return "-" if v != v else f"{100.0 * v:.1f}"


def write_markdown(res: dict, path: Path) -> None:
    recipes, seeds = res["recipes"], res["seeds"]
    lines = [f"# Where the lines differ: {' vs '.join(recipes)} (line_diagnosis.py)", "",
             f"Command: `{res['command']}`", "", f"Machine: {res['machine']}.", "",
             f"Checkpoints: `{res['runs']}`, seeds {seeds}; predictions re-made from them reproduce the "
             "comparison's AP (lines `AP check`: this script's AP_Chamfer mean / the comparison record's).",
             "", "Recall: ground truths with a prediction of their class (score >= 0.3) within t m of Chamfer "
             "distance; false alarms: such predictions with no ground truth of their class within 1.5 m. "
             "Counts are summed over the seeds.", ""]
    for val in res["val_sets"]:
        lines += [f"## {val}", "",
                  "| recipe | class | gt / pred (>= 0.3) | AP_Chamfer @0.5 / @1.0 / @1.5 / **mean** | recall @0.5 / @1.0 / @1.5 "
                  "| false alarms @1.5 | recall @1.5 by gt length " + " / ".join(b[2] for b in LENGTH_BINS)
                  + " | recall @1.5 by gt turning " + " / ".join(b[2] for b in TURN_BINS) + " |",
                  "|---|---|---|---|---|---|---|---|"]
        for rc in recipes:
            agg = res["aggregate"][val][rc]
            for name, row in agg["lines"].items():
                ap = agg["ap_chamfer"][name]
                by_len = " / ".join(f"{f}/{t}" for f, t in row["recall@1.5 by length"].values())
                by_turn = " / ".join(f"{f}/{t}" for f, t in row["recall@1.5 by turning"].values())
                lines.append(f"| {rc} | {name} | {row['gt']} / {row['pred']} | "
                             + " / ".join(f"{ap[f'@{t}']:.1f}" for t in THRESHOLDS) + f" / **{ap['mean']:.1f}** | "
                             + " / ".join(_fmt(row[f"recall@{t}"]) for t in THRESHOLDS)
                             + f" | {_fmt(row['false_alarms@1.5'])} | {by_len} | {by_turn} |")
        checks = ", ".join(f"{rc} seed {s}: {c['ours']:.2f} / {c['record']:.2f}" if c["record"] is not None
                           else f"{rc} seed {s}: {c['ours']:.2f} / (no record)"
                           for rc in recipes for s, c in res["ap_check"][val][rc].items())
        lines += ["", f"AP check ({val}): {checks}.", ""]
    if res.get("picture"):
        lines += [f"Picture: `{res['picture']}`: {res['picture_caption']}", ""]
    _keep_analysis(path, lines)  # an analysis written by hand below the tables survives a re-run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=Path, required=True, help="train_compare.py's --runs folder")
    ap.add_argument("--tag", default="compare")
    ap.add_argument("--recipes", nargs="+", default=["maptr", "mapvr"],
                    help="two or more runs, each RECIPE (under --tag) or TAG:RECIPE; the picture compares the first two")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--records", type=Path, default=ROOT / "benchmarks" / "results" / "train_runs",
                    help="train_compare.py's per-run records, for the AP check")
    ap.add_argument("--av2-frames", type=int, default=48)
    ap.add_argument("--no-synthetic", action="store_true", help="skip the synthetic val set")
    ap.add_argument("--pictures", type=int, default=4, help="AV2 frames drawn")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--stem", default="line_diagnosis")
    args = ap.parse_args(argv)
    if args.pictures < 0:
        ap.error(f"--pictures: expected >= 0, got {args.pictures}")
    try:
        runs_of = {rc: split_run(rc, args.tag) for rc in args.recipes}  # item -> (tag, recipe)
    except ValueError as e:
        ap.error(str(e))
    if len(args.recipes) < 2 or len(set(runs_of.values())) != len(args.recipes):
        ap.error(f"--recipes: expected two or more different runs, got {args.recipes}")
    import torch

    from geomap.engine.train import build_frames

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    vals = {}
    if args.av2_frames > 0:
        if not AV2_LOG.exists():
            print(f"Argoverse 2 log not found at {AV2_LOG}: the AV2 set is skipped", file=sys.stderr)
        else:
            from geomap.data import av2_frames
            from geomap.render import Canvas

            vals["av2"] = list(av2_frames(AV2_LOG, virtual=args.av2_frames, seed=0, canvas=Canvas()))
    res = {"recipes": args.recipes, "seeds": args.seeds, "runs": str(args.runs), "val_sets": [],
           "command": "python benchmarks/line_diagnosis.py " + shlex.join(argv if argv is not None else sys.argv[1:]),
           "machine": f"{cpu_name()}, {os.cpu_count()} CPU cores visible, torch {torch.__version__}, 1 thread",
           "per_seed": {}, "aggregate": {}, "ap_check": {}}
    preds_by = {}  # (val, recipe, seed) -> predicted frames
    for rc in args.recipes:
        for s in args.seeds:
            run_tag, recipe = runs_of[rc]
            net, cfg, builder = load_run(args.runs / run_tag / f"{recipe}_seed{s}" / "last.pt")
            sets = dict(vals)
            if not args.no_synthetic:
                sets = {"synthetic": build_frames(cfg, "val"), **sets}
            for val, frames in sets.items():
                preds_by[(val, rc, s)] = predict(net, cfg, builder, frames)
                print(f"{rc} seed {s}: predicted {len(frames)} {val} frames ({time.perf_counter() - t0:.0f} s)",
                      file=sys.stderr)
            classes = cfg.class_table()
    res["val_sets"] = [v for v in ("synthetic", "av2") if any(k[0] == v for k in preds_by)]
    for val in res["val_sets"]:
        res["per_seed"][val], res["aggregate"][val], res["ap_check"][val] = {}, {}, {}
        for rc in args.recipes:
            res["per_seed"][val][rc], res["ap_check"][val][rc] = {}, {}
            for s in args.seeds:
                p = preds_by[(val, rc, s)]
                ap_by_class, ours = per_threshold_ap(p, classes)
                run_tag, recipe = runs_of[rc]
                rec = args.records / run_tag / f"{recipe}_seed{s}.json"
                record = json.loads(rec.read_text())[val]["ap_chamfer"]["mean"] if rec.is_file() else None
                res["ap_check"][val][rc][s] = {"ours": ours, "record": record}
                res["per_seed"][val][rc][s] = {"lines": line_table(p, classes), "ap_chamfer": ap_by_class}
            pooled = [f for s in args.seeds for f in preds_by[(val, rc, s)]]
            aps = [res["per_seed"][val][rc][s]["ap_chamfer"] for s in args.seeds]
            res["aggregate"][val][rc] = {
                "lines": line_table(pooled, classes),
                "ap_chamfer": {n: {k: float(np.mean([a[n][k] for a in aps])) for k in aps[0][n]} for n in classes.names}}
    if "av2" in res["val_sets"] and args.pictures:
        s = args.seeds[0]
        bid = classes.names.index("boundary") if "boundary" in classes.names else len(classes.names) - 1
        a, b = (boundary_recall_per_frame(preds_by[("av2", rc, s)], bid) for rc in args.recipes[:2])
        gap = np.nan_to_num(a - b, nan=-np.inf)  # frames where the first recipe finds more boundaries
        pick = [int(i) for i in np.argsort(-gap, kind="stable")[:args.pictures]]
        pic = draw_pairs({rc: preds_by[("av2", rc, s)] for rc in args.recipes[:2]}, args.recipes[:2], pick,
                         args.out / f"{args.stem}_bev.png",
                         f"seed {s}: the AV2 frames where {args.recipes[0]} finds the most boundaries that "
                         f"{args.recipes[1]} misses (recall at 1.5 m)")
        res["picture"] = str(pic.relative_to(ROOT)) if pic.is_relative_to(ROOT) else str(pic)
        res["picture_caption"] = (f"seed {s}, AV2 frames {pick} (boundary recall at 1.5 m "
                                  + ", ".join(f"{a[i]:.2f} / {b[i]:.2f}" for i in pick)
                                  + f" for {' / '.join(args.recipes[:2])}), one row per recipe")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.stem}.json").write_text(json.dumps(res, indent=1))
    write_markdown(res, args.out / f"{args.stem}.md")
    print((args.out / f"{args.stem}.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
