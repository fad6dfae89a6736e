"""Gradient quality of rendered supervision across resolutions and softness.

MapVR supervises a vectorized prediction with a dice loss between the soft rendering of the
prediction and that of the ground truth. This study measures, without training a network,
how the rendering resolution (64 x 32 ... 512 x 256) and the softness (line tau 0.5 ... 6,
polygon tau, squared vs Euclidean distance) shape the gradient that this loss gives the
predicted points, and what that does to a direct fit by gradient descent:

1. gradient quality (cosine with the true correction, share pushed the right way, share
   vanishing, magnitude spread) for perturbed real and synthetic elements;
2. the same with tau scaled to metres, and with the Euclidean distance;
3. reach: lateral shifts from 0.1 m to 4 m;
4. polygon softness for crossings; geometry awareness (crossings as polygons vs lines);
5. fitting (render loss alone, points L1 alone, both, + direction regularization): final
   Chamfer distance (m), AP_raster-canvas IoU, steps to tolerance;
6. cost per step (time, peak memory) of geomap's renderer vs the dense formula.

Usage::

    python benchmarks/resolution_sweep.py            # the default study
    python benchmarks/resolution_sweep.py --quick    # a small one (run times: docs/resolution_sweep.md)
    python benchmarks/resolution_sweep.py --device cuda --out benchmarks/results

Writes ``<out>/resolution_sweep.md`` (``resolution_sweep_quick.md`` with ``--quick``) and
PNG plots next to it, by default in ``runs/resolution_sweep/`` (ignored by git, so a run leaves
the checkout clean); only ``--out benchmarks/results`` rewrites the committed results. A
hand-written reading between the markers ``<!-- reading -->`` and ``<!-- /reading -->`` of an
existing results file is kept. The last line printed says where the results went.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import re
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent  # on sys.path when run as a script: `sweep` and `_machine` import
DEFAULT_OUT = HERE.parent / "runs" / "resolution_sweep"  # ignored by git: a default run leaves the checkout clean

import torch  # noqa: E402

from geomap.render import render_elements  # noqa: E402

if __package__:  # imported as benchmarks.resolution_sweep (by the tests)
    from ._machine import cpu_name
    from .sweep import studies as S
    from .sweep.fit import LOSSES, WEIGHTS
    from .sweep.geometry import PERTURBATIONS
else:  # run as a script: its own folder is on sys.path
    from _machine import cpu_name
    from sweep import studies as S
    from sweep.fit import LOSSES, WEIGHTS
    from sweep.geometry import PERTURBATIONS

DATA_ROOT = HERE.parent / ".." / "shared" / "data"


def machine() -> str:
    cpu = cpu_name()
    return (f"{platform.platform()}; {cpu}; {os.cpu_count()} logical cores; torch {torch.__version__} "
            f"({torch.get_num_threads()} threads); python {platform.python_version()}")


def _pct(v):
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.0f}%"


def _f(v, spec=".2f"):
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def cell_quality(r):
    return f"{_f(r['cos'])} / {_pct(r['right'])} / {_pct(r['vanish'])}"


# ----------------------------------------------------------------------------------------
def _pooled(rows):
    """The rows pooled over the perturbations (``kind == "all"``)."""
    return [r for r in rows if r["kind"] == "all"]


def _idx_cell(r):
    """Cosine / right way towards the same-index ground-truth point."""
    return f"{_f(r['cos_idx'])} / {_pct(r['right_idx'])}"


def _section_grad_px(res) -> list[str]:
    grad = res["grad_px"]
    out = ["## 1. Gradient quality vs resolution and line tau (fixed tau in px^2, squared distance)\n",
           "Lines (dividers and boundaries), pooled over the perturbations shift, rotate, bend and jitter "
           "(slide is reported apart: its true correction is zero). Cells are over displaced points "
           "(true correction >= 5 cm).\n"]
    for key, title, spec in (("cos", "mean cosine(-grad, true correction)", ".3f"),
                             ("right", "share of points pushed the right way", ".2f"),
                             ("vanish", "share with a vanishing gradient (|g| < 1e-4 / m)", ".2f"),
                             ("g_med", "median |d dice / d point| (1/m)", ".2e"),
                             ("spread", "magnitude spread p90/p10 of |g| (non-vanishing points)", ".1f")):
        out.append(f"**{title}** (rows: H x W, columns: tau in px^2; kernel sigma = sqrt(tau/2) px)\n")
        out.append(S.pivot(_pooled(grad), "res", "tau", key, spec, "res \\ tau", lambda c: f"{c:g}") + "\n")
    at2 = [r for r in grad if r["tau"] == 2.0]
    out.append("**Per perturbation at tau = 2 px^2: cosine / right way / vanishing** (rows: perturbation, "
               "columns: resolution)\n")
    out.append(S.pivot(at2, "kind", "res", cell_quality, "", "perturbation") + "\n")
    out.append("**Towards the same-index ground-truth point (the target of points L1), tau = 2: cosine / right "
               "way.** Slide moves points along the element: the render loss is blind to it.\n")
    out.append(S.pivot(at2, "kind", "res", _idx_cell, "", "perturbation") + "\n")
    return out


def _section_grad_m(res) -> list[str]:
    metres = _pooled(res["grad_m"])
    sig = {r["tau"]: r["sigma_m"] for r in res["grad_m"] if r["res"] == "256x128"}
    return ["## 2. Tau scaled to metres (kernel width fixed in metres, that of tau at 256 x 128)\n",
            "tau_px = tau_ref * (mpp_ref / mpp)^2; columns: tau_ref (sigma in metres). Cells: cosine / right "
            "way / vanishing, pooled.\n",
            S.pivot(metres, "res", "tau", cell_quality, "", "res \\ tau_ref",
                    lambda c: f"{c:g} ({sig.get(c, math.nan):.2f} m)") + "\n",
            "tau actually used (px^2) per resolution:\n",
            S.pivot(metres, "res", "tau", "tau_px", ".3g", "res \\ tau_ref", lambda c: f"{c:g}") + "\n"]


def _section_euclid(res, cfg) -> list[str]:
    both = [dict(r, dist="squared", tau_eq=r["tau"]) for r in _pooled(res["grad_px"])
            if r["tau"] in res["euclid_pairs"]]
    both += [dict(r, dist="euclid", tau_eq=res["euclid_pairs_inv"][r["tau"]]) for r in _pooled(res["grad_euclid"])]
    return ["## 3. Squared vs Euclidean distance\n",
            "Euclidean `exp(-d / tau)` with tau in px, chosen as sqrt(tau_squared) so that both kernels fall to "
            f"1/e at the same distance. Euclidean on {cfg.euclid_lines} of the lines (evenly picked over the sources) "
            "only (its kernel reaches 28 tau px, which makes it costly); the squared columns repeat section 1 (all "
            "lines). Cells: cosine / right way / vanishing, pooled.\n",
            S.pivot(both, "res", _distance_key(both), cell_quality, "", "res \\ distance, tau") + "\n"]


def _section_reach(res) -> list[str]:
    return ["## 4. Reach: lateral shift of growing size (tau = 2 px^2)\n",
            "Cells: cosine / right way / vanishing.\n",
            S.pivot(res["reach"], "res", "shift_m", cell_quality, "", "res \\ shift (m)", lambda c: f"{c:g} m") + "\n"]


def _section_polygon(res) -> list[str]:
    pooled = _pooled(res["poly"])
    tau_label = lambda c: f"{c:g}"  # noqa: E731
    return ["## 5. Polygon softness (crossings rendered as polygons)\n",
            "Cells: cosine / right way / vanishing, pooled over shift, rotate, bend, jitter; columns: tau_polygon "
            "(px^2).\n",
            S.pivot(pooled, "res", "tau", cell_quality, "", "res \\ tau_polygon", tau_label) + "\n",
            "Towards the same-index point (for a rigid shift or rotation of a ring this is the exact inverse "
            "motion; the nearest boundary point is not, when the motion runs along an edge): cosine / right way, "
            "pooled.\n",
            S.pivot(pooled, "res", "tau", _idx_cell, "", "res \\ tau_polygon", tau_label) + "\n",
            "Per perturbation at tau_polygon = 4 (cosine / right way / vanishing):\n",
            S.pivot([r for r in res["poly"] if r["tau"] == 4.0], "kind", "res", cell_quality, "", "perturbation")
            + "\n"]


def _section_awareness(res, cfg) -> list[str]:
    shift_cols = [(f"{m:g} m shift: right / vanish",
                   (lambda r, m=m: f"{_pct(r[f'right_idx@{m:g}'])} / {_pct(r[f'vanish@{m:g}'])}"), "")
                  for m in cfg.aware_shifts]
    table = S.markdown_table(
        [("res", "res", ""), ("rendered as", "render_as", ""), ("cos / right / vanish", cell_quality, ""),
         ("Chamfer start (m)", "chamfer0", ".3f"), ("Chamfer end (m)", "chamfer", ".3f"),
         ("IoU start", "iou0", ".3f"), ("IoU end", "iou", ".3f")] + shift_cols, res["aware"])
    return ["## 6. Geometry awareness: crossings as polygons vs as closed lines\n",
            f"Gradient quality pooled (cos / right / vanish) and a fit with the render loss alone ({cfg.fit_steps} "
            f"Adam steps, lr {cfg.fit_lr} m); IoU on the AP_raster canvas with fillPoly (polygon masks), Chamfer "
            "in metres.\n",
            table + "\n",
            "The last columns: crossings shifted rigidly by a larger distance (random direction); right way is "
            "measured towards the same-index point (the exact inverse shift).\n"]


def _fit_groups(res):
    """The fit rows pooled over the perturbations, and those started at the ground truth itself
    (lines, crossings) keyed by (resolution, loss)."""
    fit_all = [r for r in res["fit"] if r["kind"] == "all"]
    nl = {(r["res"], r["loss"]): r for r in res["fit"] if r["kind"] == "none-lines"}
    nr = {(r["res"], r["loss"]): r for r in res["fit"] if r["kind"] == "none-rings"}
    return fit_all, nl, nr


def _section_fit(res, cfg) -> list[str]:
    fit_all, nl, nr = _fit_groups(res)
    out = ["## 7. Fitting by gradient descent\n",
           f"All elements (lines and crossings, geometry-aware rendering, tau 2 / 4) x all perturbations, Adam "
           f"lr {cfg.fit_lr} m for {cfg.fit_steps} steps from the perturbed start. Loss weights: dice "
           f"{WEIGHTS['dice']}, points L1 {WEIGHTS['l1']} (normalized coordinates, best of the "
           f"permutation-equivalent orders), direction {WEIGHTS['dir']}. Tolerance: Chamfer < {cfg.fit_tol} m. "
           "`l1` does not render and does not depend on the resolution; `l1+render+dir` runs at "
           + ", ".join(f"{h}x{w}" for h, w in cfg.dir_resolutions) + ". Rows average over the perturbed starts; "
           "the start `none` (the ground truth itself) is reported per perturbation below: its drift measures "
           "how far the optimum of the loss lies from the ground truth.\n",
           S.markdown_table(
               [("res", "res", ""), ("loss", "loss", ""), ("Chamfer start (m)", "chamfer0", ".3f"),
                ("Chamfer end (m)", "chamfer", ".3f"), ("IoU start", "iou0", ".3f"), ("IoU end", "iou", ".3f"),
                ("reached tol", "reached", ".2f"), ("median steps to tol (reached)", "steps_med", ".0f"),
                ("fit time (s)", "time_s", ".1f")], fit_all) + "\n",
           "**Bias of the optimum: Chamfer (m) reached from the ground truth itself (start `none`)**, lines / "
           "crossings. Zero for an unbiased loss; soft-vs-soft dice is not minimal at the ground truth.\n"]
    bias = [dict(r, _cell=f"{r['chamfer']:.3f} / " + (f"{nr[(r['res'], r['loss'])]['chamfer']:.3f}"
                                                      if (r["res"], r["loss"]) in nr else "-"))
            for r in nl.values()]
    out.append(S.pivot(bias, "res", "loss", "_cell", "", "res \\ loss") + "\n")
    out.append("**Final Chamfer (m) / IoU per perturbation** (rows: perturbation, columns: loss @ resolution)\n")
    sel = [r for r in res["fit"] if r["kind"] not in ("all", "none-lines", "none-rings")
           and (r["res"] in ("-", "64x32", "256x128", "512x256"))]
    for r in sel:
        r["_col"] = r["loss"] if r["res"] == "-" else f"{r['loss']} @ {r['res']}"
    out.append(S.pivot(sel, "kind", "_col", lambda r: f"{r['chamfer']:.3f} / {r['iou']:.2f}", "", "perturbation")
               + "\n")
    return out


def _section_cost(res, cfg, args, device_desc) -> list[str]:
    c0 = res["cost"][0]
    peak = ("`torch.cuda.max_memory_allocated` above the memory held before the step."
            if device_desc.startswith("cuda") else
            "the peak of the running sum of the CPU allocations recorded by `torch.profiler` "
            "(op granularity), i.e. the extra memory of one step.")
    return ["## 8. Cost per step (forward + backward of the rendered dice loss)\n",
            f"{c0['N']} elements x {c0['P']} points (a frame's worth of matched predictions), {args.dtype}, "
            f"{device_desc}. `ours` = geomap.render.render_elements, `dense` = the dense formula with plain "
            "autograd (every pixel x every segment; skipped where it would need more than "
            f"{cfg.dense_budget_mb:.0f} MB). Time: median of {cfg.cost_repeats} runs after a warm-up. Peak memory: "
            + peak + " `out` = size of the (N, H, W) output.\n",
            S.markdown_table(
                [("res", "res", ""), ("ours (ms)", "ours_ms", ".1f"), ("dense (ms)", "dense_ms", ".1f"),
                 ("speed-up", "ratio", ".1f"), ("ours peak (MB)", "ours_mb", ".1f"),
                 ("dense peak (MB)", "dense_mb", ".0f"), ("out (MB)", "out_mb", ".1f")], res["cost"]) + "\n"]


def _findings(res, cfg) -> list[str]:
    """Findings derived automatically from the figures of this run."""
    findings = []
    g2 = {r["res"]: r for r in _pooled(res["grad_px"]) if r["tau"] == 2.0}
    best = max(g2.values(), key=lambda r: r["cos"])
    worst = min(g2.values(), key=lambda r: r["cos"])
    findings.append(f"At tau = 2 px^2 the pooled cosine is highest at {best['res']} ({best['cos']:.3f}) and lowest "
                    f"at {worst['res']} ({worst['cos']:.3f}).")
    low = min(_pooled(res["grad_px"]), key=lambda r: r["cos"])
    findings.append(f"Lowest pooled cosine of the px sweep: {low['cos']:.3f} at {low['res']}, tau {low['tau']:g} "
                    f"(sigma {low['sigma_m']:.3f} m), vanishing share {_pct(low['vanish'])}.")
    findings += _reach_breaks(res["reach"])
    fit_all, nl, nr = _fit_groups(res)
    l1 = {(r["res"], r["loss"]): r for r in fit_all}.get(("-", "l1"))
    cand = [r for r in fit_all if r["loss"] == "l1+render"]
    if l1 and cand:
        b = min(cand, key=lambda r: r["chamfer"])
        findings.append(f"Fit: points L1 alone ends at Chamfer {l1['chamfer']:.3f} m / IoU {l1['iou']:.3f}; "
                        f"L1 + render is best at {b['res']} ({b['chamfer']:.3f} m / IoU {b['iou']:.3f}).")
    for rr in ("64x32", "256x128", "512x256"):
        a, b = nl.get((rr, "render")), nr.get((rr, "render"))
        if a:
            findings.append(f"Bias at {rr}: a render-only fit started at the ground truth drifts to Chamfer "
                            f"{a['chamfer']:.3f} m (lines)" + (f" / {b['chamfer']:.3f} m (crossings)" if b else "")
                            + f" in {cfg.fit_steps} steps.")
    aw = {(r["res"], r["render_as"]): r for r in res["aware"]}
    for rr in sorted({r["res"] for r in res["aware"]}, key=lambda s: int(s.split("x")[0])):
        p, l = aw.get((rr, "polygon")), aw.get((rr, "line"))
        if p and l:
            findings.append(f"Crossings at {rr}: IoU after a render-only fit {p['iou']:.3f} as polygons vs "
                            f"{l['iou']:.3f} as lines.")
    return findings


def build_report(res, cfg, args, notes, elapsed, device_desc) -> tuple[str, list]:
    """Markdown sections (also printed) and a list of automatically derived findings."""
    out = (_section_grad_px(res) + _section_grad_m(res) + _section_euclid(res, cfg) + _section_reach(res)
           + _section_polygon(res) + _section_awareness(res, cfg) + _section_fit(res, cfg)
           + _section_cost(res, cfg, args, device_desc))
    return "\n".join(out), _findings(res, cfg)


def _distance_key(rows):
    """Tag each row with its distance and tau (column key ``_dk``) and return that key."""
    for r in rows:
        r["_dk"] = f"{'sq' if r['dist'] == 'squared' else 'euc'} {r['tau']:.3g}"
    return "_dk"


def _reach_breaks(rows):
    """One finding per resolution: the smallest shift from which fewer than half of the points
    are pushed the right way."""
    out = []
    by_res = {}
    for r in rows:
        by_res.setdefault(r["res"], []).append(r)
    for res_name, rs in by_res.items():
        bad = [r for r in sorted(rs, key=lambda r: r["shift_m"]) if r["right"] < 0.5]
        if bad:
            out.append(f"Reach at {res_name} (tau 2): fewer than half of the points are pushed the right way from a "
                       f"{bad[0]['shift_m']:g} m shift ({bad[0]['shift_px']:.1f} px) on.")
    return out


# ----------------------------------------------------------------------------------------
def _save(fig, out_dir: Path, name: str, suffix: str) -> str:
    """Lay out, write ``<out_dir>/<name><suffix>.png`` and close ``fig``; returns the file name."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    p = out_dir / f"{name}{suffix}.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p.name


