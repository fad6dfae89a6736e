"""The studies of the resolution sweep (``benchmarks/resolution_sweep.py``) and their tables.

Each study returns a list of row dicts; :func:`markdown_table` formats rows. Conventions:

- Canvas: geomap's default range (x [-15, 15] m, y [-30, 30] m); a resolution ``H x W`` is
  ``Canvas().resized(H, W)``; pixels = ``canvas.to_pixels(metres)``.
- Softness ``tau`` is in px^2 (squared distance, the public MapVR kernel) or px (Euclidean)
  *at the rendering resolution*. A squared line is a Gaussian ridge ``exp(-d^2 / tau)`` of
  ``sigma = sqrt(tau / 2)`` px, i.e. ``sigma_m = sqrt(tau / 2) * metres_per_pixel``: a fixed
  tau in px is a kernel that narrows in metres as the resolution grows. "tau scaled to
  metres" keeps ``sigma_m`` of the reference resolution 256 x 128 fixed:
  ``tau_px = tau_ref * (mpp_ref / mpp)^2`` (squared) or ``tau_ref * mpp_ref / mpp``
  (Euclidean).
- Ground truth: elements resampled to 20 points (``geomap.data.resample_polyline``);
  predictions are perturbed copies (:data:`sweep.geometry.PERTURBATIONS`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from geomap.classes import DEFAULT_CLASSES
from geomap.render.canvas import Canvas

from geomap.render import reference

from .backend import raster_iou
from .fit import LOSSES, fit
from .geometry import PERTURBATIONS, arc_length, perturb
from .gradients import dice_and_grad, dice_loss, point_quality, summarize

__all__ = ["Config", "Elements", "load_elements", "grad_study", "reach_study", "polygon_study",
           "awareness_study", "fit_study", "cost_study", "markdown_table", "tau_px", "REF_SIZE"]

REF_SIZE = (256, 128)
LINE_KINDS = tuple(k for k in PERTURBATIONS if k != "slide")   # pooled "all" excludes slide


@dataclass
class Config:
    """What a run covers: the default study, or the small one of :meth:`quick`."""

    resolutions: list = field(default_factory=lambda: [(64, 32), (128, 64), (180, 90), (256, 128), (320, 160),
                                                       (512, 256)])
    taus: list = field(default_factory=lambda: [0.5, 1.0, 2.0, 4.0, 6.0])
    poly_taus: list = field(default_factory=lambda: [1.0, 2.0, 4.0, 8.0, 16.0])
    shift_mags: list = field(default_factory=lambda: [0.1, 0.25, 0.5, 1.0, 2.0, 4.0])
    lines_per_source: int = 16
    polys_per_source: int = 6
    euclid_taus: list = field(default_factory=lambda: [0.5, 2.0, 6.0])   # squared-equivalent taus
    euclid_lines: int = 16          # the Euclidean kernel reaches 28 tau px: costly, fewer lines
    synthetic_frames: int = 16
    av2_virtual: int = 16
    fit_steps: int = 40
    fit_lr: float = 0.02
    fit_tol: float = 0.1
    fit_resolutions: list | None = None      # None: all resolutions
    dir_resolutions: list = field(default_factory=lambda: [REF_SIZE])   # where "l1+render+dir" runs
    aware_shifts: list = field(default_factory=lambda: [1.0, 2.0, 4.0])  # crossings: large rigid shifts (m)
    cost_elements: int = 50
    cost_repeats: int = 5
    dense_budget_mb: float = 2000.0
    seed: int = 0

    @classmethod
    def quick(cls) -> "Config":
        return cls(taus=[0.5, 2.0, 6.0], poly_taus=[1.0, 4.0, 16.0], shift_mags=[0.25, 1.0, 4.0],
                   lines_per_source=6, polys_per_source=2, euclid_taus=[2.0], euclid_lines=6, synthetic_frames=6, av2_virtual=4, fit_steps=20,
                   fit_resolutions=[(64, 32), (256, 128)], aware_shifts=[2.0], cost_repeats=1, dense_budget_mb=400.0)


@dataclass
class Elements:
    """Ground-truth elements of the study, resampled: ``gt (N, P, 2)`` metres float64."""

    gt: torch.Tensor
    labels: torch.Tensor
    closed: torch.Tensor
    source: list

    def subset(self, mask) -> "Elements":
        idx = torch.as_tensor(mask).nonzero().flatten()
        return Elements(self.gt[idx], self.labels[idx], self.closed[idx], [self.source[i] for i in idx.tolist()])

    def __len__(self):
        return self.gt.shape[0]


# ----------------------------------------------------------------------------------------
# ground truth
# ----------------------------------------------------------------------------------------
def _frames(source: str, cfg: Config, data_root: Path | None):
    import geomap.data as gd
    if source == "synthetic":
        return [gd.synthetic_frame(cfg.seed + i) for i in range(cfg.synthetic_frames)], "geomap.data.synthetic_frame"
    if source == "av2":
        log = None if data_root is None else data_root / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
        if log is None or not log.is_dir():
            return None, f"Argoverse 2 log not found at {log} (skipped)"
        frames = gd.av2_frames(log, rate=2.0, virtual=cfg.av2_virtual, seed=cfg.seed)
        # the logged poses (2 Hz over 16 s) see nearly the same elements: virtual poses first,
        # then every 4th logged frame
        virtual = [f for f in frames if "virtual" in str(f.sample_token)]
        logged = [f for f in frames if "virtual" not in str(f.sample_token)]
        frames = virtual + logged[::4]
        return frames, (f"geomap.data.av2_frames({log.name}, rate=2.0, virtual={cfg.av2_virtual}): "
                        f"{len(virtual)} virtual + every 4th of {len(logged)} logged frames")
    raise ValueError(f"source: expected 'synthetic' or 'av2', got {source!r}")


def _pick(frames, want_poly: bool, count: int, classes, num_points: int):
    """Round-robin over frames (spreads the picks over poses), long enough elements only."""
    from geomap.data import resample_polyline
    per_frame = []
    for f in frames:
        items = []
        for e in f.gt:
            if classes.is_polygon(e.class_id) != want_poly or len(e.points) < 2:
                continue
            pts = np.asarray(e.points, np.float64)
            length = float(np.hypot(*np.diff(pts, axis=0).T).sum())
            if want_poly:
                x, y = pts[:, 0], pts[:, 1]
                area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
                if area < 4.0 or not np.allclose(pts[0], pts[-1]):
                    continue
            elif length < 6.0:
                continue
            items.append((e.class_id, resample_polyline(pts, n=num_points)))
        per_frame.append(items)
    out, k = [], 0
    while len(out) < count and any(per_frame):
        items = per_frame[k % len(per_frame)]
        if items:
            out.append(items.pop(0))
        k += 1
    return out


def load_elements(sources=("synthetic", "av2"), cfg: Config | None = None, data_root: Path | None = None,
                  classes=DEFAULT_CLASSES, num_points: int = 20) -> tuple[Elements, list[str]]:
    """Ground-truth lines and crossings from the synthetic world and Argoverse 2.

    Args:
        sources: ``"synthetic"`` and/or ``"av2"``.
        cfg: how many frames and elements per source.
        data_root: the folder holding ``av2/<log id>/`` (Argoverse 2 logs); a missing log is
            skipped with a note.
        classes: the class table (line or polygon per class).
        num_points: resampling size.

    Returns:
        ``(elements, notes)``; notes say where each source came from or why it was skipped.
    """
    cfg = cfg or Config()
    picked, notes = [], []
    for src in sources:
        frames, note = _frames(src, cfg, data_root)
        if frames is None:
            notes.append(f"{src}: {note}")
            continue
        lines = _pick(frames, False, cfg.lines_per_source, classes, num_points)
        polys = _pick(frames, True, cfg.polys_per_source, classes, num_points)
        notes.append(f"{src}: {note}: {len(frames)} frames -> {len(lines)} lines (>= 6 m), "
                     f"{len(polys)} crossings (>= 4 m^2), resampled to {num_points} points")
        picked += [(src, c, p) for c, p in lines + polys]
    if not picked:
        raise RuntimeError("no ground-truth elements: every source was skipped (" + "; ".join(notes) + ")")
    gt = torch.as_tensor(np.stack([p for _, _, p in picked]), dtype=torch.float64)
    labels = torch.tensor([c for _, c, _ in picked])
    closed = classes.polygon_mask(labels)
    return Elements(gt, labels, closed, [s for s, _, _ in picked]), notes


# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------
def tau_px(tau: float, size, mode: str, squared: bool = True) -> float:
    """The softness used at ``size`` for a nominal ``tau``.

    ``mode="px"``: ``tau`` as given (px^2 or px at that resolution). ``mode="metres"``: the
    kernel of ``tau`` at 256 x 128 kept fixed in metres.

    Example:
        >>> tau_px(2.0, (64, 32), "metres"), tau_px(2.0, (512, 256), "metres")
        (0.125, 8.0)
    """
    if mode == "px":
        return float(tau)
    ratio = Canvas().resized(*REF_SIZE).metres_per_pixel[1] / Canvas().resized(*size).metres_per_pixel[1]
    return float(tau) * (ratio ** 2 if squared else ratio)


def sigma_m(tau: float, size, squared: bool = True) -> float:
    """Width of a line kernel in metres: Gaussian sigma ``sqrt(tau / 2)`` px (squared), or the
    1/e distance ``tau`` px (Euclidean)."""
    mpp = Canvas().resized(*size).metres_per_pixel[1]
    return (math.sqrt(tau / 2.0) if squared else tau) * mpp


def _stack_perturbed(el: Elements, kinds, seed, magnitude=None):
    """All perturbation kinds of all elements in one batch; ``kind_of`` (M,) index into kinds."""
    preds, kind_of = [], []
    for k, kind in enumerate(kinds):
        preds.append(el.gt.clone() if kind == "none" else perturb(el.gt, el.closed, kind, magnitude, seed=seed + 101 * k))
        kind_of.append(torch.full((len(el),), k))
    m = len(kinds)
    return (torch.cat(preds), el.gt.repeat(m, 1, 1), el.labels.repeat(m), el.closed.repeat(m),
            torch.cat(kind_of))


def _grad_rows(pred, gt, labels, canvas, render, render_kw, kind_of, kinds, device, dtype, base: dict,
               pooled_kinds=LINE_KINDS):
    p, g = pred.to(device, dtype), gt.to(device, dtype)
    dice, grad = dice_and_grad(p, g, labels.to(device), canvas, render, **render_kw)
    q = point_quality(p.double(), grad.double(), g.double())
    kind_of = kind_of.to(dice.device)
    rows = []
    for k, kind in enumerate(kinds):
        rows.append({**base, "kind": kind, "dice": float(dice[kind_of == k].mean()),
                     **summarize(q, (kind_of == k).to(q["gnorm"].device))})
    pool = torch.zeros_like(kind_of, dtype=torch.bool)
    for k, kind in enumerate(kinds):
        if kind in pooled_kinds:
            pool |= kind_of == k
    rows.append({**base, "kind": "all", "dice": float(dice[pool].mean()), **summarize(q, pool.to(q["gnorm"].device))})
    return rows


# ----------------------------------------------------------------------------------------
# studies
# ----------------------------------------------------------------------------------------
def grad_study(lines: Elements, cfg: Config, render, *, mode="px", squared=True, taus=None, device="cpu",
               dtype=torch.float32, progress=None):
    """Gradient quality of the dice loss, lines, every resolution x tau x perturbation.

    Args:
        lines: line elements (ground truth).
        cfg: resolutions, taus and seed.
        render: ``render(points_px, labels, size, **kw) -> (N, H, W)``.
        mode: ``"px"`` (taus in px^2 / px at the rendering resolution) or ``"metres"`` (taus of
            256 x 128, kept in metres, see :func:`tau_px`).
        squared: squared (px^2) or Euclidean (px) distance.
        taus: overrides ``cfg.taus``.
        device, dtype: where and in which precision to render.
        progress: a tqdm bar updated once per (resolution, tau).

    Returns:
        list of row dicts: ``res, H, tau, tau_px, sigma_m, kind, dice`` and the metrics of
        :func:`sweep.gradients.summarize`, one row per perturbation kind plus ``kind="all"``
        (pooled over :data:`LINE_KINDS`).
    """
    kinds = tuple(PERTURBATIONS)
    pred, gt, labels, _, kind_of = _stack_perturbed(lines, kinds, cfg.seed)
    rows = []
    for size in cfg.resolutions:
        canvas = Canvas().resized(*size)
        for tau in (taus or cfg.taus):
            t = tau_px(tau, size, mode, squared)
            base = {"res": f"{size[0]}x{size[1]}", "H": size[0], "tau": tau, "tau_px": t,
                    "sigma_m": sigma_m(t, size, squared), "mode": mode, "squared": squared}
            rows += _grad_rows(pred, gt, labels, canvas, render, {"tau_line": t, "squared": squared}, kind_of,
                               kinds, device, dtype, base)
            if progress is not None:
                progress.update(1)
    return rows


def reach_study(lines: Elements, cfg: Config, render, *, tau=2.0, device="cpu", dtype=torch.float32, progress=None):
    """Lateral shift of growing magnitude at every resolution (fixed tau in px^2): how far the
    rendered supervision reaches before its gradient vanishes or points the wrong way.

    Returns:
        list of row dicts ``res, H, tau, shift_m, shift_px`` + the gradient metrics.
    """
    rows = []
    for size in cfg.resolutions:
        canvas = Canvas().resized(*size)
        for mag in cfg.shift_mags:
            pred = perturb(lines.gt, lines.closed, "shift", mag, seed=cfg.seed)
            kind_of = torch.zeros(len(lines), dtype=torch.long)
            base = {"res": f"{size[0]}x{size[1]}", "H": size[0], "tau": tau, "shift_m": mag,
                    "shift_px": mag / canvas.metres_per_pixel[1]}
            rows += _grad_rows(pred, lines.gt, lines.labels, canvas, render, {"tau_line": tau}, kind_of, ("shift",),
                               device, dtype, base, pooled_kinds=())[:1]
            if progress is not None:
                progress.update(1)
    return rows


def polygon_study(polys: Elements, cfg: Config, render, *, device="cpu", dtype=torch.float32, progress=None):
    """Gradient quality for crossings rendered as polygons, every resolution x polygon tau.

    Returns:
        list of row dicts ``res, H, tau, edge_m, kind`` + the gradient metrics.
    """
    kinds = tuple(PERTURBATIONS)
    pred, gt, labels, _, kind_of = _stack_perturbed(polys, kinds, cfg.seed)
    rows = []
    for size in cfg.resolutions:
        canvas = Canvas().resized(*size)
        for tau in cfg.poly_taus:
            base = {"res": f"{size[0]}x{size[1]}", "H": size[0], "tau": tau,
                    "edge_m": math.sqrt(tau) * canvas.metres_per_pixel[1]}
            rows += _grad_rows(pred, gt, labels, canvas, render, {"tau_polygon": tau}, kind_of, kinds, device, dtype,
                               base)
            if progress is not None:
                progress.update(1)
    return rows


def _fit_rows(start, gt, labels, closed, kind_of, kinds, canvas, render, render_kw, loss, cfg, device, dtype, base,
              iou_polygon):
    s, g = start.to(device, dtype), gt.to(device, dtype)
    t0 = time.perf_counter()
    out = fit(s, g, labels.to(device), closed.to(device), canvas, render, loss=loss, steps=cfg.fit_steps,
              lr=cfg.fit_lr, tol=cfg.fit_tol, **render_kw)
    elapsed = time.perf_counter() - t0
    iou = torch.as_tensor(raster_iou(out["points"], gt, iou_polygon))
    iou0 = torch.as_tensor(raster_iou(start, gt, iou_polygon))
    rows = []
    perturbed = torch.tensor([kinds[k] != "none" for k in kind_of.tolist()], dtype=torch.bool)
    groups = [(kind, kind_of == k) for k, kind in enumerate(kinds)] + [("all", perturbed)]
    if "none" in kinds:
        groups += [("none-lines", ~perturbed & ~closed.cpu()), ("none-rings", ~perturbed & closed.cpu())]
    for kind, m in groups:
        if not bool(m.any()):
            continue
        mc = m.to(out["chamfer"].device)
        steps = out["steps_to_tol"][mc].double()
        reached = steps <= cfg.fit_steps
        rows.append({**base, "loss": loss, "kind": kind,
                     "chamfer0": float(out["chamfer0"][mc].mean()), "chamfer": float(out["chamfer"][mc].mean()),
                     "iou0": float(iou0[m].mean()), "iou": float(iou[m].mean()),
                     "reached": float(reached.double().mean()),
                     "steps_med": float(steps[reached].median()) if bool(reached.any()) else math.inf,
                     "time_s": elapsed})
    return rows


def fit_study(el: Elements, cfg: Config, render, *, device="cpu", dtype=torch.float32, progress=None, classes=DEFAULT_CLASSES):
    """Fitting from every perturbed start with each loss of :data:`sweep.fit.LOSSES`, every
    resolution (geometry-aware rendering: crossings as polygons, tau 2 / 4). ``l1`` does not
    depend on the resolution and runs once (``res = "-"``); ``l1+render+dir`` runs at
    ``cfg.dir_resolutions``. The extra start ``none`` is the ground truth itself: how far a loss
    drifts from it measures the bias of the loss's optimum."""
    kinds = tuple(PERTURBATIONS) + ("none",)
    start, gt, labels, closed, kind_of = _stack_perturbed(el, kinds, cfg.seed)
    poly = classes.polygon_mask(labels).numpy()
    rows = []
    ref = Canvas().resized(*REF_SIZE)
    rows += _fit_rows(start, gt, labels, closed, kind_of, kinds, ref, render, {}, "l1", cfg, device, dtype,
                      {"res": "-", "H": 0}, poly)
    if progress is not None:
        progress.update(1)
    for size in (cfg.fit_resolutions or cfg.resolutions):
        canvas = Canvas().resized(*size)
        for loss in LOSSES:
            if loss == "l1" or (loss.endswith("+dir") and tuple(size) not in [tuple(s) for s in cfg.dir_resolutions]):
                continue
            rows += _fit_rows(start, gt, labels, closed, kind_of, kinds, canvas, render,
                              {"tau_line": 2.0, "tau_polygon": 4.0}, loss, cfg, device, dtype,
                              {"res": f"{size[0]}x{size[1]}", "H": size[0]}, poly)
            if progress is not None:
                progress.update(1)
    return rows


