"""Train ``maptr`` and ``mapvr`` with the same model, data, seeds and budget; compare both metrics.

Both recipes train the same tiny network (``configs/quick_cpu.yaml`` with the overrides below)
on the same synthetic-world frames with the noisy BEV-raster input, for the same number of
steps and samples, from the same seeds (same initial weights, same sample stream per seed).
Each run is scored with AP_raster and AP_Chamfer per class and the polyline quality
(jaggedness, spacing CV of predictions scoring >= 0.3) on the same validation frames:

- ``synthetic``: held-out synthetic-world frames (disjoint seeds);
- ``av2``: real Argoverse 2 map geometry (``geomap.data.av2_frames`` with virtual ego poses along
  the lanes of the shipped log), painted as the same noisy BEV raster (a geometry shift: the
  network never saw real map layouts).

Every (recipe, seed) run writes its own file, ``benchmarks/results/train_runs/<tag>/<recipe>_seed<k>.json``,
so seeds may run in separate sessions (``--jobs 2`` runs two at once, one thread each) and be
committed as they finish; ``--aggregate`` (also done after every run) reads them all and writes

- tag ``compare``: ``benchmarks/results/train_compare.{json,md}``,
- any other tag (an ablation, e.g. ``--tag line_grad_public --set recipe.line_grad=public``):
  ``benchmarks/results/train_ablations.{json,md}``, one entry per tag,

with the layout ``recipes.<recipe>.<val>.<metric>.{mean, std, seeds, <class>...}`` (``<val>``
in ``synthetic, av2``, ``<metric>`` in ``ap_raster, ap_chamfer``, points 0-100; ``mean``/``std``
over the seeds of the class-mean AP, ``seeds`` its per-seed values, ``<class>`` the per-class
mean over seeds), ``recipes.<recipe>.jaggedness`` / ``spacing_cv`` (the same statistics, plus
the ground truth's ``gt`` floor), ``recipes.<recipe>.step_time_s``, the paired difference
``difference.<val>.<metric>.{mean, std, seeds}`` (mapvr - maptr, paired by seed) and ``budget``.

    python benchmarks/train_compare.py [--steps 1000] [--seeds 0 1 2] [--jobs 2] [--quick]
    python benchmarks/train_compare.py --tag dice5 --recipes mapvr --set recipe.dice_weight=5
    python benchmarks/train_compare.py --aggregate
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
AV2_LOG = ROOT / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
CLASSES = ("divider", "ped_crossing", "boundary")
VALS, METRICS = ("synthetic", "av2"), ("ap_raster", "ap_chamfer")
BEV_FRAMES = (3, 2)  # synthetic, AV2 frames kept per run for the BEV picture


def fit_fresh(cfg, quiet: bool = False):
    """Train ``cfg`` from scratch (an old log in its out_dir is removed, not appended to).

    Returns:
        ``(trainer, fit result, wall seconds)``.
    """
    from geomap.engine.train import Trainer

    tr = Trainer(cfg, progress=not quiet)
    if tr.log_path.exists():
        tr.log_path.unlink()
    t0 = time.perf_counter()
    result = tr.fit()
    return tr, result, time.perf_counter() - t0


def compact_frame(d: dict, score: float = 0.3) -> dict:
    """A toolkit frame dict for the BEV picture: ground truth and the predictions scoring at least
    ``score`` (what the picture draws), coordinates rounded to centimetres, no metadata."""
    pts = lambda e: [[round(float(x), 2), round(float(y), 2)] for x, y in e["pts"]]  # noqa: E731
    return {"gt": [{"class": e["class"], "pts": pts(e)} for e in d["gt"]],
            "dt": [{"class": e["class"], "pts": pts(e), "score": round(float(e["score"]), 4)}
                   for e in d["dt"] if e["score"] >= score]}


def first_frame_record(tr) -> dict:
    """A trained run's predictions on its first validation frame (:func:`compact_frame`) and its
    canvas: what :func:`save_first_frames` draws."""
    c = tr.canvas
    return {"pred0": compact_frame(tr.predict(tr.val_frames[:1])[0].to_toolkit()),
            "canvas": {"x_range": list(c.x_range), "y_range": list(c.y_range), "height": c.height, "width": c.width}}


def save_first_frames(runs: list[dict], path: Path, titles: list[str], columns: int | None = None) -> Path:
    """The runs' :func:`first_frame_record` predictions side by side over the ground truth (PNG;
    ``columns`` panels a row, default all in one)."""
    from geomap.data import MapFrame
    from geomap.engine.viz import save_bev
    from geomap.render import Canvas

    frames = [MapFrame.from_toolkit(r["pred0"], 0) for r in runs]
    return save_bev(frames, path, Canvas(**runs[0]["canvas"]), score_threshold=0.3, titles=titles, columns=columns)


def run_one(recipe: str, seed: int, args, av2_frames_list) -> dict:
    """Train one recipe from one seed; its metrics, polyline quality, step time and budget."""
    from geomap.engine.config import load_config
    from geomap.engine.train import evaluate_frames
    from geomap.metrics.quality import polyline_quality

    over = [f"recipe.name={recipe}", f"train.steps={args.steps}", f"train.batch_size={args.batch}",
            f"train.val_every={args.val_every}", f"train.ckpt_every={args.steps}", f"seed={seed}",
            f"data.train_frames={args.train_frames}", f"data.val_frames={args.val_frames}",
            f"train.warmup_steps={max(1, args.steps // 20)}", f"out_dir={args.runs / args.tag / f'{recipe}_seed{seed}'}",
            f"name={recipe}", f"train.lr={args.lr}", f"model.num_queries={args.queries}",
            f"train.decay_frac={args.decay_frac}", *args.set]
    cfg = load_config(args.config, over)
    tr, result, wall = fit_fresh(cfg, quiet=args.quiet)
    val = result["last_val"]
    out = {"recipe": recipe, "seed": seed, "tag": args.tag, "overrides": list(args.set),
           "synthetic": {k: val[k] for k in METRICS}, "quality": {"synthetic": val["quality"]}, "av2": None}
    # a few predicted frames for the BEV picture: the first synthetic val frames, the first AV2 ones
    out["bev_frames"] = [compact_frame(f.to_toolkit()) for f in tr.predict(list(tr.val_frames)[:BEV_FRAMES[0]])]
    if av2_frames_list:
        preds = tr.predict(av2_frames_list)
        out["av2"] = evaluate_frames(preds, ("raster", "chamfer"), canvas=tr.canvas, classes=tr.classes)
        out["quality"]["av2"] = polyline_quality(preds, classes=tr.classes)
        out["bev_frames"] += [compact_frame(f.to_toolkit()) for f in preds[:BEV_FRAMES[1]]]
    train_recs = [r for r in tr.history if r["kind"] == "train"]
    out.update({"step_time_s": result["step_time_s"], "wall_s": wall,
                "budget": {"steps": cfg.train.steps, "batch_size": cfg.train.batch_size,
                           "samples": cfg.train.steps * cfg.train.batch_size, "train_frames": cfg.data.train_frames,
                           "val_frames": cfg.data.val_frames, "queries": cfg.model.num_queries, "lr": cfg.train.lr,
                           "decay_frac": cfg.train.decay_frac, "min_lr_ratio": cfg.train.min_lr_ratio,
                           "config": Path(args.config).name},
                "final_loss": train_recs[-1]["loss"] if train_recs else None,
                "curve": [{"step": r["step"], **{k: r[k]["mean"] for k in METRICS if k in r},
                           "jaggedness": r["quality"]["pred"]["jaggedness"]}
                          for r in tr.history if r["kind"] == "val"],
                "command": args.command, "machine": args.machine})
    return out


def _schedule(budget: dict) -> str:
    """The budget line's words for a cosine that ends before the last step (older runs: none)."""
    frac = budget.get("decay_frac", 1.0)
    if frac >= 1.0:
        return ""
    end = round(frac * budget["steps"])
    return (f", cosine to {budget['min_lr_ratio']:g} x lr at step {end} ({frac:g} of the steps), then held "
            "there")


