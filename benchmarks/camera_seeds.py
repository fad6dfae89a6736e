"""Camera variants over seeds: the ladder's per-seed records aggregated into one table.

Each camera-ladder run (``benchmarks/camera_ladder.py``) writes one record per rung and seed
(``<rung>_seed<S>.json``). This script groups the records of each named variant (one rung with
one set of overrides, over seeds), checks that they share one budget (steps, frames, overrides,
recipe; only the seed differs), and writes per variant the mean, the sample standard deviation
(``ddof=1``; 0 for one seed) and the per-seed values of AP_Chamfer and AP_raster, per class,
each variant's difference to a ``--baseline`` variant paired over their common seeds, the
input-blind floor and the budget. The curves figure draws every variant's validation AP_Chamfer
per seed (thin) and its mean (thick).

    python benchmarks/camera_seeds.py --variant NAME=RECORD [RECORD ...] [--variant ...] \\
        [--baseline NAME] [--floor RECORD] [--out benchmarks/results] [--stem camera_seeds] [--title TEXT]

Writes ``<stem>.{md,json}`` (layout ``results.<variant>.{ap_raster,ap_chamfer}.{mean,std,seeds,
<class>}``, ``paired``, ``floor``, ``budget``) and ``<stem>_curves.png``; a hand-written
``## Analysis`` section of the markdown file is kept.
"""
from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

CLASSES = ("divider", "ped_crossing", "boundary")
DEFAULT_TITLE = "Camera variants over seeds"  # the markdown heading and the curves' title (--title)
METRICS = ("ap_chamfer", "ap_raster")
SAME = ("steps", "train_frames", "val_frames", "set", "recipe")  # what the seeds of a variant share


def mean_std(values) -> tuple[float, float]:
    """``(mean, sample std)`` (``ddof=1``; 0 for a single value).

    Example:
        >>> mean_std([1.0, 3.0])
        (2.0, 1.4142135623730951)
    """
    values = [float(v) for v in values]
    if not values:
        raise ValueError("values: expected at least one value, got none")
    m = sum(values) / len(values)
    if len(values) == 1:
        return m, 0.0
    return m, math.sqrt(sum((v - m) ** 2 for v in values) / (len(values) - 1))


def load_variant(name: str, paths) -> dict:
    """The records of one variant keyed by seed, checked to share one budget."""
    records = {}
    for p in paths:
        r = json.loads(Path(p).read_text())
        seed = int(r["budget"]["seed"])
        if seed in records:
            raise ValueError(f"--variant {name}: two records of seed {seed} ({p})")
        records[seed] = r
    if not records:
        raise ValueError(f"--variant {name}: no records")
    first = next(iter(records.values()))
    for seed, r in records.items():
        for key in SAME:
            if r["budget"].get(key) != first["budget"].get(key):
                raise ValueError(f"--variant {name}: seed {seed} has {key}={r['budget'].get(key)!r}, another seed "
                                 f"{first['budget'].get(key)!r}: not one budget")
        if r.get("rung") != first.get("rung"):
            raise ValueError(f"--variant {name}: records of rungs {r.get('rung')!r} and {first.get('rung')!r}")
    return dict(sorted(records.items()))


def summarize(records: dict) -> dict:
    """``{metric: {"mean", "std", "seeds": {seed: value}, <class>: mean}}`` of one variant."""
    out = {}
    for metric in METRICS:
        vals = {s: float(r[metric]["mean"]) for s, r in records.items()}
        m, sd = mean_std(vals.values())
        out[metric] = {"mean": m, "std": sd, "seeds": {str(s): v for s, v in vals.items()},
                       **{c: mean_std([r[metric][c] for r in records.values()])[0] for c in CLASSES}}
    first = next(iter(records.values()))
    out.update(rung=first.get("rung"), world=first.get("world"), what=first.get("what"),
               wall_s={str(s): r.get("wall_s") for s, r in records.items()},
               budget={k: first["budget"].get(k) for k in SAME})
    return out


def paired(a: dict, b: dict, metric: str) -> dict | None:
    """``a - b`` of ``metric`` over the seeds both have: mean, std, the per-seed differences."""
    sa, sb = a[metric]["seeds"], b[metric]["seeds"]
    common = sorted(set(sa) & set(sb), key=int)
    if not common:
        return None
    diffs = {s: sa[s] - sb[s] for s in common}
    m, sd = mean_std(diffs.values())
    return {"mean": m, "std": sd, "seeds": diffs}


def _ms(v: dict, signed: bool = False) -> str:
    """``mean +- std`` of a summary or a paired difference; the mean alone for one seed (no spread)."""
    m = f"{v['mean']:+.1f}" if signed else f"{v['mean']:.1f}"
    return m if len(v["seeds"]) < 2 else f"{m} +- {v['std']:.1f}"


