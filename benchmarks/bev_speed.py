"""Speed and memory of geomap.sim's camera rendering and geomap.bev's ground lifting for one frame.

Cases (the target: rendering and lifting 6 views of 448 x 800 for one frame in well under a
second on one core), nuScenes rig at 448 x 800, BEV canvas 600 x 300 (0.1 m) over the default
60 m x 30 m range, float32:

- ``render_ground``: BEV texture -> 6 camera images. Baseline: OpenCV ``cv2.warpPerspective``
  per camera with the same homographies (and the same visibility mask), ours: kornia
  ``warp_perspective`` batched over the cameras.
- ``lift_to_bev``: 6 images -> BEV with masked-mean fusion. Baselines: OpenCV per camera (with
  the same visibility mask as ours), and the dense reference of the tests (every BEV cell projected with ``CameraRig.project`` and
  sampled by an explicit bilinear gather).
- ``FeatureLifter`` forward + backward at model size (6 cameras, 64 channels at stride 16,
  BEV 200 x 100, 4 heights). Baseline: the same projection, then a Python loop over cameras and
  heights (one ``grid_sample`` per pair).
- ``relief_hits``: where the rays of six 64 x 112 views (the camera study's size) meet a
  relief with two raised sidewalk strips. Baseline: the same march without the surface bound
  (every ray from the first sample, sky rays to the end); ours: only the samples where a ray
  can be below the bound. The hits are identical (tested bit for bit).
- ``frame``: ``paint_bev`` + ``render_views`` (sky, boxes, noise) + ``lift_to_bev``, the full
  one-frame cost of ``geomap views`` without PNG writing, compared with the 1 s budget.

Timing: best of ``--repeat`` runs, wall clock and process CPU time (the machine may be
shared: the best run is the least disturbed, and single-thread CPU time is the one-core cost) with ``torch.set_num_threads(--threads)`` and ``cv2.setNumThreads(--threads)``.
Memory: every measured case runs in a fresh subprocess; the extra peak is the growth of the
resident set's high-water mark (``ru_maxrss``) during the first call over the resident set just
before it (inputs built); later calls reuse freed pages, so they are timed but not measured.

Usage::

    python benchmarks/bev_speed.py            # writes benchmarks/results/bev_speed.md
    python benchmarks/bev_speed.py --repeat 3 --no-write
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

from _machine import cpu_name

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "bev_speed.md"
IMAGE = (448, 800)
CANVAS = (600, 300)
RELIEF_IMAGE = (64, 112)  # the camera study's views (configs/camera_cpu.yaml)


def _rss_mib() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def _maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _frame():
    from geomap.data import MapElement, MapFrame

    try:
        from geomap.data import synthetic_frame

        return synthetic_frame(4)
    except ImportError:  # pragma: no cover - the synthetic world is another module
        return MapFrame(gt=[MapElement(0, [[x, -30.0], [x, 30.0]]) for x in (-5.25, -1.75, 1.75, 5.25)]
                        + [MapElement(2, [[-8.0, -30.0], [-8.0, 30.0]]), MapElement(2, [[8.0, -30.0], [8.0, 30.0]]),
                           MapElement(1, [[-8.0, 10.0], [8.0, 10.0], [8.0, 13.0], [-8.0, 13.0]])])


def _relief_case(name, canvas):
    """The relief_hits cases: six views of the camera study's size over a relief with sidewalks."""
    import torch

    from geomap.bev import CameraRig
    from geomap.bev.lift import pixel_rays
    from geomap.sim.relief import GroundRelief, RaisedGround, relief_hits

    small = CameraRig.nuscenes(RELIEF_IMAGE)
    raised = torch.zeros(canvas.size)
    raised[:, 95:105] = raised[:, 195:205] = 0.15  # two sidewalk strips
    relief = RaisedGround(GroundRelief.from_seed(4, 1.0), raised, canvas)
    rays = pixel_rays(small)
    if name == "relief_hits/full":  # no surface bound: every ray marched from the first sample
        class Unbounded:
            height = staticmethod(relief.height)
        return lambda: relief_hits(small, Unbounded(), rays)
    return lambda: relief_hits(small, relief, rays)


