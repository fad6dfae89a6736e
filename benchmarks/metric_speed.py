"""Speed of geomap.metrics against the slow spec references, on a nuScenes-validation-sized set.

A synthetic set of map-like frames (default 6,019 frames, ~12 ground truths and ~40
predictions each: random-walk dividers and boundaries, quadrilateral crossings; predictions
are MapTR-like 20-point perturbed ground truths plus false positives, random scores) is
evaluated with ``ap_raster`` and ``ap_chamfer``; the slow references of ``tests/metrics``
(full-canvas masks, shapely per instance, Python loops) run on a subset in the same run, and
the results are checked to agree there. Frames are generated lazily (streamed), so memory
stays bounded.

    python benchmarks/metric_speed.py                 # full set, writes benchmarks/results/metric_speed.md
    python benchmarks/metric_speed.py --quick         # 300 frames, reference on 30
    python benchmarks/metric_speed.py --frames 1000 --workers 2
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import resource
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

from _machine import cpu_name
from geomap.data import MapElement, MapFrame
from geomap.metrics import ap_chamfer, ap_raster

ROOT = Path(__file__).resolve().parents[1]


def _load_reference():
    spec = importlib.util.spec_from_file_location("_metrics_reference", ROOT / "tests" / "metrics" / "reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ---------------------------------------------------------------------------------------------
# synthetic map-like frames
# ---------------------------------------------------------------------------------------------
def _walk(rng, n, step):
    heading = rng.choice([np.pi / 2, -np.pi / 2]) + rng.normal(0, 0.3) + np.cumsum(rng.normal(0, 0.05, n - 1))
    steps = step * np.stack([np.cos(heading), np.sin(heading)], 1)
    return np.concatenate([rng.uniform([-14, -29], [14, 29])[None], steps]).cumsum(0)


def _crossing(rng):
    c = rng.uniform([-12, -25], [12, 25])
    w, h = rng.uniform(4, 12), rng.uniform(3, 5)
    a = rng.uniform(-0.3, 0.3) + rng.choice([0, np.pi / 2])
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return c + (np.array([[-w, -h], [w, -h], [w, h], [-w, h], [-w, -h]]) / 2) @ R.T


def _resample20(p):
    seg = np.sqrt((np.diff(p, axis=0) ** 2).sum(1))
    s = np.concatenate([[0], np.cumsum(seg)])
    t = np.linspace(0, s[-1], 20)
    return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], 1)


def make_frame(rng, index):
    gt, dt = [], []
    counts = {0: int(rng.integers(2, 7)), 1: int(rng.integers(0, 4)), 2: int(rng.integers(3, 8))}
    for cls, n in counts.items():
        for _ in range(n):
            g = _crossing(rng) if cls == 1 else _walk(rng, int(rng.integers(5, 15)), float(rng.uniform(1, 4)))
            gt.append(MapElement(cls, g))
            for _ in range(int(rng.choice([0, 1, 1, 1, 2]))):
                q = _resample20(g) + rng.normal(0, rng.uniform(0.05, 0.8), (20, 2))
                if rng.random() < 0.3:
                    q = q[::-1]
                dt.append(MapElement(cls, q, score=float(rng.random())))
    while len(dt) < 40:
        cls = int(rng.choice([0, 1, 2], p=[0.4, 0.2, 0.4]))
        g = _crossing(rng) if cls == 1 else _walk(rng, 10, float(rng.uniform(1, 4)))
        dt.append(MapElement(cls, _resample20(g), score=float(rng.random() * 0.6)))
    return MapFrame(gt=gt, dt=dt, sample_token=f"synthetic-{index:05d}")


def frames(n, seed=0):
    rng = np.random.default_rng(seed)
    for i in range(n):
        yield make_frame(rng, i)


# ---------------------------------------------------------------------------------------------
def _timed(fn, *a, **k):
    t = time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t


def _peak_mib(fn, *a, **k):
    tracemalloc.start()
    fn(*a, **k)
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return peak


def _close(a, b, tol=1e-9):
    if isinstance(a, dict):
        return all(_close(a[k], b[k], tol) for k in b) and a.keys() == b.keys()
    return abs(a - b) <= tol


def machine():
    cpu = cpu_name()
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6019, help="frames of the full set (default 6019)")
    ap.add_argument("--ref-frames", type=int, default=60, help="subset for the slow references (default 60)")
    ap.add_argument("--workers", type=int, default=2,
                    help="worker processes for the second full-set timing (the first uses 1); default 2")
    ap.add_argument("--quick", action="store_true", help="300 frames, references on 30")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "metric_speed.md"))
    args = ap.parse_args(argv)
    if args.quick:
        args.frames, args.ref_frames = 300, 30
    ref = _load_reference()

    sub = [f.to_toolkit() for f in frames(args.ref_frames, seed=1)]
    t0 = time.perf_counter()
    full = list(frames(args.frames, seed=0))
    t_gen = time.perf_counter() - t0
    n_gt = sum(len(f.gt) for f in full) / len(full)
    n_dt = sum(len(f.dt) for f in full) / len(full)
    print(f"generated {args.frames} frames in {t_gen:.1f} s: {n_gt:.1f} ground truths and {n_dt:.1f} predictions "
          "per frame", flush=True)
    rows = []
    for name, fast, slow in (("AP_raster", ap_raster, ref.ap_raster_reference),
                             ("AP_Chamfer", ap_chamfer, ref.ap_chamfer_reference)):
        r_ref, t_ref = _timed(slow, sub)
        r_fast, t_fast = _timed(fast, sub, workers=1)
        agree = _close(r_fast, r_ref)
        _, t_full1 = _timed(fast, full, workers=1)
        t_fullw = _timed(fast, full, workers=args.workers)[1] if args.workers > 1 else t_full1
        # traced peak of the streamed evaluation (frames come from a generator: nothing is kept)
        peak = _peak_mib(fast, frames(min(args.frames, 300), seed=2), workers=1)
        rows.append((name, args.ref_frames, t_ref, t_fast, t_ref / t_fast, agree, args.frames, t_full1, t_fullw,
                     t_ref / args.ref_frames * args.frames, peak))
        print(f"{name}: subset {args.ref_frames} frames: reference {t_ref:.2f} s, geomap {t_fast:.3f} s "
              f"({t_ref / t_fast:.0f}x), agree to 1e-9: {agree}; full {args.frames} frames: {t_full1:.2f} s "
              f"(1 process), {t_fullw:.2f} s ({args.workers} workers), traced peak {peak:.1f} MiB", flush=True)

    head = ("| metric | subset frames | reference s | geomap s | ratio | agree (1e-9) | full-set frames | "
            f"geomap full s (1 process) | geomap full s ({args.workers} workers) | reference full s (extrapolated) | "
            "traced peak MiB (300 streamed frames) |")
    sep = "|" + "---|" * 11
    lines = [head, sep] + [
        f"| {r[0]} | {r[1]} | {r[2]:.2f} | {r[3]:.3f} | {r[4]:.0f}x | {r[5]} | {r[6]} | {r[7]:.2f} | {r[8]:.2f} | "
        f"{r[9]:.0f} | {r[10]:.1f} |"
        for r in rows]
    table = "\n".join(lines)
    print(table)
    load = os.getloadavg() if hasattr(os, "getloadavg") else ("?",) * 3
    text = (f"# metric speed\n\nMachine: {machine()}; load average at the end {load[0]:.1f} / {load[1]:.1f} / "
            f"{load[2]:.1f} (other jobs share the cores); "
            f"max RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB.\n"
            f"Command: `python benchmarks/metric_speed.py {' '.join(argv if argv is not None else sys.argv[1:])}`\n\n"
            "Reference = the slow spec implementations in tests/metrics/reference.py (full-canvas masks, "
            "per-instance shapely, Python loops), timed on the subset in the same run; its full-set time is "
            "extrapolated linearly from the subset. 'geomap full s' is the fast metric on the whole set (frames "
            "generated beforehand, not timed). Public tools on this "
            "class of machine (from the issue): 171 s (AP_raster) and 205 s (AP_Chamfer) for 6,019 frames. "
            "Timings are noisy: the machine is shared.\n\n" + table + "\n")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(text)
    os.replace(tmp, out)
    print(f"written {out}")


if __name__ == "__main__":
    main()
