"""Speed of geomap.data: element targets against MapTR's shapely code, and frames per second.

Rows (baseline and ours timed in the same run, on one core: OMP/MKL threads = 1):

- ``resample``: MapTR's ``fixed_num_sampled_points`` (``LineString.interpolate`` per
  point) vs :func:`geomap.data.resample_polyline` (``numpy.interp``), 20 points, on the
  elements of synthetic frames; results checked equal.
- ``permutations``: MapTR's ``shift_fixed_num_sampled_points_v2`` (a ``LineString`` and 20
  ``interpolate`` calls per cyclic shift of a polygon's vertices) vs
  ``equivalent_permutations(resample_polyline(...))`` (one resampling, index arithmetic).
- ``synthetic``: :func:`synthetic_frame` frames/s (requirement: >= 50 frames/s on one core).
- ``av2``: Argoverse 2 frames/s at virtual poses on the shipped log (skipped without data):
  baseline = clipping every map element of the archive, ours = bounding-box pre-filter.
- ``dataset``: ``MapDataset`` items/s over synthetic frames (frame generation included).

    python benchmarks/data_speed.py            # writes benchmarks/results/data_speed.md
    python benchmarks/data_speed.py --quick
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import platform
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
from shapely.geometry import LineString

ROOT = Path(__file__).resolve().parents[1]
AV2 = ROOT / ".." / "shared" / "data" / "av2" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"


def maptr_fixed_num_sampled_points(pts, n=20):
    line = LineString(pts)
    d = np.linspace(0, line.length, n)
    return np.array([list(line.interpolate(x).coords) for x in d]).reshape(-1, 2)


def maptr_shift_v2(pts, n=20):
    line = LineString(pts)
    d = np.linspace(0, line.length, n)
    poly = np.array(list(line.coords))
    if np.equal(poly[0], poly[-1]).all():
        out = []
        to_shift = poly[:-1]
        for i in range(poly.shape[0] - 1):
            s = np.roll(to_shift, i, axis=0)
            s = np.concatenate([s, s[:1]], axis=0)
            inst = LineString(s)
            out.append(np.array([list(inst.interpolate(x).coords) for x in d]).reshape(-1, 2))
        return np.stack(out)
    sp = np.array([list(line.interpolate(x).coords) for x in d]).reshape(-1, 2)
    return np.stack([sp, sp[::-1]])


def timed(fn, repeat=1):
    """Best-of-``repeat`` wall time without tracing, then one traced run for the peak memory
    (tracemalloc slows allocation-heavy code several times, so it never overlaps the timing)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return best, peak / 2 ** 20, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "data_speed.md"))
    args = ap.parse_args(argv)

    import torch
    torch.set_num_threads(1)
    from geomap.data import MapDataset, SyntheticWorld, equivalent_permutations, resample_polyline, synthetic_frame

    n_frames = 100 if args.quick else 500
    frames = [synthetic_frame(s) for s in range(n_frames)]
    elements = [e for f in frames for e in f.gt]
    polys = [e.points for e in elements if e.class_id == 1]
    lines = [e.points for e in elements]
    rows = []

    # resample
    tb, mb, ref = timed(lambda: [maptr_fixed_num_sampled_points(p) for p in lines])
    to, mo, ours = timed(lambda: [resample_polyline(p, 20) for p in lines])
    err = max(float(np.abs(a - b).max()) for a, b in zip(ref, ours))
    rows.append(("resample (20 pts)", f"{len(lines)} elements", tb, to, len(lines), "elements", mb, mo,
                 f"max diff {err:.1e} m"))

    # permutations of polygons
    tb, mb, ref = timed(lambda: [maptr_shift_v2(p) for p in polys])
    to, mo, ours = timed(lambda: [equivalent_permutations(resample_polyline(p, 20), closed=True) for p in polys])
    rows.append(("ring permutations", f"{len(polys)} crossings", tb, to, len(polys), "rings", mb, mo,
                 "MapTR shifts vertices then resamples; ours resamples then shifts (K = 19)"))

    # synthetic frames/s
    seeds = range(10_000, 10_000 + n_frames)
    to, mo, _ = timed(lambda: [synthetic_frame(s) for s in seeds])
    rows.append(("synthetic_frame", f"{n_frames} frames", None, to, n_frames, "frames", None, mo,
                 f"{n_frames / to:.0f} frames/s (requirement >= 50)"))

    # av2
    if AV2.is_dir():
        from geomap.data.av2 import av2_frame, load_av2_log, virtual_poses
        from geomap.data.geometry import city_to_bev, extract_local_map
        log = load_av2_log(AV2)
        poses = virtual_poses(log, 50 if args.quick else 200, seed=0)
        m = log.map

        def baseline():
            out = []
            for p in poses:
                out.append(extract_local_map(dividers=[city_to_bev(d, p) for d in m.dividers],
                                             crossings=[city_to_bev(c, p) for c in m.crossings],
                                             areas=[city_to_bev(a, p) for a in m.areas]))
            return out

        tb, mb, ref = timed(baseline)
        to, mo, ours = timed(lambda: [av2_frame(log, p) for p in poses])
        same = all(len(a) == len(b.gt) for a, b in zip(ref, ours))
        rows.append(("av2 virtual frames", f"{len(poses)} poses", tb, to, len(poses), "frames", mb, mo,
                     f"{len(poses) / to:.0f} frames/s; same element counts: {same}"))

    # dataset
    ds = MapDataset(SyntheticWorld("train", length=n_frames))
    to, mo, _ = timed(lambda: [ds[i] for i in range(len(ds))])
    rows.append(("MapDataset items", f"{n_frames} frames", None, to, n_frames, "items", None, mo,
                 f"{n_frames / to:.0f} items/s incl. frame generation"))

    hdr = "| task | size | baseline s | ours s | ratio | ours per s | peak MiB base / ours | note |"
    sep = "|---|---|---|---|---|---|---|---|"
    lines_out = [hdr, sep]
    for name, size, tb, to, n, unit, mb, mo, note in rows:
        ratio = f"{tb / to:.1f}x" if tb else "-"
        base = f"{tb:.3f}" if tb else "-"
        mem = f"{mb:.1f} / {mo:.1f}" if mb is not None else f"- / {mo:.1f}"
        lines_out.append(f"| {name} | {size} | {base} | {to:.3f} | {ratio} | {n / to:.0f} {unit} | {mem} | {note} |")
    table = "\n".join(lines_out)
    print(table)
    machine = (f"{platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} logical CPUs, "
               f"Python {platform.python_version()}, numpy {np.__version__}, shapely "
               f"{__import__('shapely').__version__}, torch {torch.__version__}; one thread; load average at the end "
               f"{os.getloadavg()[0]:.1f}")
    md = (f"# geomap.data speed\n\nCommand: `python benchmarks/data_speed.py{' --quick' if args.quick else ''}`\n\n"
          f"Machine: {machine}. A load average near or above the core count means other jobs shared the cores: timings are then noisy.\n\n{table}\n\n"
          "Peak MiB: Python allocations (tracemalloc) during the task.\n")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(md)
    print(f"\nwrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
