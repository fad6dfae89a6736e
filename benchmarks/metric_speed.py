"""``geomap eval raster|chamfer`` against the public evaluators, end to end from the shell.

A synthetic set of map-like frames (default 6,019 frames, the size of nuScenes' validation set:
~12 ground truths and ~40 predictions each: random-walk dividers and boundaries, quadrilateral
crossings; predictions are MapTR-like 20-point perturbed ground truths plus false positives,
random scores) is written once as files, coordinates in centimetres: the toolkit layout
(``FRAMES.json``) and MapTR's submission + ground-truth layout. Each evaluator then runs as a
separate process, timed from start to exit (interpreter start, imports, parsing, computing,
writing its results file):

- ``python -m geomap eval raster FRAMES.json --out R.json --quiet`` (and ``chamfer``), with
  ``--workers 1`` and ``2``;
- the AP_raster toolkit (single process) and MapTR's Chamfer evaluation (2 processes), run as
  published by ``benchmarks/public_evaluators.py`` (see there for the copies it needs).

The public evaluators take minutes per thousand frames; ``--public-frames N`` runs them on the
first N frames and scales their time linearly to the full set (both are per-frame loops), and
geomap is timed on the same N-frame file too, so one row compares equal inputs. Results are
asserted equal (to 1e-12) wherever both ran on the same file. Peak memory is the resident-set
high-water mark of the timed process (its workers not included).

    python benchmarks/metric_speed.py                       # 6,019 frames, public tools on all of them
    python benchmarks/metric_speed.py --public-frames 1000  # public tools on 1,000, scaled
    python benchmarks/metric_speed.py --quick               # 300 frames, public tools on 60
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import public_evaluators
from _machine import cpu_name
from geomap.data import MapElement, MapFrame

ROOT = Path(__file__).resolve().parents[1]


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
# files and timed processes
# ---------------------------------------------------------------------------------------------
NAMES = ("divider", "ped_crossing", "boundary")


def _cm(pts):
    return [[round(float(x), 2), round(float(y), 2)] for x, y in pts]


def write_files(n, folder: Path, seed=0):
    """The toolkit file and MapTR's two files of the first ``n`` generated frames (reused when
    ``folder`` has them)."""
    paths = {"frames": folder / f"frames_{n}.json", "pred": folder / f"maptr_pred_{n}.json",
             "gt": folder / f"maptr_gt_{n}.json"}
    if all(p.is_file() for p in paths.values()):  # written by an earlier run (the frames are seeded)
        return paths
    toolkit, results, gts = [], [], []
    for f in frames(n, seed=seed):
        gt = [{"class": e.class_id, "pts": _cm(e.points)} for e in f.gt]
        dt = [{"class": e.class_id, "pts": _cm(e.points), "score": round(e.score, 4)} for e in f.dt]
        toolkit.append({"gt": gt, "dt": dt, "sample_token": f.sample_token})
        results.append({"sample_token": f.sample_token, "vectors": [
            {"pts": d["pts"], "pts_num": len(d["pts"]), "cls_name": NAMES[d["class"]], "type": d["class"],
             "confidence_level": d["score"]} for d in dt]})
        gts.append({"sample_token": f.sample_token, "vectors": [
            {"pts": g["pts"], "pts_num": len(g["pts"]), "cls_name": NAMES[g["class"]], "type": g["class"]}
            for g in gt]})
    compact = {"separators": (",", ":")}
    paths["frames"].write_text(json.dumps(toolkit, **compact))
    paths["pred"].write_text(json.dumps({"meta": {"use_camera": True}, "results": results}, **compact))
    paths["gt"].write_text(json.dumps({"GTs": gts}, **compact))
    return paths


def _peak_mib(pid, fallback_kib):
    """The process's resident-set high-water mark (``VmHWM``; its workers not included)."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return fallback_kib / 1024


