"""Speed and memory of geomap's soft rasterizers: the fused CPU kernel, the torch path, a fused
single-pass reference kernel and the dense autograd baseline.

Implementations (float32):

- ``kernel``: geomap's fused CPU kernel (``backend="kernel"``, numba);
- ``torch``: geomap's pure-torch path (``backend="torch"``), the fallback and the CUDA path;
- ``fused``: a fused single-pass reference kernel written here (numba, float64 arithmetic as the
  kernel): per element, per segment and row its whole capsule's column span (no end-cap cut), the
  minimum ``D`` and nearest segment per pixel of a full-canvas buffer, values in place; backward
  recomputes each band pixel from its nearest segment. It is the yardstick of the kernel's cost
  per band pixel (target: within 1.5x). Its values are compared with geomap's in every run;
- ``dense``: the obviously-correct dense reference (every pixel x every segment, plain autograd).

Modes: ``fwd+bwd`` (``out.backward(weight)``, the loss) and ``no-grad`` (values only, the Hungarian
matching cost). ``band px`` is the ink: the (element, pixel) pairs within reach of an element.
Threads: torch ``set_num_threads`` for the torch path, the kernel's element split
(``geomap.render._kernel_cpu.set_threads``) for the two numba kernels.

Timing: best (and median) of ``--repeat`` runs in a fresh process per case (the machine may be
shared: the best run is the least disturbed); in the kernel table torch, kernel and fused run
interleaved in one process per row, so that the machine's load falls on all three alike. Memory: the extra peak of one call in that process
(CPU: the resident set's high-water mark ``VmHWM``, reset through ``/proc/self/clear_refs`` just
before the call, minus the resident set before it; ``ru_maxrss`` where that is unavailable;
CUDA: ``max_memory_allocated`` growth), the output included.

Usage::

    python benchmarks/render_speed.py --quick          # ~2 min: the kernel table and the targets
    python benchmarks/render_speed.py                  # + more cases and the scaling grid
    python benchmarks/render_speed.py --device cuda    # torch path and dense only
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

# OpenMP's wait policy matters for the torch path's ~150 mid-size ops at 2 threads (spinning
# workers take the main thread's core on a loaded machine). It must be set before torch loads
# OpenMP, so `--omp-wait-policy` is applied here, ahead of the import (inherited by the children).
if "--omp-wait-policy" in sys.argv[:-1]:
    _policy = sys.argv[sys.argv.index("--omp-wait-policy") + 1].upper()
    if _policy in ("ACTIVE", "PASSIVE"):
        os.environ["OMP_WAIT_POLICY"] = _policy

import numba  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from _machine import cpu_name  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "render_speed.md"
REACH = 28.0


def dense_impl():
    """The dense batched baselines ``(lines, polygons)`` of :mod:`geomap.render.reference`."""
    from geomap.render import reference

    return reference.batched_polylines, reference.batched_polygons


# ----------------------------------------------------------------------------------------
# inputs
# ----------------------------------------------------------------------------------------
def random_walks(n, p, size, step=8.0, seed=0):
    """``(n, p, 2)`` polylines: random walks of ``step`` px with smoothly turning heading."""
    h, w = size
    g = torch.Generator().manual_seed(seed)
    start = torch.rand(n, 1, 2, generator=g) * torch.tensor([w, h], dtype=torch.float32)
    ang = torch.rand(n, 1, 1, generator=g) * 2 * math.pi + torch.cumsum(torch.randn(n, p, 1, generator=g) * 0.3, 1)
    steps = torch.cat([torch.cos(ang), torch.sin(ang)], -1) * step
    return start + torch.cumsum(steps, 1) - steps[:, :1]


def crossing_rings(n, p, size, box=(40.0, 20.0), noise=0.5, seed=0):
    """``(n, p, 2)`` rings of ``p`` points around ``box`` (w x h px) boxes, with noise."""
    h, w = size
    g = torch.Generator().manual_seed(seed)
    bw, bh = box
    s = torch.arange(p, dtype=torch.float32) / p * 2 * (bw + bh)
    x = torch.where(s < bw, s, torch.where(s < bw + bh, torch.full_like(s, bw),
                                           torch.where(s < 2 * bw + bh, 2 * bw + bh - s, torch.zeros_like(s))))
    y = torch.where(s < bw, torch.zeros_like(s), torch.where(s < bw + bh, s - bw,
                                                             torch.where(s < 2 * bw + bh, torch.full_like(s, bh), 2 * (bw + bh) - s)))
    ring = torch.stack([x - bw / 2, y - bh / 2], -1)
    centre = torch.rand(n, 1, 2, generator=g) * torch.tensor([w, h], dtype=torch.float32)
    return centre + ring[None] + noise * torch.randn(n, p, 2, generator=g)


def make_inputs(kind, n, size, p=20, seed=0):
    return random_walks(n, p, size, seed=seed) if kind == "lines" else crossing_rings(n, p, size, seed=seed)


# ----------------------------------------------------------------------------------------
# the fused single-pass reference kernel (all points valid; squared D; exact gradient)
# ----------------------------------------------------------------------------------------
@numba.njit(cache=True, nogil=True)
def _capsule_span(wy, dx, dy, r, len2):
    """Column interval ``[lo, hi]`` of ``u = x - a_x`` where the row meets the whole capsule."""
    lo, hi = 1e30, -1e30
    for cy, cx in ((wy, 0.0), (wy - dy, dx)):  # the two end disks
        h2 = r * r - cy * cy
        if h2 >= 0:
            hh = math.sqrt(h2)
            lo, hi = min(lo, cx - hh), max(hi, cx + hh)
    if len2 > 0 and dy != 0:  # the slab |s| <= r, 0 <= t <= 1
        length = math.sqrt(len2)
        s1, s2 = (wy * dx - r * length) / dy, (wy * dx + r * length) / dy
        lo_s, hi_s = min(s1, s2), max(s1, s2)
        if dx != 0:
            ua, ub = -wy * dy / dx, (len2 - wy * dy) / dx
            lo_s, hi_s = max(lo_s, min(ua, ub)), min(hi_s, max(ua, ub))
        elif not 0 <= wy * dy <= len2:
            lo_s, hi_s = 1e30, -1e30
        if lo_s <= hi_s:
            lo, hi = min(lo, lo_s), max(hi, hi_s)
    return lo - 1e-6, hi + 1e-6


@numba.njit(cache=True, nogil=True)
def _fused_forward(pts, poly, tau, track, out, code, k0, k1):
    n, p = pts.shape[0], pts.shape[1]
    h, w = out.shape[1], out.shape[2]
    r = math.sqrt(REACH * tau)
    dmin = np.empty((h, w))
    smin = np.empty((h, w), np.int32)
    par = np.zeros((h, w), np.uint8)
    ns = p if poly else p - 1
    for k in range(k0, k1):
        dmin[:, :] = math.inf
        for s in range(ns):
            ax, ay = np.float64(pts[k, s, 0]), np.float64(pts[k, s, 1])
            bx, by = np.float64(pts[k, (s + 1) % p, 0]), np.float64(pts[k, (s + 1) % p, 1])
            dx, dy = bx - ax, by - ay
            len2 = dx * dx + dy * dy
            inv = 1.0 / len2 if len2 > 0 else 0.0
            for i in range(max(int(math.ceil(min(ay, by) - r - 0.5)), 0), min(int(math.floor(max(ay, by) + r - 0.5)), h - 1) + 1):
                wy = i + 0.5 - ay
                lo, hi = _capsule_span(wy, dx, dy, r, len2)
                for j in range(max(int(math.ceil(ax + lo - 0.5)), 0), min(int(math.floor(ax + hi - 0.5)), w - 1) + 1):
                    wx = j + 0.5 - ax
                    t = min(max((wx * dx + wy * dy) * inv, 0.0), 1.0)
                    ex, ey = wx - t * dx, wy - t * dy
                    dd = ex * ex + ey * ey
                    if dd < dmin[i, j]:
                        dmin[i, j] = dd
                        smin[i, j] = s
        if poly:  # even-odd parity by scanline crossings
            par[:, :] = 0
            for s in range(ns):
                ax, ay, bx, by = pts[k, s, 0], pts[k, s, 1], pts[k, (s + 1) % p, 0], pts[k, (s + 1) % p, 1]
                for i in range(max(int(math.ceil(min(ay, by) - 0.5)), 0), min(int(math.ceil(max(ay, by) - 0.5)), h) ):
                    xc = ax + (i + 0.5 - ay) * (bx - ax) / (by - ay)
                    col = max(int(math.floor(xc - 0.5)) + 1, 0)
                    if col < w:
                        par[i, col] ^= 1
            for i in range(h):  # inside = odd number of crossings at or left of the pixel
                par[i, :] = np.cumsum(par[i, :]) % 2
        for i in range(h):
            for j in range(w):
                dd, c = dmin[i, j], par[i, j] if poly else 0
                if dd < math.inf:
                    out[k, i, j] = 1.0 / (1.0 + math.exp(-(2.0 * c - 1.0) * dd / tau)) if poly else math.exp(-dd / tau)
                    if track:
                        code[k, i, j] = 2 * smin[i, j] + c
                else:
                    out[k, i, j] = c
                    if track:
                        code[k, i, j] = -1


@numba.njit(cache=True, nogil=True)
def _fused_backward(pts, poly, tau, code, grad_out, grad, k0, k1):
    p = pts.shape[1]
    h, w = code.shape[1], code.shape[2]
    for k in range(k0, k1):
        grad[k] = 0
        for i in range(h):
            for j in range(w):
                cd = code[k, i, j]
                if cd < 0:
                    continue
                s = cd >> 1
                ax, ay = np.float64(pts[k, s, 0]), np.float64(pts[k, s, 1])
                dx, dy = pts[k, (s + 1) % p, 0] - ax, pts[k, (s + 1) % p, 1] - ay
                len2 = dx * dx + dy * dy
                wx, wy = j + 0.5 - ax, i + 0.5 - ay
                t = min(max((wx * dx + wy * dy) / len2, 0.0), 1.0) if len2 > 0 else 0.0
                ex, ey = wx - t * dx, wy - t * dy
                dd = ex * ex + ey * ey
                if poly:
                    cs = 2.0 * (cd & 1) - 1.0
                    rr = 1.0 / (1.0 + math.exp(-cs * dd / tau))
                    coef = cs * rr * (1 - rr) / tau
                else:
                    coef = -math.exp(-dd / tau) / tau
                f = 2.0 * coef * grad_out[k, i, j]
                grad[k, s, 0] += f * ex * (t - 1)
                grad[k, s, 1] += f * ey * (t - 1)
                grad[k, (s + 1) % p, 0] -= f * ex * t
                grad[k, (s + 1) % p, 1] -= f * ey * t


def _split(fn, n, threads, *args):
    from geomap.render._kernel_cpu import _run

    cuts = [round(i * n / threads) for i in range(threads + 1)]
    _run(fn, list(zip(cuts[:-1], cuts[1:])), *args)


class FusedReference(torch.autograd.Function):
    threads = 1

    @staticmethod
    def forward(ctx, points, poly, tau):
        pts = points.detach().contiguous().numpy()
        n, _, _ = pts.shape
        out = torch.empty((n, *FusedReference.size), dtype=points.dtype)
        track = points.requires_grad
        code = np.empty((n, *FusedReference.size) if track else (1, 1, 1), np.int32)
        _split(_fused_forward, n, FusedReference.threads, pts, poly, tau, track, out.numpy(), code)
        ctx.saved = (pts, poly, tau, code)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        pts, poly, tau, code = ctx.saved
        grad = np.empty(pts.shape, np.float64)
        _split(_fused_backward, pts.shape[0], FusedReference.threads, pts, poly, tau, code,
               grad_out.contiguous().numpy(), grad)
        return torch.from_numpy(grad).to(grad_out.dtype), None, None


def fused_render(kind, x, size):
    FusedReference.size = tuple(size)
    poly = kind != "lines"
    if torch.is_grad_enabled() and x.requires_grad:
        return FusedReference.apply(x, poly, 4.0 if poly else 2.0)
    with torch.no_grad():
        return FusedReference.forward(type("Ctx", (), {})(), x, poly, 4.0 if poly else 2.0)


# ----------------------------------------------------------------------------------------
# implementations and one run
# ----------------------------------------------------------------------------------------
def implementation(name, threads=1):
    from geomap.render import _kernel_cpu, soft_polygon, soft_polyline

    _kernel_cpu.set_threads(threads)
    FusedReference.threads = threads
    if name in ("kernel", "torch"):
        return lambda kind, x, size: (soft_polyline(x, size, backend=name) if kind == "lines"
                                      else soft_polygon(x, size, backend=name))
    if name == "fused":
        return fused_render
    lines, polygons = dense_impl()
    return lambda kind, x, size: lines(x, size) if kind == "lines" else polygons(x, size)


def run_once(impl, kind, pts, size, weight, grad=True):
    """One forward (+ backward); returns (output, seconds)."""
    sync = torch.cuda.synchronize if pts.is_cuda else (lambda: None)
    x = pts.detach().clone().requires_grad_(grad)
    sync()
    t0 = time.perf_counter()
    if grad:
        out = impl(kind, x, size)
        out.backward(weight)
    else:
        with torch.no_grad():
            out = impl(kind, x, size)
    sync()
    return out.detach(), time.perf_counter() - t0


def band_pixels(kind, pts, size):
    """Number of (element, pixel) pairs within reach (the ink), from the kernel's band codes."""
    from geomap.render import _kernel_cpu, soft

    n = pts.shape[0]
    lengths = torch.full((n,), pts.shape[1], dtype=torch.long)
    is_poly = torch.full((n,), kind != "lines", dtype=torch.bool)
    _, saved = _kernel_cpu.forward(pts.detach().cpu(), lengths, is_poly, size, 2.0, 4.0, True, True, soft.REACH,
                                   soft._CAP_MARGIN)
    return int((saved[0] >= 0).sum())


