"""What it takes for the camera model to learn: aids on the camera ladder's GKT rung, one at a time.

Each variant is a set of config overrides on the ladder's ``gkt_rich`` rung (the tiny GKT model of
``configs/camera_cpu.yaml`` on the non-flat world with ``Appearance.rich()``, mapvr recipe, the
ladder's frames, samples, steps and validation; :func:`camera_ladder.run_rung` trains it):

- ``none``: the rung as the ladder trains it (its file is read from the ladder's runs when the
  budgets agree);
- ``bev_seg``: MapTRv2's auxiliary BEV segmentation (``model.aux_seg``, ``recipe.seg_weight=1``);
- ``pv_depth``: perspective-view segmentation and depth supervision of the image features
  (``model.aux_pv``, ``model.aux_depth``, MapTRv2's weights 2 and 3);
- ``dense``: the three dense aids together;
- ``dense_warmup``: ``dense`` with the first 500 steps on the dense terms only
  (``train.dense_warmup_steps``: the image path learns before the map head can fit the prior);
- ``pretrained``: ``dense`` from a backbone and neck that ``geomap pretrain`` trained on the same
  rendered views first (``--pretrain-steps``; its time is added to the run's wall time);
- ``stride4``: the image features at stride 4 instead of 16 (``model.backbone.neck_stride=4``);
- any other name given with ``--aid NAME=KEY=VALUE[,KEY=VALUE...]``.

    python benchmarks/camera_aids.py --aids dense dense_warmup --jobs 2 --quiet
    python benchmarks/camera_aids.py --aggregate

Writes ``camera_aids.{md,json}`` (``variants.<name>.{ap_raster,ap_chamfer}.{mean,<class>}``,
``.probe``, ``.wall_s``, ``.budget``), ``camera_aids_curves.png`` and ``camera_aids_bev.png``.
"""
from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))  # this checkout's geomap
import camera_ladder  # noqa: E402
from train_compare import _keep_analysis, load_same_budget, run_named, save_first_frames  # noqa: E402

BEV_SEG = ["model.aux_seg=true", "recipe.seg_weight=1.0"]
PV_DEPTH = ["model.aux_pv=true", "model.aux_depth=true", "recipe.pv_seg_weight=2.0", "recipe.depth_weight=3.0"]
AIDS = {
    "none": [],
    "bev_seg": BEV_SEG,
    "pv_depth": PV_DEPTH,
    "dense": BEV_SEG + PV_DEPTH,
    "dense_warmup": BEV_SEG + PV_DEPTH + ["train.dense_warmup_steps=500"],
    "pretrained": BEV_SEG + PV_DEPTH,  # + the pretrained backbone (run_variant)
    "stride4": ["model.backbone.neck_stride=4"],
}
RUNG = "gkt_rich"


def pretrain(args) -> tuple[Path, float]:
    """``geomap pretrain`` on the rung's rendered views (once); the weights' path and its wall time."""
    out = Path(args.runs) / f"pretrain_{args.pretrain_steps}"
    weights = out / "backbone.pt"
    record = out / "pretrain_wall_s.json"
    if weights.exists() and record.exists():
        return weights, json.loads(record.read_text())["wall_s"]
    folder = camera_ladder.rendered_folder(args, RUNG)
    world_sets = [a for s in camera_ladder.WORLDS["rich"] for a in ("--set", s)]
    cmd = [sys.executable, "-m", "geomap", "pretrain", "--config", str(ROOT / "configs" / "camera_cpu.yaml"),
           "--steps", str(args.pretrain_steps), "--out", str(out), *world_sets, "--set", f"data.rendered={folder}",
           "--set", f"data.train_frames={args.train_frames}", "--set", f"seed={args.seed}",
           *[a for s in PV_DEPTH for a in ("--set", s)]] + (["--quiet"] if args.quiet else [])
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    record.write_text(json.dumps({"wall_s": wall, "command": " ".join(cmd[1:])}))
    return weights, wall


def run_variant(name: str, args) -> dict:
    """Train the rung with one variant's overrides; the ladder's record plus the variant's name."""
    a = copy.copy(args)
    a.runs = str(Path(args.runs) / name)
    a.set = list(args.set) + AIDS[name]
    extra_wall = 0.0
    if name == "pretrained":
        weights, extra_wall = pretrain(args)
        a.set.append(f"model.backbone.weights={weights}")
        if (weights.parent / "neck.pt").exists():  # the pretrained neck too
            a.set.append(f"model.backbone.neck_weights={weights.parent / 'neck.pt'}")
    r = camera_ladder.run_rung(RUNG, a)
    r.update(variant=name, overrides=AIDS[name], wall_s=r["wall_s"] + extra_wall, pretrain_wall_s=extra_wall)
    r["budget"]["set"] = list(args.set)
    return r


def _load(args, folder: Path) -> list[dict]:
    runs = {r["variant"]: r for r in load_same_budget(folder, camera_ladder.BUDGET_KEYS)} if folder.exists() else {}
    ladder = Path(args.out) / ("camera_ladder_quick_runs" if args.quick else "camera_ladder_runs") / f"{RUNG}_seed{args.seed}.json"
    if "none" not in runs and ladder.exists():  # the ladder's own rung is the 'none' variant
        r = json.loads(ladder.read_text())
        if all(r["budget"].get(k) == next(iter(runs.values()), r)["budget"].get(k) for k in camera_ladder.BUDGET_KEYS):
            camera_ladder.fill_probe_from_logs([r], Path(args.ladder_runs))
            runs["none"] = {**r, "variant": "none", "overrides": [], "pretrain_wall_s": 0.0}
    return [runs[n] for n in AIDS if n in runs]


