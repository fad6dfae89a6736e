"""Speed and memory of geomap's soft rasterizers against the dense autograd baseline.

Forward + backward, float32. The baseline is the obviously-correct dense implementation of
geomap.render.reference (batched_polylines / batched_polygons): every pixel against every segment with
plain autograd, i.e. an ``(N, H*W, S)`` distance tensor. Cases (issue 2, section 5):

- ``lines``: N polylines x 20 points, random walks of 8 px steps (target: 50 at 256 x 128,
  >= 200x faster than the baseline);
- ``crossings``: N rings of 20 points around 40 x 20 px boxes with 0.5 px noise, as a model
  predicts them (target: 20 at 256 x 128, >= 100x faster);
- memory: extra peak memory of forward + backward for 200 elements, as a multiple of the output
  tensor (target <= 10x);
- scaling: canvases 64x32 .. 512x256 and 10 .. 400 elements; ``band px`` is the ink (the
  number of (element, pixel) pairs within reach), the cost should follow it.

``--omp-wait-policy`` (default ``env``: OpenMP's own default or the environment's
``OMP_WAIT_POLICY``) sets the OpenMP wait policy of the measuring processes. Timing: best of ``--repeat`` runs (the machine may be shared; the best run is the least
disturbed), ``torch.set_num_threads(--threads)``. Memory: every measured case runs in a fresh
subprocess; on CPU the extra peak is the resident set's high-water mark (``VmHWM`` of
``/proc/self/status``, reset to the current resident set through ``/proc/self/clear_refs``
just before the call) minus the resident set before the call (inputs built, one small
warm-up done); ``ru_maxrss`` where that is unavailable. On CUDA: ``max_memory_allocated`` growth.
The output tensor itself is included in the extra peak.

Usage::

    python benchmarks/render_speed.py --quick          # < 1 min: the targets
    python benchmarks/render_speed.py                  # + the scaling grid
    python benchmarks/render_speed.py --device cuda
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

# OpenMP's wait policy matters for the sparse renderer's ~150 mid-size ops at 2 threads:
# measured on this 2-core machine, idle: ACTIVE (OpenMP's default) 8.3 ms, PASSIVE 15.9 ms for
# 50 lines at 256 x 128; at load ~3 the spinning workers steal the main thread's core and
# ACTIVE became ~20x slower, where PASSIVE helps. It must be set before torch loads OpenMP, so
# `--omp-wait-policy` is applied here, ahead of the import (and inherited by the children).
if "--omp-wait-policy" in sys.argv[:-1]:
    _policy = sys.argv[sys.argv.index("--omp-wait-policy") + 1].upper()
    if _policy in ("ACTIVE", "PASSIVE"):
        os.environ["OMP_WAIT_POLICY"] = _policy

import torch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "render_speed.md"


def load_reference():
    from geomap.render import reference

    return reference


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


def run_once(impl, kind, pts, size, weight):
    """Forward + backward once; returns (output, seconds)."""
    x = pts.detach().clone().requires_grad_(True)
    sync = torch.cuda.synchronize if pts.is_cuda else (lambda: None)
    sync()
    t0 = time.perf_counter()
    out = impl(kind, x, size)
    out.backward(weight)
    sync()
    return out, time.perf_counter() - t0


def implementation(name):
    if name == "ours":
        from geomap.render import soft_polygon, soft_polyline

        return lambda kind, x, size: (soft_polyline(x, size) if kind == "lines" else soft_polygon(x, size))
    ref = load_reference()
    return lambda kind, x, size: (ref.batched_polylines(x, size) if kind == "lines"
                                  else ref.batched_polygons(x, size))


def band_pixels(kind, pts, size):
    """Number of (element, pixel) pairs within reach (the ink), from the saved backward state."""
    from geomap.render import soft as S

    n = pts.shape[0]
    lengths = torch.full((n,), pts.shape[1], dtype=torch.long, device=pts.device)
    is_poly = torch.full((n,), kind != "lines", dtype=torch.bool, device=pts.device)
    _, saved = S._forward(pts.detach(), lengths, is_poly, size, 2.0, 4.0, True, True)
    return int(saved[0].numel())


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
    size = tuple(spec["size"])
    impl = implementation(spec["impl"])
    pts = make_inputs(spec["kind"], spec["n"], size).to(dev)
    weight = torch.rand(spec["n"], *size, generator=torch.Generator().manual_seed(1)).to(dev)
    # a tiny warm-up so that lazy initialisation is not counted
    run_once(impl, spec["kind"], make_inputs(spec["kind"], 2, (16, 16)).to(dev), (16, 16),
             torch.ones(2, 16, 16, device=dev))
    if dev.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        before = torch.cuda.memory_allocated()
        out, first = run_once(impl, spec["kind"], pts, size, weight)
        extra = torch.cuda.max_memory_allocated() - before
    else:
        # VmHWM reset to the current RSS just before the call, read just after it; where that is
        # not possible, fall back to ru_maxrss (which can hide the call's peak below an older one)
        before = _status_bytes("VmRSS")
        if _reset_peak():
            out, first = run_once(impl, spec["kind"], pts, size, weight)
            extra = _status_bytes("VmHWM") - before
        else:
            out, first = run_once(impl, spec["kind"], pts, size, weight)
            extra = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - before
    times = [first]  # the measured call counts as a timed run too
    out_bytes = out.numel() * out.element_size()
    del out
    for _ in range(spec["repeat"] - 1):
        out, dt = run_once(impl, spec["kind"], pts, size, weight)
        times.append(dt)
    return {"best_s": min(times), "median_s": sorted(times)[len(times) // 2], "extra_bytes": int(extra),
            "out_bytes": out_bytes}


def measure(impl, kind, n, size, args, repeat):
    spec = {"impl": impl, "kind": kind, "n": n, "size": list(size), "device": args.device,
            "threads": args.threads, "repeat": repeat}
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
    res = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True,
                         env=env, cwd=str(ROOT))
    if res.returncode != 0:
        raise RuntimeError(f"child failed for {spec}:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def dense_bytes(n, size, segments):
    """Rough size of the baseline's largest intermediates: (N, H*W, S, 2) float32 tensors."""
    return n * size[0] * size[1] * segments * 4 * 2 * 4