def run_timed(cmd, env=None):
    """Run ``cmd`` as a process: (wall seconds, peak RSS MiB of that process).

    The peak is read from ``/proc`` while the process runs (every 50 ms, and the high-water
    mark only grows): ``wait4``'s ``ru_maxrss`` would include this (large) parent's RSS, which a
    child inherits at fork."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, cwd=ROOT)
    peak = 0.0
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        peak = max(peak, _peak_mib(proc.pid, 0))
        time.sleep(0.05)
    wall = time.perf_counter() - t
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed ({proc.returncode}):\n{err[-2000:]}")
    return wall, peak or usage.ru_maxrss / 1024


def _close(a, b, tol=1e-12):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], tol) for k in a)
    return abs(a - b) <= tol


def _geomap(metric, files, out, workers):
    cmd = [sys.executable, "-m", "geomap", "eval", metric, str(files["frames"]), "--out", str(out), "--quiet",
           "--workers", str(workers)]
    return run_timed(cmd, env={**os.environ, "PYTHONPATH": str(ROOT)})


def _public(metric, files, out):
    script = str(ROOT / "benchmarks" / "public_evaluators.py")
    folder = public_evaluators.PUBLIC / ("toolkit" if metric == "raster" else "maptr")
    env = {**os.environ, "PYTHONPATH": str(folder)}
    if metric == "raster":
        return run_timed([sys.executable, script, "toolkit", str(files["frames"]), str(out)], env=env)
    return run_timed([sys.executable, script, "maptr", str(files["pred"]), str(files["gt"]), str(out),
                      "--nproc", "2"], env=env)


def machine():
    cpu = cpu_name()
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def _write_results(args, argv, rows, n_pub, size):
    """Print the table and write it, with the machine and the command, to ``args.out``."""
    head = ("| metric | baseline | baseline frames | baseline s | baseline MiB | geomap s, same frames (ratio) | "
            f"baseline s, {args.frames} frames | geomap s, --workers 1 (ratio) | geomap s, --workers 2 (ratio) | "
            "geomap MiB (w1) |")
    lines = [head, "|" + "---|" * 10]
    for metric, pname, n, t_pub, m_pub, same, t_fp, ours in rows:
        s_same = f"{same['t']:.2f} ({t_pub / same['t']:.1f}x)" if same else "(same run below)"
        scaled = f"{t_fp:.0f}" + (" (scaled)" if n != args.frames else "")
        lines.append(f"| {metric} | {pname} | {n} | {t_pub:.1f} | {m_pub:.0f} | {s_same} | {scaled} | "
                     f"{ours[1][0]:.2f} ({t_fp / ours[1][0]:.1f}x) | {ours[2][0]:.2f} ({t_fp / ours[2][0]:.1f}x) | "
                     f"{ours[1][1]:.0f} |")
    table = "\n".join(lines)
    print(table)
    load = os.getloadavg()
    text = (f"# metric speed\n\nMachine: {machine()}; load average at the end {load[0]:.1f} / {load[1]:.1f} / "
            f"{load[2]:.1f} (other jobs share the cores, so wall times are noisy).\n"
            f"Command: `python benchmarks/metric_speed.py {' '.join(argv if argv is not None else sys.argv[1:])}`\n\n"
            f"Files: {args.frames} frames, toolkit layout {size:.1f} MB (coordinates in cm); MapTR's layout for "
            "its evaluator. Every time is one process from start to exit, run from the shell (imports, "
            "parsing, computing, writing the results file); results asserted equal to the public "
            "evaluators' to 1e-12 on the same file. Baselines: the public evaluators run as published "
            "(`benchmarks/public_evaluators.py`)" + (f", on the first {n_pub} frames and scaled linearly to "
                                                     f"{args.frames}" if n_pub != args.frames else "") +
            ". AP_Chamfer's compiled loops (numba, used from 800 frames on) were compiled and cached on disk "
            "before the timed runs, as after a first run.\n\n" + table + "\n")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = out.with_suffix(".tmp")
    tmp_out.write_text(text)
    os.replace(tmp_out, out)
    print(f"written {out}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6019, help="frames of the full set (default 6019)")
    ap.add_argument("--public-frames", type=int, default=None,
                    help="frames for the public evaluators (default: all), their time scaled to the full set")
    ap.add_argument("--quick", action="store_true", help="300 frames, public evaluators on 60")
    ap.add_argument("--tmp", default=None, help="folder for the generated files (default: a temporary one)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "metric_speed.md"))
    args = ap.parse_args(argv)
    if args.quick:
        args.frames, args.public_frames = 300, 60
    n_pub = min(args.public_frames or args.frames, args.frames)
    if not public_evaluators.available():
        raise SystemExit("the public evaluators' files are missing: see benchmarks/public_evaluators.py (setup)")
    tmp = Path(args.tmp or tempfile.mkdtemp(prefix="metric_speed_"))
    tmp.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    full = write_files(args.frames, tmp)
    sub = full if n_pub == args.frames else write_files(n_pub, tmp)
    size = full["frames"].stat().st_size / 1e6
    print(f"wrote {args.frames} frames in {time.perf_counter() - t0:.0f} s: {full['frames'].name} {size:.1f} MB, "
          f"MapTR files {full['pred'].stat().st_size / 1e6:.1f} + {full['gt'].stat().st_size / 1e6:.1f} MB", flush=True)
    # AP_Chamfer's compiled loops (numba) are compiled once and cached on disk: do it before timing
    subprocess.run([sys.executable, "-c", "from geomap.metrics._chamfer_kernels import warm; warm()"], check=True,
                   cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    rows = []
    for metric, public_name in (("raster", "AP_raster toolkit, 1 process"), ("chamfer", "MapTR, 2 processes")):
        t_pub, m_pub = _public(metric, sub, tmp / f"public_{metric}.json")
        pub_res = json.loads((tmp / f"public_{metric}.json").read_text())
        print(f"{metric}: public on {n_pub} frames {t_pub:.1f} s ({m_pub:.0f} MiB)", flush=True)
        same = {}
        if sub is not full:
            t_s, m_s = _geomap(metric, sub, tmp / f"geomap_{metric}_sub.json", 1)
            assert _close(json.loads((tmp / f"geomap_{metric}_sub.json").read_text()), pub_res), metric
            same = {"t": t_s, "mem": m_s}
            print(f"{metric}: geomap on {n_pub} frames {t_s:.2f} s ({t_pub / t_s:.1f}x)", flush=True)
        ours = {}
        for w in (1, 2):
            ours[w] = _geomap(metric, full, tmp / f"geomap_{metric}_{w}.json", w)
            res = json.loads((tmp / f"geomap_{metric}_{w}.json").read_text())
            if sub is full:
                assert _close(res, pub_res), (metric, w)
            else:
                assert res == json.loads((tmp / f"geomap_{metric}_1.json").read_text()), (metric, w)
            print(f"{metric}: geomap --workers {w} on {args.frames} frames {ours[w][0]:.2f} s ({ours[w][1]:.0f} MiB)",
                  flush=True)
        t_full_pub = t_pub * args.frames / n_pub
        rows.append((metric, public_name, n_pub, t_pub, m_pub, same, t_full_pub, ours))

    _write_results(args, argv, rows, n_pub, size)


if __name__ == "__main__":
    main()
