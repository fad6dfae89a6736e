"""MapTRv2's training aids as ablations of the painted-raster baseline (train_compare.py's budget).

Each named aid is a set of config overrides on ``configs/baseline_cpu.yaml`` at the comparison's
budget (5,000 steps x 4, 50 queries, the cosine ending at 80 % of the steps, 64 synthetic val
frames, 48 AV2 frames), trained by :func:`train_compare.run_one` (same data, seeds and scoring):

- ``baseline``: no aid (the tiny model's decoupled self-attention, no one-to-many group); its
  runs are read from ``train_runs/compare`` (the comparison's own runs) when the budgets agree;
- ``one2many``: MapTRv2's one-to-many group, ``k`` = 2 repeats, 100 extra queries, weight 1;
- ``full_attn``: MapTR's full self-attention over all ``Q N`` point queries instead of the
  decoupled one (what the decoupled attention buys and saves);
- any other name given with ``--aid NAME=KEY=VALUE[,KEY=VALUE...]``.

Every (aid, recipe, seed) run writes ``benchmarks/results/aids_runs/<aid>/<recipe>_seed<k>.json``
as it ends; ``--aggregate`` (also done after the runs) writes ``benchmarks/results/train_aids.{md,json}``
with the layout ``aids.<name>.synthetic.<metric>.{mean, std, seeds, <class>...}`` (``<name>`` is
the aid, ``<aid>_<recipe>`` for a recipe other than maptr), ``aids.<name>.step_time_s``,
``aids.<name>.wall_s``, ``aids.<name>.budget``; ``train_aids_curves.png`` and
``train_aids_bev.png``. A run stopped before its end (``--partial``) is read from its training
log (``<runs>/<aid>/<recipe>_seed<k>/log.jsonl``): its curve only, marked partial.
``--step-cost N`` times N training steps of every aid (and of the combinations that were not
trained) in one process, one after the other, into ``aids_runs/step_cost.json``.

    python benchmarks/train_aids.py --aids one2many full_attn --jobs 2 --quiet
    python benchmarks/train_aids.py --aggregate [--partial]
    python benchmarks/train_aids.py --step-cost 40
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # this checkout's geomap, not another one installed in the environment
    sys.path.insert(0, str(ROOT))
if __package__:
    from .train_compare import (AV2_LOG, CLASSES, METRICS, _keep_analysis, _stats, add_run_arguments,
                                aggregate_runs, draw_compare_curves, run_children, run_one)
else:
    from train_compare import (AV2_LOG, CLASSES, METRICS, _keep_analysis, _stats, add_run_arguments,
                               aggregate_runs, draw_compare_curves, run_children, run_one)

O2M = ["model.one2many.enabled=true", "model.one2many.k=2", "model.one2many.queries=100"]
AIDS = {
    "baseline": [],
    "one2many": O2M,
    "full_attn": ["model.self_attn=full"],
    # the cheaper group: k = 2 over 50 extra queries (as many as the one-to-one group)
    "one2many_q50": ["model.one2many.enabled=true", "model.one2many.k=2", "model.one2many.queries=50"],
}
#: timed only (``--step-cost``): the costs of the options that were not trained
COST_ONLY = {
    "one2many_k3_q150": ["model.one2many.enabled=true", "model.one2many.k=3", "model.one2many.queries=150"],
    "one2many_k6_q300 (MapTRv2's)": ["model.one2many.enabled=true", "model.one2many.k=6",
                                      "model.one2many.queries=300"],
    "one2many + full_attn": O2M + ["model.self_attn=full"],
    "mapvr": ["recipe.name=mapvr"],
    "mapvr + one2many": ["recipe.name=mapvr"] + O2M,
    "mapvr + one2many, rendered": ["recipe.name=mapvr"] + O2M + ["model.one2many.render=true"],
}
BUDGET_KEYS = ("steps", "batch_size", "train_frames", "val_frames", "queries", "lr", "decay_frac", "config")


def _parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_run_arguments(ap, steps=5000, batch=4, train_frames=2048, val_frames=64, runs="train_aids",
                      quick="a smoke run: 12 steps, 8 val frames", val_every=250, queries=50)
    ap.add_argument("--config", type=Path, default=ROOT / "configs" / "baseline_cpu.yaml")
    ap.add_argument("--av2-frames", type=int, default=48)
    ap.add_argument("--decay-frac", type=float, default=0.8)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--aids", nargs="+", default=["one2many", "full_attn"], help="names of AIDS (or of --aid)")
    ap.add_argument("--aid", action="append", default=[], metavar="NAME=KEY=VALUE[,KEY=VALUE]",
                    help="an extra named aid: its overrides, comma separated")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override for every run")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--aggregate", action="store_true")
    ap.add_argument("--partial", action="store_true", help="aggregate unfinished runs from their logs")
    ap.add_argument("--step-cost", type=int, default=0, metavar="STEPS")
    ap.add_argument("--cost-variants", nargs="+", metavar="NAME",
                    help="with --step-cost: time only these aids / cost-only variants (default: all)")
    args = ap.parse_args(argv)
    args.recipes = [r for r in args.recipes] if argv and "--recipes" in argv else ["maptr"]
    for spec in args.aid:
        name, _, over = spec.partition("=")
        AIDS[name] = [o for o in over.split(",") if o]
    unknown = [a for a in args.aids if a not in AIDS]
    if unknown:
        ap.error(f"--aids: unknown {unknown}; known: {sorted(AIDS)}")
    if args.quick:
        args.steps, args.val_frames, args.av2_frames, args.val_every, args.train_frames = 12, 8, 8, 6, 64
    args.command = "python benchmarks/train_aids.py " + " ".join(argv if argv is not None else sys.argv[1:])
    return args


def _child_argv(args, aid: str, recipe: str, seed: int) -> list[str]:
    argv = [sys.executable, __file__, "--aids", aid, "--recipes", recipe, "--seeds", str(seed), "--jobs", "1",
            "--steps", str(args.steps), "--batch", str(args.batch), "--lr", str(args.lr), "--queries",
            str(args.queries), "--decay-frac", str(args.decay_frac), "--train-frames", str(args.train_frames),
            "--val-frames", str(args.val_frames), "--av2-frames", str(args.av2_frames), "--val-every",
            str(args.val_every), "--threads", str(args.threads), "--runs", str(args.runs), "--out", str(args.out),
            "--config", str(args.config), "--quiet"]
    argv += [a for spec in args.aid for a in ("--aid", spec)]
    return argv + [a for s in args.set for a in ("--set", s)]


def train_aid(aid: str, recipe: str, seed: int, args, av2_list) -> Path:
    """Train one aid (its overrides plus ``--set``) with :func:`train_compare.run_one`; its file."""
    ns = argparse.Namespace(**vars(args))
    ns.tag, ns.set = aid, AIDS[aid] + list(args.set)
    res = run_one(recipe, seed, ns, av2_list)
    res["aid"] = aid
    path = args.out / "aids_runs" / aid / f"{recipe}_seed{seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1))
    return path


def partial_record(log: Path, aid: str, recipe: str, seed: int) -> dict | None:
    """The validation curve of an unfinished run from its ``log.jsonl`` (``None`` without one)."""
    if not log.exists():
        return None
    recs = [json.loads(x) for x in log.read_text().splitlines() if x.strip()]
    val = [r for r in recs if r.get("kind") == "val"]
    train = [r for r in recs if r.get("kind") == "train"]
    if not val:
        return None
    return {"aid": aid, "recipe": recipe, "seed": seed, "tag": aid, "partial": True, "overrides": AIDS.get(aid, []),
            "step_time_s": statistics.median(r["step_time_s"] for r in train), "last_step": train[-1]["step"],
            "curve": [{"step": r["step"], **{k: r[k]["mean"] for k in METRICS if k in r},
                       "jaggedness": r["quality"]["pred"]["jaggedness"]} for r in val]}


def _name(aid: str, recipe: str) -> str:
    return aid if recipe == "maptr" else f"{aid}_{recipe}"


def load_runs(out: Path, runs: Path, partial: bool) -> tuple[list[dict], list[dict]]:
    """Finished runs (every aid's files; the baseline from ``train_runs/compare`` where its own
    folder lacks a recipe and seed another aid has, when the budgets agree) and, with ``partial``,
    the unfinished runs' curves from their logs."""
    done = []
    for p in sorted((out / "aids_runs").glob("*/*_seed*.json")):
        rec = json.loads(p.read_text())
        rec.setdefault("aid", p.parent.name)
        done.append(rec)
    part = []
    if partial:
        have = {(r["aid"], r["recipe"], r["seed"]) for r in done}
        for log in sorted(Path(runs).glob("*/*_seed*/log.jsonl")):
            aid, (recipe, _, seed) = log.parent.parent.name, log.parent.name.rpartition("_seed")
            if aid in AIDS and (aid, recipe, int(seed)) not in have:
                rec = partial_record(log, aid, recipe, int(seed))
                part += [rec] if rec else []
    key = lambda r: json.dumps({k: r["budget"].get(k) for k in BUDGET_KEYS}, sort_keys=True)  # noqa: E731
    budgets = {key(r) for r in done}
    have = {(r["aid"], r["recipe"], r["seed"]) for r in done}
    for recipe, seed in sorted({(r["recipe"], r["seed"]) for r in done + part}):
        src = out / "train_runs" / "compare" / f"{recipe}_seed{seed}.json"
        if ("baseline", recipe, seed) in have or not src.exists():
            continue
        rec = json.loads(src.read_text())
        if not budgets or key(rec) in budgets:
            done.append({**rec, "aid": "baseline", "tag": "baseline", "source": "train_runs/compare"})
    if len({key(r) for r in done}) > 1:
        raise ValueError("aids_runs: the runs' budgets differ; move the old files away or rerun them with one budget")
    return done, part