def _plot_grad_vs_resolution(plt, grad, metres, res_names, hs):
    taus = sorted({r["tau"] for r in grad})
    xs = [hs[n] for n in res_names]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for key, ax, title in zip(("cos", "right", "vanish"), axes,
                              ("mean cosine(-grad, correction)", "share pushed the right way", "share vanishing")):
        for i, tau in enumerate(taus):
            col = plt.cm.viridis(i / max(len(taus) - 1, 1))
            ax.plot(xs, [next(r[key] for r in grad if r["res"] == n and r["tau"] == tau) for n in res_names], "o-",
                    color=col, label=f"tau {tau:g} px^2")
            if any(r["tau"] == tau for r in metres):
                ax.plot(xs, [next(r[key] for r in metres if r["res"] == n and r["tau"] == tau) for n in res_names],
                        "s--", color=col, alpha=0.6, label=f"tau {tau:g} @256x128, in metres")
        ax.set_xscale("log", base=2)
        ax.set_xticks(xs, res_names, rotation=30)
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Dice-loss gradient quality vs resolution (lines; solid: tau fixed in px^2, dashed: fixed in metres)")
    return fig


def _plot_grad_vs_tau(plt, grad, res_names):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for i, n in enumerate(res_names):
        col = plt.cm.plasma(i / max(len(res_names) - 1, 1))
        rs = sorted([r for r in grad if r["res"] == n], key=lambda r: r["tau"])
        axes[0].plot([r["tau"] for r in rs], [r["cos"] for r in rs], "o-", color=col, label=n)
        axes[1].plot([r["tau"] for r in rs], [r["vanish"] for r in rs], "o-", color=col, label=n)
    axes[0].set_title("mean cosine vs line tau (px^2)")
    axes[1].set_title("share vanishing vs line tau (px^2)")
    for ax in axes:
        ax.set_xlabel("tau (px^2)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return fig


def _plot_fit(plt, fit_all, res_names, hs):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    fres = [n for n in res_names if any(r["res"] == n for r in fit_all)]
    for loss in LOSSES:
        if loss == "l1":
            l1 = next(r for r in fit_all if r["loss"] == "l1")
            for ax, key in zip(axes, ("chamfer", "iou")):
                ax.axhline(l1[key], color="k", ls=":", label="l1 (no rendering)")
            continue
        rs = [r for n in fres for r in fit_all if r["res"] == n and r["loss"] == loss]
        for ax, key in zip(axes, ("chamfer", "iou")):
            ax.plot([r["H"] for r in rs], [r[key] for r in rs], "o-" if len(rs) > 1 else "*", ms=6 if len(rs) > 1 else 12,
                    label=loss)
    axes[0].set_title("final Chamfer distance (m)")
    axes[1].set_title("final IoU, AP_raster canvas")
    for ax in axes:
        ax.set_xscale("log", base=2)
        ax.set_xticks([hs[n] for n in fres], fres, rotation=30)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    return fig


def _plot_cost(plt, cost):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for name in ("ours", "dense"):
        rs = [r for r in cost if not math.isnan(r[f"{name}_ms"])]
        axes[0].plot([r["H"] * r["H"] // 2 for r in rs], [r[f"{name}_ms"] for r in rs], "o-", label=name)
        axes[1].plot([r["H"] * r["H"] // 2 for r in rs], [r[f"{name}_mb"] for r in rs], "o-", label=name)
    axes[0].set_title("time per step (ms)")
    axes[1].set_title("peak memory per step (MB)")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("pixels (H x W)")
        ax.grid(alpha=0.3)
        ax.legend()
    return fig


def plots(res, out_dir: Path, suffix: str) -> list[str]:
    """Write the four PNG plots of the sweep into ``out_dir``; returns their file names."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grad = _pooled(res["grad_px"])
    metres = _pooled(res["grad_m"])
    res_names = list(dict.fromkeys(r["res"] for r in grad))
    hs = {r["res"]: r["H"] for r in grad}
    return [_save(_plot_grad_vs_resolution(plt, grad, metres, res_names, hs), out_dir,
                  "resolution_sweep_grad_vs_resolution", suffix),
            _save(_plot_grad_vs_tau(plt, grad, res_names), out_dir, "resolution_sweep_grad_vs_tau", suffix),
            _save(_plot_fit(plt, _pooled(res["fit"]), res_names, hs), out_dir, "resolution_sweep_fit", suffix),
            _save(_plot_cost(plt, res["cost"]), out_dir, "resolution_sweep_cost", suffix)]


# ----------------------------------------------------------------------------------------
def run(args, cfg: S.Config | None = None) -> dict:
    """Run every study; ``cfg`` overrides the configuration chosen by ``--quick``."""
    from tqdm import tqdm

    torch.manual_seed(0)
    if cfg is None:
        cfg = S.Config.quick() if args.quick else S.Config()
    if args.resolutions:
        cfg.resolutions = [tuple(int(v) for v in s.lower().split("x")) for s in args.resolutions]
        if cfg.fit_resolutions:
            cfg.fit_resolutions = [r for r in cfg.fit_resolutions if r in cfg.resolutions] or cfg.resolutions
    device = torch.device(args.device)
    dtype = {"float32": torch.float32, "float64": torch.float64}[args.dtype]
    render = render_elements

    t0 = time.perf_counter()
    el, notes = S.load_elements(tuple(args.sources), cfg, DATA_ROOT.resolve())
    t_data = time.perf_counter() - t0
    lines = el.subset(~el.closed)
    polys = el.subset(el.closed)
    if len(lines) == 0:
        raise SystemExit("no line elements found")
    pairs = {t: math.sqrt(t) for t in cfg.euclid_taus if t in cfg.taus}
    pick = torch.linspace(0, len(lines) - 1, min(cfg.euclid_lines, len(lines))).round().long().unique()
    euclid_lines = lines.subset(torch.zeros(len(lines), dtype=torch.bool).index_fill_(0, pick, True))
    n_res = len(cfg.resolutions)
    n_fit_res = len(cfg.fit_resolutions or cfg.resolutions)
    total = (n_res * len(cfg.taus) * 2 + n_res * len(pairs) + n_res * len(cfg.shift_mags)
             + (n_res * len(cfg.poly_taus) + 2 * n_fit_res if len(polys) else 0)
             + 1 + n_fit_res * (len(LOSSES) - 2) + len(cfg.dir_resolutions) + n_res)
    bar = tqdm(total=total, desc="resolution sweep", disable=args.quiet, dynamic_ncols=True)
    kw = {"device": device, "dtype": dtype, "progress": bar}
    res = {"euclid_pairs": pairs, "euclid_pairs_inv": {v: k for k, v in pairs.items()}}
    timings = {"data": t_data}

    def timed(name, fn, *a, **k):
        bar.set_postfix_str(name)
        t = time.perf_counter()
        res[name] = fn(*a, **k)
        timings[name] = time.perf_counter() - t

    timed("grad_px", S.grad_study, lines, cfg, render, mode="px", **kw)
    timed("grad_m", S.grad_study, lines, cfg, render, mode="metres", **kw)
    timed("grad_euclid", S.grad_study, euclid_lines, cfg, render, mode="px", squared=False, taus=list(pairs.values()),
          **kw)
    timed("reach", S.reach_study, lines, cfg, render, **kw)
    if len(polys):
        timed("poly", S.polygon_study, polys, cfg, render, **kw)
        timed("aware", S.awareness_study, polys, cfg, render, **kw)
    else:
        res["poly"], res["aware"] = [], []
    timed("fit", S.fit_study, el, cfg, render, **kw)
    timed("cost", S.cost_study, el, cfg, render, **kw)
    bar.close()
    res.update(cfg=cfg, notes=notes, timings=timings, elements=el, total_s=time.perf_counter() - t0)
    return res


def write_results(res, args) -> Path:
    cfg = res["cfg"]
    out_dir = Path(args.out) if args.out is not None else DEFAULT_OUT
    out_dir.mkdir(parents=True, exist_ok=True)
    suffix = "_quick" if args.quick else ""
    path = out_dir / f"resolution_sweep{suffix}.md"
    device_desc = str(args.device) if args.device == "cpu" else f"cuda ({torch.cuda.get_device_name(0)})"
    body, findings = build_report(res, cfg, args, res["notes"], res["total_s"], device_desc)
    pngs = [] if args.no_plots else plots(res, out_dir, suffix)
    el = res["elements"]
    counts = {s: sum(1 for x in el.source if x == s) for s in dict.fromkeys(el.source)}
    head = [f"# Resolution sweep: gradient quality of rendered supervision{' (quick)' if args.quick else ''}\n",
            f"Command: `python benchmarks/resolution_sweep.py {' '.join(sys.argv[1:])}`".rstrip() + "\n",
            f"Machine: {machine()}; device {device_desc}; dtype {args.dtype}.\n",
            f"Wall time: {res['total_s']:.0f} s (" + ", ".join(f"{k} {v:.0f} s" for k, v in res["timings"].items())
            + "). The machine may have been shared with other jobs: timings are noisy.\n",
            "Ground truth: " + "; ".join(res["notes"]) + f". Elements per source: {counts}.\n",
            "Perturbations: " + "; ".join(f"**{k}**: {v[2]}" for k, v in PERTURBATIONS.items()) + ".\n",
            "Canvas: x [-15, 15] m (W), y [-30, 30] m (H) at every resolution (metres per pixel = 60 / H); "
            "pixel centres at +0.5. Gradients are d dice / d point in 1/m (points in metres). "
            "Metric definitions: `benchmarks/sweep/gradients.py`.\n"]
    if pngs:
        head.append("Plots: " + ", ".join(f"[{p}]({p})" for p in pngs) + "\n")
    auto = "## Findings computed from this run\n\n" + "\n".join(f"- {f}" for f in findings) + "\n"
    reading = ""
    if path.exists():
        m = re.search(r"<!-- reading -->.*?<!-- /reading -->", path.read_text(), flags=re.S)
        if m:
            reading = m.group(0)
    if not reading:
        reading = ("<!-- reading -->\n## Reading\n\n(Write the reading of the results here; this block is kept "
                   "when the benchmark is re-run.)\n<!-- /reading -->")
    text = "\n".join(head) + "\n" + reading + "\n\n" + auto + "\n" + body
    path.write_text(text)
    print(text if not args.quiet else auto)
    return path


def build_argparser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small study: fewer taus, shifts, elements and fit steps")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    p.add_argument("--out", default=None,
                   help="results folder (default: runs/resolution_sweep of the checkout, ignored by git); "
                        "benchmarks/results rewrites the committed results")
    p.add_argument("--sources", nargs="+", default=["synthetic", "av2"], choices=("synthetic", "av2"))
    p.add_argument("--resolutions", nargs="+", help="override, e.g. 64x32 256x128")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: the studies are many small problems, and on a shared "
                        "machine more threads than free cores slow them down many times)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar; print only the findings")
    return p


def main(argv=None) -> int:
    p = build_argparser()
    args = p.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        p.error("--device cuda: CUDA is not available")
    if args.threads < 1:
        p.error(f"--threads: expected an integer >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    res = run(args)
    path = write_results(res, args)
    plots_note = "" if args.no_plots else " and its plots"
    committed = path.parent.resolve() == (HERE / "results").resolve()
    print(f"results written to {path}{plots_note}"
          + ("" if committed else " (not the committed results: --out benchmarks/results updates those)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