def table(results: dict, baseline: str | None, floor: float | None) -> list[str]:
    lines = ["| variant | seeds | AP_Chamfer mean +- std | per seed | " + " | ".join(CLASSES)
             + " | AP_raster mean +- std | "
             + (f"paired vs {baseline}: AP_Chamfer | paired vs {baseline}: AP_raster |" if baseline else ""),
             "|---|---|---|---|" + "---|" * len(CLASSES) + "---|" + ("---|---|" if baseline else "")]
    for name, r in results.items():
        c = r["ap_chamfer"]
        row = (f"| {name} | {len(c['seeds'])} | {_ms(c)} | "
               + " / ".join(f"{v:.1f}" for v in c["seeds"].values()) + " | "
               + " | ".join(f"{c[k]:.1f}" for k in CLASSES)
               + f" | {_ms(r['ap_raster'])} |")
        if baseline:
            for metric in METRICS:
                p = r.get("paired", {}).get(metric)
                row += (" - |" if name == baseline or p is None else
                        f" {_ms(p, signed=True)} ({' / '.join(f'{v:+.1f}' for v in p['seeds'].values())}) |")
        lines.append(row)
    if floor is not None:
        lines += ["", f"Input-blind floor (the same model, its input zeroed): AP_Chamfer {floor:.1f}."]
    return lines


def draw_curves(variants: dict, path: Path, title: str = DEFAULT_TITLE) -> Path:
    """Validation AP_Chamfer against steps: every seed thin, the variant's mean thick; ``title`` above it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for k, (name, records) in enumerate(variants.items()):
        colour = f"C{k}"
        curves = [[(v[0], v[2]) for v in r["val"]] for r in records.values()]
        for c in curves:
            ax.plot([s for s, _ in c], [a for _, a in c], color=colour, lw=0.8, alpha=0.45)
        steps = sorted(set.intersection(*[{s for s, _ in c} for c in curves]))
        mean = [sum(dict(c)[s] for c in curves) / len(curves) for s in steps]
        ax.plot(steps, mean, color=colour, lw=2.2, label=f"{name} ({len(curves)} seed{'s' if len(curves) != 1 else ''})")
    ax.set_xlabel("step")
    ax.set_ylabel("validation AP_Chamfer")
    ax.set_title(f"{title}: thin = one seed, thick = mean")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variant", nargs="+", action="append", required=True, metavar=("NAME=RECORD", "RECORD"),
                    help="a variant's name and its per-seed ladder records")
    ap.add_argument("--baseline", help="the variant the others are paired against")
    ap.add_argument("--floor", type=Path, help="the input-blind floor's record (a ladder JSON with rungs.floor, or a rung record)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--stem", default="camera_seeds")
    ap.add_argument("--title", default=DEFAULT_TITLE,
                    help="the heading of <stem>.md and the title of its curves (e.g. 'C, L and C & L at one budget')")
    args = ap.parse_args(argv)
    if not args.title.strip():
        ap.error("--title: expected a non-empty heading, got an empty string")
    variants = {}
    for group in args.variant:
        name, _, first = group[0].partition("=")
        if not name or not first:
            ap.error(f"--variant: expected NAME=RECORD [RECORD ...], got {group[0]!r}")
        variants[name] = load_variant(name, [first, *group[1:]])
    if args.baseline is not None and args.baseline not in variants:
        ap.error(f"--baseline: {args.baseline!r} is not one of the variants {list(variants)}")
    results = {name: summarize(recs) for name, recs in variants.items()}
    if args.baseline:
        for name, r in results.items():
            if name != args.baseline:
                r["paired"] = {m: paired(r, results[args.baseline], m) for m in METRICS}
    floor = None
    if args.floor is not None:
        f = json.loads(args.floor.read_text())
        floor = float((f["rungs"]["floor"] if "rungs" in f else f)["ap_chamfer"]["mean"])
    command = "python benchmarks/camera_seeds.py " + shlex.join(sys.argv[1:] if argv is None else argv)  # quoted: it reruns
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.stem}.json").write_text(json.dumps(
        {"command": command, "baseline": args.baseline, "floor": floor, "results": results,
         "budget": {name: r["budget"] for name, r in results.items()}}, indent=1))
    png = draw_curves(variants, args.out / f"{args.stem}_curves.png", args.title)
    from train_compare import _keep_analysis

    lines = [f"# {args.title}", "", f"`{command}`", "",
             "AP_Chamfer / AP_raster on the synthetic validation frames of each run; mean +- sample std over "
             "the seeds (the mean alone for one seed); the paired columns are the differences to the baseline on the same seeds (same frames, "
             f"same images). Curves: `{png.name}`.", ""] + table(results, args.baseline, floor)
    _keep_analysis(args.out / f"{args.stem}.md", lines)
    print("\n".join(table(results, args.baseline, floor)))
    print(f"written {args.out / (args.stem + '.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