def aggregate(done: list[dict], part: list[dict]) -> dict:
    """The results layout (module docstring) of the finished and partial runs."""
    groups = {}
    for r in done:
        groups.setdefault(_name(r["aid"], r["recipe"]), []).append(r)
    order = list(AIDS)
    aids = {}
    for name, recs in sorted(groups.items(), key=lambda kv: (order.index(kv[1][0]["aid"]) if kv[1][0]["aid"] in order
                                                             else len(order), kv[0])):
        entry = aggregate_runs(recs)["recipes"][recs[0]["recipe"]]
        entry.update({"aid": recs[0]["aid"], "recipe": recs[0]["recipe"], "overrides": AIDS.get(recs[0]["aid"], recs[0]["overrides"]),
                      "wall_s": _stats([r["wall_s"] for r in recs]), "budget": recs[0]["budget"],
                      "source": recs[0].get("source", "aids_runs"),
                      "curve": {str(r["seed"]): r["curve"] for r in recs}})
        aids[name] = entry
    partial = {_name(r["aid"], r["recipe"]) + f"_seed{r['seed']}": r for r in part}
    first = done[0] if done else {}
    return {"command": first.get("command"), "machine": first.get("machine"),
            "units": "AP in points (0-100); per class and mean; std over seeds (n - 1)",
            "budget": first.get("budget"), "aids": aids, "partial": partial}