def awareness_study(polys: Elements, cfg: Config, render, *, device="cpu", dtype=torch.float32, progress=None):
    """Crossings rendered as polygons (their class) vs as closed lines (label 0): gradient
    quality, a render-loss fit scored with the AP_raster polygon IoU (fillPoly), and the share
    pushed the right way under rigid shifts of ``cfg.aware_shifts`` metres.

    Returns:
        list of row dicts, one per (resolution, ``render_as``).
    """
    kinds = tuple(PERTURBATIONS)
    start, gt, labels, closed, kind_of = _stack_perturbed(polys, kinds, cfg.seed)
    poly = np.ones(len(labels), bool)
    rows = []
    for size in (cfg.fit_resolutions or cfg.resolutions):
        canvas = Canvas().resized(*size)
        for as_what, lab in (("polygon", labels), ("line", torch.zeros_like(labels))):
            base = {"res": f"{size[0]}x{size[1]}", "H": size[0], "render_as": as_what}
            kw = {"tau_line": 2.0, "tau_polygon": 4.0}
            g = _grad_rows(start, gt, lab, canvas, render, kw, kind_of, kinds, device, dtype, base)[-1]
            f = _fit_rows(start, gt, lab, closed, kind_of, kinds, canvas, render, kw, "render", cfg, device, dtype,
                          base, poly)[-1]
            row = {**g, **{k: f[k] for k in ("chamfer0", "chamfer", "iou0", "iou", "reached", "steps_med")}}
            # reach: rigid shifts larger than the line kernel reaches (the filled mask still overlaps)
            for mag in cfg.aware_shifts:
                big = perturb(polys.gt, polys.closed, "shift", mag, seed=cfg.seed)
                lab1 = polys.labels if as_what == "polygon" else torch.zeros_like(polys.labels)
                q = _grad_rows(big, polys.gt, lab1, canvas, render, kw, torch.zeros(len(polys), dtype=torch.long),
                               ("shift",), device, dtype, base, pooled_kinds=())[0]
                row[f"right_idx@{mag:g}"] = q["right_idx"]
                row[f"vanish@{mag:g}"] = q["vanish"]
            rows.append(row)
            if progress is not None:
                progress.update(1)
    return rows