def build_case(name):
    """Returns (fn, description) with inputs prepared."""
    import cv2
    import numpy as np
    import torch
    import torch.nn.functional as F

    from geomap.bev import CameraRig, FeatureLifter, ground_homographies, ground_visibility, lift_to_bev, render_ground
    from geomap.sim import paint_bev, render_views
    from geomap.render.canvas import Canvas

    rig = CameraRig.nuscenes(IMAGE)
    canvas = Canvas(height=CANVAS[0], width=CANVAS[1])
    frame = _frame()
    tex = paint_bev(frame, canvas, seed=4)
    hom = ground_homographies(rig, canvas).double().numpy()
    h, w = IMAGE

    if name == "render_ground/ours":
        return lambda: render_ground(tex, rig, canvas)
    if name == "render_ground/opencv":
        tex_np = np.ascontiguousarray(tex.permute(1, 2, 0).numpy())

        def run():
            vis = ground_visibility(rig, canvas).numpy()
            return [cv2.warpPerspective(tex_np, hom[c], (w, h), flags=cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_REPLICATE) * vis[c][..., None] for c in range(6)]
        return run

    images = render_ground(tex, rig, canvas)
    if name == "lift_to_bev/ours":
        return lambda: lift_to_bev(images, rig, canvas)
    if name == "lift_to_bev/opencv":
        imgs_np = [np.ascontiguousarray(images[c].permute(1, 2, 0).numpy()) for c in range(6)]
        inv = [np.linalg.inv(hom[c]) for c in range(6)]

        from geomap.bev.lift import _seen

        def run():
            valid = _seen(ground_homographies(rig, canvas), IMAGE, CANVAS).numpy().astype(np.float32)  # as ours
            acc = np.zeros((*CANVAS, 3), np.float32)
            for c in range(6):
                acc += cv2.warpPerspective(imgs_np[c], inv[c], (CANVAS[1], CANVAS[0]), flags=cv2.INTER_LINEAR,
                                           borderMode=cv2.BORDER_REPLICATE) * valid[c][..., None]
            cnt = valid.sum(0)
            return acc / np.maximum(cnt, 1)[..., None], cnt > 0
        return run
    if name == "lift_to_bev/dense":
        xy = canvas.pixel_centres().reshape(-1, 2)
        pts = torch.cat([xy, torch.zeros_like(xy[:, :1])], 1)

        def run():
            uv, valid = rig.project(pts)
            u = uv[..., 0].clamp(0, w - 1)
            v = uv[..., 1].clamp(0, h - 1)
            u0 = u.floor().long().clamp(max=w - 2)
            v0 = v.floor().long().clamp(max=h - 2)
            au, av = (u - u0)[:, None], (v - v0)[:, None]
            flat = images.reshape(6, 3, -1)

            def g(du, dv):
                return torch.gather(flat, 2, ((v0 + dv) * w + u0 + du)[:, None].expand(-1, 3, -1))
            s = (g(0, 0) * (1 - au) * (1 - av) + g(1, 0) * au * (1 - av) + g(0, 1) * (1 - au) * av
                 + g(1, 1) * au * av)
            wgt = valid[:, None].float()
            return (s * wgt).sum(0) / wgt.sum(0).clamp(min=1)
        return run

    if name.startswith("FeatureLifter"):
        lcanvas = Canvas(height=200, width=100)
        heights = (-1.0, 0.0, 1.0, 2.0)
        lifter = FeatureLifter(lcanvas, heights)
        feats = torch.randn(1, 6, 64, h // 16, w // 16, requires_grad=True)
        k, t = rig.intrinsics[None], rig.cam_to_ego[None]
        if name == "FeatureLifter/ours":
            def run():
                bev, _ = lifter(feats, k, t, IMAGE)
                bev.sum().backward()
            return run
        def run():
            grid, valid = lifter.sampling_grid(k, t, IMAGE)  # the same projection as ours
            num = torch.zeros(1, 64, 200, 100)
            cnt = torch.zeros(1, 1, 200, 100)
            for c in range(6):
                for z in range(len(heights)):
                    s = F.grid_sample(feats[:, c], grid[:, c, z], mode="bilinear", padding_mode="border",
                                      align_corners=False)
                    m = valid[:, c, z, None].float()
                    num = num + s * m
                    cnt = cnt + m
            (num / cnt.clamp(min=1)).sum().backward()
        return run

    if name.startswith("relief_hits"):
        return _relief_case(name, canvas)

    if name == "frame/ours":
        def run():
            out = render_views(frame, rig, canvas, seed=4)
            return lift_to_bev(out["images"], rig, canvas)
        return run
    raise ValueError(name)


def measure(name, repeat, threads):
    import cv2
    import torch

    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    fn = build_case(name)
    rss0 = _rss_mib()
    fn()  # first call: its peak is the memory figure (later calls reuse freed pages)
    peak = max(0.0, _maxrss_mib() - rss0)
    times, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {"name": name, "best_s": min(times), "median_s": sorted(times)[len(times) // 2],
            "cpu_s": min(cpu), "peak_mib": peak}


def run_sub(name, repeat, threads):
    cmd = [sys.executable, __file__, "--child", name, "--repeat", str(repeat), "--threads", str(threads)]
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if out.returncode != 0:
        raise RuntimeError(f"{name}: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


ROWS = [
    ("render_ground 6 x 448 x 800 <- 600 x 300", "render_ground/opencv", "render_ground/ours"),
    ("lift_to_bev 6 x 448 x 800 -> 600 x 300", "lift_to_bev/opencv", "lift_to_bev/ours"),
    ("lift_to_bev (dense reference)", "lift_to_bev/dense", "lift_to_bev/ours"),
    ("FeatureLifter fwd+bwd 6 x 64 x 28 x 50 -> 200 x 100, 4 heights", "FeatureLifter/loop", "FeatureLifter/ours"),
    ("relief_hits 6 x 64 x 112 (camera_cpu's views), relief + sidewalks", "relief_hits/full", "relief_hits/ours"),
    ("frame: paint + render_views + lift_to_bev", None, "frame/ours"),
]


def machine() -> str:
    import cv2
    import kornia
    import torch

    cpu = cpu_name()
    load = os.getloadavg() if hasattr(os, "getloadavg") else ("?",)
    return (f"{platform.system()} {platform.machine()}, {cpu}, {os.cpu_count()} logical cores; "
            f"Python {platform.python_version()}, torch {torch.__version__}, kornia {kornia.__version__}, "
            f"OpenCV {cv2.__version__}; load average at start {load[0]:.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(measure(args.child, args.repeat, args.threads)))
        return 0
    desc = machine()
    header = ("| case | baseline | baseline s | ours s | ratio | baseline CPU s | ours CPU s | CPU ratio | ours peak MiB |\n"
              "|---|---|---|---|---|---|---|---|---|")
    lines = [header]
    print(f"geomap.bev speed, float32, {args.threads} thread(s), best of {args.repeat}\n{desc}\n")
    print(f"{'case':64s} {'baseline':>11s} {'base s':>7s} {'ours s':>7s} {'ratio':>7s} {'base cpu':>8s} "
          f"{'ours cpu':>8s} {'ratio':>7s} {'peak MiB':>8s}")
    for label, base, ours in ROWS:
        o = run_sub(ours, args.repeat, args.threads)
        if base is None:
            bname, bs, bc = "1 s budget", 1.0, 1.0
        else:
            b = run_sub(base, args.repeat, args.threads)
            bname, bs, bc = base.split("/")[1], b["best_s"], b["cpu_s"]
        ratio, cratio = bs / o["best_s"], bc / o["cpu_s"]
        print(f"{label:64s} {bname:>11s} {bs:7.3f} {o['best_s']:7.3f} {ratio:6.2f}x {bc:8.3f} {o['cpu_s']:8.3f} "
              f"{cratio:6.2f}x {o['peak_mib']:8.1f}")
        lines.append(f"| {label} | {bname} | {bs:.3f} | {o['best_s']:.3f} | {ratio:.2f}x | {bc:.3f} | "
                     f"{o['cpu_s']:.3f} | {cratio:.2f}x | {o['peak_mib']:.1f} |")
    if not args.no_write:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(
            "# geomap.bev speed\n\n"
            f"`python benchmarks/bev_speed.py --repeat {args.repeat} --threads {args.threads}`, float32, CPU.\n\n"
            f"Machine: {desc}.\n\n"
            "Times are the best of the repeats, in seconds (wall clock, and CPU time of the process, which on\n"
            "one thread is the one-core cost even when other jobs share the cores); ratio = baseline / ours\n"
            "(> 1: ours is faster; for the frame row, 1 s / ours). Peak = growth of the process's resident-set high-water mark during the\n"
            "first call (fresh subprocess per case, inputs built before; includes one-time lazy allocations).\n"
            "Other jobs on the machine show in the load average above; a load near or above the core count\n"
            "makes the wall-clock times noisy (the CPU times less so).\n\n"
            + "\n".join(lines) + "\n")
        print(f"\nwrote {RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