# ----------------------------------------------------------------------------------------
# measurement in a fresh process
# ----------------------------------------------------------------------------------------
def _status_bytes(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    raise KeyError(field)


def _reset_peak():
    """Reset the resident-set high-water mark (VmHWM) to the current RSS; False if unsupported."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def measure_child(spec):
    torch.set_num_threads(spec["threads"])
    dev = torch.device(spec["device"])
    size, grad = tuple(spec["size"]), spec["grad"]
    impl = implementation(spec["impl"], spec["threads"])
    pts = make_inputs(spec["kind"], spec["n"], size).to(dev)
    weight = torch.rand(spec["n"], *size, generator=torch.Generator().manual_seed(1)).to(dev)
    # warm-up (lazy initialisation, numba's cache load) on a small input
    run_once(impl, spec["kind"], make_inputs(spec["kind"], 2, (16, 16)).to(dev), (16, 16),
             torch.ones(2, 16, 16, device=dev), grad)
    if dev.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        before = torch.cuda.memory_allocated()
        out, first = run_once(impl, spec["kind"], pts, size, weight, grad)
        extra = torch.cuda.max_memory_allocated() - before
    else:
        before = _status_bytes("VmRSS")
        reset = _reset_peak()
        out, first = run_once(impl, spec["kind"], pts, size, weight, grad)
        extra = (_status_bytes("VmHWM") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024) - before
    times = [first]
    res = {"out_bytes": out.numel() * out.element_size(), "extra_bytes": int(extra)}
    del out
    for _ in range(spec["repeat"] - 1):
        times.append(run_once(impl, spec["kind"], pts, size, weight, grad)[1])
    res.update(best_s=min(times), median_s=sorted(times)[len(times) // 2])
    return res


def interleaved_child(spec):
    """Several implementations on one case in one process, their runs interleaved (so that the
    machine's load falls on all of them alike); best and median seconds of each."""
    torch.set_num_threads(spec["threads"])
    size, grad, kind = tuple(spec["size"]), spec["grad"], spec["kind"]
    impls = {name: implementation(name, spec["threads"]) for name in spec["impls"]}
    pts = make_inputs(kind, spec["n"], size)
    weight = torch.rand(spec["n"], *size, generator=torch.Generator().manual_seed(1))
    outs, times = {}, {name: [] for name in impls}
    for name, impl in impls.items():
        outs[name] = run_once(impl, kind, pts, size, weight, grad)[0]
    res = {"max_diff_vs_kernel": max(float((o - outs["kernel"]).abs().max()) for o in outs.values())}
    del outs
    names = list(impls)
    for rep in range(spec["repeat"]):  # the order rotates: none always follows the torch path's threads
        for name in names[rep % len(names):] + names[:rep % len(names)]:
            times[name].append(run_once(impls[name], kind, pts, size, weight, grad)[1])
    for name, ts in times.items():
        res[name] = {"best_s": min(ts), "median_s": sorted(ts)[len(ts) // 2]}
    return res


def _child(spec, threads):
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), NUMBA_NUM_THREADS=str(threads))
    res = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True,
                         env=env, cwd=str(ROOT))
    if res.returncode != 0:
        raise RuntimeError(f"child failed for {spec}:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def measure(impl, kind, n, size, args, repeat, threads=1, grad=True):
    spec = {"impl": impl, "kind": kind, "n": n, "size": list(size), "device": args.device, "threads": threads,
            "repeat": repeat, "grad": grad}
    return _child(spec, threads)


def measure_interleaved(impls, kind, n, size, repeat, threads, grad):
    spec = {"interleaved": True, "impls": list(impls), "kind": kind, "n": n, "size": list(size), "threads": threads,
            "repeat": repeat, "grad": grad}
    return _child(spec, threads)


def dense_bytes(n, size, segments):
    """Rough size of the baseline's largest intermediates: (N, H*W, S, 2) float32 tensors."""
    return n * size[0] * size[1] * segments * 4 * 2 * 4


# ----------------------------------------------------------------------------------------
# tables
# ----------------------------------------------------------------------------------------
def fmt_row(cells):
    return "| " + " | ".join(str(c) for c in cells) + " |"


def table(header, rows):
    return "\n".join([fmt_row(header), fmt_row(["---"] * len(header))] + [fmt_row(r) for r in rows])


def ms(r):
    return f"{1e3 * r['best_s']:.2f}"


KERNEL_HEADER = ["case", "N", "H x W", "mode", "threads", "band px", "torch ms", "kernel ms", "fused ms",
                 "torch / kernel", "kernel ns / band px", "fused ns / band px", "kernel / fused", "<= 1.5x"]


def kernel_table(args, repeat, cases, max_diffs):
    rows, by = [], {}
    for label, kind, n, size, grad in cases:
        ink = band_pixels(kind, make_inputs(kind, n, size), size)
        for threads in (1, 2):
            r = measure_interleaved(("torch", "kernel", "fused"), kind, n, size, repeat, threads, grad)
            max_diffs.append(r["max_diff_vs_kernel"])
            by[label, n, threads] = r
            ratio = r["kernel"]["best_s"] / r["fused"]["best_s"]
            rows.append([label, n, f"{size[0]}x{size[1]}", "fwd+bwd" if grad else "no-grad", threads, ink,
                         ms(r["torch"]), ms(r["kernel"]), ms(r["fused"]),
                         f"{r['torch']['best_s'] / r['kernel']['best_s']:.1f}x",
                         f"{1e9 * r['kernel']['best_s'] / ink:.0f}", f"{1e9 * r['fused']['best_s'] / ink:.0f}",
                         f"{ratio:.2f}x", "yes" if ratio <= 1.5 else "NO"])
            print(fmt_row(rows[-1]), flush=True)
    thread_rows = []
    for label, _, n, *_ in cases:
        one, two = by[label, n, 1], by[label, n, 2]
        thread_rows.append([label, n] + [f"{one[i]['best_s'] / two[i]['best_s']:.2f}x" for i in ("torch", "kernel", "fused")])
    return (table(KERNEL_HEADER, rows),
            table(["case", "N", "torch 1 -> 2 threads", "kernel 1 -> 2 threads", "fused 1 -> 2 threads"], thread_rows))


def target_table(args, repeat, base_repeat):
    rows = []
    for kind, n, size, target in [("lines", 50, (256, 128), 200), ("crossings", 20, (256, 128), 100)]:
        base = measure("dense", kind, n, size, args, base_repeat)
        for impl in ("kernel", "torch") if args.device == "cpu" else ("torch",):
            ours = measure(impl, kind, n, size, args, repeat)
            ratio = base["best_s"] / ours["best_s"]
            rows.append([kind, n, f"{size[0]}x{size[1]}", impl, f"{1e3 * base['best_s']:.0f}",
                         f"{base['extra_bytes'] / 2**20:.0f}", ms(ours), f"{1e3 * ours['median_s']:.2f}",
                         f"{ours['extra_bytes'] / 2**20:.1f}", f"{ratio:.1f}x", f">= {target}x",
                         "yes" if ratio >= target else "NO"])
            print(fmt_row(rows[-1]), flush=True)
    return table(["case", "N", "H x W", "ours", "dense ms", "dense peak MB", "ours ms (best)", "ours ms (median)",
                  "ours peak MB", "speed-up", "target", "met"], rows)


def memory_table(args):
    rows = []
    for kind in ("lines", "crossings"):
        for impl in ("kernel", "torch") if args.device == "cpu" else ("torch",):
            r = measure(impl, kind, 200, (256, 128), args, 1)
            mult = r["extra_bytes"] / r["out_bytes"]
            rows.append([kind, 200, "256x128", impl, f"{r['out_bytes'] / 2**20:.1f}", f"{r['extra_bytes'] / 2**20:.1f}",
                         f"{mult:.2f}x", "<= 10x", "yes" if mult <= 10 else "NO"])
            print(fmt_row(rows[-1]), flush=True)
    return table(["case", "N", "H x W", "impl", "output MB", "extra peak MB", "extra / output", "target", "met"], rows)


def scaling_table(args, repeat):
    """In this process, 1 thread: kernel and torch path, fwd+bwd."""
    torch.set_num_threads(1)
    kern, tpath = implementation("kernel", 1), implementation("torch", 1)
    canvases = [(64, 32), (256, 128), (512, 256)] if args.quick else [(64, 32), (128, 64), (256, 128), (512, 256)]
    counts = [10, 100, 400] if args.quick else [10, 50, 100, 200, 400]
    rows = []
    for kind in ("lines",) if args.quick else ("lines", "crossings"):
        for size in canvases:
            for n in counts:
                pts = make_inputs(kind, n, size)
                weight = torch.rand(n, *size, generator=torch.Generator().manual_seed(1))
                best = {}
                for name, impl in (("kernel", kern), ("torch", tpath)):
                    run_once(impl, kind, pts, size, weight)
                    best[name] = min(run_once(impl, kind, pts, size, weight)[1] for _ in range(repeat))
                ink = band_pixels(kind, pts, size)
                rows.append([kind, n, f"{size[0]}x{size[1]}", ink, f"{1e3 * best['kernel']:.2f}",
                             f"{1e9 * best['kernel'] / max(ink, 1):.0f}", f"{1e3 * best['torch']:.2f}",
                             f"{1e9 * best['torch'] / max(ink, 1):.0f}", f"{best['torch'] / best['kernel']:.1f}x"])
                print(fmt_row(rows[-1]), flush=True)
    return table(["case", "N", "H x W", "band px", "kernel ms", "kernel ns / band px", "torch ms",
                  "torch ns / band px", "torch / kernel"], rows)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the kernel table's main cases and the targets")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (cuda: the torch path against dense only)")
    parser.add_argument("--repeat", type=int, default=0, help="timed runs per case (default 9, quick 5)")
    parser.add_argument("--output", default=str(RESULTS), help="markdown results file")
    parser.add_argument("--omp-wait-policy", default="env", choices=["env", "active", "passive", "ACTIVE", "PASSIVE"],
                        help="OpenMP wait policy of the measuring processes (default: the environment's / "
                             "OpenMP's default; 'passive' helps the torch path on a loaded machine)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        spec = json.loads(args.child)
        print(json.dumps(interleaved_child(spec) if spec.get("interleaved") else measure_child(spec)))
        return 0
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is available")
    repeat = args.repeat or (5 if args.quick else 7)
    t_start = time.time()
    sections = []
    max_diffs = []
    if args.device == "cpu":
        cases = [("loss lines", "lines", 200, (256, 128), True), ("matching lines", "lines", 1200, (128, 64), False)]
        if not args.quick:
            cases += [("loss rings", "crossings", 200, (256, 128), True),
                      ("matching rings", "crossings", 1200, (128, 64), False),
                      ("loss lines", "lines", 50, (256, 128), True)]
        kt, tt = kernel_table(args, repeat, cases, max_diffs)
        sections += [("Kernel vs torch path vs a fused single-pass kernel", kt), ("A second thread", tt)]
    sections.append(("Against the dense baseline", target_table(args, repeat, 1 if args.quick else 2)))
    sections.append(("Memory, 200 elements, fwd+bwd", memory_table(args)))
    if args.device == "cpu":
        sections.append(("Scaling (cost follows the ink), fwd+bwd, 1 thread", scaling_table(args, repeat)))
    cmd = "python benchmarks/render_speed.py " + " ".join(argv if argv is not None else sys.argv[1:])
    dev = args.device + (f" ({torch.cuda.get_device_name()})" if args.device.startswith("cuda") else "")
    load = os.getloadavg()
    check = (f"In the kernel table the three implementations run interleaved in one process per row; their "
             f"values agree to {max(max_diffs):.1e} (max abs difference from the kernel's, all rows).\n\n"
             ) if max_diffs else ""
    body = "\n\n".join(f"## {title}\n\n{text}" for title, text in sections)
    text = f"""# render speed: fused kernel, torch path, fused reference kernel, dense baseline

Command: `{cmd.strip()}`

Machine: {cpu_name()}, {os.cpu_count()} logical cores, python {sys.version.split()[0]}, torch {torch.__version__},
numba {numba.__version__}, device {dev}, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset (OpenMP default)')}. Load average at the end: {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}
(the machine is shared: timings are best-of-{repeat} runs and noisy). Total time {time.time() - t_start:.0f} s.

float32. `kernel`: geomap's fused CPU kernel; `torch`: geomap's torch path; `fused`: the fused
single-pass reference kernel of this script; `dense`: the dense autograd reference. fwd+bwd is
`out.backward(weight)`; no-grad the values only. Peak MB: extra peak memory of one call in a fresh
process, output included.

{check}{body}
"""
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print()
    print(text)
    print(f"written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