def _peak_cpu_bytes(fn) -> int:
    """Peak of the running sum of the allocations torch.profiler records (op granularity)."""
    import os

    from torch.profiler import ProfilerActivity, profile
    # the profiler's C++ side prints start/stop lines on fd 2: silence them for this call only
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
                fn()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    events = sorted(prof.events(), key=lambda e: e.time_range.start)
    cur = peak = 0
    for e in events:
        cur += e.self_cpu_memory_usage
        peak = max(peak, cur)
    return peak


def _measure(fn, device, repeats):
    fn()                                                        # warm-up
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        times.append(time.perf_counter() - t0)
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated(device) - base
    else:
        peak = _peak_cpu_bytes(fn)
    return float(np.median(times)), peak / 2 ** 20


def cost_study(el: Elements, cfg: Config, render, *, device="cpu", dtype=torch.float32, progress=None,
               classes=DEFAULT_CLASSES):
    """Forward + backward of the rendered dice loss for ``cost_elements`` elements (a frame's
    worth of matched predictions), geomap's renderer vs the dense reference formula.

    Returns:
        list of row dicts ``res, N, P, ours_ms, ours_mb, dense_ms, dense_mb, ratio, out_mb``
        (dense entries NaN where it would exceed ``cfg.dense_budget_mb``).
    """
    device = torch.device(device)
    idx = torch.arange(cfg.cost_elements) % len(el)
    gt = el.gt[idx].to(device, dtype)
    labels = el.labels[idx].to(device)
    start = perturb(el.gt[idx], el.closed[idx], "jitter", seed=cfg.seed).to(device, dtype)
    rows = []
    segs = gt.shape[1]
    for size in cfg.resolutions:
        canvas = Canvas().resized(*size)
        row = {"res": f"{size[0]}x{size[1]}", "H": size[0], "N": len(idx), "P": gt.shape[1]}
        for name, fn_render in (("ours", render), ("dense", reference.render_elements)):
            # the dense formula holds about a dozen (N, S, H*W) tensors at once
            need_mb = len(idx) * segs * size[0] * size[1] * (torch.finfo(dtype).bits // 8) * 12 / 2 ** 20
            if name == "dense" and need_mb > cfg.dense_budget_mb:
                row[f"{name}_ms"] = math.nan
                row[f"{name}_mb"] = math.nan
                continue
            with torch.no_grad():
                target = fn_render(canvas.to_pixels(gt), labels, canvas.size)

            def step():
                x = start.clone().requires_grad_(True)
                r = fn_render(canvas.to_pixels(x), labels, canvas.size)
                dice_loss(r, target).mean().backward()

            t, mb = _measure(step, device, cfg.cost_repeats)
            row[f"{name}_ms"] = 1000 * t
            row[f"{name}_mb"] = mb
        row["ratio"] = row["dense_ms"] / row["ours_ms"] if not math.isnan(row["dense_ms"]) else math.nan
        row["out_mb"] = len(idx) * size[0] * size[1] * torch.finfo(dtype).bits / 8 / 2 ** 20
        rows.append(row)
        if progress is not None:
            progress.update(1)
    return rows


# ----------------------------------------------------------------------------------------
# tables
# ----------------------------------------------------------------------------------------
def _fmt(v, spec):
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "never"
    return format(v, spec)


def markdown_table(headers, rows) -> str:
    """``headers``: list of ``(title, key or callable, format spec)``.

    Example:
        >>> print(markdown_table([("a", "a", ".1f")], [{"a": 1.0}]))
        | a |
        |---|
        | 1.0 |
    """
    lines = ["| " + " | ".join(h for h, _, _ in headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        cells = [_fmt(k(r) if callable(k) else r.get(k), spec) for _, k, spec in headers]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def pivot(rows, row_key, col_key, value, spec, row_title, col_fmt=lambda c: str(c), where=None) -> str:
    """A ``row_key x col_key`` table of ``value`` (rows filtered by ``where``)."""
    rows = [r for r in rows if where is None or where(r)]
    rks, cks = [], []
    for r in rows:
        if r[row_key] not in rks:
            rks.append(r[row_key])
        if r[col_key] not in cks:
            cks.append(r[col_key])
    cell = {(r[row_key], r[col_key]): (value(r) if callable(value) else r[value]) for r in rows}
    headers = [(row_title, "_k", "")] + [(col_fmt(c), c, spec) for c in cks]
    table = [{"_k": str(rk), **{c: cell.get((rk, c), math.nan) for c in cks}} for rk in rks]
    return markdown_table(headers, table)