# -- aggregation ---------------------------------------------------------------------------
def _stats(values: list) -> dict:
    v = [float(x) for x in values if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not v:
        return {"mean": None, "std": None, "seeds": list(values)}
    m = sum(v) / len(v)
    std = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else 0.0
    return {"mean": m, "std": std, "seeds": [float(x) for x in values]}


def _late_change(run: dict, metric: str, fraction: float = 0.2):
    """How much the synthetic validation ``metric`` (class mean) moved over the last ``fraction``
    of the steps: last value minus the first validation at or after ``(1 - fraction) * steps``
    (``None`` without such a pair). A converged budget has a small change."""
    curve = [c for c in run.get("curve", []) if c.get(metric) is not None]
    start = [c for c in curve if c["step"] >= (1.0 - fraction) * run["budget"]["steps"]]
    if len(start) < 2:
        return None
    return curve[-1][metric] - start[0][metric]


def aggregate_runs(runs: list[dict]) -> dict:
    """The per-seed run records of one tag in the results layout (see the module docstring)."""
    recipes, seeds_of = {}, {}
    for rec in sorted(runs, key=lambda r: (r["recipe"], r["seed"])):
        seeds_of.setdefault(rec["recipe"], []).append(rec)
    for recipe, recs in seeds_of.items():
        entry = {"seeds": [r["seed"] for r in recs]}
        for val in VALS:
            if any(r[val] is None for r in recs):
                continue
            entry[val] = {}
            for metric in METRICS:
                s = _stats([r[val][metric]["mean"] for r in recs])
                for c in CLASSES:
                    per = [r[val][metric].get(c) for r in recs]
                    if all(p is not None for p in per):
                        s[c] = sum(per) / len(per)
                entry[val][metric] = s
        for fig in ("jaggedness", "spacing_cv"):
            entry[fig] = {val: {**_stats([r["quality"][val]["pred"][fig] for r in recs]),
                                "gt": recs[0]["quality"][val]["gt"][fig]}
                          for val in VALS if all(val in r["quality"] for r in recs)}
        entry["step_time_s"] = _stats([r["step_time_s"] for r in recs])
        entry["last_20pct_change"] = {m: _stats([_late_change(r, m) for r in recs]) for m in METRICS}
        recipes[recipe] = entry
    first = runs[0]
    out = {"command": first["command"], "machine": first["machine"], "overrides": first["overrides"],
           "units": "AP in points (0-100); per class and mean; std over seeds (n - 1)",
           "budget": first["budget"], "recipes": recipes}
    if {"maptr", "mapvr"} <= set(seeds_of):
        a = {r["seed"]: r for r in seeds_of["maptr"]}
        b = {r["seed"]: r for r in seeds_of["mapvr"]}
        paired = sorted(set(a) & set(b))
        out["difference"] = {"paired_seeds": paired, **{
            val: {m: _stats([b[s][val][m]["mean"] - a[s][val][m]["mean"] for s in paired]) for m in METRICS}
            for val in VALS if paired and all(a[s][val] and b[s][val] for s in paired)}}
    return out


def _pm(s: dict | None) -> str:
    if not s or s.get("mean") is None:
        return "n/a"
    return f"{s['mean']:.1f} ± {s['std']:.1f}" if len(s["seeds"]) > 1 else f"{s['mean']:.1f}"


def _table(agg: dict) -> list[str]:
    lines = ["| recipe | seeds | val set | AP_raster div / ped / bnd / **mean** | AP_Chamfer div / ped / bnd / **mean**"
             " | jaggedness (gt) | step (s) |", "|---|---|---|---|---|---|---|"]
    for r, e in agg["recipes"].items():
        for val in VALS:
            if val not in e:
                continue
            cells = []
            for m in METRICS:
                s = e[val][m]
                cells.append(" / ".join(f"{s[c]:.1f}" for c in CLASSES if c in s) + f" / **{_pm(s)}**")
            j = e["jaggedness"].get(val, {})
            jag = f"{j['mean']:.3f} ({j['gt']:.3f})" if j.get("mean") is not None else "n/a"
            lines.append(f"| {r} | {len(e['seeds'])} | {val} | {cells[0]} | {cells[1]} | {jag} | "
                         f"{e['step_time_s']['mean']:.3f} |")
    late = [f"{r}: AP_raster {_pm(e['last_20pct_change']['ap_raster'])}, AP_Chamfer "
            f"{_pm(e['last_20pct_change']['ap_chamfer'])}" for r, e in agg["recipes"].items()
            if e.get("last_20pct_change", {}).get("ap_chamfer", {}).get("mean") is not None]
    if late:
        lines += ["", "Change of the synthetic validation AP over the last 20 % of the steps (convergence; "
                      "mean ± std over seeds): " + "; ".join(late) + "."]
    if "difference" in agg:
        lines += ["", f"Paired difference mapvr - maptr (seeds {agg['difference']['paired_seeds']}; mean ± std "
                      "over seeds; per-seed values in the JSON):", ""]
        for val in VALS:
            if val in agg["difference"]:
                d = agg["difference"][val]
                lines.append(f"- {val}: AP_raster {_pm(d['ap_raster'])}, AP_Chamfer {_pm(d['ap_chamfer'])} "
                             f"(per seed: {', '.join(f'{x:+.1f}' for x in d['ap_raster']['seeds'])} / "
                             f"{', '.join(f'{x:+.1f}' for x in d['ap_chamfer']['seeds'])})")
    return lines


def _keep_analysis(path: Path, lines: list[str]) -> None:
    """Write ``lines``, keeping a hand-written ``## Analysis`` section of the existing file."""
    old = path.read_text() if path.exists() else ""
    tail = old[old.index("## Analysis"):] if "## Analysis" in old else ""
    path.write_text("\n".join(lines) + ("\n" + tail if tail else "\n"))


def write_aggregates(results_dir: Path, runs_dir: Path) -> list[Path]:
    """Aggregate every tag under ``runs_dir``; write the compare and ablation files."""
    tags = {}
    for p in sorted(runs_dir.glob("*/*_seed*.json")):
        tags.setdefault(p.parent.name, []).append(json.loads(p.read_text()))
    written = []
    if "compare" in tags:
        agg = aggregate_runs(tags["compare"])
        (results_dir / "train_compare.json").write_text(json.dumps(agg, indent=1))
        b = agg["budget"]
        lines = ["# maptr vs mapvr: same model, data, seeds and budget (train_compare.py)", "",
                 f"Command: `{agg['command']}`", "", f"Machine: {agg['machine']}. Shared with other jobs: times "
                 "are noisy.", "", f"Budget per run: {b['steps']} steps x batch {b['batch_size']} = {b['samples']} "
                 f"samples from {b['train_frames']} synthetic frames; tiny model ({b['queries']} queries), lr "
                 f"{b['lr']}{_schedule(b)}; {b['val_frames']} synthetic val frames. AP in points (0-100), mean ± std over "
                 "seeds; jaggedness of predictions scoring >= 0.3 (the ground truth's in brackets).", ""]
        _keep_analysis(results_dir / "train_compare.md", lines + _table(agg) + [""])
        written += [results_dir / "train_compare.json", results_dir / "train_compare.md"]
        bev = draw_compare_bev(tags["compare"], results_dir / "train_compare_bev.png")
        curves = draw_compare_curves(tags["compare"], results_dir / "train_compare_curves.png")
        written += [p for p in (bev, curves) if p]
    ablations = {t: aggregate_runs(r) for t, r in tags.items() if t != "compare"}
    if ablations:
        (results_dir / "train_ablations.json").write_text(json.dumps({"ablations": ablations}, indent=1))
        lines = ["# Ablations at the comparison's scale (train_compare.py --tag ...)", ""]
        for t, agg in ablations.items():
            lines += [f"## {t}", "", f"Overrides: `{' '.join(agg['overrides']) or '(none)'}`; command "
                      f"`{agg['command']}`", ""] + _table(agg) + [""]
        _keep_analysis(results_dir / "train_ablations.md", lines)
        written += [results_dir / "train_ablations.json", results_dir / "train_ablations.md"]
        # every ablation's seed-0 curve beside the comparison's seed 0 of each recipe
        seed0 = [r for t, rs in tags.items() for r in rs if r["seed"] == 0]
        curves = draw_compare_curves(seed0, results_dir / "train_ablations_curves.png",
                                     group=lambda r: f"{r['recipe']} {r['tag']}")
        written += [curves] if curves else []
    return written


def draw_compare_curves(runs: list[dict], path: Path, group=None) -> Path | None:
    """The synthetic validation curves (AP_raster, AP_Chamfer, jaggedness against the step) of
    every run, one colour per recipe (or per ``group(run)``, a label), one line per seed.
    Returns the PNG path (``None`` without curves)."""
    runs = [r for r in runs if r.get("curve")]
    if not runs:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geomap._io import save_figure

    colours = {"maptr": "tab:blue", "mapvr": "tab:red"}
    if group is not None:  # one colour per group label, a line per run
        labels = sorted({group(r) for r in runs})
        colours = {g: plt.get_cmap("tab20")(i % 20) for i, g in enumerate(labels)}
    name = group or (lambda r: r["recipe"])
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8) if group is None else (15, 5))
    for ax, (key, label) in zip(axes, (("ap_raster", "AP_raster"), ("ap_chamfer", "AP_Chamfer"),
                                       ("jaggedness", "jaggedness (score >= 0.3)"))):
        for r in sorted(runs, key=lambda r: (name(r), r["seed"])):
            pts = [(c["step"], c[key]) for c in r["curve"] if c.get(key) is not None]
            ax.plot(*zip(*pts), color=colours.get(name(r), "k"), alpha=0.8, lw=1.2,
                    label=f"{name(r)} seed {r['seed']}")
        ax.set_xlabel("step")
        ax.set_title(f"{label}, synthetic val", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    out = save_figure(fig, path, dpi=110)
    plt.close(fig)
    return out


def draw_compare_bev(runs: list[dict], path: Path, recipes=("maptr", "mapvr")) -> Path | None:
    """Both recipes' predictions (score >= 0.3, thin) over the ground truth (wide, pale) on the
    kept frames of the lowest seed that has every recipe: one row per recipe, one column per frame.
    Returns the PNG path, or ``None`` when no seed has every recipe's frames."""
    by = {(r["recipe"], r["seed"]): r for r in runs if r.get("bev_frames")}
    seeds = sorted(s for s in {k[1] for k in by} if all((rc, s) in by for rc in recipes))
    if not seeds:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geomap._io import save_figure
    from geomap.data.elements import MapFrame
    from geomap.engine.viz import draw_bev
    from geomap.render import Canvas

    seed = seeds[0]
    n = min(len(by[(rc, seed)]["bev_frames"]) for rc in recipes)
    fig, axes = plt.subplots(len(recipes), n, figsize=(2.6 * n, 5.2 * len(recipes)), squeeze=False)
    for i, rc in enumerate(recipes):
        for j, d in enumerate(by[(rc, seed)]["bev_frames"][:n]):
            where = f"synthetic {j}" if j < BEV_FRAMES[0] else f"AV2 {j - BEV_FRAMES[0]}"
            draw_bev(MapFrame.from_toolkit(d, j), Canvas(), ax=axes[i, j], title=f"{rc}, seed {seed}: {where}")
    fig.tight_layout()
    out = save_figure(fig, path, dpi=110)
    plt.close(fig)
    return out


# -- driver --------------------------------------------------------------------------------
def _child_argv(args, recipe: str, seed: int) -> list[str]:
    argv = [sys.executable, __file__, "--recipes", recipe, "--seeds", str(seed), "--jobs", "1", "--tag", args.tag,
            "--steps", str(args.steps), "--batch", str(args.batch), "--lr", str(args.lr), "--queries",
            str(args.queries), "--decay-frac", str(args.decay_frac), "--train-frames", str(args.train_frames), "--val-frames", str(args.val_frames),
            "--av2-frames", str(args.av2_frames), "--val-every", str(args.val_every), "--threads",
            str(args.threads), "--runs", str(args.runs), "--out", str(args.out), "--config", str(args.config), "--quiet"]
    for s in args.set:
        argv += ["--set", s]
    return argv


def run_children(argvs: list[list[str]], jobs: int, threads: int) -> int:
    """Run the child command lines, ``jobs`` at a time, each with ``threads`` OpenMP threads.

    Returns:
        The largest exit code (0 when every child succeeded).
    """
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    with ThreadPoolExecutor(jobs) as pool:
        return max(pool.map(lambda argv: subprocess.call(argv, env=env), argvs))


def run_named(names, jobs: int, child_argv, run, folder: Path, seed: int) -> int:
    """Run a study's named entries: in child processes (``child_argv(name)``, ``jobs`` at a time,
    one thread each) when ``jobs`` > 1 and there are several, else here one after another, each
    result ``run(name)`` written to ``folder/<name>_seed<seed>.json`` as it ends (so that it
    survives the next one's failure). Returns the largest exit code (0 when all succeeded)."""
    if jobs > 1 and len(names) > 1:
        return run_children([child_argv(n) for n in names], jobs, 1)
    for name in names:
        r = run(name)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{name}_seed{seed}.json").write_text(json.dumps(r))
    return 0


def load_same_budget(folder: Path, keys: tuple[str, ...]) -> list[dict]:
    """Every per-run JSON file of ``folder`` (sorted by name), checked to share one budget.

    Raises:
        ValueError: when the runs' ``budget`` entries differ on ``keys``: a table of runs
            trained differently would compare nothing.
    """
    runs = [json.loads(p.read_text()) for p in sorted(Path(folder).glob("*_seed*.json"))]
    budgets = {json.dumps({k: r["budget"].get(k) for k in keys}, sort_keys=True) for r in runs}
    if len(budgets) > 1:
        raise ValueError(f"{Path(folder).name}: the runs' budgets differ ({sorted(budgets)}); move the old "
                         "files away or rerun them with one budget")
    return runs


def add_run_arguments(ap, *, steps: int, batch: int, train_frames: int, val_frames: int, runs: str,
                      quick: str, val_every: int = 100, queries: int = 30) -> None:
    """The options every training study shares (budget, data, threads, output folders)."""
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--batch", type=int, default=batch)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--queries", type=int, default=queries,
                    help="instance queries (synthetic frames hold about 5-20 elements; 50 in MapTR)")
    ap.add_argument("--train-frames", type=int, default=train_frames)
    ap.add_argument("--val-frames", type=int, default=val_frames)
    ap.add_argument("--val-every", type=int, default=val_every)
    ap.add_argument("--recipes", nargs="+", default=["maptr", "mapvr"], choices=["maptr", "mapvr"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help=quick)
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--runs", type=Path, default=ROOT / "runs" / runs)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")