def _at(curve: list[dict], step: int, key: str = "ap_chamfer") -> str:
    v = [c[key] for c in curve if c["step"] == step and c.get(key) is not None]
    return f"{v[0]:.1f}" if v else "-"


def _table(agg: dict) -> list[str]:
    pm = lambda s: (f"{s['mean']:.1f} ± {s['std']:.1f}" if len(s["seeds"]) > 1 else f"{s['mean']:.1f}")  # noqa: E731
    lines = ["| aid | overrides | seeds | AP_raster div / ped / bnd / **mean** | AP_Chamfer div / ped / bnd / **mean** | "
             "AP_Chamfer at 1,000 / 2,500 / 4,000 | jaggedness (gt) | step (s) | wall (min) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, e in agg["aids"].items():
        s = e["synthetic"]
        cells = [" / ".join(f"{s[m][c]:.1f}" for c in CLASSES) + f" / **{pm(s[m])}**" for m in METRICS]
        c0 = e["curve"][sorted(e["curve"])[0]]
        j = e["jaggedness"]["synthetic"]
        jag = f"{j['mean']:.3f} ({j['gt']:.3f})" if j.get("mean") is not None else "n/a"
        lines.append(f"| {name} | `{' '.join(e['overrides']) or '(none)'}` | {len(e['seeds'])} | {cells[0]} | {cells[1]} | "
                     f"{_at(c0, 1000)} / {_at(c0, 2500)} / {_at(c0, 4000)} | {jag} | "
                     f"{e['step_time_s']['mean']:.3f} | {e['wall_s']['mean'] / 60:.1f} |")
    for name, r in agg["partial"].items():
        last = r["curve"][-1]
        lines.append(f"| {name} (**partial**, stopped at step {r['last_step']}) | `{' '.join(r['overrides'])}` | 1 | "
                     f"last val (step {last['step']}): mean {last.get('ap_raster', float('nan')):.1f} | "
                     f"mean {last.get('ap_chamfer', float('nan')):.1f} | {_at(r['curve'], 1000)} / "
                     f"{_at(r['curve'], 2500)} / {_at(r['curve'], 4000)} | {last['jaggedness'] or float('nan'):.3f} | "
                     f"{r['step_time_s']:.3f} | - |")
    return lines


def _curve_table(agg: dict, every: int = 250) -> list[str]:
    """AP_Chamfer / AP_raster of the synthetic validation at equal steps, every run (seed 0 or the
    partial run): the comparison a partial run allows (the schedule follows the full step count)."""
    rows = [(name, e["curve"][sorted(e["curve"])[0]]) for name, e in agg["aids"].items()]
    rows += [(f"{name} (partial)", r["curve"]) for name, r in agg["partial"].items()]
    if not rows:
        return []
    last = max(c["step"] for _, curve in rows for c in curve)
    dense = max([r["curve"][-1]["step"] for r in agg["partial"].values()], default=0)  # every val of a partial run
    steps = sorted(set(range(every, dense + 1, every)) | set(range(4 * every, last + 1, 4 * every)))
    lines = ["", "Synthetic validation at equal steps, AP_Chamfer / AP_raster (mean over classes):", "",
             "| run | " + " | ".join(f"{s:,}" for s in steps) + " |", "|---|" + "---|" * len(steps)]
    for name, curve in rows:
        cells = [f"{_at(curve, s)} / {_at(curve, s, 'ap_raster')}" if _at(curve, s) != "-" else "-" for s in steps]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def _cost_lines(out: Path) -> list[str]:
    p = out / "aids_runs" / "step_cost.json"
    if not p.exists():
        return []
    cost = json.loads(p.read_text())
    base = cost["variants"]["baseline"]
    lines = ["", f"Step cost (`{cost['command']}`: {cost['steps']} training steps of each variant in one process, "
             "interleaved (one step of each in turn), medians after the first 5 steps, from initial weights; CPU = the "
             f"process's CPU time per step, less sensitive than the wall time to the other jobs; {cost['machine']}):",
             "", "| variant | overrides | median step wall (s) | median step CPU (s) | CPU x baseline |",
             "|---|---|---|---|---|"]
    for name, v in cost["variants"].items():
        lines.append(f"| {name} | `{' '.join(v['overrides']) or '(none)'}` | {v['median_step_s']:.3f} | "
                     f"{v['median_cpu_s']:.3f} | {v['median_cpu_s'] / base['median_cpu_s']:.2f} |")
    return lines


def draw_bev(done: list[dict], path: Path) -> Path | None:
    """Seed 0's kept frames (3 synthetic, 2 AV2) of every finished maptr aid: a row per aid."""
    runs = [r for r in done if r["seed"] == min(x["seed"] for x in done) and r.get("bev_frames")]
    if not runs:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from geomap._io import save_figure
    from geomap.data.elements import MapFrame
    from geomap.engine.viz import draw_bev as draw
    from geomap.render import Canvas

    n = min(len(r["bev_frames"]) for r in runs)
    fig, axes = plt.subplots(len(runs), n, figsize=(2.6 * n, 5.2 * len(runs)), squeeze=False)
    for i, r in enumerate(runs):
        for j, d in enumerate(r["bev_frames"][:n]):
            where = f"synthetic {j}" if j < 3 else f"AV2 {j - 3}"
            draw(MapFrame.from_toolkit(d, j), Canvas(), ax=axes[i, j], title=f"{_name(r['aid'], r['recipe'])}: {where}")
    fig.tight_layout()
    out = save_figure(fig, path, dpi=100)
    plt.close(fig)
    return out


def write_outputs(out: Path, runs: Path, partial: bool) -> list[Path]:
    """``train_aids.{json,md}``, ``train_aids_curves.png``, ``train_aids_bev.png``."""
    done, part = load_runs(out, runs, partial)
    if not done:
        raise ValueError(f"{out / 'aids_runs'}: no finished run to aggregate")
    agg = aggregate(done, part)
    (out / "train_aids.json").write_text(json.dumps(agg, indent=1))
    b = agg["budget"]
    lines = ["# MapTRv2's training aids on the painted-raster baseline (train_aids.py)", "",
             f"Command of the first run: `{agg['command']}`", "", f"Machine: {agg['machine']}. Shared with other jobs: "
             "times are noisy.", "", f"Budget per run: {b['steps']} steps x batch {b['batch_size']} from "
             f"{b['train_frames']} synthetic frames; tiny model ({b['queries']} one-to-one queries), lr {b['lr']}, cosine "
             f"to {b['min_lr_ratio']:g} x lr at {b['decay_frac']:g} of the steps, then held; {b['val_frames']} synthetic "
             "val frames; `configs/baseline_cpu.yaml`. AP in points (0-100); jaggedness of predictions scoring >= 0.3 "
             "(the ground truth's in brackets); step = median training step; wall = the whole run with its "
             "validations.", ""]
    lines += _table(agg) + _curve_table(agg) + _cost_lines(out) + [""]
    _keep_analysis(out / "train_aids.md", lines)
    written = [out / "train_aids.json", out / "train_aids.md"]
    curves = draw_compare_curves(done + part, out / "train_aids_curves.png",
                                 group=lambda r: _name(r["aid"], r["recipe"]) + (" (partial)" if r.get("partial") else ""))
    bev = draw_bev(done, out / "train_aids_bev.png")
    return written + [p for p in (curves, bev) if p]


def step_cost(args) -> Path:
    """``args.step_cost`` training steps of every aid and cost-only variant, interleaved (one step of
    each in turn, so that every variant sees the same load of a shared machine), one process, one
    thread; per variant the median wall time and the median CPU time of the process per step."""
    import time

    import torch

    from geomap.engine.config import load_config
    from geomap.engine.stream import StepBatchSampler, collate_train
    from geomap.engine.train import Trainer

    torch.set_num_threads(args.threads)
    variants = {**AIDS, **COST_ONLY}
    if args.cost_variants:
        unknown = [n for n in args.cost_variants if n not in variants]
        if unknown:
            raise SystemExit(f"--cost-variants: unknown {unknown}; known: {sorted(variants)}")
        variants = {n: variants[n] for n in args.cost_variants}
    trainers, loaders = {}, {}
    for name, over in variants.items():
        cfg = load_config(args.config, ["recipe.name=maptr", f"model.num_queries={args.queries}",
                                        f"train.batch_size={args.batch}", "data.train_frames=64", "data.val_frames=2",
                                        f"out_dir={args.runs / 'step_cost' / name.split(' ')[0]}", *over, *args.set])
        tr = trainers[name] = Trainer(cfg, progress=False)
        sampler = StepBatchSampler(len(tr.train_set), cfg.train.batch_size, args.step_cost, seed=cfg.seed)
        loaders[name] = iter(torch.utils.data.DataLoader(tr.train_set, batch_sampler=sampler,
                                                         collate_fn=collate_train))
    wall, cpu = {n: [] for n in variants}, {n: [] for n in variants}
    for _ in range(args.step_cost):
        for name, tr in trainers.items():
            inputs, targets = next(loaders[name])
            c0 = time.process_time()
            wall[name].append(tr.train_step(inputs, targets)["step_time_s"])
            cpu[name].append(time.process_time() - c0)
    res = {n: {"overrides": variants[n], "median_step_s": statistics.median(wall[n][5:]),
               "median_cpu_s": statistics.median(cpu[n][5:]), "steps": len(wall[n][5:])} for n in variants}
    path = args.out / "aids_runs" / ("step_cost.json" if not args.cost_variants else
                                     f"step_cost_{'_'.join(n.split(' ')[0] for n in variants)}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"command": args.command, "machine": args.machine, "steps": args.step_cost,
                                "variants": res}, indent=1))
    return path


def main(argv=None) -> int:
    args = _parse(argv)
    import torch

    args.machine = (f"{platform.machine()}, {os.cpu_count()} CPU cores visible, torch {torch.__version__}, CPU, "
                    f"{args.threads} thread(s)")
    if args.step_cost:
        print(f"written {step_cost(args)}")
        return 0
    code = 0
    if not args.aggregate:
        jobs = [(a, r, s) for s in args.seeds for a in args.aids for r in args.recipes]
        if args.jobs > 1 and len(jobs) > 1:
            code = run_children([_child_argv(args, *j) for j in jobs], args.jobs, args.threads)
        else:
            torch.set_num_threads(args.threads)
            av2_list = None
            if args.av2_frames > 0 and AV2_LOG.exists():
                from geomap.data import av2_frames
                from geomap.render import Canvas

                av2_list = list(av2_frames(AV2_LOG, virtual=args.av2_frames, seed=0, canvas=Canvas()))
            for aid, recipe, seed in jobs:
                print(f"written {train_aid(aid, recipe, seed, args, av2_list)}", flush=True)
    for p in write_outputs(args.out, args.runs, args.partial):
        print(f"written {p}")
    return code


if __name__ == "__main__":
    sys.exit(main())
