"""Checksums of a fixed set of synthetic sensor frames: camera views (images, depth, masks,
textures), LiDAR scenes and sweeps, and the model inputs of every sensor option.

Run as a script to (re)write ``checksums.json`` beside it (``--platform``: this CPU platform's
``checksums_<arch>-<capability>[-<vendor>-f<family>-m<model>].json``, see :func:`platform_keys`); ``test_checksums.py``
recomputes the same cases and compares them exactly with this platform's file, so that a change of the simulator that alters a single
bit of any output is seen. The cases are small (tiny images, sparse LiDAR) to stay fast.

    python tests/sim/_make_checksums.py
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch

OUT = Path(__file__).with_name("checksums.json")
"""The checksums made on the machine of the simulator move (2026-12-23); see :func:`stored_path`."""


def cpu_id(cpuinfo: str | None = None) -> str | None:
    r"""``<vendor>-f<family>-m<model>`` of the first CPU in ``/proc/cpuinfo`` (Linux x86), else None.

    Two CPUs with the same vector unit can still give other last bits: an AMD EPYC of family 26
    (Zen 5) differs from the reference machine in 40 of the 422 arrays with unchanged code, while
    torch calls both ``AVX512`` (2026-12-25).

    >>> cpu_id("vendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\nmodel name\t: AMD EPYC\n")
    'AuthenticAMD-f26-m2'
    >>> cpu_id("processor : 0\n") is None
    True
    """
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return None
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() not in fields:
            fields[key.strip()] = value.strip()
    if not all(fields.get(k) for k in ("vendor_id", "cpu family", "model")):
        return None
    return f"{fields['vendor_id']}-f{fields['cpu family']}-m{fields['model']}"


def platform_keys() -> list[str]:
    """This platform's keys, the most specific first: ``<arch>-<torch CPU capability>-<cpu_id>``, then
    ``<arch>-<torch CPU capability>`` (e.g. ``x86_64-AVX2``): what decides the last bits here.

    numpy and torch dispatch float32 ``exp`` / ``sin`` / ``cos`` and their reductions to kernels of
    the CPU's widest vector unit, whose results differ in the last bits between AVX2 and AVX-512,
    and between CPU models with the same unit (:func:`cpu_id`): the same code gives other bytes on
    another CPU. Checksums are therefore stored per platform.
    """
    import platform

    base = f"{platform.machine()}-{torch.backends.cpu.get_cpu_capability()}"
    cid = cpu_id()
    return ([f"{base}-{cid}"] if cid else []) + [base]


def platform_key() -> str:
    """The most specific of :func:`platform_keys`: the name ``--platform`` writes its file under."""
    return platform_keys()[0]


def stored_path() -> Path:
    """The checksums of this platform: the first ``checksums_<key>.json`` stored for
    :func:`platform_keys` (the most specific first), else :data:`OUT` (the reference machine's)."""
    for key in platform_keys():
        own = OUT.with_name(f"checksums_{key}.json")
        if own.exists():
            return own
    return OUT


def api():
    """The simulator's public names: ``geomap.sim`` (the checksums were first written with the
    same names from ``geomap.bev``, before the simulator had a package of its own)."""
    try:
        import geomap.sim as sim
    except ImportError:
        import geomap.bev as sim
    return sim


def digest(value) -> dict:
    """``{dtype, shape, sha256}`` of an array's bytes (C order)."""
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().contiguous().numpy()
    a = np.ascontiguousarray(np.asarray(value))
    return {"dtype": str(a.dtype), "shape": list(a.shape), "sha256": hashlib.sha256(a.tobytes()).hexdigest()}


def flatten(prefix: str, value, out: dict) -> None:
    """Digests of every array in a (nested) result, keyed by its path."""
    if isinstance(value, dict):
        for k in sorted(value):
            flatten(f"{prefix}.{k}", value[k], out)
    elif isinstance(value, (list, tuple)):
        out[f"{prefix}.len"] = {"len": len(value)}
        for i, v in enumerate(value):
            flatten(f"{prefix}[{i}]", v, out)
    elif isinstance(value, (torch.Tensor, np.ndarray)):
        out[prefix] = digest(value)
    elif hasattr(value, "raised"):  # a raised ground: its raster and its base relief
        out[f"{prefix}.raised"] = digest(value.raised)
        out[f"{prefix}.base"] = {"repr": repr(value.base)}
    elif hasattr(value, "hills"):  # a ground relief
        out[prefix] = {"repr": repr(value)}
    elif isinstance(value, (int, float, str, bool)) or value is None:
        out[prefix] = {"repr": repr(value)}
    else:
        raise TypeError(f"{prefix}: no digest for {type(value).__name__}")


def frames():
    """Two frames: a synthetic-world map (dividers with styles, crossings, boundaries) and a
    hand-written straight road."""
    from geomap.data import MapElement, MapFrame, synthetic_frame

    road = MapFrame(gt=[MapElement(0, [[-1.75, -30.0], [-1.75, 30.0]]), MapElement(0, [[1.75, -30.0], [1.75, 30.0]]),
                        MapElement(1, [[-5.0, 10.0], [5.0, 10.0], [5.0, 13.0], [-5.0, 13.0]]),
                        MapElement(2, [[-6.0, -30.0], [-6.0, 30.0]]), MapElement(2, [[6.0, -30.0], [6.0, 30.0]])])
    return {"syn7": synthetic_frame(7), "road": road}


def appearances():
    Appearance = api().Appearance

    return {"plain": None, "rich": Appearance.rich(),
            "weather": Appearance(poles=12.0, vegetation=9.0, lighting=0.8, fog=0.01, wet=0.7, texture=1.0)}


CAMERA_CASES = [  # (frame, seed, relief, appearance, extra keyword arguments)
    ("syn7", 1, 0.0, "plain", {}),
    ("syn7", 2, 1.0, "plain", {}),
    ("syn7", 3, 0.0, "rich", {}),
    ("road", 4, 0.8, "rich", {}),
    ("road", 5, 0.0, "weather", {}),
    ("syn7", 6, 0.5, "weather", {"num_occluders": 4}),
    ("road", 8, 0.0, "plain", {"occluders": False, "noise": False}),
]
LIDAR_CASES = [  # (frame, seed, relief, appearance)
    ("syn7", 1, 0.0, "plain"),
    ("syn7", 2, 1.0, "plain"),
    ("road", 3, 0.0, "rich"),
    ("syn7", 4, 0.8, "rich"),
    ("road", 5, 0.0, "weather"),
]
INPUT_CASES = [  # (option, frame, seed, relief, appearance, extra InputBuilder keyword arguments)
    ("raster", "syn7", 11, 0.0, "plain", {}),
    ("lift", "syn7", 12, 0.0, "plain", {}),
    ("camera", "syn7", 13, 0.0, "plain", {}),
    ("camera", "road", 14, 0.6, "rich", {"image_scale": (0.8, 1.2), "rig_jitter": (1.0, 0.05)}),
    ("lidar", "syn7", 15, 0.0, "plain", {}),
    ("lidar", "road", 16, 0.7, "rich", {}),
    ("fusion", "road", 17, 0.0, "rich", {}),
    ("fusion", "syn7", 18, 0.0, "plain", {}),
    ("fusion", "syn7", 18, 0.0, "poles20", {}),  # the plain fusion's world with its LiDAR poles visible
]


def small_lidar():
    return api().LidarConfig(beams=6, azimuth_step_deg=3.0, max_range=40.0)


def compute() -> dict:
    """All the cases' digests: ``{case: {array path: digest}}``."""
    from geomap.bev import CameraRig
    from geomap.engine.inputs import InputBuilder
    from geomap.render.canvas import Canvas
    sim = api()
    Appearance, build_lidar_scene, render_views, simulate_sweep = (
        sim.Appearance, sim.build_lidar_scene, sim.render_views, sim.simulate_sweep)

    fr, ap = frames(), appearances()
    ap["poles20"] = Appearance(poles=20.0)
    canvas = Canvas().resized(128, 64)
    out = {}
    for dt in (torch.float32, torch.float64):
        rig = CameraRig.nuscenes((24, 40), dtype=dt)
        for name, seed, relief, a, kw in CAMERA_CASES if dt == torch.float32 else CAMERA_CASES[2:4]:
            res = render_views(fr[name], rig, canvas, seed=seed, relief=relief, appearance=ap[a], **kw)
            case = {}
            flatten("views", res, case)
            out[f"views/{name}/s{seed}/r{relief}/{a}/{sorted(kw)}/{str(dt)[6:]}"] = case
    cfg = small_lidar()
    for name, seed, relief, a in LIDAR_CASES:
        scene = build_lidar_scene(fr[name], cfg, canvas=canvas, seed=seed, relief=relief, appearance=ap[a])
        case = {}
        flatten("mesh", {"vertices": np.asarray(scene.mesh.vertices), "faces": np.asarray(scene.mesh.faces),
                         "face_kind": scene.face_kind, "markings": scene.markings, "boxes": scene.boxes,
                         "poles": scene.poles, "facades": scene.facades, "vegetation": scene.vegetation,
                         "sidewalks": scene.sidewalks}, case)
        flatten("sweep", simulate_sweep(fr[name], cfg, canvas=canvas, seed=seed, relief=relief, appearance=ap[a]), case)
        out[f"lidar/{name}/s{seed}/r{relief}/{a}"] = case
    for option, name, seed, relief, a, kw in INPUT_CASES:
        b = InputBuilder(option, canvas, image_size=(24, 40), lidar=cfg, relief=relief, appearance=ap[a], **kw)
        case = {}
        flatten("input", b.sample(fr[name], seed=seed), case)
        out[f"input/{option}/{name}/s{seed}/r{relief}/{a}/{sorted(kw)}"] = case
    return out


if __name__ == "__main__":
    import sys
    import time

    # --platform: write this platform's file (checksums_<platform_key>.json) instead of the reference
    out = OUT.with_name(f"checksums_{platform_key()}.json") if "--platform" in sys.argv[1:] else OUT
    t = time.perf_counter()
    res = compute()
    out.write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
    print(f"{len(res)} cases, {sum(len(v) for v in res.values())} arrays, {time.perf_counter() - t:.1f} s -> {out}")