def _parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(ap, steps=5000, batch=4, train_frames=2048, val_frames=64, runs="train_compare",
                      quick="a smoke run: 12 steps, 8 val frames", val_every=250, queries=50)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "baseline_cpu.yaml",
                    help="the runs' config (model, data, schedule); the options here override it")
    ap.add_argument("--av2-frames", type=int, default=48)
    ap.add_argument("--decay-frac", type=float, default=0.8,
                    help="the cosine ends at this fraction of the steps and holds its floor after (train.decay_frac;"
                         " 0.8: the last 20 %% of the curve shows whether the schedule has run its course)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="config override for every run (an ablation; use with --tag)")
    ap.add_argument("--tag", default="compare", help="'compare' (the study) or an ablation's name")
    ap.add_argument("--jobs", type=int, default=1, help="runs at once (separate processes, one thread each)")
    ap.add_argument("--aggregate", action="store_true", help="only aggregate the per-seed files")
    args = ap.parse_args(argv)
    if args.quick:
        args.steps, args.val_frames, args.av2_frames, args.val_every, args.train_frames = 12, 8, 8, 6, 64
    if args.tag != "compare" and not args.set:
        ap.error("--tag other than 'compare' names an ablation: give its --set overrides")
    args.command = "python benchmarks/train_compare.py " + " ".join(argv if argv is not None else sys.argv[1:])
    return args


def main(argv=None) -> int:
    args = _parse(argv)
    per_run = args.out / "train_runs"
    if args.aggregate:
        for p in write_aggregates(args.out, per_run):
            print(f"written {p}")
        return 0
    jobs = [(r, s) for s in args.seeds for r in args.recipes]
    if args.jobs > 1 and len(jobs) > 1:
        code = run_children([_child_argv(args, *j) for j in jobs], args.jobs, args.threads)
        write_aggregates(args.out, per_run)
        return code
    import torch

    torch.set_num_threads(args.threads)
    args.machine = (f"{platform.machine()}, {os.cpu_count()} CPU cores visible, torch {torch.__version__}, "
                    f"CPU, {args.threads} thread(s)")
    av2_list = None
    if args.av2_frames > 0 and AV2_LOG.exists():
        from geomap.data import av2_frames
        from geomap.render import Canvas

        # the logged drive at 2 Hz plus --av2-frames virtual poses along the map's lanes
        av2_list = list(av2_frames(AV2_LOG, virtual=args.av2_frames, seed=0, canvas=Canvas()))
    elif args.av2_frames > 0:
        print(f"Argoverse 2 log not found at {AV2_LOG}: the real-geometry evaluation is skipped", file=sys.stderr)
    for recipe, seed in jobs:
        res = run_one(recipe, seed, args, av2_list)
        path = per_run / args.tag / f"{recipe}_seed{seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(res, indent=1))  # each run survives an interruption of the next
        print(json.dumps({k: res[k] for k in ("recipe", "seed", "synthetic", "av2", "step_time_s", "wall_s")}, indent=1))
    for p in write_aggregates(args.out, per_run):
        print(f"written {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
