"""A prepared GPU check: what can only be measured on CUDA, in one script of a few minutes.

1. Renderer values and gradients on CUDA (float32, float64; squared and Euclidean ``D``; both
   ``line_grad`` modes; a mixed, padded batch with lines, rings, one-point and empty elements)
   against the CPU float64 result of the fused kernel, for the torch path and the Triton kernel
   (``backend="triton"``, where triton imports), and the CPU kernel against the CPU torch path.
2. Speed on CUDA of the torch path, the Triton kernel and the dense formula (every pixel x every
   segment), fwd+bwd and no-grad, next to the CPU kernel on the same inputs. (Parts 3 and 4 use
   ``backend="auto"``, which is the Triton kernel on CUDA where triton imports.)
3. fp16 / bf16 autocast: the rendered dice loss (``geomap.model.losses.dice_loss``) under
   ``torch.autocast`` against float32, and half-precision points through the renderer.
4. One MapTR-tiny-sized training step per recipe (``maptr``, ``mapvr``): the ``maptr_tiny``
   preset (ResNet-50 with MapTR's frozen stages and FPN, GKT lifting), 200 x 100 BEV, 6 cameras
   at 450 x 800, batch 4, AMP as in
   training; median step time, the criterion's forward + backward on its own (the rendered terms'
   overhead is mapvr minus maptr over the maptr step; the paper reports +11 % on an A100), and
   the peak CUDA memory.

Writes ``benchmarks/results/device_check.md`` (``--output``). On a machine without CUDA it says
so, writes nothing and exits 0. ``--smoke`` runs every part on the CPU at toy sizes (to check the
script itself; nothing is written unless ``--output`` is given).

    python benchmarks/device_check.py [--steps 8] [--output benchmarks/results/device_check.md]
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "device_check.md"
F32, F64 = torch.float32, torch.float64


def fmt_row(cells):
    return "| " + " | ".join(str(c) for c in cells) + " |"


def table(header, rows):
    return "\n".join([fmt_row(header), fmt_row(["---"] * len(header))] + [fmt_row(r) for r in rows])


def timed(fn, dev, repeat):
    """Median and best seconds of ``fn()`` over ``repeat`` runs after one warm-up."""
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    fn()
    sync()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        sync()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts)


# ----------------------------------------------------------------------------------------
# 1. values and gradients
# ----------------------------------------------------------------------------------------
def mixed_batch(size, n, p, seed=0):
    """Lines and rings (some off the canvas), labels, lengths with padding, 0 and 1 points."""
    h, w = size
    g = torch.Generator().manual_seed(seed)
    start = torch.rand(n, 1, 2, generator=g, dtype=F64) * torch.tensor([w + 20.0, h + 20.0], dtype=F64) - 10
    ang = torch.rand(n, 1, 1, generator=g, dtype=F64) * 2 * math.pi + torch.cumsum(
        torch.randn(n, p, 1, generator=g, dtype=F64) * 0.5, 1)
    lines = start + torch.cumsum(torch.cat([torch.cos(ang), torch.sin(ang)], -1) * 5.0, 1)
    c = torch.rand(n, 1, 2, generator=g, dtype=F64) * torch.tensor([w, h], dtype=F64)
    a = torch.linspace(0, 2 * math.pi, p + 1, dtype=F64)[:-1] + torch.rand(n, p, generator=g, dtype=F64) * 0.3
    rad = (4 + 8 * torch.rand(n, 1, generator=g, dtype=F64)) * (1 - 0.6 * torch.rand(n, p, generator=g, dtype=F64))
    rings = c + torch.stack([torch.cos(a), torch.sin(a)], -1) * rad[..., None]
    pts = torch.cat([lines, rings])
    labels = torch.tensor(([0, 2] * n)[:n] + [1] * n)
    lengths = torch.randint(0, p + 1, (2 * n,), generator=g)
    lengths[0], lengths[1], lengths[n] = 1, 0, p
    return pts, labels, lengths


def render_grad(pts, labels, lengths, size, weight, squared, line_grad, backend="auto"):
    from geomap.render import render_elements

    x = pts.clone().requires_grad_(True)
    out = render_elements(x, labels, size, lengths=lengths, squared=squared, line_grad=line_grad, backend=backend)
    (g,) = torch.autograd.grad((out * weight).sum(), x)
    return out.detach(), g


def triton_backend(dev):
    """``"triton"`` where the Triton kernel can render tensors on ``dev`` (triton imports: compiled
    on CUDA; on CPU only under its interpreter), else ``None``; a failure to import it is printed."""
    from geomap.render import soft

    try:
        soft._check_backend("triton", dev)
        return "triton"
    except (RuntimeError, ValueError) as e:
        print(f"device_check: no triton backend here ({e})", flush=True)
        return None


def check_values(dev, size, n, p):
    tri = triton_backend(dev)
    backends = ["torch"] + ([tri] if tri else [])
    pts, labels, lengths = mixed_batch(size, n, p)
    weight = torch.rand(labels.numel(), *size, generator=torch.Generator().manual_seed(1), dtype=F64)
    rows, ok = [], True
    for squared in (True, False):
        for lg in ("exact", "public"):
            ref_out, ref_g = render_grad(pts, labels, lengths, size, weight, squared, lg, "kernel")
            t_out, t_g = render_grad(pts, labels, lengths, size, weight, squared, lg, "torch")
            scale = max(1.0, float(ref_g.abs().max()))
            cases = [("CPU torch path, float64", t_out, t_g, 1e-10)]
            for dtype in (F64, F32):
                for backend in backends:
                    out, g = render_grad(pts.to(dtype).to(dev), labels.to(dev), lengths.to(dev), size,
                                         weight.to(dtype).to(dev), squared, lg, backend)
                    cases.append((f"{dev.type} {backend} {str(dtype).replace('torch.', '')}", out.cpu().double(),
                                  g.cpu().double(), 1e-10 if dtype == F64 else 1e-4))
            for name, out, g, tol in cases:
                dv = float((out - ref_out).abs().max())
                dg = float((g - ref_g).abs().max()) / scale
                # float32 in Euclidean D: the gradient direction e / |e| is rough near D = 0
                gtol = tol if (squared or tol < 1e-6) else 1e-2
                good = dv <= tol and dg <= gtol
                ok &= good
                rows.append([name, "squared" if squared else "Euclidean", lg, f"{dv:.1e}", f"{dg:.1e}",
                             f"{tol:.0e} / {gtol:.0e}", "yes" if good else "NO"])
    text = table(["vs CPU kernel float64", "D", "line_grad", "max |value diff|", "max |grad diff| / max |grad|",
                  "tolerance (value / grad)", "pass"], rows)
    return text, ok


# ----------------------------------------------------------------------------------------
# 2. speed
# ----------------------------------------------------------------------------------------
def speed(dev, cases, repeat):
    from geomap.render import soft_polygon, soft_polyline
    from render_speed import dense_impl

    rows = []
    for label, kind, n, size, grad, dense_ok in cases:
        g = torch.Generator().manual_seed(0)
        h, w = size
        if kind == "lines":
            start = torch.rand(n, 1, 2, generator=g) * torch.tensor([w, h], dtype=F32)
            ang = torch.rand(n, 1, 1, generator=g) * 6.28 + torch.cumsum(torch.randn(n, 20, 1, generator=g) * 0.3, 1)
            pts = start + torch.cumsum(torch.cat([torch.cos(ang), torch.sin(ang)], -1) * 8.0, 1)
        else:
            c = torch.rand(n, 1, 2, generator=g) * torch.tensor([w, h], dtype=F32)
            a = torch.linspace(0, 6.28, 21)[:-1]
            pts = c + torch.stack([20 * torch.cos(a), 10 * torch.sin(a)], -1) + 0.5 * torch.randn(n, 20, 2, generator=g)
        fast = soft_polyline if kind == "lines" else soft_polygon
        dense = dense_impl()[0 if kind == "lines" else 1]
        weight = torch.rand(n, *size, generator=g)

        def runner(fn, device, **kw):
            x0, wt = pts.to(device), weight.to(device)

            def run():
                if grad:
                    x = x0.clone().requires_grad_(True)
                    fn(x, size, **kw).backward(wt)
                else:
                    with torch.no_grad():
                        fn(x0, size, **kw)
            return run

        t_fast = timed(runner(fast, dev, backend="torch"), dev, repeat)[1]
        tri = triton_backend(dev)
        t_tri = timed(runner(fast, dev, backend=tri), dev, repeat)[1] if tri else None
        t_cpu = timed(runner(fast, torch.device("cpu"), backend="kernel"), torch.device("cpu"), max(3, repeat // 3))[1]
        if dense_ok:
            if dev.type == "cuda":
                torch.cuda.reset_peak_memory_stats()
            t_dense = timed(runner(dense, dev), dev, max(2, repeat // 4))[1]
            dense_ms, ratio = f"{1e3 * t_dense:.2f}", f"{t_dense / t_fast:.0f}x"
        else:
            dense_ms, ratio = "- (too large)", "-"
        tri_ms, tri_ratio = (f"{1e3 * t_tri:.2f}", f"{t_fast / t_tri:.2f}x") if t_tri else ("-", "-")
        rows.append([label, n, f"{h}x{w}", "fwd+bwd" if grad else "no-grad", f"{1e3 * t_fast:.2f}", tri_ms, tri_ratio,
                     dense_ms, ratio, f"{1e3 * t_cpu:.2f}"])
        print(fmt_row(rows[-1]), flush=True)
    return table(["case", "N", "H x W", "mode", f"torch path on {dev.type} ms", f"triton on {dev.type} ms",
                  "torch path / triton", f"dense on {dev.type} ms", "dense / torch path", "CPU kernel ms (1 thread)"],
                 rows)


# ----------------------------------------------------------------------------------------
# 3. autocast
# ----------------------------------------------------------------------------------------
def autocast_check(dev, size, n, p):
    from geomap.model.losses import dice_loss
    from geomap.render import render_elements

    pts, labels, lengths = mixed_batch(size, n, p, seed=3)
    pts, labels, lengths = pts.float().to(dev), labels.to(dev), lengths.to(dev)
    with torch.no_grad():
        gt = render_elements(pts + 0.7, labels, size, lengths=lengths)

    def loss_and_grad(dtype, half_points):
        x = (pts.to(dtype) if half_points else pts).clone().requires_grad_(True)
        ctx = torch.autocast(dev.type, dtype=dtype) if dtype != F32 else torch.autocast(dev.type, enabled=False)
        with ctx:
            masks = render_elements(x, labels, size, lengths=lengths)
            loss = dice_loss(masks, gt.to(masks.dtype)).sum()
        (g,) = torch.autograd.grad(loss, x)
        return masks.dtype, loss.dtype, float(loss.detach()), g.float()

    _, _, l32, g32 = loss_and_grad(F32, False)
    rows, ok = [], True
    for dtype in (torch.float16, torch.bfloat16):
        for half_points in (False, True):
            mdt, ldt, lv, g = loss_and_grad(dtype, half_points)
            rel_l = abs(lv - l32) / max(abs(l32), 1e-12)
            rel_g = float((g - g32).abs().max()) / max(float(g32.abs().max()), 1e-12)
            tol = 1e-5 if not half_points else (2e-2 if dtype == torch.float16 else 1e-1)
            good = math.isfinite(lv) and bool(torch.isfinite(g).all()) and rel_l <= tol
            ok &= good
            rows.append([str(dtype).replace("torch.", ""), "half" if half_points else "float32",
                         str(mdt).replace("torch.", ""), str(ldt).replace("torch.", ""), f"{lv:.6f}", f"{l32:.6f}",
                         f"{rel_l:.1e}", f"{rel_g:.1e}", "yes" if good else "NO"])
    text = table(["autocast", "points", "mask dtype", "loss dtype", "dice loss", "float32 loss", "rel. loss diff",
                  "max grad diff / max grad", "finite and close"], rows)
    return text, ok


# ----------------------------------------------------------------------------------------
# 4. training steps
# ----------------------------------------------------------------------------------------
def train_steps(dev, recipe, steps, smoke):
    from geomap.engine.config import TrainConfig
    from geomap.engine.stream import collate_train
    from geomap.engine.train import Trainer
    from _timing import criterion_backward_times

    batch = 1 if smoke else 4
    over = [f"recipe.name={recipe}", f"device={dev.type}", "out_dir=/tmp/geomap_device_check",
            f"train.batch_size={batch}", "train.steps=1000", f"data.train_frames={batch}", "train.amp=true",
            "model.preset=" + ("tiny" if smoke else "maptr_tiny"), "data.input=camera",
            "data.image_size=" + ("[48, 80]" if smoke else "[450, 800]"),
            "data.input_size=" + ("[64, 32]" if smoke else "[200, 100]")]
    cfg = TrainConfig.from_dict({}, over)
    tr = Trainer(cfg, progress=False)
    inputs, targets = collate_train([tr.train_set[(k, k)] for k in range(batch)])
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    for _ in range(2):
        tr.train_step(inputs, targets)
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    step_s = []
    for _ in range(steps):
        sync()
        t0 = time.perf_counter()
        tr.train_step(inputs, targets)
        sync()
        step_s.append(time.perf_counter() - t0)
    with torch.no_grad():
        with torch.autocast("cuda", dtype=torch.float16, enabled=tr.use_amp):
            out = tr.net({k: v.to(tr.device) for k, v in inputs.items()})
        out = {k: (v.float() if torch.is_tensor(v) else [x.float() for x in v]) for k, v in out.items()}
    crit_s = criterion_backward_times(tr.criterion, out, tr._targets_to_device(targets), steps, sync)
    peak = torch.cuda.max_memory_allocated() / 2**20 if dev.type == "cuda" else float("nan")
    params = sum(p.numel() for p in tr.net.parameters())
    del tr
    if dev.type == "cuda":
        torch.cuda.empty_cache()
    return {"step": statistics.median(step_s), "crit": statistics.median(crit_s), "peak": peak, "params": params,
            "batch": batch}


def training_table(dev, steps, smoke):
    res = {}
    for recipe in ("maptr", "mapvr"):
        res[recipe] = train_steps(dev, recipe, steps, smoke)
        print(recipe, res[recipe], flush=True)
    a, b = res["maptr"], res["mapvr"]
    rows = [[r, f"{res[r]['params'] / 1e6:.1f} M", res[r]["batch"], f"{1e3 * res[r]['step']:.1f}",
             f"{1e3 * res[r]['crit']:.1f}", f"{res[r]['peak']:.0f}"] for r in ("maptr", "mapvr")]
    added = b["crit"] - a["crit"]
    verdict = (f"Rendered terms' overhead (criterion fwd+bwd, mapvr minus maptr, over the maptr step): "
               f"{1e3 * added:.1f} ms = {100 * added / a['step']:+.1f} %; whole steps differ by "
               f"{100 * (b['step'] / a['step'] - 1):+.1f} % (the paper: +11 % on an A100).")
    return table(["recipe", "parameters", "batch", "step ms (median)", "criterion fwd+bwd ms (median)",
                  "peak CUDA MB"], rows) + "\n\n" + verdict


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=8, help="measured training steps per recipe")
    ap.add_argument("--repeat", type=int, default=20, help="timed renders per speed case")
    ap.add_argument("--output", default=None, help=f"markdown results (default {RESULTS.relative_to(ROOT)}; "
                                                   "with --smoke: none)")
    ap.add_argument("--smoke", action="store_true", help="every part on the CPU at toy sizes (a check of the script)")
    args = ap.parse_args(argv)
    if not args.smoke and not torch.cuda.is_available():
        print("device_check: found no CUDA device (torch.cuda.is_available() is False): nothing to measure, "
              "nothing written.")
        return 0
    t_start = time.time()
    torch.manual_seed(0)
    dev = torch.device("cpu") if args.smoke else torch.device("cuda")
    size, n, p = ((24, 20), 4, 6) if args.smoke else ((200, 100), 48, 20)
    sections, all_ok = [], True
    text, ok = check_values(dev, size, n, p)
    print(text, flush=True)
    sections.append(("Values and gradients", text))
    all_ok &= ok
    cases = ([("loss lines", "lines", 8, (32, 16), True, True), ("matching lines", "lines", 30, (16, 8), False, True)]
             if args.smoke else
             [("targets: lines", "lines", 50, (256, 128), True, True),
              ("targets: crossings", "crossings", 20, (256, 128), True, True),
              ("loss lines", "lines", 200, (256, 128), True, True),
              ("loss crossings", "crossings", 200, (256, 128), True, True),
              ("matching lines", "lines", 1200, (128, 64), False, True),
              ("matching lines, large", "lines", 4000, (200, 100), False, False)])
    sections.append(("Speed", speed(dev, cases, 3 if args.smoke else args.repeat)))
    text, ok = autocast_check(dev, size, n, p)
    print(text, flush=True)
    sections.append(("Autocast (fp16 / bf16) of the rendered dice loss", text))
    all_ok &= ok
    sections.append(("One MapTR-tiny-sized training step per recipe",
                     training_table(dev, 2 if args.smoke else args.steps, args.smoke)))
    name = torch.cuda.get_device_name() if dev.type == "cuda" else "CPU (smoke run, toy sizes)"
    body = "\n\n".join(f"## {t}\n\n{s}" for t, s in sections)
    text = f"""# device check ({name})

Command: `python benchmarks/device_check.py {' '.join(argv if argv is not None else sys.argv[1:])}`

Device: {name}; torch {torch.__version__}, CUDA {torch.version.cuda}; {os.cpu_count()} CPU cores.
All correctness checks passed: {'yes' if all_ok else 'NO'}. Total time {time.time() - t_start:.0f} s.

{body}
"""
    print(text)
    out = args.output if args.output is not None else (None if args.smoke else str(RESULTS))
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text)
        print(f"written to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