# ----------------------------------------------------------------------------------------
# tables
# ----------------------------------------------------------------------------------------
def fmt_row(cells):
    return "| " + " | ".join(str(c) for c in cells) + " |"


def table(header, rows):
    lines = [fmt_row(header), fmt_row(["---"] * len(header))] + [fmt_row(r) for r in rows]
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="targets only (< 1 minute)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    parser.add_argument("--repeat", type=int, default=0, help="timed runs per case (default 7, quick 5)")
    parser.add_argument("--baseline-limit-gb", type=float, default=3.0,
                        help="skip the dense baseline where its intermediates would exceed this")
    parser.add_argument("--output", default=str(RESULTS), help="markdown results file")
    parser.add_argument("--omp-wait-policy", default="env", choices=["env", "active", "passive", "ACTIVE", "PASSIVE"],
                        help="OpenMP wait policy of the measuring processes (default: the environment's / "
                             "OpenMP's default; 'passive' helps on a loaded machine)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(measure_child(json.loads(args.child))))
        return 0
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device is available")
    repeat = args.repeat or (7 if args.quick else 9)
    base_repeat = 1 if args.quick else 2
    t_start = time.time()
    mb = 1 / 2**20

    # --- the targets ---------------------------------------------------------------------
    rows = []
    targets = [("lines", 50, (256, 128), 200), ("crossings", 20, (256, 128), 100)]
    for kind, n, size, target in targets:
        ours = measure("ours", kind, n, size, args, repeat)
        base = measure("dense", kind, n, size, args, base_repeat)
        ratio = base["best_s"] / ours["best_s"]
        rows.append([kind, n, f"{size[0]}x{size[1]}", f"{1e3 * base['best_s']:.0f}", f"{base['extra_bytes'] * mb:.0f}",
                     f"{1e3 * ours['best_s']:.2f}", f"{1e3 * ours['median_s']:.2f}", f"{ours['extra_bytes'] * mb:.1f}",
                     f"{ratio:.0f}x", f">= {target}x", "yes" if ratio >= target else "NO"])
        print(table(["case", "N", "H x W", "baseline ms", "baseline peak MB", "ours ms (best)", "ours ms (median)",
                     "ours peak MB", "speed-up", "target", "met"], rows[-1:]).splitlines()[-1], flush=True)
    target_table = table(["case", "N", "H x W", "baseline ms", "baseline peak MB", "ours ms (best)", "ours ms (median)",
                          "ours peak MB", "speed-up", "target", "met"], rows)

    # --- memory for 200 elements -----------------------------------------------------------
    mem_rows = []
    for kind in ("lines", "crossings"):
        r = measure("ours", kind, 200, (256, 128), args, 1)
        mult = r["extra_bytes"] / r["out_bytes"]
        mem_rows.append([kind, 200, "256x128", f"{r['out_bytes'] * mb:.1f}", f"{r['extra_bytes'] * mb:.1f}",
                         f"{mult:.2f}x", "<= 10x", "yes" if mult <= 10 else "NO"])
        print(fmt_row(mem_rows[-1]), flush=True)
    mem_table = table(["case", "N", "H x W", "output MB", "extra peak MB", "extra / output", "target", "met"], mem_rows)

    # --- scaling (in this process; peak memory per case in a fresh process unless --quick) ---
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    if args.quick:
        canvases = [(64, 32), (256, 128), (512, 256)]
        counts = [10, 100, 400]
        kinds = ("lines",)
    else:
        canvases = [(64, 32), (128, 64), (256, 128), (512, 256)]
        counts = [10, 50, 100, 200, 400]
        kinds = ("lines", "crossings")
    ours_impl = implementation("ours")
    scale_rows = []
    for kind in kinds:
        for size in canvases:
            for n in counts:
                pts = make_inputs(kind, n, size).to(dev)
                weight = torch.rand(n, *size, generator=torch.Generator().manual_seed(1)).to(dev)
                run_once(ours_impl, kind, pts, size, weight)  # warm-up
                best = min(run_once(ours_impl, kind, pts, size, weight)[1] for _ in range(repeat))
                ink = band_pixels(kind, pts, size)
                peak = "-" if args.quick else f"{measure('ours', kind, n, size, args, 1)['extra_bytes'] * mb:.1f}"
                if not args.quick and dense_bytes(n, size, 19 if kind == "lines" else 20) <= args.baseline_limit_gb * 2**30:
                    base = measure("dense", kind, n, size, args, 1)
                    bms, ratio = f"{1e3 * base['best_s']:.0f}", f"{base['best_s'] / best:.0f}x"
                else:
                    bms, ratio = "-", "-"
                scale_rows.append([kind, n, f"{size[0]}x{size[1]}", ink, f"{1e3 * best:.2f}",
                                   f"{1e6 * best / max(ink, 1):.3f}", peak, bms, ratio])
                print(fmt_row(scale_rows[-1]), flush=True)
    scale_table = table(["case", "N", "H x W", "band px (ink)", "ours ms", "us / band px", "ours peak MB",
                         "baseline ms", "speed-up"], scale_rows)

    cmd = "python benchmarks/render_speed.py " + " ".join(argv if argv is not None else sys.argv[1:])
    machine = (f"{platform.platform()}, {platform.processor() or platform.machine()}, {os.cpu_count()} logical cores, "
               f"python {platform.python_version()}, torch {torch.__version__}, {args.threads} torch threads, "
               f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset (OpenMP default)')}, "
               f"device {args.device}" + (f" ({torch.cuda.get_device_name()})" if args.device.startswith("cuda") else ""))
    load = os.getloadavg()
    text = f"""# render speed: soft rasterizers vs the dense autograd baseline

Command: `{cmd.strip()}`

Machine: {machine}. Load average at the end: {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}
(the machine may be shared: timings are best-of-runs and noisy). Total time {time.time() - t_start:.0f} s.

Forward + backward, float32, `out.backward(weight)`. Baseline: the dense reference of the tests
(every pixel x every segment, plain autograd). Peak MB: extra peak memory of one forward + backward
in a fresh process (CPU: resident-set high-water mark `VmHWM`, reset just before the call, minus
the resident set before it; CUDA: `max_memory_allocated` growth), output included.

## Targets (issue 2, section 5)

{target_table}

## Memory, 200 elements

{mem_table}

## Scaling (cost follows the ink)

{scale_table}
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