def write_outputs(runs: list[dict], out: Path, stem: str = "camera_aids") -> list[Path]:
    """The variants' table (markdown, JSON), curves (the ladder's four panels) and BEV picture."""
    if not runs:
        raise ValueError("runs: expected at least one finished variant, got none")
    b = runs[0]["budget"]
    results = {r["variant"]: r for r in runs}
    out.mkdir(parents=True, exist_ok=True)
    keys = ("overrides", "ap_raster", "ap_chamfer", "jaggedness", "median_step_s", "wall_s", "pretrain_wall_s",
            "probe", "val")
    (out / f"{stem}.json").write_text(json.dumps({"command": runs[0]["command"], "machine": runs[0]["machine"],
                                                  "rung": RUNG, "budget": b,
                                                  "variants": {n: {k: r.get(k) for k in keys}
                                                               for n, r in results.items()}}, indent=1))
    curves = camera_ladder.plot({n: {**r, "world": "-"} for n, r in results.items()}, out / f"{stem}_curves.png",
                                f"aids on the camera ladder's {RUNG} rung (GKT, rich non-flat world)")
    bev = save_first_frames(runs, out / f"{stem}_bev.png", list(results))
    base = results.get("none")
    lines = ["# What it takes for the camera model to learn (aids on the ladder's GKT rung)", "",
             f"`{runs[0]['command']}` on {runs[0]['machine']}; rung `{RUNG}` (GKT, non-flat world, "
             f"`Appearance.rich()`), {b['steps']} steps x batch 2, seed {b['seed']}, recipe {b['recipe']}, "
             f"{b['train_frames']} rendered training frames, {b['val_frames']} validation frames.", "",
             "| variant | overrides | AP_raster | AP_Chamfer | vs none | " + " | ".join(
                 f"{c} (R / C)" for c in camera_ladder.CLASSES) + " | probe: BEV / logits / points | step s | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for n, r in results.items():
        ch, ra = r["ap_chamfer"], r["ap_raster"]
        diff = "-" if base is None or n == "none" else f"{ch['mean'] - base['ap_chamfer']['mean']:+.1f}"
        cls = " | ".join(f"{(ra.get(c) or 0):.1f} / {(ch.get(c) or 0):.1f}" for c in camera_ladder.CLASSES)
        probe = " / ".join(f"{v:.3f}" for v in r["probe"][-1][1:]) if r["probe"] else "-"
        over = " ".join(f"`{o}`" for o in r["overrides"]) or "-"
        lines.append(f"| {n} | {over} | {ra['mean']:.1f} | {ch['mean']:.1f} | {diff} | {cls} | {probe} | "
                     f"{r['median_step_s']:.3f} | {r['wall_s']:.0f} |")
    lines += ["", f"AP in points (0-100); probe as in the ladder. Wall time includes a pretraining stage. "
              f"Curves: `{curves.name}`; predictions on validation frame 0: `{bev.name}`.", ""]
    _keep_analysis(out / f"{stem}.md", lines)
    return [out / f"{stem}.md", out / f"{stem}.json", curves, bev]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aids", nargs="+", default=["dense", "dense_warmup"])
    ap.add_argument("--aid", action="append", default=[], metavar="NAME=KEY=VALUE[,KEY=VALUE...]")
    ap.add_argument("--pretrain-steps", type=int, default=500)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--ladder-runs", default=str(ROOT / "runs" / "camera_ladder"),
                    help="the ladder's training logs (the 'none' variant's probe)")
    argv = sys.argv[1:] if argv is None else argv
    own, rest = ap.parse_known_args(argv)
    for spec in own.aid:
        name, _, sets = spec.partition("=")
        if not name or not sets:
            raise SystemExit(f"--aid: expected NAME=KEY=VALUE[,KEY=VALUE...], got {spec!r}")
        AIDS[name] = sets.split(",")
    unknown = [a for a in own.aids if a not in AIDS]
    if unknown:
        raise SystemExit(f"--aids: unknown {unknown}; known: {sorted(AIDS)} (or define one with --aid)")
    args = camera_ladder._parse(rest)
    args.pretrain_steps, args.ladder_runs = own.pretrain_steps, own.ladder_runs
    args.command = "python benchmarks/camera_aids.py " + " ".join(argv)
    args.machine = camera_ladder.machine_line()
    stem = "camera_aids_quick" if args.quick else "camera_aids"
    folder = Path(args.out) / f"{stem}_runs"
    code = 0
    if not args.aggregate:
        child = lambda n: ([sys.executable, __file__, "--aids", n, "--pretrain-steps", str(own.pretrain_steps),  # noqa: E731
                            "--ladder-runs", own.ladder_runs] + [f"--aid={s}" for s in own.aid] + rest)
        code = run_named(own.aids, own.jobs, child, lambda n: run_variant(n, args), folder, args.seed)
    for p in write_outputs(_load(args, folder), Path(args.out), stem):
        print(f"written {p}")
    return code


if __name__ == "__main__":
    sys.exit(main())
